//! The range of every value a scenario can produce: rewards, observations, episode summaries.
//!
//! A learner that takes experience from the network must not trust it: a finite but absurd
//! reward (1e6, 1e19) poisons the critic or overflows its loss. Every value MacaEnv emits is
//! bounded by the scenario's geometry, so the bounds are derived here, next to the code that
//! produces the values, and a test flies random policies through many scenarios to check that
//! no emitted value ever leaves them.
//!
//! The bounds are envelopes, not tight ranges: they only have to separate physics from garbage.
//! With `L = uav_speed * dt * max_steps` the furthest a UAV can fly in an episode:
//! - reward per step (Eq. 1): at most `N` (every UAV on its heading, no action, no deviation);
//!   at least `-N - N - N * dev_max / D_max - C` with `dev_max = 2 L` for the time-indexed
//!   deviation (|p - p_plan| <= |p - p0| + |p_plan - p0|) and `L` for the lateral one; with
//!   `on_collision = "remove_uav"` the penalty is per UAV, so `N C` instead of `C`;
//! - a removed UAV's observation row is all zeros, which every bound below admits (no
//!   column's range excludes 0, and 0 is a valid presence flag);
//! - ego block: `x / W`, `y / H` within the spawn box grown by `L`; heading and planned
//!   direction within [-1, 1]; deviations within `dev_max / D_max`;
//! - neighbour slots: a flag in {0, 1}, offsets and distance within the sensing radius (so
//!   within 1 after dividing by R), velocity 1 in units of the UAV speed;
//! - obstacle slots: the same, with the obstacle speed; with `share_detections` an obstacle
//!   is observed at any range, so offsets are bounded by the spawn areas grown by both travels.

use crate::scenario::{OnCollision, Scenario, Sides};

/// Relative slack added to every bound (f32 rounding of f64 values).
const SLACK: f64 = 1e-3;

/// Value ranges implied by one scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueBounds {
    /// Smallest reward of one swarm step.
    pub reward_min: f64,
    /// Largest reward of one swarm step.
    pub reward_max: f64,
    /// Largest `|value|` per observation column (length = the layout's dimension).
    pub obs_abs_max: Vec<f32>,
    /// Columns that are presence flags (0 or 1 only).
    pub flag_columns: Vec<usize>,
    /// Episode length cap (`max_steps`).
    pub max_steps: u32,
}

/// A value outside its bound.
#[derive(Debug, Clone, PartialEq)]
pub struct OutOfBounds {
    /// Index of the value in the slice that was checked.
    pub index: usize,
    /// The value.
    pub value: f64,
    /// What it had to satisfy, in words.
    pub bound: String,
}

/// `x` with the slack added.
fn grow(x: f64) -> f64 {
    x * (1.0 + SLACK) + SLACK
}

/// An axis-aligned box, `((x_min, x_max), (y_min, y_max))`, metres.
type Extent = ((f64, f64), (f64, f64));

/// The box around `points` grown by `margin` on every side.
fn grown_box(points: &[[f64; 2]], margin: f64) -> Extent {
    let (mut x, mut y) = ((f64::MAX, f64::MIN), (f64::MAX, f64::MIN));
    for p in points {
        x = (x.0.min(p[0] - margin), x.1.max(p[0] + margin));
        y = (y.0.min(p[1] - margin), y.1.max(p[1] + margin));
    }
    (x, y)
}

impl Scenario {
    /// The ranges every reward and observation of this scenario stays within.
    pub fn value_bounds(&self) -> ValueBounds {
        let n = self.n_uavs as f64;
        let travel = self.uav_speed.abs() * self.dt.abs() * f64::from(self.max_steps);
        let obs_travel = self.obstacles.speed.abs() * self.dt.abs() * f64::from(self.max_steps);
        let dev_max = match self.reward.deviation {
            crate::scenario::Deviation::TimeIndexed => 2.0 * travel,
            crate::scenario::Deviation::Lateral => travel,
        };
        let d_max = self.reward.d_max;
        let reward_max = grow(n);
        let penalty = match self.on_collision {
            OnCollision::EndEpisode => self.reward.collision_penalty.abs(),
            OnCollision::RemoveUav => n * self.reward.collision_penalty.abs(),
        };
        let reward_min = -grow(2.0 * n + n * dev_max / d_max + penalty);

        // Where UAVs can be: the spawn points grown by the travel.
        let uav_box = grown_box(&self.spawn_points(), travel);
        // Where obstacles can be: their spawn points, jittered, grown by their travel.
        let o = &self.obstacles;
        let mut points = vec![o.right];
        if o.sides == Sides::Any {
            points.extend([o.top, o.bottom]);
        }
        let obstacle_box = grown_box(&points, o.jitter.abs() + obs_travel);
        let (hi, flags) = self.obs_abs_max(travel, dev_max, uav_box, obstacle_box);
        ValueBounds {
            reward_min,
            reward_max,
            obs_abs_max: hi.into_iter().map(|h| grow(h) as f32).collect(),
            flag_columns: flags,
            max_steps: self.max_steps,
        }
    }

    /// The largest `|value|` of every observation column (before the slack) and the columns
    /// that are presence flags, given how far UAVs travel, their largest deviation and where
    /// UAVs and obstacles can be.
    fn obs_abs_max(
        &self,
        travel: f64,
        dev_max: f64,
        (ux, uy): Extent,
        (ox, oy): Extent,
    ) -> (Vec<f64>, Vec<usize>) {
        let d_max = self.reward.d_max;
        let abs_max = |r: (f64, f64)| r.0.abs().max(r.1.abs());
        let lay = self.layout();
        let r = self.sensing.radius;
        let v = self.uav_speed;
        let mut hi = vec![0.0f64; lay.dim];
        hi[0] = abs_max(ux) / self.arena_width;
        hi[1] = abs_max(uy) / self.arena_height;
        hi[2..6].fill(1.0);
        hi[6] = dev_max / d_max;
        hi[7] = travel / d_max;
        let mut flags = Vec::new();
        // A slot: presence flag, offset (x, y) / R, velocity / v, distance / R.
        let mut slot = |off: usize, rel: (f64, f64), dist: f64, speed: f64| {
            flags.push(off);
            hi[off] = 1.0;
            hi[off + 1] = rel.0 / r;
            hi[off + 2] = rel.1 / r;
            hi[off + 3] = speed / v;
            hi[off + 4] = speed / v;
            hi[off + 5] = dist / r;
        };
        // Neighbours are observed within the sensing radius only.
        for k in 0..lay.k_neighbors {
            slot(lay.neighbor_offset(k), (r, r), r, v);
        }
        // So are obstacles, unless detections are shared: then at any range.
        let (obstacle_rel, obstacle_dist) = if self.sensing.share_detections {
            let rel = (
                (ox.1 - ux.0).abs().max((ux.1 - ox.0).abs()),
                (oy.1 - uy.0).abs().max((uy.1 - oy.0).abs()),
            );
            (rel, rel.0.hypot(rel.1))
        } else {
            ((r, r), r)
        };
        for k in 0..lay.k_obstacles {
            slot(
                lay.obstacle_offset(k),
                obstacle_rel,
                obstacle_dist,
                self.obstacles.speed.abs(),
            );
        }
        (hi, flags)
    }
}

impl ValueBounds {
    /// Checks one step's reward.
    pub fn check_reward(&self, index: usize, r: f64) -> Result<(), OutOfBounds> {
        if r.is_finite() && (self.reward_min..=self.reward_max).contains(&r) {
            Ok(())
        } else {
            Err(OutOfBounds {
                index,
                value: r,
                bound: format!(
                    "a step reward in [{:.3}, {:.3}]",
                    self.reward_min, self.reward_max
                ),
            })
        }
    }

    /// Checks observation rows laid out back to back (`obs.len()` a multiple of the
    /// dimension); `index` in the error counts values from the start of `obs`.
    pub fn check_obs(&self, obs: &[f32]) -> Result<(), OutOfBounds> {
        let dim = self.obs_abs_max.len();
        if dim == 0 {
            return Ok(());
        }
        for (row, values) in obs.chunks(dim).enumerate() {
            for (col, (&x, &hi)) in values.iter().zip(&self.obs_abs_max).enumerate() {
                if !(x.is_finite() && x.abs() <= hi) {
                    return Err(OutOfBounds {
                        index: row * dim + col,
                        value: f64::from(x),
                        bound: format!("|value| <= {hi} in column {col}"),
                    });
                }
            }
            for &col in &self.flag_columns {
                let x = values.get(col).copied().unwrap_or(0.0);
                if x != 0.0 && x != 1.0 {
                    return Err(OutOfBounds {
                        index: row * dim + col,
                        value: f64::from(x),
                        bound: format!("a presence flag (0 or 1) in column {col}"),
                    });
                }
            }
        }
        Ok(())
    }

    /// Checks an episode summary: `steps` in `1..=max_steps` and the return within `steps`
    /// times the step bounds.
    pub fn check_episode(&self, episode_return: f64, steps: u32) -> Result<(), String> {
        if !(1..=self.max_steps).contains(&steps) {
            return Err(format!(
                "an episode of {steps} steps (the scenario allows 1..={})",
                self.max_steps
            ));
        }
        let (lo, hi) = (
            self.reward_min * f64::from(steps),
            self.reward_max * f64::from(steps),
        );
        if !(episode_return.is_finite() && (lo..=hi).contains(&episode_return)) {
            return Err(format!(
                "an episode return of {episode_return} over {steps} steps (possible: [{lo:.1}, {hi:.1}])"
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MacaEnv;
    use rand::{Rng, SeedableRng};

    /// Random and saturated policies through many scenarios: nothing the simulator emits leaves
    /// the bounds, and the bounds are not vacuous (the largest values come close).
    #[test]
    fn every_emitted_value_is_within_the_bounds() {
        let mut scenarios = Vec::new();
        for name in ["2u1o", "3u1o", "4u2o", "8u4o", "swarm-8", "swarm-16"] {
            scenarios.push(Scenario::named(name).unwrap());
        }
        let mut shared = Scenario::named("3u1o").unwrap();
        shared.sensing.share_detections = true;
        shared.obstacles.sides = Sides::Any;
        shared.obstacles.aim = crate::scenario::Aim::Swarm;
        shared.reward.collision_penalty = 50.0;
        scenarios.push(shared);
        let mut lateral = Scenario::named("4u2o").unwrap();
        lateral.reward.deviation = crate::scenario::Deviation::Lateral;
        lateral.obstacles.count = crate::scenario::ObstacleCount::Random;
        lateral.obstacles.speed = 9.0;
        scenarios.push(lateral);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for sc in scenarios {
            let b = sc.value_bounds();
            let n = sc.n_uavs;
            let mut env = MacaEnv::new(sc.clone()).unwrap();
            let (mut rmin, mut rmax) = (f64::MAX, f64::MIN);
            let mut removed_rows = 0usize;
            for seed in 0..300u64 {
                b.check_obs(env.reset(seed)).unwrap();
                // Constant turns (circles, far deviations), random, and straight flight.
                let mode = seed % 3;
                let turn: f32 = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                loop {
                    let a: Vec<f32> = (0..n)
                        .map(|_| match mode {
                            0 => turn,
                            1 => rng.random_range(-1.0f32..=1.0),
                            _ => 0.0,
                        })
                        .collect();
                    let step = env.step(&a).unwrap();
                    b.check_reward(0, step.reward)
                        .unwrap_or_else(|e| panic!("{}: {e:?}", sc.name));
                    b.check_obs(step.obs)
                        .unwrap_or_else(|e| panic!("{} seed {seed}: {e:?}", sc.name));
                    removed_rows += step
                        .obs
                        .chunks(b.obs_abs_max.len())
                        .filter(|row| row.iter().all(|&v| v == 0.0))
                        .count();
                    rmin = rmin.min(step.reward);
                    rmax = rmax.max(step.reward);
                    if step.done() {
                        break;
                    }
                }
                let m = env.episode_metrics();
                b.check_episode(m.episode_return, m.length).unwrap();
            }
            assert!(
                rmax > 0.9 * b.reward_max,
                "{}: {rmax} vs {}",
                sc.name,
                b.reward_max
            );
            // With per-UAV penalties the bound assumes every UAV removed in one step.
            let reach = if sc.on_collision == OnCollision::RemoveUav {
                0.1
            } else {
                0.2
            };
            assert!(
                rmin < reach * b.reward_min,
                "{}: {rmin} vs {}",
                sc.name,
                b.reward_min
            );
            // Scenes that remove UAVs did emit all-zero rows, and they passed.
            assert_eq!(
                removed_rows > 0,
                sc.on_collision == OnCollision::RemoveUav,
                "{}",
                sc.name
            );
        }
    }

    #[test]
    fn absurd_values_are_refused() {
        let b = Scenario::named("3u1o").unwrap().value_bounds();
        // 3u1o: travel 500 m, time-indexed deviation up to 1000 m = 6.67 D_max per UAV.
        assert!((b.reward_max - 3.004).abs() < 1e-9, "{}", b.reward_max);
        assert!((b.reward_min + 26.027).abs() < 1e-2, "{}", b.reward_min);
        assert!(b.check_reward(0, 1e6).is_err());
        assert!(b.check_reward(0, -1e19).is_err());
        assert!(b.check_reward(0, f64::NAN).is_err());
        assert!(b.check_reward(0, -20.0).is_ok());
        let dim = b.obs_abs_max.len();
        let mut row = vec![0.0f32; dim];
        assert!(b.check_obs(&row).is_ok());
        row[9] = 1e6;
        assert_eq!(b.check_obs(&row).unwrap_err().index, 9);
        row[9] = 0.5;
        row[8] = 0.5; // the first neighbour's flag
        assert!(b.check_obs(&row).unwrap_err().bound.contains("flag"));
        assert!(b.check_episode(1e30, 100).is_err());
        assert!(b.check_episode(150.0, 0).is_err());
        assert!(b.check_episode(150.0, 101).is_err());
        assert!(b.check_episode(150.0, 60).is_ok());
    }
}
