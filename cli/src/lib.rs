//! `maca-cli`: the front end. Its binaries are `maca` (train, evaluate, roll out, plot,
//! benchmark, reproduce) and `learner` (the learner service on a machine of its own); the
//! library holds what both read from the command line, the flags of a training run
//! ([`flags`]) and the EAS flags of the commands that fly episodes ([`eas_flags`]).
//!
//! This is the only crate with clap, indicatif or terminal output in it: the libraries below
//! (`maca-learner`, `maca-worker`, `maca-transport`, `maca-policy`, `maca-sim`) take typed
//! requests and report through return values, sinks and `tracing`.
//!
//! It depends on every library crate of the workspace; none depends on it.

pub mod eas_flags;
pub mod flags;
