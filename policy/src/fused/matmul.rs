//! The one place that calls the `gemm` crate: a matrix product over `f32` slices, with every
//! shape and bound checked before the (unsafe, pointer-based) call.

/// A read-only matrix view over a slice: element `(r, c)` is `data[r * row_stride + c *
/// col_stride]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> Mat<'a> {
    /// The row-major `[rows, cols]` matrix at the start of `data`.
    pub(crate) fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose (no copy).
    pub(crate) fn t(self) -> Self {
        Self {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    /// Rows `..top` and `top..` as two views (`0 < top < rows`).
    fn split_rows(self, top: usize) -> (Self, Self) {
        let first = Self { rows: top, ..self };
        let rest = Self {
            data: &self.data[top * self.row_stride..],
            rows: self.rows - top,
            ..self
        };
        (first, rest)
    }

    /// Whether every element lies inside `data`.
    fn in_bounds(&self) -> bool {
        if self.rows == 0 || self.cols == 0 {
            return true;
        }
        let last = (self.rows - 1).checked_mul(self.row_stride).and_then(|r| {
            (self.cols - 1)
                .checked_mul(self.col_stride)
                .and_then(|c| r.checked_add(c))
        });
        matches!(last, Some(last) if last < self.data.len())
            && isize::try_from(self.row_stride).is_ok()
            && isize::try_from(self.col_stride).is_ok()
    }
}

/// `dst = lhs * rhs` (or `dst += lhs * rhs` when `accumulate`), `dst` the row-major
/// `[lhs.rows, rhs.cols]` matrix at the start of the slice.
///
/// On a thread of a rayon pool of several threads (the fused trainer's `update_threads`
/// pool) the rows of `dst` are split between the pool's threads ([`product`]); anywhere
/// else it runs on the calling thread. Every output value is computed by the same code over
/// the same inner dimension in either case, so the split does not change a single bit (unit
/// test `splitting_the_rows_between_threads_changes_no_bit`).
///
/// # Panics
///
/// When the shapes disagree or a view reaches past its slice: a bug in the caller (the fused
/// networks derive every shape from their own layout), checked here because the product is
/// computed through raw pointers.
pub(crate) fn matmul(dst: &mut [f32], lhs: Mat<'_>, rhs: Mat<'_>, accumulate: bool) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(rhs.rows, k, "matmul: inner dimensions differ");
    assert!(
        lhs.in_bounds() && rhs.in_bounds(),
        "matmul: an operand reaches past its slice"
    );
    let len = m.saturating_mul(n);
    assert!(
        dst.len() >= len && isize::try_from(n).is_ok(),
        "matmul: destination too small"
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..len].fill(0.0);
        }
        return;
    }
    let parts = if rayon::current_thread_index().is_some() {
        rayon::current_num_threads()
    } else {
        1
    };
    product(&mut dst[..len], lhs, rhs, accumulate, parts);
}

/// Rows a product keeps at least per part when its rows are split between threads: below
/// this a part's gemm call costs more than the hand-over saves.
const MIN_ROWS_PER_PART: usize = 16;

/// [`matmul`] after its checks, the rows of `dst` split in two (recursively, for `parts`
/// threads) and the halves computed with `rayon::join`. `dst` is exactly `lhs.rows *
/// rhs.cols` values; the views are in bounds (checked by the caller, and a row range of an
/// in-bounds view is in bounds).
fn product(dst: &mut [f32], lhs: Mat<'_>, rhs: Mat<'_>, accumulate: bool, parts: usize) {
    let (m, n) = (lhs.rows, rhs.cols);
    if parts >= 2 && m >= 2 * MIN_ROWS_PER_PART {
        let top = m / 2;
        let (d_top, d_rest) = dst.split_at_mut(top * n);
        let (l_top, l_rest) = lhs.split_rows(top);
        let half = parts / 2;
        rayon::join(
            || product(d_top, l_top, rhs, accumulate, half),
            || product(d_rest, l_rest, rhs, accumulate, parts - half),
        );
        return;
    }
    debug_assert!(lhs.in_bounds() && rhs.in_bounds() && dst.len() == m * n);
    let k = lhs.cols;
    // Strides fit isize (checked in `in_bounds` and above).
    let s = |x: usize| x as isize;
    #[allow(unsafe_code)]
    // SAFETY: `dst` holds m * n elements, written at (i * n + j) for i < m, j < n; `matmul`
    // checked `lhs` and `rhs` to address only elements inside their slices for every (row,
    // col) of their shapes, and a part made by `split_rows` addresses a subset of its parent's
    // elements; lhs is m x k, rhs k x n. `dst` is borrowed mutably,
    // so it cannot alias the operands. f32 is one of the types gemm supports, so it does not
    // panic on the type. `Parallelism::None` runs on this thread only.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            s(n),
            accumulate,
            lhs.data.as_ptr(),
            s(lhs.col_stride),
            s(lhs.row_stride),
            rhs.data.as_ptr(),
            s(rhs.col_stride),
            s(rhs.row_stride),
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn products_and_transposes_match_the_definition() {
        let a: Vec<f32> = (0..6).map(|x| x as f32 - 2.0).collect(); // 2 x 3
        let b: Vec<f32> = (0..12).map(|x| 0.5 * x as f32 - 1.0).collect(); // 3 x 4
        let mut c = vec![0.0; 8];
        matmul(&mut c, Mat::new(&a, 2, 3), Mat::new(&b, 3, 4), false);
        assert_eq!(c, naive(&a, &b, 2, 3, 4));
        // Accumulating adds the product again.
        matmul(&mut c, Mat::new(&a, 2, 3), Mat::new(&b, 3, 4), true);
        let twice: Vec<f32> = naive(&a, &b, 2, 3, 4).iter().map(|x| 2.0 * x).collect();
        assert_eq!(c, twice);
        // (b^T a^T) = (a b)^T.
        let mut ct = vec![0.0; 8];
        matmul(
            &mut ct,
            Mat::new(&b, 3, 4).t(),
            Mat::new(&a, 2, 3).t(),
            false,
        );
        let ab = naive(&a, &b, 2, 3, 4);
        for i in 0..2 {
            for j in 0..4 {
                assert_eq!(ct[j * 2 + i], ab[i * 4 + j]);
            }
        }
    }

    /// A deterministic spread of values that exercises rounding (no exact sums).
    fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len as u32)
            .map(|i| {
                let x = i
                    .wrapping_mul(2_654_435_761)
                    .wrapping_add(seed.wrapping_mul(40_503));
                (x >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    }

    #[test]
    fn splitting_the_rows_between_threads_changes_no_bit() {
        // The fused networks' shapes: a 4U2O critic's first layer over a batch of 64, its
        // weight gradient (a transposed left operand), the second layer over the action
        // search's 1,280 rows, and a small product that is not split at all.
        let cases: [(usize, usize, usize, bool); 4] = [
            (64, 236, 256, false),
            (256, 64, 236, true),
            (1280, 256, 256, false),
            (20, 7, 5, false),
        ];
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for (m, k, n, transposed) in cases {
            let a = values(m * k, 1);
            let b = values(k * n, 2);
            let lhs = if transposed {
                Mat::new(&a, k, m).t()
            } else {
                Mat::new(&a, m, k)
            };
            let start = values(m * n, 3);
            for accumulate in [false, true] {
                let mut one = start.clone();
                matmul(&mut one, lhs, Mat::new(&b, k, n), accumulate);
                let mut two = start.clone();
                pool.install(|| {
                    assert_eq!(rayon::current_num_threads(), 2);
                    matmul(&mut two, lhs, Mat::new(&b, k, n), accumulate);
                });
                let same = one
                    .iter()
                    .zip(&two)
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(
                    same,
                    "{m} x {k} x {n}, accumulate {accumulate}: bits differ"
                );
                // And both are the product (to float rounding).
                let want = if transposed {
                    let mut at = vec![0.0; m * k];
                    for r in 0..k {
                        for c in 0..m {
                            at[c * k + r] = a[r * m + c];
                        }
                    }
                    naive(&at, &b, m, k, n)
                } else {
                    naive(&a, &b, m, k, n)
                };
                for (i, (got, w)) in two.iter().zip(&want).enumerate() {
                    let w = if accumulate { w + start[i] } else { *w };
                    assert!((got - w).abs() <= 1e-4 * (1.0 + w.abs()), "{got} vs {w}");
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "inner dimensions")]
    fn mismatched_shapes_are_caught_before_the_call() {
        let a = [0.0f32; 6];
        let mut c = [0.0f32; 4];
        matmul(&mut c, Mat::new(&a, 2, 3), Mat::new(&a, 2, 3), false);
    }
}
