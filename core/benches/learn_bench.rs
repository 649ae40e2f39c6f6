//! Speed of the learners, one thread, with their presets' hyperparameters:
//! environment decisions per CPU-second for PPO on TGV, ABC and TURB and for
//! A2C on TGV, ABC and TURB, each beside the `f64` learner as it was before the `f32`
//! networks (kept under `benches/f64/`), in the same run; and the part
//! outside the environment ("nets": the networks, sampling, GAE), as the
//! learner's time less that of the environment stepped alone.
//!
//! PPO's speed changes along a run (the von Mises normaliser costs more
//! while κ is between 5 and 30), so each figure is over the first episodes
//! of a whole run: the default budgets of TGV and ABC, and a 2,000-episode
//! TURB run (a fifth of its default budget).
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
use rlflow_core::algo::ppo::{PpoConfig, PpoLearner};
use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::flow::turb::{self, TurbDatasetConfig};
use rlflow_core::vecenv::{AutoReset, StepOutput};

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

/// Run `steps` steps of a learner; decisions per CPU-second.
fn timed(steps: usize, per_step: usize, mut step: impl FnMut(&mut Vec<f64>)) -> f64 {
    let mut finished = Vec::new();
    let t = thread_cpu();
    for _ in 0..steps {
        step(&mut finished);
    }
    (steps * per_step) as f64 / (thread_cpu() - t)
}

/// A whole PPO run of `episodes` on `env`'s preset (without the normaliser's
/// sampling and the final evaluation): decisions per CPU-second.
fn ppo(env: &Environment, episodes: u64, old: bool) -> f64 {
    let cfg = PpoConfig::preset(env.config.name);
    let (n, rollout) = (cfg.n_envs, cfg.rollout);
    let updates = (episodes as usize * env.config.decisions).div_ceil(n * rollout);
    if old {
        let mut l = ppo_f64::PpoLearner::new(cfg, env, 0, episodes);
        timed(updates * rollout, n, |f| l.step(f))
    } else {
        let mut l = PpoLearner::new(cfg, env, 0, episodes);
        timed(updates * rollout, n, |f| l.step(f))
    }
}

/// Which A2C learner a row times.
#[derive(Clone, Copy, PartialEq)]
enum A2cPath {
    /// The `f64` learner of before the `f32` networks.
    F64,
    /// `f32`, the critic's step before the next decision's substeps.
    InOrder,
    /// `f32`, the critic's step during them (the learner's default; same bits).
    Interleaved,
}

fn a2c(env: &Environment, decisions: usize, path: A2cPath) -> f64 {
    let cfg = A2cConfig::preset(env.config.name);
    let n = cfg.n_envs;
    if path == A2cPath::F64 {
        let mut l = a2c_f64::A2cLearner::new(cfg, env, 0);
        timed(decisions / n, n, |f| l.step(f))
    } else {
        let mut l = A2cLearner::new(cfg, env, 0);
        l.set_interleave(path == A2cPath::Interleaved);
        timed(decisions / n, n, |f| l.step(f))
    }
}

/// Decisions per CPU-second of the environment alone: `n` agents stepping
/// (and observing) as a learner's do, with directions turning from step to step.
fn env_only(env: &Environment, n: usize, decisions: usize) -> f64 {
    let mut venv = env.vec_env(n, AutoReset::On, 0);
    let dim = env.config.dim();
    let mut actions = vec![0.0; n * dim];
    let mut obs = vec![0.0; n * env.config.obs_dim()];
    let mut out = StepOutput::default();
    let steps = decisions / n;
    let t = thread_cpu();
    for s in 0..steps {
        for (i, a) in actions.chunks_exact_mut(dim).enumerate() {
            let th = 0.7 * (s + i) as f64;
            a.fill(0.0);
            (a[0], a[dim - 1]) = (th.cos(), th.sin());
        }
        venv.observe(&mut obs);
        venv.step(&actions, &mut out);
    }
    (steps * n) as f64 / (thread_cpu() - t)
}

/// PPO on each preset over its first episodes, beside the `f64` learner.
fn ppo_rows() {
    println!("PPO, one thread, preset hyperparameters, decisions per CPU-second over a run's first episodes;");
    println!("\"env\": the environment alone (same agents, same decisions), \"nets\": the rest (µs per decision):");
    println!(
        "{:>5} {:>8}  {:>9} {:>9} {:>8}  {:>7}  {:>9} {:>9}  {:>12}",
        "env", "episodes", "f32 (new)", "f64 (old)", "speed-up", "env µs", "nets new", "nets old", "nets alone/s"
    );
    // TGV and ABC: their default budgets; TURB: a fifth of its 10,000.
    for (name, episodes) in [(EnvName::Tgv, 40_000), (EnvName::Abc, 5_000), (EnvName::Turb, 2_000)] {
        let env = environment(name);
        let n = PpoConfig::preset(name).n_envs;
        let decisions = episodes as usize * env.config.decisions;
        let env_us = 1e6 / env_only(&env, n, decisions.min(1_000_000));
        let (new, old) = (ppo(&env, episodes, false), ppo(&env, episodes, true));
        let (nets_new, nets_old) = (1e6 / new - env_us, 1e6 / old - env_us);
        println!(
            "{:>5} {episodes:>8}  {new:>9.0} {old:>9.0} {:>7.2}×  {env_us:>7.2}  {nets_new:>9.2} {nets_old:>9.2}  {:>12.0}",
            name.as_str(),
            new / old,
            1e6 / nets_new
        );
    }
}

fn main() {
    // `--profile ENV` (or `a2c`): only the new PPO (A2C TGV) learner, long
    // enough for a profiler.
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--profile") {
        if args[i + 1] == "a2c" {
            println!("{:.0} decisions/s", a2c(&environment(EnvName::Tgv), 300_000, A2cPath::Interleaved));
            return;
        }
        let name: EnvName = args[i + 1].parse().unwrap();
        let episodes = rlflow_core::spec::default_episodes(rlflow_core::algo::Algo::Ppo, name);
        println!("{:.0} decisions/s", ppo(&environment(name), episodes, false));
        return;
    }
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let env = environment(EnvName::Tgv);
        assert!(ppo(&env, 30, false) > 0.0 && ppo(&env, 30, true) > 0.0);
        for path in [A2cPath::F64, A2cPath::InOrder, A2cPath::Interleaved] {
            assert!(a2c(&env, 20, path) > 0.0);
        }
        assert!(env_only(&env, 10, 100) > 0.0);
        println!("learn_bench: smoke run only (use cargo bench for figures)");
        return;
    }
    // `-- --only a2c`: the A2C rows alone (the PPO rows take minutes).
    let only_a2c = args.windows(2).any(|w| w[0] == "--only" && w[1] == "a2c");
    if !only_a2c {
        ppo_rows();
        println!();
    }
    println!("A2C, one agent, one update per decision (actor and critic forward, backward and Adam), per CPU-second:");
    println!("\"interleaved\": the critic's step during the next decision's substeps (the default), \"in order\": before them;");
    println!("\"nets\": the learner's time beyond the environment alone, µs per decision:");
    println!(
        "{:>5} {:>9}  {:>11} {:>9} {:>9} {:>8}  {:>7}  {:>11} {:>9} {:>9}",
        "env",
        "decisions",
        "interleaved",
        "in order",
        "f64 (old)",
        "speed-up",
        "env µs",
        "nets interl",
        "in order",
        "f64"
    );
    for (name, decisions) in [(EnvName::Tgv, 200_000), (EnvName::Abc, 200_000), (EnvName::Turb, 200_000)] {
        let env = environment(name);
        // Once unmeasured: the first pass over TURB's memory-mapped record
        // takes its page faults, which the learners after it would not pay.
        env_only(&env, 1, decisions);
        let env_us = 1e6 / env_only(&env, 1, decisions);
        // Interleaved and in order twice each, alternating, so that load
        // weighs on both alike; the better run of each.
        let (mut inter, mut order) = (0.0f64, 0.0f64);
        for _ in 0..2 {
            inter = inter.max(a2c(&env, decisions, A2cPath::Interleaved));
            order = order.max(a2c(&env, decisions, A2cPath::InOrder));
        }
        let old = a2c(&env, decisions, A2cPath::F64);
        println!(
            "{:>5} {decisions:>9}  {inter:>11.0} {order:>9.0} {old:>9.0} {:>7.2}×  {env_us:>7.2}  {:>11.2} {:>9.2} {:>9.2}",
            name.as_str(),
            inter / old,
            1e6 / inter - env_us,
            1e6 / order - env_us,
            1e6 / old - env_us
        );
    }
}
