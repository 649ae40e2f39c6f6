//! Speed of TURB: a DNS step at 256², opening the dataset (cheap and full
//! checks), the interpolation cost per sample (velocity; velocity and
//! gradient), and decisions per second of a TURB `VecEnv` (observe + one RK4
//! substep, one thread) at the PPO preset's 10 agents and larger batches.
//!
//! Run with `cargo bench -p rlflow-flow --bench turb_bench [-- SECTION]`
//! (sections: dns, synthetic, record). The `synthetic` figures use a 256²
//! record of 701 frames written by the bench into the system's temporary
//! directory (184 MB: the real record's frame size, so the same stencil
//! reads; fewer frames, so it fits in this machine's L3 where the real 1.3 GB
//! record does not). The `record` figures need the real dataset in
//! `$RLFLOW_DATA_DIR` (default: the per-user data directory; `rlflow-cli flow
//! generate turb`) and are skipped without it.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use rand::Rng as _;
use rlflow_dns::dataset;
use rlflow_dns::dns::{Dns, DnsConfig};
use rlflow_flow::env::{EnvConfig, EnvName, Environment, Split, StartTimes};
use rlflow_flow::flow::turb::{self, TurbFlow};
use rlflow_flow::flow::{Flow, PERIOD};
use rlflow_flow::vecenv::{AutoReset, StepOutput};
use rlflow_num::rng;

/// Decisions per core-second of `n` agents of `env` on one thread (observe, then
/// one step with fixed directions), about `budget` decisions per repetition.
fn decisions_per_s(env: &Environment, n: usize, budget: usize) -> f64 {
    let mut venv = env.vec_env(n, AutoReset::On, 3);
    let (od, ad) = (venv.obs_dim(), venv.act_dim());
    let mut obs = vec![0.0; n * od];
    let act: Vec<f64> = (0..n * ad).map(|k| ((k * 7919) as f64).sin()).collect();
    let mut out = StepOutput::default();
    let steps = (budget / n).max(1);
    // One untimed pass maps the pages the agents start on.
    for _ in 0..steps.min(50) {
        venv.observe(&mut obs);
        venv.step(&act, &mut out);
    }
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

fn print_vecenv(what: &str, env: &Environment) {
    for n in [10, 64, 256, 1024] {
        let rate = decisions_per_s(env, n, 100_000);
        println!("  vecenv TURB-{what} n={n:<5} {rate:>10.0} decisions/core-s  {:>7.1} ns/decision", 1e9 / rate);
    }
}

/// The synthetic 256² record of 701 frames (written once, then reused).
fn synthetic_record() -> TurbFlow {
    let path = std::env::temp_dir().join("rlflow-bench-synthetic-256x701.rlfturb");
    if TurbFlow::open(&path).is_err() {
        let t = Instant::now();
        turb::write_synthetic(&path, 256, 701, 1).unwrap();
        println!("wrote {} in {:.1} s", path.display(), t.elapsed().as_secs_f64());
    }
    TurbFlow::open(&path).unwrap()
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

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let mut dns = Dns::new(DnsConfig { n: 32, ..DnsConfig::default() });
        dns.step(1e-3);
        assert!(dns.diagnostics().energy > 0.0);
        let dir = std::env::temp_dir().join(format!("rlflow-turb-bench-smoke-{}", std::process::id()));
        let path = dir.join("s.rlfturb");
        turb::write_synthetic(&path, 16, 8, 1).unwrap();
        let mut cfg = EnvConfig::preset(EnvName::Turb);
        cfg.decisions = 3;
        cfg.start = StartTimes { first: 0.0, last: 0.02, step: 0.01 };
        let env = Environment::turb(cfg, TurbFlow::open(&path).unwrap()).unwrap();
        assert!(decisions_per_s(&env, 10, 20) > 0.0);
        std::fs::remove_dir_all(dir).unwrap();
        println!("turb_bench: smoke run only (use cargo bench for figures)");
        return;
    }

    let only: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let run = |section: &str| only.is_empty() || only.iter().any(|o| section.contains(o.as_str()));
    if run("dns") {
        dns_step();
    }
    if run("synthetic") {
        // Episodes of the preset (500 decisions) starting at frames 0..=200.
        let flow = synthetic_record();
        let mut cfg = EnvConfig::preset(EnvName::Turb);
        cfg.start = StartTimes { first: 0.0, last: 2.0, step: 0.01 };
        let env = Environment::turb(cfg, flow).unwrap();
        println!("TURB VecEnv on the synthetic 256² × 701-frame record, one thread (decisions per core-second, observe + one RK4 substep):");
        print_vecenv("synthetic", &env);
    }
    if !run("record") {
        return;
    }
    let dir = std::env::var_os("RLFLOW_DATA_DIR").map(PathBuf::from).unwrap_or_else(turb::default_data_dir);
    let path = turb::dataset_path(&dir);
    if !path.exists() {
        println!("no dataset at {}: run `rlflow-cli flow generate turb` for the dataset figures", path.display());
        return;
    }
    let size = std::fs::metadata(&path).unwrap().len();
    println!("dataset {} ({:.3} GB)", path.display(), size as f64 / 1e9);
    let t = Instant::now();
    let sha = dataset::verify(&path).unwrap();
    println!("full verify (sha256 of data and file): {:.2} s, sha256 {sha}", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let flow = TurbFlow::open(&path).unwrap();
    println!("open (cheap checks + mmap, verified marker present): {:.2} ms", 1e3 * t.elapsed().as_secs_f64());

    // Random points and times over the whole record: the page cache holds the
    // file after verify, so this is the in-memory cost.
    let n = 1 << 16;
    let mut r = rng::stream(1, 0);
    let xs: Vec<[f64; 2]> = (0..n).map(|_| [r.random::<f64>() * PERIOD, r.random::<f64>() * PERIOD]).collect();
    let ts: Vec<f64> = (0..n).map(|_| r.random::<f64>() * flow.duration()).collect();
    let per_sample = |f: &mut dyn FnMut(usize) -> f64| {
        let secs = best_of(3, || {
            let t = Instant::now();
            let mut acc = 0.0;
            for k in 0..n {
                acc += f(k);
            }
            black_box(acc);
            t.elapsed().as_secs_f64()
        });
        1e9 * secs / n as f64
    };
    let v = per_sample(&mut |k| flow.velocity(&xs[k], ts[k])[0]);
    let g = per_sample(&mut |k| flow.velocity_gradient(&xs[k], ts[k]).1[0][0]);
    println!("interpolation, one thread, random points and times: velocity {v:.0} ns, velocity + gradient {g:.0} ns");

    let mut cfg = EnvConfig::preset(EnvName::Turb);
    cfg.set_split(Split::Test);
    let env = Environment::turb(cfg, flow).unwrap();
    println!("TURB VecEnv on the real record, test split, one thread (decisions per core-second, observe + one RK4 substep):");
    print_vecenv("record", &env);
}

fn dns_step() {
    let mut dns = Dns::new(DnsConfig::default());
    dns.advance_to(0.05);
    let steps = 50;
    let secs = best_of(3, || {
        let t = Instant::now();
        for _ in 0..steps {
            dns.step(1e-3);
        }
        t.elapsed().as_secs_f64()
    });
    println!("DNS 256², IF-RK4 step ({} threads): {:.2} ms", rayon::current_num_threads(), 1e3 * secs / steps as f64);
}
