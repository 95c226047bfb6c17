//! Where a scenario places its swarm at spawn: the [`Formation`] (the paper's circle or the
//! `swarm-N` family's lattice), the spawn points it gives, the lattice's shape, and the mirror
//! symmetry of the spawn that the learner's mirrored replay relies on.

use serde::{Deserialize, Serialize};

use super::{Scenario, Sides};

/// How the swarm is placed at spawn.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Formation {
    /// The paper's: evenly spaced on a circle of radius `spawn_radius` around `spawn_center`,
    /// UAV k at -90 deg + 360 deg * k / N.
    #[default]
    Circle,
    /// A square-ish lattice centred on `spawn_center`: `cols = ceil(sqrt N)` columns and
    /// `rows = ceil(N / cols)` rows, `spacing` metres apart along x and y. UAV k sits in row
    /// `k / cols` (rows counted upwards from the bottom) and column `k % cols` (left to right);
    /// a short last row is left-aligned on the lattice, and the bounding box of the full
    /// `cols x rows` lattice is centred on `spawn_center`. `spawn_radius` is unused.
    Grid {
        /// Distance between neighbouring lattice points, metres (must exceed `safety.d_v2v`).
        spacing: f64,
    },
}

impl Formation {
    /// Whether this is the default (circle): then the field is left out of the serialised
    /// scenario, so scenarios, traces and checkpoints written before it existed read and
    /// write unchanged.
    pub fn is_circle(&self) -> bool {
        matches!(self, Formation::Circle)
    }
}

impl Scenario {
    /// Spawn points of the swarm: a circle of radius r around the centre, at angles
    /// -90 deg + 360 deg * k / N (float coordinates), or the lattice of [`Formation::Grid`].
    pub fn spawn_points(&self) -> Vec<[f64; 2]> {
        self.spawn_points_of(self.n_uavs)
    }

    /// The first `n` spawn points of this formation laid out for `n` UAVs (a size range's
    /// episode of `n` UAVs; [`Scenario::spawn_points`] is `n = n_uavs`).
    pub fn spawn_points_of(&self, n: usize) -> Vec<[f64; 2]> {
        if let Formation::Grid { spacing } = self.formation {
            let (cols, rows) = grid_shape(n);
            let x0 = self.spawn_center[0] - 0.5 * (cols - 1) as f64 * spacing;
            let y0 = self.spawn_center[1] - 0.5 * (rows - 1) as f64 * spacing;
            return (0..n)
                .map(|k| {
                    [
                        x0 + (k % cols) as f64 * spacing,
                        y0 + (k / cols) as f64 * spacing,
                    ]
                })
                .collect();
        }
        (0..n)
            .map(|k| {
                let ang = (-90.0 + 360.0 * k as f64 / n as f64).to_radians();
                [
                    self.spawn_center[0] + self.spawn_radius * ang.cos(),
                    self.spawn_center[1] + self.spawn_radius * ang.sin(),
                ]
            })
            .collect()
    }

    /// The permutation of the UAVs under the reflection `y -> arena_height - y`, when that
    /// reflection maps this scenario onto itself: UAV `i`'s spawn point is mirrored onto
    /// UAV `perm[i]`'s, and the obstacles spawn symmetrically (the right side's spawn point
    /// on the midline, the top and bottom ones each other's mirror image; the aim, speed and
    /// count rules are symmetric by construction). Then a mirrored transition, with the UAVs
    /// reordered by `perm`, is one the scenario itself produces, at the same probability
    /// (`ObsLayout::mirror_in_place`). `None` when the reflection changes the scenario: 3U1O's
    /// triangle points down (its mirror points up), or a spawn circle off the midline.
    pub fn mirror_permutation(&self) -> Option<Vec<usize>> {
        // Each episode of a size range flies another lattice in the same slots.
        if self.swarm_sizes.is_some() {
            return None;
        }
        let h = self.arena_height;
        let mid = 0.5 * h;
        let near = |a: f64, b: f64| (a - b).abs() <= 1e-6 * h.max(1.0);
        let o = &self.obstacles;
        let obstacles_symmetric = match o.sides {
            Sides::Right => near(o.right[1], mid),
            Sides::Any => {
                near(o.right[1], mid)
                    && near(o.top[0], o.bottom[0])
                    && near(o.top[1], h - o.bottom[1])
            }
        };
        if !obstacles_symmetric {
            return None;
        }
        let p = self.spawn_points();
        p.iter()
            .map(|a| {
                p.iter()
                    .position(|b| near(a[0], b[0]) && near(h - a[1], b[1]))
            })
            .collect()
    }
}

/// Columns and rows of the lattice of `n` UAVs: `cols = ceil(sqrt n)`, `rows = ceil(n / cols)`
/// (both at least 1).
pub fn grid_shape(n: usize) -> (usize, usize) {
    let n = n.max(1);
    let mut cols = (n as f64).sqrt().ceil() as usize;
    // Guard the float square root at perfect squares and beyond 2^52.
    while cols > 1 && (cols - 1) * (cols - 1) >= n {
        cols -= 1;
    }
    while cols.saturating_mul(cols) < n {
        cols += 1;
    }
    (cols, n.div_ceil(cols))
}
