//! `maca-policy`: the networks and the credit assignment of MACA (docs/model.md, Networks and Credit assignment).
//!
//! - [`nets`]: the shared actor and the centralized critic in candle (CPU; the device is a
//!   parameter), seeded initialisation, soft and hard target updates.
//! - [`credit`]: MACA, COMA, Shapley and `none` advantages, each one batched critic pass.
//! - [`plain`]: a plain-Rust actor forward for per-UAV decisions (no candle on that path).
//! - [`weights`]: weights to and from safetensors bytes.
//! - [`acting`]: what the acting side needs of a training configuration (exploration, network
//!   sizes).
//! - [`fused`]: the fused CPU training backend's networks (flat buffers, hand-written
//!   backward passes, Adam), checked against the candle ones.
//!
//! Depends on `maca-sim` for the observation layout; never on tokio, tonic or iceoryx2.

pub mod acting;
pub mod credit;
pub mod error;
pub mod fused;
pub mod nets;
pub mod optim;
pub mod plain;
pub mod weights;

pub use credit::{ComaCentre, Credit, QFunction};
pub use error::PolicyError;
pub use nets::{Actor, Critic, CriticArch, NetConfig};
pub use plain::PlainActor;
