//! The external-energy map of one UAV: how close each point is to the UAV's own contour.
//!
//! The contour through a UAV is the level set of the APF through its current field value
//! `z0`. Thresholding the field at `z0` gives a binary mask (1 where the field is higher);
//! smoothing that mask with a Gaussian turns its sharp boundary into a ramp a few metres
//! wide, and the magnitude of the ramp's gradient is a ridge that peaks on the contour and
//! vanishes away from it. A planned arc that scores high on this map runs along the contour,
//! around the obstacle rather than into it.
//!
//! The smoothing is separable (rows, then columns) with edge values replicated, and the
//! gradient uses central differences inside the grid and one-sided ones on its border. All
//! buffers are allocated once.

use super::field::Grid;

/// A normalised discrete Gaussian of standard deviation `sigma` cells, `2 radius + 1` taps.
pub fn gaussian_kernel(sigma: f64, radius: usize) -> Vec<f64> {
    let r = radius as isize;
    let mut k: Vec<f64> = (-r..=r)
        .map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    for v in &mut k {
        *v /= sum;
    }
    k
}

/// Smooths `src` (`width x height`, row-major) with the separable `kernel` into `dst`,
/// replicating edge values; `tmp` is scratch of the same size.
pub fn blur_separable(
    src: &[f64],
    width: usize,
    height: usize,
    kernel: &[f64],
    tmp: &mut [f64],
    dst: &mut [f64],
) {
    let r = kernel.len() / 2;
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    // Along x.
    for y in 0..height {
        let row = &src[y * width..(y + 1) * width];
        let out = &mut tmp[y * width..(y + 1) * width];
        for (x, o) in out.iter_mut().enumerate() {
            let mut acc = 0.0;
            if x >= r && x + r < width {
                for (k, &w) in kernel.iter().enumerate() {
                    acc += w * row[x + k - r];
                }
            } else {
                for (k, &w) in kernel.iter().enumerate() {
                    acc += w * row[clamp(x as isize + k as isize - r as isize, width)];
                }
            }
            *o = acc;
        }
    }
    // Along y: whole rows at a time, so the inner loop runs over contiguous memory.
    dst.fill(0.0);
    for y in 0..height {
        let out = &mut dst[y * width..(y + 1) * width];
        for (k, &w) in kernel.iter().enumerate() {
            let sy = clamp(y as isize + k as isize - r as isize, height);
            let row = &tmp[sy * width..(sy + 1) * width];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += w * v;
            }
        }
    }
}

/// Writes `|grad src|` into `dst`, per metre for cells of side `cell`.
pub fn gradient_magnitude(src: &[f64], width: usize, height: usize, cell: f64, dst: &mut [f64]) {
    let diff = |lo: f64, hi: f64, span: usize| (hi - lo) / (span as f64 * cell);
    for y in 0..height {
        let (ya, yb) = (y.saturating_sub(1), (y + 1).min(height - 1));
        for x in 0..width {
            let (xa, xb) = (x.saturating_sub(1), (x + 1).min(width - 1));
            let gx = if xb > xa {
                diff(src[y * width + xa], src[y * width + xb], xb - xa)
            } else {
                0.0
            };
            let gy = if yb > ya {
                diff(src[ya * width + x], src[yb * width + x], yb - ya)
            } else {
                0.0
            };
            dst[y * width + x] = (gx * gx + gy * gy).sqrt();
        }
    }
}

/// Builds external-energy maps on one grid shape, reusing its buffers.
#[derive(Debug, Clone)]
pub struct ContourEnergy {
    kernel: Vec<f64>,
    mask: Vec<f64>,
    tmp: Vec<f64>,
    smooth: Vec<f64>,
    energy: Grid,
}

impl ContourEnergy {
    /// For grids shaped like `like`, smoothing with a Gaussian of `sigma_m` metres (truncated
    /// at 3 sigma).
    pub fn new(like: &Grid, sigma_m: f64) -> Self {
        let sigma = sigma_m / like.cell();
        let radius = (3.0 * sigma).ceil().max(1.0) as usize;
        let n = like.width() * like.height();
        Self {
            kernel: gaussian_kernel(sigma, radius),
            mask: vec![0.0; n],
            tmp: vec![0.0; n],
            smooth: vec![0.0; n],
            energy: Grid::new(like.width(), like.height(), like.cell()),
        }
    }

    /// The smoothing kernel.
    pub fn kernel(&self) -> &[f64] {
        &self.kernel
    }

    /// The external energy of the contour of `field` at `level`: the gradient magnitude of
    /// the Gaussian-smoothed mask `[field > level]`.
    pub fn compute(&mut self, field: &Grid, level: f64) -> &Grid {
        let (w, h) = (field.width(), field.height());
        for (m, &v) in self.mask.iter_mut().zip(field.data()) {
            *m = if v > level { 1.0 } else { 0.0 };
        }
        blur_separable(
            &self.mask,
            w,
            h,
            &self.kernel,
            &mut self.tmp,
            &mut self.smooth,
        );
        gradient_magnitude(&self.smooth, w, h, field.cell(), self.energy.data_mut());
        &self.energy
    }

    /// The map of the last [`Self::compute`].
    pub fn energy(&self) -> &Grid {
        &self.energy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_of_sigma_sqrt2_matches_hand_computed_weights() {
        // w_k ~ exp(-k^2 / 4), k = -5..5; the sum is 1 + 2 (e^-0.25 + e^-1 + e^-2.25 + e^-4 +
        // e^-6.25) = 3.544651; w_0 = 0.282115, w_1 = e^-0.25 / 3.544651 = 0.219712.
        let k = gaussian_kernel(2f64.sqrt(), 5);
        assert_eq!(k.len(), 11);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((k[5] - 0.282_115_214_275_940_1).abs() < 1e-12);
        assert!((k[4] - 0.219_711_549_794_459_3).abs() < 1e-12);
        assert_eq!(k[4], k[6]);
    }

    #[test]
    fn smoothed_step_has_its_gradient_peak_on_the_edge() {
        // A 20 x 3 grid whose mask is 1 for x >= 10 (a vertical edge between cells 9 and 10).
        // With replicated edges the blur of a step is the blur of an infinite step, so cell x
        // holds B(x) = sum_{k >= 10 - x} w_k, and the central difference at x = 9 is
        // (B(10) - B(8)) / 2 = (w_0 + w_1) / 2 = (0.282115 + 0.219712) / 2 = 0.250913,
        // the same at x = 10, and it falls off on both sides.
        let (w, h) = (20, 3);
        let mut field = Grid::new(w, h, 1.0);
        for y in 0..h {
            for x in 10..w {
                field.data_mut()[y * w + x] = 2.0;
            }
        }
        let mut ce = ContourEnergy::new(&field, 2f64.sqrt());
        let e = ce.compute(&field, 1.0);
        let peak = 0.250_913_382_035_199_75;
        for y in 0..h {
            assert!((e.get(9, y) - peak).abs() < 1e-12, "{}", e.get(9, y));
            assert!((e.get(10, y) - peak).abs() < 1e-12);
            assert!(e.get(8, y) < e.get(9, y) && e.get(7, y) < e.get(8, y));
            assert!(e.get(11, y) < e.get(10, y));
        }
        // More than the kernel's radius (5) plus one cell from the edge the smoothed mask is
        // flat and the energy is exactly 0.
        assert_eq!(e.get(3, 1), 0.0);
        assert_eq!(e.get(16, 1), 0.0);
        // The level decides the contour: above every value the mask is empty, no energy.
        let e = ce.compute(&field, 5.0);
        assert!(e.data().iter().all(|&v| v == 0.0));
    }

    #[test]
    fn gradient_of_a_ramp_is_its_slope() {
        // f = 3 x + 4 y on a 4 x 4 grid of 2 m cells: |grad f| = 5 / 2 per metre everywhere,
        // the border's one-sided differences included.
        let (w, h) = (4, 4);
        let src: Vec<f64> = (0..w * h)
            .map(|i| 3.0 * (i % w) as f64 + 4.0 * (i / w) as f64)
            .collect();
        let mut dst = vec![0.0; w * h];
        gradient_magnitude(&src, w, h, 2.0, &mut dst);
        assert!(dst.iter().all(|&g| (g - 2.5).abs() < 1e-12), "{dst:?}");
    }
}
