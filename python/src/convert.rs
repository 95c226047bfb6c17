//! Conversions between the simulator's values and Python's: errors as exceptions, outcomes,
//! metrics and collisions as dicts, coordinates and bounds as numpy arrays, and actions read
//! from numpy and checked before anything moves.

use maca_sim::{Collision, EpisodeMetrics, Outcome, Scenario, ScenarioError, SimError};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A scenario error as a `ValueError`; an invalid field is named `scenario.<field>`.
pub(crate) fn scenario_err(e: ScenarioError) -> PyErr {
    match e {
        ScenarioError::Invalid { field, reason } => {
            PyValueError::new_err(format!("scenario.{field}: {reason}"))
        }
        other => PyValueError::new_err(other.to_string()),
    }
}

/// A simulator error as an exception: `RuntimeError` for stepping an ended episode,
/// `ValueError` otherwise.
pub(crate) fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::EpisodeOver => PyRuntimeError::new_err(e.to_string()),
        SimError::Scenario(s) => scenario_err(s),
        other => PyValueError::new_err(other.to_string()),
    }
}

/// The name Python sees for an outcome.
pub(crate) fn outcome_name(o: Outcome) -> &'static str {
    match o {
        Outcome::Collision => "collision",
        Outcome::Cleared => "cleared",
        Outcome::Timeout => "timeout",
    }
}

/// The largest |value| of every observation column of `scenario` (the bounds a Gymnasium
/// `Box` needs), as a numpy array.
pub(crate) fn obs_high<'py>(py: Python<'py>, scenario: &Scenario) -> Bound<'py, PyArray1<f32>> {
    scenario.value_bounds().obs_abs_max.into_pyarray(py)
}

/// Reads `actions` as a float32 array of `shape` (a C-contiguous float32 array as it is, other
/// dtypes and sequences converted once through numpy) into `out`, checked by the simulator's
/// own rule (`maca_sim::env::check_actions`) here, before EAS runs, so that a refused step
/// changes nothing.
pub(crate) fn read_actions(
    obj: &Bound<'_, PyAny>,
    shape: &[usize],
    out: &mut Vec<f32>,
) -> PyResult<()> {
    let array: PyReadonlyArrayDyn<'_, f32> = match obj.extract() {
        Ok(a) => a,
        Err(_) => {
            let np = obj.py().import("numpy")?;
            let converted = np
                .call_method1("ascontiguousarray", (obj, "float32"))
                .map_err(|e| {
                    PyTypeError::new_err(format!("actions must be numbers (a float32 array): {e}"))
                })?;
            converted.extract()?
        }
    };
    if array.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "actions must have shape {shape:?}, got {:?}",
            array.shape()
        )));
    }
    out.clear();
    match array.as_slice() {
        Ok(s) => out.extend_from_slice(s),
        Err(_) => out.extend(array.as_array().iter().copied()),
    }
    maca_sim::env::check_actions(out, shape.iter().product()).map_err(sim_err)
}

/// An episode's metrics as a dict (the Fig. 5 quantities).
pub(crate) fn metrics_dict<'py>(
    py: Python<'py>,
    m: &EpisodeMetrics,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("seed", m.seed)?;
    d.set_item("outcome", m.outcome.map(outcome_name))?;
    d.set_item("failed", m.failed())?;
    d.set_item("length", m.length)?;
    d.set_item("episode_return", m.episode_return)?;
    d.set_item("min_dist_obstacle", m.min_dist_obstacle)?;
    d.set_item("min_dist_uav", m.min_dist_uav)?;
    d.set_item("energy_kj", m.energy_kj)?;
    d.set_item("eas_interventions", m.eas_interventions)?;
    // The per-episode counts behind the authors' per-step failure rate and the per-UAV
    // safety (docs/model.md, Metrics).
    d.set_item("near_obstacle_steps", m.near_obstacle_steps)?;
    d.set_item("uavs_collided", m.uavs_collided)?;
    Ok(d)
}

/// A collision as a dict: its `kind`, who collided and the distance judged.
pub(crate) fn collision_dict<'py>(py: Python<'py>, c: &Collision) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match *c {
        Collision::UavObstacle {
            uav,
            obstacle,
            distance,
        } => {
            d.set_item("kind", "uav_obstacle")?;
            d.set_item("uav", uav)?;
            d.set_item("obstacle", obstacle)?;
            d.set_item("distance", distance)?;
        }
        Collision::UavUav { a, b, distance } => {
            d.set_item("kind", "uav_uav")?;
            d.set_item("uavs", (a, b))?;
            d.set_item("distance", distance)?;
        }
    }
    Ok(d)
}

/// Flat `[x0, y0, x1, y1, ...]` as a numpy array `[rows, 2]`.
pub(crate) fn xy_array(py: Python<'_>, flat: Vec<f64>) -> PyResult<Bound<'_, PyArray2<f64>>> {
    let rows = flat.len() / 2;
    let a = Array2::from_shape_vec((rows, 2), flat)
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}
