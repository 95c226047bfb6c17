//! Scenario resolution for Python: names, `.toml` paths and tables with overrides merged in,
//! checked by the simulator's own validation and passed on as JSON.

use maca_sim::Scenario;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use serde_json::Value;

use crate::convert::scenario_err;

/// Merges `overrides` into `base`: objects key by key, anything else replaced. A key that
/// `base` does not have is an error naming its dotted path and the keys it could have been.
fn merge(base: &mut Value, overrides: &Value, path: &str) -> Result<(), String> {
    match (base, overrides) {
        (Value::Object(b), Value::Object(o)) => {
            for (key, value) in o {
                let here = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                match b.get_mut(key) {
                    Some(slot) => merge(slot, value, &here)?,
                    None => {
                        let known: Vec<&str> = b.keys().map(String::as_str).collect();
                        return Err(format!(
                            "unknown field `scenario.{here}`; the fields here are: {}",
                            known.join(", ")
                        ));
                    }
                }
            }
            Ok(())
        }
        (slot, value) => {
            let want = match &*slot {
                Value::Number(n) if n.is_u64() && !value.is_u64() => Some("a non-negative integer"),
                Value::Number(_) if !value.is_number() => Some("a number"),
                Value::Bool(_) if !value.is_boolean() => Some("true or false"),
                Value::String(_) if !value.is_string() => Some("a string"),
                Value::Array(a) if value.as_array().is_none_or(|v| v.len() != a.len()) => {
                    Some("a list of the same length")
                }
                Value::Object(_) => Some("a table (dict) of fields"),
                _ => None,
            };
            match want {
                Some(want) => Err(format!(
                    "scenario.{path} must be {want} (it is {slot} now), got {value}"
                )),
                None => {
                    *slot = value.clone();
                    Ok(())
                }
            }
        }
    }
}

/// The scenario `spec` (a name such as `3u1o` or a `.toml` path; `None` with `table` for a
/// table whose missing fields take the paper preset's values) with `overrides` merged in, as
/// validated JSON. `table` and `overrides` are JSON objects.
#[pyfunction]
#[pyo3(signature = (spec=None, table=None, overrides=None))]
pub(crate) fn resolve_scenario(
    spec: Option<&str>,
    table: Option<&str>,
    overrides: Option<&str>,
) -> PyResult<String> {
    let parse = |what: &str, text: &str| -> PyResult<Value> {
        let v: Value = serde_json::from_str(text)
            .map_err(|e| PyValueError::new_err(format!("{what} is not valid JSON: {e}")))?;
        if v.is_object() {
            Ok(v)
        } else {
            Err(PyTypeError::new_err(format!(
                "{what} must be a table of scenario fields"
            )))
        }
    };
    let (base, table_given) = match (spec, table) {
        (Some(_), Some(_)) => {
            return Err(PyValueError::new_err(
                "give a scenario name/path or a table, not both",
            ));
        }
        (Some(s), None) => (Scenario::resolve(s).map_err(scenario_err)?, false),
        (None, _) => (Scenario::default(), table.is_some()),
    };
    let mut value = serde_json::to_value(&base)
        .map_err(|e| PyRuntimeError::new_err(format!("scenario to JSON: {e}")))?;
    let mut named = false;
    let mut changed = false;
    for (what, text) in [("the scenario table", table), ("the overrides", overrides)] {
        if let Some(text) = text {
            let o = parse(what, text)?;
            named |= o.get("name").is_some();
            changed |= o.as_object().is_some_and(|m| !m.is_empty());
            merge(&mut value, &o, "").map_err(PyValueError::new_err)?;
        }
    }
    let mut scenario: Scenario = serde_json::from_value(value)
        .map_err(|e| PyValueError::new_err(format!("invalid scenario value: {e}")))?;
    if !named && changed {
        // A table names itself after its size, as a TOML file without `name` does; overrides
        // of a named scenario say so in the name that reports and traces carry.
        scenario.name = if table_given {
            format!("{}u{}o", scenario.n_uavs, scenario.n_obstacles)
        } else {
            format!("{}+overrides", base.name)
        };
    }
    scenario.validate().map_err(scenario_err)?;
    serde_json::to_string(&scenario)
        .map_err(|e| PyRuntimeError::new_err(format!("scenario to JSON: {e}")))
}

/// A scenario from its JSON (as `resolve_scenario` returns it), validated.
pub(crate) fn scenario_from_json(text: &str) -> PyResult<Scenario> {
    let scenario: Scenario = serde_json::from_str(text)
        .map_err(|e| PyValueError::new_err(format!("invalid scenario JSON: {e}")))?;
    scenario.validate().map_err(scenario_err)?;
    Ok(scenario)
}
