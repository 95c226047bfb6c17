//! The oracle's model of an episode's future: the obstacles' whole flight, the UAVs'
//! kinematics and reward terms, the collision test, and an index of where every UAV's current
//! track puts it at each step.
//!
//! The kinematics repeat the simulator's arithmetic operation for operation (turn, wrap,
//! `sin_cos`, move), so a planned track is the track the simulator flies; the planner still
//! keeps a margin on every safeguard distance, and the simulator alone judges the episode.

use nalgebra::Vector2;

use crate::env::{MacaEnv, swept_distance, wrap_angle};
use crate::scenario::{CollisionCheck, Deviation};

/// One UAV's flight over the planning horizon.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Track {
    /// Positions at steps `0..=H` of the plan (0: where it is now).
    pub(super) pos: Vec<Vector2<f64>>,
    /// Actions of steps `0..H`.
    pub(super) actions: Vec<f32>,
    /// The UAV's share of the episode's reward over the horizon.
    pub(super) reward: f64,
}

/// Everything the planner knows: the state now and the obstacles' flight until the episode
/// ends.
#[derive(Debug, Clone)]
pub(super) struct World {
    /// The step the plan starts at.
    pub(super) t0: u32,
    /// Steps until the episode ends without a collision (every obstacle gone, or the step
    /// limit).
    pub(super) horizon: usize,
    dt: f64,
    pub(super) speed: f64,
    yaw_max: f64,
    d_obs: f64,
    pub(super) d_v2v: f64,
    pub(super) swept: bool,
    pub(super) d_max: f64,
    lateral: bool,
    /// Obstacles per step: `obstacles[s * m + k]`, s in `0..=horizon`.
    obstacles: Vec<Vector2<f64>>,
    m: usize,
    /// Each UAV's spawn point (its lane and its slot's origin).
    pub(super) start: Vec<Vector2<f64>>,
    pub(super) init_pos: Vec<Vector2<f64>>,
    pub(super) init_heading: Vec<f64>,
    pub(super) alive: Vec<bool>,
}

impl World {
    /// The world of `env`'s current state.
    pub(super) fn from_env(env: &MacaEnv) -> Self {
        let sc = env.scenario();
        let t0 = env.t();
        let m = env.obstacles().len();
        let (w, h) = (sc.arena_width, sc.arena_height);
        let mut now: Vec<Vector2<f64>> = env.obstacles().iter().map(|o| o.pos).collect();
        let vel: Vec<Vector2<f64>> = env.obstacles().iter().map(|o| o.vel).collect();
        let mut obstacles = now.clone();
        let steps_left = sc.max_steps.saturating_sub(t0).max(1) as usize;
        let mut horizon = steps_left;
        for s in 1..=steps_left {
            // The simulator's own update, `pos += vel * dt`, so the episode's end is exact.
            for (p, v) in now.iter_mut().zip(&vel) {
                *p += v * sc.dt;
            }
            obstacles.extend_from_slice(&now);
            let gone = now
                .iter()
                .all(|p| p.x < 0.0 || p.x > w || p.y < 0.0 || p.y > h);
            if gone {
                horizon = s;
                break;
            }
        }
        Self {
            t0,
            horizon,
            dt: sc.dt,
            speed: sc.uav_speed,
            yaw_max: sc.yaw_max_deg.to_radians(),
            d_obs: sc.safety.d_obs,
            d_v2v: sc.safety.d_v2v,
            swept: sc.safety.check == CollisionCheck::Swept,
            d_max: sc.reward.d_max,
            lateral: sc.reward.deviation == Deviation::Lateral,
            obstacles,
            m,
            start: env.uavs().iter().map(|u| u.start).collect(),
            init_pos: env.uavs().iter().map(|u| u.pos).collect(),
            init_heading: env.uavs().iter().map(|u| u.heading).collect(),
            alive: env.alive().to_vec(),
        }
    }

    /// Swarm size.
    pub(super) fn n(&self) -> usize {
        self.start.len()
    }

    /// Distance flown in one step.
    pub(super) fn step_len(&self) -> f64 {
        self.speed * self.dt
    }

    /// The yaw of `|a| = 1`, radians.
    pub(super) fn yaw_max(&self) -> f64 {
        self.yaw_max
    }

    /// Whether the reward measures only the lateral offset (`reward.deviation = "lateral"`).
    pub(super) fn lateral_only(&self) -> bool {
        self.lateral
    }

    /// Obstacle positions at step `s` of the plan.
    fn obstacles_at(&self, s: usize) -> &[Vector2<f64>] {
        &self.obstacles[s * self.m..(s + 1) * self.m]
    }

    /// One move: turn by `a`, then fly one step. Returns the new position, the new heading and
    /// its cosine.
    pub(super) fn advance(&self, pos: Vector2<f64>, heading: f64, a: f32) -> (Vector2<f64>, f64) {
        let heading = wrap_angle(heading + f64::from(a) * self.yaw_max);
        let (s, c) = heading.sin_cos();
        let vel = Vector2::new(c, s) * self.speed;
        (pos + vel * self.dt, heading)
    }

    /// UAV `i`'s slot (its pre-planned position) at step `s` of the plan.
    pub(super) fn slot(&self, i: usize, s: usize) -> Vector2<f64> {
        let t = f64::from(self.t0) + s as f64;
        self.start[i] + Vector2::new(self.speed * self.dt * t, 0.0)
    }

    /// UAV `i`'s reward terms for the step that ends at step `s` of the plan at `pos` with
    /// `heading` after action `a` (docs/model.md, Eq. 1).
    pub(super) fn reward(
        &self,
        i: usize,
        pos: Vector2<f64>,
        heading: f64,
        a: f32,
        s: usize,
    ) -> f64 {
        let dev = if self.lateral {
            (pos.y - self.start[i].y).abs()
        } else {
            (pos - self.slot(i, s)).norm()
        };
        heading.cos() - f64::from(a.abs()) - dev / self.d_max
    }

    /// Whether a UAV flying from `p0` (step `s - 1`) to `p1` (step `s`) comes within `d_obs +
    /// margin` of an obstacle, judged as the scenario judges (end points, or swept segments).
    pub(super) fn hits_obstacle(
        &self,
        p0: Vector2<f64>,
        p1: Vector2<f64>,
        s: usize,
        margin: f64,
    ) -> bool {
        let limit = self.d_obs + margin;
        let now = self.obstacles_at(s);
        if now.iter().any(|o| (o - p1).norm() <= limit) {
            return true;
        }
        self.swept
            && now
                .iter()
                .zip(self.obstacles_at(s - 1))
                .any(|(o1, o0)| swept_distance(p0, p1, *o0, *o1) <= limit)
    }

    /// Whether two UAVs flying `p0 -> p1` and `q0 -> q1` over the same step come within
    /// `d_v2v + margin`.
    pub(super) fn uavs_touch(
        &self,
        p0: Vector2<f64>,
        p1: Vector2<f64>,
        q0: Vector2<f64>,
        q1: Vector2<f64>,
        margin: f64,
    ) -> bool {
        let limit = self.d_v2v + margin;
        (p1 - q1).norm() <= limit || (self.swept && swept_distance(p0, p1, q0, q1) <= limit)
    }

    /// UAV `i`'s track when it follows `actions` (shorter than the horizon: 0 for the rest).
    pub(super) fn fly(&self, i: usize, actions: &[f32]) -> Track {
        let mut pos = Vec::with_capacity(self.horizon + 1);
        let (mut p, mut h) = (self.init_pos[i], self.init_heading[i]);
        pos.push(p);
        let mut reward = 0.0;
        let mut flown = Vec::with_capacity(self.horizon);
        for s in 0..self.horizon {
            let a = actions.get(s).copied().unwrap_or(0.0);
            (p, h) = self.advance(p, h, a);
            reward += self.reward(i, p, h, a, s + 1);
            pos.push(p);
            flown.push(a);
        }
        Track {
            pos,
            actions: flown,
            reward,
        }
    }
}

/// Where each UAV's current track puts it, per step, sorted by x: the UAVs near a point are
/// found by a binary search instead of a scan of the swarm.
#[derive(Debug, Clone)]
pub(super) struct Index {
    steps: Vec<Vec<(f64, usize)>>,
}

impl Index {
    /// The index of `tracks` (`None`: a UAV that is not flying).
    pub(super) fn new(tracks: &[Option<Track>], horizon: usize) -> Self {
        let mut steps = vec![Vec::new(); horizon + 1];
        for (j, t) in tracks.iter().enumerate() {
            if let Some(t) = t {
                for (s, p) in t.pos.iter().enumerate().take(horizon + 1) {
                    steps[s].push((p.x, j));
                }
            }
        }
        for v in &mut steps {
            v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
        Self { steps }
    }

    /// UAV `j` now flies `track`.
    pub(super) fn replace(&mut self, j: usize, track: &Track) {
        for (v, p) in self.steps.iter_mut().zip(&track.pos) {
            if let Some(e) = v.iter_mut().find(|e| e.1 == j) {
                e.0 = p.x;
            } else {
                v.push((p.x, j));
            }
            v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
    }

    /// The UAVs whose x at step `s` lies within `reach` of `x`.
    pub(super) fn near(&self, s: usize, x: f64, reach: f64) -> impl Iterator<Item = usize> + '_ {
        let v = self.steps.get(s).map_or(&[][..], |v| &v[..]);
        let from = v.partition_point(|e| e.0 < x - reach);
        v[from..]
            .iter()
            .take_while(move |e| e.0 <= x + reach)
            .map(|e| e.1)
    }
}
