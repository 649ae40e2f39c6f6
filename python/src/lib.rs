//! `rlflow._rlflow`: the native half of the Python package `rlflow`.
//!
//! It wraps rlflow-core and adds no physics: environments are core's presets
//! and flows ([`envs`]), sub-environments are agents of core's vector
//! environments ([`batch`], [`sim`]), policies are core's baselines and saved
//! models ([`policies`]), scores come from core's evaluator ([`eval`]). The
//! Gymnasium classes around them are Python (`python/rlflow/`).
//!
//! Every long call releases the interpreter; every bad input is a Python
//! exception that names the value, raised before anything is stepped.

use pyo3::prelude::*;

mod batch;
mod bench;
mod envs;
mod eval;
mod policies;
mod sim;

/// A shape as Python prints it: `(3,)`, `(64, 2)`.
pub(crate) fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

#[pymodule]
fn _rlflow(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<envs::EnvHandle>()?;
    m.add_class::<sim::Simulator>()?;
    m.add_class::<policies::Baseline>()?;
    m.add_class::<policies::PyModel>()?;
    m.add_function(wrap_pyfunction!(eval::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(eval::trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(bench::bench_core, m)?)?;
    m.add_function(wrap_pyfunction!(data_dir, m)?)?;
    m.add_function(wrap_pyfunction!(dataset_path, m)?)?;
    m.add_function(wrap_pyfunction!(write_test_turb_record, m)?)?;
    m.add_function(wrap_pyfunction!(write_test_turb3d_record, m)?)?;
    m.add("ENV_NAMES", rlflow_core::env::EnvName::ALL.map(|e| e.as_str()).to_vec())?;
    m.add("DATA_DIR_ENV", rlflow_core::paths::DATA_DIR_ENV)?;
    m.add("MAX_EVAL_EPISODES", rlflow_core::spec::MAX_EVAL_EPISODES)?;
    m.add("MAX_NUM_ENVS", batch::MAX_NUM_ENVS)?;
    Ok(())
}

/// The data directory by rlflow's one rule: `explicit`, else
/// `$RLFLOW_DATA_DIR`, else the platform's per-user data directory.
#[pyfunction]
#[pyo3(signature = (explicit=None))]
fn data_dir(explicit: Option<std::path::PathBuf>) -> std::path::PathBuf {
    rlflow_core::paths::data_dir(explicit.as_deref())
}

/// Where the default TURB dataset lives (or will be generated) in `data_dir`.
#[pyfunction]
fn dataset_path(data_dir: std::path::PathBuf) -> std::path::PathBuf {
    rlflow_core::flow::turb::dataset_path(&data_dir)
}

/// For tests only: write a small TURB record (32² solver grid, the default
/// frames and layout) under the default record's name in `data_dir`, where
/// `make("TURB", data_dir=…)` then finds it. The real record takes minutes to
/// generate; this one takes a second and is read by exactly the same code.
#[pyfunction]
fn write_test_turb_record(py: Python<'_>, data_dir: std::path::PathBuf) -> PyResult<std::path::PathBuf> {
    use rlflow_core::flow::turb::{dataset_path, generate, TurbDatasetConfig};
    let mut cfg = TurbDatasetConfig::default();
    cfg.dns.n = 32;
    cfg.dns.hyperviscosity = 1e-7;
    cfg.spinup_time = 1.0;
    let path = dataset_path(&data_dir);
    py.detach(|| {
        std::fs::create_dir_all(&data_dir)?;
        generate(&path, &cfg, &mut |_| {}).map_err(std::io::Error::other)
    })
    .map_err(|e| pyo3::exceptions::PyOSError::new_err(format!("cannot write a test TURB record: {e}")))?;
    Ok(path)
}

/// Write a 16³ TURB3D record under the default record's name into
/// `data_dir` (seconds; for tests, never for results). Returns its path.
#[pyfunction]
fn write_test_turb3d_record(py: Python<'_>, data_dir: std::path::PathBuf) -> PyResult<std::path::PathBuf> {
    use rlflow_core::flow::turb3d::{generate, record_path, Turb3dRecordConfig};
    let path = record_path(&data_dir);
    py.detach(|| {
        std::fs::create_dir_all(&data_dir)?;
        generate(&path, &Turb3dRecordConfig::small(), &mut |_| {}).map_err(std::io::Error::other)
    })
    .map_err(|e| pyo3::exceptions::PyOSError::new_err(format!("cannot write a test TURB3D record: {e}")))?;
    Ok(path)
}
