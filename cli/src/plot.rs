//! `maca plot trajectory`: a Fig. 4-style PNG of one episode.
//!
//! One colour per UAV (legend "UAV k"): its planned lane dashed, its flown path solid with a dot
//! every 10 steps, a square at the start and a filled circle at the end. Obstacles are grey
//! dots along their paths. At the step of closest UAV-obstacle approach the safeguard circles:
//! d_obs around each obstacle (grey) and d_v2v around each UAV (its colour). A collision is a
//! black cross on each UAV involved. A trace of E2Coop also holds the planner's PSO arcs: every
//! second step's arcs are drawn in thin dashes of the UAV's colour.

use std::path::Path;

use anyhow::{Context, Result, bail};
use maca_sim::Trace;
use plotters::prelude::*;

use crate::args::PlotTrajectoryArgs;
// `register_font` also stays reachable here (`crate::plot::register_font`), where the
// trainer's end-of-run figures take it.
pub(crate) use crate::style::register_font;
use crate::style::{FONT, palette};

/// Reads and checks a trace file: every step must hold the scenario's UAVs and finite
/// coordinates, so a hand-edited or truncated file gets a clear error, not a broken picture.
pub(crate) fn load_trace(path: &Path) -> Result<Trace> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let trace: Trace = serde_json::from_str(&text).with_context(|| {
        format!(
            "{} is not a trace JSON as written by `maca rollout --trace`",
            path.display()
        )
    })?;
    trace
        .scenario
        .validate()
        .with_context(|| format!("{}: scenario", path.display()))?;
    if trace.steps.is_empty() {
        bail!("{}: the trace has no steps", path.display());
    }
    let n = trace.scenario.n_uavs;
    for s in &trace.steps {
        if s.uavs.len() != n {
            bail!(
                "{}: step {} has {} UAVs, the scenario {n}",
                path.display(),
                s.t,
                s.uavs.len()
            );
        }
        let finite = s.uavs.iter().all(|u| u.x.is_finite() && u.y.is_finite())
            && s.obstacles
                .iter()
                .all(|o| o.x.is_finite() && o.y.is_finite());
        if !finite {
            bail!(
                "{}: step {} has a non-finite coordinate",
                path.display(),
                s.t
            );
        }
    }
    Ok(trace)
}

/// `maca plot trajectory`.
pub(crate) fn trajectory(args: &PlotTrajectoryArgs) -> Result<()> {
    let trace = load_trace(&args.trace)?;
    register_font()?;
    draw(&trace, &args.out, args.size)
        .with_context(|| format!("drawing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// A closed polygon of 72 sides approximating the circle of radius `r` around `c`.
fn circle(c: (f64, f64), r: f64) -> Vec<(f64, f64)> {
    (0..=72)
        .map(|k| {
            let a = f64::from(k) * std::f64::consts::TAU / 72.0;
            (c.0 + r * a.cos(), c.1 + r * a.sin())
        })
        .collect()
}

/// UAV `i`'s colour (the curves' palette without its first colour, blue, which reads as
/// an obstacle in the paper's figures).
fn uav_color(i: usize) -> RGBColor {
    palette(i + 1)
}

/// The UAVs within a safeguard distance of an obstacle or of another UAV at `step` (on a
/// collision step, the ones that collided).
fn colliding_uavs(step: &maca_sim::trace::TraceStep, d_obs: f64, d_v2v: f64) -> Vec<usize> {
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

/// The chart a trajectory is drawn on: metres on both axes.
type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The obstacles' and the shared legend entries' colour.
const GREY: RGBColor = RGBColor(90, 90, 90);

/// A square view (x0, x1, y0, y1) over the arena and everything that flew outside it, with
/// 10 m to spare on each side of the longer span.
fn square_view(trace: &Trace) -> (f64, f64, f64, f64) {
    let sc = &trace.scenario;
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, sc.arena_width, 0.0f64, sc.arena_height);
    for s in &trace.steps {
        for (x, y) in s
            .uavs
            .iter()
            .map(|u| (u.x, u.y))
            .chain(s.obstacles.iter().map(|o| (o.x, o.y)))
        {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    let span = (x1 - x0).max(y1 - y0) + 20.0;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    (
        cx - span / 2.0,
        cx + span / 2.0,
        cy - span / 2.0,
        cy + span / 2.0,
    )
}

/// The step of closest UAV-obstacle approach, where the safeguard circles are drawn.
fn closest_approach(trace: &Trace) -> Option<&maca_sim::trace::TraceStep> {
    trace
        .steps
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

/// Draws `trace` as a `size` x `size` PNG at `out`.
pub(crate) fn draw(trace: &Trace, out: &Path, size: u32) -> Result<()> {
    let sc = &trace.scenario;
    let (x0, x1, y0, y1) = square_view(trace);
    let closest = closest_approach(trace);

    let root = BitMapBackend::new(out, (size, size)).into_drawing_area();
    root.fill(&WHITE)?;
    let last = trace.steps.last().map_or(0, |s| s.t);
    let title = format!(
        "{} seed {}: {} after {last} steps",
        sc.name,
        trace.seed,
        format!("{:?}", trace.outcome).to_lowercase()
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(0.0, 0.0), (sc.arena_width, sc.arena_height)],
        BLACK.mix(0.4).stroke_width(1),
    )))?;

    draw_planned_arcs(&mut chart, trace)?;
    for i in 0..sc.n_uavs {
        draw_uav(&mut chart, trace, i)?;
    }
    // Legend entries for the marks shared by every UAV.
    chart
        .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
        .label("dashed: planned lane; square: start, disc: end")
        .legend(move |(x, y)| {
            EmptyElement::at((x + 10, y)) + Rectangle::new([(-4, -4), (4, 4)], GREY.filled())
        });
    draw_obstacles(&mut chart, trace)?;
    if let Some(s) = closest {
        draw_safeguards(&mut chart, s, &sc.safety)?;
    }
    if let Some(end) = trace.steps.last().filter(|s| s.collision) {
        draw_collision(&mut chart, end, &sc.safety)?;
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}

/// UAV `i`: its planned lane dashed, its flown path solid (in the legend) with a dot every 10
/// steps, a square at the start and a disc at the end.
fn draw_uav(chart: &mut Chart<'_, '_>, trace: &Trace, i: usize) -> Result<()> {
    let color = uav_color(i);
    let last = trace.steps.last().map_or(0, |s| s.t);
    let first = &trace.steps[0].uavs[i];
    let end = &trace.steps[trace.steps.len() - 1].uavs[i];
    chart.draw_series(DashedLineSeries::new(
        vec![
            (first.plan_x, first.plan_y),
            (end.plan_x.max(first.plan_x + 1.0), end.plan_y),
        ],
        8,
        6,
        color.mix(0.5).stroke_width(1),
    ))?;
    let path: Vec<(f64, f64)> = trace
        .steps
        .iter()
        .map(|s| (s.uavs[i].x, s.uavs[i].y))
        .collect();
    chart
        .draw_series(LineSeries::new(path, color.stroke_width(2)))?
        .label(format!("UAV {i}"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    let marks = trace
        .steps
        .iter()
        .filter(|s| s.t % 10 == 0 && s.t != 0 && s.t != last)
        .map(|s| (s.uavs[i].x, s.uavs[i].y));
    chart.draw_series(marks.map(|p| Circle::new(p, 2, color.filled())))?;
    chart.draw_series(std::iter::once(
        EmptyElement::at((first.x, first.y)) + Rectangle::new([(-5, -5), (5, 5)], color.filled()),
    ))?;
    chart.draw_series(std::iter::once(Circle::new(
        (end.x, end.y),
        6,
        color.filled(),
    )))?;
    Ok(())
}

/// Steps between two drawn sets of planned arcs.
const ARC_EVERY: u32 = 2;

/// The arcs a planner recorded (E2Coop's), every `ARC_EVERY` steps, dashed thin in each UAV's
/// colour, with one legend entry; nothing for traces without arcs.
fn draw_planned_arcs(chart: &mut Chart<'_, '_>, trace: &Trace) -> Result<()> {
    let mut any = false;
    for step in trace.steps.iter().filter(|s| s.t % ARC_EVERY == 0) {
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
    if any {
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

/// Every obstacle as grey dots along its path (one legend entry for all).
fn draw_obstacles(chart: &mut Chart<'_, '_>, trace: &Trace) -> Result<()> {
    let m = trace.steps[0].obstacles.len();
    for k in 0..m {
        let pts: Vec<(f64, f64)> = trace
            .steps
            .iter()
            .filter_map(|s| s.obstacles.get(k).map(|o| (o.x, o.y)))
            .collect();
        let dots = chart.draw_series(pts.iter().map(|&p| Circle::new(p, 2, GREY.filled())))?;
        if k == 0 {
            dots.label("obstacles")
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, GREY.filled()));
        }
    }
    Ok(())
}

/// The safeguard circles at step `s`: d_obs around each obstacle (grey), d_v2v around each
/// UAV (its colour).
fn draw_safeguards(
    chart: &mut Chart<'_, '_>,
    s: &maca_sim::trace::TraceStep,
    safety: &maca_sim::scenario::Safety,
) -> Result<()> {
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

/// A black cross on each UAV involved in the collision that ended the episode at `end`.
fn draw_collision(
    chart: &mut Chart<'_, '_>,
    end: &maca_sim::trace::TraceStep,
    safety: &maca_sim::scenario::Safety,
) -> Result<()> {
    let hit = colliding_uavs(end, safety.d_obs, safety.d_v2v);
    chart
        .draw_series(
            hit.iter()
                .map(|&i| Cross::new((end.uavs[i].x, end.uavs[i].y), 8, BLACK.stroke_width(3))),
        )?
        .label("collision")
        .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
    Ok(())
}
