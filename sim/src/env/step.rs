//! One step of [`MacaEnv`]: the moves, the reward of Eq. 1, the collisions' consequences
//! (the episode ends, or the UAVs in them are removed) and how the episode ends.
//!
//! [`MacaEnv::step`] runs the phases in order; each phase is a method here so that the order
//! of the floating-point operations, and with it every pinned digest, is the one the step
//! has always had.

use nalgebra::Vector2;

use super::{Collision, MacaEnv, Outcome, Step, wrap_angle};
use crate::error::SimError;
use crate::scenario::{Deviation, OnCollision};

impl MacaEnv {
    /// Advances one step with the joint action `actions` (one value in [-1, 1] per UAV).
    ///
    /// A wrong length, a NaN or an action outside [-1, 1] is an error and leaves the
    /// environment untouched; so is stepping an episode that has ended. (With the `authors`
    /// EAS reading the range is that of its emergency turns, +-2 with the 45 deg yaw limit.)
    pub fn step(&mut self, actions: &[f32]) -> Result<Step<'_>, SimError> {
        if self.done {
            return Err(SimError::EpisodeOver);
        }
        let limit = self.eas_params.action_limit();
        crate::eas::check_executed_actions(actions, self.sc.n_uavs, limit)?;
        // The authors' `avoid_times` looks at the state the action was decided in, before
        // anything moves (docs/model.md, Metrics); it only reads distances, never a generator.
        let near_before = self.any_uav_closer_than(2.0 * self.sc.safety.d_obs);
        let heading_reward = self.move_entities(actions);
        self.t += 1;
        self.compute_distances();
        self.track_minima();
        self.judge_collisions();
        let reward = self.charge_action_and_deviation(actions, heading_reward);
        let collided = !self.collisions.is_empty();
        let reward = self.settle_collisions(near_before, reward);
        let (outcome, terminated) = self.episode_end(collided);
        self.outcome = outcome;
        self.done = outcome.is_some();
        self.stats.ret += reward;
        self.build_observations();
        Ok(Step {
            obs: &self.obs,
            dim: self.layout.dim,
            reward,
            terminated,
            truncated: outcome.is_some() && !terminated,
            outcome,
            collisions: &self.collisions,
        })
    }

    /// Moves the obstacles along their velocities, then turns and moves every flying UAV by
    /// its action (a removed UAV stays frozen where it collided and its action is ignored),
    /// remembering the previous positions for swept checks. Adds the step's energy to the
    /// episode's, sets each flying UAV's reward to its heading term `cos psi_i` and returns
    /// the sum of those terms.
    fn move_entities(&mut self, actions: &[f32]) -> f64 {
        let dt = self.sc.dt;
        let speed = self.sc.uav_speed;
        for (k, ob) in self.obstacles.iter_mut().enumerate() {
            self.prev_obs_pos[k] = ob.pos;
            ob.pos += ob.vel * dt;
        }
        let mut energy = 0.0;
        let mut heading_reward = 0.0;
        for (i, (u, &a)) in self.uavs.iter_mut().zip(actions).enumerate() {
            self.prev_pos[i] = u.pos;
            if !self.alive[i] {
                // Removed: frozen where it collided; its action is ignored.
                continue;
            }
            let prev_vel = u.vel;
            u.heading = wrap_angle(u.heading + f64::from(a) * self.yaw_max);
            let (s, c) = u.heading.sin_cos();
            u.vel = Vector2::new(c, s) * speed;
            u.pos += u.vel * dt;
            energy += self.energy.power_at_speed_w(prev_vel, u.vel, speed, dt) * dt;
            // The pre-planned heading is 0 (+x), so <v/|v|, v_plan/|v_plan|> = cos(psi).
            heading_reward += c;
            self.uav_rewards[i] = c;
        }
        self.stats.energy_j += energy;
        heading_reward
    }

    /// Subtracts each flying UAV's cost `|a_i| + dev_i / D_max` from its reward and, one UAV
    /// after another, from `reward` (the global reward so far), which it returns; a removed
    /// UAV's reward becomes 0.
    fn charge_action_and_deviation(&mut self, actions: &[f32], mut reward: f64) -> f64 {
        let d_max = self.sc.reward.d_max;
        let plan_dx = self.sc.uav_speed * self.sc.dt * f64::from(self.t);
        for (i, (u, &a)) in self.uavs.iter().zip(actions).enumerate() {
            if !self.alive[i] {
                self.uav_rewards[i] = 0.0;
                continue;
            }
            let dev = match self.sc.reward.deviation {
                Deviation::TimeIndexed => (u.pos - (u.start + Vector2::new(plan_dx, 0.0))).norm(),
                Deviation::Lateral => (u.pos.y - u.start.y).abs(),
            };
            let cost = f64::from(a.abs()) + dev / d_max;
            reward -= cost;
            self.uav_rewards[i] -= cost;
        }
        reward
    }

    /// The consequences of this step's collisions, and the episode statistics they touch:
    /// with `end_episode` the collision penalty C comes off `reward`, with `remove_uav` the
    /// UAVs in them are removed and the step's reward becomes the sum of the per-UAV rewards.
    /// A step without a collision that started near an obstacle counts towards
    /// `near_obstacle_steps`. Returns the step's reward.
    fn settle_collisions(&mut self, near_before: bool, mut reward: f64) -> f64 {
        let collided = !self.collisions.is_empty();
        let remove = self.sc.on_collision == OnCollision::RemoveUav;
        if collided {
            self.stats.collided = true;
            if remove {
                self.remove_collided();
            } else {
                reward -= self.sc.reward.collision_penalty;
                self.stats.uavs_collided += self.uavs_in_collisions();
            }
        } else if near_before {
            self.stats.near_obstacle_steps += 1;
        }
        if remove {
            reward = self.uav_rewards.iter().sum();
        }
        reward
    }

    /// With `remove_uav`: removes every UAV in this step's collisions, pays each of them
    /// `-C` instead of its Eq. 1 term (a removed UAV's reward is 0 from then on).
    fn remove_collided(&mut self) {
        let penalty = self.sc.reward.collision_penalty;
        for c in &self.collisions {
            let (a, b) = match *c {
                Collision::UavObstacle { uav, .. } => (uav, None),
                Collision::UavUav { a, b, .. } => (a, Some(b)),
            };
            for i in std::iter::once(a).chain(b) {
                if self.alive[i] {
                    self.alive[i] = false;
                    self.n_alive -= 1;
                    self.stats.uavs_collided += 1;
                    self.uav_rewards[i] = -penalty;
                }
            }
        }
    }

    /// How the episode stands after this step (`collided`: the step had a collision): its
    /// outcome if it ended, and whether it terminated (rather than being truncated at
    /// `max_steps`).
    ///
    /// With `end_episode` a collision ends it, then every obstacle having left the arena,
    /// then `max_steps`. With `remove_uav` it terminates once every obstacle has left or
    /// every UAV is removed, and its outcome is `Collision` if any collision happened in the
    /// episode.
    fn episode_end(&self, collided: bool) -> (Option<Outcome>, bool) {
        let (w, h) = (self.sc.arena_width, self.sc.arena_height);
        let all_left = self
            .obstacles
            .iter()
            .all(|o| o.pos.x < 0.0 || o.pos.x > w || o.pos.y < 0.0 || o.pos.y > h);
        if self.sc.on_collision == OnCollision::RemoveUav {
            let terminal = all_left || self.n_alive == 0;
            let ending = if self.stats.collided {
                Outcome::Collision
            } else if terminal {
                Outcome::Cleared
            } else {
                Outcome::Timeout
            };
            let outcome = (terminal || self.t >= self.sc.max_steps).then_some(ending);
            (outcome, terminal)
        } else {
            let outcome = if collided {
                Some(Outcome::Collision)
            } else if all_left {
                Some(Outcome::Cleared)
            } else if self.t >= self.sc.max_steps {
                Some(Outcome::Timeout)
            } else {
                None
            };
            (
                outcome,
                matches!(outcome, Some(Outcome::Collision | Outcome::Cleared)),
            )
        }
    }
}
