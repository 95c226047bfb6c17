//! `maca plot trajectory`: a Fig. 4-style PNG of one episode, and with `--gif` its animation
//! (`crate::anim`).
//!
//! One colour per UAV (legend "UAV k"): its planned lane dashed, its flown path solid with a dot
//! every 10 steps, a square at the start and a filled circle at the end. Obstacles are grey
//! dots along their paths. At the step of closest UAV-obstacle approach the safeguard circles:
//! d_obs around each obstacle (grey) and d_v2v around each UAV (its colour). A black ring marks
//! each step where EAS replaced a UAV's action; a collision is a black cross on each UAV
//! involved. A trace of E2Coop also holds the planner's PSO arcs: every second step's arcs are
//! drawn in thin dashes of the UAV's colour. The layers are `maca_render`'s, shared with the
//! GIF's frames and the Python envs' `render()`; the title, axes and legend are drawn here.

use std::path::Path;

use anyhow::{Context, Result, bail};
use maca_sim::Trace;
use plotters::prelude::*;

use crate::args::PlotTrajectoryArgs;
// `register_font` also stays reachable here (`crate::plot::register_font`), where the
// trainer's end-of-run figures take it.
pub(crate) use crate::style::register_font;
use crate::style::{FONT, titled_chart};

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

/// `maca plot trajectory`: the PNG (`--out`), the GIF (`--gif`), or both.
pub(crate) fn trajectory(args: &PlotTrajectoryArgs) -> Result<()> {
    let trace = load_trace(&args.trace)?;
    if let Some(out) = &args.out {
        register_font()?;
        draw(&trace, out, args.size.unwrap_or(900))
            .with_context(|| format!("drawing {}", out.display()))?;
        println!("wrote {}", out.display());
    }
    if let Some(gif) = &args.gif {
        let size = args.size.unwrap_or(crate::anim::DEFAULT_SIZE);
        let written = crate::anim::write_gif(&trace, gif, size, args.fps)
            .with_context(|| format!("drawing {}", gif.display()))?;
        println!(
            "wrote {} ({} frames at {} fps, {} bytes, drawn in {:.2} s)",
            gif.display(),
            written.frames,
            args.fps,
            written.bytes,
            written.seconds
        );
    }
    Ok(())
}

/// Draws `trace` as a `size` x `size` PNG at `out`.
pub(crate) fn draw(trace: &Trace, out: &Path, size: u32) -> Result<()> {
    let sc = &trace.scenario;
    let root = BitMapBackend::new(out, (size, size)).into_drawing_area();
    root.fill(&WHITE)?;
    let last = trace.steps.last().map_or(0, |s| s.t);
    let title = format!(
        "{} seed {}: {} after {last} steps",
        sc.name,
        trace.seed,
        format!("{:?}", trace.outcome).to_lowercase()
    );
    let view = maca_render::square_view(sc, &trace.steps);
    let mut chart = titled_chart(&root, title, view, size)?;
    maca_render::draw_summary(&mut chart, trace)?;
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
