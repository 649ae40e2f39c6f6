//! SAC's learning as it goes, for tuning its presets: every 100 episodes,
//! the mean training score of those 100 episodes (the stochastic policy),
//! the deterministic score of the current mean direction on 200 episodes
//! (seed 9), and the entropy weight α. Seed 0. At the end, the learner's
//! decisions per CPU-second of this thread (training only, without the
//! evaluations): the figure `protocol::decisions_per_cpu_second` holds.
//!
//! `cargo run --release -p rlflow-core --example sac_progress -- ENV EPISODES [KEY=VALUE]...`

use rlflow_core::algo::sac::{SacConfig, SacLearner};
use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::eval::{evaluate, EvalConfig};

/// CPU time of this thread in seconds.
fn thread_cpu() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid clock id and a valid out-pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: ENV EPISODES [KEY=VALUE]...";
    let name: EnvName = args.first().expect(usage).parse().unwrap();
    let episodes: usize = args.get(1).expect(usage).parse().expect(usage);
    let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
    let mut cfg = SacConfig::preset(name);
    for kv in &args[2..] {
        let (k, v) = kv.split_once('=').expect(usage);
        cfg.set(k, v).unwrap();
    }
    let per_step = cfg.n_envs as u64;
    let mut learner = SacLearner::new(cfg, &env, 0);
    let (mut finished, mut scores) = (Vec::new(), Vec::new());
    let clock = std::time::Instant::now();
    let mut next = 100;
    let (mut cpu, mut decisions) = (0.0, 0u64);
    while scores.len() < episodes {
        finished.clear();
        let t = thread_cpu();
        learner.step(&mut finished);
        cpu += thread_cpu() - t;
        decisions += per_step;
        scores.extend_from_slice(&finished);
        if scores.len() >= next {
            next += 100;
            let last = &scores[scores.len() - 100..];
            let policy = learner.agent().policy(env.config.dim());
            let det = evaluate(&env, policy.as_ref(), &EvalConfig { episodes: 200, seed: 9, ..Default::default() });
            println!(
                "{:>6} episodes: training {:.3}, deterministic {:.3}, alpha {:.4}, {:.0} s",
                scores.len(),
                last.iter().sum::<f64>() / 100.0,
                det.mean,
                learner.alpha(),
                clock.elapsed().as_secs_f64()
            );
        }
    }
    println!("{:.0} decisions per CPU-second of training", decisions as f64 / cpu);
}
