//! Speed of the learners, one thread, with their presets' hyperparameters:
//! environment decisions per CPU-second for PPO on TGV, ABC and TURB and for
//! A2C on TGV, each beside the `f64` learner as it was before the `f32`
//! networks (kept under `benches/f64/`), in the same run; and the part of
//! PPO's time spent outside the environment (the networks, sampling, GAE).
//!
//! Run with `cargo bench -p rlflow-core --bench learn_bench`. TURB uses the
//! default record when it is in the data directory (`RLFLOW_DATA_DIR`, else
//! the platform's), else a 32² record of the same length generated once
//! into the temporary directory: the networks do the same work on either,
//! the environment step is cheaper on the small one (its rows stay in cache).
//! Rates are per CPU-second of the benchmark thread, so load from other
//! processes on the machine inflates them less than wall time would.

#[path = "f64/a2c.rs"]
mod a2c_f64;
#[path = "f64/ppo.rs"]
mod ppo_f64;

use rlflow_core::algo::a2c::{A2cConfig, A2cLearner};
use rlflow_core::algo::ppo::{PpoConfig, PpoLearner, Timing};
use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::flow::turb::{self, TurbDatasetConfig};

/// CPU time of this thread in seconds.
fn thread_cpu() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid clock id and a valid out-pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

fn environment(name: EnvName) -> Environment {
    let cfg = EnvConfig::preset(name);
    if name != EnvName::Turb {
        return Environment::analytic(cfg).unwrap();
    }
    let real = turb::dataset_path(&rlflow_core::paths::data_dir(None));
    let path = if real.exists() {
        real
    } else {
        let mut small = TurbDatasetConfig::default();
        small.dns.n = 32;
        small.dns.hyperviscosity = 1e-7;
        small.spinup_time = 1.0;
        let dir = std::env::temp_dir().join("rlflow-learn-bench");
        let path = dir.join(small.file_name());
        if !path.exists() {
            std::fs::create_dir_all(&dir).unwrap();
            turb::generate(&path, &small, &mut |_| {}).expect("a small TURB record");
        }
        path
    };
    println!("TURB record: {}", path.display());
    Environment::turb(cfg, turb::TurbFlow::open(&path).unwrap()).unwrap()
}

/// What one measurement gives.
struct Rate {
    decisions_per_s: f64,
    /// Shares of the learner's time: environment, rollout networks and
    /// sampling, update (from the learner's own clocks).
    timing: Timing,
}

impl Rate {
    fn shares(&self) -> (f64, f64, f64) {
        let t = self.timing;
        let total = t.env_s + t.rollout_nets_s + t.update_s;
        (t.env_s / total, t.rollout_nets_s / total, t.update_s / total)
    }

    /// CPU microseconds per decision outside the environment.
    fn nets_us(&self) -> f64 {
        let (env, ..) = self.shares();
        1e6 * (1.0 - env) / self.decisions_per_s
    }
}

/// Run `steps` steps of a learner and time them.
fn timed(steps: usize, per_step: usize, mut step: impl FnMut(&mut Vec<f64>)) -> f64 {
    let mut finished = Vec::new();
    let t = thread_cpu();
    for _ in 0..steps {
        step(&mut finished);
    }
    (steps * per_step) as f64 / (thread_cpu() - t)
}

fn ppo(env: &Environment, updates: usize, old: bool) -> Rate {
    let cfg = PpoConfig::preset(env.config.name);
    let (n, rollout) = (cfg.n_envs, cfg.rollout);
    let budget = 1_000_000;
    if old {
        let mut l = ppo_f64::PpoLearner::new(cfg, env, 0, budget);
        let decisions_per_s = timed(updates * rollout, n, |f| l.step(f));
        Rate { decisions_per_s, timing: l.timing }
    } else {
        let mut l = PpoLearner::new(cfg, env, 0, budget);
        let decisions_per_s = timed(updates * rollout, n, |f| l.step(f));
        Rate { decisions_per_s, timing: l.timing }
    }
}

fn a2c(env: &Environment, decisions: usize, old: bool) -> f64 {
    let cfg = A2cConfig::preset(env.config.name);
    let n = cfg.n_envs;
    if old {
        let mut l = a2c_f64::A2cLearner::new(cfg, env, 0);
        timed(decisions / n, n, |f| l.step(f))
    } else {
        let mut l = A2cLearner::new(cfg, env, 0);
        timed(decisions / n, n, |f| l.step(f))
    }
}

/// Decisions per second of the environment alone: `n` agents, one fixed direction.
fn env_only(env: &Environment, n: usize, decisions: usize) -> f64 {
    let mut venv = env.vec_env(n, rlflow_core::vecenv::AutoReset::On, 0);
    let dim = env.config.dim();
    let actions: Vec<f64> = (0..n * dim).map(|k| if k % dim == dim - 1 { 1.0 } else { 0.0 }).collect();
    let mut obs = vec![0.0; n * env.config.obs_dim()];
    let mut out = rlflow_core::vecenv::StepOutput::default();
    let t = thread_cpu();
    for _ in 0..decisions / n {
        venv.observe(&mut obs);
        venv.step(&actions, &mut out);
    }
    (decisions / n * n) as f64 / (thread_cpu() - t)
}

fn main() {
    // `--profile ENV` (or `a2c`): only the new PPO (A2C TGV) learner, long
    // enough for a profiler.
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--profile") {
        if args[i + 1] == "a2c" {
            println!("{:.0} decisions/s", a2c(&environment(EnvName::Tgv), 300_000, false));
            return;
        }
        let name: EnvName = args[i + 1].parse().unwrap();
        let updates = if name == EnvName::Abc { 10_000 } else { 1600 };
        println!("{:.0} decisions/s", ppo(&environment(name), updates, false).decisions_per_s);
        return;
    }
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let env = environment(EnvName::Tgv);
        assert!(ppo(&env, 1, false).decisions_per_s > 0.0 && ppo(&env, 1, true).decisions_per_s > 0.0);
        assert!(a2c(&env, 20, false) > 0.0 && a2c(&env, 20, true) > 0.0);
        println!("learn_bench: smoke run only (use cargo bench for figures)");
        return;
    }
    println!("PPO, one thread, preset hyperparameters; decisions per CPU-second:");
    println!(
        "{:>5}  {:>10} {:>10} {:>8}  {:>6} {:>8} {:>7}  {:>14}",
        "env", "f32 (new)", "f64 (old)", "speed-up", "env", "rollout", "update", "non-env µs/dec"
    );
    for (name, updates) in [(EnvName::Tgv, 300), (EnvName::Abc, 3000), (EnvName::Turb, 300)] {
        let env = environment(name);
        let new = ppo(&env, updates, false);
        let old = ppo(&env, updates / 4, true);
        let (e, r, u) = new.shares();
        println!(
            "{:>5}  {:>10.0} {:>10.0} {:>7.2}×  {:>5.1}% {:>7.1}% {:>6.1}%  {:>6.2} (old {:.2})",
            name.as_str(),
            new.decisions_per_s,
            old.decisions_per_s,
            new.decisions_per_s / old.decisions_per_s,
            100.0 * e,
            100.0 * r,
            100.0 * u,
            new.nets_us(),
            old.nets_us()
        );
    }
    let env = environment(EnvName::Tgv);
    let (new, old) = (a2c(&env, 200_000, false), a2c(&env, 20_000, true));
    let env_rate = env_only(&env, 1, 200_000);
    println!("\nA2C TGV (one agent, one update per decision), decisions per CPU-second:");
    println!(
        "  f32 {new:.0}, f64 {old:.0} ({:.2}×); {:.1} µs per decision, of which the environment {:.1} µs",
        new / old,
        1e6 / new,
        1e6 / env_rate
    );
}
