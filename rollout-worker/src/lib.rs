//! `maca-worker`: a rollout worker.
//!
//! Role (see `DESIGN.md`): runs `--envs K` environments of `maca-sim` in an
//! `maca_sim::EnvPool`, acts with batched actor inference, exploration and EAS, and streams
//! trajectory chunks to the learner over gRPC or iceoryx2. Empty until the distributed-service
//! issue lands.
