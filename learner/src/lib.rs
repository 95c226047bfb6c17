//! `maca-learner`: the central learner's core (docs/architecture.md).
//!
//! The core is sans-IO, like raft-rs `RawNode`: [`LearnerCore::ingest`] takes validated
//! transition chunks into the FIFO [`replay::Replay`] under a Reverb-style
//! [`limiter::RateLimiter`], [`LearnerCore::train_step`] runs one [`trainer::Trainer`] update
//! (critic TD(0) with target critic and target actor, the actor step with MACA / COMA /
//! Shapley / no credit, soft target updates) and publishes versioned actor weights, and
//! [`checkpoint`] writes everything atomically. [`driver::Driver`] is the one learner loop
//! around it. Transports only feed it: the in-process acting loop of `maca train`, and the
//! gRPC service with its iceoryx2 endpoints, which is a crate of its own
//! (`maca-learner-service`). How bytes travel is `maca-transport`'s (`maca_transport::wire`,
//! `::shm`, `::auth`, `::process`); this crate re-exports none of it.
//!
//! Depends on the simulator, the networks and `maca-transport` without its `net` feature (only
//! the chunk type, its errors, `fnv64` and file locks): no tokio, tonic, iceoryx2 or
//! `maca-proto`, as `cargo tree -p maca-learner -e normal -i tonic` shows (.ci/run checks it).
//! Never on `maca-worker`, clap, indicatif or a terminal: it takes a typed
//! [`run::RunRequest`] and reports through return values, sinks and `tracing`, and the flags
//! and progress bars live in the front end (`maca-cli`).

pub mod average;
pub mod checkpoint;
pub mod config;
pub mod core;
pub mod driver;
pub mod error;
pub mod limiter;
pub mod priority;
pub mod replay;
pub mod run;
pub mod trainer;

pub use crate::config::{ActorUpdate, Backend, DpgOthers, ExploreConfig, ExploreKind, TrainConfig};
pub use crate::core::{CoreCounters, Ingest, LearnerCore, PolicySnapshot};
pub use crate::error::LearnerError;
pub use crate::replay::TransitionChunk;
