//! What the UAVs sense: the observation rows (the ego block, then the slots of the nearest
//! neighbours and obstacles) and the local views EAS reads.

use nalgebra::Vector2;

use super::{MacaEnv, Proximity};
use crate::eas::{Entity, LocalView};
use crate::scenario::Deviation;

/// The normalisations of one observation pass, computed once per pass.
#[derive(Debug, Clone, Copy)]
struct Scales {
    /// Sensing radius R, metres.
    r: f64,
    /// 1 / R.
    inv_r: f64,
    /// 1 / UAV speed.
    inv_v: f64,
    /// 1 / D_max.
    inv_dmax: f64,
    /// 1 / arena width.
    inv_w: f64,
    /// 1 / arena height.
    inv_h: f64,
    /// How far along x the pre-planned path has advanced, metres.
    plan_dx: f64,
    /// Only the lateral deviation is observed (x deviation 0).
    lateral: bool,
    /// The ego block holds the position (`sensing.ego_position`), else the arena's centre.
    ego_position: bool,
}

impl MacaEnv {
    /// What UAV `i` senses now: entities within the sensing radius (plus shared detections),
    /// removed UAVs left out. A removed UAV (or an index out of range) senses nothing.
    pub fn local_view_into(&self, i: usize, view: &mut LocalView) {
        view.neighbors.clear();
        view.obstacles.clear();
        let Some(u) = self.uavs.get(i).filter(|_| self.alive[i]) else {
            return;
        };
        let r = self.sc.sensing.radius;
        view.heading = u.heading;
        view.speed = self.sc.uav_speed;
        self.for_each_neighbour(i, r, |_, j| {
            let v = &self.uavs[j];
            view.neighbors.push(Entity {
                rel: v.pos - u.pos,
                vel: v.vel,
            });
        });
        self.for_each_obstacle_seen(i, r, |_, k| {
            let ob = &self.obstacles[k];
            view.obstacles.push(Entity {
                rel: ob.pos - u.pos,
                vel: ob.vel,
            });
        });
    }

    /// Calls `f(distance, j)` for every alive UAV `j != i` within `r` of UAV `i` (`r` at most
    /// the grid's range), in index order.
    fn for_each_neighbour(&self, i: usize, r: f64, mut f: impl FnMut(f64, usize)) {
        match self.prox {
            Proximity::Matrix => {
                let n = self.sc.n_uavs;
                for j in 0..n {
                    let d = self.d_uu[i * n + j];
                    if j != i && d <= r && self.alive[j] {
                        f(d, j);
                    }
                }
            }
            Proximity::Grid => {
                // The lists date from before this step's removals.
                for &(d, j) in self.near.neighbours(i) {
                    if d <= r && self.alive[j] {
                        f(d, j);
                    }
                }
            }
        }
    }

    /// Calls `f(distance, k)` for every obstacle UAV `i` observes: within `r`, or detected by
    /// the swarm when detections are shared; in index order.
    fn for_each_obstacle_seen(&self, i: usize, r: f64, mut f: impl FnMut(f64, usize)) {
        let share = self.sc.sensing.share_detections;
        match self.prox {
            Proximity::Matrix => {
                let cols = self.sc.n_obstacles;
                for k in 0..self.obstacles.len() {
                    let d = self.d_uo[i * cols + k];
                    if d <= r || (share && self.obstacles[k].detected) {
                        f(d, k);
                    }
                }
            }
            Proximity::Grid if share => {
                // A shared detection is observed at any range: every obstacle is looked at.
                let p = self.uavs[i].pos;
                for (k, ob) in self.obstacles.iter().enumerate() {
                    let d = (ob.pos - p).norm();
                    if d <= r || ob.detected {
                        f(d, k);
                    }
                }
            }
            Proximity::Grid => {
                for &(d, k) in self.near.obstacles(i) {
                    if d <= r {
                        f(d, k);
                    }
                }
            }
        }
    }

    /// Rewrites the observation row of every UAV.
    pub(super) fn build_observations(&mut self) {
        let sc = &self.sc;
        let r = sc.sensing.radius;
        let scales = Scales {
            r,
            inv_r: 1.0 / r,
            inv_v: 1.0 / sc.uav_speed,
            inv_dmax: 1.0 / sc.reward.d_max,
            inv_w: 1.0 / sc.arena_width,
            inv_h: 1.0 / sc.arena_height,
            plan_dx: sc.uav_speed * sc.dt * f64::from(self.t),
            lateral: sc.reward.deviation == Deviation::Lateral,
            ego_position: sc.sensing.ego_position,
        };
        self.obs.fill(0.0);
        for i in 0..self.sc.n_uavs {
            if !self.alive[i] {
                // A removed UAV's row stays all zeros (its alive flag, offset 4, is 0).
                continue;
            }
            self.write_ego(i, &scales);
            self.write_neighbors(i, &scales);
            self.write_obstacles(i, &scales);
        }
    }

    /// The ego block of UAV `i`'s row: position, heading, planned direction and deviation.
    fn write_ego(&mut self, i: usize, s: &Scales) {
        let dim = self.layout.dim;
        let u = self.uavs[i];
        let row = &mut self.obs[i * dim..(i + 1) * dim];
        let dev_x = if s.lateral {
            0.0
        } else {
            u.pos.x - (u.start.x + s.plan_dx)
        };
        let dev_y = u.pos.y - u.start.y;
        // The velocity of the last move points along the heading.
        let (c, sin) = (u.vel.x * s.inv_v, u.vel.y * s.inv_v);
        let (x, y) = if s.ego_position {
            ((u.pos.x * s.inv_w) as f32, (u.pos.y * s.inv_h) as f32)
        } else {
            (0.5, 0.5)
        };
        row[..8].copy_from_slice(&[
            x,
            y,
            c as f32,
            sin as f32,
            1.0,
            0.0,
            (dev_x * s.inv_dmax) as f32,
            (dev_y * s.inv_dmax) as f32,
        ]);
    }

    /// UAV `i`'s neighbour slots: the other UAVs within the sensing radius, nearest first.
    fn write_neighbors(&mut self, i: usize, s: &Scales) {
        let lay = self.layout;
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.clear();
        self.for_each_neighbour(i, s.r, |d, j| scratch.push((d, j)));
        sort_nearest_first(&mut scratch);
        self.scratch = scratch;
        let u = self.uavs[i];
        let row = &mut self.obs[i * lay.dim..(i + 1) * lay.dim];
        for (slot, &(d, j)) in self.scratch.iter().take(lay.k_neighbors).enumerate() {
            let v = &self.uavs[j];
            let off = lay.neighbor_offset(slot);
            write_slot(
                &mut row[off..off + 6],
                v.pos - u.pos,
                v.vel,
                d,
                s.inv_r,
                s.inv_v,
            );
        }
    }

    /// UAV `i`'s obstacle slots: the obstacles within the sensing radius (or detected, when
    /// detections are shared), nearest first.
    fn write_obstacles(&mut self, i: usize, s: &Scales) {
        let lay = self.layout;
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.clear();
        self.for_each_obstacle_seen(i, s.r, |d, k| scratch.push((d, k)));
        sort_nearest_first(&mut scratch);
        self.scratch = scratch;
        let u = self.uavs[i];
        let row = &mut self.obs[i * lay.dim..(i + 1) * lay.dim];
        for (slot, &(d, k)) in self.scratch.iter().take(lay.k_obstacles).enumerate() {
            let ob = &self.obstacles[k];
            let off = lay.obstacle_offset(slot);
            write_slot(
                &mut row[off..off + 6],
                ob.pos - u.pos,
                ob.vel,
                d,
                s.inv_r,
                s.inv_v,
            );
        }
    }
}

/// Sorts `(distance, index)` pairs nearest first (ties by index).
fn sort_nearest_first(candidates: &mut [(f64, usize)]) {
    candidates.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
}

/// One slot: presence flag, offset / R, velocity / v, distance / R.
#[inline]
fn write_slot(
    slot: &mut [f32],
    rel: Vector2<f64>,
    vel: Vector2<f64>,
    d: f64,
    inv_r: f64,
    inv_v: f64,
) {
    slot.copy_from_slice(&[
        1.0,
        (rel.x * inv_r) as f32,
        (rel.y * inv_r) as f32,
        (vel.x * inv_v) as f32,
        (vel.y * inv_v) as f32,
        (d * inv_r) as f32,
    ]);
}
