//! `VecEnv`: many MacaEnvs of one scenario stepped together into numpy arrays.

use maca_sim::{EnvPool, Scenario};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray3};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::convert::{metrics_dict, obs_high, read_actions, scenario_err, sim_err};
use crate::scenario::scenario_from_json;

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
pub(crate) struct VecEnv {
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
    /// `obs` as a numpy array `[num_envs, n_uavs, obs_dim]`.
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
