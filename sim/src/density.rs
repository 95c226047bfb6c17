//! How crowded a scene is for one UAV, measured on straight flight (docs/scenario.md, "The
//! swarm-N family").
//!
//! [`measure`] spawns the episodes of seeds `first_seed ..` exactly as [`MacaEnv::reset`]
//! does, lets every UAV fly its planned path (+x at `uav_speed`) and every obstacle its
//! straight line, ignores collisions, and asks for each UAV and obstacle whether their
//! straight paths bring them within `d_obs` of each other *at the same time* before the
//! episode would end (every obstacle outside the arena, or `max_steps`). Closest approaches
//! are taken in continuous time, so they do not depend on the collision check's sampling.
//! From these "meetings" it reports, per UAV and averaged over UAVs and episodes:
//!
//! - `lane_conflict`: the probability of meeting at least one obstacle (a UAV that flew
//!   straight would collide: it has to act);
//! - `multi_conflict`: the probability of meeting two or more distinct obstacles (the
//!   "walls": two dodges, or one dodge that must not run into the second obstacle);
//! - `mean_obstacles_met`: the mean number of obstacles met.
//!
//! It also checks feasibility: the closest any obstacle spawns to any UAV (which should exceed
//! the sensing radius, so every obstacle is first seen coming) and the closest two UAVs spawn.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::env::MacaEnv;
use crate::error::SimError;
use crate::scenario::Scenario;

/// The density of one scenario over a range of seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DensityReport {
    /// Scenario name.
    pub scenario: String,
    /// Swarm size N.
    pub n_uavs: usize,
    /// Obstacle count M (the maximum, with a random count).
    pub n_obstacles: usize,
    /// Episodes measured (seeds `first_seed .. first_seed + episodes`).
    pub episodes: u64,
    /// First seed.
    pub first_seed: u64,
    /// Probability that a UAV flying straight meets at least one obstacle, in [0, 1].
    pub lane_conflict: f64,
    /// Probability that it meets two or more distinct obstacles, in [0, 1].
    pub multi_conflict: f64,
    /// Mean number of obstacles a UAV flying straight meets.
    pub mean_obstacles_met: f64,
    /// Mean episode length in steps when every UAV flies straight and nothing collides.
    pub mean_steps: f64,
    /// Smallest distance from an obstacle's spawn point to a UAV's, over every episode,
    /// metres (feasible when above the sensing radius).
    pub min_spawn_gap_obstacle: f64,
    /// Smallest distance between two UAVs at spawn, metres (`None` for one UAV; feasible
    /// when above d_v2v).
    pub min_spawn_gap_uav: Option<f64>,
    /// The scenario's sensing radius, metres (for comparing with the spawn gap).
    pub sensing_radius: f64,
}

/// Closest distance over `tau in [0, horizon]` between two points starting `r0` apart
/// (second minus first) whose relative velocity is `dv`.
fn closest_approach(r0: Vector2<f64>, dv: Vector2<f64>, horizon: f64) -> f64 {
    let len2 = dv.norm_squared();
    let tau = if len2 > 0.0 {
        (-r0.dot(&dv) / len2).clamp(0.0, horizon)
    } else {
        0.0
    };
    (r0 + dv * tau).norm()
}

/// Measures the density of `scenario` over seeds `first_seed .. first_seed + episodes`.
///
/// Errors: an invalid scenario, no episodes, or seeds that run past `u64::MAX`.
pub fn measure(
    scenario: &Scenario,
    episodes: u64,
    first_seed: u64,
) -> Result<DensityReport, SimError> {
    if episodes == 0 || first_seed.checked_add(episodes - 1).is_none() {
        return Err(SimError::SeedRange {
            first_seed,
            episodes,
        });
    }
    let mut env = MacaEnv::new(scenario.clone())?;
    let n = scenario.n_uavs;
    let (w, h) = (scenario.arena_width, scenario.arena_height);
    let dt = scenario.dt;
    let d_obs = scenario.safety.d_obs;
    let uav_vel = Vector2::new(scenario.uav_speed, 0.0);
    let (mut any, mut multi, mut met_total, mut steps_total) = (0u64, 0u64, 0u64, 0u64);
    let mut gap_obstacle = f64::INFINITY;
    let mut met = vec![0u32; n];
    for seed in first_seed..=first_seed + (episodes - 1) {
        env.reset(seed);
        let obstacles: Vec<(Vector2<f64>, Vector2<f64>)> =
            env.obstacles().iter().map(|o| (o.pos, o.vel)).collect();
        // The step at which the episode would end: every obstacle outside the arena.
        let outside = |p: Vector2<f64>| p.x < 0.0 || p.x > w || p.y < 0.0 || p.y > h;
        let end = (1..=scenario.max_steps)
            .find(|&t| {
                let tau = dt * f64::from(t);
                obstacles.iter().all(|&(p, v)| outside(p + v * tau))
            })
            .unwrap_or(scenario.max_steps);
        steps_total += u64::from(end);
        let horizon = dt * f64::from(end);
        met.fill(0);
        for (i, u) in env.uavs().iter().enumerate() {
            for &(p, v) in &obstacles {
                let r0 = p - u.pos;
                gap_obstacle = gap_obstacle.min(r0.norm());
                if closest_approach(r0, v - uav_vel, horizon) <= d_obs {
                    met[i] += 1;
                }
            }
        }
        for &k in &met {
            any += u64::from(k >= 1);
            multi += u64::from(k >= 2);
            met_total += u64::from(k);
        }
    }
    let pts = scenario.spawn_points();
    let mut gap_uav = f64::INFINITY;
    for (a, p) in pts.iter().enumerate() {
        for q in &pts[a + 1..] {
            gap_uav = gap_uav.min((p[0] - q[0]).hypot(p[1] - q[1]));
        }
    }
    let samples = (episodes * n as u64) as f64;
    Ok(DensityReport {
        scenario: scenario.name.clone(),
        n_uavs: n,
        n_obstacles: scenario.n_obstacles,
        episodes,
        first_seed,
        lane_conflict: any as f64 / samples,
        multi_conflict: multi as f64 / samples,
        mean_obstacles_met: met_total as f64 / samples,
        mean_steps: steps_total as f64 / episodes as f64,
        min_spawn_gap_obstacle: gap_obstacle,
        min_spawn_gap_uav: (n >= 2).then_some(gap_uav),
        sensing_radius: scenario.sensing.radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_approach_by_hand() {
        // Head-on, 100 m apart along x and 10 m along y, closing at 10 m/s: 10 m at 10 s.
        let r0 = Vector2::new(100.0, 10.0);
        let dv = Vector2::new(-10.0, 0.0);
        assert!((closest_approach(r0, dv, 60.0) - 10.0).abs() < 1e-12);
        // The episode ends before they meet: at 5 s they are 50 m apart along x.
        assert!((closest_approach(r0, dv, 5.0) - 50.0f64.hypot(10.0)).abs() < 1e-9);
        // Moving apart: the start is the closest.
        assert!((closest_approach(r0, -dv, 60.0) - r0.norm()).abs() < 1e-12);
    }

    #[test]
    fn four_u_two_o_matches_its_lane_geometry() {
        // 4U2O: lanes y = 100, 150 (two UAVs), 200; obstacles y ~ U[100, 200] heading -x, so a
        // UAV meets one obstacle with probability 0.2 (outer lanes) or 0.4 (middle lane, both
        // UAVs: the obstacle reaches x = 0 before the episode ends). Two independent
        // obstacles: P(>= 1) = mean of 0.36, 0.64, 0.64, 0.36 = 0.5; P(2) = mean of 0.04,
        // 0.16, 0.16, 0.04 = 0.1; mean met = 2 x 0.3 = 0.6.
        let r = measure(&Scenario::named("4u2o").unwrap(), 4000, 0).unwrap();
        assert!((r.lane_conflict - 0.5).abs() < 0.02, "{r:?}");
        assert!((r.multi_conflict - 0.1).abs() < 0.015, "{r:?}");
        assert!((r.mean_obstacles_met - 0.6).abs() < 0.03, "{r:?}");
        assert!(r.min_spawn_gap_obstacle > 140.0, "{r:?}");
        assert!(measure(&Scenario::named("4u2o").unwrap(), 0, 0).is_err());
    }
}
