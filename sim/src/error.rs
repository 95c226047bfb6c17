//! Errors of the simulator. Every variant says what was wrong and what to do about it.

use thiserror::Error;

/// A scenario could not be built or loaded.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// A name that is not of the form `<N>u<M>o`.
    #[error(
        "unknown scenario '{name}': use <N>u<M>o (N UAVs, M obstacles, e.g. 2u1o, 3u1o, 4u2o, \
         8u4o) or the path of a .toml scenario file"
    )]
    UnknownName {
        /// The name given.
        name: String,
    },
    /// A field has a value no episode can be built from.
    #[error("invalid scenario field `{field}`: {reason}")]
    Invalid {
        /// Dotted path of the field (`obstacles.speed`).
        field: String,
        /// What is wrong and what would be valid.
        reason: String,
    },
    /// The TOML text did not parse (syntax, an unknown field or a wrong type).
    #[error("malformed scenario TOML: {message}")]
    Toml {
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// The file could not be read.
    #[error("cannot read scenario file {path}: {message}")]
    Io {
        /// The path given.
        path: String,
        /// The OS error.
        message: String,
    },
}

/// A step or reset was refused; the environment is left as it was.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum SimError {
    /// The joint action has the wrong length.
    #[error("joint action has {got} entries, the swarm has {want} UAVs")]
    ActionLength {
        /// Entries given.
        got: usize,
        /// UAVs in the swarm.
        want: usize,
    },
    /// An action is NaN, infinite or outside [-1, 1]; actions are never clipped silently.
    #[error("action of UAV {agent} is {value}, which is not in [-1, 1]: clip or fix the policy")]
    InvalidAction {
        /// Index of the UAV.
        agent: usize,
        /// The value given.
        value: f32,
    },
    /// An action is NaN, infinite or outside `[-limit, limit]`, in a scenario whose EAS
    /// reading executes turns beyond the policy's range (`authors`: +-90 deg emergency turns).
    #[error(
        "action of UAV {agent} is {value}, which is not in [-{limit}, {limit}] (the EAS reading's emergency turns): clip or fix the policy"
    )]
    ActionOverLimit {
        /// Index of the UAV.
        agent: usize,
        /// The value given.
        value: f32,
        /// The largest |action| the scenario's EAS reading executes.
        limit: f32,
    },
    /// `step` after the episode ended.
    #[error("the episode has ended (terminated or truncated): call reset(seed) first")]
    EpisodeOver,
    /// The seeds `first_seed .. first_seed + episodes` do not fit in a u64.
    #[error(
        "{episodes} episodes from seed {first_seed} run past the largest seed: lower the first seed or the episodes"
    )]
    SeedRange {
        /// First seed asked for.
        first_seed: u64,
        /// Episodes asked for.
        episodes: u64,
    },
    /// A scenario error (building an environment from an invalid scenario).
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
}
