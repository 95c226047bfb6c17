//! The artificial potential field (APF) of E2Coop on a regular grid.
//!
//! Every source (an obstacle, or one past position of the swarm's virtual centre) adds a
//! bump that is flat inside its guard distance and decays with the inverse square of the
//! distance beyond it:
//!
//! `f(d) = I * ((d_g + 9.5) / (max(d, d_g) + 9.5))^2`
//!
//! which is `I * (max(d, d_g) + 9.5)^-2` normalised so that its peak is exactly `I`. The 9.5 m
//! softening keeps the decay gentle near the guard, so the level sets just outside it are
//! well separated on a 1 m grid.
//!
//! Grid cell `(ix, iy)` holds the field at its centre `((ix + 0.5) c, (iy + 0.5) c)` for a
//! cell size `c`; [`Grid::sample`] interpolates bilinearly between centres.

use nalgebra::Vector2;

/// Softening of the inverse-square decay, metres.
pub const APF_SOFTENING_M: f64 = 9.5;

/// Value at distance `d` of one source of peak `intensity` and guard distance `guard`.
#[inline]
pub fn apf_value(d: f64, intensity: f64, guard: f64) -> f64 {
    let r = (guard + APF_SOFTENING_M) / (d.max(guard) + APF_SOFTENING_M);
    intensity * r * r
}

/// One contribution to the field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Source {
    /// Centre, metres.
    pub pos: Vector2<f64>,
    /// Peak value (reached everywhere within `guard`).
    pub intensity: f64,
    /// Guard distance, metres: the field is flat inside it.
    pub guard: f64,
}

impl Source {
    /// This source's value at `p`.
    #[inline]
    pub fn value_at(&self, p: Vector2<f64>) -> f64 {
        apf_value((p - self.pos).norm(), self.intensity, self.guard)
    }
}

/// A row-major scalar grid over `[0, width * cell] x [0, height * cell]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    width: usize,
    height: usize,
    cell: f64,
    data: Vec<f64>,
}

impl Grid {
    /// A grid of `width x height` cells of side `cell` metres, all zero.
    pub fn new(width: usize, height: usize, cell: f64) -> Self {
        Self {
            width,
            height,
            cell,
            data: vec![0.0; width * height],
        }
    }

    /// Cells along x.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Cells along y.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Cell side, metres.
    pub fn cell(&self) -> f64 {
        self.cell
    }

    /// The values, row-major (`iy * width + ix`).
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// The values, row-major, for writing.
    pub fn data_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// Value of cell `(ix, iy)`.
    #[inline]
    pub fn get(&self, ix: usize, iy: usize) -> f64 {
        self.data[iy * self.width + ix]
    }

    /// Sets every value to `v`.
    pub fn fill(&mut self, v: f64) {
        self.data.fill(v);
    }

    /// Copies `other`'s values (same shape).
    pub fn copy_from(&mut self, other: &Grid) {
        self.data.copy_from_slice(&other.data);
    }

    /// Adds `source` to every cell.
    pub fn add_source(&mut self, source: &Source) {
        let c = self.cell;
        let w = self.width;
        for (iy, row) in self.data.chunks_exact_mut(w).enumerate() {
            let dy = (iy as f64 + 0.5) * c - source.pos.y;
            let dy2 = dy * dy;
            for (ix, v) in row.iter_mut().enumerate() {
                let dx = (ix as f64 + 0.5) * c - source.pos.x;
                *v += apf_value((dx * dx + dy2).sqrt(), source.intensity, source.guard);
            }
        }
    }

    /// Bilinear interpolation between cell centres at `(x, y)` metres. Inside the outer half
    /// cell the nearest edge value is used; outside the grid the value is 0.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> f64 {
        let (w, h) = (self.width, self.height);
        let extent_x = w as f64 * self.cell;
        let extent_y = h as f64 * self.cell;
        // `!(..)` also rejects NaN.
        if !(x >= 0.0 && x <= extent_x && y >= 0.0 && y <= extent_y) || w == 0 || h == 0 {
            return 0.0;
        }
        let gx = (x / self.cell - 0.5).clamp(0.0, (w - 1) as f64);
        let gy = (y / self.cell - 0.5).clamp(0.0, (h - 1) as f64);
        let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (gx - x0 as f64, gy - y0 as f64);
        let row0 = y0 * w;
        let row1 = y1 * w;
        let a = self.data[row0 + x0] + fx * (self.data[row0 + x1] - self.data[row0 + x0]);
        let b = self.data[row1 + x0] + fx * (self.data[row1 + x1] - self.data[row1 + x0]);
        a + fy * (b - a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_inside_the_guard_and_inverse_square_beyond() {
        let (i, g) = (100.0, 20.0);
        // At or inside the guard the value is the peak I.
        for d in [0.0, 5.0, 19.999, 20.0] {
            assert_eq!(apf_value(d, i, g), i, "d = {d}");
        }
        // d = 2 d_g + 9.5 = 49.5: ((20 + 9.5) / (49.5 + 9.5))^2 = (29.5 / 59)^2 = 1/4.
        assert!((apf_value(49.5, i, g) - 25.0).abs() < 1e-12);
        // d = 39.5: (29.5 / 49)^2 = 0.362453; times 100.
        assert!((apf_value(39.5, i, g) - 36.245_314_452_311_54).abs() < 1e-9);
        // Beyond the guard it is exactly I (d_g + 9.5)^2 (d + 9.5)^-2.
        for d in [21.0, 30.0, 80.0, 300.0] {
            let want = i * (g + 9.5f64).powi(2) * (d + 9.5f64).powi(-2);
            assert!((apf_value(d, i, g) - want).abs() < 1e-12, "d = {d}");
        }
        // Monotone decreasing beyond the guard.
        assert!(apf_value(30.0, i, g) > apf_value(31.0, i, g));
    }

    #[test]
    fn grid_cells_hold_the_field_at_their_centres() {
        let mut grid = Grid::new(10, 8, 1.0);
        let s = Source {
            pos: Vector2::new(2.5, 3.5),
            intensity: 4.0,
            guard: 1.0,
        };
        grid.add_source(&s);
        // Cell (2, 3) is centred on the source: the peak.
        assert_eq!(grid.get(2, 3), 4.0);
        // Cell (7, 3) is 5 m away: 4 (10.5 / 14.5)^2.
        let want = 4.0 * (10.5f64 / 14.5).powi(2);
        assert!((grid.get(7, 3) - want).abs() < 1e-12);
        // At a cell centre the bilinear sample is the cell value; halfway between two centres
        // it is their mean.
        assert!((grid.sample(7.5, 3.5) - want).abs() < 1e-12);
        let mid = 0.5 * (grid.get(4, 3) + grid.get(5, 3));
        assert!((grid.sample(5.0, 3.5) - mid).abs() < 1e-12);
        // Outside the grid: 0.
        assert_eq!(grid.sample(-0.1, 3.0), 0.0);
        assert_eq!(grid.sample(3.0, 8.1), 0.0);
        assert_eq!(grid.sample(f64::NAN, 3.0), 0.0);
    }
}
