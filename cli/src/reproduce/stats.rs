//! The report's statistics: means over seeds with percentile-bootstrap 95 % intervals, the
//! interquartile mean, and the median [min, max] of the Fig. 5 cells.

use maca_sim::rng::SeedRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// Mean of `xs`.
fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len().max(1) as f64
}

/// Interquartile mean: the mean of the middle half (for 5 or more values).
pub(super) fn iqm(xs: &[f64]) -> Option<f64> {
    if xs.len() < 5 {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let q = v.len() / 4;
    Some(mean(&v[q..v.len() - q]))
}

/// A statistic with its bootstrap 95 % confidence interval.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Ci {
    /// The statistic.
    pub(crate) value: f64,
    /// The 2.5 percentile of its bootstrap replicates.
    pub(crate) lo: f64,
    /// The 97.5 percentile.
    pub(crate) hi: f64,
}

impl Ci {
    /// No data: every field NaN (printed as a dash).
    const NONE: Ci = Ci {
        value: f64::NAN,
        lo: f64::NAN,
        hi: f64::NAN,
    };

    /// `value` with the 2.5 and 97.5 percentiles of its bootstrap replicates.
    fn from_replicates(value: f64, mut replicates: Vec<f64>) -> Ci {
        replicates.sort_by(f64::total_cmp);
        Ci {
            value,
            lo: percentile(&replicates, 0.025),
            hi: percentile(&replicates, 0.975),
        }
    }

    /// `value [lo, hi]` with signs and one decimal, or a dash without an interval.
    pub(super) fn text(&self, unit: &str) -> String {
        if self.lo.is_finite() && self.hi.is_finite() {
            format!(
                "{:+.1}{unit} [{:+.1}, {:+.1}]",
                self.value, self.lo, self.hi
            )
        } else {
            "-".to_owned()
        }
    }
}

/// Resamples of the bootstrap.
const BOOTSTRAP: usize = 10_000;

/// The `p` quantile of `sorted` (nearest rank; NaN when empty).
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// The mean of one bootstrap resample of `xs` (drawn with replacement).
fn resample_mean(xs: &[f64], rng: &mut SeedRng) -> f64 {
    (0..xs.len())
        .map(|_| xs[rng.random_range(0..xs.len())])
        .sum::<f64>()
        / xs.len() as f64
}

/// The mean of `xs` with a percentile-bootstrap 95 % interval (seeded: the report is
/// reproducible).
pub(super) fn bootstrap_mean(xs: &[f64], seed: u64) -> Ci {
    if xs.is_empty() {
        return Ci::NONE;
    }
    let mut rng = SeedRng::seed_from_u64(seed);
    let m = (0..BOOTSTRAP)
        .map(|_| resample_mean(xs, &mut rng))
        .collect();
    Ci::from_replicates(mean(xs), m)
}

/// The interquartile mean of any number of values: the mean after dropping the lowest and
/// the highest `n / 4` (rliable's IQM, a 25 % trimmed mean; the plain mean below 4 values).
fn trimmed_iqm(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let q = v.len() / 4;
    mean(&v[q..v.len() - q])
}

/// The interquartile mean of `xs` (any number of values, [`trimmed_iqm`]) with a
/// percentile-bootstrap 95 % interval over the values (seeded).
pub(crate) fn bootstrap_iqm(xs: &[f64], seed: u64) -> Ci {
    if xs.is_empty() {
        return Ci::NONE;
    }
    let mut rng = SeedRng::seed_from_u64(seed);
    let mut sample = vec![0.0; xs.len()];
    let m = (0..BOOTSTRAP)
        .map(|_| {
            for x in &mut sample {
                *x = xs[rng.random_range(0..xs.len())];
            }
            trimmed_iqm(&sample)
        })
        .collect();
    Ci::from_replicates(trimmed_iqm(xs), m)
}

/// `100 (mean(a) - mean(b)) / |mean(b)|` with a bootstrap 95 % interval (seeds resampled
/// independently in each group).
pub(super) fn bootstrap_gain_pct(a: &[f64], b: &[f64], seed: u64) -> Ci {
    let gain = |ma: f64, mb: f64| 100.0 * (ma - mb) / mb.abs().max(1e-9);
    if a.is_empty() || b.is_empty() {
        return Ci::NONE;
    }
    let mut rng = SeedRng::seed_from_u64(seed);
    let g = (0..BOOTSTRAP)
        .map(|_| gain(resample_mean(a, &mut rng), resample_mean(b, &mut rng)))
        .collect();
    Ci::from_replicates(gain(mean(a), mean(b)), g)
}

/// Median, min and max of `xs` as "m [lo, hi]" (just "m" for one value).
pub(super) fn spread(xs: &[f64], digits: usize) -> String {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let (n, s) = (v.len(), crate::bench::Spread::of(v));
    match n {
        0 => "-".to_owned(),
        1 => format!("{:.digits$}", s.median),
        _ => format!(
            "{:.digits$} [{:.digits$}, {:.digits$}]",
            s.median, s.min, s.max
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_is_the_mean_of_the_middle_half() {
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0]), None);
        // 8 values: drop 2 at each end -> mean of 3, 4, 5, 6.
        let v = [8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0];
        assert_eq!(iqm(&v), Some(4.5));
    }

    #[test]
    fn bootstrap_interval_brackets_the_mean_and_collapses_for_constant_data() {
        let c = bootstrap_mean(&[2.0, 2.0, 2.0], 0);
        assert_eq!((c.value, c.lo, c.hi), (2.0, 2.0, 2.0));
        let c = bootstrap_mean(&[0.0, 10.0, 20.0], 0);
        assert_eq!(c.value, 10.0);
        // Resampled means of 3 values lie in [0, 20]; the 95 % interval is inside and
        // around 10.
        assert!(
            c.lo >= 0.0 && c.lo < 10.0 && c.hi > 10.0 && c.hi <= 20.0,
            "{c:?}"
        );
        // Reproducible.
        let d = bootstrap_mean(&[0.0, 10.0, 20.0], 0);
        assert_eq!((c.lo, c.hi), (d.lo, d.hi));
    }

    #[test]
    fn the_bootstrapped_iqm_trims_a_quarter_at_each_end() {
        // 4 values: drop 1 at each end -> mean of 2 and 3; an outlier does not move it.
        assert_eq!(bootstrap_iqm(&[1.0, 2.0, 3.0, 100.0], 0).value, 2.5);
        // Below 4 values it is the mean.
        assert_eq!(bootstrap_iqm(&[0.0, 10.0, 20.0], 0).value, 10.0);
        let c = bootstrap_iqm(&[0.0, 10.0, 20.0], 1);
        assert!(
            c.lo >= 0.0 && c.lo < 10.0 && c.hi > 10.0 && c.hi <= 20.0,
            "{c:?}"
        );
        let c = bootstrap_iqm(&[5.0, 5.0, 5.0], 0);
        assert_eq!((c.value, c.lo, c.hi), (5.0, 5.0, 5.0));
        assert!(bootstrap_iqm(&[], 0).value.is_nan());
    }

    #[test]
    fn gain_is_relative_to_the_other_methods_magnitude() {
        // MACA 120 vs 100: +20 %; vs -50: (120 + 50) / 50 = +340 %.
        assert!((bootstrap_gain_pct(&[120.0], &[100.0], 0).value - 20.0).abs() < 1e-9);
        assert!((bootstrap_gain_pct(&[120.0], &[-50.0], 0).value - 340.0).abs() < 1e-9);
    }
}
