//! Environments from Python: a preset, keyword overrides, and TURB's dataset.
//!
//! [`EnvHandle`] is a validated [`EnvConfig`] joined to its flow by core's
//! [`Environment::open`], as in every rlflow program. TURB's record comes from
//! the one data-directory rule ([`rlflow_core::paths::data_dir`]: the
//! `data_dir=` keyword, else `RLFLOW_DATA_DIR`, else the platform default); it
//! is generated there on first use, with progress lines, and opened once per
//! process.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyString};
use rlflow_core::env::{EnvConfig, EnvError, EnvName, EnvOverrides, Environment, FlowKind, IfMissing, Observable};
use rlflow_core::flow::TurbFlow;

/// How often a thread waiting for the dataset looks at Python's signals (Ctrl-C).
const SIGNAL_POLL: Duration = Duration::from_millis(100);

/// An environment: preset, overrides and flow, ready to make simulators.
#[pyclass(module = "rlflow._rlflow", name = "EnvHandle", frozen)]
pub struct EnvHandle {
    pub env: Environment,
}

pub fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// An override's value as the text that [`EnvConfig::set`] parses. Floats
/// go through Rust's shortest round-trip formatting, so no bit is lost.
fn override_text(key: &str, value: &Bound<'_, PyAny>) -> PyResult<String> {
    if value.is_instance_of::<PyBool>() {
        return Err(PyTypeError::new_err(format!("override {key}={value}: expected a number or a string, not a bool")));
    }
    if value.is_instance_of::<PyInt>() {
        return Ok(value.str()?.to_string());
    }
    if value.is_instance_of::<PyFloat>() {
        return Ok(value.extract::<f64>()?.to_string());
    }
    if let Ok(s) = value.cast::<PyString>() {
        return Ok(s.to_string());
    }
    // numpy scalars and other numbers.
    match value.extract::<f64>() {
        Ok(x) => Ok(x.to_string()),
        Err(_) => Err(PyTypeError::new_err(format!(
            "override {key}={}: expected a number or a string, not {}",
            value.repr()?,
            value.get_type().name()?
        ))),
    }
}

/// The preset of `name` with `overrides`: every value read and checked
/// into the typed [`EnvOverrides`] (the same keys, bounds and messages as
/// the CLI's and the REST API's), then applied once and the whole validated.
pub fn env_config(name: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<EnvConfig> {
    let env_name: EnvName = name.parse().map_err(value_error)?;
    let mut cfg = EnvConfig::preset(env_name);
    let mut typed = EnvOverrides::default();
    if let Some(d) = overrides {
        for (k, v) in d.iter() {
            let key: String = k.extract()?;
            let text = override_text(&key, &v)?;
            typed.set(&key, &text).map_err(|e| value_error(EnvError::from(e)))?;
        }
    }
    typed.apply(&mut cfg).map_err(value_error)?;
    Ok(cfg)
}

/// TURB flows already opened by this process, by data directory.
fn opened() -> &'static Mutex<HashMap<PathBuf, TurbFlow>> {
    static OPENED: OnceLock<Mutex<HashMap<PathBuf, TurbFlow>>> = OnceLock::new();
    OPENED.get_or_init(Default::default)
}

fn lock_opened() -> PyResult<std::sync::MutexGuard<'static, HashMap<PathBuf, TurbFlow>>> {
    opened().lock().map_err(|_| PyRuntimeError::new_err("the cache of opened TURB datasets is poisoned"))
}

enum Progress {
    Line(String),
    Done(Result<Environment, EnvError>),
}

/// Why an environment could not be made: its flow's data (an `OSError`) or
/// its configuration (a `ValueError`).
fn open_error(e: EnvError) -> PyErr {
    match e {
        EnvError::FlowUnavailable(..) => PyOSError::new_err(e.to_string()),
        _ => value_error(e),
    }
}

/// The environment of `cfg` through core's one constructor,
/// [`Environment::open`]. TURB's record comes from `dir`: from this
/// process's cache, else opened, else generated (minutes) with each progress
/// line passed to `progress`. That work runs on its own thread with the
/// interpreter released; Ctrl-C interrupts the wait (a generation already
/// under way finishes in the background and writes its file atomically).
fn open_env(py: Python<'_>, cfg: EnvConfig, dir: &Path, progress: Option<&Bound<'_, PyAny>>) -> PyResult<Environment> {
    if cfg.name != EnvName::Turb {
        return Environment::open(cfg, dir, IfMissing::Generate, &mut |_| {}).map_err(open_error);
    }
    let key = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    // The lock is held only to look up and to insert, never across Python
    // calls. Two threads that miss at once both open (or generate, into
    // separate temporary files renamed into place): correct, only slower.
    if let Some(f) = lock_opened()?.get(&key) {
        return Environment::turb(cfg, f.clone()).map_err(open_error);
    }
    let (tx, rx) = mpsc::channel();
    let rx = Mutex::new(rx);
    let owned = dir.to_path_buf();
    std::thread::spawn(move || {
        let line_tx = tx.clone();
        let r = Environment::open(cfg, &owned, IfMissing::Generate, &mut |p| {
            if let Some(line) = p.line {
                let _ = line_tx.send(Progress::Line(line.to_string()));
            }
        });
        let _ = tx.send(Progress::Done(r));
    });
    let env = loop {
        // (A Receiver is not Sync; the Mutex only lets `detach` borrow it.)
        let next = py.detach(|| match rx.lock() {
            Ok(r) => r.recv_timeout(SIGNAL_POLL),
            Err(_) => Err(RecvTimeoutError::Disconnected),
        });
        match next {
            Ok(Progress::Line(line)) => {
                if let Some(p) = progress {
                    p.call1((line,))?;
                }
            }
            Ok(Progress::Done(r)) => break r.map_err(open_error)?,
            Err(RecvTimeoutError::Timeout) => py.check_signals()?,
            Err(RecvTimeoutError::Disconnected) => {
                return Err(PyRuntimeError::new_err("the thread opening the TURB dataset stopped without an answer"))
            }
        }
    };
    if let FlowKind::Turb(f) = &env.flow {
        lock_opened()?.entry(key).or_insert_with(|| f.clone());
    }
    Ok(env)
}

#[pymethods]
impl EnvHandle {
    /// `name` (TGV, ABC, TURB, any case) with `overrides` (key → number or
    /// string, applied in order); TURB's dataset from `data_dir` by the data
    /// directory rule, progress lines to `progress(line)`.
    #[new]
    #[pyo3(signature = (name, overrides=None, data_dir=None, progress=None))]
    fn new(
        py: Python<'_>,
        name: &str,
        overrides: Option<&Bound<'_, PyDict>>,
        data_dir: Option<PathBuf>,
        progress: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let cfg = env_config(name, overrides)?;
        let dir = rlflow_core::paths::data_dir(data_dir.as_deref());
        Ok(Self { env: open_env(py, cfg, &dir, progress)? })
    }

    #[getter]
    fn name(&self) -> &'static str {
        self.env.config.name.as_str()
    }

    /// Spatial dimension, and the length of an action.
    #[getter]
    fn dim(&self) -> usize {
        self.env.config.dim()
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.config.obs_dim()
    }

    #[getter]
    fn observable(&self) -> String {
        self.env.config.observable.to_string()
    }

    #[getter]
    fn split(&self) -> String {
        self.env.config.split.to_string()
    }

    #[getter]
    fn speed(&self) -> f64 {
        self.env.config.speed
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.env.config.dt
    }

    #[getter]
    fn decision_interval(&self) -> f64 {
        self.env.config.decision_interval
    }

    #[getter]
    fn decisions(&self) -> usize {
        self.env.config.decisions
    }

    /// Duration of an episode, `T`.
    #[getter]
    fn episode_time(&self) -> f64 {
        self.env.config.episode_time()
    }

    /// The paper's optimal surfing parameter for this flow.
    #[getter]
    fn tau_star(&self) -> f64 {
        self.env.config.name.tau_star()
    }

    /// Path of the TURB dataset this environment reads (None for TGV, ABC).
    #[getter]
    fn dataset(&self) -> Option<PathBuf> {
        match &self.env.flow {
            FlowKind::Turb(f) => Some(f.path().to_path_buf()),
            _ => None,
        }
    }

    /// The vorticity normal to the x–z plane (the plane of "up"), on the
    /// grid `xs × zs` at flow time `t`, as a `(len(zs), len(xs))` float64
    /// array (row 0 at the lowest z): `∂w/∂x − ∂u/∂z`, in 3D on the slice
    /// `y`. For rendering; at most 2²⁰ points.
    #[pyo3(signature = (t, xs, zs, y=0.0))]
    fn vorticity_slice<'py>(
        &self,
        py: Python<'py>,
        t: f64,
        xs: Vec<f64>,
        zs: Vec<f64>,
        y: f64,
    ) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        use numpy::{PyArray1, PyArrayMethods};
        if xs.len().saturating_mul(zs.len()) > 1 << 20 {
            return Err(PyValueError::new_err(format!(
                "a grid of {} × {} points: expected at most 2^20",
                xs.len(),
                zs.len()
            )));
        }
        if !(t.is_finite() && y.is_finite() && xs.iter().chain(&zs).all(|v| v.is_finite())) {
            return Err(PyValueError::new_err("t, y and every grid coordinate must be finite"));
        }
        let (dim, sample) = (self.env.flow.dim(), self.env.flow.sampler());
        let w: Vec<f64> = py.detach(|| {
            let mut w = Vec::with_capacity(xs.len() * zs.len());
            for &z in &zs {
                for &x in &xs {
                    // (x, z) in 2D; (x, y, z) in 3D, where "up" is the third axis.
                    let (_, a) = if dim == 2 { sample(&[x, z], t) } else { sample(&[x, y, z], t) };
                    let (up, across) = (dim - 1, 0);
                    w.push(a[up * dim + across] - a[across * dim + up]);
                }
            }
            w
        });
        PyArray1::from_vec(py, w).reshape([zs.len(), xs.len()])
    }

    /// The whole configuration as JSON (the `env` object of a saved model).
    fn config_json(&self) -> String {
        serde_json::to_string(&self.env.config).expect("an EnvConfig serialises")
    }

    fn __repr__(&self) -> String {
        let c = &self.env.config;
        format!(
            "EnvHandle({} v={} dt={} decision_interval={} decisions={} observable={} split={})",
            c.name, c.speed, c.dt, c.decision_interval, c.decisions, c.observable, c.split
        )
    }
}

/// The observable named `s`, as a Python error naming it if unknown.
pub fn observable(s: &str) -> PyResult<Observable> {
    s.parse().map_err(value_error)
}
