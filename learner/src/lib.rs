//! `maca-learner`: the central learner (docs/architecture.md).
//!
//! The core is sans-IO, like raft-rs `RawNode`: [`LearnerCore::ingest`] takes validated
//! transition chunks into the FIFO [`replay::Replay`] under a Reverb-style
//! [`limiter::RateLimiter`], [`LearnerCore::train_step`] runs one [`trainer::Trainer`] update
//! (critic TD(0) with target critic and target actor, the actor step with MACA / COMA /
//! Shapley / no credit, soft target updates) and publishes versioned actor weights, and
//! [`checkpoint`] writes everything atomically. Transports (the in-process driver of
//! `maca train`, the gRPC [`service`] and its iceoryx2 endpoints) only drive it; how bytes
//! travel is `maca-transport`'s, re-exported here as [`wire`], [`shm`], [`auth`] and
//! [`process`].
//!
//! Depends on the simulator, the networks, `maca-transport` and `maca-proto` (tokio and tonic
//! for the service); never on `maca-worker`, clap, indicatif or a terminal: it takes a typed
//! [`run::RunRequest`] and reports through return values, sinks and `tracing`, and the flags
//! and progress bars live in the front end (`maca-cli`).

pub mod average;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod core;
pub mod driver;
pub mod error;
pub mod guard;
pub mod limiter;
pub mod priority;
pub mod prom;
pub mod replay;
pub mod run;
pub mod service;
pub mod trainer;

pub use maca_transport::{auth, process, shm, wire};

pub use crate::config::{ActorUpdate, Backend, DpgOthers, ExploreConfig, ExploreKind, TrainConfig};
pub use crate::core::{CoreCounters, Ingest, LearnerCore, PolicySnapshot};
pub use crate::error::LearnerError;
pub use crate::replay::TransitionChunk;
