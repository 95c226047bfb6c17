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
        };
        self.compute_distances();
        self.track_minima();
        self.build_observations();
        &self.obs
    }

    /// The swarm at its spawn points, heading +x at the scenario's speed.
    fn spawn_uavs(&mut self) {
        self.uavs.clear();
        let v0 = Vector2::new(self.sc.uav_speed, 0.0);
        for p in self.sc.spawn_points() {
            let pos = Vector2::new(p[0], p[1]);
            self.uavs.push(UavState {
                pos,
                heading: 0.0,
                vel: v0,
                start: pos,
            });
        }
    }

    /// This episode's obstacles (their count drawn when it is random), each on a side with a
    /// jitter along it, flying straight across or at the swarm's centroid.
    fn spawn_obstacles(&mut self, rng: &mut SeedRng) {
        let sc = &self.sc;
        let centroid = self
            .uavs
            .iter()
            .fold(Vector2::zeros(), |acc, u| acc + u.pos)
            / sc.n_uavs as f64;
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
            let (pos, vel) = obstacle_spawn(o, side, jitter, centroid);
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

/// Position and velocity of an obstacle spawned on `side` with `jitter` along it, aimed as
/// the scenario says (`centroid`: the swarm's centroid at spawn time).
fn obstacle_spawn(
    o: &ObstacleSpawn,
    side: u8,
    jitter: f64,
    centroid: Vector2<f64>,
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
    };
    let vel = Vector2::new(heading.cos(), heading.sin()) * o.speed;
    (pos, vel)
}
