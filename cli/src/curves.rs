//! `maca plot curves`: the training diagnostics of one or more runs, one panel per signal,
//! against environment steps (one colour per run, e.g. per seed).
//!
//! Panels: validation failure, validation return (with the flying-straight reference when
//! given), the critic's estimate Q(s0, mu(s0)) beside the discounted Monte-Carlo return of the
//! same episodes (over-estimation shows as the first above the second), mean |TD error|,
//! saturated actions, gradient norms, final lateral offset (fleeing shows as metres), and the
//! exploration noise. Columns are read by name from `metrics.csv`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::prelude::*;

use crate::args::PlotCurvesArgs;
use crate::plot::{FONT, register_font};

/// One run's `metrics.csv`, by column name.
#[derive(Debug)]
pub(crate) struct Curves {
    /// Label in the legend.
    pub(crate) label: String,
    columns: HashMap<String, Vec<f64>>,
}

impl Curves {
    /// Reads `run/metrics.csv`.
    pub(crate) fn load(run: &Path) -> Result<Self> {
        let path = run.join("metrics.csv");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {} (is it a `maca train` run?)", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .with_context(|| format!("{} is empty", path.display()))?
            .split(',')
            .map(str::to_owned)
            .collect();
        let mut columns: HashMap<String, Vec<f64>> =
            header.iter().map(|h| (h.clone(), Vec::new())).collect();
        for (k, line) in lines.enumerate() {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != header.len() {
                bail!(
                    "{} line {}: {} fields, the header has {}",
                    path.display(),
                    k + 2,
                    fields.len(),
                    header.len()
                );
            }
            for (h, f) in header.iter().zip(fields) {
                let v = f.trim().parse::<f64>().unwrap_or(f64::NAN);
                if let Some(c) = columns.get_mut(h) {
                    c.push(v);
                }
            }
        }
        Ok(Self {
            label: run.file_name().map_or_else(
                || run.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
            columns,
        })
    }

    /// A column, or an empty slice when the run's metrics.csv predates it.
    pub(crate) fn col(&self, name: &str) -> &[f64] {
        self.columns.get(name).map_or(&[], Vec::as_slice)
    }

    /// Rows.
    pub(crate) fn len(&self) -> usize {
        self.col("env_steps").len()
    }
}

/// A panel: title and the (column, scale, dashed) series it draws for every run.
struct Panel {
    title: &'static str,
    series: &'static [(&'static str, f64, bool)],
}

const PANELS: [Panel; 8] = [
    Panel {
        title: "validation failure % (no EAS)",
        series: &[("eval_failure_rate", 100.0, false)],
    },
    Panel {
        title: "validation return",
        series: &[("eval_return", 1.0, false)],
    },
    Panel {
        title: "Q(s0, mu(s0)) solid vs discounted MC return dashed",
        series: &[("eval_q_s0", 1.0, false), ("eval_mc_return", 1.0, true)],
    },
    Panel {
        title: "mean |TD error| (batch)",
        series: &[("td_abs", 1.0, false)],
    },
    Panel {
        title: "saturated |a| > 0.95: validation solid, batch dashed",
        series: &[
            ("eval_saturated", 1.0, false),
            ("batch_saturated", 1.0, true),
        ],
    },
    Panel {
        title: "gradient norm: critic solid, actor dashed",
        series: &[
            ("critic_grad_norm", 1.0, false),
            ("actor_grad_norm", 1.0, true),
        ],
    },
    Panel {
        title: "final lateral offset |y - y0| (m)",
        series: &[("eval_final_lateral_m", 1.0, false)],
    },
    Panel {
        title: "exploration noise (std of the added action noise)",
        series: &[("explore_sigma", 1.0, false)],
    },
];

fn palette(k: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    C[k % C.len()]
}

/// `maca plot curves`.
pub(crate) fn curves(args: &PlotCurvesArgs) -> Result<()> {
    if args.run.is_empty() {
        bail!("give at least one --run DIR (a `maca train` output directory)");
    }
    let runs: Vec<Curves> = args
        .run
        .iter()
        .map(|r| Curves::load(r))
        .collect::<Result<_>>()?;
    if runs.iter().all(|r| r.len() == 0) {
        bail!("no evaluation rows yet in the runs' metrics.csv");
    }
    let out: PathBuf = args.out.clone();
    draw(&runs, &out)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn draw(runs: &[Curves], out: &Path) -> Result<()> {
    register_font()?;
    let root = BitMapBackend::new(out, (1400, 1500)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.draw_text(
        &format!(
            "training diagnostics against env steps; runs: {}",
            runs.iter()
                .enumerate()
                .map(|(k, r)| format!("{} ({})", r.label, color_name(k)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        &(FONT, 18).into_font().color(&BLACK),
        (15, 12),
    )?;
    let areas = body.split_evenly((4, 2));
    let x_max = runs
        .iter()
        .flat_map(|r| r.col("env_steps").iter().copied())
        .filter(|x| x.is_finite())
        .fold(1.0f64, f64::max);
    for (panel, area) in PANELS.iter().zip(areas.iter()) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for r in runs {
            for (col, scale, _) in panel.series {
                for v in r.col(col) {
                    let v = v * scale;
                    if v.is_finite() {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
        }
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            (lo, hi) = (lo - 0.5, hi + 0.5);
        }
        let pad = 0.05 * (hi - lo);
        let mut chart = ChartBuilder::on(area)
            .caption(panel.title, (FONT, 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
            .label_style((FONT, 12))
            .draw()?;
        for (k, r) in runs.iter().enumerate() {
            let color = palette(k);
            let xs = r.col("env_steps");
            for (col, scale, dashed) in panel.series {
                let pts: Vec<(f64, f64)> = xs
                    .iter()
                    .zip(r.col(col))
                    .map(|(x, y)| (*x, y * scale))
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect();
                if *dashed {
                    chart.draw_series(DashedLineSeries::new(pts, 6, 4, color.stroke_width(2)))?;
                } else {
                    chart.draw_series(LineSeries::new(pts, color.stroke_width(2)))?;
                }
            }
        }
    }
    root.present()?;
    Ok(())
}

fn color_name(k: usize) -> &'static str {
    [
        "blue", "red", "green", "purple", "orange", "brown", "pink", "cyan",
    ][k % 8]
}
