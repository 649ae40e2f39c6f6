//! Pilot TURB datasets for tuning: generate (or open) a dataset with
//! overridden parameters, print its statistics and interpolation errors, and
//! score surfing over a τ grid with episodes starting anywhere in the record.
//! `cargo run --release -p rlflow-core --example turb_pilot -- DIR KEY=VALUE…`

use std::path::PathBuf;

use rlflow_core::env::{EnvConfig, EnvName, Environment, StartTimes};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::flow::turb::{ensure_dataset_with, TurbDatasetConfig};
use rlflow_core::policy::{Naive, Surfing};

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().expect("DIR"));
    let mut cfg = TurbDatasetConfig::default();
    let mut taus = vec![0.1, 0.15, 0.2, 0.25, 0.3, 0.4];
    let mut episodes = 1000;
    let mut window_tau = 0.23;
    for arg in args {
        let (k, v) = arg.split_once('=').expect("KEY=VALUE");
        let x: f64 = v.split(',').next().unwrap().parse().expect("number");
        match k {
            "n" => cfg.dns.n = x as usize,
            "nu" => cfg.dns.hyperviscosity = x,
            "p" => cfg.dns.hyper_order = x as u32,
            "drag" => cfg.dns.drag = x,
            "kmin" => cfg.dns.forcing_k_min = x,
            "kmax" => cfg.dns.forcing_k_max = x,
            "eps" => cfg.dns.energy_injection = x,
            "tauf" => cfg.dns.forcing_time = x,
            "cfl" => cfg.dns.cfl = x,
            "seed" => cfg.dns.seed = x as u64,
            "frames" => cfg.frames = x as usize,
            "spin" => cfg.spinup_time = x,
            "probe_every" => cfg.probe_every = x as usize,
            "episodes" => episodes = x as usize,
            "window_tau" => window_tau = x,
            "taus" => taus = v.split(',').map(|t| t.parse().unwrap()).collect(),
            _ => panic!("unknown key {k}"),
        }
    }
    let started = std::time::Instant::now();
    let flow =
        ensure_dataset_with(&dir, &cfg, &mut |p| p.line.into_iter().for_each(|l| eprintln!("{l}"))).expect("dataset");
    let wall = started.elapsed().as_secs_f64();
    let s = flow.stats();
    println!("{}", serde_json::to_string(&s).unwrap());
    println!(
        "path {} sha256 {} solver_steps {} wall {:.1}s",
        flow.path().display(),
        flow.sha256(),
        flow.header().solver_steps,
        wall
    );
    let mut env_cfg = EnvConfig::preset(EnvName::Turb);
    let last_start = flow.duration() - env_cfg.episode_time();
    if last_start < 0.0 {
        return;
    }
    // The splits of docs/science.md §6 are 10-unit windows; how much one window's surfing
    // score depends on which stretch of the record it is tells whether the
    // record is stationary enough for its test split to stand for the flow.
    let per_frame = &flow.header().frame_u_rms;
    let window = 10.0;
    let mut w0 = 0.0;
    while w0 + window <= flow.duration() + 1e-9 {
        let (a, b) = ((w0 / 0.01).round() as usize, ((w0 + window) / 0.01).round() as usize);
        let u = (per_frame[a..b.min(per_frame.len())].iter().map(|u| u * u).sum::<f64>() / (b - a) as f64).sqrt();
        let mut c = env_cfg.clone();
        c.start = StartTimes { first: w0, last: w0 + window - c.episode_time(), step: 0.01 };
        let env = Environment::turb(c, flow.clone()).unwrap();
        let ec = EvalConfig { episodes, seed: 0, ..EvalConfig::default() };
        let p = Surfing::new(window_tau, env.config.observable, 2).unwrap();
        let r = evaluate(&env, &p, &ec);
        println!(
            "window [{w0:4.0},{:4.0}) u_rms {u:.3} surf tau={window_tau} {:.3} ± {:.3}",
            w0 + window,
            r.mean,
            r.ci95
        );
        w0 += window;
    }
    env_cfg.start = StartTimes { first: 0.0, last: (last_start / 0.01).floor() * 0.01, step: 0.01 };
    let env = Environment::turb(env_cfg, flow).unwrap();
    let ec = EvalConfig { episodes, seed: 0, ..EvalConfig::default() };
    let r = evaluate(&env, &Naive, &ec);
    println!("naive {:.3} ± {:.3}", r.mean, r.ci95);
    for tau in taus {
        let p = Surfing::new(tau, env.config.observable, 2).unwrap();
        let r = evaluate(&env, &p, &ec);
        println!("surf tau={tau:.3} {:.3} ± {:.3}", r.mean, r.ci95);
    }
}
