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
/// `[lhs.rows, rhs.cols]` matrix at the start of the slice; one thread.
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
    // Strides fit isize (checked in `in_bounds` and above).
    let s = |x: usize| x as isize;
    #[allow(unsafe_code)]
    // SAFETY: `dst` holds at least m * n elements, written at (i * n + j) for i < m, j < n;
    // `lhs` and `rhs` were checked above to address only elements inside their slices for
    // every (row, col) of their shapes, and lhs is m x k, rhs k x n. `dst` is borrowed mutably,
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

    #[test]
    #[should_panic(expected = "inner dimensions")]
    fn mismatched_shapes_are_caught_before_the_call() {
        let a = [0.0f32; 6];
        let mut c = [0.0f32; 4];
        matmul(&mut c, Mat::new(&a, 2, 3), Mat::new(&a, 2, 3), false);
    }
}
