//! The uniform spatial grid that makes a step O(N) for large swarms.
//!
//! Every step the alive UAVs and the obstacles are hashed into square cells of side
//! `cell >= max(R, 2 d_obs, d_v2v) + one step of relative motion`, and each alive UAV collects
//! the entities of its own and the eight surrounding cells that lie within `cell` of it, with
//! their distances (computed by the same expression as the distance matrices, so bit for bit
//! the same values). Everything a step reads about proximity (observation slots, EAS views,
//! collisions, the closest approaches, the `avoid_times` test) lies within `cell`, so these
//! candidate lists give exactly what the n x n and n x m matrices give; the episode's closest
//! approaches fall back to every pair only while they are still beyond that range (early in an
//! episode, before any obstacle came near). `env/tests.rs` compares both paths on swarm-64.
//!
//! The grid is a hash of cell coordinates into a table of about twice as many buckets as
//! entities, filled by a counting sort: no allocation once the buffers have grown, and no
//! bound on where an entity may be (obstacles that left the arena keep flying).

use nalgebra::Vector2;

use super::MacaEnv;

/// Hashed cells of one kind of entity.
#[derive(Debug, Clone, Default)]
pub(super) struct SpatialHash {
    inv_cell: f64,
    mask: usize,
    /// `start[b]..start[b + 1]` index `items` for bucket `b`.
    start: Vec<u32>,
    /// Entity indices, grouped by bucket, ascending within a bucket.
    items: Vec<u32>,
    /// Cell of every entity (stale for entities not inserted this time).
    cell_of: Vec<(i64, i64)>,
    /// Scratch: the bucket of each inserted entity, in insertion order.
    bucket_of: Vec<(u32, u32)>,
}

/// The cell containing `p` for cells of side `1 / inv_cell` (saturating far away).
fn cell_at(p: Vector2<f64>, inv_cell: f64) -> (i64, i64) {
    (
        (p.x * inv_cell).floor() as i64,
        (p.y * inv_cell).floor() as i64,
    )
}

impl SpatialHash {
    fn bucket(&self, c: (i64, i64)) -> usize {
        let h = (c.0 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (c.1 as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        ((h ^ (h >> 29)) as usize) & self.mask
    }

    /// Hashes the entities `(index, position)` (indices below `n_entities`).
    fn rebuild(
        &mut self,
        cell: f64,
        n_entities: usize,
        entities: impl Iterator<Item = (usize, Vector2<f64>)>,
    ) {
        self.inv_cell = 1.0 / cell;
        self.cell_of.resize(n_entities, (0, 0));
        self.bucket_of.clear();
        let buckets = (2 * n_entities).max(16).next_power_of_two();
        self.mask = buckets - 1;
        self.start.clear();
        self.start.resize(buckets + 1, 0);
        for (k, p) in entities {
            let c = cell_at(p, self.inv_cell);
            self.cell_of[k] = c;
            let b = self.bucket(c);
            self.bucket_of.push((k as u32, b as u32));
            self.start[b + 1] += 1;
        }
        for b in 0..buckets {
            self.start[b + 1] += self.start[b];
        }
        self.items.clear();
        self.items.resize(self.bucket_of.len(), 0);
        // Fill each bucket from its start; `start[b]` walks to the end of bucket b, and the
        // pass below restores it.
        for &(k, b) in &self.bucket_of {
            let slot = &mut self.start[b as usize];
            self.items[*slot as usize] = k;
            *slot += 1;
        }
        for b in (1..=buckets).rev() {
            self.start[b] = self.start[b - 1];
        }
        self.start[0] = 0;
    }

    /// Calls `f` with every entity in the 3 x 3 cells around `p`, each once.
    fn for_each_near(&self, p: Vector2<f64>, mut f: impl FnMut(usize)) {
        let c = cell_at(p, self.inv_cell);
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let q = (c.0.wrapping_add(dx), c.1.wrapping_add(dy));
                let b = self.bucket(q);
                let range = self.start[b] as usize..self.start[b + 1] as usize;
                for &k in &self.items[range] {
                    if self.cell_of[k as usize] == q {
                        f(k as usize);
                    }
                }
            }
        }
    }
}

/// The candidate lists of one step: per alive UAV the other alive UAVs and the obstacles
/// within `cell`, as `(distance, index)` sorted by index.
#[derive(Debug, Clone, Default)]
pub(super) struct Near {
    /// Cell side, metres: also the range the lists cover.
    pub(super) cell: f64,
    /// `max(R, 2 d_obs, d_v2v)`: a running closest approach at or below it is exact from the
    /// lists alone (a pair not listed is farther than `cell` at the end points, and farther
    /// than this along swept segments).
    pub(super) exact: f64,
    uav_hash: SpatialHash,
    obs_hash: SpatialHash,
    /// `nb[nb_start[i]..nb_start[i + 1]]`: UAV i's neighbours within `cell`.
    pub(super) nb_start: Vec<usize>,
    pub(super) nb: Vec<(f64, usize)>,
    /// `ob[ob_start[i]..ob_start[i + 1]]`: the obstacles within `cell` of UAV i.
    pub(super) ob_start: Vec<usize>,
    pub(super) ob: Vec<(f64, usize)>,
}

impl Near {
    /// Empty lists for a scenario with these ranges: sensing radius `r`, safeguard distances
    /// `d_obs` and `d_v2v`, and the largest relative displacement in one step `motion`.
    pub(super) fn new(r: f64, d_obs: f64, d_v2v: f64, motion: f64) -> Self {
        let mut near = Self {
            exact: r.max(2.0 * d_obs).max(d_v2v),
            ..Self::default()
        };
        near.set_motion(motion);
        near
    }

    /// Sizes the cells for a largest relative displacement in one step of `motion` metres
    /// (obstacle speeds are constant within an episode, but a hand-made state may give them
    /// any).
    pub(super) fn set_motion(&mut self, motion: f64) {
        // A zero range (every distance 0) still needs cells of positive size.
        let cell = self.exact + motion.abs();
        self.cell = if cell.is_finite() {
            cell.max(1e-6)
        } else {
            1e-6
        };
    }

    /// UAV i's neighbour candidates.
    pub(super) fn neighbours(&self, i: usize) -> &[(f64, usize)] {
        &self.nb[self.nb_start[i]..self.nb_start[i + 1]]
    }

    /// UAV i's obstacle candidates.
    pub(super) fn obstacles(&self, i: usize) -> &[(f64, usize)] {
        &self.ob[self.ob_start[i]..self.ob_start[i + 1]]
    }
}

impl MacaEnv {
    /// Sizes the grid's cells for the current obstacles' speeds (at reset and `set_state`).
    pub(super) fn size_grid_cells(&mut self) {
        let v = self.sc.uav_speed;
        let fastest = self
            .obstacles
            .iter()
            .map(|o| o.vel.norm())
            .fold(v, f64::max);
        self.near.set_motion((v + fastest) * self.sc.dt);
    }

    /// Rebuilds the grid and the candidate lists from the current positions.
    pub(super) fn gather_near(&mut self) {
        let Self {
            uavs,
            obstacles,
            alive,
            near,
            ..
        } = self;
        let cell = near.cell;
        let n = uavs.len();
        near.uav_hash.rebuild(
            cell,
            n,
            uavs.iter()
                .enumerate()
                .filter(|(i, _)| alive[*i])
                .map(|(i, u)| (i, u.pos)),
        );
        near.obs_hash.rebuild(
            cell,
            obstacles.len(),
            obstacles.iter().enumerate().map(|(k, o)| (k, o.pos)),
        );
        near.nb.clear();
        near.ob.clear();
        near.nb_start.clear();
        near.ob_start.clear();
        near.nb_start.push(0);
        near.ob_start.push(0);
        for i in 0..n {
            if alive[i] {
                let p = uavs[i].pos;
                let s0 = near.nb.len();
                let nb = &mut near.nb;
                near.uav_hash.for_each_near(p, |j| {
                    if j != i {
                        let d = (uavs[j].pos - p).norm();
                        if d <= cell {
                            nb.push((d, j));
                        }
                    }
                });
                near.nb[s0..].sort_unstable_by_key(|e| e.1);
                let s0 = near.ob.len();
                let ob = &mut near.ob;
                near.obs_hash.for_each_near(p, |k| {
                    let d = (obstacles[k].pos - p).norm();
                    if d <= cell {
                        ob.push((d, k));
                    }
                });
                near.ob[s0..].sort_unstable_by_key(|e| e.1);
            }
            near.nb_start.push(near.nb.len());
            near.ob_start.push(near.ob.len());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hash_finds_exactly_the_entities_of_the_nine_cells() {
        let mut h = SpatialHash::default();
        // Cells of 10 m. Points in cells (0, 0), (1, 0), (2, 0), (-1, -1), (0, 5).
        let pts = [
            Vector2::new(5.0, 5.0),
            Vector2::new(15.0, 1.0),
            Vector2::new(25.0, 1.0),
            Vector2::new(-0.5, -0.5),
            Vector2::new(1.0, 55.0),
        ];
        h.rebuild(10.0, pts.len(), pts.iter().copied().enumerate());
        let mut got = Vec::new();
        h.for_each_near(Vector2::new(9.0, 9.0), |k| got.push(k));
        got.sort_unstable();
        assert_eq!(got, vec![0, 1, 3]);
        let mut got = Vec::new();
        h.for_each_near(Vector2::new(1e6, 1e6), |k| got.push(k));
        assert!(got.is_empty());
    }
}
