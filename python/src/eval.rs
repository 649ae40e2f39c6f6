//! The evaluator from Python: core's [`evaluate`] and one evaluator episode
//! step by step.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rlflow_core::eval::{evaluate_until, start_episode, EvalConfig};
use rlflow_core::spec::MAX_EVAL_EPISODES;
use rlflow_core::vecenv::{AutoReset, StepOutput};

use crate::batch::MAX_EPISODE;
use crate::envs::EnvHandle;
use crate::policies::Resolved;

/// Score `policy` over `episodes` episodes of `env` exactly as
/// `rlflow-cli eval` does: episode `k` starts from the evaluator's stream
/// `(seed, k)`, batches run on every core. Returns `(mean, ci95, scores)`.
/// Ctrl-C (or any signal handler that raises) stops it between rounds of
/// batches and raises here.
#[pyfunction]
pub fn evaluate<'py>(
    py: Python<'py>,
    env: &EnvHandle,
    policy: &Bound<'py, PyAny>,
    episodes: usize,
    seed: u64,
) -> PyResult<(f64, f64, Bound<'py, PyArray1<f64>>)> {
    if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
        return Err(PyValueError::new_err(format!(
            "episodes = {episodes}: expected an integer in [1, {MAX_EVAL_EPISODES}]"
        )));
    }
    let resolved = Resolved::of(policy, &env.env.config)?;
    let cfg = EvalConfig { episodes, seed, ..EvalConfig::default() };
    let p = resolved.policy();
    let interrupted: std::sync::Mutex<Option<PyErr>> = std::sync::Mutex::new(None);
    // Asked on this thread between rounds of batches: the interpreter's
    // signal handlers run only on its main thread, and only when asked.
    let stop = || match Python::attach(|py| py.check_signals()) {
        Ok(()) => false,
        Err(e) => {
            if let Ok(mut slot) = interrupted.lock() {
                slot.get_or_insert(e);
            }
            true
        }
    };
    let r = py.detach(|| evaluate_until(&env.env, p, &cfg, &stop));
    resolved.finish()?;
    if let Some(e) = interrupted.into_inner().ok().flatten() {
        return Err(e);
    }
    let r = r.ok_or_else(|| PyValueError::new_err("the evaluation stopped without a reason"))?;
    Ok((r.mean, r.ci95, PyArray1::from_vec(py, r.scores)))
}

/// Episode `episode` of the evaluator's `seed`, decision by decision:
/// a dict of `positions` (decisions + 1 rows, unwrapped), `times`,
/// `observations` (decisions + 1 rows), `actions`, `rewards` and `score`.
#[pyfunction]
pub fn trajectory<'py>(
    py: Python<'py>,
    env: &EnvHandle,
    policy: &Bound<'py, PyAny>,
    seed: u64,
    episode: u64,
) -> PyResult<Bound<'py, PyDict>> {
    if episode >= MAX_EPISODE {
        return Err(PyValueError::new_err(format!("episode {episode} is out of range (expected 0 ≤ episode < 2^40)")));
    }
    let resolved = Resolved::of(policy, &env.env.config)?;
    let p = resolved.policy();
    let cfg = &env.env.config;
    let (od, ad, steps) = (cfg.obs_dim(), cfg.dim(), cfg.decisions);
    let run = py.detach(|| {
        let mut venv = env.env.vec_env(1, AutoReset::Off, 0);
        start_episode(venv.as_mut(), 0, seed, episode);
        let mut pos = Vec::with_capacity((steps + 1) * ad);
        let mut times = Vec::with_capacity(steps + 1);
        let mut obs = vec![0.0; (steps + 1) * od];
        let mut acts = vec![0.0; steps * ad];
        let mut rewards = Vec::with_capacity(steps);
        let mut out = StepOutput::default();
        for k in 0..=steps {
            pos.extend(venv.position(0));
            times.push(venv.time(0));
            venv.observe(&mut obs[k * od..(k + 1) * od]);
            if k == steps {
                break;
            }
            let a = &mut acts[k * ad..(k + 1) * ad];
            p.act_batch(&obs[k * od..(k + 1) * od], od, a, ad);
            venv.step(a, &mut out);
            rewards.push(out.rewards[0]);
        }
        (pos, times, obs, acts, rewards, out.scores[0])
    });
    resolved.finish()?;
    let (pos, times, obs, acts, rewards, score) = run;
    let d = PyDict::new(py);
    d.set_item("positions", PyArray1::from_vec(py, pos).reshape([steps + 1, ad])?)?;
    d.set_item("times", PyArray1::from_vec(py, times))?;
    d.set_item("observations", PyArray1::from_vec(py, obs).reshape([steps + 1, od])?)?;
    d.set_item("actions", PyArray1::from_vec(py, acts).reshape([steps, ad])?)?;
    d.set_item("rewards", PyArray1::from_vec(py, rewards))?;
    d.set_item("score", score)?;
    Ok(d)
}
