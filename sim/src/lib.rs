//! `maca-sim`: MACAEnv, the multi-UAV collision-avoidance environment of the MACA paper
//! (docs/model.md), with the emergency avoidance scheme, the energy model and the episode
//! metrics (A6).
//!
//! Depends on nalgebra and rand (plus serde for the wire/TOML form of a scenario); never on
//! tokio, tonic or iceoryx2, so workers, the learner and tests share one simulator.
//!
//! # Layout
//! - [`scenario`]: every parameter in a [`Scenario`], from a name or TOML, validated.
//! - [`layout`]: the observation layout ([`ObsLayout`]), a serde value for the wire.
//! - [`env`]: [`MacaEnv`] with seeded `reset(seed)` and `step(joint_action) -> Step`.
//! - [`pool`]: [`EnvPool`], many environments stepped together into one buffer.
//! - [`eas`]: EAS as a pure, seeded function of one UAV's [`LocalView`].
//! - [`bounds`]: the range of every value a scenario can emit ([`ValueBounds`]), for
//!   checking experience that comes from outside.
//! - [`energy`], [`metrics`]: the energy model and the Fig. 5 row.
//! - [`rollout`]: scripted policies, the episode runner, the evaluator; [`trace`]: traces.
//! - [`e2coop`]: the E2Coop baseline planner (APF + contour + PSO over arcs), a policy.
//!
//! # Example
//! ```
//! use maca_sim::{MacaEnv, Scenario};
//! let mut env = MacaEnv::new(Scenario::named("3u1o")?)?;
//! env.reset(7);
//! let mut steps = 0;
//! loop {
//!     let step = env.step(&[0.0, 0.0, 0.0])?; // fly straight
//!     steps += 1;
//!     if step.done() {
//!         break;
//!     }
//! }
//! let m = env.episode_metrics();
//! assert_eq!(m.length, steps);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod bounds;
pub mod e2coop;
pub mod eas;
pub mod energy;
pub mod env;
pub mod error;
pub mod layout;
pub mod metrics;
pub mod pool;
pub mod rng;
pub mod rollout;
pub mod scenario;
#[cfg(test)]
mod testkit;
pub mod trace;

pub use bounds::{OutOfBounds, ValueBounds};
pub use eas::{EasDecision, EasParams, Entity, LocalView};
pub use env::{Collision, MacaEnv, Outcome, Step};
pub use error::{ScenarioError, SimError};
pub use layout::{LayoutMismatch, ObsLayout};
pub use metrics::{EpisodeMetrics, EvalReport, MeanStd};
pub use pool::{EnvPool, PoolStep};
pub use scenario::Scenario;
pub use trace::Trace;

use serde::{Deserialize, Serialize};

/// What a worker and a learner must agree on before experience flows: the scenario and the
/// observation layout. Sent over the wire at registration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvDescription {
    /// Every scenario parameter.
    pub scenario: Scenario,
    /// The observation layout the scenario produces.
    pub layout: ObsLayout,
}

impl EnvDescription {
    /// The description of `scenario`.
    pub fn of(scenario: &Scenario) -> Self {
        Self {
            scenario: scenario.clone(),
            layout: scenario.layout(),
        }
    }

    /// `Ok` when `other` describes the same environment; otherwise says what differs.
    pub fn check_compatible(&self, other: &EnvDescription) -> Result<(), String> {
        self.layout
            .check_compatible(&other.layout)
            .map_err(|e| e.to_string())?;
        if self.scenario != other.scenario {
            return Err(format!(
                "scenario mismatch: expected '{}', got '{}' (some parameter differs)",
                self.scenario.name, other.scenario.name
            ));
        }
        Ok(())
    }
}
