//! A sweep's results (`GET /api/v1/experiments/{id}/sweep`): each
//! configuration's seeds summarised as Table 3 summarises a cell — the IQM
//! of the per-seed scores with its stratified-bootstrap interval, the best
//! seed — and the configurations ranked by that IQM.
//!
//! A seed's score is its best agent's deterministic evaluation, as stored
//! with its result; a seed without a result (queued, running, failed,
//! cancelled, stopped early) has none and does not count. Ranks break ties
//! by configuration index; configurations without any score come last, those
//! an early stop kept longer first, then by their last rung's score. So a
//! table is a function of the stored results and decisions alone.

use rlflow_api::{ConfigResult, ExperimentSpec, ExperimentView, JobState, SweepResults};
use rlflow_core::stats::{iqm, stratified_bootstrap_iqm};

use rlflow_core::stats::BOOTSTRAP_RESAMPLES;

/// An early-stopping decision as the queue stores it: `(rung, config,
/// episodes, score, kept)`.
pub type Decision = (u32, u32, u64, Option<f64>, bool);

/// The ranked table of experiment `e` (whose stored spec is `spec`, and
/// early-stopping decisions `decisions`).
pub fn results(e: &ExperimentView, spec: &ExperimentSpec, decisions: &[Decision]) -> SweepResults {
    let preset = spec.preset_config();
    let mut configs: Vec<ConfigResult> = (0..spec.n_configs())
        .map(|c| {
            let jobs: Vec<_> = e.jobs.iter().filter(|j| j.config as usize == c).collect();
            let scores: Vec<Option<f64>> =
                jobs.iter().map(|j| j.eval_mean.filter(|m| j.state == JobState::Succeeded && m.is_finite())).collect();
            let known: Vec<f64> = scores.iter().flatten().copied().collect();
            let best = jobs
                .iter()
                .zip(&scores)
                .filter_map(|(j, s)| s.map(|s| (j.seed, s)))
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
            let mine: Vec<&Decision> = decisions.iter().filter(|d| d.1 as usize == c).collect();
            ConfigResult {
                rank: 0,
                rung_scores: mine.iter().map(|d| d.3).collect(),
                stopped_at: mine.iter().find(|d| !d.4).map(|d| d.2),
                config: c as u32,
                overrides: spec.config_pairs(c),
                preset: preset == Some(c),
                iqm: (!known.is_empty()).then(|| iqm(&known)),
                // Seeded by the configuration, so that a table reads the same every time.
                iqm_ci95: stratified_bootstrap_iqm(std::slice::from_ref(&known), BOOTSTRAP_RESAMPLES, c as u64),
                best_seed: best.map(|b| b.0),
                best_score: best.map(|b| b.1),
                episodes_spent: jobs.iter().map(|j| j.episodes_done).sum(),
                jobs_finished: jobs.iter().filter(|j| j.state.is_finished()).count() as u32,
                jobs: jobs.len() as u32,
                scores,
            }
        })
        .collect();
    let last_rung = |c: &ConfigResult| c.rung_scores.last().copied().flatten().unwrap_or(f64::NEG_INFINITY);
    configs.sort_by(|a, b| match (a.iqm, b.iqm) {
        (Some(x), Some(y)) => y.total_cmp(&x).then(a.config.cmp(&b.config)),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => b
            .rung_scores
            .len()
            .cmp(&a.rung_scores.len())
            .then(last_rung(b).total_cmp(&last_rung(a)))
            .then(a.config.cmp(&b.config)),
    });
    for (i, c) in configs.iter_mut().enumerate() {
        c.rank = i as u32 + 1;
    }
    SweepResults {
        experiment_id: e.experiment_id,
        algo: e.algo,
        env: e.env,
        seeds: e.seeds,
        episodes: e.episodes,
        best: e.best,
        state: e.state,
        preset_rank: configs.iter().find(|c| c.preset).map(|c| c.rank),
        episodes_spent: configs.iter().map(|c| c.episodes_spent).sum(),
        configs,
        bootstrap_resamples: BOOTSTRAP_RESAMPLES,
        early_stop: spec.sweep.as_ref().and_then(|s| s.early_stop.clone()),
    }
}
