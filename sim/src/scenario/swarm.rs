//! The `swarm-N` family: scenes for any swarm size N >= 2 whose *local* difficulty is that of
//! the paper's 4U2O (docs/scenario.md, "The swarm-N family").
//!
//! The swarm flies in a square-ish lattice, obstacles enter from the right, the top or the
//! bottom on an intercept course with one UAV drawn at random, and a collision removes the
//! UAVs in it instead of ending the episode. Everything that has to grow with N (the arena,
//! the obstacles' spawn bands, the obstacle count, the episode length) is computed here from
//! the lattice's extent; what has to stay fixed for one policy to fly every N (sensing, the
//! observation layout, speeds, safeguard distances, D_max) keeps the paper's values. The
//! constants were tuned with `maca_sim::density::measure` until swarm-8, swarm-16 and swarm-64
//! came within 20 % of 4U2O on the lane-conflict and multi-conflict rates.

use super::{
    Aim, Formation, MAX_ENTITIES, ObstacleCount, ObstacleSpawn, OnCollision, RewardConfig,
    Scenario, Sensing, Sides, grid_shape,
};
use crate::error::ScenarioError;

/// Smallest swarm of the family.
pub const SWARM_MIN_UAVS: usize = 2;

/// Lattice spacing, metres. Below the 50 m sensing radius, so each UAV senses its four
/// lattice neighbours (the diagonal ones, 56.6 m away, it does not), and far above
/// d_v2v = 5 m; a UAV dodging an obstacle by d_obs = 20 m stays clear of its neighbours' lanes.
pub const SWARM_SPACING: f64 = 40.0;

/// The family's per-UAV collision penalty C: a removed UAV earns -10 for the step it
/// collides in. Its lost future reward (up to +1 per remaining step) already makes removal
/// costly; -10 makes the colliding step itself clearly the worst a UAV can have (the lowest
/// Eq. 1 term of a surviving UAV in one step is about -3: flying backwards, a full turn, a
/// deviation near D_max), without letting one crash outweigh tens of steps of good flight in
/// the critic's targets.
pub const SWARM_COLLISION_PENALTY: f64 = 10.0;

/// Left edge of the lattice, metres (the arena starts at x = 0).
const LEFT: f64 = 50.0;
/// Bottom edge of the lattice, metres.
const BOTTOM: f64 = 150.0;
/// Gap from the lattice's right edge to the right-side spawn line, metres: 4U2O's 150 m.
const GAP_RIGHT: f64 = 150.0;
/// Gap from the lattice's top (bottom) row to the top (bottom) spawn line, metres.
const GAP_SIDE: f64 = 100.0;
/// The arena reaches this far beyond every spawn line, metres.
const MARGIN: f64 = 50.0;
/// The jitter along each side covers the lattice (its rows on the right side, its columns on
/// the top and bottom) and this much beyond it, metres.
const JITTER_EXTRA: f64 = 25.0;
/// Obstacles per UAV^(1/2): see [`swarm_obstacle_count`].
const OBSTACLES_PER_SQRT_N: f64 = 0.9;

/// The family's obstacle count M(N) = max(1, round(0.9 sqrt N)). An obstacle aimed at a
/// lattice of side ~ sqrt(N) crosses ~ sqrt(N) UAVs' paths, so a fixed share of UAVs meeting
/// an obstacle needs M to grow as sqrt(N); the factor was tuned against 4U2O's density.
pub fn swarm_obstacle_count(n_uavs: usize) -> usize {
    ((OBSTACLES_PER_SQRT_N * (n_uavs as f64).sqrt()).round() as usize).max(1)
}

impl Scenario {
    /// The family's scene for `n_uavs` UAVs, named `swarm-<n_uavs>`: a lattice `SWARM_SPACING`
    /// apart, obstacles from every side on intercept courses, collisions remove UAVs, and one
    /// observation layout (K_n = K_o = 4, dimension 56) for every N. An N outside
    /// `2..=MAX_ENTITIES` is an error naming `n_uavs`.
    pub fn swarm(n_uavs: usize) -> Result<Self, ScenarioError> {
        if !(SWARM_MIN_UAVS..=MAX_ENTITIES).contains(&n_uavs) {
            return Err(ScenarioError::Invalid {
                field: "n_uavs".to_owned(),
                reason: format!(
                    "the swarm-N family takes N in {SWARM_MIN_UAVS}..={MAX_ENTITIES} UAVs, got \
                     {n_uavs}"
                ),
            });
        }
        let base = Self::default();
        let s = SWARM_SPACING;
        let (cols, rows) = grid_shape(n_uavs);
        let wx = (cols - 1) as f64 * s;
        let wy = (rows - 1) as f64 * s;
        let right_x = LEFT + wx + GAP_RIGHT;
        let arena_width = right_x + MARGIN;
        let arena_height = BOTTOM + wy + GAP_SIDE + MARGIN;
        let mid_y = BOTTOM + 0.5 * wy;
        let mid_x = LEFT + 0.5 * wx;
        let speed = base.obstacles.speed;
        // Long enough for an obstacle to cross the arena along its diagonal-ish path and
        // leave; an episode normally ends when the last obstacle has left.
        let max_steps = ((arena_width + arena_height) / (speed * base.dt)).ceil() as u32;
        let scenario = Self {
            name: format!("swarm-{n_uavs}"),
            n_uavs,
            n_obstacles: swarm_obstacle_count(n_uavs),
            arena_width,
            arena_height,
            spawn_center: [LEFT + 0.5 * wx, mid_y],
            formation: Formation::Grid { spacing: s },
            on_collision: OnCollision::RemoveUav,
            max_steps,
            obstacles: ObstacleSpawn {
                sides: Sides::Any,
                aim: Aim::Intercept,
                count: ObstacleCount::Fixed,
                // Right: mid-height. Top and bottom: above and below the lattice's centre.
                right: [right_x, mid_y],
                top: [mid_x, BOTTOM + wy + GAP_SIDE],
                bottom: [mid_x, BOTTOM - GAP_SIDE],
                // One half-width for every side (the lattice is at least as wide as it is
                // tall): it spans the rows for the right side and the columns for the top and
                // bottom, each with a margin.
                jitter: 0.5 * wx.max(wy) + JITTER_EXTRA,
                ..base.obstacles.clone()
            },
            sensing: Sensing {
                k_neighbors: 4,
                k_obstacles: 4,
                ..Sensing::default()
            },
            reward: RewardConfig {
                collision_penalty: SWARM_COLLISION_PENALTY,
                ..RewardConfig::default()
            },
            ..base
        };
        scenario.validate()?;
        Ok(scenario)
    }
}
