//! The layers both pictures are made of. Each takes the steps drawn so far (a whole trace for
//! the summary, `steps[..=k]` for the frame of step k) and attaches its legend entry, if any.
//! Marks are sized in pixels, scaled with the chart (a 900 px PNG gets the sizes written here).

use maca_sim::Scenario;
use maca_sim::scenario::Safety;
use maca_sim::trace::TraceStep;
use plotters::prelude::*;

use crate::base::{Chart, GREY, RenderError, uav_color};

/// Steps between two drawn sets of planned arcs in the summary.
pub const ARC_EVERY: u32 = 2;

/// A closed polygon of 72 sides approximating the circle of radius `r` around `c`.
pub fn circle(c: (f64, f64), r: f64) -> Vec<(f64, f64)> {
    (0..=72)
        .map(|k| {
            let a = f64::from(k) * std::f64::consts::TAU / 72.0;
            (c.0 + r * a.cos(), c.1 + r * a.sin())
        })
        .collect()
}

/// How much larger the marks are drawn on `chart` than on the 820 px plotting area of a
/// 900 px PNG (`maca plot trajectory`'s default), but at least 0.8 of it.
fn scale(chart: &Chart<'_, '_>) -> f64 {
    let (w, h) = chart.plotting_area().dim_in_pixel();
    (f64::from(w.min(h)) / 820.0).clamp(0.8, 4.0)
}

/// `px` pixels at the chart's scale (at least 1).
fn px(chart: &Chart<'_, '_>, px: f64) -> i32 {
    // Marks are a few pixels; the cast cannot overflow.
    ((px * scale(chart)).round() as i32).max(1)
}

/// The UAVs within a safeguard distance of an obstacle or of another UAV at `step` (on a
/// collision step, the ones that collided).
pub fn colliding_uavs(step: &TraceStep, d_obs: f64, d_v2v: f64) -> Vec<usize> {
    let u = &step.uavs;
    (0..u.len())
        .filter(|&i| {
            let near_obstacle = step
                .obstacles
                .iter()
                .any(|o| (u[i].x - o.x).hypot(u[i].y - o.y) <= d_obs);
            let near_uav =
                (0..u.len()).any(|j| j != i && (u[i].x - u[j].x).hypot(u[i].y - u[j].y) <= d_v2v);
            near_obstacle || near_uav
        })
        .collect()
}

/// The step of closest UAV-obstacle approach, where the summary draws the safeguard circles.
pub fn closest_approach(steps: &[TraceStep]) -> Option<&TraceStep> {
    steps
        .iter()
        .map(|s| {
            let d = s
                .uavs
                .iter()
                .flat_map(|u| {
                    s.obstacles
                        .iter()
                        .map(move |o| (u.x - o.x).hypot(u.y - o.y))
                })
                .fold(f64::INFINITY, f64::min);
            (s, d)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(s, _)| s)
}

/// The arena's border.
pub fn draw_arena(chart: &mut Chart<'_, '_>, sc: &Scenario) -> Result<(), RenderError> {
    chart.draw_series(std::iter::once(Rectangle::new(
        [(0.0, 0.0), (sc.arena_width, sc.arena_height)],
        BLACK.mix(0.4).stroke_width(1),
    )))?;
    Ok(())
}

/// Swarms up to this size get a legend line per UAV.
pub const LEGEND_MAX_UAVS: usize = 12;

/// UAV `i` over `steps`: its planned lane so far dashed, its flown path solid (in the legend,
/// up to [`LEGEND_MAX_UAVS`] UAVs) with a dot every 10 steps, a square at the start.
pub fn draw_uav_path(
    chart: &mut Chart<'_, '_>,
    steps: &[TraceStep],
    i: usize,
) -> Result<(), RenderError> {
    let color = uav_color(i);
    let n_uavs = steps.first().map_or(0, |s| s.uavs.len());
    let path: Vec<(f64, f64)> = steps
        .iter()
        .filter_map(|s| s.uavs.get(i).map(|u| (u.x, u.y)))
        .collect();
    let (Some(first), Some(now)) = (
        steps.first().and_then(|s| s.uavs.get(i)),
        steps.last().and_then(|s| s.uavs.get(i)),
    ) else {
        return Ok(());
    };
    let last = steps.last().map_or(0, |s| s.t);
    chart.draw_series(DashedLineSeries::new(
        vec![
            (first.plan_x, first.plan_y),
            (now.plan_x.max(first.plan_x + 1.0), now.plan_y),
        ],
        8,
        6,
        color.mix(0.5).stroke_width(1),
    ))?;
    let width = px(chart, 2.0).clamp(1, 4) as u32;
    let series = chart.draw_series(LineSeries::new(path, color.stroke_width(width)))?;
    // One legend line per UAV up to a dozen; a larger swarm's legend would cover the picture.
    if n_uavs <= LEGEND_MAX_UAVS {
        series.label(format!("UAV {i}")).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
        });
    }
    let dot = px(chart, 2.0);
    let marks = steps
        .iter()
        .filter(|s| s.t % 10 == 0 && s.t != 0 && s.t != last)
        .filter_map(|s| s.uavs.get(i).map(|u| (u.x, u.y)));
    chart.draw_series(marks.map(|p| Circle::new(p, dot, color.filled())))?;
    let h = px(chart, 5.0);
    chart.draw_series(std::iter::once(
        EmptyElement::at((first.x, first.y)) + Rectangle::new([(-h, -h), (h, h)], color.filled()),
    ))?;
    Ok(())
}

/// UAV `i`'s disc where the summary's episode ends.
pub fn draw_end_disc(
    chart: &mut Chart<'_, '_>,
    end: &TraceStep,
    i: usize,
) -> Result<(), RenderError> {
    if let Some(u) = end.uavs.get(i) {
        let r = px(chart, 6.0);
        chart.draw_series(std::iter::once(Circle::new(
            (u.x, u.y),
            r,
            uav_color(i).filled(),
        )))?;
    }
    Ok(())
}

/// The arcs a planner recorded (E2Coop's) at `steps`, dashed thin in each UAV's colour, with one
/// legend entry when `legend` (it names [`ARC_EVERY`]); nothing for steps without arcs.
pub fn draw_planned_arcs<'s>(
    chart: &mut Chart<'_, '_>,
    steps: impl Iterator<Item = &'s TraceStep>,
    legend: bool,
) -> Result<(), RenderError> {
    let mut any = false;
    for step in steps {
        for (i, arc) in step.planned_arcs.iter().enumerate() {
            if arc.len() < 2 {
                continue;
            }
            let color = uav_color(i);
            let pts = arc.iter().map(|p| (p[0], p[1]));
            chart.draw_series(DashedLineSeries::new(
                pts,
                3,
                3,
                color.mix(0.7).stroke_width(1),
            ))?;
            any = true;
        }
    }
    if any && legend {
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label(format!(
                "thin dashes: planned arcs (every {ARC_EVERY} steps)"
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], GREY.mix(0.6).stroke_width(1))
            });
    }
    Ok(())
}

/// Every obstacle as grey dots along its path over `steps` (one legend entry for all).
pub fn draw_obstacle_trails(
    chart: &mut Chart<'_, '_>,
    steps: &[TraceStep],
) -> Result<(), RenderError> {
    let m = steps.iter().map(|s| s.obstacles.len()).max().unwrap_or(0);
    let dot = px(chart, 2.0);
    for k in 0..m {
        let pts: Vec<(f64, f64)> = steps
            .iter()
            .filter_map(|s| s.obstacles.get(k).map(|o| (o.x, o.y)))
            .collect();
        let dots = chart.draw_series(pts.iter().map(|&p| Circle::new(p, dot, GREY.filled())))?;
        if k == 0 {
            dots.label("obstacles")
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, GREY.filled()));
        }
    }
    Ok(())
}

/// A black ring on the path of every UAV at each step of `steps` where EAS replaced its
/// action (one legend entry, when there is any).
pub fn draw_eas_marks(chart: &mut Chart<'_, '_>, steps: &[TraceStep]) -> Result<(), RenderError> {
    let marks: Vec<(f64, f64)> = steps
        .iter()
        .flat_map(|s| s.uavs.iter().filter(|u| u.eas).map(|u| (u.x, u.y)))
        .collect();
    if marks.is_empty() {
        return Ok(());
    }
    let r = px(chart, 4.0);
    chart
        .draw_series(
            marks
                .into_iter()
                .map(|p| Circle::new(p, r, BLACK.mix(0.8).stroke_width(1))),
        )?
        .label("ring: EAS replaced the action")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.mix(0.8).stroke_width(1)));
    Ok(())
}

/// The safeguard circles at step `s`: d_obs around each obstacle (grey), d_v2v around each
/// UAV (its colour).
pub fn draw_safeguards(
    chart: &mut Chart<'_, '_>,
    s: &TraceStep,
    safety: &Safety,
) -> Result<(), RenderError> {
    let guard = chart.draw_series(s.obstacles.iter().map(|o| {
        PathElement::new(
            circle((o.x, o.y), safety.d_obs),
            GREY.mix(0.8).stroke_width(1),
        )
    }))?;
    guard
        .label(format!("safeguards at t = {} (d_obs, d_v2v)", s.t))
        .legend(move |(x, y)| Circle::new((x + 10, y), 6, GREY.mix(0.8).stroke_width(1)));
    chart.draw_series(s.uavs.iter().enumerate().map(|(i, u)| {
        PathElement::new(
            circle((u.x, u.y), safety.d_v2v),
            uav_color(i).mix(0.8).stroke_width(1),
        )
    }))?;
    Ok(())
}

/// Where things are at step `s`: every obstacle as a grey disc inside its collision radius
/// d_obs, each UAV's pre-planned position as a ring and the UAV as a triangle along its
/// heading, circled thick in black when EAS replaced its action at this step.
pub fn draw_now(
    chart: &mut Chart<'_, '_>,
    s: &TraceStep,
    safety: &Safety,
) -> Result<(), RenderError> {
    let disc = px(chart, 5.0);
    chart.draw_series(s.obstacles.iter().map(|o| {
        PathElement::new(
            circle((o.x, o.y), safety.d_obs),
            GREY.mix(0.9).stroke_width(1),
        )
    }))?;
    chart.draw_series(
        s.obstacles
            .iter()
            .map(|o| Circle::new((o.x, o.y), disc, GREY.filled())),
    )?;
    let ring = px(chart, 5.0);
    chart.draw_series(s.uavs.iter().enumerate().map(|(i, u)| {
        Circle::new(
            (u.plan_x, u.plan_y),
            ring,
            uav_color(i).mix(0.9).stroke_width(2),
        )
    }))?;
    let (tip, back) = (f64::from(px(chart, 11.0)), f64::from(px(chart, 7.0)));
    for (i, u) in s.uavs.iter().enumerate() {
        let h = u.heading_deg.to_radians();
        // Pixel offsets: y grows downwards.
        let at = |r: f64, a: f64| ((r * a.cos()).round() as i32, (-r * a.sin()).round() as i32);
        let wing = 140f64.to_radians();
        let pts = vec![at(tip, h), at(back, h + wing), at(back, h - wing)];
        let mut outline = pts.clone();
        outline.push(pts[0]);
        chart.draw_series(std::iter::once(
            EmptyElement::at((u.x, u.y))
                + Polygon::new(pts, uav_color(i).filled())
                + PathElement::new(outline, BLACK.mix(0.7).stroke_width(1)),
        ))?;
        if u.eas {
            let r = px(chart, 14.0);
            chart.draw_series(std::iter::once(Circle::new(
                (u.x, u.y),
                r,
                BLACK.stroke_width(2),
            )))?;
        }
    }
    Ok(())
}

/// A black cross on each UAV involved in the collision at `s`.
pub fn draw_collision(
    chart: &mut Chart<'_, '_>,
    s: &TraceStep,
    safety: &Safety,
) -> Result<(), RenderError> {
    let hit = colliding_uavs(s, safety.d_obs, safety.d_v2v);
    let r = px(chart, 8.0);
    chart
        .draw_series(
            hit.iter()
                .filter_map(|&i| s.uavs.get(i))
                .map(|u| Cross::new((u.x, u.y), r, BLACK.stroke_width(3))),
        )?
        .label("collision")
        .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
    Ok(())
}
