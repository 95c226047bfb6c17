//! `maca-policy`: the networks and the credit assignment of MACA.
//!
//! Role (see `DESIGN.md`, SPEC A2/A3): the shared actor and the centralized critic in candle,
//! weights to and from safetensors bytes, a plain-Rust actor forward for per-UAV decisions,
//! and the MACA / COMA / Shapley advantages. Depends on `maca-sim` only for the observation
//! layout; never on tokio, tonic or iceoryx2. Empty until the learner-core issue lands.
