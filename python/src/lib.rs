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
//! Only `maca-sim` is linked: no candle, tokio or iceoryx2 in the wheel.

use maca_sim::eas::{EasParams, Entity, LocalView};
use maca_sim::{
    Collision, EnvPool, EpisodeMetrics, MacaEnv, Outcome, Scenario, ScenarioError, SimError,
};
use nalgebra::Vector2;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde_json::Value;

fn scenario_err(e: ScenarioError) -> PyErr {
    match e {
        ScenarioError::Invalid { field, reason } => {
            PyValueError::new_err(format!("scenario.{field}: {reason}"))
        }
        other => PyValueError::new_err(other.to_string()),
    }
}

fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::EpisodeOver => PyRuntimeError::new_err(e.to_string()),
        SimError::Scenario(s) => scenario_err(s),
        other => PyValueError::new_err(other.to_string()),
    }
}

fn outcome_name(o: Outcome) -> &'static str {
    match o {
        Outcome::Collision => "collision",
        Outcome::Cleared => "cleared",
        Outcome::Timeout => "timeout",
    }
}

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
fn resolve_scenario(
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

fn scenario_from_json(text: &str) -> PyResult<Scenario> {
    let scenario: Scenario = serde_json::from_str(text)
        .map_err(|e| PyValueError::new_err(format!("invalid scenario JSON: {e}")))?;
    scenario.validate().map_err(scenario_err)?;
    Ok(scenario)
}

/// The largest |value| of every observation column of `scenario` (the bounds a Gymnasium
/// `Box` needs), as a numpy array.
fn obs_high<'py>(py: Python<'py>, scenario: &Scenario) -> Bound<'py, PyArray1<f32>> {
    scenario.value_bounds().obs_abs_max.into_pyarray(py)
}

/// Reads `actions` as a float32 array of `shape` (a C-contiguous float32 array as it is, other
/// dtypes and sequences converted once through numpy) into `out`, checked by the simulator's
/// own rule (`maca_sim::env::check_actions`) here, before EAS runs, so that a refused step
/// changes nothing.
fn read_actions(obj: &Bound<'_, PyAny>, shape: &[usize], out: &mut Vec<f32>) -> PyResult<()> {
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

fn metrics_dict<'py>(py: Python<'py>, m: &EpisodeMetrics) -> PyResult<Bound<'py, PyDict>> {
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
    Ok(d)
}

fn collision_dict<'py>(py: Python<'py>, c: &Collision) -> PyResult<Bound<'py, PyDict>> {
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

fn view_dict<'py>(py: Python<'py>, v: &LocalView) -> PyResult<Bound<'py, PyDict>> {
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

fn finite(what: &str, x: f64) -> PyResult<f64> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(PyValueError::new_err(format!(
            "{what} must be finite, got {x}"
        )))
    }
}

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
fn eas<'py>(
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

/// One MacaEnv. Observations come back as fresh `float32` arrays `[n_uavs, obs_dim]`.
#[pyclass(module = "maca._maca")]
#[derive(Debug)]
struct Env {
    env: MacaEnv,
    started: bool,
}

#[pymethods]
impl Env {
    #[new]
    fn new(scenario: &str) -> PyResult<Self> {
        let scenario = scenario_from_json(scenario)?;
        Ok(Self {
            env: MacaEnv::new(scenario).map_err(scenario_err)?,
            started: false,
        })
    }

    /// UAVs in the swarm.
    #[getter]
    fn n_uavs(&self) -> usize {
        self.env.n_uavs()
    }

    /// Obstacles in the scenario (the maximum when their count is random).
    #[getter]
    fn n_obstacles(&self) -> usize {
        self.env.scenario().n_obstacles
    }

    /// Length of one UAV's observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.layout().dim
    }

    /// Episode truncation, in steps.
    #[getter]
    fn max_steps(&self) -> u32 {
        self.env.scenario().max_steps
    }

    /// Steps taken in the current episode.
    #[getter]
    fn t(&self) -> u32 {
        self.env.t()
    }

    /// The current episode's seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.env.seed()
    }

    /// How the episode ended (`collision`, `cleared`, `timeout`), or None while it runs.
    #[getter]
    fn outcome(&self) -> Option<&'static str> {
        self.env.outcome().map(outcome_name)
    }

    /// The scenario, every field, as JSON.
    #[getter]
    fn scenario_json(&self) -> PyResult<String> {
        serde_json::to_string(self.env.scenario())
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Largest |value| of each observation column over any episode of this scenario.
    #[getter]
    fn obs_high<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        obs_high(py, self.env.scenario())
    }

    /// (smallest, largest) reward of one step.
    #[getter]
    fn reward_range(&self) -> (f64, f64) {
        let b = self.env.scenario().value_bounds();
        (b.reward_min, b.reward_max)
    }

    /// Starts the episode `seed`; returns the observations `[n_uavs, obs_dim]`.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let obs = self.env.reset(seed).to_vec();
        self.started = true;
        self.obs_array(py, obs)
    }

    /// One step with the joint action `actions` (`[n_uavs]`, each in [-1, 1]); with `eas`
    /// the emergency avoidance scheme filters them first. Returns `(obs, reward, terminated,
    /// truncated, outcome, collisions, executed_actions, eas_changed)`.
    #[pyo3(signature = (actions, eas=false))]
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        eas: bool,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        f64,
        bool,
        bool,
        Option<&'static str>,
        Bound<'py, PyList>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        if !self.started {
            return Err(PyRuntimeError::new_err(
                "the environment has not been reset: call reset(seed) first",
            ));
        }
        if self.env.is_done() {
            return Err(sim_err(SimError::EpisodeOver));
        }
        let n = self.env.n_uavs();
        let mut joint = Vec::with_capacity(n);
        read_actions(actions, &[n], &mut joint)?;
        let mut changed = vec![false; n];
        if eas {
            self.env.apply_eas(&mut joint, &mut changed);
        }
        let step = self.env.step(&joint).map_err(sim_err)?;
        let (reward, terminated, truncated) = (step.reward, step.terminated, step.truncated);
        let outcome = step.outcome.map(outcome_name);
        let collisions = PyList::empty(py);
        for c in step.collisions {
            collisions.append(collision_dict(py, c)?)?;
        }
        let obs = step.obs.to_vec();
        Ok((
            self.obs_array(py, obs)?,
            reward,
            terminated,
            truncated,
            outcome,
            collisions,
            joint.into_pyarray(py),
            changed.into_pyarray(py),
        ))
    }

    /// The observations of every UAV concatenated, `[n_uavs * obs_dim]`: what the
    /// centralized critic of MACA sees.
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        self.env.observations().to_vec().into_pyarray(py)
    }

    /// UAV positions, `[n_uavs, 2]` metres.
    fn uav_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = self
            .env
            .uavs()
            .iter()
            .flat_map(|u| [u.pos.x, u.pos.y])
            .collect();
        xy_array(py, flat)
    }

    /// UAV headings, radians in (-pi, pi].
    fn uav_headings<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let h: Vec<f64> = self.env.uavs().iter().map(|u| u.heading).collect();
        h.into_pyarray(py)
    }

    /// Where each UAV's pre-planned path is at this step, `[n_uavs, 2]` metres.
    fn planned_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = (0..self.env.n_uavs())
            .flat_map(|i| {
                let p = self.env.planned_position(i);
                [p.x, p.y]
            })
            .collect();
        xy_array(py, flat)
    }

    /// Obstacle positions, `[n_obstacles, 2]` metres (only the obstacles of this episode).
    fn obstacle_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = self
            .env
            .obstacles()
            .iter()
            .flat_map(|o| [o.pos.x, o.pos.y])
            .collect();
        xy_array(py, flat)
    }

    /// Obstacle velocities, `[n_obstacles, 2]` m/s.
    fn obstacle_velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = self
            .env
            .obstacles()
            .iter()
            .flat_map(|o| [o.vel.x, o.vel.y])
            .collect();
        xy_array(py, flat)
    }

    /// The episode's metrics so far (final once it has ended): the Fig. 5 quantities.
    fn episode_metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        metrics_dict(py, &self.env.episode_metrics())
    }

    /// What UAV `i` senses now: heading, speed, and neighbours and obstacles within its
    /// sensing radius as `[dx, dy, vx, vy]` rows (the input of `maca.eas`).
    fn local_view<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        if i >= self.env.n_uavs() {
            return Err(PyValueError::new_err(format!(
                "UAV {i} does not exist: the swarm has {} UAVs",
                self.env.n_uavs()
            )));
        }
        let mut view = LocalView::default();
        self.env.local_view_into(i, &mut view);
        view_dict(py, &view)
    }
}

impl Env {
    fn obs_array<'py>(
        &self,
        py: Python<'py>,
        obs: Vec<f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let shape = (self.env.n_uavs(), self.env.layout().dim);
        let a = Array2::from_shape_vec(shape, obs)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }
}

fn xy_array(py: Python<'_>, flat: Vec<f64>) -> PyResult<Bound<'_, PyArray2<f64>>> {
    let rows = flat.len() / 2;
    let a = Array2::from_shape_vec((rows, 2), flat)
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}

/// Most environments one [`VecEnv`] holds (as `maca bench env --envs`).
const MAX_ENVS: usize = 65_536;
/// Most bytes of observation buffers one [`VecEnv`] may need.
const MAX_OBS_BYTES: f64 = 8.0 * (1u64 << 30) as f64;

/// Many MacaEnvs of one scenario stepped together (the simulator's `EnvPool`).
///
/// `step(actions [num_envs, n_uavs])` returns `(obs [E, N, D], rewards [E], terminated [E],
/// truncated [E], infos)`. A finished environment is reset at once with the pool's next seed
/// (first episodes get `seed .. seed + num_envs`, then one seed after another), so `obs` shows
/// its new episode; `infos["final_obs"]` holds the observations right after the step
/// (`_final_obs` marks the finished rows) and `infos["episodes"]` the metrics of the episodes
/// that ended, each with its `env` index. The step runs with the GIL released.
#[pyclass(module = "maca._maca", subclass)]
#[derive(Debug)]
struct VecEnv {
    pool: EnvPool,
    scenario: Scenario,
    eas: bool,
    actions: Vec<f32>,
    changed: Vec<bool>,
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (scenario, num_envs, seed=0, eas=false))]
    fn new(scenario: &str, num_envs: usize, seed: u64, eas: bool) -> PyResult<Self> {
        let scenario = scenario_from_json(scenario)?;
        if num_envs == 0 || num_envs > MAX_ENVS {
            return Err(PyValueError::new_err(format!(
                "num_envs must be in 1..={MAX_ENVS}, got {num_envs}"
            )));
        }
        // The pool's observation and next-observation buffers and one output copy: refuse a
        // size that would abort the interpreter on a failed allocation instead.
        let bytes = num_envs as f64
            * scenario.n_uavs as f64
            * scenario.layout().dim as f64
            * std::mem::size_of::<f32>() as f64
            * 3.0;
        if bytes > MAX_OBS_BYTES {
            return Err(PyValueError::new_err(format!(
                "{num_envs} environments of {} UAVs x {} observation values need {:.1} GiB of \
                 observation buffers (at most {:.0} GiB): lower num_envs",
                scenario.n_uavs,
                scenario.layout().dim,
                bytes / f64::from(1u32 << 30),
                MAX_OBS_BYTES / f64::from(1u32 << 30)
            )));
        }
        let pool = EnvPool::new(scenario.clone(), num_envs, seed).map_err(scenario_err)?;
        let n = pool.n_uavs();
        Ok(Self {
            pool,
            scenario,
            eas,
            actions: vec![0.0; num_envs * n],
            changed: vec![false; num_envs * n],
        })
    }

    /// Environments in the pool.
    #[getter]
    fn num_envs(&self) -> usize {
        self.pool.len()
    }

    /// UAVs per environment.
    #[getter]
    fn n_uavs(&self) -> usize {
        self.pool.n_uavs()
    }

    /// Length of one UAV's observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.pool.dim()
    }

    /// Whether EAS filters the actions.
    #[getter]
    fn eas(&self) -> bool {
        self.eas
    }

    /// The seed the next episode to start will get.
    #[getter]
    fn next_seed(&self) -> u64 {
        self.pool.next_seed()
    }

    /// The scenario, every field, as JSON.
    #[getter]
    fn scenario_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.scenario).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Largest |value| of each observation column over any episode of this scenario.
    #[getter]
    fn obs_high<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        obs_high(py, &self.scenario)
    }

    /// Restarts every environment: episodes `seed .. seed + num_envs` (without a seed, the
    /// pool's next seeds). Returns the observations `[E, N, D]`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let first = seed.unwrap_or_else(|| self.pool.next_seed());
        self.pool =
            EnvPool::new(self.scenario.clone(), self.pool.len(), first).map_err(scenario_err)?;
        let obs = self.pool.obs().to_vec();
        self.obs_array(py, obs)
    }

    /// Steps every environment; see the class documentation.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
    )> {
        let e = self.pool.len();
        let n = self.pool.n_uavs();
        read_actions(actions, &[e, n], &mut self.actions)?;
        let eas = self.eas;
        let Self {
            pool,
            actions,
            changed,
            ..
        } = self;
        let stepped = py.detach(|| {
            if eas {
                pool.apply_eas(actions, changed);
            }
            pool.step(actions).map(|s| {
                let next_obs = if s.finished.is_empty() {
                    Vec::new()
                } else {
                    s.next_obs.to_vec()
                };
                (
                    s.obs.to_vec(),
                    next_obs,
                    s.rewards.to_vec(),
                    s.terminated.to_vec(),
                    s.truncated.to_vec(),
                    s.finished.to_vec(),
                )
            })
        });
        let (obs, next_obs, rewards, terminated, truncated, finished) = stepped.map_err(sim_err)?;
        let infos = PyDict::new(py);
        if !finished.is_empty() {
            let done: Vec<bool> = terminated
                .iter()
                .zip(&truncated)
                .map(|(a, b)| *a || *b)
                .collect();
            let episodes = PyList::empty(py);
            for (m, env) in finished
                .iter()
                .zip(done.iter().enumerate().filter(|(_, d)| **d).map(|(k, _)| k))
            {
                let d = metrics_dict(py, m)?;
                d.set_item("env", env)?;
                episodes.append(d)?;
            }
            infos.set_item("final_obs", self.obs_array(py, next_obs)?)?;
            infos.set_item("_final_obs", done.into_pyarray(py))?;
            infos.set_item("episodes", episodes)?;
        }
        if eas {
            let changed = Array2::from_shape_vec((e, n), self.changed.clone())
                .map_err(|err| PyRuntimeError::new_err(err.to_string()))?;
            infos.set_item("eas", changed.into_pyarray(py))?;
        }
        Ok((
            self.obs_array(py, obs)?,
            Array1::from_vec(rewards).into_pyarray(py),
            terminated.into_pyarray(py),
            truncated.into_pyarray(py),
            infos,
        ))
    }
}

impl VecEnv {
    fn obs_array<'py>(
        &self,
        py: Python<'py>,
        obs: Vec<f32>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let shape = (self.pool.len(), self.pool.n_uavs(), self.pool.dim());
        let a = Array3::from_shape_vec(shape, obs)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }
}

/// The compiled part of the `maca` package.
#[pymodule]
fn _maca(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(resolve_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(eas, m)?)?;
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    Ok(())
}
