//! Episodes and time to a confirmed deterministic score: PPO, SAC and TD3
//! side by side, TGV to 1.55 and ABC to 2.20.
//!
//! Protocol: for each (algorithm, environment, seed), budgets from a fixed
//! ladder are trained in turn, each a fresh `rlflow_core::train::train` run
//! with the preset and the default options (so PPO's learning rate anneals
//! over that budget and the best agent is evaluated deterministically on
//! 4000 episodes of its own seed stream, never seen in training). The seed's
//! figure is the first (smallest) budget whose evaluation reaches the target
//! — its episodes, and the wall time of that whole run: the normaliser's
//! sampling, training and the evaluation (which uses every core). Runs below
//! the target are not counted. The figures are medians over the seeds; the
//! process CPU time of the counted runs is printed beside them, since wall
//! time on a shared machine includes other processes' turns. The best score
//! of every run tried is printed too.
//!
//! Run with `cargo bench -p rlflow-core --bench time_to_score` (both
//! algorithms, both environments, seeds 0–4), or choose with
//! `-- --algos ppo,sac --envs tgv,abc --seeds 3` (seeds `0..3`); `--set
//! key=value,…` overrides the presets (the figures are of the presets);
//! `--ladder 1000,1500,2000,…` replaces the ladder of budgets.

use std::time::Instant;

use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::spec::Variant;
use rlflow_core::train::{train, TrainOptions, TrainSpec, VecSink};

/// The score to reach in `env` (the paper's PPO: TGV 1.62 ± 0.01, ABC
/// 2.35 ± 0.03; surfing: 1.46 and 2.08).
fn target(env: EnvName) -> f64 {
    match env {
        EnvName::Tgv => 1.55,
        EnvName::Abc => 2.20,
        other => panic!("no target in {other}"),
    }
}

/// Budgets tried in turn, in episodes. The off-policy learners' (SAC,
/// TD3) start lower (they learn from every transition many times) and are
/// coarser: one of their episodes costs ten to a hundred times a PPO one.
fn ladder(algo: Algo, env: EnvName) -> &'static [u64] {
    match (algo, env) {
        (Algo::Sac | Algo::Td3, EnvName::Tgv) => &[250, 500, 1000, 2000],
        (Algo::Sac | Algo::Td3, _) => &[50, 100, 200, 400],
        (_, EnvName::Tgv) => &[2000, 3000, 4000, 5000, 6000, 8000, 10_000, 13_000, 16_000, 20_000, 25_000, 30_000],
        (_, _) => &[500, 1000, 1500, 2000, 3000, 4000, 5000, 6000, 8000, 10_000],
    }
}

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

fn run(algo: Algo, env: &Environment, seed: u64, budget: u64, eval_episodes: usize, sets: &[(String, String)]) -> Run {
    let spec = TrainSpec { variant: Variant::Paper, ..TrainSpec::new(algo, env.config.name, seed, Some(budget)) }
        .with_overrides(sets.iter().map(|(k, v)| (k, v)))
        .and_then(|s| s.resolve())
        .expect("a preset resolves");
    let opts = TrainOptions { eval_episodes, ..TrainOptions::default() };
    let (wall, cpu) = (Instant::now(), process_cpu());
    let out = train(&spec, env, None, &opts, &mut VecSink::default()).expect("a preset run");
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

/// The value after `--flag` on the command line, if any.
fn arg(flag: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` does not, and
    // only needs to know that the benchmark builds and runs.
    if !std::env::args().any(|a| a == "--bench") {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        for algo in [Algo::Ppo, Algo::Sac] {
            let r = run(algo, &env, 0, 50, 50, &[]);
            assert!(r.score.is_finite() && r.wall_s > 0.0);
        }
        println!("time_to_score: smoke run only (use cargo bench for figures)");
        return;
    }
    let algos: Vec<Algo> = arg("--algos")
        .unwrap_or_else(|| "ppo,sac".into())
        .split(',')
        .map(|a| a.parse().expect("--algos: a comma-separated list of ppo, sac, td3, a2c, ql"))
        .collect();
    let envs: Vec<EnvName> = arg("--envs")
        .unwrap_or_else(|| "tgv,abc".into())
        .split(',')
        .map(|e| e.parse().expect("--envs: a comma-separated list of tgv, abc"))
        .collect();
    let seeds: u64 = arg("--seeds").map_or(5, |s| s.parse().expect("--seeds: a number of seeds"));
    // Overrides of the presets (`--set key=value,key=value`), for every algorithm given.
    let sets: Vec<(String, String)> = arg("--set")
        .map(|s| {
            s.split(',')
                .map(|kv| kv.split_once('=').map(|(k, v)| (k.to_string(), v.to_string())).expect("--set: key=value,…"))
                .collect()
        })
        .unwrap_or_default();
    // Another ladder of budgets (`--ladder 1000,1500,2000`), for every
    // algorithm and environment given.
    let own: Option<Vec<u64>> = arg("--ladder")
        .map(|s| s.split(',').map(|b| b.parse().expect("--ladder: comma-separated episode budgets")).collect());
    for &name in &envs {
        let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
        let goal = target(name);
        for &algo in &algos {
            let ladder = own.as_deref().unwrap_or_else(|| ladder(algo, name));
            println!("\n{algo} {name}: the smallest budget of {ladder:?} whose best agent scores ≥ {goal} (4000 eval episodes)");
            println!(
                "{:>4}  {:>7}  {:>15}  {:>7}  {:>7}  tried below it",
                "seed", "budget", "score ± 95% CI", "wall s", "CPU s"
            );
            let (mut episodes, mut walls, mut cpus) = (Vec::new(), Vec::new(), Vec::new());
            for seed in 0..seeds {
                let mut below = Vec::new();
                let hit = ladder.iter().find_map(|&b| {
                    let r = run(algo, &env, seed, b, 4000, &sets);
                    eprintln!(
                        "  {algo} {name} seed {seed} budget {b}: {:.3} ± {:.3}, {:.1} s wall",
                        r.score, r.ci95, r.wall_s
                    );
                    if r.score >= goal {
                        Some(r)
                    } else {
                        below.push(format!("{}: {:.3} ({:.0} s)", r.budget, r.score, r.wall_s));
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
                        episodes.push(r.budget as f64);
                        walls.push(r.wall_s);
                        cpus.push(r.cpu_s);
                    }
                    None => println!("{seed:>4}  not reached within the ladder: {}", below.join(", ")),
                }
            }
            if walls.len() as u64 == seeds {
                println!(
                    "{algo} {name}, median over seeds 0–{}: {:.0} episodes, {:.2} s wall, {:.2} s CPU",
                    seeds - 1,
                    median(episodes),
                    median(walls),
                    median(cpus)
                );
            } else {
                println!("{algo} {name}: median not defined ({} of {seeds} seeds reached {goal})", walls.len());
            }
        }
    }
}
