//! The sweep's summary: one row per grid point over its seeds, the interquartile mean of the
//! best and the last policy's test failure rate and return with percentile-bootstrap 95 %
//! intervals (`OUT/summary.md`, `summary.json`), and the same as a picture (`summary.png`).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use serde::Serialize;

use super::{Settings, Sweep, Todo};
use crate::reproduce::Cell;
use crate::reproduce::stats::{Ci, bootstrap_iqm};
use crate::style::{FONT, palette, register_font};

/// One seed of a point, as the summary keeps it.
#[derive(Debug, Serialize)]
struct SeedRow {
    seed: u64,
    best_failure_rate: f64,
    best_return: f64,
    last_failure_rate: Option<f64>,
    last_return: Option<f64>,
    env_steps: u64,
    updates: u64,
    wall_s: f64,
}

/// One grid point over its seeds.
#[derive(Debug, Serialize)]
struct PointRow {
    label: String,
    dir: String,
    /// `(key, value)` of the point.
    values: Vec<(String, String)>,
    /// The seeds done so far.
    seeds: Vec<u64>,
    /// IQM over seeds of the best policy's test failure rate, in %.
    best_failure_pct: Ci,
    /// IQM of the best policy's mean test return.
    best_return: Ci,
    /// The same for the last policy.
    last_failure_pct: Ci,
    /// The same for the last policy.
    last_return: Ci,
    /// Median env steps and updates of its cells.
    env_steps_median: f64,
    updates_median: f64,
    cells: Vec<SeedRow>,
}

/// `summary.json`.
#[derive(Debug, Serialize)]
pub(super) struct SummaryJson<'a> {
    settings: &'a Settings,
    points: Vec<PointRow>,
}

/// The median of `xs` (NaN when empty).
fn median(xs: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = xs.collect();
    if v.is_empty() {
        return f64::NAN;
    }
    crate::bench::Spread::of(v).median
}

/// The row of point `k` from its finished cells.
fn point_row(w: &Sweep<'_>, k: usize, cells: &[(Todo, Cell)]) -> PointRow {
    let mine: Vec<&(Todo, Cell)> = cells.iter().filter(|(t, _)| t.point == k).collect();
    let rows: Vec<SeedRow> = mine
        .iter()
        .map(|(t, c)| SeedRow {
            seed: t.seed,
            best_failure_rate: c.no_eas.failure_rate,
            best_return: c.no_eas.mean_return,
            last_failure_rate: c.last.as_ref().map(|r| r.failure_rate),
            last_return: c.last.as_ref().map(|r| r.mean_return),
            env_steps: c.env_steps,
            updates: c.updates,
            wall_s: c.wall_s,
        })
        .collect();
    let col = |f: fn(&SeedRow) -> Option<f64>| -> Vec<f64> { rows.iter().filter_map(f).collect() };
    // Seeded per point and measure: the summary is reproducible.
    let seed = 1000 * k as u64;
    PointRow {
        label: w.points[k].label(),
        dir: w.points[k].dir_name(k),
        values: w.points[k].values.clone(),
        seeds: rows.iter().map(|r| r.seed).collect(),
        best_failure_pct: bootstrap_iqm(&col(|r| Some(100.0 * r.best_failure_rate)), seed),
        best_return: bootstrap_iqm(&col(|r| Some(r.best_return)), seed + 1),
        last_failure_pct: bootstrap_iqm(&col(|r| r.last_failure_rate.map(|x| 100.0 * x)), seed + 2),
        last_return: bootstrap_iqm(&col(|r| r.last_return), seed + 3),
        env_steps_median: median(rows.iter().map(|r| r.env_steps as f64)),
        updates_median: median(rows.iter().map(|r| r.updates as f64)),
        cells: rows,
    }
}

/// `value [lo, hi]` with `digits` decimals, or a dash.
fn ci_text(c: &Ci, digits: usize) -> String {
    if c.value.is_finite() {
        format!(
            "{:.digits$} [{:.digits$}, {:.digits$}]",
            c.value, c.lo, c.hi
        )
    } else {
        "-".to_owned()
    }
}

/// `summary.md`: what was run, then one row per point.
fn summary_md(s: &Settings, rows: &[PointRow]) -> Result<String> {
    let mut md = String::new();
    let budget = match s.budget_steps {
        Some(n) => format!("{:.0} s or {n} env steps", s.time_limit_s),
        None => format!("{:.0} s", s.time_limit_s),
    };
    let set = if s.set.is_empty() {
        String::new()
    } else {
        format!(", with --set {} in every cell", s.set.join(" "))
    };
    writeln!(
        md,
        "# Sweep on {}\n\n{} point(s) x seeds {:?}; {budget} of training per cell{set}; {} test \
         episodes per policy. Each column is the interquartile mean (IQM, 25 % trimmed; the \
         mean below 4 seeds) over the point's seeds with a percentile-bootstrap 95 % interval \
         over seeds; \"best\" is the policy kept by validation, \"last\" the final one, both \
         without EAS on the test seeds.\n",
        s.scenario,
        rows.len(),
        s.seeds,
        s.episodes
    )?;
    writeln!(
        md,
        "| point | seeds | best failure % | best return | last failure % | last return | env steps | updates |\n\
         |---|---|---|---|---|---|---|---|"
    )?;
    for r in rows {
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {:.0} | {:.0} |",
            r.label,
            r.seeds.len(),
            ci_text(&r.best_failure_pct, 1),
            ci_text(&r.best_return, 1),
            ci_text(&r.last_failure_pct, 1),
            ci_text(&r.last_return, 1),
            r.env_steps_median,
            r.updates_median
        )?;
    }
    Ok(md)
}

/// Writes `summary.md`, `summary.json` and `summary.png` into the sweep's folder from the
/// cells done so far; returns the markdown and the JSON.
pub(super) fn write<'a>(
    w: &'a Sweep<'_>,
    cells: &[(Todo, Cell)],
) -> Result<(String, SummaryJson<'a>)> {
    let rows: Vec<PointRow> = (0..w.points.len())
        .map(|k| point_row(w, k, cells))
        .collect();
    let md = summary_md(&w.s, &rows)?;
    let out = &w.args.out;
    std::fs::write(out.join("summary.md"), &md)?;
    let json = SummaryJson {
        settings: &w.s,
        points: rows,
    };
    maca_learner::driver::write_json_atomically(&out.join("summary.json"), &json)?;
    let png = out.join("summary.png");
    // A picture that cannot be drawn (no font) is a warning: the summary is written.
    if let Err(e) = draw(&json.points, &w.s.scenario, &png) {
        eprintln!("warning: could not draw {}: {e:#}", png.display());
    }
    Ok((md, json))
}

/// A measure of the picture: caption and the best and last policy's interval.
type Panel = (&'static str, fn(&PointRow) -> (Ci, Ci));

/// `summary.png`: per point the IQM with its 95 % interval, best and last policy side by side,
/// one panel for the failure rate and one for the return.
fn draw(rows: &[PointRow], scenario: &str, out: &Path) -> Result<()> {
    register_font()?;
    let root = BitMapBackend::new(out, (1200, 650)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.draw_text(
        &format!(
            "Sweep on {scenario}: IQM over seeds with a bootstrap 95 % interval; best policy \
             (blue, left), last policy (red, right)"
        ),
        &(FONT, 16).into_font().color(&BLACK),
        (15, 12),
    )?;
    let panels: [Panel; 2] = [
        ("test failure rate %", |r| {
            (r.best_failure_pct, r.last_failure_pct)
        }),
        ("mean test return", |r| (r.best_return, r.last_return)),
    ];
    let areas = body.split_evenly((1, 2));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, panel, rows)?;
    }
    root.present()?;
    Ok(())
}

/// One panel of [`draw`].
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    (caption, pick): &Panel,
    rows: &[PointRow],
) -> Result<()> {
    let cis: Vec<(Ci, Ci)> = rows.iter().map(pick).collect();
    let (mut lo, mut hi) = cis
        .iter()
        .flat_map(|(a, b)| [a.lo, a.hi, b.lo, b.hi])
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
            (l.min(x), h.max(x))
        });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let pad = 0.08 * (hi - lo);
    let n = rows.len();
    let labels: Vec<String> = rows.iter().map(|r| r.label.clone()).collect();
    let mut chart = ChartBuilder::on(area)
        .caption(*caption, (FONT, 16))
        .margin(15)
        .x_label_area_size(if n <= 6 { 40 } else { 30 })
        .y_label_area_size(55)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_labels(n.max(1))
        .y_labels(6)
        .x_label_formatter(&|x| {
            let k = x.round();
            match labels.get(k as usize) {
                Some(l) if (x - k).abs() < 1e-6 && k >= 0.0 && n <= 6 => l.clone(),
                Some(_) if (x - k).abs() < 1e-6 && k >= 0.0 => format!("{k:.0}"),
                _ => String::new(),
            }
        })
        .label_style((FONT, 12))
        .draw()?;
    for (side, (offset, color)) in [(-0.12, palette(0)), (0.12, palette(1))]
        .into_iter()
        .enumerate()
    {
        let shown: Vec<(f64, Ci)> = cis
            .iter()
            .enumerate()
            .map(|(k, pair)| (k as f64 + offset, if side == 0 { pair.0 } else { pair.1 }))
            .filter(|(_, c)| c.value.is_finite())
            .collect();
        // The interval as a vertical line with caps, the IQM as a dot.
        let cap = 0.05;
        for (x, c) in &shown {
            let (x, c) = (*x, *c);
            for path in [
                vec![(x, c.lo), (x, c.hi)],
                vec![(x - cap, c.lo), (x + cap, c.lo)],
                vec![(x - cap, c.hi), (x + cap, c.hi)],
            ] {
                chart.draw_series(std::iter::once(PathElement::new(
                    path,
                    color.stroke_width(2),
                )))?;
            }
        }
        chart.draw_series(
            shown
                .iter()
                .map(|(x, c)| Circle::new((*x, c.value), 5, color.filled())),
        )?;
    }
    Ok(())
}
