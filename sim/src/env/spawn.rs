//! Starting an episode: the swarm on its spawn circle, the obstacles at their jittered spawn
//! points. Every random draw comes from one generator seeded by the episode seed, in a fixed
//! order, so an episode is reproducible from (scenario, seed).

use crate::rng::SeedRng;
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};

use super::{MacaEnv, ObstacleState, Stats, UavState};
use crate::rng::{derive_seed, purpose};
use crate::scenario::{Aim, ObstacleCount, ObstacleSpawn, Sides};

impl MacaEnv {
    /// Starts the episode `seed`: the swarm on its circle heading +x, obstacles at their
    /// jittered spawn points. Returns the first observations.
    pub fn reset(&mut self, seed: u64) -> &[f32] {
        let mut rng = SeedRng::seed_from_u64(derive_seed(&[seed, purpose::SPAWN]));
        self.seed = seed;
        self.t = 0;
        self.done = false;
        self.outcome = None;
        self.collisions.clear();
        self.draw_size(seed);
        let active = self.active;
        for (i, a) in self.alive.iter_mut().enumerate() {
            *a = i < active;
        }
        self.n_alive = active;
        self.uav_rewards.fill(0.0);
        self.spawn_uavs();
        self.spawn_obstacles(&mut rng);
        self.stats = Stats {
            min_obs: f64::INFINITY,
            min_uav: f64::INFINITY,
            energy_j: 0.0,
            ret: 0.0,
            eas_interventions: 0,
            near_obstacle_steps: 0,
            uavs_collided: 0,
            collided: false,
        };
        self.size_grid_cells();
        self.compute_distances();
        self.track_minima();
        self.build_observations();
        &self.obs
    }

    /// With a size range: this episode's size, drawn uniformly from its own stream of the
    /// seed (so the spawn stream, and with it the episode, is that of `swarm-<size>`), and
    /// that size's geometry in `sc`. Without one: all `n_uavs`.
    fn draw_size(&mut self, seed: u64) {
        let Some(run) = self.run.as_deref() else {
            self.active = self.sc.n_uavs;
            return;
        };
        let [lo, hi] = run.swarm_sizes.unwrap_or([run.n_uavs, run.n_uavs]);
        let mut rng = SeedRng::seed_from_u64(derive_seed(&[seed, purpose::SWARM_SIZE]));
        let n = rng.random_range(lo..=hi).min(run.n_uavs);
        self.sc.clone_from(run);
        self.sc.apply_swarm_geometry(n);
        self.active = n;
    }

    /// The swarm at its spawn points, heading +x at the scenario's speed; with a size range
    /// the slots past this episode's size are parked, still, at the lattice's centre (they
    /// start removed, so nothing senses or meets them).
    fn spawn_uavs(&mut self) {
        self.uavs.clear();
        let v0 = Vector2::new(self.sc.uav_speed, 0.0);
        for p in self.sc.spawn_points_of(self.active) {
            let pos = Vector2::new(p[0], p[1]);
            self.uavs.push(UavState {
                pos,
                heading: 0.0,
                vel: v0,
                start: pos,
            });
        }
        let park = Vector2::new(self.sc.spawn_center[0], self.sc.spawn_center[1]);
        self.uavs.resize(
            self.sc.n_uavs,
            UavState {
                pos: park,
                heading: 0.0,
                vel: Vector2::zeros(),
                start: park,
            },
        );
    }

    /// This episode's obstacles (their count drawn when it is random), each on a side with a
    /// jitter along it, flying straight across or at the swarm's centroid.
    fn spawn_obstacles(&mut self, rng: &mut SeedRng) {
        let sc = &self.sc;
        let flying = &self.uavs[..self.active];
        let centroid =
            flying.iter().fold(Vector2::zeros(), |acc, u| acc + u.pos) / flying.len().max(1) as f64;
        let count = match sc.obstacles.count {
            ObstacleCount::Fixed => sc.n_obstacles,
            ObstacleCount::Random => rng.random_range(1..=sc.n_obstacles),
        };
        self.obstacles.clear();
        let o = &sc.obstacles;
        // Drawn only when the option is on, so the default episodes keep their seeds.
        let paired = o.pair_prob > 0.0 && rng.random::<f64>() < o.pair_prob;
        let mut first: Option<(u8, f64)> = None;
        for _ in 0..count {
            let (side, jitter) = match first {
                Some((side, j0)) if paired => {
                    let w = 2.0 * sc.safety.d_obs;
                    let j = j0 + rng.random_range(-w..=w);
                    (side, j.clamp(-o.jitter, o.jitter))
                }
                _ => draw_side(o, rng),
            };
            first.get_or_insert((side, jitter));
            // Drawn only for intercept courses, so the other aims keep their seeds.
            let target = (o.aim == Aim::Intercept).then(|| {
                let k = rng.random_range(0..flying.len());
                (flying[k].pos, flying[k].vel)
            });
            let (pos, vel) = obstacle_spawn(o, side, jitter, centroid, target);
            self.obstacles.push(ObstacleState {
                pos,
                vel,
                detected: false,
            });
        }
    }
}

/// An independent obstacle's side (0 right, 1 top, 2 bottom) and its jitter along the side.
fn draw_side(o: &ObstacleSpawn, rng: &mut SeedRng) -> (u8, f64) {
    let side = match o.sides {
        Sides::Right => 0,
        Sides::Any => rng.random_range(0..3u8),
    };
    let jitter = if o.jitter > 0.0 {
        rng.random_range(-o.jitter..=o.jitter)
    } else {
        0.0
    };
    (side, jitter)
}

/// The earliest time `t > 0` and point at which something leaving `from` at `speed` (in a
/// straight line) meets a target at `target + target_vel * t`, or `None` when it never can.
///
/// Solves `|target + target_vel t - from| = speed t`, i.e. `(|v|^2 - s^2) t^2 + 2 (D.v) t +
/// |D|^2 = 0` with `D = target - from`; with equal speeds the equation is linear and has a
/// root only when the target moves towards `from` (`D.v < 0`).
pub(crate) fn intercept(
    from: Vector2<f64>,
    speed: f64,
    target: Vector2<f64>,
    target_vel: Vector2<f64>,
) -> Option<(f64, Vector2<f64>)> {
    let d = target - from;
    let a = target_vel.norm_squared() - speed * speed;
    let b = 2.0 * d.dot(&target_vel);
    let c = d.norm_squared();
    if c == 0.0 {
        return None;
    }
    let scale = target_vel.norm_squared().max(speed * speed);
    let t = if a.abs() <= 1e-12 * scale {
        (b < 0.0).then(|| -c / b)?
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        let (r1, r2) = ((-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a));
        let (lo, hi) = (r1.min(r2), r1.max(r2));
        if lo > 0.0 {
            lo
        } else if hi > 0.0 {
            hi
        } else {
            return None;
        }
    };
    (t.is_finite() && t > 0.0).then(|| (t, target + target_vel * t))
}

/// Position and velocity of an obstacle spawned on `side` with `jitter` along it, aimed as
/// the scenario says (`centroid`: the swarm's centroid at spawn time; `target`: the position
/// and velocity of the UAV an intercept course is aimed at).
fn obstacle_spawn(
    o: &ObstacleSpawn,
    side: u8,
    jitter: f64,
    centroid: Vector2<f64>,
    target: Option<(Vector2<f64>, Vector2<f64>)>,
) -> (Vector2<f64>, Vector2<f64>) {
    let (pos, heading) = match side {
        0 => (
            Vector2::new(o.right[0], o.right[1] + jitter),
            std::f64::consts::PI,
        ),
        1 => (
            Vector2::new(o.top[0] + jitter, o.top[1]),
            -std::f64::consts::FRAC_PI_2,
        ),
        _ => (
            Vector2::new(o.bottom[0] + jitter, o.bottom[1]),
            std::f64::consts::FRAC_PI_2,
        ),
    };
    let heading = match o.aim {
        Aim::Straight => heading,
        Aim::Swarm => {
            let d = centroid - pos;
            d.y.atan2(d.x)
        }
        Aim::Intercept => match target {
            Some((at, vel)) => {
                let aim = intercept(pos, o.speed, at, vel).map_or(at, |(_, p)| p);
                let d = aim - pos;
                if d.norm_squared() > 0.0 {
                    d.y.atan2(d.x)
                } else {
                    heading
                }
            }
            None => heading,
        },
    };
    let vel = Vector2::new(heading.cos(), heading.sin()) * o.speed;
    (pos, vel)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intercept_by_hand() {
        // Equal speeds 5 m/s. Obstacle at (200, 100); UAV at (0, 0) flying +x. D = (-200,
        // -100), D.v = -1000, |D|^2 = 50000: t = 50000 / 2000 = 25 s, the UAV at (125, 0),
        // 125 m from the obstacle's start along -x and 100 m along -y: sqrt(75^2 + 100^2) =
        // 125 = 5 * 25.
        let (t, p) = intercept(
            Vector2::new(200.0, 100.0),
            5.0,
            Vector2::zeros(),
            Vector2::new(5.0, 0.0),
        )
        .unwrap();
        assert!((t - 25.0).abs() < 1e-12, "{t}");
        assert!((p - Vector2::new(125.0, 0.0)).norm() < 1e-9, "{p}");
        // A UAV flying away at the same speed cannot be caught.
        assert!(
            intercept(
                Vector2::new(-10.0, 0.0),
                5.0,
                Vector2::zeros(),
                Vector2::new(5.0, 0.0)
            )
            .is_none()
        );
        // A faster obstacle (10 m/s) from behind: (100 t)^2... D = (100, 0), v = (5, 0):
        // -75 t^2 + 1000 t + 10000 = 0 -> t = 20 (the other root is negative).
        let (t, _) = intercept(
            Vector2::new(-100.0, 0.0),
            10.0,
            Vector2::zeros(),
            Vector2::new(5.0, 0.0),
        )
        .unwrap();
        assert!((t - 20.0).abs() < 1e-9, "{t}");
    }

    #[test]
    fn intercept_courses_meet_their_target_and_fall_back_to_its_position() {
        use crate::scenario::{Aim, ObstacleSpawn};
        let o = ObstacleSpawn {
            aim: Aim::Intercept,
            right: [200.0, 100.0],
            jitter: 0.0,
            ..ObstacleSpawn::default()
        };
        let target = (Vector2::zeros(), Vector2::new(5.0, 0.0));
        let (pos, vel) = obstacle_spawn(&o, 0, 0.0, Vector2::zeros(), Some(target));
        // Heading towards (125, 0): atan2(-100, -75).
        let want = (-100.0f64).atan2(-75.0);
        assert!((vel.y.atan2(vel.x) - want).abs() < 1e-12);
        assert!((pos + vel * 25.0 - Vector2::new(125.0, 0.0)).norm() < 1e-9);
        // Behind a UAV that flies away: aimed at its current position instead.
        let behind = (Vector2::new(300.0, 100.0), Vector2::new(5.0, 0.0));
        let (_, vel) = obstacle_spawn(&o, 0, 0.0, Vector2::zeros(), Some(behind));
        assert!((vel - Vector2::new(5.0, 0.0)).norm() < 1e-12, "{vel}");
    }
}
