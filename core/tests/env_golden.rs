//! Golden trajectories: the exact bits of every observation, reward, score and
//! final position of seeded `VecEnv` runs in TGV, ABC and a synthetic TURB
//! record, and of a few evaluations, as sha256 digests.
//!
//! The digests were recorded with the stepping code as it stood before the
//! structure-of-arrays and AVX-512 kernels (one RK4 stage at a time over an
//! array of agents, AVX2 batches of the same arithmetic as the pointwise
//! formulas). Every faster path must reproduce them exactly: a speed-up may
//! change how the arithmetic is scheduled, never which IEEE operations are
//! done in which order. Agent
//! counts are chosen off the SIMD widths (1, 7, 10, 13, 37, 100) so that the
//! partial vectors at the end of a batch are covered, and each run goes past an
//! episode end so that terminal observations and automatic resets are too.

use std::path::PathBuf;

use rand::Rng as _;
use rlflow_core::env::{EnvConfig, EnvName, Environment, Observable, StartTimes};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::flow::turb::{write_synthetic, TurbFlow};
use rlflow_core::policy::{Naive, Surfing};
use rlflow_core::rng;
use rlflow_core::vecenv::{AutoReset, StepOutput};
use sha2::{Digest, Sha256};

#[derive(Default)]
struct Digest64(Sha256);

impl Digest64 {
    fn f64s(&mut self, xs: &[f64]) {
        for x in xs {
            self.0.update(x.to_bits().to_le_bytes());
        }
    }
    fn hex(self) -> String {
        self.0.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Run `decisions` decisions of `n` agents with seeded actions (some of them
/// zero or NaN: "do not swim") and digest everything the batch reports.
fn run(env: &Environment, n: usize, reset: AutoReset, seed: u64, decisions: usize) -> String {
    let mut venv = env.vec_env(n, reset, seed);
    let (od, ad) = (venv.obs_dim(), venv.act_dim());
    let mut obs = vec![0.0; n * od];
    let mut act = vec![0.0; n * ad];
    let mut out = StepOutput::default();
    let mut r = rng::stream(seed, 77);
    let mut d = Digest64::default();
    for _ in 0..decisions {
        venv.observe(&mut obs);
        d.f64s(&obs);
        for a in act.chunks_exact_mut(ad) {
            let kind = r.random_range(0..20);
            for c in a.iter_mut() {
                *c = match kind {
                    0 => 0.0,
                    1 => f64::NAN,
                    _ => r.random::<f64>() * 2.0 - 1.0,
                };
            }
        }
        venv.step(&act, &mut out);
        d.f64s(&out.rewards);
        d.f64s(&out.dones.iter().map(|&b| b as u8 as f64).collect::<Vec<_>>());
        d.f64s(&out.scores);
        d.f64s(&out.terminal_obs);
    }
    let s = venv.state();
    for p in &s.positions {
        d.f64s(p);
    }
    d.f64s(&(0..n).map(|i| venv.time(i)).collect::<Vec<_>>());
    d.hex()
}

fn analytic(name: EnvName, overrides: &[(&str, &str)]) -> Environment {
    let mut cfg = EnvConfig::preset(name);
    for (k, v) in overrides {
        cfg.set(k, v).unwrap();
    }
    Environment::analytic(cfg).unwrap()
}

/// A 64² synthetic record of 81 frames in a fresh directory.
fn synthetic_turb() -> (TurbFlow, PathBuf) {
    let dir = std::env::temp_dir().join(format!("rlflow-golden-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("synthetic.rlfturb");
    write_synthetic(&path, 64, 81, 5).unwrap();
    (TurbFlow::open(&path).unwrap(), dir)
}

/// TURB episodes of 40 decisions starting at frames 0..=30 (random), so
/// that every episode stays inside the 81-frame record.
fn turb(flow: &TurbFlow, overrides: &[(&str, &str)]) -> Environment {
    let mut cfg = EnvConfig::preset(EnvName::Turb);
    cfg.decisions = 40;
    cfg.start = StartTimes { first: 0.0, last: 0.3, step: 0.01 };
    for (k, v) in overrides {
        cfg.set(k, v).unwrap();
    }
    Environment::turb(cfg, flow.clone()).unwrap()
}

#[test]
fn trajectories_are_bit_identical_to_the_reference_stepping() {
    let (flow, dir) = synthetic_turb();
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "TGV preset, 100 agents",
            run(&analytic(EnvName::Tgv, &[]), 100, AutoReset::On, 11, 45),
            "04331c597ef9de1ec77faa59dc2b24f7bef4e0f12fce4f71862d98e6b85a95ae",
        ),
        (
            "TGV, decision interval 0.1, 13 agents",
            run(&analytic(EnvName::Tgv, &[("decision_interval", "0.1")]), 13, AutoReset::On, 12, 410),
            "054a60c83e802b21d59e0404e6b67eab29f77421385f47783d7530d50b84eea7",
        ),
        (
            "TGV, 1 agent, no reset",
            run(&analytic(EnvName::Tgv, &[]), 1, AutoReset::Off, 13, 40),
            "90f29d8ef1fae03e109ffc79c45aecf1084972c70ada2c9764bdfb8ff879ee37",
        ),
        (
            "ABC preset, 10 agents",
            run(&analytic(EnvName::Abc, &[]), 10, AutoReset::On, 21, 205),
            "f72d29fd5e8ebeb4b3795bf8ef2d428b6a178a7e1f5b7c0d3d31dfafa2df45b0",
        ),
        (
            "ABC, gradient observable, 37 agents, no reset",
            run(&analytic(EnvName::Abc, &[("observable", "gradient")]), 37, AutoReset::Off, 22, 60),
            "10487db8a08c391fd532f5cf180716128001ce1411751e581c1cd40d751347b7",
        ),
        (
            "TURB synthetic, 10 agents",
            run(&turb(&flow, &[]), 10, AutoReset::On, 31, 90),
            "188fda626a29f3932e5f974e5cb92e26c4f53c7653be6a7d177e2c773b00e1d9",
        ),
        (
            "TURB synthetic, decision interval 0.02, gradient, 7 agents",
            run(&turb(&flow, &[("decision_interval", "0.02"), ("observable", "gradient")]), 7, AutoReset::On, 32, 45),
            "8751a7b08de2b8c689b46171047492a887048ad805cc8dab0aeb0e44d982208a",
        ),
        (
            "TURB synthetic, 1 agent",
            run(&turb(&flow, &[]), 1, AutoReset::On, 33, 45),
            "8ed595ea83223ee56f746cd0d002642aeeaa022292e28fa709efa1e02c9d20cc",
        ),
    ];
    let scores = |r: rlflow_core::EvalResult| {
        let mut d = Digest64::default();
        d.f64s(&r.scores);
        d.hex()
    };
    let tgv = analytic(EnvName::Tgv, &[]);
    let abc = analytic(EnvName::Abc, &[]);
    let turb_env = turb(&flow, &[]);
    let surf = |tau: f64, env: &Environment| Surfing::new(tau, env.config.observable, env.config.dim()).unwrap();
    let evals: Vec<(&str, String, &str)> = vec![
        (
            "eval surf TGV, 200 episodes",
            scores(evaluate(&tgv, &surf(2.0, &tgv), &EvalConfig { episodes: 200, seed: 4, batch: 64 })),
            "aa69aca7b93301f812057497b7282047fbafcc6b81529c0a31dd5d0b78ac2c4b",
        ),
        (
            "eval surf ABC, 50 episodes",
            scores(evaluate(&abc, &surf(0.72, &abc), &EvalConfig { episodes: 50, seed: 5, batch: 13 })),
            "73f6dd87f13bd8b2bb34fc30fca032063b41e8e32c6d5a80d578d5933b5b126e",
        ),
        (
            "eval surf TURB synthetic, 40 episodes",
            scores(evaluate(&turb_env, &surf(0.23, &turb_env), &EvalConfig { episodes: 40, seed: 6, batch: 64 })),
            "6d626e873927d617ec12a3e452e0bf61438ba36f91a27d9489b318a4c9c85c12",
        ),
        (
            "eval naive TURB synthetic, 20 episodes",
            scores(evaluate(&turb_env, &Naive, &EvalConfig { episodes: 20, seed: 7, batch: 8 })),
            "d5f8fb624cb8fc6816ae683dc8c5498177dd1010624dae1926abd5e00ffe714d",
        ),
    ];
    assert_eq!(turb_env.config.observable, Observable::Triple);
    let _ = std::fs::remove_dir_all(dir);
    let bad: Vec<String> = cases
        .iter()
        .chain(&evals)
        .filter(|(_, got, want)| got != want)
        .map(|(what, got, want)| format!("{what}: got {got}, recorded {want}"))
        .collect();
    assert!(bad.is_empty(), "trajectories changed:\n{}", bad.join("\n"));
}
