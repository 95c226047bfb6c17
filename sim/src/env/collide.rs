//! Proximity: the distances between every UAV and every other entity, the episode's closest
//! approaches and the collision judgement (end points, or swept segments).

use nalgebra::Vector2;

use super::{Collision, MacaEnv, Proximity};
use crate::scenario::CollisionCheck;

/// Minimum distance between two points moving linearly from `a0`/`b0` to `a1`/`b1` over the
/// same interval.
pub(crate) fn swept_distance(
    a0: Vector2<f64>,
    a1: Vector2<f64>,
    b0: Vector2<f64>,
    b1: Vector2<f64>,
) -> f64 {
    let r0 = b0 - a0;
    let dr = (b1 - a1) - r0;
    let len2 = dr.norm_squared();
    let s = if len2 > 0.0 {
        (-r0.dot(&dr) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (r0 + dr * s).norm()
}

impl MacaEnv {
    /// The UAV-UAV and UAV-obstacle distances of the current positions (the matrices, or the
    /// grid's candidate lists); with shared detections, marks the obstacles that some UAV
    /// now senses.
    pub(super) fn compute_distances(&mut self) {
        let n = self.sc.n_uavs;
        let cols = self.sc.n_obstacles;
        if self.prox == Proximity::Grid {
            self.gather_near();
            if self.sc.sensing.share_detections {
                let r = self.sc.sensing.radius;
                for &(d, k) in &self.near.ob {
                    if d <= r {
                        self.obstacles[k].detected = true;
                    }
                }
            }
            return;
        }
        for i in 0..n {
            let pi = self.uavs[i].pos;
            for j in (i + 1)..n {
                let d = (self.uavs[j].pos - pi).norm();
                self.d_uu[i * n + j] = d;
                self.d_uu[j * n + i] = d;
            }
            for (k, ob) in self.obstacles.iter().enumerate() {
                self.d_uo[i * cols + k] = (ob.pos - pi).norm();
            }
        }
        if self.sc.sensing.share_detections {
            let r = self.sc.sensing.radius;
            for (k, ob) in self.obstacles.iter_mut().enumerate() {
                if (0..n).any(|i| self.alive[i] && self.d_uo[i * cols + k] <= r) {
                    ob.detected = true;
                }
            }
        }
    }

    /// Whether some UAV is closer than `radius` to some obstacle of this episode, at the
    /// current distances (the authors' `obs_flag`: strictly closer, docs/model.md, Metrics).
    /// Removed UAVs do not count. With the grid `radius` must not exceed `2 d_obs`.
    pub(super) fn any_uav_closer_than(&self, radius: f64) -> bool {
        let cols = self.sc.n_obstacles;
        let m = self.obstacles.len();
        (0..self.sc.n_uavs).any(|i| {
            self.alive[i]
                && match self.prox {
                    Proximity::Matrix => self.d_uo[i * cols..i * cols + m]
                        .iter()
                        .any(|&d| d < radius),
                    Proximity::Grid => self.near.obstacles(i).iter().any(|&(d, _)| d < radius),
                }
        })
    }

    /// How many distinct UAVs the collisions of the step just flown involve.
    pub(super) fn uavs_in_collisions(&self) -> u32 {
        let involved = |i: usize| {
            self.collisions.iter().any(|c| match *c {
                Collision::UavObstacle { uav, .. } => uav == i,
                Collision::UavUav { a, b, .. } => a == i || b == i,
            })
        };
        (0..self.sc.n_uavs).filter(|&i| involved(i)).count() as u32
    }

    /// Lowers the episode's closest approaches to the current distances (alive UAVs only).
    pub(super) fn track_minima(&mut self) {
        if self.prox == Proximity::Grid {
            for (i, &alive) in self.alive.iter().enumerate() {
                if !alive {
                    continue;
                }
                for &(d, _) in self.near.neighbours(i) {
                    self.stats.min_uav = self.stats.min_uav.min(d);
                }
                for &(d, _) in self.near.obstacles(i) {
                    self.stats.min_obs = self.stats.min_obs.min(d);
                }
            }
            // Pairs beyond the lists are farther than `exact`: they matter only while the
            // running minimum is still beyond it.
            let (all_uav, all_obs) = (
                self.stats.min_uav > self.near.exact,
                self.stats.min_obs > self.near.exact,
            );
            if all_uav || all_obs {
                self.every_pair_minima(all_uav, all_obs, false);
            }
            return;
        }
        let n = self.sc.n_uavs;
        let cols = self.sc.n_obstacles;
        let m = self.obstacles.len();
        for i in 0..n {
            if !self.alive[i] {
                continue;
            }
            for j in (i + 1)..n {
                if self.alive[j] {
                    self.stats.min_uav = self.stats.min_uav.min(self.d_uu[i * n + j]);
                }
            }
            for k in 0..m {
                self.stats.min_obs = self.stats.min_obs.min(self.d_uo[i * cols + k]);
            }
        }
    }

    /// Lowers the closest approaches over every pair of alive UAVs (`uav`) and every
    /// alive UAV-obstacle pair (`obs`), at the end points or (`swept`) along the segments:
    /// the grid's fallback while a running minimum is still beyond the lists' range.
    fn every_pair_minima(&mut self, uav: bool, obs: bool, swept: bool) {
        let n = self.sc.n_uavs;
        for i in 0..n {
            if !self.alive[i] {
                continue;
            }
            let (p0, p1) = (self.prev_pos[i], self.uavs[i].pos);
            if obs {
                for (k, ob) in self.obstacles.iter().enumerate() {
                    let d = if swept {
                        swept_distance(p0, p1, self.prev_obs_pos[k], ob.pos)
                    } else {
                        (ob.pos - p1).norm()
                    };
                    self.stats.min_obs = self.stats.min_obs.min(d);
                }
            }
            if uav {
                for j in (i + 1)..n {
                    if self.alive[j] {
                        let q1 = self.uavs[j].pos;
                        let d = if swept {
                            swept_distance(p0, p1, self.prev_pos[j], q1)
                        } else {
                            (q1 - p1).norm()
                        };
                        self.stats.min_uav = self.stats.min_uav.min(d);
                    }
                }
            }
        }
    }

    /// The collisions of the step just flown between alive UAVs and obstacles or other
    /// alive UAVs: distances within a safeguard distance (with swept checks the minimum
    /// along the segments, which also lowers the closest approaches). Ordered by UAV, then
    /// its obstacles by index, then the UAVs of higher index.
    pub(super) fn judge_collisions(&mut self) {
        self.collisions.clear();
        let swept = self.sc.safety.check == CollisionCheck::Swept;
        let grid = self.prox == Proximity::Grid;
        for i in 0..self.sc.n_uavs {
            if !self.alive[i] {
                continue;
            }
            self.judge_obstacle_collisions(i, swept, grid);
            self.judge_uav_collisions(i, swept, grid);
        }
        if grid && swept {
            let (all_uav, all_obs) = (
                self.stats.min_uav > self.near.exact,
                self.stats.min_obs > self.near.exact,
            );
            if all_uav || all_obs {
                self.every_pair_minima(all_uav, all_obs, true);
            }
        }
    }

    /// UAV `i`'s collisions with obstacles (by obstacle index), for [`Self::judge_collisions`]
    /// (`swept`: swept checks, which also lower the closest approach to an obstacle; `grid`:
    /// the candidates come from the grid instead of the matrix).
    fn judge_obstacle_collisions(&mut self, i: usize, swept: bool, grid: bool) {
        let cols = self.sc.n_obstacles;
        let d_obs = self.sc.safety.d_obs;
        let m = if grid {
            self.near.obstacles(i).len()
        } else {
            self.obstacles.len()
        };
        for idx in 0..m {
            let (mut d, k) = if grid {
                self.near.obstacles(i)[idx]
            } else {
                (self.d_uo[i * cols + idx], idx)
            };
            if swept {
                d = d.min(swept_distance(
                    self.prev_pos[i],
                    self.uavs[i].pos,
                    self.prev_obs_pos[k],
                    self.obstacles[k].pos,
                ));
                self.stats.min_obs = self.stats.min_obs.min(d);
            }
            if d <= d_obs {
                self.collisions.push(Collision::UavObstacle {
                    uav: i,
                    obstacle: k,
                    distance: d,
                });
            }
        }
    }

    /// UAV `i`'s collisions with the alive UAVs of higher index (by index), for
    /// [`Self::judge_collisions`]; `swept` and `grid` as in
    /// [`Self::judge_obstacle_collisions`].
    fn judge_uav_collisions(&mut self, i: usize, swept: bool, grid: bool) {
        let n = self.sc.n_uavs;
        let d_v2v = self.sc.safety.d_v2v;
        let others = if grid {
            self.near.neighbours(i).len()
        } else {
            n
        };
        let first = if grid { 0 } else { i + 1 };
        for idx in first..others {
            let (mut d, j) = if grid {
                self.near.neighbours(i)[idx]
            } else {
                (self.d_uu[i * n + idx], idx)
            };
            if j <= i || !self.alive[j] {
                continue;
            }
            if swept {
                d = d.min(swept_distance(
                    self.prev_pos[i],
                    self.uavs[i].pos,
                    self.prev_pos[j],
                    self.uavs[j].pos,
                ));
                self.stats.min_uav = self.stats.min_uav.min(d);
            }
            if d <= d_v2v {
                self.collisions.push(Collision::UavUav {
                    a: i,
                    b: j,
                    distance: d,
                });
            }
        }
    }
}
