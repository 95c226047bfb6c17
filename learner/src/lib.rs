//! `maca-learner`: the central learner.
//!
//! Role (see `DESIGN.md`): a sans-IO core (`ingest`, `train_step`, `snapshot`) owning replay,
//! the Reverb-style rate limiter, the critic and its target, and the policy version; the gRPC
//! service and the iceoryx2 endpoint only drive it. Empty until the learner-core issue lands.
