//! Speed of the simulation core: decisions per second of a `VecEnv` (observe
//! and step, one thread) at the PPO presets' agent counts and larger batches,
//! RK4 substeps per second per core for the analytic flows, and the wall time
//! of the paper's 4000-episode evaluation.
//!
//! Run with `cargo bench -p rlflow-core --bench core_bench [-- SECTION]`
//! (sections: vecenv, substeps, eval). Each figure is the best of a few
//! repetitions; ratios are computed within one run (`bench/env_compare.sh`
//! runs this binary built at two commits, alternately).

use std::hint::black_box;
use std::time::Instant;

use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::flow::{Abc, Flow, Gradient, Tgv};
use rlflow_core::policy::Surfing;
use rlflow_core::vecenv::{AutoReset, StepOutput, VecEnv, VecEnvironment};

/// Decisions per core-second of `n` agents of `env` on one thread: observe, then
/// step with fixed pseudo-random directions, as a learner's rollout does
/// (without the networks). About `budget` decisions per repetition.
fn decisions_per_s(env: &Environment, n: usize, budget: usize) -> f64 {
    let mut venv = env.vec_env(n, AutoReset::On, 1);
    let (od, ad) = (venv.obs_dim(), venv.act_dim());
    let mut obs = vec![0.0; n * od];
    let act: Vec<f64> = (0..n * ad).map(|k| ((k * 7919) as f64).sin()).collect();
    let mut out = StepOutput::default();
    let steps = (budget / n).max(1);
    let secs = best_of(3, || {
        let t = thread_cpu_s();
        for _ in 0..steps {
            venv.observe(&mut obs);
            venv.step(black_box(&act), &mut out);
        }
        black_box(&obs);
        thread_cpu_s() - t
    });
    (n * steps) as f64 / secs
}

/// TGV through libm's sin/cos: what the fast kernel is measured against.
#[derive(Clone)]
struct TgvLibm(Tgv);

impl Flow<2> for TgvLibm {
    fn same_field(&self, other: &Self) -> bool {
        self.0 == other.0
    }

    fn velocity(&self, x: &[f64; 2], _t: f64) -> [f64; 2] {
        let (sx, cx) = x[0].sin_cos();
        let (sz, cz) = x[1].sin_cos();
        [-self.0.u0 * cx * sz, self.0.u0 * sx * cz]
    }
    fn velocity_gradient(&self, x: &[f64; 2], t: f64) -> ([f64; 2], Gradient<2>) {
        self.0.velocity_gradient(x, t)
    }
}

/// CPU time of this thread in seconds (`/proc/thread-self/schedstat`, in
/// nanoseconds), so that a rate is per core-second even while other
/// processes share the cores; the wall clock where that file is missing.
fn thread_cpu_s() -> f64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|t| t.parse::<u64>().ok()))
        .map(|ns| ns as f64 * 1e-9)
        .unwrap_or_else(|| START.get_or_init(Instant::now).elapsed().as_secs_f64())
}

fn best_of<F: FnMut() -> f64>(reps: usize, mut f: F) -> f64 {
    (0..reps).map(|_| f()).fold(f64::INFINITY, f64::min)
}

/// Substeps per core-second on one thread for `n` agents over `decisions` decisions.
fn substeps_per_s<const D: usize, F: Flow<D> + 'static>(cfg: &EnvConfig, flow: F, n: usize, decisions: usize) -> f64 {
    let mut env = VecEnv::<D, F>::new(cfg.clone(), flow, n, AutoReset::On, 1);
    let mut actions = vec![0.0; n * D];
    for a in actions.chunks_exact_mut(D) {
        a[D - 1] = 1.0;
    }
    let mut out = StepOutput::default();
    let secs = best_of(3, || {
        let t = thread_cpu_s();
        for _ in 0..decisions {
            env.step(black_box(&actions), &mut out);
        }
        thread_cpu_s() - t
    });
    (n * decisions * cfg.substeps()) as f64 / secs
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let tgv = EnvConfig::preset(EnvName::Tgv);
        assert!(substeps_per_s::<2, _>(&tgv, Tgv::default(), 8, 1) > 0.0);
        assert!(decisions_per_s(&Environment::analytic(tgv).unwrap(), 8, 8) > 0.0);
        println!("core_bench: smoke run only (use cargo bench for figures)");
        return;
    }
    let only: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let run = |section: &str| only.is_empty() || only.iter().any(|o| section.contains(o.as_str()));
    let tgv_cfg = EnvConfig::preset(EnvName::Tgv);
    let abc_cfg = EnvConfig::preset(EnvName::Abc);

    if run("vecenv") {
        println!("VecEnv decisions per core-second (thread CPU time), one thread, observe + step; PPO preset agent count first:");
        for (name, cfg, budget, counts) in
            [("TGV", &tgv_cfg, 20_000, [100, 64, 256, 1024]), ("ABC", &abc_cfg, 200_000, [10, 64, 256, 1024])]
        {
            let env = Environment::analytic(cfg.clone()).unwrap();
            for n in counts {
                let rate = decisions_per_s(&env, n, budget);
                println!(
                    "  vecenv {name:<4} n={n:<5} {:>10.0} decisions/core-s  {:>7.1} ns/decision  {:>7.2} M substeps/core-s",
                    rate,
                    1e9 / rate,
                    rate * cfg.substeps() as f64 / 1e6
                );
            }
        }
    }
    if run("substeps") {
        let n = 1024;
        let tgv_fast = substeps_per_s::<2, _>(&tgv_cfg, Tgv::default(), n, 10);
        let tgv_libm = substeps_per_s::<2, _>(&tgv_cfg, TgvLibm(Tgv::default()), n, 10);
        let abc = substeps_per_s::<3, _>(&abc_cfg, Abc::default(), n, 100);
        println!("RK4 substeps per core-second (thread CPU time), {n} agents per batch (step only):");
        println!("  TGV (fast sin/cos)  {:>8.2} M/s", tgv_fast / 1e6);
        println!("  TGV (libm sin/cos)  {:>8.2} M/s   fast/libm = {:.2}", tgv_libm / 1e6, tgv_fast / tgv_libm);
        println!("  ABC (fast sin/cos)  {:>8.2} M/s", abc / 1e6);
    }
    if !run("eval") {
        return;
    }

    let env = Environment::analytic(tgv_cfg.clone()).unwrap();
    let surf = Surfing::new(2.0, tgv_cfg.observable, 2).unwrap();
    let cfg = EvalConfig { episodes: 4000, seed: 0, ..EvalConfig::default() };
    let timed = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let mut mean = 0.0;
        let secs = best_of(3, || {
            let t = Instant::now();
            mean = pool.install(|| evaluate(&env, &surf, &cfg)).mean;
            t.elapsed().as_secs_f64()
        });
        (secs, mean)
    };
    let (one, m1) = timed(1);
    let (two, m2) = timed(2);
    assert_eq!(m1, m2, "thread count changed the result");
    println!("4000 TGV surfing episodes (τ = 2, 40 decisions × 100 substeps), Z/(vT) = {m1:.4}:");
    println!("  1 thread   {one:>6.3} s");
    println!("  2 threads  {two:>6.3} s   speed-up {:.2}", one / two);
    numpy_reference(one, two);
}

/// The same evaluation in vectorised numpy (bench/numpy_tgv_surf.py), when
/// numpy is installed, so the ratio comes from one run on one machine state.
fn numpy_reference(one: f64, two: f64) {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/numpy_tgv_surf.py");
    let out = std::process::Command::new("python3").arg(script).env("OPENBLAS_NUM_THREADS", "1").output();
    let text = match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).into_owned(),
        _ => {
            println!("numpy reference skipped (pip install numpy to compare)");
            return;
        }
    };
    // "... , 4.03 s for 4000 episodes on one core"
    let secs = text.split(", ").last().and_then(|t| t.split(' ').next()).and_then(|t| t.parse::<f64>().ok());
    print!("{text}");
    if let Some(np) = secs {
        println!("  rlflow vs numpy: {:.1}x on one core, {:.1}x on two", np / one, np / two);
    }
}
