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

/// A swarm size as a preset name writes it: ASCII digits only (`None` otherwise). Too many
/// digits for a `usize` is still a size, just far too large (refused by the range check).
pub(crate) fn parse_size(digits: &str) -> Option<usize> {
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some(digits.parse().unwrap_or(usize::MAX))
}

/// What of a `swarm-N` scene grows with N: everything [`Scenario::swarm`] computes from the
/// lattice's extent. A scene with a size range applies the geometry of each episode's size.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Geometry {
    n_obstacles: usize,
    arena_width: f64,
    arena_height: f64,
    spawn_center: [f64; 2],
    max_steps: u32,
    right: [f64; 2],
    top: [f64; 2],
    bottom: [f64; 2],
    jitter: f64,
}

impl Geometry {
    /// The geometry of `n_uavs` UAVs (obstacle speed `speed`, time step `dt`).
    fn of(n_uavs: usize, speed: f64, dt: f64) -> Self {
        let s = SWARM_SPACING;
        let (cols, rows) = grid_shape(n_uavs);
        let wx = (cols - 1) as f64 * s;
        let wy = (rows - 1) as f64 * s;
        let right_x = LEFT + wx + GAP_RIGHT;
        let arena_width = right_x + MARGIN;
        let arena_height = BOTTOM + wy + GAP_SIDE + MARGIN;
        let mid_y = BOTTOM + 0.5 * wy;
        let mid_x = LEFT + 0.5 * wx;
        Self {
            n_obstacles: swarm_obstacle_count(n_uavs),
            arena_width,
            arena_height,
            spawn_center: [LEFT + 0.5 * wx, mid_y],
            // Long enough for an obstacle to cross the arena along its diagonal-ish path and
            // leave; an episode normally ends when the last obstacle has left.
            max_steps: ((arena_width + arena_height) / (speed * dt)).ceil() as u32,
            // Right: mid-height. Top and bottom: above and below the lattice's centre.
            right: [right_x, mid_y],
            top: [mid_x, BOTTOM + wy + GAP_SIDE],
            bottom: [mid_x, BOTTOM - GAP_SIDE],
            // One half-width for every side (the lattice is at least as wide as it is tall):
            // it spans the rows for the right side and the columns for the top and bottom,
            // each with a margin.
            jitter: 0.5 * wx.max(wy) + JITTER_EXTRA,
        }
    }

    /// Writes this geometry into `sc`.
    fn apply(&self, sc: &mut Scenario) {
        sc.n_obstacles = self.n_obstacles;
        sc.arena_width = self.arena_width;
        sc.arena_height = self.arena_height;
        sc.spawn_center = self.spawn_center;
        sc.max_steps = self.max_steps;
        sc.obstacles.right = self.right;
        sc.obstacles.top = self.top;
        sc.obstacles.bottom = self.bottom;
        sc.obstacles.jitter = self.jitter;
    }
}

fn size_error(n_uavs: usize) -> ScenarioError {
    ScenarioError::Invalid {
        field: "n_uavs".to_owned(),
        reason: format!(
            "the swarm-N family takes N in {SWARM_MIN_UAVS}..={MAX_ENTITIES} UAVs, got {n_uavs}"
        ),
    }
}

impl Scenario {
    /// The family's scene for `n_uavs` UAVs, named `swarm-<n_uavs>`: a lattice `SWARM_SPACING`
    /// apart, obstacles from every side on intercept courses, collisions remove UAVs, and one
    /// observation layout (K_n = K_o = 4, dimension 56) for every N. An N outside
    /// `2..=MAX_ENTITIES` is an error naming `n_uavs`.
    pub fn swarm(n_uavs: usize) -> Result<Self, ScenarioError> {
        if !(SWARM_MIN_UAVS..=MAX_ENTITIES).contains(&n_uavs) {
            return Err(size_error(n_uavs));
        }
        let base = Self::default();
        let mut scenario = Self {
            name: format!("swarm-{n_uavs}"),
            n_uavs,
            formation: Formation::Grid {
                spacing: SWARM_SPACING,
            },
            on_collision: OnCollision::RemoveUav,
            obstacles: ObstacleSpawn {
                sides: Sides::Any,
                aim: Aim::Intercept,
                count: ObstacleCount::Fixed,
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
        Geometry::of(n_uavs, scenario.obstacles.speed, scenario.dt).apply(&mut scenario);
        scenario.validate()?;
        Ok(scenario)
    }

    /// The family's scene with a size per episode, named `swarm-<lo>..<hi>` (both ends
    /// included): each episode draws N uniformly from `lo..=hi` (from its seed) and is the
    /// `swarm-N` episode of that seed, laid into `hi` slots whose last `hi - N` start removed
    /// (all-zero observation rows, no reward). One replay then holds every size, and the
    /// per-UAV critic learns from the UAVs that fly. An error names the bad bound.
    pub fn swarm_range(lo: usize, hi: usize) -> Result<Self, ScenarioError> {
        if !(SWARM_MIN_UAVS..=MAX_ENTITIES).contains(&lo) {
            return Err(size_error(lo));
        }
        if hi <= lo {
            return Err(ScenarioError::Invalid {
                field: "swarm_sizes".to_owned(),
                reason: format!(
                    "swarm-{lo}..{hi}: the upper size must exceed the lower one (for one size \
                     write swarm-{lo})"
                ),
            });
        }
        let mut scenario = Self::swarm(hi)?;
        scenario.name = format!("swarm-{lo}..{hi}");
        scenario.swarm_sizes = Some([lo, hi]);
        scenario.validate()?;
        Ok(scenario)
    }

    /// Writes the geometry of a `swarm-n` scene (arena, obstacle count, spawn lines and their
    /// jitter, episode length) into this scenario: what an episode of `n` UAVs of a
    /// [`Scenario::swarm_range`] scene flies in. Everything else (sensing, reward, EAS, the
    /// `n_uavs` slots) is kept.
    pub fn apply_swarm_geometry(&mut self, n: usize) {
        Geometry::of(n, self.obstacles.speed, self.dt).apply(self);
    }
}
