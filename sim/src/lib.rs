//! `maca-sim`: MACAEnv, the multi-UAV collision-avoidance environment of the MACA paper
//! (docs/model.md), with the emergency avoidance scheme, the energy model and the episode
//! metrics (A6).
//!
//! Depends on nalgebra and rand (plus serde for the wire/TOML form of a scenario); never on
//! tokio, tonic or iceoryx2, so workers, the learner and tests share one simulator.
//!
//! # Layout
//! - [`scenario`]: every parameter in a [`Scenario`], from a name (`3u1o`, `swarm-64`) or
//!   TOML, validated.
//! - [`layout`]: the observation layout ([`ObsLayout`]), a serde value for the wire.
//! - [`mod@env`]: [`MacaEnv`] with seeded `reset(seed)` and `step(joint_action) -> Step`.
//! - [`pool`]: [`EnvPool`], many environments stepped together into one buffer.
//! - [`eas`]: EAS as a pure, seeded function of one UAV's [`LocalView`].
//! - [`bounds`]: the range of every value a scenario can emit ([`ValueBounds`]), for
//!   checking experience that comes from outside.
//! - [`energy`], [`metrics`]: the energy model and the Fig. 5 row.
//! - [`density`]: how crowded a scene is for one UAV flying straight (the `swarm-N` family
//!   is tuned to 4U2O's numbers).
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
pub mod density;
pub mod e2coop;
pub mod eas;
pub mod energy;
pub mod env;
pub mod error;
pub mod layout;
pub mod metrics;
pub mod oracle;
pub mod pool;
pub mod rng;
pub mod rollout;
pub mod scenario;
#[cfg(test)]
mod testkit;
pub mod trace;

pub use bounds::{OutOfBounds, ValueBounds};
pub use eas::{EasDecision, EasParams, Entity, LocalView};
pub use env::{Collision, MacaEnv, Outcome, Proximity, Step};
pub use error::{ScenarioError, SimError};
pub use layout::{ObsLayout, agent_reward};
pub use metrics::{EpisodeMetrics, EvalReport, MeanStd};
pub use pool::{EnvPool, PoolStep};
pub use scenario::Scenario;
pub use trace::Trace;
