//! The trace of one episode, every step recorded (its JSON form: docs/model.md, Eval and trace JSON).
//!
//! `steps[t]` holds the state after the t-th move; `steps[0]` is the spawn, with reward 0 and
//! zero actions.

use serde::{Deserialize, Serialize};

use crate::env::{MacaEnv, Outcome};
use crate::scenario::Scenario;

/// One UAV at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceUav {
    /// Position x, metres.
    pub x: f64,
    /// Position y, metres.
    pub y: f64,
    /// Heading, degrees in (-180, 180].
    pub heading_deg: f64,
    /// Action executed (after EAS).
    pub action: f32,
    /// Action the policy proposed.
    pub policy_action: f32,
    /// Whether EAS replaced the policy's action.
    pub eas: bool,
    /// Pre-planned position x at this step.
    pub plan_x: f64,
    /// Pre-planned position y at this step.
    pub plan_y: f64,
    /// Removed by a collision at or before this step (scenes with `on_collision =
    /// "remove_uav"`): it stays where it collided. Left out of the JSON while false, so traces
    /// of the paper's scenes are unchanged.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub removed: bool,
}

/// One obstacle at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceObstacle {
    /// Position x, metres.
    pub x: f64,
    /// Position y, metres.
    pub y: f64,
    /// Velocity x, m/s.
    pub vx: f64,
    /// Velocity y, m/s.
    pub vy: f64,
}

/// One step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// Step index (0 = spawn).
    pub t: u32,
    /// Global reward of this step (0 at spawn).
    pub reward: f64,
    /// Whether a collision happened in this step (it ends the episode unless the scene
    /// removes UAVs).
    pub collision: bool,
    /// Every UAV.
    pub uavs: Vec<TraceUav>,
    /// Every obstacle.
    pub obstacles: Vec<TraceObstacle>,
    /// The path each UAV's policy planned at this step, as points `[x, y]` in metres (empty
    /// for a UAV without one); absent for policies that plan nothing (all but E2Coop, whose
    /// PSO arcs these are).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub planned_arcs: Vec<Vec<[f64; 2]>>,
}

/// A whole episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// Every scenario parameter.
    pub scenario: Scenario,
    /// The episode's seed.
    pub seed: u64,
    /// Step length, seconds.
    pub dt: f64,
    /// How the episode ended.
    pub outcome: Outcome,
    /// Every state, spawn first.
    pub steps: Vec<TraceStep>,
}

impl TraceStep {
    /// Records the current state of `env`; `actions`, `policy_actions` and `eas` are this
    /// step's (zeros at spawn).
    pub fn capture(
        env: &MacaEnv,
        reward: f64,
        collision: bool,
        actions: &[f32],
        policy_actions: &[f32],
        eas: &[bool],
    ) -> Self {
        let uavs = env
            .uavs()
            .iter()
            .enumerate()
            .map(|(i, u)| {
                let plan = env.planned_position(i);
                TraceUav {
                    x: u.pos.x,
                    y: u.pos.y,
                    heading_deg: u.heading.to_degrees(),
                    action: actions.get(i).copied().unwrap_or(0.0),
                    policy_action: policy_actions.get(i).copied().unwrap_or(0.0),
                    eas: eas.get(i).copied().unwrap_or(false),
                    plan_x: plan.x,
                    plan_y: plan.y,
                    removed: !env.is_alive(i),
                }
            })
            .collect();
        let obstacles = env
            .obstacles()
            .iter()
            .map(|o| TraceObstacle {
                x: o.pos.x,
                y: o.pos.y,
                vx: o.vel.x,
                vy: o.vel.y,
            })
            .collect();
        Self {
            t: env.t(),
            reward,
            collision,
            uavs,
            obstacles,
            planned_arcs: Vec::new(),
        }
    }
}
