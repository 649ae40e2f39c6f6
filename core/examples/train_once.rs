//! One training run from the core library alone, without the CLI's service
//! dependencies: `cargo run --release -p rlflow-core --example train_once --
//! ALGO ENV [EPISODES] [DATA_DIR] [KEY=VALUE]...`. Prints one JSON line.

use std::time::Instant;

use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvConfig, EnvName, Environment, IfMissing};
use rlflow_core::paths;
use rlflow_core::train::{train, TrainOptions, TrainSpec, VecSink};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let algo: Algo = args.first().expect("usage: ALGO ENV [EPISODES] [DATA_DIR] [KEY=VALUE]...").parse().unwrap();
    let name: EnvName = args.get(1).expect("missing ENV").parse().unwrap();
    let episodes = args.get(2).and_then(|s| s.parse().ok());
    let data_dir = args.get(3).filter(|s| !s.contains('=')).cloned();
    let overrides = args.iter().skip(2).filter_map(|a| a.split_once('='));
    let dir = paths::data_dir(data_dir.as_deref().map(std::path::Path::new));
    let env = Environment::open(EnvConfig::preset(name), &dir, IfMissing::Generate, &mut |p| {
        p.line.into_iter().for_each(|l| eprintln!("{l}"))
    })
    .unwrap();
    let spec = TrainSpec::new(algo, name, 0, episodes).with_overrides(overrides).unwrap().resolve().unwrap();
    let started = Instant::now();
    let mut sink = VecSink::default();
    let out = train(&spec, &env, None, &TrainOptions::default(), &mut sink).unwrap();
    for p in sink.points.iter().filter(|p| p.episode % 1000 == 0) {
        eprintln!("episode {:>8} score {:.4}", p.episode, p.score);
    }
    println!(
        "{{\"algo\":\"{algo}\",\"env\":\"{name}\",\"episodes\":{},\"eval_mean\":{},\"eval_ci95\":{},\"best_episode\":{},\"best_curve_score\":{},\"wall_s\":{}}}",
        out.episodes,
        out.eval_mean,
        out.eval_ci95,
        out.best_episode,
        out.best_curve_score,
        started.elapsed().as_secs_f64()
    );
}
