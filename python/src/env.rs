//! `Env`: one MacaEnv, observations as fresh numpy arrays.

use maca_sim::eas::LocalView;
use maca_sim::trace::TraceStep;
use maca_sim::{MacaEnv, SimError};
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::convert::{
    collision_dict, metrics_dict, obs_high, outcome_name, read_actions, scenario_err, sim_err,
    xy_array,
};
use crate::eas::view_dict;
use crate::scenario::scenario_from_json;

/// One MacaEnv. Observations come back as fresh `float32` arrays `[n_uavs, obs_dim]`.
///
/// With `record`, every state of the current episode is kept (as a trace step), so that
/// `render(size)` can draw the episode so far.
#[pyclass(module = "maca._maca")]
#[derive(Debug)]
pub(crate) struct Env {
    env: MacaEnv,
    started: bool,
    record: bool,
    /// The current episode's states, spawn first (only with `record`).
    history: Vec<TraceStep>,
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (scenario, record=false))]
    fn new(scenario: &str, record: bool) -> PyResult<Self> {
        let scenario = scenario_from_json(scenario)?;
        Ok(Self {
            env: MacaEnv::new(scenario).map_err(scenario_err)?,
            started: false,
            record,
            history: Vec::new(),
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
        if self.record {
            self.history.clear();
            let none = vec![0.0; self.env.n_uavs()];
            let eas = vec![false; self.env.n_uavs()];
            let spawn = TraceStep::capture(&self.env, 0.0, false, &none, &none, &eas);
            self.history.push(spawn);
        }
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
        let proposed = if self.record {
            joint.clone()
        } else {
            Vec::new()
        };
        if eas {
            self.env.apply_eas(&mut joint, &mut changed);
        }
        let step = self.env.step(&joint).map_err(sim_err)?;
        let (reward, terminated, truncated) = (step.reward, step.terminated, step.truncated);
        let outcome = step.outcome.map(outcome_name);
        let collided = !step.collisions.is_empty();
        let collisions = PyList::empty(py);
        for c in step.collisions {
            collisions.append(collision_dict(py, c)?)?;
        }
        let obs = step.obs.to_vec();
        if self.record {
            let s = TraceStep::capture(&self.env, reward, collided, &joint, &proposed, &changed);
            self.history.push(s);
        }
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

    /// The episode so far as a `size` x `size` RGB picture, `uint8 [size, size, 3]`: what
    /// `maca plot trajectory --gif` draws for this step, without title or axes (the view is
    /// the arena and everything that flew outside it so far). Needs `record`.
    fn render<'py>(&self, py: Python<'py>, size: u32) -> PyResult<Bound<'py, PyArray3<u8>>> {
        if !self.record {
            return Err(PyRuntimeError::new_err(
                "this environment records no frames: create it with render_mode=\"rgb_array\"",
            ));
        }
        let sc = self.env.scenario();
        let view = maca_render::square_view(sc, &self.history);
        let rgb = maca_render::rgb_frame(sc, &self.history, view, size).map_err(|e| match e {
            maca_render::RenderError::Size(_) => PyValueError::new_err(e.to_string()),
            _ => PyRuntimeError::new_err(e.to_string()),
        })?;
        let side = size as usize;
        let a = Array3::from_shape_vec((side, side, 3), rgb)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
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
    /// `obs` as a numpy array `[n_uavs, obs_dim]`.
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
