//! Speed of TURB: a DNS step at 256², opening the dataset (cheap and full
//! checks), and the interpolation cost per sample (velocity; velocity and
//! gradient), pointwise and through a whole RK4 batch.
//!
//! Run with `cargo bench -p rlflow-core --bench turb_bench`; the dataset is
//! read from `$RLFLOW_DATA_DIR` (default: the per-user data directory) and
//! must exist (`rlflow-cli flow generate turb`).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use rand::Rng as _;
use rlflow_core::dataset;
use rlflow_core::dns::{Dns, DnsConfig};
use rlflow_core::env::{EnvConfig, EnvName, Environment, Split};
use rlflow_core::flow::turb::{self, TurbFlow};
use rlflow_core::flow::{Flow, PERIOD};
use rlflow_core::rng;
use rlflow_core::vecenv::{AutoReset, StepOutput};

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
        println!("turb_bench: smoke run only (use cargo bench for figures)");
        return;
    }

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

    // A whole TURB evaluation batch: 64 agents, 500 decisions of one RK4 substep.
    let mut cfg = EnvConfig::preset(EnvName::Turb);
    cfg.set_split(Split::Test);
    let env = Environment::turb(cfg.clone(), flow).unwrap();
    let mut venv = env.vec_env(64, AutoReset::On, 3);
    let (od, ad) = (venv.obs_dim(), venv.act_dim());
    let mut obs = vec![0.0; 64 * od];
    let act: Vec<f64> = (0..64 * ad).map(|i| if i % 2 == 1 { 1.0 } else { 0.0 }).collect();
    let mut out = StepOutput::default();
    let secs = best_of(3, || {
        let t = Instant::now();
        for _ in 0..cfg.decisions {
            venv.observe(&mut obs);
            venv.step(&act, &mut out);
        }
        t.elapsed().as_secs_f64()
    });
    let decisions = (64 * cfg.decisions) as f64;
    println!(
        "TURB VecEnv, one thread: {:.2} M decisions/s (observe + one RK4 substep each; {:.0} ns per decision)",
        decisions / secs / 1e6,
        1e9 * secs / decisions
    );
}
