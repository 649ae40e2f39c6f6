//! `Simulator`: a [`Batch`] as Python sees it, numpy arrays in and out.
//!
//! Every call copies its inputs out of numpy once, steps with the interpreter
//! released (other Python threads run meanwhile), and hands back freshly
//! allocated arrays, so that nothing returned is ever changed by a later call.

use std::sync::{Mutex, MutexGuard};

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use crate::batch::{Autoreset, Batch, BatchError, Transition, MAX_NUM_ENVS};
use crate::envs::EnvHandle;

/// `num_envs` agents of one environment, stepped together in Rust.
#[pyclass(module = "rlflow._rlflow", name = "Simulator", frozen)]
pub struct Simulator {
    batch: Mutex<Batch>,
    n: usize,
    obs_dim: usize,
    act_dim: usize,
}

fn batch_error(e: BatchError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

type Arrays<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>);

impl Simulator {
    fn lock(&self) -> PyResult<MutexGuard<'_, Batch>> {
        self.batch.lock().map_err(|_| PyRuntimeError::new_err("a previous call panicked; make a new environment"))
    }

    fn matrix<'py>(&self, py: Python<'py>, v: Vec<f64>, cols: usize) -> PyResult<Bound<'py, PyAny>> {
        let rows = v.len() / cols;
        Ok(PyArray1::from_vec(py, v).reshape([rows, cols])?.into_any())
    }
}

#[pymethods]
impl Simulator {
    /// `autoreset` is `next_step`, `same_step` (Gymnasium's modes) or
    /// `disabled` (a finished agent must be reset before it steps again).
    #[new]
    fn new(env: &EnvHandle, num_envs: usize, autoreset: &str) -> PyResult<Self> {
        if !(1..=MAX_NUM_ENVS).contains(&num_envs) {
            return Err(PyValueError::new_err(format!(
                "num_envs = {num_envs}: expected an integer in [1, {MAX_NUM_ENVS}]"
            )));
        }
        let mode = match autoreset {
            "next_step" => Autoreset::NextStep,
            "same_step" => Autoreset::SameStep,
            "disabled" => Autoreset::Disabled,
            other => {
                return Err(PyValueError::new_err(format!(
                    "unknown autoreset mode {other:?} (expected next_step, same_step or disabled)"
                )))
            }
        };
        let batch = Batch::new(&env.env, num_envs, mode);
        let (obs_dim, act_dim) = (batch.obs_dim(), batch.act_dim());
        Ok(Self { batch: Mutex::new(batch), n: num_envs, obs_dim, act_dim })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    #[getter]
    fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Chunks stepped in parallel (at most one per rayon thread).
    #[getter]
    fn chunks(&self) -> PyResult<usize> {
        Ok(self.lock()?.chunks())
    }

    #[getter]
    fn autoreset(&self) -> PyResult<&'static str> {
        Ok(match self.lock()?.mode() {
            Autoreset::NextStep => "next_step",
            Autoreset::SameStep => "same_step",
            Autoreset::Disabled => "disabled",
        })
    }

    /// Start agent `i` on episode `episodes[i]` of seed `seeds[i]`.
    /// Returns `(obs, episodes)`.
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<u64>, episodes: Vec<u64>) -> PyResult<Arrays<'py>> {
        if seeds.len() != self.n || episodes.len() != self.n {
            return Err(PyValueError::new_err(format!(
                "{} seeds and {} episodes for {} sub-environments",
                seeds.len(),
                episodes.len(),
                self.n
            )));
        }
        let t = py.detach(|| self.lock().map(|mut b| b.reset(&seeds, &episodes)))?.map_err(batch_error)?;
        Ok((self.matrix(py, t.obs, self.obs_dim)?, PyArray1::from_vec(py, t.episodes).into_any()))
    }

    /// One decision with directions `actions` (`num_envs × dim`, float64).
    /// Returns `(obs, rewards, truncated, scores, started, episodes, final_obs)`;
    /// `final_obs` is None unless the mode is `same_step`.
    fn step<'py>(&self, py: Python<'py>, actions: PyReadonlyArray2<'py, f64>) -> PyResult<Bound<'py, PyAny>> {
        let shape = actions.shape();
        if shape != [self.n, self.act_dim] {
            return Err(PyValueError::new_err(format!(
                "actions of shape {}: expected ({}, {}) (one {}D swimming direction per sub-environment)",
                crate::shape_text(shape),
                self.n,
                self.act_dim,
                self.act_dim
            )));
        }
        let owned;
        let a: &[f64] = match actions.as_slice() {
            Ok(s) => s,
            Err(_) => {
                owned = actions.as_array().iter().copied().collect::<Vec<f64>>();
                &owned
            }
        };
        let t: Transition = py.detach(|| self.lock().map(|mut b| b.step(a)))?.map_err(batch_error)?;
        let final_obs =
            if t.final_obs.is_empty() { py.None().into_bound(py) } else { self.matrix(py, t.final_obs, self.obs_dim)? };
        let out = (
            self.matrix(py, t.obs, self.obs_dim)?,
            PyArray1::from_vec(py, t.rewards),
            PyArray1::from_vec(py, t.truncated),
            PyArray1::from_vec(py, t.scores),
            PyArray1::from_vec(py, t.started),
            PyArray1::from_vec(py, t.episodes),
            final_obs,
        );
        Ok(out.into_pyobject(py)?.into_any())
    }

    /// Unwrapped positions (`num_envs × dim`) and flow times of every agent.
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Arrays<'py>> {
        let (pos, times) = self.lock()?.positions_and_times();
        Ok((self.matrix(py, pos, self.act_dim)?, PyArray1::from_vec(py, times).into_any()))
    }
}
