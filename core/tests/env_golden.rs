//! Golden trajectories: the exact bits of every observation, reward, score and
//! final position of seeded `VecEnv` runs in TGV, ABC and a synthetic TURB
//! record, and of a few evaluations, as sha256 digests.
//!
//! The digests were recorded with the stepping code as it stood before the
//! structure-of-arrays and AVX-512 kernels (one RK4 stage at a time over an
//! array of agents, AVX2 batches of the same arithmetic as the pointwise
//! formulas). Every faster path must reproduce them exactly: a speed-up may
//! change how the arithmetic is scheduled, never which IEEE operations are
//! done in which order. One deliberate exception, re-recorded: TGV's sines
//! and cosines became fused multiply-adds (`fastmath::sin_cos_fused`, 2026-12-15),
//! which changes TGV's last bits (not its physics: the flow tests and the
//! learners' scores were measured again, BENCHMARKS.md "Same learning"), so
//! the four TGV digests are those of the fused arithmetic, and every
//! instruction-set path must still give them. Agent
//! counts are chosen off the SIMD widths (1, 7, 10, 13, 37, 100) so that the
//! partial vectors at the end of a batch are covered, and each run goes past an
//! episode end so that terminal observations and automatic resets are too.

use std::path::PathBuf;

use rand::Rng as _;
use rlflow_core::env::{EnvConfig, EnvName, Environment, Observable, StartTimes};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::fastmath::{limit_simd, SimdLevel};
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
/// zero: "do not swim") and digest everything the batch reports.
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
fn synthetic_turb(tag: &str) -> (TurbFlow, PathBuf) {
    let dir = std::env::temp_dir().join(format!("rlflow-golden-{tag}-{}", std::process::id()));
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
fn trajectories_in_lockstep_are_the_recorded_ones() {
    // All the cases at once as lockstep runs: those of one flow and
    // integration share kernel calls (TGV's two presets, ABC's two, TURB's
    // 10 and 1 agents), while ending at different decisions.
    let (flow, dir) = synthetic_turb("lockstep");
    let (jobs, wants): (Vec<_>, Vec<_>) =
        trajectory_cases(&flow).into_iter().map(|(w, run, want)| (run, (w, want))).unzip();
    let (got, stats) = rlflow_core::lockstep::run_with_stats(jobs);
    let _ = std::fs::remove_dir_all(dir);
    for (got, (what, want)) in got.iter().zip(&wants) {
        assert_eq!(got, want, "{what} in lockstep");
    }
    assert!(stats.kernel_calls < stats.advances, "{stats:?}");
}

#[test]
fn trajectories_are_bit_identical_to_the_reference_stepping() {
    // Every instruction-set path this machine has, widest first.
    for level in [SimdLevel::Avx512, SimdLevel::Avx2, SimdLevel::Baseline] {
        limit_simd(level);
        check_digests(&format!("{level:?}"));
    }
    limit_simd(SimdLevel::Avx512);
}

/// The recorded trajectories: what each runs, and its digest.
type Case<'a> = (&'static str, Box<dyn FnOnce() -> String + 'a>, &'static str);

fn trajectory_cases(flow: &TurbFlow) -> Vec<Case<'_>> {
    vec![
        (
            "TGV preset, 100 agents",
            Box::new(move || run(&analytic(EnvName::Tgv, &[]), 100, AutoReset::On, 11, 45)),
            "7e03eee20560c8c29e308037c2eb2c33d7b98a4d40d6fdecdb372ec00f24288e",
        ),
        (
            "TGV, decision interval 0.1, 13 agents",
            Box::new(move || run(&analytic(EnvName::Tgv, &[("decision_interval", "0.1")]), 13, AutoReset::On, 12, 410)),
            "9e51850307519d368b7f99f652f79fafa26a74dc213e6727e49541f2dd84f6cb",
        ),
        (
            "TGV, 1 agent, no reset",
            Box::new(move || run(&analytic(EnvName::Tgv, &[]), 1, AutoReset::Off, 13, 40)),
            "70c3da935269d150b7b83ece0a9a210b0f129c17412789d9bcabaf78d3f8abe0",
        ),
        (
            "ABC preset, 10 agents",
            Box::new(move || run(&analytic(EnvName::Abc, &[]), 10, AutoReset::On, 21, 205)),
            "35f7facc33768a22a67f11e244036c55dd47de6e8b07150bf2f7cdcbd50e63d6",
        ),
        (
            "ABC, gradient observable, 37 agents, no reset",
            Box::new(move || run(&analytic(EnvName::Abc, &[("observable", "gradient")]), 37, AutoReset::Off, 22, 60)),
            "2540d6f5c843e60d77cd8419fa2b3aacad01df161825971363f4a7a4a74dcf72",
        ),
        (
            "TURB synthetic, 10 agents",
            Box::new(move || run(&turb(flow, &[]), 10, AutoReset::On, 31, 90)),
            "6bc81a025a6ea1b42720ffb62ecc42ed994784da5e7bd2a4230e5c85ba44808b",
        ),
        (
            "TURB synthetic, decision interval 0.02, gradient, 7 agents",
            Box::new(move || {
                run(&turb(flow, &[("decision_interval", "0.02"), ("observable", "gradient")]), 7, AutoReset::On, 32, 45)
            }),
            "b3cff0dd52f653f83af61f741fcc76234fd4965a5ddbd3ffc135824b3f42ed2a",
        ),
        (
            "TURB synthetic, 1 agent",
            Box::new(move || run(&turb(flow, &[]), 1, AutoReset::On, 33, 45)),
            "3a0f20d650f463ffb6c4383e95ed99a040eff3274cc084f37cb6d1a8b7775caf",
        ),
    ]
}

fn check_digests(path: &str) {
    let (flow, dir) = synthetic_turb(path);
    let cases: Vec<(&str, String, &str)> =
        trajectory_cases(&flow).into_iter().map(|(what, run, want)| (what, run(), want)).collect();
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
            "1b7077b23263479e6d558a9a455bcd9c95708a830c3dba7c23f5aa60f7cef237",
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
    assert!(bad.is_empty(), "trajectories changed on the {path} path:\n{}", bad.join("\n"));
}
