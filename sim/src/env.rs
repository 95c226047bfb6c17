//! MACAEnv: N UAVs flying a pre-planned horizontal path while M point obstacles cross the
//! arena (docs/model.md, Environment).
//!
//! One step: obstacles move, then each UAV turns by `a_i * yaw_max` and moves `speed * dt`
//! along its new heading; collisions are judged (end points, or swept segments); the global
//! reward of Eq. 1 is paid; the episode terminates on a collision or once every obstacle has
//! left the arena, and is truncated at `max_steps`. Observations of every UAV are written into
//! one buffer owned by the environment (no allocation per step).
//!
//! With `on_collision = "remove_uav"` (the `swarm-N` family) a collision removes the UAVs in
//! it instead: a removed UAV stays where it is, is sensed by no one, collides with nothing,
//! earns nothing and observes an all-zero row; the episode terminates once every obstacle has
//! left or every UAV is removed. Proximity (observations, collisions) comes from distance
//! matrices for small swarms and from a spatial grid for large ones ([`Proximity`]), with the
//! same results either way.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::eas::{EasDecision, EasParams, LocalView, eas};
use crate::energy::EnergyMeter;
use crate::error::{ScenarioError, SimError};
use crate::layout::ObsLayout;
use crate::metrics::EpisodeMetrics;
use crate::rng::{derive_seed, purpose};
use crate::scenario::Scenario;

// Defined with the metrics, which read it (so metrics.rs imports nothing from here); this
// path stays.
pub use crate::metrics::Outcome;

mod collide;
pub(crate) use collide::swept_distance;
mod grid;
mod observe;
mod spawn;
mod step;

/// How a step finds which entities are near each UAV. Both give the same observations,
/// collisions and metrics bit for bit; they differ in cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Proximity {
    /// Every UAV-UAV and UAV-obstacle distance, `n x n` and `n x m` matrices: the faster for
    /// small swarms (the paper's scenes).
    Matrix,
    /// A uniform spatial grid: O(N) per step (the `swarm-N` family's large swarms).
    Grid,
}

/// Swarms of at least this many UAVs use the grid by default ([`Proximity::for_scenario`]).
/// Measured with `maca bench env --proximity matrix|grid` (BENCHMARKS.md, "Swarm family"):
/// the matrices are faster up to swarm-32 (5.3 against 3.9 M agent-steps/s), the grid from
/// swarm-48 on (4.6 against 2.9).
pub const GRID_MIN_UAVS: usize = 40;

impl Proximity {
    /// The default for `scenario`: the grid from [`GRID_MIN_UAVS`] UAVs on, else the matrices.
    pub fn for_scenario(scenario: &Scenario) -> Self {
        if scenario.n_uavs >= GRID_MIN_UAVS {
            Proximity::Grid
        } else {
            Proximity::Matrix
        }
    }
}

/// What collided.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Collision {
    /// UAV `uav` within d_obs of obstacle `obstacle`.
    UavObstacle {
        /// UAV index.
        uav: usize,
        /// Obstacle index.
        obstacle: usize,
        /// The distance that was judged (end point or swept minimum), metres.
        distance: f64,
    },
    /// UAVs `a` and `b` within d_v2v of each other.
    UavUav {
        /// First UAV index.
        a: usize,
        /// Second UAV index.
        b: usize,
        /// The distance that was judged, metres.
        distance: f64,
    },
}

/// The result of one step. Borrows the environment's observation buffer.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// Observations of every UAV after the step, `n_uavs x dim`, row-major.
    pub obs: &'a [f32],
    /// Observation dimension (row length of `obs`).
    pub dim: usize,
    /// Global reward R_t of Eq. 1 (with `remove_uav`, the sum of the per-UAV rewards,
    /// [`MacaEnv::uav_rewards`]).
    pub reward: f64,
    /// The episode ended by a collision or by clearing every obstacle (with `remove_uav`: by
    /// clearing every obstacle or by every UAV being removed; a removal that leaves UAVs
    /// flying is not terminal).
    pub terminated: bool,
    /// The episode was cut at `max_steps`.
    pub truncated: bool,
    /// Set when the episode ended with this step.
    pub outcome: Option<Outcome>,
    /// Collisions of this step (with `end_episode`, empty unless `outcome` is `Collision`;
    /// with `remove_uav`, the collisions that removed UAVs in this step).
    pub collisions: &'a [Collision],
}

impl Step<'_> {
    /// Observation of UAV `i`.
    pub fn obs_of(&self, i: usize) -> &[f32] {
        &self.obs[i * self.dim..(i + 1) * self.dim]
    }

    /// Whether the episode ended.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One UAV's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UavState {
    /// Position, metres.
    pub pos: Vector2<f64>,
    /// Heading, radians in (-pi, pi].
    pub heading: f64,
    /// Velocity of the last move (the spawn velocity before the first), m/s.
    pub vel: Vector2<f64>,
    /// Spawn point: the pre-planned path starts here.
    pub start: Vector2<f64>,
}

/// One obstacle's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleState {
    /// Position, metres.
    pub pos: Vector2<f64>,
    /// Constant velocity, m/s.
    pub vel: Vector2<f64>,
    /// Seen by some UAV (used when detections are shared).
    pub detected: bool,
}

/// The running statistics of the current episode.
#[derive(Debug, Clone, Copy)]
struct Stats {
    min_obs: f64,
    min_uav: f64,
    energy_j: f64,
    ret: f64,
    eas_interventions: u32,
    /// Steps counted by the authors' `avoid_times` (docs/model.md, Metrics).
    near_obstacle_steps: u32,
    /// UAVs in the episode's collisions (with `remove_uav`: every UAV removed).
    uavs_collided: u32,
    /// Some collision happened in this episode.
    collided: bool,
}

/// The MACAEnv simulator. See the module documentation.
#[derive(Debug, Clone)]
pub struct MacaEnv {
    sc: Scenario,
    layout: ObsLayout,
    eas_params: EasParams,
    energy: EnergyMeter,
    yaw_max: f64,
    seed: u64,
    t: u32,
    done: bool,
    outcome: Option<Outcome>,
    uavs: Vec<UavState>,
    obstacles: Vec<ObstacleState>,
    obs: Vec<f32>,
    collisions: Vec<Collision>,
    /// How proximity is computed.
    prox: Proximity,
    /// Pairwise UAV-UAV distances, n x n (empty with the grid).
    d_uu: Vec<f64>,
    /// UAV-obstacle distances, n x m (empty with the grid).
    d_uo: Vec<f64>,
    /// The grid's candidate lists (unused with the matrices).
    near: grid::Near,
    /// The scenario as configured when it has a size range (`swarm_sizes`): `sc` is then
    /// the current episode's (its geometry for the drawn size); `None` otherwise.
    run: Option<Box<Scenario>>,
    /// UAVs in the current episode: `n_uavs`, or the size drawn from a size range (the slots
    /// past it start removed).
    active: usize,
    /// Whether each UAV is still flying (always all true with `end_episode`).
    alive: Vec<bool>,
    /// UAVs still flying.
    n_alive: usize,
    /// Per-UAV reward of the last step.
    uav_rewards: Vec<f64>,
    /// Scratch for the nearest-first slot selection.
    scratch: Vec<(f64, usize)>,
    prev_pos: Vec<Vector2<f64>>,
    prev_obs_pos: Vec<Vector2<f64>>,
    view: LocalView,
    stats: Stats,
}

/// Checks a joint action before anything moves: `want` entries, each finite and in [-1, 1]
/// (actions are never clipped silently). `agent` in the error is the index into `actions`.
/// This is [`crate::eas::check_executed_actions`] with the limit 1 (the policy's range).
pub fn check_actions(actions: &[f32], want: usize) -> Result<(), SimError> {
    crate::eas::check_executed_actions(actions, want, 1.0)
}

/// Wraps an angle to (-pi, pi].
pub(crate) fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    // Headings stay in (-pi, pi] and one turn is at most pi, so one correction is the common
    // case; the remainder only runs for hand-made states.
    let mut a = if (-3.0 * PI..=3.0 * PI).contains(&a) {
        a
    } else {
        a % TAU
    };
    if a <= -PI {
        a += TAU;
    } else if a > PI {
        a -= TAU;
    }
    a
}

impl MacaEnv {
    /// An environment for `scenario` (validated here), reset with seed 0.
    pub fn new(scenario: Scenario) -> Result<Self, ScenarioError> {
        scenario.validate()?;
        let n = scenario.n_uavs;
        let m = scenario.n_obstacles;
        let layout = scenario.layout();
        let prox = Proximity::for_scenario(&scenario);
        let (nn, nm) = match prox {
            Proximity::Matrix => (n * n, n * m),
            Proximity::Grid => (0, 0),
        };
        let sf = &scenario.safety;
        let near = grid::Near::new(
            scenario.sensing.radius,
            sf.d_obs,
            sf.d_v2v,
            (scenario.uav_speed + scenario.obstacles.speed.max(scenario.uav_speed)) * scenario.dt,
        );
        let mut env = Self {
            layout,
            eas_params: EasParams::from_scenario(&scenario),
            energy: EnergyMeter::new(&scenario.energy),
            yaw_max: scenario.yaw_max_deg.to_radians(),
            seed: 0,
            t: 0,
            done: false,
            outcome: None,
            uavs: Vec::with_capacity(n),
            obstacles: Vec::with_capacity(m),
            obs: vec![0.0; n * layout.dim],
            collisions: Vec::new(),
            prox,
            d_uu: vec![0.0; nn],
            d_uo: vec![0.0; nm],
            near,
            run: scenario.swarm_sizes.map(|_| Box::new(scenario.clone())),
            active: n,
            alive: vec![true; n],
            n_alive: n,
            uav_rewards: vec![0.0; n],
            scratch: Vec::with_capacity(n.max(m)),
            prev_pos: vec![Vector2::zeros(); n],
            prev_obs_pos: vec![Vector2::zeros(); m],
            view: LocalView::default(),
            stats: Stats {
                min_obs: 0.0,
                min_uav: 0.0,
                energy_j: 0.0,
                ret: 0.0,
                eas_interventions: 0,
                near_obstacle_steps: 0,
                uavs_collided: 0,
                collided: false,
            },
            sc: scenario,
        };
        env.reset(0);
        Ok(env)
    }

    /// The scenario as configured (with a size range, the range's, not the current
    /// episode's geometry: [`MacaEnv::episode_scenario`]).
    pub fn scenario(&self) -> &Scenario {
        self.run.as_deref().unwrap_or(&self.sc)
    }

    /// The scenario the current episode flies: [`MacaEnv::scenario`], except with a size range,
    /// where it has the geometry of the drawn size ([`Scenario::apply_swarm_geometry`]).
    pub fn episode_scenario(&self) -> &Scenario {
        &self.sc
    }

    /// UAVs in the current episode: `n_uavs`, or with a size range the size this episode drew
    /// (its UAVs are slots `0..active`; the others start removed).
    pub fn active_uavs(&self) -> usize {
        self.active
    }

    /// The observation layout.
    pub fn layout(&self) -> ObsLayout {
        self.layout
    }

    /// Swarm size N.
    pub fn n_uavs(&self) -> usize {
        self.sc.n_uavs
    }

    /// Whether UAV `i` is still flying (false once a collision removed it, with
    /// `on_collision = "remove_uav"`; false for an index out of range).
    pub fn is_alive(&self, i: usize) -> bool {
        self.alive.get(i).copied().unwrap_or(false)
    }

    /// Which UAVs are still flying, one flag per UAV.
    pub fn alive(&self) -> &[bool] {
        &self.alive
    }

    /// How many UAVs are still flying.
    pub fn n_alive(&self) -> usize {
        self.n_alive
    }

    /// Each UAV's reward of the last step (zeros after a reset): its Eq. 1 term
    /// `cos psi_i - |a_i| - dev_i / D_max`; with `remove_uav`, `-C` for a UAV removed in that
    /// step and 0 for one removed earlier. With `remove_uav` the step's reward is their sum;
    /// with `end_episode` it is their sum minus C on a collision step.
    pub fn uav_rewards(&self) -> &[f64] {
        &self.uav_rewards
    }

    /// How this environment computes proximity.
    pub fn proximity(&self) -> Proximity {
        self.prox
    }

    /// Switches between the distance matrices and the grid (tests and benchmarks: both give
    /// the same results). The current observations are rebuilt.
    pub fn set_proximity(&mut self, prox: Proximity) {
        let n = self.sc.n_uavs;
        let m = self.sc.n_obstacles;
        self.prox = prox;
        match prox {
            Proximity::Matrix => {
                self.d_uu.resize(n * n, 0.0);
                self.d_uo.resize(n * m, 0.0);
            }
            Proximity::Grid => {
                self.d_uu = Vec::new();
                self.d_uo = Vec::new();
            }
        }
        self.compute_distances();
        self.build_observations();
    }

    /// Seed of the current episode.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Steps taken in the current episode.
    pub fn t(&self) -> u32 {
        self.t
    }

    /// Whether the current episode has ended.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// How the current episode ended, if it has.
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// UAV states.
    pub fn uavs(&self) -> &[UavState] {
        &self.uavs
    }

    /// Obstacle states (this episode's count).
    pub fn obstacles(&self) -> &[ObstacleState] {
        &self.obstacles
    }

    /// Current observations, `n_uavs x dim`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Pre-planned position of UAV `i` at the current step: (x0 + v t dt, y0).
    pub fn planned_position(&self, i: usize) -> Vector2<f64> {
        let u = &self.uavs[i];
        u.start + Vector2::new(self.sc.uav_speed * self.sc.dt * f64::from(self.t), 0.0)
    }

    /// Replaces the state with a hand-made one at step `t` (tests, tools, replays of logged
    /// states). `uavs` must hold one state per UAV and `obstacles` between 1 and
    /// `n_obstacles` states; positions and velocities must be finite. A UAV's velocity is
    /// recomputed from its heading and the scenario's speed.
    pub fn set_state(
        &mut self,
        uavs: &[UavState],
        obstacles: &[ObstacleState],
        t: u32,
    ) -> Result<&[f32], SimError> {
        let invalid = |reason: String| {
            SimError::Scenario(ScenarioError::Invalid {
                field: "state".to_owned(),
                reason,
            })
        };
        if uavs.len() != self.sc.n_uavs {
            return Err(invalid(format!(
                "{} UAV states for {} UAVs",
                uavs.len(),
                self.sc.n_uavs
            )));
        }
        if obstacles.is_empty() || obstacles.len() > self.sc.n_obstacles {
            return Err(invalid(format!(
                "{} obstacle states, expected 1..={}",
                obstacles.len(),
                self.sc.n_obstacles
            )));
        }
        let finite = |v: &Vector2<f64>| v.x.is_finite() && v.y.is_finite();
        if !uavs
            .iter()
            .all(|u| finite(&u.pos) && finite(&u.vel) && finite(&u.start))
            || !uavs.iter().all(|u| u.heading.is_finite())
            || !obstacles.iter().all(|o| finite(&o.pos) && finite(&o.vel))
        {
            return Err(invalid(
                "non-finite position, velocity or heading".to_owned(),
            ));
        }
        self.uavs.clear();
        // The velocity always points along the heading at the scenario's speed.
        let speed = self.sc.uav_speed;
        self.uavs.extend(uavs.iter().map(|u| {
            let heading = wrap_angle(u.heading);
            UavState {
                heading,
                vel: Vector2::new(heading.cos(), heading.sin()) * speed,
                ..*u
            }
        }));
        self.obstacles.clear();
        self.obstacles.extend_from_slice(obstacles);
        self.t = t;
        self.done = false;
        self.outcome = None;
        self.collisions.clear();
        self.alive.fill(true);
        self.active = self.sc.n_uavs;
        self.n_alive = self.sc.n_uavs;
        self.uav_rewards.fill(0.0);
        self.size_grid_cells();
        self.compute_distances();
        self.track_minima();
        self.build_observations();
        Ok(&self.obs)
    }

    /// Runs EAS for every UAV on the proposed joint action, in place; `changed[i]` tells
    /// whether UAV i's action was replaced. The candidates are seeded from (episode seed,
    /// step, UAV), so the episode stays reproducible. Returns how many actions changed.
    /// A removed UAV is left alone (its action is ignored anyway): unchanged, not counted.
    pub fn apply_eas(&mut self, actions: &mut [f32], changed: &mut [bool]) -> usize {
        let mut count = 0;
        for i in 0..self.sc.n_uavs.min(actions.len()).min(changed.len()) {
            if !self.alive[i] {
                changed[i] = false;
                continue;
            }
            let d = self.eas_decision(i, actions[i]);
            actions[i] = d.action;
            changed[i] = d.changed;
            count += usize::from(d.changed);
        }
        self.stats.eas_interventions += count as u32;
        count
    }

    /// The EAS decision for UAV `i` proposing `action` at the current step (a removed UAV
    /// senses nothing, so its action is kept).
    pub fn eas_decision(&mut self, i: usize, action: f32) -> EasDecision {
        let mut view = std::mem::take(&mut self.view);
        self.local_view_into(i, &mut view);
        let seed = derive_seed(&[self.seed, purpose::EAS, u64::from(self.t), i as u64]);
        let d = eas(&view, action, &self.eas_params, seed);
        self.view = view;
        d
    }

    /// The running metrics of the current episode (final once it has ended).
    pub fn episode_metrics(&self) -> EpisodeMetrics {
        EpisodeMetrics {
            seed: self.seed,
            outcome: self.outcome,
            length: self.t,
            episode_return: self.stats.ret,
            min_dist_obstacle: self.stats.min_obs,
            min_dist_uav: (self.sc.n_uavs >= 2).then_some(self.stats.min_uav),
            energy_kj: self.stats.energy_j / self.active.max(1) as f64 / 1000.0,
            eas_interventions: self.stats.eas_interventions,
            near_obstacle_steps: self.stats.near_obstacle_steps,
            uavs_collided: self.stats.uavs_collided,
            n_uavs: self.active as u32,
        }
    }
}

#[cfg(test)]
mod safety_tests;
#[cfg(test)]
mod size_range_tests;
#[cfg(test)]
mod swarm_tests;
#[cfg(test)]
mod tests;
