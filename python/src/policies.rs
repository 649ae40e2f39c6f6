//! Policies from Python: the analytic baselines, saved models, and any Python
//! callable seen as a core [`Policy`].
//!
//! A baseline maps observations to directions through core's own policy
//! objects, so it acts exactly as it does in the evaluator. What it needs to
//! know about its environment (the observable, hence the gradient matrix, and
//! the dimension) comes from the environment it is bound to, or else from the
//! length of the observation when that is unambiguous.

use std::sync::Mutex;

use numpy::{AllowTypeChange, PyArray1, PyArrayLikeDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use rlflow_core::env::{EnvConfig, EnvName, Observable};
use rlflow_core::model::Model;
use rlflow_core::policy::{baseline, BaselineName, Policy};

use crate::envs::{value_error, EnvHandle};
use crate::shape_text;

/// What a baseline knows of its environment.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Binding {
    env: Option<EnvName>,
    observable: Observable,
    dim: usize,
}

/// The binding of an unbound policy, from the length of one observation.
fn infer(obs_dim: usize) -> PyResult<Binding> {
    let (observable, dim) = match obs_dim {
        2 => (Observable::Pair, 2),
        4 => (Observable::Gradient, 2),
        9 => (Observable::Gradient, 3),
        3 => {
            return Err(PyValueError::new_err(
                "an observation of length 3 is ABC's vorticity or TURB's (∂x u_x, ∂x u_z, ∂z u_x): \
                 make the policy with env=\"ABC\" or env=\"TURB\" (or an rlflow environment)",
            ))
        }
        n => {
            return Err(PyValueError::new_err(format!(
                "no rlflow environment observes {n} numbers (expected 2, 3, 4 or 9)"
            )))
        }
    };
    Ok(Binding { env: None, observable, dim })
}

/// Observations as given: any array-like of numbers, converted to float64.
type Obs<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

/// Directions for a batch of observations: `obs` is `(obs_dim,)` or
/// `(n, obs_dim)`, the result `(dim,)` or `(n, dim)`, float64.
fn act_on<'py>(
    py: Python<'py>,
    obs: Obs<'py>,
    bind: impl FnOnce(usize) -> PyResult<(Box<dyn Policy>, usize, usize)>,
) -> PyResult<Bound<'py, PyAny>> {
    let shape = obs.shape().to_vec();
    let (rows, width) = match shape.as_slice() {
        [w] => (None, *w),
        [n, w] => (Some(*n), *w),
        _ => {
            return Err(PyValueError::new_err(format!(
                "observations of shape {}: expected (obs_dim,) or (n, obs_dim)",
                shape_text(&shape)
            )))
        }
    };
    let (policy, od, ad) = bind(width)?;
    if width != od {
        return Err(PyValueError::new_err(format!(
            "observations of shape {}: this policy reads {od} numbers",
            shape_text(&shape)
        )));
    }
    let x: Vec<f64> = obs.as_array().iter().copied().collect();
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!("observation component {} is {} (not finite)", i, x[i])));
    }
    let n = rows.unwrap_or(1);
    let policy = policy.as_ref();
    let dirs = py.detach(|| {
        let mut d = vec![0.0; n * ad];
        if n > 0 {
            policy.act_batch(&x, od, &mut d, ad);
        }
        d
    });
    let arr = PyArray1::from_vec(py, dirs);
    Ok(match rows {
        None => arr.into_any(),
        Some(n) => arr.reshape([n, ad])?.into_any(),
    })
}

/// An analytic baseline: naive, surfing or discrete surfing.
#[pyclass(module = "rlflow._rlflow", name = "Baseline", frozen)]
pub struct Baseline {
    kind: BaselineName,
    tau: Option<f64>,
    binding: Option<Binding>,
}

impl Baseline {
    fn tau_for(&self, b: &Binding) -> PyResult<f64> {
        match (self.tau, b.env) {
            (Some(t), _) => Ok(t),
            (None, Some(e)) => Ok(e.tau_star()),
            (None, None) => {
                Err(PyValueError::new_err(format!("{}: no tau given and no env to take τ* from", self.kind)))
            }
        }
    }

    fn make(&self, b: &Binding) -> PyResult<Box<dyn Policy>> {
        let tau = if self.kind == BaselineName::Naive { 0.0 } else { self.tau_for(b)? };
        baseline(self.kind, tau, b.observable, b.dim).map_err(value_error)
    }

    /// The core policy for `cfg`, refusing an environment it was not made for.
    pub fn for_env(&self, cfg: &EnvConfig) -> PyResult<Box<dyn Policy>> {
        let want = Binding { env: Some(cfg.name), observable: cfg.observable, dim: cfg.dim() };
        if let Some(b) = self.binding {
            if b.observable != cfg.observable || b.dim != cfg.dim() || b.env.is_some_and(|e| e != cfg.name) {
                return Err(PyValueError::new_err(format!(
                    "{} was made for {} (observable {}) but the environment is {} (observable {})",
                    self.kind,
                    b.env.map(|e| e.as_str()).unwrap_or("an unnamed env"),
                    b.observable,
                    cfg.name,
                    cfg.observable
                )));
            }
        }
        self.make(&Binding { env: self.binding.and_then(|b| b.env).or(want.env), ..want })
    }
}

#[pymethods]
impl Baseline {
    /// `kind` is naive, surf or surf-discrete; `env` an env name or
    /// `EnvHandle`, `observable` an observable's name (either fixes what the
    /// policy reads; without them it is inferred from each observation).
    #[new]
    #[pyo3(signature = (kind, tau=None, env=None, observable=None))]
    fn new(kind: &str, tau: Option<f64>, env: Option<&Bound<'_, PyAny>>, observable: Option<&str>) -> PyResult<Self> {
        let kind: BaselineName = kind.parse().map_err(value_error)?;
        let obs = observable.map(crate::envs::observable).transpose()?;
        if let Some(t) = tau {
            if !(t.is_finite() && t >= 0.0) {
                return Err(PyValueError::new_err(format!("invalid tau {t} (expected a finite number ≥ 0)")));
            }
        }
        let binding = match env {
            Some(e) => {
                let cfg = if let Ok(h) = e.cast::<EnvHandle>() {
                    h.get().env.config.clone()
                } else {
                    let name: String = e.extract().map_err(|_| {
                        PyValueError::new_err(format!("env={}: expected an env name or an rlflow environment", e))
                    })?;
                    EnvConfig::preset(name.parse().map_err(value_error)?)
                };
                let o = obs.unwrap_or(cfg.observable);
                if !o.fits(cfg.dim()) {
                    return Err(PyValueError::new_err(format!("observable {o} does not exist in {}D", cfg.dim())));
                }
                Some(Binding { env: Some(cfg.name), observable: o, dim: cfg.dim() })
            }
            None => match obs {
                Some(Observable::Pair | Observable::Triple) => {
                    Some(Binding { env: None, observable: obs.unwrap(), dim: 2 })
                }
                Some(Observable::Vorticity) => Some(Binding { env: None, observable: Observable::Vorticity, dim: 3 }),
                // A gradient's length says its dimension.
                Some(Observable::Gradient) | None => None,
            },
        };
        if kind != BaselineName::Naive && tau.is_none() && binding.and_then(|b| b.env).is_none() {
            return Err(PyValueError::new_err(format!("{kind} needs tau (or env=, to use that environment's τ*)")));
        }
        Ok(Self { kind, tau, binding })
    }

    #[getter]
    fn kind(&self) -> String {
        self.kind.to_string()
    }

    /// τ (None for naive; the bound env's τ* when none was given).
    #[getter]
    fn tau(&self) -> Option<f64> {
        if self.kind == BaselineName::Naive {
            return None;
        }
        self.tau.or(self.binding.and_then(|b| b.env).map(|e| e.tau_star()))
    }

    #[getter]
    fn env(&self) -> Option<&'static str> {
        self.binding.and_then(|b| b.env).map(|e| e.as_str())
    }

    #[getter]
    fn observable(&self) -> Option<String> {
        self.binding.map(|b| b.observable.to_string())
    }

    /// Directions (float64, unit length) for one observation `(obs_dim,)` or
    /// a batch `(n, obs_dim)`.
    fn __call__<'py>(&self, py: Python<'py>, obs: Obs<'py>) -> PyResult<Bound<'py, PyAny>> {
        act_on(py, obs, |width| {
            let b = match self.binding {
                Some(b) => b,
                None => infer(width)?,
            };
            let od = b.observable.len(b.dim);
            Ok((self.make(&b)?, od, b.dim))
        })
    }

    fn __repr__(&self) -> String {
        let mut parts = Vec::new();
        if let Some(t) = self.tau() {
            parts.push(format!("tau={t}"));
        }
        if let Some(e) = self.env() {
            parts.push(format!("env={e:?}"));
        }
        let name = match self.kind {
            BaselineName::Naive => "naive",
            BaselineName::Surf => "surfing",
            BaselineName::SurfDiscrete => "surfing_discrete",
        };
        format!("rlflow.policies.{name}({})", parts.join(", "))
    }
}

/// A model saved by `rlflow-cli train --out` (or downloaded from a server):
/// its deterministic policy (the actor's mean direction; QL: argmax Q).
#[pyclass(module = "rlflow._rlflow", name = "Model", frozen)]
pub struct PyModel {
    pub model: Model,
}

impl PyModel {
    /// The policy for `cfg`, refusing an environment the model cannot act in.
    pub fn for_env(&self, cfg: &EnvConfig) -> PyResult<Box<dyn Policy>> {
        let m = &self.model;
        if m.env.name != cfg.name {
            return Err(PyValueError::new_err(format!("the model was trained on {}, not {}", m.env.name, cfg.name)));
        }
        if m.env.observable != cfg.observable {
            return Err(PyValueError::new_err(format!(
                "the model observes {}, not {}",
                m.env.observable, cfg.observable
            )));
        }
        Ok(m.policy())
    }
}

#[pymethods]
impl PyModel {
    /// Parse and check a model file's bytes.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        Model::from_bytes(data).map(|model| Self { model }).map_err(value_error)
    }

    /// Read and check a model file.
    #[staticmethod]
    fn load(path: std::path::PathBuf) -> PyResult<Self> {
        let bytes = std::fs::read(&path)
            .map_err(|e| PyOSError::new_err(format!("cannot read model {}: {e}", path.display())))?;
        Model::from_bytes(&bytes)
            .map(|model| Self { model })
            .map_err(|e| PyValueError::new_err(format!("cannot load model {}: {e}", path.display())))
    }

    #[getter]
    fn algo(&self) -> &'static str {
        self.model.algo.as_str()
    }

    #[getter]
    fn env(&self) -> &'static str {
        self.model.env.name.as_str()
    }

    #[getter]
    fn observable(&self) -> String {
        self.model.env.observable.to_string()
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.model.env.obs_dim()
    }

    #[getter]
    fn dim(&self) -> usize {
        self.model.env.dim()
    }

    /// The training seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.model.seed
    }

    /// Training episodes when the model was taken.
    #[getter]
    fn episode(&self) -> u64 {
        self.model.episode
    }

    /// The environment the model was trained in, as JSON.
    fn env_config_json(&self) -> String {
        serde_json::to_string(&self.model.env).expect("an EnvConfig serialises")
    }

    /// Directions (float64) for one observation `(obs_dim,)` or a batch
    /// `(n, obs_dim)`. The saved policy is deterministic.
    fn predict<'py>(&self, py: Python<'py>, obs: Obs<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (od, ad) = (self.model.env.obs_dim(), self.model.env.dim());
        act_on(py, obs, |_| Ok((self.model.policy(), od, ad)))
    }

    /// The same as `predict`: a model is a policy callable.
    fn __call__<'py>(&self, py: Python<'py>, obs: Obs<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.predict(py, obs)
    }

    fn __repr__(&self) -> String {
        let m = &self.model;
        format!("rlflow.Model(algo={}, env={}, seed={}, episode={})", m.algo, m.env.name, m.seed, m.episode)
    }
}

/// A Python callable as a core policy: `f(obs)` with `obs` float64 of shape
/// `(n, obs_dim)` must give `(n, dim)` directions. Called from the
/// evaluator's threads, each taking the interpreter in turn; the first error
/// is kept (later batches then stand still) and raised when the run is over.
pub struct PyPolicy {
    pub f: Py<PyAny>,
    pub error: Mutex<Option<PyErr>>,
}

impl PyPolicy {
    pub fn new(f: Py<PyAny>) -> Self {
        Self { f, error: Mutex::new(None) }
    }

    pub fn take_error(&self) -> Option<PyErr> {
        self.error.lock().ok().and_then(|mut e| e.take())
    }

    fn call(&self, obs: &[f64], obs_dim: usize, dirs: &mut [f64], act_dim: usize) -> PyResult<()> {
        Python::attach(|py| {
            let n = obs.len() / obs_dim;
            let x = PyArray1::from_slice(py, obs).reshape([n, obs_dim])?;
            let out = self.f.bind(py).call1((x,))?;
            let a: PyReadonlyArrayDyn<'_, f64> = out.extract().map_err(|_| {
                PyValueError::new_err(format!(
                    "the policy returned {}, not an array of float64 directions",
                    out.get_type()
                ))
            })?;
            if a.shape() != [n, act_dim] {
                return Err(PyValueError::new_err(format!(
                    "the policy returned directions of shape {} for {n} observations: expected ({n}, {act_dim})",
                    shape_text(a.shape())
                )));
            }
            for (i, (d, v)) in dirs.iter_mut().zip(a.as_array().iter()).enumerate() {
                if !v.is_finite() {
                    return Err(PyValueError::new_err(format!(
                        "the policy returned {v} for component {} of direction {} (not finite)",
                        i % act_dim,
                        i / act_dim
                    )));
                }
                *d = *v;
            }
            Ok(())
        })
    }
}

impl Policy for PyPolicy {
    fn act(&self, obs: &[f64], dir: &mut [f64]) {
        self.act_batch(obs, obs.len(), dir, dir.len());
    }

    fn act_batch(&self, obs: &[f64], obs_dim: usize, dirs: &mut [f64], act_dim: usize) {
        let failed = self.error.lock().map(|e| e.is_some()).unwrap_or(true);
        if failed {
            dirs.fill(0.0);
            return;
        }
        if let Err(e) = self.call(obs, obs_dim, dirs, act_dim) {
            dirs.fill(0.0);
            if let Ok(mut slot) = self.error.lock() {
                slot.get_or_insert(e);
            }
        }
    }
}

/// The core policy that `policy` stands for in `cfg`: a baseline, a saved
/// model, or a Python callable (already wrapped by the caller to take and
/// give float64 batches).
pub enum Resolved {
    Native(Box<dyn Policy>),
    Python(PyPolicy),
}

impl Resolved {
    pub fn of(policy: &Bound<'_, PyAny>, cfg: &EnvConfig) -> PyResult<Self> {
        if let Ok(b) = policy.cast::<Baseline>() {
            return Ok(Resolved::Native(b.get().for_env(cfg)?));
        }
        if let Ok(m) = policy.cast::<PyModel>() {
            return Ok(Resolved::Native(m.get().for_env(cfg)?));
        }
        Ok(Resolved::Python(PyPolicy::new(policy.clone().unbind())))
    }

    pub fn policy(&self) -> &dyn Policy {
        match self {
            Resolved::Native(p) => p.as_ref(),
            Resolved::Python(p) => p,
        }
    }

    /// The error a Python policy raised during the run, if any.
    pub fn finish(self) -> PyResult<()> {
        match self {
            Resolved::Python(p) => p.take_error().map_or(Ok(()), Err),
            Resolved::Native(_) => Ok(()),
        }
    }
}
