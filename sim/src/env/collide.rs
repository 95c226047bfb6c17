//! Proximity: the distances between every UAV and every other entity, the episode's closest
//! approaches and the collision judgement (end points, or swept segments).

use nalgebra::Vector2;

use super::{Collision, MacaEnv};
use crate::scenario::CollisionCheck;

/// Minimum distance between two points moving linearly from `a0`/`b0` to `a1`/`b1` over the
/// same interval.
fn swept_distance(a0: Vector2<f64>, a1: Vector2<f64>, b0: Vector2<f64>, b1: Vector2<f64>) -> f64 {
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
    /// The UAV-UAV and UAV-obstacle distances of the current positions; with shared
    /// detections, marks the obstacles that some UAV now senses.
    pub(super) fn compute_distances(&mut self) {
        let n = self.sc.n_uavs;
        let cols = self.sc.n_obstacles;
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
                if (0..n).any(|i| self.d_uo[i * cols + k] <= r) {
                    ob.detected = true;
                }
            }
        }
    }

    /// Whether some UAV is closer than `radius` to some obstacle of this episode, at the
    /// current distances (the authors' `obs_flag`: strictly closer, docs/model.md, Metrics).
    pub(super) fn any_uav_closer_than(&self, radius: f64) -> bool {
        let cols = self.sc.n_obstacles;
        let m = self.obstacles.len();
        (0..self.sc.n_uavs).any(|i| {
            self.d_uo[i * cols..i * cols + m]
                .iter()
                .any(|&d| d < radius)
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

    /// Lowers the episode's closest approaches to the current distances.
    pub(super) fn track_minima(&mut self) {
        let n = self.sc.n_uavs;
        let cols = self.sc.n_obstacles;
        let m = self.obstacles.len();
        for i in 0..n {
            for j in (i + 1)..n {
                self.stats.min_uav = self.stats.min_uav.min(self.d_uu[i * n + j]);
            }
            for k in 0..m {
                self.stats.min_obs = self.stats.min_obs.min(self.d_uo[i * cols + k]);
            }
        }
    }

    /// The collisions of the step just flown: distances within a safeguard distance (with
    /// swept checks the minimum along the segments, which also lowers the closest approaches).
    pub(super) fn judge_collisions(&mut self) {
        self.collisions.clear();
        let n = self.sc.n_uavs;
        let cols = self.sc.n_obstacles;
        let swept = self.sc.safety.check == CollisionCheck::Swept;
        let (d_obs, d_v2v) = (self.sc.safety.d_obs, self.sc.safety.d_v2v);
        for i in 0..n {
            for (k, ob) in self.obstacles.iter().enumerate() {
                let mut d = self.d_uo[i * cols + k];
                if swept {
                    d = d.min(swept_distance(
                        self.prev_pos[i],
                        self.uavs[i].pos,
                        self.prev_obs_pos[k],
                        ob.pos,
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
            for j in (i + 1)..n {
                let mut d = self.d_uu[i * n + j];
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
}
