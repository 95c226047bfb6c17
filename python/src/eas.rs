//! EAS from Python: the `eas` function and the local views (dicts of `[dx, dy, vx, vy]`
//! rows) it reads and `Env.local_view` returns.

use maca_sim::eas::{EasParams, Entity, LocalView};
use nalgebra::Vector2;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::sim_err;
use crate::scenario::scenario_from_json;

/// A local view as a dict: heading, speed, and neighbours and obstacles as
/// `[dx, dy, vx, vy]` rows.
pub(crate) fn view_dict<'py>(py: Python<'py>, v: &LocalView) -> PyResult<Bound<'py, PyDict>> {
    let rows = |ents: &[Entity]| -> Vec<[f64; 4]> {
        ents.iter()
            .map(|e| [e.rel.x, e.rel.y, e.vel.x, e.vel.y])
            .collect()
    };
    let d = PyDict::new(py);
    d.set_item("heading", v.heading)?;
    d.set_item("speed", v.speed)?;
    d.set_item("neighbors", rows(&v.neighbors))?;
    d.set_item("obstacles", rows(&v.obstacles))?;
    Ok(d)
}

/// `x` when it is finite, otherwise a `ValueError` naming `what`.
fn finite(what: &str, x: f64) -> PyResult<f64> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(PyValueError::new_err(format!(
            "{what} must be finite, got {x}"
        )))
    }
}

/// The local view a dict describes (the shape `view_dict` writes), every value checked.
fn view_from_dict(view: &Bound<'_, PyDict>) -> PyResult<LocalView> {
    let get = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        view.get_item(key)?.ok_or_else(|| {
            PyValueError::new_err(format!(
                "view['{key}'] is missing: a view has heading, speed, neighbors and obstacles \
                 (lists of [dx, dy, vx, vy])"
            ))
        })
    };
    let entities = |key: &str| -> PyResult<Vec<Entity>> {
        let rows: Vec<Vec<f64>> = get(key)?.extract().map_err(|_| {
            PyTypeError::new_err(format!("view['{key}'] must be a list of [dx, dy, vx, vy]"))
        })?;
        rows.iter()
            .enumerate()
            .map(|(k, r)| {
                if r.len() != 4 {
                    return Err(PyValueError::new_err(format!(
                        "view['{key}'][{k}] has {} values, expected [dx, dy, vx, vy]",
                        r.len()
                    )));
                }
                let what = format!("view['{key}'][{k}]");
                Ok(Entity {
                    rel: Vector2::new(finite(&what, r[0])?, finite(&what, r[1])?),
                    vel: Vector2::new(finite(&what, r[2])?, finite(&what, r[3])?),
                })
            })
            .collect()
    };
    Ok(LocalView {
        heading: finite("view['heading']", get("heading")?.extract()?)?,
        speed: finite("view['speed']", get("speed")?.extract()?)?,
        neighbors: entities("neighbors")?,
        obstacles: entities("obstacles")?,
    })
}

/// EAS for one UAV: keeps `action` when it is predicted safe after one step, otherwise the
/// nearest safe candidate of the seeded draws (the safest one when none is safe). Returns a
/// dict with `action`, `changed` and `feasible`.
#[pyfunction]
#[pyo3(signature = (view, action, seed, scenario))]
pub(crate) fn eas<'py>(
    py: Python<'py>,
    view: &Bound<'py, PyDict>,
    action: f32,
    seed: u64,
    scenario: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let scenario = scenario_from_json(scenario)?;
    maca_sim::env::check_actions(&[action], 1).map_err(sim_err)?;
    let view = view_from_dict(view)?;
    let d = maca_sim::eas::eas(&view, action, &EasParams::from_scenario(&scenario), seed);
    let out = PyDict::new(py);
    out.set_item("action", d.action)?;
    out.set_item("changed", d.changed)?;
    out.set_item("feasible", d.feasible)?;
    Ok(out)
}
