//! Pictures of MACA episodes, drawn with plotters' bitmap backend from trace steps
//! ([`TraceStep`]: a finished episode's `Trace::steps`, or what an environment recorded so far).
//!
//! Two pictures share every layer ([`layers`]):
//!
//! - [`draw_summary`]: the whole episode, `maca plot trajectory`'s PNG: planned lanes dashed,
//!   flown paths solid with a dot every 10 steps, a square at the start and a disc at the end,
//!   obstacles as grey dots, the safeguard circles at the step of closest UAV-obstacle approach,
//!   rings where EAS replaced an action, crosses on a collision, E2Coop's planned arcs.
//! - [`draw_frame`]: the episode up to one step, one frame of `maca plot trajectory --gif` and of
//!   the Python envs' `render()`: the same trails so far, and at that step each UAV as a triangle
//!   along its heading, its pre-planned position as a ring, every obstacle as a disc inside its
//!   collision radius d_obs, a thick ring around a UAV whose action EAS replaced at that step.
//!
//! Nothing here draws text (the Python wheel carries no font): titles, axes and legends are the
//! caller's; the layers only attach legend entries, which a caller with a font draws.
//! [`rgb_frame`] draws a bare frame into an RGB buffer.

mod base;
pub mod layers;
#[cfg(test)]
mod tests;

use maca_sim::Scenario;
use maca_sim::Trace;
use maca_sim::trace::TraceStep;
use plotters::coord::Shift;
use plotters::prelude::*;

pub use crate::base::{Chart, GREY, MAX_SIZE, MIN_SIZE, RenderError, palette, uav_color};
use crate::layers::{
    ARC_EVERY, draw_arena, draw_collision, draw_eas_marks, draw_end_disc, draw_now,
    draw_obstacle_trails, draw_planned_arcs, draw_safeguards, draw_uav_path,
};

/// The square part of the plane a picture shows, in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Left and right edge.
    pub x: (f64, f64),
    /// Bottom and top edge.
    pub y: (f64, f64),
}

/// A square view over the arena and everything in `steps` that flew outside it, with 10 m to
/// spare on each side of the longer span.
pub fn square_view(scenario: &Scenario, steps: &[TraceStep]) -> View {
    let (mut x0, mut x1) = (0.0f64, scenario.arena_width);
    let (mut y0, mut y1) = (0.0f64, scenario.arena_height);
    for s in steps {
        let uavs = s.uavs.iter().map(|u| (u.x, u.y));
        for (x, y) in uavs.chain(s.obstacles.iter().map(|o| (o.x, o.y))) {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    let span = (x1 - x0).max(y1 - y0) + 20.0;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    View {
        x: (cx - span / 2.0, cx + span / 2.0),
        y: (cy - span / 2.0, cy + span / 2.0),
    }
}

/// The whole episode `trace` on `chart` (see the crate documentation), with its legend entries.
pub fn draw_summary<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    trace: &Trace,
) -> Result<(), RenderError> {
    let sc = &trace.scenario;
    let steps = &trace.steps;
    let end = steps.last().ok_or(RenderError::NoSteps)?;
    draw_arena(chart, sc)?;
    draw_planned_arcs(chart, steps.iter().filter(|s| s.t % ARC_EVERY == 0), true)?;
    for i in 0..sc.n_uavs {
        draw_uav_path(chart, steps, i)?;
        draw_end_disc(chart, end, i)?;
    }
    // Legend entry for the marks shared by every UAV.
    chart
        .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
        .label("dashed: planned lane; square: start, disc: end")
        .legend(move |(x, y)| {
            EmptyElement::at((x + 10, y)) + Rectangle::new([(-4, -4), (4, 4)], GREY.filled())
        });
    draw_eas_marks(chart, steps)?;
    draw_obstacle_trails(chart, steps)?;
    if let Some(s) = layers::closest_approach(steps) {
        draw_safeguards(chart, s, &sc.safety)?;
    }
    if end.collision {
        draw_collision(chart, end, &sc.safety)?;
    }
    Ok(())
}

/// The episode up to the last of `steps` (see the crate documentation) on `chart`.
pub fn draw_frame(
    chart: &mut Chart<'_, '_>,
    scenario: &Scenario,
    steps: &[TraceStep],
) -> Result<(), RenderError> {
    let now = steps.last().ok_or(RenderError::NoSteps)?;
    draw_arena(chart, scenario)?;
    draw_planned_arcs(chart, std::iter::once(now), false)?;
    for i in 0..scenario.n_uavs {
        draw_uav_path(chart, steps, i)?;
    }
    draw_eas_marks(chart, steps)?;
    draw_obstacle_trails(chart, steps)?;
    draw_now(chart, now, &scenario.safety)?;
    if now.collision {
        draw_collision(chart, now, &scenario.safety)?;
    }
    Ok(())
}

/// A chart over `view` filling `area` but for a small margin, without axes or text.
pub fn bare_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    view: View,
) -> Result<Chart<'a, 'b>, RenderError> {
    Ok(ChartBuilder::on(area)
        .margin(6)
        .build_cartesian_2d(view.x.0..view.x.1, view.y.0..view.y.1)?)
}

/// The frame of the last of `steps` over `view` as `size` x `size` RGB pixels, row by row
/// (`size * size * 3` bytes): white background, no text.
pub fn rgb_frame(
    scenario: &Scenario,
    steps: &[TraceStep],
    view: View,
    size: u32,
) -> Result<Vec<u8>, RenderError> {
    if !(MIN_SIZE..=MAX_SIZE).contains(&size) {
        return Err(RenderError::Size(size));
    }
    if steps.is_empty() {
        return Err(RenderError::NoSteps);
    }
    let mut buf = vec![255u8; size as usize * size as usize * 3];
    {
        let backend = BitMapBackend::with_buffer_and_format(&mut buf, (size, size))
            .map_err(|e| RenderError::Draw(e.to_string()))?;
        let root = backend.into_drawing_area();
        let mut chart = bare_chart(&root, view)?;
        draw_frame(&mut chart, scenario, steps)?;
        root.present()?;
    }
    Ok(buf)
}
