//! [`Spread`]: the median, minimum and maximum every benchmark (and `maca reproduce`, and
//! `maca train --seeds`) reports over its repeats.

use serde::Serialize;

/// Median, minimum and maximum of repeated measurements (every benchmark's summary; the
/// median of an even count is the mean of the middle two, and of none NaN).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub(crate) struct Spread {
    /// Median of the repeats.
    pub(crate) median: f64,
    /// Smallest.
    pub(crate) min: f64,
    /// Largest.
    pub(crate) max: f64,
}

impl Spread {
    /// The spread of `xs`.
    pub(crate) fn of(mut xs: Vec<f64>) -> Self {
        xs.sort_by(f64::total_cmp);
        let n = xs.len();
        let median = match n {
            0 => f64::NAN,
            _ if n % 2 == 1 => xs[n / 2],
            _ => 0.5 * (xs[n / 2 - 1] + xs[n / 2]),
        };
        Self {
            median,
            min: xs.first().copied().unwrap_or(f64::NAN),
            max: xs.last().copied().unwrap_or(f64::NAN),
        }
    }

    /// Every value times `k`.
    pub(crate) fn scaled(self, k: f64) -> Self {
        Self {
            median: self.median * k,
            min: self.min * k,
            max: self.max * k,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Spread;

    /// The median of odd and even counts, and of none.
    #[test]
    fn spread_by_hand() {
        let s = Spread::of(vec![3.0, 1.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        assert_eq!(Spread::of(vec![4.0, 1.0, 2.0, 3.0]).median, 2.5);
        assert!(Spread::of(Vec::new()).median.is_nan());
        assert_eq!(Spread::of(vec![1.0, 2.0]).scaled(2.0).max, 4.0);
    }
}
