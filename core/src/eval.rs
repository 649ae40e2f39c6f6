//! The evaluator: a policy's score `Z/(vT)` over many episodes, with its 95%
//! CI; and how far another policy's directions are from it on the states it
//! visits ([`mean_angle`]).
//!
//! Episodes run in batches on every core (rayon). Episode `k` starts from
//! its own random stream `(seed, k)` and agents never interact, so every
//! episode's score, and the in-order sum over them, is the same whatever the
//! number of threads or the batch size.

use rayon::prelude::*;

use crate::env::Environment;
use crate::policy::Policy;
use crate::rng;
use crate::stats::{mean_ci, MeanCi};
use crate::vecenv::{AutoReset, StepOutput, VecEnvironment};

/// How to evaluate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalConfig {
    /// Number of episodes. Default 4000, as in docs/science.md §3's reference scores.
    pub episodes: usize,
    pub seed: u64,
    /// Episodes simulated together in one batch. Default 64.
    pub batch: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { episodes: 4000, seed: 0, batch: 64 }
    }
}

/// A policy's score.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalResult {
    pub mean: f64,
    pub ci95: f64,
    pub episodes: usize,
    /// The score of every episode, in episode order.
    pub scores: Vec<f64>,
}

/// Score `policy` in `env` over `cfg.episodes` episodes.
pub fn evaluate(env: &Environment, policy: &dyn Policy, cfg: &EvalConfig) -> EvalResult {
    evaluate_until(env, policy, cfg, &|| false).expect("an evaluation that is never stopped finishes")
}

/// Batches of episodes run between two looks at the stop flag, per thread:
/// a look every two batches' time (TURB: about 0.3 s of CPU), so a cancel
/// or a shutdown is honoured within a second even in an evaluation of 10⁶
/// episodes.
const BATCHES_PER_LOOK: usize = 2;

/// [`evaluate`], asking `stop` (on the calling thread) between rounds of
/// batches; `None` when it said stop. The batches, and so the scores, are
/// the same as [`evaluate`]'s whatever the number of threads.
pub fn evaluate_until(
    env: &Environment,
    policy: &dyn Policy,
    cfg: &EvalConfig,
    stop: &dyn Fn() -> bool,
) -> Option<EvalResult> {
    assert!(cfg.episodes > 0 && cfg.batch > 0, "evaluate needs episodes > 0 and batch > 0");
    let starts: Vec<usize> = (0..cfg.episodes).step_by(cfg.batch).collect();
    let round = rayon::current_num_threads().max(1) * BATCHES_PER_LOOK;
    let mut scores: Vec<f64> = Vec::with_capacity(cfg.episodes);
    for chunk in starts.chunks(round) {
        if stop() {
            return None;
        }
        let part: Vec<f64> = chunk
            .par_iter()
            .flat_map_iter(|&first| {
                let n = cfg.batch.min(cfg.episodes - first);
                run_batch(env, policy, cfg.seed, first, n, |_, _| {})
            })
            .collect();
        scores.extend(part);
    }
    let MeanCi { mean, ci95, .. } = mean_ci(&scores);
    Some(EvalResult { mean, ci95, episodes: cfg.episodes, scores })
}

/// The angle (degrees) between `other`'s direction and `policy`'s, averaged
/// over every decision of the episodes that [`evaluate`] runs `policy` on
/// (the states it visits): `scores` holds each episode's mean angle, and
/// `mean ± ci95` is over episodes.
pub fn mean_angle(env: &Environment, policy: &dyn Policy, other: &dyn Policy, cfg: &EvalConfig) -> EvalResult {
    assert!(cfg.episodes > 0 && cfg.batch > 0, "mean_angle needs episodes > 0 and batch > 0");
    let starts: Vec<usize> = (0..cfg.episodes).step_by(cfg.batch).collect();
    let ad = env.config.dim();
    let per_decision = 1.0 / env.config.decisions as f64;
    let angles: Vec<f64> = starts
        .par_iter()
        .flat_map_iter(|&first| {
            let n = cfg.batch.min(cfg.episodes - first);
            let (mut sums, mut theirs) = (vec![0.0; n], vec![0.0; n * ad]);
            run_batch(env, policy, cfg.seed, first, n, |obs, act| {
                other.act_batch(obs, obs.len() / n, &mut theirs, ad);
                for ((s, a), b) in sums.iter_mut().zip(act.chunks_exact(ad)).zip(theirs.chunks_exact(ad)) {
                    *s += angle_deg(a, b) * per_decision;
                }
            });
            sums
        })
        .collect();
    let MeanCi { mean, ci95, .. } = mean_ci(&angles);
    EvalResult { mean, ci95, episodes: cfg.episodes, scores: angles }
}

/// The angle between two non-zero vectors, in degrees.
fn angle_deg(a: &[f64], b: &[f64]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let (na, nb) = (crate::dist::norm(a), crate::dist::norm(b));
    (dot / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Start agent `slot` of `venv` on episode `episode` of the evaluator's
/// `seed`: the start position (and start time) that [`evaluate`] gives that
/// episode. Anything that wants to replay an evaluator episode (the Python
/// package's `reset(seed=…)`) starts it here, so the rule lives in one place.
pub fn start_episode(venv: &mut dyn VecEnvironment, slot: usize, seed: u64, episode: u64) {
    let mut r = rng::stream(seed, rng::purpose::EVAL_EPISODE + episode);
    venv.reset_slot(slot, &mut r);
}

/// Episodes `first .. first + n`, simulated together; `each` sees every
/// decision's observations and directions (row-major, one row per episode).
fn run_batch(
    env: &Environment,
    policy: &dyn Policy,
    seed: u64,
    first: usize,
    n: usize,
    mut each: impl FnMut(&[f64], &[f64]),
) -> Vec<f64> {
    let mut venv = env.vec_env(n, AutoReset::Off, seed);
    for i in 0..n {
        start_episode(venv.as_mut(), i, seed, (first + i) as u64);
    }
    let (od, ad) = (venv.obs_dim(), venv.act_dim());
    let mut obs = vec![0.0; n * od];
    let mut act = vec![0.0; n * ad];
    let mut out = StepOutput::default();
    for _ in 0..env.config.decisions {
        venv.observe(&mut obs);
        policy.act_batch(&obs, od, &mut act, ad);
        each(&obs, &act);
        venv.step(&act, &mut out);
    }
    debug_assert!(out.dones.iter().all(|&d| d));
    out.scores
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, EnvName};
    use crate::policy::{Naive, Surfing};

    fn tgv() -> Environment {
        Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap()
    }

    #[test]
    fn a_stopped_evaluation_ends_between_batches_and_an_unstopped_one_is_evaluate() {
        let env = tgv();
        let cfg = EvalConfig { episodes: 300, seed: 5, batch: 16 };
        let full = evaluate(&env, &Naive, &cfg);
        let asked = std::cell::Cell::new(0);
        let never = evaluate_until(&env, &Naive, &cfg, &|| {
            asked.set(asked.get() + 1);
            false
        })
        .unwrap();
        assert_eq!(never, full);
        assert!(asked.get() >= 2, "asked {} times", asked.get());
        // Whatever the number of threads (the round of batches between looks
        // follows it), the same batches and the same scores.
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            assert_eq!(pool.install(|| evaluate_until(&env, &Naive, &cfg, &|| false)).unwrap(), full);
        }
        // Told to stop after its first look: no result.
        let looks = std::cell::Cell::new(0);
        let stopped = evaluate_until(&env, &Naive, &cfg, &|| {
            looks.set(looks.get() + 1);
            looks.get() > 1
        });
        assert!(stopped.is_none());
        assert_eq!(looks.get(), 2);
    }

    #[test]
    fn same_result_for_one_and_two_threads_and_any_batch() {
        let env = tgv();
        let p = Surfing::new(2.0, env.config.observable, 2).unwrap();
        let cfg = EvalConfig { episodes: 300, seed: 7, batch: 64 };
        let run = |threads: usize, batch: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| evaluate(&env, &p, &EvalConfig { batch, ..cfg }))
        };
        let one = run(1, 64);
        assert_eq!(one, run(2, 64));
        assert_eq!(one, run(2, 17));
    }

    #[test]
    fn one_started_episode_replays_the_evaluators() {
        // Episode 70 of seed 5 falls in the second batch of 64; started alone
        // in a batch of one, it must score exactly what the evaluator gave it.
        let env = tgv();
        let p = Surfing::new(2.0, env.config.observable, 2).unwrap();
        let r = evaluate(&env, &p, &EvalConfig { episodes: 80, seed: 5, batch: 64 });
        let mut venv = env.vec_env(1, AutoReset::Off, 999);
        start_episode(venv.as_mut(), 0, 5, 70);
        let (mut obs, mut act, mut out) = (vec![0.0; 2], vec![0.0; 2], StepOutput::default());
        for _ in 0..env.config.decisions {
            venv.observe(&mut obs);
            p.act(&obs, &mut act);
            venv.step(&act, &mut out);
        }
        assert_eq!(out.scores[0], r.scores[70]);
    }

    #[test]
    fn the_angle_to_oneself_is_zero_and_naive_to_surfing_is_measured() {
        let env = tgv();
        let surf = Surfing::new(2.0, env.config.observable, 2).unwrap();
        let cfg = EvalConfig { episodes: 40, seed: 3, batch: 16 };
        let same = mean_angle(&env, &surf, &surf, &cfg);
        assert!(same.mean.abs() < 1e-6 && same.scores.len() == 40, "{same:?}");
        // Against naive: the mean of the angle of each surfing direction to ẑ,
        // on the states surfing visits, recomputed here decision by decision.
        let r = mean_angle(&env, &surf, &Naive, &EvalConfig { episodes: 1, ..cfg });
        let mut venv = env.vec_env(1, AutoReset::Off, 0);
        start_episode(venv.as_mut(), 0, 3, 0);
        let (mut obs, mut act, mut out, mut sum) = (vec![0.0; 2], vec![0.0; 2], StepOutput::default(), 0.0);
        for _ in 0..env.config.decisions {
            venv.observe(&mut obs);
            surf.act(&obs, &mut act);
            sum += act[1].clamp(-1.0, 1.0).acos().to_degrees();
            venv.step(&act, &mut out);
        }
        let want = sum / env.config.decisions as f64;
        assert!((r.scores[0] - want).abs() < 1e-9 && want > 1.0, "{} vs {want}", r.scores[0]);
        assert!((angle_deg(&[1.0, 0.0], &[0.0, -2.0]) - 90.0).abs() < 1e-12);
    }

    #[test]
    fn naive_scores_about_one_in_tgv() {
        let env = tgv();
        let r = evaluate(&env, &Naive, &EvalConfig { episodes: 1000, seed: 1, batch: 64 });
        assert!((r.mean - 1.0).abs() < 2.0 * r.ci95 + 0.02, "naive {} ± {}", r.mean, r.ci95);
    }
}
