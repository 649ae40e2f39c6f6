//! PPO TGV's time to a confirmed deterministic score of 1.55, seeds 0–4.
//!
//! Protocol: for each seed, budgets from a fixed ladder are trained in
//! turn, each a fresh `rlflow_core::train::train` run with the preset and
//! the default options (so the learning rate anneals over that budget and
//! the best agent is evaluated deterministically on 4000 episodes of its own
//! seed stream, never seen in training). The seed's time is the wall time of
//! the first (smallest) budget whose evaluation reaches 1.55 — the whole run:
//! the normaliser's sampling, training and the evaluation (which uses every
//! core). Runs below 1.55 are not counted. The figure is the median over the
//! five seeds; the process CPU time of the counted runs is printed beside it,
//! since wall time on a shared machine includes other processes' turns.
//!
//! Run with `cargo bench -p rlflow-core --bench time_to_score`.

use std::time::Instant;

use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::spec::Variant;
use rlflow_core::train::{train, TrainOptions, TrainSpec, VecSink};

/// The score to reach (the paper's PPO TGV is 1.62 ± 0.01; surfing 1.46).
const TARGET: f64 = 1.55;

/// Budgets tried in turn, in episodes.
const LADDER: [u64; 12] = [2000, 3000, 4000, 5000, 6000, 8000, 10_000, 13_000, 16_000, 20_000, 25_000, 30_000];

/// CPU time of the whole process (all threads), in seconds.
fn process_cpu() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid clock id and a valid out-pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

struct Run {
    budget: u64,
    score: f64,
    ci95: f64,
    wall_s: f64,
    cpu_s: f64,
}

fn run(env: &Environment, seed: u64, budget: u64, eval_episodes: usize) -> Run {
    let spec = TrainSpec {
        algo: Algo::Ppo,
        env: EnvName::Tgv,
        seed,
        episodes: Some(budget),
        overrides: vec![],
        variant: Variant::Paper,
        best: None,
    }
    .resolve()
    .expect("the PPO TGV preset resolves");
    let opts = TrainOptions { eval_episodes, ..TrainOptions::default() };
    let (wall, cpu) = (Instant::now(), process_cpu());
    let out = train(&spec, env, None, &opts, &mut VecSink::default()).expect("a PPO TGV run");
    Run {
        budget,
        score: out.eval_mean,
        ci95: out.eval_ci95,
        wall_s: wall.elapsed().as_secs_f64(),
        cpu_s: process_cpu() - cpu,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() {
    let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let r = run(&env, 0, 50, 50);
        assert!(r.score.is_finite() && r.wall_s > 0.0);
        println!("time_to_score: smoke run only (use cargo bench for figures)");
        return;
    }
    println!("PPO TGV: the smallest budget of {LADDER:?} whose best agent scores ≥ {TARGET} (4000 eval episodes)");
    println!(
        "{:>4}  {:>7}  {:>15}  {:>7}  {:>7}  tried below it",
        "seed", "budget", "score ± 95% CI", "wall s", "CPU s"
    );
    let (mut walls, mut cpus) = (Vec::new(), Vec::new());
    for seed in 0..5 {
        let mut below = Vec::new();
        let hit = LADDER.iter().find_map(|&b| {
            let r = run(&env, seed, b, 4000);
            if r.score >= TARGET {
                Some(r)
            } else {
                below.push(format!("{}: {:.3}", r.budget, r.score));
                None
            }
        });
        match hit {
            Some(r) => {
                println!(
                    "{seed:>4}  {:>7}  {:>7.3} ± {:.3}  {:>7.2}  {:>7.2}  {}",
                    r.budget,
                    r.score,
                    r.ci95,
                    r.wall_s,
                    r.cpu_s,
                    below.join(", ")
                );
                walls.push(r.wall_s);
                cpus.push(r.cpu_s);
            }
            None => println!("{seed:>4}  not reached within the ladder: {}", below.join(", ")),
        }
    }
    if walls.len() == 5 {
        println!("median over seeds 0–4: {:.2} s wall, {:.2} s CPU", median(walls), median(cpus));
    } else {
        println!("median over seeds 0–4: not defined ({} of 5 seeds reached {TARGET})", walls.len());
    }
}
