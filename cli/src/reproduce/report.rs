//! The reproduction's report: `report.md` (the Fig. 5 tables beside the paper's numbers, the
//! Fig. 3 returns and gains, every cell), `report.json` (settings and cells) and one
//! learning-curve figure per scenario.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use maca_sim::metrics::EvalReport;

use super::paper::{PaperCell, paper, paper_gain_pct};
use super::stats::{bootstrap_gain_pct, bootstrap_mean, iqm, spread};
use super::{Cell, Settings};
use crate::method::Method;
use crate::table::Grid;

/// The cells of one scenario and method.
fn select<'a>(cells: &'a [Cell], scenario: &str, m: Method) -> Vec<&'a Cell> {
    cells
        .iter()
        .filter(|c| c.scenario == scenario && c.method == m)
        .collect()
}

/// A Fig. 5 row of ours: (label, paper row, method, which report).
type RowSpec = (
    &'static str,
    Option<&'static str>,
    Method,
    fn(&Cell) -> Option<&EvalReport>,
);

/// A Fig. 5 table: title, our value, the paper's value, digits.
type TableSpec = (
    &'static str,
    fn(&EvalReport) -> f64,
    fn(&PaperCell) -> f64,
    usize,
);

/// A Fig. 3 measure of one cell: a return, or `None` where the cell has none.
type Measure = fn(&Cell) -> Option<f64>;

/// The title of the authors' per-step failure rate table: it must not read as ours.
const AUTHORS_RATE_TITLE: &str = "Authors' per-step failure rate % (their formula; NOT per episode, not comparable with the above)";

/// The rows of every Fig. 5 table, in order.
fn row_specs() -> Vec<RowSpec> {
    vec![
        ("E2Coop", Some("e2coop"), Method::E2coop, |c| {
            Some(&c.no_eas)
        }),
        ("Shapley", Some("shapley"), Method::Shapley, |c| {
            Some(&c.no_eas)
        }),
        ("COMA", Some("coma"), Method::Coma, |c| Some(&c.no_eas)),
        ("none (no baseline)", None, Method::None, |c| {
            Some(&c.no_eas)
        }),
        ("MACA (no EAS)", Some("maca-no-eas"), Method::Maca, |c| {
            Some(&c.no_eas)
        }),
        ("MACA (EAS)", Some("maca-eas"), Method::Maca, |c| {
            c.with_eas.as_ref()
        }),
        ("dpg (no EAS)", None, Method::Dpg, |c| Some(&c.no_eas)),
        ("dpg (EAS)", None, Method::Dpg, |c| c.with_eas.as_ref()),
    ]
}

/// The Fig. 5 tables: one per measure of the paper's table.
fn table_specs() -> [TableSpec; 8] {
    [
        (
            "Failure rate % (per episode, ours: the headline)",
            |r| 100.0 * r.failure_rate,
            |p| p.failure_pct,
            0,
        ),
        (
            // docs/model.md, Metrics: the formula of the authors' code, beside ours.
            AUTHORS_RATE_TITLE,
            |r| r.authors_failure_rate.map_or(f64::NAN, |x| 100.0 * x),
            |p| p.failure_pct,
            1,
        ),
        (
            "UAVs safe % (UAVs in no collision; ours, not in the paper's table)",
            |r| r.per_uav_safety.map_or(f64::NAN, |x| 100.0 * x),
            |_| f64::NAN,
            1,
        ),
        (
            // Not in the paper's table: without it a policy that flees its lane (no
            // collision, a return far below flying straight) reads as the safest.
            "Mean test return (ours; not in the paper's table)",
            |r| r.mean_return,
            |_| f64::NAN,
            1,
        ),
        (
            "Mean min. UAV-obstacle distance d_obs (m)",
            |r| r.min_dist_obstacle.mean,
            |p| p.d_obs,
            1,
        ),
        (
            "Mean min. UAV-UAV distance d_v2v (m)",
            |r| r.min_dist_uav.map_or(f64::NAN, |d| d.mean),
            |p| p.d_v2v,
            1,
        ),
        (
            "Energy per UAV per episode (kJ, our model)",
            |r| r.energy_kj.mean,
            |p| p.energy_kj,
            3,
        ),
        (
            "Response time per control step, whole swarm (ms)",
            |r| 1e3 * r.response_time_s.per_step,
            |p| 1e3 * p.response_s,
            2,
        ),
    ]
}

/// Writes `report.md`, `report.json` and the curve figures into `out`; returns the markdown.
pub(super) fn write_report(out: &Path, s: &Settings, cells: &[Cell]) -> Result<String> {
    let md = report_md(s, cells)?;
    fs::write(out.join("report.md"), &md)?;
    maca_learner::driver::write_json_atomically(&out.join("report.json"), &report_json(s, cells))?;
    draw_curves(out, s, cells)?;
    let png = out.join("fig5.png");
    crate::table::draw(&fig5_grids(s, cells), &fig5_caption(s), &png)
        .with_context(|| format!("drawing {}", png.display()))?;
    Ok(md)
}

/// The line above the Fig. 5 picture.
pub(crate) fn fig5_caption(s: &Settings) -> String {
    format!(
        "Fig. 5, reproduced: {} seed(s), {:.0} s per cell, actor update {}; median [min, max] over seeds (paper in parentheses)",
        s.seeds, s.budget_s, s.actor_update
    )
}

/// `curves-SCENARIO.png` for every scenario with a learned method's run.
fn draw_curves(out: &Path, s: &Settings, cells: &[Cell]) -> Result<()> {
    for name in &s.scenarios {
        let groups: Vec<(String, Vec<PathBuf>)> = s
            .methods
            .iter()
            .filter(|m| **m != Method::E2coop)
            .map(|m| {
                let runs = select(cells, name, *m)
                    .iter()
                    .filter_map(|c| c.seed)
                    .map(|seed| out.join(name).join(m.name()).join(format!("seed-{seed}")))
                    .collect();
                (m.name().to_owned(), runs)
            })
            .filter(|(_, runs): &(String, Vec<PathBuf>)| !runs.is_empty())
            .collect();
        if !groups.is_empty() {
            let png = out.join(format!("curves-{name}.png"));
            crate::curves::draw_bands(&groups, name, &png)
                .with_context(|| format!("drawing {}", png.display()))?;
        }
    }
    Ok(())
}

/// The notes that end the report.
const NOTES: &str = "\nNotes on the paper's cells (docs/model.md, The paper's numbers): COMA 3U1O repeats COMA 2U1O (its d_v2v exceeds \
         the largest possible spacing of 3 UAVs); two 2U1O failure rates are blank in one copy of \
         the table; MACA's response time is printed lower with EAS than without.\n";

/// `report.md`: what was run, the Fig. 5 tables, the Fig. 3 comparison, the cells, the notes.
fn report_md(s: &Settings, cells: &[Cell]) -> Result<String> {
    let mut md = String::new();
    preamble(&mut md, s, cells)?;
    fig5_section(&mut md, s, cells)?;
    fig3_section(&mut md, s, cells)?;
    cells_section(&mut md, cells)?;
    md.push_str(NOTES);
    Ok(md)
}

/// The title and the paragraph on what was run.
fn preamble(md: &mut String, s: &Settings, cells: &[Cell]) -> std::fmt::Result {
    let total: f64 = cells.iter().map(|c| c.wall_s).sum();
    writeln!(
        md,
        "# Reproduction of the MACA paper's comparison\n\nScenarios {}; methods {}; {} seed(s) per \
         learned method; {:.0} s of training per cell (actor update `{}` for maca/coma/shapley/none, \
         `dpg` for the dpg column); {} test episodes (seeds 0..{}) per evaluation; {} cells, {:.1} h \
         of cell time{}.\n",
        s.scenarios.join(", "),
        s.methods
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(", "),
        s.seeds,
        s.budget_s,
        s.actor_update,
        s.episodes,
        s.episodes.saturating_sub(1),
        cells.len(),
        total / 3600.0,
        match cells.iter().map(|c| c.jobs).max() {
            Some(j) if j > 1 => format!(
                " (up to {j} cells ran at once, sharing the machine: the column \"at once\" of \
                 the cell table says how many ran beside each)"
            ),
            _ => String::new(),
        }
    )
}

/// The Fig. 5 tables with the paragraph that explains them.
fn fig5_section(md: &mut String, s: &Settings, cells: &[Cell]) -> std::fmt::Result {
    md.push_str(
        "Learned methods: the kept best policy of each run (chosen on validation seeds), median \
         [min, max] over seeds. Paper values (docs/model.md, The paper's numbers) in parentheses; `?` marks cells the paper \
         prints inconsistently. Energy is our model (docs/model.md, Energy model), not the paper's; E2Coop's includes \
         2 W of radio per UAV. The return table is ours: a failure rate means little without it (a \
         policy that leaves its lane for good collides with nothing and earns far less than flying \
         straight). The failure rate is ours, per episode, and the headline. The authors' per-step \
         rate is the formula of their public code (docs/model.md, Metrics): collided episodes / \
         (steps without a collision that began with a UAV within 2 d_obs of an obstacle + 1), \
         over all test episodes. It is not a per-episode rate and is far lower for the same \
         episodes; the paper's failure column stands beside it too, since the paper does not say \
         which of the two it printed. UAVs safe: the share of the UAVs of all test episodes that \
         were in no collision.\n\n",
    );
    for g in fig5_grids(s, cells) {
        md.push_str(&g.markdown());
    }
    Ok(())
}

/// The Fig. 5 tables (`report.md` and `fig5.png` both draw these).
pub(crate) fn fig5_grids(s: &Settings, cells: &[Cell]) -> Vec<Grid> {
    let specs = row_specs();
    table_specs()
        .into_iter()
        .map(|table| fig5_grid(s, cells, &specs, table))
        .collect()
}

/// One Fig. 5 table: a row per method that was run, a column per scenario, the median
/// [min, max] over seeds with the paper's value in parentheses.
fn fig5_grid(
    s: &Settings,
    cells: &[Cell],
    specs: &[RowSpec],
    (title, ours, theirs, digits): TableSpec,
) -> Grid {
    let mut header = vec!["method".to_owned()];
    header.extend(s.scenarios.iter().cloned());
    let mut rows = Vec::new();
    for (label, prow, method, pick) in specs {
        if !s.methods.contains(method) {
            continue;
        }
        let mut row = vec![(*label).to_owned()];
        for name in &s.scenarios {
            let xs: Vec<f64> = select(cells, name, *method)
                .iter()
                .filter_map(|c| pick(c))
                .map(ours)
                .collect();
            let p = prow.and_then(|r| paper(r, name));
            let pt = p
                .filter(|p| theirs(p).is_finite())
                .map_or(String::new(), |p| {
                    let q = if p.caution { "?" } else { "" };
                    format!(" ({:.digits$}{q})", theirs(&p))
                });
            row.push(format!("{}{pt}", spread(&xs, digits)));
        }
        rows.push(row);
    }
    Grid {
        title: title.to_owned(),
        header,
        rows,
    }
}

/// Fig. 3: returns with confidence intervals, and MACA's gain over each other method.
fn fig3_section(md: &mut String, s: &Settings, cells: &[Cell]) -> std::fmt::Result {
    md.push_str(
        "## Fig. 3: returns, and MACA's gain over the other methods\n\nMean over seeds with a \
         percentile-bootstrap 95 % interval (10,000 resamples; with 3 seeds the interval is \
         crude). *Training return*: mean episodic return of the training episodes over the last \
         10 % of each run (as the paper's Fig. 3, with exploration noise). *Test return*: the last policy, \
         greedy, on the test seeds without EAS.\n\n",
    );
    for (what, get) in [
        (
            "training return, last 10 %",
            (|c: &Cell| c.train_return_last10) as Measure,
        ),
        ("test return of the last policy", |c: &Cell| {
            c.last.as_ref().map(|r| r.mean_return)
        }),
    ] {
        fig3_table(md, s, cells, what, get)?;
    }
    Ok(())
}

/// One Fig. 3 table of `get`: a row per scenario and learned method with its mean [95 % CI]
/// (and IQM with 5 or more seeds), MACA's gain over it and the paper's gain.
fn fig3_table(
    md: &mut String,
    s: &Settings,
    cells: &[Cell],
    what: &str,
    get: Measure,
) -> std::fmt::Result {
    let learned: Vec<Method> = s
        .methods
        .iter()
        .copied()
        .filter(|m| *m != Method::E2coop)
        .collect();
    writeln!(md, "### {what}\n")?;
    let iqm_col = s.seeds >= 5;
    writeln!(
        md,
        "| scenario | method | mean [95 % CI] |{} MACA's gain over it % [95 % CI] | paper's gain % |",
        if iqm_col { " IQM |" } else { "" }
    )?;
    writeln!(
        md,
        "|---|---|---|{}---|---|",
        if iqm_col { "---|" } else { "" }
    )?;
    for (k, name) in s.scenarios.iter().enumerate() {
        let vals = |m: Method| -> Vec<f64> {
            select(cells, name, m)
                .iter()
                .filter_map(|c| get(c))
                .filter(|x| x.is_finite())
                .collect()
        };
        let maca = vals(Method::Maca);
        for (j, &m) in learned.iter().enumerate() {
            let xs = vals(m);
            let ci = bootstrap_mean(&xs, (k * 16 + j) as u64);
            let gain = if m == Method::Maca || maca.is_empty() {
                "-".to_owned()
            } else {
                bootstrap_gain_pct(&maca, &xs, (k * 16 + j + 100) as u64).text("")
            };
            let iqm_cell = if iqm_col {
                format!(
                    " {} |",
                    iqm(&xs).map_or("-".to_owned(), |v| format!("{v:+.1}"))
                )
            } else {
                String::new()
            };
            writeln!(
                md,
                "| {name} | {} | {} |{iqm_cell} {gain} | {} |",
                m.name(),
                ci.text(""),
                paper_gain(m, name)
            )?;
        }
    }
    md.push('\n');
    Ok(())
}

/// The paper's gain of MACA over `m` in `scenario` (printed beside COMA and Shapley only).
fn paper_gain(m: Method, scenario: &str) -> String {
    match m {
        Method::Coma | Method::Shapley => paper_gain_pct(scenario).map_or("-".to_owned(), |g| {
            format!("+{g:.2} (over the better of the two)")
        }),
        _ => "-".to_owned(),
    }
}

/// The table of every cell: steps, updates, wall time, and the best, best + EAS and last
/// policies' failure rate and return.
fn cells_section(md: &mut String, cells: &[Cell]) -> std::fmt::Result {
    md.push_str("## Cells\n\n| scenario | method | seed | env steps | updates | wall (s) | at once | best: failure % / return | best: authors' per-step % | best + EAS: failure % | last: failure % / return |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for c in cells {
        let last = c.last.as_ref().map_or("-".to_owned(), |r| {
            format!("{:.0} / {:+.1}", 100.0 * r.failure_rate, r.mean_return)
        });
        let eas = c
            .with_eas
            .as_ref()
            .map_or("-".to_owned(), |r| format!("{:.0}", 100.0 * r.failure_rate));
        let authors = c
            .no_eas
            .authors_failure_rate
            .map_or("-".to_owned(), |x| format!("{:.1}", 100.0 * x));
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.0} | {} | {:.0} / {:+.1} | {authors} | {eas} | {last} |",
            c.scenario,
            c.method.name(),
            c.seed.map_or("-".to_owned(), |s| s.to_string()),
            c.env_steps,
            c.updates,
            c.wall_s,
            c.jobs,
            100.0 * c.no_eas.failure_rate,
            c.no_eas.mean_return,
        )?;
    }
    Ok(())
}

/// `report.json`: the settings and every cell.
pub(super) fn report_json(s: &Settings, cells: &[Cell]) -> serde_json::Value {
    serde_json::json!({ "settings": s, "cells": cells })
}
