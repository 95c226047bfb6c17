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
use crate::style::{FONT, palette, register_font};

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
            // Columns are only ever appended: a run resumed by a newer version writes rows
            // longer than its old header, whose extra trailing fields are left out here.
            if fields.len() < header.len() {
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

/// A panel of `maca plot curves` or of the reproduction's curves: x from 0 to `x_max` (labelled
/// in thousands when it counts env `steps`), y over `(lo, hi)` padded by 5 % (0..1 when
/// nothing finite was seen, a unit around a constant), with its caption and grid drawn.
fn panel_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    caption: &str,
    x_max: f64,
    (mut lo, mut hi): (f64, f64),
    steps: bool,
) -> Result<
    ChartContext<
        'a,
        BitMapBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
> {
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 16))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|x| {
            if steps {
                format!("{:.0}k", x / 1000.0)
            } else {
                format!("{x:.0}")
            }
        })
        .label_style((FONT, 12))
        .draw()?;
    Ok(chart)
}

/// The diagnostics panels of `runs` as one PNG at `out`.
pub(crate) fn draw(runs: &[Curves], out: &Path) -> Result<()> {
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
        let mut chart = panel_chart(area, panel.title, x_max, (lo, hi), true)?;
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

/// The name of [`palette`]'s colour `k`, for the figures' titles.
fn color_name(k: usize) -> &'static str {
    [
        "blue", "red", "green", "purple", "orange", "brown", "pink", "cyan",
    ][k % 8]
}

/// Linear interpolation of the points `(xs, ys)` (xs increasing) at `x`; `None` outside.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> Option<f64> {
    let pts: Vec<(f64, f64)> = xs
        .iter()
        .zip(ys)
        .map(|(a, b)| (*a, *b))
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .collect();
    let first = pts.first()?;
    if x < first.0 {
        return None;
    }
    for w in pts.windows(2) {
        let ((x0, y0), (x1, y1)) = (w[0], w[1]);
        if x >= x0 && x <= x1 {
            let t = if x1 > x0 { (x - x0) / (x1 - x0) } else { 0.0 };
            return Some(y0 + t * (y1 - y0));
        }
    }
    let last = pts.last()?;
    (x == last.0).then_some(last.1)
}

/// Mean of `xs` and a percentile-bootstrap 95 % interval of it (seeded).
fn mean_band(xs: &[f64], rng: &mut rand::rngs::StdRng) -> (f64, f64, f64) {
    use rand::Rng;
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, mean, mean);
    }
    let mut m: Vec<f64> = (0..1000)
        .map(|_| (0..n).map(|_| xs[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    m.sort_by(f64::total_cmp);
    (mean, m[25], m[974])
}

/// One method's curve on a common grid: (x, mean, lo, hi) where every seed has data.
fn banded(runs: &[Curves], x_col: &str, y_col: &str, scale: f64) -> Vec<(f64, f64, f64, f64)> {
    use rand::SeedableRng;
    let end = runs
        .iter()
        .map(|r| {
            r.col(x_col)
                .iter()
                .copied()
                .filter(|x| x.is_finite())
                .fold(0.0, f64::max)
        })
        .fold(f64::INFINITY, f64::min);
    if !end.is_finite() || end <= 0.0 {
        return Vec::new();
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    (0..=80)
        .filter_map(|k| {
            let x = end * f64::from(k) / 80.0;
            let ys: Option<Vec<f64>> = runs
                .iter()
                .map(|r| interpolate(r.col(x_col), r.col(y_col), x).map(|y| y * scale))
                .collect();
            let ys = ys?;
            let (m, lo, hi) = mean_band(&ys, &mut rng);
            Some((x, m, lo, hi))
        })
        .collect()
}

/// A panel of the reproduction's learning curves: caption, x column, y column, y scale.
type BandPanel = (&'static str, &'static str, &'static str, f64);

/// The four panels of [`draw_bands`]: return and failure against env steps and wall time.
const BAND_PANELS: [BandPanel; 4] = [
    ("return against env steps", "env_steps", "eval_return", 1.0),
    (
        "failure % against env steps",
        "env_steps",
        "eval_failure_rate",
        100.0,
    ),
    ("return against wall time (s)", "wall_s", "eval_return", 1.0),
    (
        "failure % against wall time (s)",
        "wall_s",
        "eval_failure_rate",
        100.0,
    ),
];

/// The learning curves of several methods (Fig. 3 style): validation return and failure
/// against environment steps and wall time, one line per method (the mean over its seeds'
/// runs) with a shaded bootstrap 95 % band of that mean. `groups` are (method, run
/// directories).
pub(crate) fn draw_bands(groups: &[(String, Vec<PathBuf>)], title: &str, out: &Path) -> Result<()> {
    let loaded = load_groups(groups);
    if loaded.is_empty() {
        bail!("no evaluation rows in any run's metrics.csv");
    }
    register_font()?;
    let root = BitMapBackend::new(out, (1400, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.draw_text(
        &format!(
            "{title}: validation (no EAS) per method, mean over seeds with a bootstrap 95 % band; {}",
            loaded
                .iter()
                .enumerate()
                .map(|(k, (n, r))| format!("{n} ({}, {} seeds)", color_name(k), r.len()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        &(FONT, 16).into_font().color(&BLACK),
        (15, 12),
    )?;
    let areas = body.split_evenly((2, 2));
    for (panel, area) in BAND_PANELS.iter().zip(areas.iter()) {
        draw_band_panel(area, panel, &loaded)?;
    }
    root.present()?;
    Ok(())
}

/// The runs of every group that have evaluation rows (a group without any is left out).
fn load_groups(groups: &[(String, Vec<PathBuf>)]) -> Vec<(String, Vec<Curves>)> {
    groups
        .iter()
        .map(|(name, dirs)| {
            let runs = dirs
                .iter()
                .filter_map(|d| Curves::load(d).ok())
                .filter(|c| c.len() > 0)
                .collect();
            (name.clone(), runs)
        })
        .filter(|(_, runs): &(String, Vec<Curves>)| !runs.is_empty())
        .collect()
}

/// One panel of [`draw_bands`]: per method its mean line over a shaded band.
fn draw_band_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    (caption, x_col, y_col, scale): &BandPanel,
    loaded: &[(String, Vec<Curves>)],
) -> Result<()> {
    let lines: Vec<Vec<(f64, f64, f64, f64)>> = loaded
        .iter()
        .map(|(_, runs)| banded(runs, x_col, y_col, *scale))
        .collect();
    let x_max = lines.iter().flatten().map(|p| p.0).fold(1.0f64, f64::max);
    let (lo, hi) = lines
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.2), hi.max(p.3))
        });
    let mut chart = panel_chart(area, caption, x_max, (lo, hi), *x_col == "env_steps")?;
    for (k, pts) in lines.iter().enumerate() {
        let color = palette(k);
        if pts.len() >= 2 {
            let band: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (p.0, p.3))
                .chain(pts.iter().rev().map(|p| (p.0, p.2)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.18).filled(),
            )))?;
        }
        chart.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            color.stroke_width(2),
        ))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::interpolate;

    #[test]
    fn interpolation_is_linear_inside_and_undefined_outside() {
        let (xs, ys) = ([0.0, 10.0, 20.0], [0.0, 100.0, 50.0]);
        assert_eq!(interpolate(&xs, &ys, 5.0), Some(50.0));
        assert_eq!(interpolate(&xs, &ys, 15.0), Some(75.0));
        assert_eq!(interpolate(&xs, &ys, 20.0), Some(50.0));
        assert_eq!(interpolate(&xs, &ys, 21.0), None);
        assert_eq!(interpolate(&[5.0, 10.0], &[1.0, 2.0], 1.0), None);
    }
}
