//! Host calibration for cost projections (`reproduce --dry-run`, `submit
//! --dry-run`): a fraction of a CPU-second of real training, then of real
//! evaluation, per (algorithm, environment, variant) cell of the plan, on
//! this machine. The rates are cached in the data directory with the CPU
//! model, the SIMD level and the binary that measured them, and measured
//! again when any of those differs, so a projection follows the host that
//! asks rather than the reference constants of `rlflow_core::protocol`.
//! A learner whose seeds workers train in lockstep (`Algo::lockstep_pays`)
//! is measured that way, `DEFAULT_LOCKSTEP_SEEDS` seeds at once, and its
//! rate is per seed: the projection counts its jobs as they will run.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rlflow_api::host::{process_cpu_seconds, Host};
use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvName, Environment, IfMissing};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::protocol::{CellRate, Rates};
use rlflow_core::spec::{BestRule, Variant};
use rlflow_core::train::{train_lockstep, Checkpoint, CurvePoint, LockstepRun, TrainOptions, TrainSink, TrainSpec};
use serde::{Deserialize, Serialize};

/// The cache's name in the data directory.
pub const CALIBRATION_FILE: &str = "calibration.json";
const FORMAT: &str = "rlflow-calibration";
/// 2: QL cells measured with their seeds in lockstep.
const VERSION: u32 = 2;
/// CPU-seconds of training timed per cell (at least: the window runs from
/// one update boundary to another, so it holds whole rollout-and-update
/// cycles), after a warm-up of a quarter of it (the first update, SAC's
/// random warm-up transitions).
const TRAIN_WINDOW_S: f64 = 1.0;
/// At least this many CPU-seconds of evaluation per cell (episodes doubled until then).
const EVAL_WINDOW_S: f64 = 0.3;

/// One (algorithm, environment, variant).
pub type CellKey = (Algo, EnvName, Variant);

/// What the cache holds.
#[derive(Debug, Serialize, Deserialize)]
struct CacheFile {
    format: String,
    version: u32,
    host: Host,
    /// The measuring binary (version, size, modification time): a rebuild
    /// may change the speed, so it measures again.
    binary: String,
    rates: Rates,
}

/// The rates a projection uses and where they come from.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub rates: Rates,
    pub host: Host,
    /// The cache file.
    pub path: PathBuf,
    /// Cells measured by this call (the others came from the cache).
    pub measured_now: Vec<CellKey>,
    /// Cells that could not be measured (TURB without its record) and keep
    /// the reference constants.
    pub unmeasured: Vec<(CellKey, String)>,
}

/// The binary's identity for the cache.
fn binary_id() -> String {
    let meta = std::env::current_exe().and_then(std::fs::metadata);
    let (len, modified) = match meta {
        Ok(m) => {
            let t = m.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
            (m.len(), t.map_or(0, |d| d.as_nanos()))
        }
        Err(_) => (0, 0),
    };
    format!("rlflow {} ({len} bytes, modified {modified} ns)", env!("CARGO_PKG_VERSION"))
}

/// The cached rates in `data_dir` that this host and binary measured, if any.
fn load(path: &Path, host: &Host, binary: &str) -> Rates {
    let Ok(text) = std::fs::read_to_string(path) else { return Rates::reference() };
    match serde_json::from_str::<CacheFile>(&text) {
        Ok(c) if c.format == FORMAT && c.version == VERSION && &c.host == host && c.binary == binary => c.rates,
        _ => Rates::reference(),
    }
}

/// Rates for `cells` on this host: the cached ones, the others measured now
/// and added to the cache (TURB only where its record is already in
/// `data_dir`: generating it would take minutes).
pub fn calibrate(data_dir: &Path, cells: &[CellKey]) -> Result<Calibration> {
    let host = Host::this();
    let binary = binary_id();
    let path = data_dir.join(CALIBRATION_FILE);
    let mut rates = load(&path, &host, &binary);
    let mut todo: Vec<CellKey> = Vec::new();
    for &c in cells {
        if rates.measured(c.0, c.1, c.2).is_none() && !todo.contains(&c) {
            todo.push(c);
        }
    }
    let mut cal =
        Calibration { rates: Rates::reference(), host, path, measured_now: Vec::new(), unmeasured: Vec::new() };
    if todo.is_empty() {
        cal.rates = rates;
        return Ok(cal);
    }
    let mut announced = false;
    for key in todo.iter().copied() {
        let environment = match open(data_dir, key) {
            Ok(Some(e)) => e,
            Ok(None) => {
                cal.unmeasured.push((key, "no TURB record in the data directory".into()));
                continue;
            }
            Err(e) => {
                cal.unmeasured.push((key, format!("{e:#}")));
                continue;
            }
        };
        if !announced {
            announced = true;
            eprintln!(
                "calibrating this host ({}, {}): up to {} cell(s), about {:.0} CPU-seconds each; cached in {}",
                cal.host.cpu,
                cal.host.simd,
                todo.len(),
                TRAIN_WINDOW_S * 1.25 + 2.0 * EVAL_WINDOW_S,
                cal.path.display()
            );
        }
        match measure(key, &environment) {
            Ok(rate) => {
                rates.insert(rate);
                cal.measured_now.push(key);
            }
            Err(e) => cal.unmeasured.push((key, format!("{e:#}"))),
        }
    }
    if !cal.measured_now.is_empty() {
        let file =
            CacheFile { format: FORMAT.into(), version: VERSION, host: cal.host.clone(), binary, rates: rates.clone() };
        std::fs::create_dir_all(data_dir).with_context(|| format!("cannot create {}", data_dir.display()))?;
        // Written whole then renamed, so a reader never sees half a file.
        let tmp = cal.path.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_vec_pretty(&file)?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, &cal.path).with_context(|| format!("cannot write {}", cal.path.display()))?;
    }
    cal.rates = rates;
    Ok(cal)
}

/// Times training between update boundaries: the episodes finished
/// between the first boundary after the warm-up and the first boundary a
/// window later, over the CPU time between them. (Timed between curve
/// points instead, a window of PPO's rollouts could end before the update
/// they pay for: PPO ABC measured 92k decisions per CPU-second that way,
/// 70k in steady state.)
struct Meter {
    /// Whether this run times the window; the other runs of a lockstep
    /// measurement only follow it and stop with it.
    timer: bool,
    stop: std::rc::Rc<std::cell::Cell<bool>>,
    warm_until: f64,
    first: Option<(f64, u64)>,
    last: Option<(f64, u64)>,
    done: bool,
    /// Episodes at the last boundary looked at: the clock (a system call)
    /// is read only at boundaries where an episode has finished since, not
    /// at every decision of the learners that are always at one.
    seen: u64,
}

impl TrainSink for Meter {
    type Error = std::convert::Infallible;
    fn curve_point(&mut self, _: CurvePoint) -> Result<bool, Self::Error> {
        Ok(!self.stop.get())
    }
    fn checkpoint(&mut self, _: Checkpoint) -> Result<bool, Self::Error> {
        Ok(true)
    }
    fn stop_requested(&self) -> bool {
        self.stop.get()
    }
    fn boundary(&mut self, episodes_done: u64) {
        if !self.timer || episodes_done == self.seen {
            return;
        }
        self.seen = episodes_done;
        let t = process_cpu_seconds().unwrap_or(0.0);
        match self.first {
            None if t >= self.warm_until => self.first = Some((t, episodes_done)),
            None => {}
            Some((t0, e0)) if t - t0 >= TRAIN_WINDOW_S && episodes_done > e0 => {
                self.last = Some((t, episodes_done));
                self.done = true;
                self.stop.set(true);
            }
            Some(_) => {}
        }
    }
}

/// The spec a cell is measured on: its preset at its default budget (the
/// budget sets rates such as PPO's κ, not the cost of a decision), keeping
/// the last agent, so no evaluation runs during training.
fn cell_spec((algo, env, variant): CellKey) -> TrainSpec {
    TrainSpec { variant, best: Some(BestRule::Final), ..TrainSpec::new(algo, env, 0, None) }
}

/// A cell's environment, or `None` for TURB without its record.
fn open(data_dir: &Path, key: CellKey) -> Result<Option<Environment>> {
    let resolved = cell_spec(key).resolve()?;
    match Environment::open(resolved.env, data_dir, IfMissing::Fail, &mut |_| {}) {
        Ok(e) => Ok(Some(e)),
        Err(_) if key.1 == EnvName::Turb => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// One cell's rates in `environment`.
fn measure(key: CellKey, environment: &Environment) -> Result<CellRate> {
    let (algo, env, variant) = key;
    anyhow::ensure!(process_cpu_seconds().is_some(), "this platform has no process CPU clock");
    let resolved = cell_spec(key).resolve()?;
    let decisions = resolved.env.decisions as f64;
    let opts = TrainOptions {
        curve_every: rlflow_core::spec::MAX_EPISODES,
        checkpoint_every: rlflow_core::spec::MAX_EPISODES,
        eval_episodes: 0,
        compare_rules: false,
    };
    // Seeds in lockstep where workers train them so: the rate per seed.
    let seeds = if algo.lockstep_pays() { rlflow_core::spec::DEFAULT_LOCKSTEP_SEEDS } else { 1 };
    let specs =
        (0..seeds as u64).map(|seed| TrainSpec { seed, ..cell_spec(key) }.resolve()).collect::<Result<Vec<_>, _>>()?;
    let start = process_cpu_seconds().unwrap_or(0.0);
    let stop = std::rc::Rc::new(std::cell::Cell::new(false));
    let mut meters: Vec<Meter> = (0..seeds)
        .map(|i| Meter {
            timer: i == 0,
            stop: stop.clone(),
            warm_until: start + TRAIN_WINDOW_S / 4.0,
            first: None,
            last: None,
            done: false,
            seen: 0,
        })
        .collect();
    let runs = specs
        .iter()
        .zip(meters.iter_mut())
        .map(|(spec, sink)| LockstepRun { spec, env: environment, resume: None, opts: &opts, sink })
        .collect();
    let (outcomes, _) = train_lockstep(runs);
    let outcome = outcomes.into_iter().next().expect("one run at least").map_err(|e| anyhow::anyhow!("{e}"))?;
    let (Some((t0, e0)), Some((t1, e1))) = (meters[0].first, meters[0].last) else {
        anyhow::bail!("its default budget ended before a measurement window");
    };
    anyhow::ensure!(e1 > e0 && t1 > t0, "no episode finished within the window");
    let train_rate = seeds as f64 * (e1 - e0) as f64 * decisions / (t1 - t0);

    let (_, policy) = rlflow_core::model::load_policy(&outcome.model)?;
    let mut episodes = 64;
    let eval_rate = loop {
        let cfg = EvalConfig { episodes, ..EvalConfig::default() };
        let t = process_cpu_seconds().unwrap_or(0.0);
        evaluate(environment, policy.as_ref(), &cfg);
        let dt = process_cpu_seconds().unwrap_or(0.0) - t;
        if dt >= EVAL_WINDOW_S || episodes >= 1 << 16 {
            break episodes as f64 * decisions / dt.max(1e-9);
        }
        episodes *= 2;
    };
    Ok(CellRate { algo, env, variant, train: train_rate, eval: eval_rate })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_is_measured_once_then_read_from_the_cache_of_this_host_and_binary() {
        let dir = tempfile::tempdir().unwrap();
        let cells = [(Algo::Ql, EnvName::Abc, Variant::Paper), (Algo::Ql, EnvName::Turb, Variant::Paper)];
        let first = calibrate(dir.path(), &cells).unwrap();
        assert_eq!(first.measured_now, vec![cells[0]]);
        // No TURB record here: that cell keeps the constants, and says why.
        assert_eq!(first.unmeasured.len(), 1);
        assert_eq!(first.unmeasured[0].0, cells[1]);
        let rate = *first.rates.measured(Algo::Ql, EnvName::Abc, Variant::Paper).unwrap();
        assert!(rate.train > 0.0 && rate.eval > 0.0 && rate.train.is_finite() && rate.eval.is_finite(), "{rate:?}");
        let again = calibrate(dir.path(), &cells[..1]).unwrap();
        assert!(again.measured_now.is_empty());
        assert_eq!(again.rates, first.rates);
        // A cache another host (or binary) wrote is not used.
        let path = dir.path().join(CALIBRATION_FILE);
        let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        doc["host"]["cpu"] = "another CPU".into();
        std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
        assert_eq!(load(&path, &Host::this(), &binary_id()), Rates::reference());
        doc["host"] = serde_json::to_value(Host::this()).unwrap();
        doc["binary"] = "another build".into();
        std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
        assert_eq!(load(&path, &Host::this(), &binary_id()), Rates::reference());
        // Nor is a file that is not a cache.
        std::fs::write(&path, b"not json").unwrap();
        assert_eq!(load(&path, &Host::this(), &binary_id()), Rates::reference());
        assert_eq!(calibrate(dir.path(), &cells[..1]).unwrap().measured_now, vec![cells[0]]);
    }
}
