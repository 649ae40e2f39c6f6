//! Checking a results bundle before it is stored (`POST /api/v1/import`):
//! every experiment's spec must pass the checks a submission passes, every
//! job must name a (configuration, seed) of it once, its numbers must be
//! finite and within the budget, its model must load as a saved model of
//! the experiment's algorithm and environment, and its curve must be
//! strictly increasing within the budget. One bad value refuses the whole
//! request, naming it, and nothing is stored.

use rlflow_api::{ExperimentSpec, ImportRequest, BUNDLE_FORMAT};
use rlflow_core::model::Model;
use rlflow_core::spec::{MAX_EVAL_EPISODES, MAX_SEED};

use crate::http::ApiError;
use crate::queue::{CurvePoint, ImportedJob, JobResult};

/// The policies whose baselines Table 3 caches.
const BASELINE_POLICIES: [&str; 3] = ["naive", "surf", "surf-discrete"];

/// The experiments of `req`, checked, ready for `Queue::import`.
pub fn check(req: &ImportRequest) -> Result<Vec<(rlflow_api::Submission, Vec<ImportedJob>)>, ApiError> {
    if req.format != BUNDLE_FORMAT {
        return Err(ApiError::Invalid(format!(
            "bundle format {} is not one this server reads (expected {BUNDLE_FORMAT})",
            req.format
        )));
    }
    for (i, b) in req.baselines.iter().enumerate() {
        let ok = BASELINE_POLICIES.contains(&b.policy.as_str())
            && b.mean.is_finite()
            && b.ci95.is_finite()
            && b.ci95 >= 0.0
            && b.tau.is_none_or(f64::is_finite)
            && (1..=MAX_EVAL_EPISODES as u64).contains(&b.episodes)
            && b.seed <= MAX_SEED;
        if !ok {
            return Err(ApiError::Invalid(format!(
                "baseline {i} ({} {}) is not valid (expected policy naive, surf or surf-discrete, finite mean and ci95 ≥ 0, episodes in [1, {MAX_EVAL_EPISODES}], seed ≤ {MAX_SEED})",
                b.env, b.policy
            )));
        }
    }
    req.experiments
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let at = |what: String| ApiError::Invalid(format!("experiment {i}: {what}"));
            let spec: ExperimentSpec =
                serde_json::from_value(e.spec.clone()).map_err(|err| at(format!("spec does not read: {err}")))?;
            let sub = spec.check().map_err(|err| at(err.0))?;
            let mut seen = std::collections::HashSet::new();
            let jobs = e
                .jobs
                .iter()
                .map(|j| {
                    let at = |what: String| at(format!("job (config {}, seed {}): {what}", j.config, j.seed));
                    if j.config as usize >= sub.spec.n_configs() || j.seed >= sub.spec.seeds as u64 {
                        return Err(at(format!(
                            "not a job of this experiment ({} configurations × {} seeds)",
                            sub.spec.n_configs(),
                            sub.spec.seeds
                        )));
                    }
                    if !seen.insert((j.config, j.seed)) {
                        return Err(at("given twice".into()));
                    }
                    if !(1..=sub.budget).contains(&j.episodes) || j.best_episode > j.episodes {
                        return Err(at(format!(
                            "episodes {} and best_episode {} must satisfy 1 ≤ best_episode ≤ episodes ≤ {}",
                            j.episodes, j.best_episode, sub.budget
                        )));
                    }
                    let finite = |x: Option<f64>| x.is_none_or(|v| v.is_finite() && v >= 0.0);
                    if !j.eval_mean.is_finite()
                        || !finite(j.eval_ci95)
                        || !finite(j.cpu_s)
                        || j.best_curve_score.is_some_and(|s| !s.is_finite())
                    {
                        return Err(at(
                            "eval_mean, best_curve_score, eval_ci95 and cpu_s must be finite (the last two ≥ 0)".into(),
                        ));
                    }
                    if !(1..=MAX_EVAL_EPISODES as u64).contains(&j.eval_episodes) {
                        return Err(at(format!(
                            "eval_episodes {} is outside [1, {MAX_EVAL_EPISODES}]",
                            j.eval_episodes
                        )));
                    }
                    let model = Model::from_bytes(j.model.as_bytes())
                        .map_err(|err| at(format!("the model does not load: {err}")))?;
                    if model.algo != sub.spec.algo || model.env.name != sub.spec.env {
                        return Err(at(format!(
                            "the model is a {} {} agent, not {} {}",
                            model.algo, model.env.name, sub.spec.algo, sub.spec.env
                        )));
                    }
                    let mut last = 0;
                    for p in &j.curve {
                        if p.episode <= last && last > 0 || p.episode == 0 || p.episode > sub.budget {
                            return Err(at(format!(
                                "curve episode {} breaks 0 < episode ≤ {} strictly increasing",
                                p.episode, sub.budget
                            )));
                        }
                        if p.score.is_some_and(|s| !s.is_finite()) || p.eval.is_some_and(|s| !s.is_finite()) {
                            return Err(at(format!("curve point at episode {} is not finite", p.episode)));
                        }
                        last = p.episode;
                    }
                    Ok(ImportedJob {
                        config: j.config,
                        seed: j.seed,
                        result: JobResult {
                            episodes: j.episodes,
                            best_episode: j.best_episode,
                            best_curve_score: j.best_curve_score.unwrap_or(f64::NAN),
                            eval_mean: j.eval_mean,
                            eval_ci95: j.eval_ci95.unwrap_or(f64::NAN),
                            eval_episodes: j.eval_episodes,
                            model: j.model.clone().into_bytes(),
                            cpu_s: j.cpu_s,
                            host: j.host.clone(),
                        },
                        curve: j
                            .curve
                            .iter()
                            .map(|p| CurvePoint {
                                episode: p.episode,
                                score: p.score.unwrap_or(f64::NAN),
                                eval: p.eval,
                            })
                            .collect(),
                    })
                })
                .collect::<Result<Vec<_>, ApiError>>()?;
            Ok((sub, jobs))
        })
        .collect()
}
