//! Speed of the PPO training loop: environment decisions per second, and the
//! share of time spent stepping the environment versus in the networks
//! (rollout forward passes and sampling; the update's epochs).
//!
//! Run with `cargo bench -p rlflow-core --bench learn_bench`. One thread: the
//! learner itself is sequential (its results must not depend on threads).

use std::time::Instant;

use rlflow_core::algo::ppo::{PpoConfig, PpoLearner};
use rlflow_core::env::{EnvConfig, EnvName, Environment};

/// Decisions per second and time shares over `updates` PPO updates of `env`'s preset.
fn measure(name: EnvName, updates: usize) -> (f64, f64, f64, f64) {
    let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
    let cfg = PpoConfig { norm_samples: 10_000, ..PpoConfig::preset(name) };
    let per_update = cfg.n_envs * cfg.rollout;
    let steps = updates * cfg.rollout;
    let mut learner = PpoLearner::new(cfg, &env, 0, 1_000_000);
    let mut finished = Vec::new();
    let t = Instant::now();
    for _ in 0..steps {
        learner.step(&mut finished);
    }
    let wall = t.elapsed().as_secs_f64();
    let tm = learner.timing;
    let total = tm.env_s + tm.rollout_nets_s + tm.update_s;
    ((updates * per_update) as f64 / wall, tm.env_s / total, tm.rollout_nets_s / total, tm.update_s / total)
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let (rate, ..) = measure(EnvName::Tgv, 2);
        assert!(rate > 0.0);
        println!("learn_bench: smoke run only (use cargo bench for figures)");
        return;
    }
    println!("PPO training loop, one thread (preset hyperparameters):");
    println!("{:>5}  {:>14}  {:>8}  {:>13}  {:>9}", "env", "decisions/s", "env", "rollout nets", "update");
    for (name, updates) in [(EnvName::Tgv, 300), (EnvName::Abc, 3000)] {
        let (rate, env, nets, update) = measure(name, updates);
        println!(
            "{:>5}  {:>14.0}  {:>7.1}%  {:>12.1}%  {:>8.1}%",
            name.as_str(),
            rate,
            100.0 * env,
            100.0 * nets,
            100.0 * update
        );
    }
}
