//! Errors of the policy crate.

use thiserror::Error;

/// A network could not be built, run, saved or loaded.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// candle failed (shapes, devices, safetensors parsing).
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    /// Weights are missing, of the wrong size or not finite.
    #[error("bad weights: {0}")]
    Weights(String),
}
