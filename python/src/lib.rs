//! Python bindings of `maca-sim`: the compiled module `maca._maca` of the `maca` wheel (built by
//! maturin from `python/pyproject.toml`).
//!
//! The module holds the parts that must be fast or exact: [`Env`] (one MacaEnv), [`VecEnv`]
//! (an [`EnvPool`] stepping many environments per call into numpy arrays), scenario resolution
//! and EAS. The Python package `maca` (`python/maca/__init__.py`) builds the PettingZoo and
//! Gymnasium interfaces on top of them.
//!
//! Every error reaches Python as an exception that says what was wrong; a refused step leaves
//! the environment exactly as it was (actions are checked before EAS runs or anything moves).
//! Only `maca-sim` and `maca-render` (the frames of `render_mode="rgb_array"`, plotters' bitmap
//! backend) are linked: no candle, tokio or iceoryx2 in the wheel.

mod convert;
mod eas;
mod env;
mod scenario;
mod vec_env;

// For the link in the module documentation.
#[cfg(doc)]
use maca_sim::EnvPool;
use pyo3::prelude::*;

use crate::env::Env;
use crate::vec_env::VecEnv;

/// The compiled part of the `maca` package.
#[pymodule]
fn _maca(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(scenario::resolve_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(eas::eas, m)?)?;
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    Ok(())
}
