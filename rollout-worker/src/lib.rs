//! `maca-worker`: the rollout worker (docs/architecture.md).
//!
//! Runs `--envs K` environments of `maca-sim` in an [`maca_sim::EnvPool`], acts with the newest
//! actor, exploration and EAS ([`acting`]), and streams trajectory chunks to the learner over
//! gRPC or iceoryx2, reconnecting when the learner goes away ([`worker`]).
//!
//! Depends on the simulator, the policy networks (the plain actor) and `maca-transport`; never
//! on `maca-learner`: a worker needs no trainer, replay or learner service.

pub mod acting;
pub mod worker;
