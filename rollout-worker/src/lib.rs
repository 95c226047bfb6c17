//! `maca-worker`: the rollout worker (docs/architecture.md).
//!
//! Runs `--envs K` environments of `maca-sim` in an [`maca_sim::EnvPool`], acts with the newest
//! actor, exploration and EAS ([`acting`]), and streams trajectory chunks to the learner over
//! gRPC or iceoryx2, reconnecting when the learner goes away ([`worker`]).

pub mod acting;
pub mod worker;
