//! E2Coop, the conventional planner the MACA paper compares against (docs/e2coop.md): an
//! artificial potential field (APF) around the obstacles and the swarm, the contour of that
//! field through each UAV, and a particle swarm optimiser (PSO) that picks the UAV's next
//! circular arc so that it runs along its contour while staying smooth and clear of the
//! neighbours' broadcast plans.
//!
//! Pure computation, no I/O: [`E2Coop`] is a [`crate::rollout::Policy`] that reads the
//! environment's true state (E2Coop shares detections and plans by radio, so a UAV knows
//! what any UAV of the swarm has sensed) and writes yaw changes in [-1, 1].
//!
//! # Layout
//! - [`field`]: the APF grid ([`Grid`], [`Source`], [`apf_value`]).
//! - [`contour`]: the external-energy map of one UAV's contour ([`ContourEnergy`]).
//! - [`pso`]: arcs ([`ArcPlan`]) and the optimiser ([`Pso`], [`PsoParams`]).
//! - the planner itself ([`E2Coop`]) with its settings ([`E2CoopConfig`], presets
//!   [`Preset::Full`] and [`Preset::Light`]).
//!
//! # Example
//! ```
//! use maca_sim::e2coop::{E2Coop, E2CoopConfig, Preset};
//! use maca_sim::rollout::run_episode;
//! use maca_sim::{MacaEnv, Scenario};
//!
//! let scenario = maca_sim::e2coop::with_comm_power(&Scenario::named("2u1o")?);
//! let mut env = MacaEnv::new(scenario)?;
//! let mut planner = E2Coop::new(E2CoopConfig::preset(Preset::Light));
//! let run = run_episode(&mut env, &mut planner, 0, false, false)?;
//! assert!(run.metrics.outcome.is_some());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod contour;
pub mod field;
mod planner;
pub mod pso;

pub use contour::ContourEnergy;
pub use field::{Grid, Source, apf_value};
pub use planner::{E2Coop, Mode};
pub use pso::{ArcPlan, ArcProblem, Pso, PsoParams, PsoResult};

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

use crate::scenario::Scenario;

/// Radio power every E2Coop UAV draws to share detections and plans, W (the paper's 2 W
/// Wi-Fi transceiver). The learned policies need no communication and pay nothing.
pub const COMM_POWER_W: f64 = 2.0;

/// `scenario` with the energy model charging [`COMM_POWER_W`]: the scenario to run E2Coop
/// in, so that its energy includes communication.
pub fn with_comm_power(scenario: &Scenario) -> Scenario {
    let mut s = scenario.clone();
    s.energy.comm_power_w = COMM_POWER_W;
    s
}

/// Wraps an angle to (-pi, pi].
pub(crate) fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut a = a % TAU;
    if a <= -PI {
        a += TAU;
    } else if a > PI {
        a -= TAU;
    }
    a
}

/// Named settings of the planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Preset {
    /// The paper's E2Coop: population 200, 100 iterations, guard d_obs.
    Full,
    /// The authors' Python hooks: population 10, 5 iterations, guard d_obs + 10 m. About
    /// two hundred times less PSO work per avoiding UAV.
    Light,
}

impl Preset {
    /// Its name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Full => "full",
            Preset::Light => "light",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = E2CoopError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "full" => Ok(Preset::Full),
            "light" => Ok(Preset::Light),
            _ => Err(E2CoopError::UnknownPreset { name: s.to_owned() }),
        }
    }
}

/// A planner setting that cannot work.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum E2CoopError {
    /// A preset name other than `full` or `light`.
    #[error("unknown E2Coop preset '{name}': use full (the paper's PSO) or light")]
    UnknownPreset {
        /// The name given.
        name: String,
    },
    /// A field has a value the planner cannot use.
    #[error("invalid E2Coop setting `{field}`: {reason}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// What is wrong and what would be valid.
        reason: String,
    },
}

/// Every setting of the planner. Distances in metres, intensities per m/s of the source's
/// speed. The yaw bound θ, the safeguard distances and the sensing radius come from the
/// scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct E2CoopConfig {
    /// Which preset these values started from (the report name says it).
    pub preset: Preset,
    /// The optimiser.
    pub pso: PsoParams,
    /// λ1, weight of the curvature energy.
    pub lambda_curv: f64,
    /// λ2, weight of the external (contour) energy.
    pub lambda_ext: f64,
    /// Points that describe an arc.
    pub arc_samples: usize,
    /// Every `cost_stride`-th point enters the cost.
    pub cost_stride: usize,
    /// The arc length is `max(fastest obstacle's speed * dt, min_arc_length)`.
    pub min_arc_length: f64,
    /// Obstacle guard d_g = d_obs + `guard_margin`: the field is flat within it.
    pub guard_margin: f64,
    /// Obstacle intensity per m/s: I = this * max(obstacle speed, UAV speed).
    pub obstacle_intensity: f64,
    /// Intensity of each past position of the swarm's virtual centre, per m/s of swarm
    /// speed. 0 leaves the swarm term out.
    pub swarm_intensity: f64,
    /// Guard of the swarm-centre term.
    pub swarm_guard: f64,
    /// The virtual centre leads the formation's planned centroid towards the destination by
    /// this many formation radii (so every UAV flies alongside its trail).
    pub swarm_lead: f64,
    /// A UAV starts avoiding within `start_margin + d_g + obstacle speed * dt` of an obstacle
    /// it has not passed.
    pub start_margin: f64,
    /// Standard deviation of the contour smoothing.
    pub smoothing_sigma: f64,
    /// Grid cell side.
    pub cell: f64,
    /// Weight of the penalty on predicted separation below d_v2v.
    pub v2v_weight: f64,
}

impl E2CoopConfig {
    /// The values of `preset`.
    pub fn preset(preset: Preset) -> Self {
        let full = Self {
            preset,
            pso: PsoParams {
                population: 200,
                iterations: 100,
                chi: 0.7298,
                phi1: 2.05,
                phi2: 2.05,
                inertia_start: 0.9,
                inertia_a: 1.5,
                inertia_b: 2.6,
                jitter: 0.1,
                init_spread: 0.3,
            },
            lambda_curv: 0.5,
            lambda_ext: 0.5,
            arc_samples: 100,
            cost_stride: 10,
            min_arc_length: 5.0,
            guard_margin: 0.0,
            obstacle_intensity: 20.0,
            swarm_intensity: 10.0,
            swarm_guard: 5.0,
            swarm_lead: 2.0,
            start_margin: 30.0,
            smoothing_sigma: std::f64::consts::SQRT_2,
            cell: 1.0,
            v2v_weight: 1.0,
        };
        match preset {
            Preset::Full => full,
            Preset::Light => Self {
                pso: PsoParams {
                    population: 10,
                    iterations: 5,
                    ..full.pso
                },
                guard_margin: 10.0,
                ..full
            },
        }
    }

    /// The name used in reports: `e2coop`, or `e2coop-light`.
    pub fn method_name(&self) -> &'static str {
        match self.preset {
            Preset::Full => "e2coop",
            Preset::Light => "e2coop-light",
        }
    }

    /// Rejects settings the planner cannot run with, naming the field.
    pub fn validate(&self) -> Result<(), E2CoopError> {
        let invalid = |field, reason: &str| {
            Err(E2CoopError::Invalid {
                field,
                reason: reason.to_owned(),
            })
        };
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        let finite_nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if self.pso.population == 0 {
            return invalid("pso.population", "must be at least 1");
        }
        if self.arc_samples == 0 || self.cost_stride == 0 || self.cost_stride > self.arc_samples {
            return invalid(
                "arc_samples",
                "need arc_samples >= cost_stride >= 1 (at least one point in the cost)",
            );
        }
        for (field, v) in [
            ("min_arc_length", self.min_arc_length),
            ("smoothing_sigma", self.smoothing_sigma),
            ("cell", self.cell),
            ("swarm_guard", self.swarm_guard),
        ] {
            if !finite_pos(v) {
                return invalid(field, "must be a positive number");
            }
        }
        for (field, v) in [
            ("lambda_curv", self.lambda_curv),
            ("lambda_ext", self.lambda_ext),
            ("guard_margin", self.guard_margin),
            ("obstacle_intensity", self.obstacle_intensity),
            ("swarm_intensity", self.swarm_intensity),
            ("swarm_lead", self.swarm_lead),
            ("start_margin", self.start_margin),
            ("v2v_weight", self.v2v_weight),
            ("pso.jitter", self.pso.jitter),
            ("pso.init_spread", self.pso.init_spread),
        ] {
            if !finite_nonneg(v) {
                return invalid(field, "must be a finite number >= 0");
            }
        }
        Ok(())
    }
}

impl Default for E2CoopConfig {
    fn default() -> Self {
        Self::preset(Preset::Full)
    }
}

#[cfg(test)]
mod tests;
