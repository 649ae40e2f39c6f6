//! The queue's SQL on a fresh, migrated SQLite file.

use std::time::Duration;

use super::*;
use rlflow_api::SubmitRequest;

async fn queue(max_attempts: u32) -> (tempfile::TempDir, Queue) {
    let dir = tempfile::tempdir().unwrap();
    let db = Db::open(&dir.path().join("q.sqlite")).await.unwrap();
    (dir, Queue::new(db, Duration::from_secs(60), max_attempts))
}

fn experiment(seeds: u32) -> Submission {
    let r = SubmitRequest {
        episodes: Some(1000),
        overrides: Some(rlflow_api::Overrides::List(vec!["v=0.3".into()])),
        curve_every: Some(100),
        checkpoint_every: Some(500),
        eval_episodes: Some(10),
        ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, seeds)
    };
    r.validate(&TrainOptions::default()).unwrap()
}

fn points(episodes: impl IntoIterator<Item = u64>) -> Vec<CurvePoint> {
    episodes.into_iter().map(|e| CurvePoint { episode: e, score: e as f64 / 1000.0, eval: None }).collect()
}

/// Pretend the clock moved past every lease.
async fn expire_all(q: &Queue) -> u64 {
    q.requeue_expired(now_ms() + 3_600_000).await.unwrap()
}

#[tokio::test]
async fn an_experiment_expands_into_one_queued_job_per_seed() {
    let (_d, q) = queue(3).await;
    let (id, jobs) = q.submit(&experiment(3)).await.unwrap();
    assert_eq!(jobs.len(), 3);
    let e = q.experiment(id).await.unwrap();
    assert_eq!((e.algo.as_str(), e.env.as_str(), e.state, e.episodes), ("ppo", "TGV", ExperimentState::Running, 1000));
    assert_eq!(e.overrides, vec![("v".to_string(), "0.3".to_string())]);
    let seeds: Vec<u64> = e.jobs.iter().map(|j| j.seed).collect();
    assert_eq!(seeds, [0, 1, 2]);
    assert!(e.jobs.iter().all(|j| j.state == JobState::Queued && j.attempts == 0 && j.episodes_total == 1000));
    assert_eq!(q.experiments().await.unwrap().len(), 1);
}

#[tokio::test]
async fn a_lease_of_one_experiment_takes_only_its_jobs() {
    let (_d, q) = queue(3).await;
    let (first, a) = q.submit(&experiment(1)).await.unwrap();
    let (second, b) = q.submit(&experiment(2)).await.unwrap();
    // The second experiment's jobs, though the first's is older.
    let x = q.lease_from("w", Some(second)).await.unwrap().unwrap();
    let y = q.lease_from("w", Some(second)).await.unwrap().unwrap();
    assert_eq!((x.lease.job_id, y.lease.job_id, x.experiment_id), (b[0], b[1], second));
    assert!(q.lease_from("w", Some(second)).await.unwrap().is_none(), "the second has no job left");
    assert!(q.lease_from("w", Some(first + second + 1)).await.unwrap().is_none(), "no such experiment");
    assert_eq!(q.lease_from("w", None).await.unwrap().unwrap().lease.job_id, a[0]);
}

#[tokio::test]
async fn leases_take_the_oldest_job_once_and_bump_attempt_and_token() {
    let (_d, q) = queue(3).await;
    let (_, jobs) = q.submit(&experiment(2)).await.unwrap();
    let a = q.lease("w1").await.unwrap().unwrap();
    let b = q.lease("w2").await.unwrap().unwrap();
    assert_eq!((a.lease.job_id, b.lease.job_id), (jobs[0], jobs[1]));
    assert_eq!((a.attempt, a.lease.lease_token, a.spec.seed, a.checkpoint.clone()), (1, 1, 0, None));
    assert_eq!(b.spec.seed, 1);
    assert_eq!(a.spec.overrides.pairs(), vec![("v".to_string(), "0.3".to_string())]);
    assert_eq!(a.options.checkpoint_every, 500);
    assert!(q.lease("w3").await.unwrap().is_none(), "nothing left to lease");
    assert_eq!(q.job(jobs[0]).await.unwrap().state, JobState::Running);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_leases_each_get_their_own_job() {
    let (_d, q) = queue(3).await;
    let (_, jobs) = q.submit(&experiment(40)).await.unwrap();
    // 48 callers at once for 40 jobs, on two threads.
    let calls: Vec<_> = (0..48)
        .map(|i| {
            let q = q.clone();
            tokio::spawn(async move { (format!("w{i}"), q.lease(&format!("w{i}")).await.unwrap()) })
        })
        .collect();
    let mut got = Vec::new();
    for c in calls {
        let (worker, job) = c.await.unwrap();
        if let Some(job) = job {
            assert_eq!((job.attempt, job.lease.lease_token), (1, 1));
            let view = q.job(job.lease.job_id).await.unwrap();
            assert_eq!(view.worker.as_deref(), Some(worker.as_str()), "a job is held by the worker it went to");
            assert_eq!(job.spec.seed, jobs.iter().position(|&j| j == job.lease.job_id).unwrap() as u64);
            got.push(job.lease.job_id);
        }
    }
    got.sort();
    assert_eq!(got, jobs, "every job leased exactly once, 8 callers left without one");
    assert!(q.lease("late").await.unwrap().is_none());
}

#[tokio::test]
async fn an_expired_lease_requeues_counts_the_attempt_and_fences_the_old_holder() {
    let (_d, q) = queue(3).await;
    q.submit(&experiment(1)).await.unwrap();
    let first = q.lease("w1").await.unwrap().unwrap();
    q.record_points(first.lease, &points([100, 200])).await.unwrap();
    q.record_checkpoint(first.lease, 200, b"state@200").await.unwrap();
    assert_eq!(expire_all(&q).await, 1);
    assert_eq!(q.job(first.lease.job_id).await.unwrap().state, JobState::Queued);

    let second = q.lease("w2").await.unwrap().unwrap();
    assert_eq!((second.attempt, second.lease.lease_token), (2, 2));
    assert_eq!(second.checkpoint, Some((200, b"state@200".to_vec())), "the new holder resumes");

    // Every write of the old holder is refused.
    let lost = |r: Result<_>| matches!(r, Err(Error::LeaseLost { .. }));
    assert!(lost(q.record_points(first.lease, &points([300])).await.map(|_| ())));
    assert!(lost(q.record_checkpoint(first.lease, 300, b"stale").await));
    assert!(lost(q.heartbeat(first.lease, 300).await.map(|_| ())));
    assert!(lost(q.succeed(first.lease, &result()).await));
    assert!(lost(q.fail(first.lease, "x", true).await));
    assert!(lost(q.give_back(first.lease).await));
    assert_eq!(q.checkpoint(first.lease.job_id).await.unwrap().unwrap().1, b"state@200");
    let curve = &q.curves(second.experiment_id).await.unwrap()[0];
    assert_eq!(curve.points.iter().map(|p| p.episode).collect::<Vec<_>>(), [100, 200]);

    // The new holder writes fine and finishes.
    assert_eq!(q.heartbeat(second.lease, 300).await.unwrap(), Heartbeat::Alive);
    q.succeed(second.lease, &result()).await.unwrap();
    let j = q.job(second.lease.job_id).await.unwrap();
    assert_eq!((j.state, j.attempts, j.eval_mean), (JobState::Succeeded, 2, Some(1.5)));
}

#[tokio::test]
async fn a_job_fails_when_its_last_attempt_expires() {
    let (_d, q) = queue(2).await;
    q.submit(&experiment(1)).await.unwrap();
    for _ in 0..2 {
        q.lease("w").await.unwrap().unwrap();
        expire_all(&q).await;
    }
    let e = &q.experiments().await.unwrap()[0];
    let j = &e.jobs[0];
    assert_eq!((j.state, j.attempts), (JobState::Failed, 2));
    assert!(j.error.as_deref().unwrap().contains("lease expired"), "{:?}", j.error);
    assert_eq!(e.state, ExperimentState::Done);
    assert!(q.lease("w").await.unwrap().is_none());
}

#[tokio::test]
async fn curve_points_are_idempotent_per_episode() {
    let (_d, q) = queue(3).await;
    let (id, _) = q.submit(&experiment(1)).await.unwrap();
    let l = q.lease("w").await.unwrap().unwrap().lease;
    assert_eq!(q.record_points(l, &points([100, 200, 300])).await.unwrap(), 3);
    // A resend after a lost acknowledgement, overlapping new points.
    assert_eq!(q.record_points(l, &points([200, 300, 400])).await.unwrap(), 1);
    let c = &q.curves(id).await.unwrap()[0];
    assert_eq!(c.points.iter().map(|p| p.episode).collect::<Vec<_>>(), [100, 200, 300, 400]);
    assert_eq!(q.job(l.job_id).await.unwrap().episodes_done, 400);
}

#[tokio::test]
async fn a_later_checkpoint_replaces_an_earlier_one_but_not_the_reverse() {
    let (_d, q) = queue(3).await;
    q.submit(&experiment(1)).await.unwrap();
    let l = q.lease("w").await.unwrap().unwrap().lease;
    q.record_checkpoint(l, 500, b"five").await.unwrap();
    q.record_checkpoint(l, 300, b"three").await.unwrap();
    assert_eq!(q.checkpoint(l.job_id).await.unwrap(), Some((500, b"five".to_vec())));
    q.record_checkpoint(l, 800, b"eight").await.unwrap();
    assert_eq!(q.checkpoint(l.job_id).await.unwrap(), Some((800, b"eight".to_vec())));
}

#[tokio::test]
async fn cancellation_reaches_the_holder_and_stops_its_writes() {
    let (_d, q) = queue(3).await;
    let (id, _) = q.submit(&experiment(2)).await.unwrap();
    let l = q.lease("w").await.unwrap().unwrap().lease;
    assert_eq!(q.cancel_experiment(id).await.unwrap(), 2);
    assert_eq!(q.heartbeat(l, 100).await.unwrap(), Heartbeat::Cancelled);
    assert!(matches!(q.record_points(l, &points([100])).await, Err(Error::Cancelled(_))));
    assert!(matches!(q.succeed(l, &result()).await, Err(Error::Cancelled(_))));
    let e = q.experiment(id).await.unwrap();
    assert!(e.jobs.iter().all(|j| j.state == JobState::Cancelled));
    assert!(q.lease("w").await.unwrap().is_none());
    assert!(matches!(q.cancel_experiment(999).await, Err(Error::NotFound(_))));
}

#[tokio::test]
async fn giving_back_does_not_count_an_attempt_and_failures_retry_only_when_retryable() {
    let (_d, q) = queue(3).await;
    let (_, jobs) = q.submit(&experiment(2)).await.unwrap();
    let l = q.lease("w").await.unwrap().unwrap().lease;
    q.give_back(l).await.unwrap();
    let j = q.job(jobs[0]).await.unwrap();
    assert_eq!((j.state, j.attempts), (JobState::Queued, 0));

    let l = q.lease("w").await.unwrap().unwrap().lease;
    q.fail(l, "worker crashed", true).await.unwrap();
    assert_eq!(q.job(jobs[0]).await.unwrap().state, JobState::Queued);
    let l = q.lease("w").await.unwrap().unwrap().lease;
    assert_eq!(l.job_id, jobs[0]);
    q.fail(l, "bad spec: unknown key", false).await.unwrap();
    let j = q.job(jobs[0]).await.unwrap();
    assert_eq!((j.state, j.error.as_deref()), (JobState::Failed, Some("bad spec: unknown key")));
}

#[tokio::test]
async fn results_models_and_table_scores_come_from_the_latest_experiment() {
    let (_d, q) = queue(3).await;
    let (old, _) = q.submit(&experiment(1)).await.unwrap();
    let l = q.lease("w").await.unwrap().unwrap().lease;
    q.succeed(l, &JobResult { eval_mean: 1.1, ..result() }).await.unwrap();
    let (new, _) = q.submit(&experiment(2)).await.unwrap();
    for m in [1.4, 1.6] {
        let l = q.lease("w").await.unwrap().unwrap().lease;
        q.succeed(l, &JobResult { eval_mean: m, eval_ci95: f64::NAN, ..result() }).await.unwrap();
        assert_eq!(q.model(l.job_id).await.unwrap(), b"model");
    }
    let scores = q.latest_scores(EnvName::Tgv, Algo::Ppo, Variant::Paper).await.unwrap();
    assert!(scores.iter().all(|s| s.experiment_id == new && s.experiment_id != old));
    assert_eq!(scores.iter().map(|s| s.eval_mean).collect::<Vec<_>>(), [1.4, 1.6]);
    assert_eq!(scores[0].eval_ci95, None, "a NaN CI is stored and read back as no CI");
    assert!(q.latest_scores(EnvName::Abc, Algo::Ppo, Variant::Paper).await.unwrap().is_empty());
    assert!(matches!(q.model(12345).await, Err(Error::NotFound(_))));
}

#[tokio::test]
async fn baselines_are_cached_by_env_policy_budget_and_seed() {
    let (_d, q) = queue(3).await;
    assert_eq!(q.baseline(EnvName::Tgv, "surf", 100, 0).await.unwrap(), None);
    let b = BaselineScore { mean: 1.48, ci95: 0.01, tau: Some(2.0) };
    q.store_baseline(EnvName::Tgv, "surf", 100, 0, &b).await.unwrap();
    assert_eq!(q.baseline(EnvName::Tgv, "surf", 100, 0).await.unwrap(), Some(b));
    assert_eq!(q.baseline(EnvName::Tgv, "surf", 200, 0).await.unwrap(), None);
}

#[tokio::test]
async fn the_database_survives_a_reopen() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("q.sqlite");
    let id = {
        let q = Queue::new(Db::open(&path).await.unwrap(), Duration::from_secs(60), 3);
        let (id, _) = q.submit(&experiment(1)).await.unwrap();
        let l = q.lease("w").await.unwrap().unwrap().lease;
        q.record_points(l, &points([100])).await.unwrap();
        id
    };
    let q = Queue::new(Db::open(&path).await.unwrap(), Duration::from_secs(60), 3);
    let e = q.experiment(id).await.unwrap();
    assert_eq!((e.jobs[0].state, e.jobs[0].episodes_done), (JobState::Running, 100));
    let mode: String = sqlx::query_scalar("PRAGMA journal_mode").fetch_one(&q.db.read).await.unwrap();
    let fks: i64 = sqlx::query_scalar("PRAGMA foreign_keys").fetch_one(&q.db.read).await.unwrap();
    assert_eq!((mode.as_str(), fks), ("wal", 1));
}

fn result() -> JobResult {
    JobResult {
        episodes: 1000,
        best_episode: 900,
        best_curve_score: 1.4,
        eval_mean: 1.5,
        eval_ci95: 0.02,
        eval_episodes: 10,
        model: b"model".to_vec(),
        cpu_s: None,
        host: None,
    }
}

#[tokio::test]
async fn every_visible_write_announces_a_change_and_refused_or_empty_ones_do_not() {
    let (_d, q) = queue(3).await;
    let mut rx = q.subscribe();
    assert_eq!(*rx.borrow_and_update(), Change { seq: 0, kind: ChangeKind::Start });
    // The latest change, if there was one since the last look.
    let mut next = move || rx.has_changed().unwrap().then(|| *rx.borrow_and_update());
    let (id, _) = q.submit(&experiment(2)).await.unwrap();
    assert_eq!(next(), Some(Change { seq: 1, kind: ChangeKind::Submitted }));
    let a = q.lease("w1").await.unwrap().unwrap();
    assert_eq!(next().map(|c| c.kind), Some(ChangeKind::Job));
    q.record_points(a.lease, &points([100, 200])).await.unwrap();
    assert_eq!(next().map(|c| c.kind), Some(ChangeKind::Curve));
    q.record_points(a.lease, &points([100, 200])).await.unwrap();
    assert_eq!(next(), None, "points already stored change nothing");
    q.heartbeat(a.lease, 250).await.unwrap();
    assert_eq!(next().map(|c| c.kind), Some(ChangeKind::Progress));
    q.succeed(a.lease, &result()).await.unwrap();
    assert_eq!(next().map(|c| c.kind), Some(ChangeKind::Result));
    assert!(q.record_points(a.lease, &points([300])).await.is_err());
    assert_eq!(next(), None, "a refused write changes nothing");
    assert_eq!(q.cancel_experiment(id).await.unwrap(), 1);
    assert_eq!(next(), Some(Change { seq: 6, kind: ChangeKind::Cancelled }));
    assert_eq!(q.cancel_experiment(id).await.unwrap(), 0);
    assert_eq!(next(), None, "nothing left to cancel");
    let score = BaselineScore { mean: 1.0, ci95: 0.1, tau: None };
    q.store_baseline(EnvName::Tgv, "naive", 10, 0, &score).await.unwrap();
    assert_eq!(next(), Some(Change { seq: 7, kind: ChangeKind::Baseline }));
    // Several writes between two looks: one change, the latest.
    q.submit(&experiment(1)).await.unwrap();
    q.lease("w2").await.unwrap().unwrap();
    assert_eq!(next(), Some(Change { seq: 9, kind: ChangeKind::Job }));
}

#[tokio::test]
async fn variants_and_rules_are_stored_and_tables_never_mix_variants() {
    let (_d, q) = queue(3).await;
    let authors = SubmitRequest {
        variant: Some(Variant::Authors),
        episodes: Some(100),
        ..SubmitRequest::new(Algo::Ql, EnvName::Tgv, 1)
    }
    .validate(&TrainOptions::default())
    .unwrap();
    let (id, _) = q.submit(&authors).await.unwrap();
    let e = q.experiment(id).await.unwrap();
    assert_eq!((e.variant, e.best), (Variant::Authors, BestRule::CurvePeak));
    let leased = q.lease("w").await.unwrap().unwrap();
    assert_eq!((leased.spec.variant, leased.spec.algo, leased.spec.seed), (Variant::Authors, Algo::Ql, 0));
    q.succeed(leased.lease, &result()).await.unwrap();
    assert!(q.latest_scores(EnvName::Tgv, Algo::Ql, Variant::Paper).await.unwrap().is_empty(), "no paper run");
    let runs = q.latest_scores(EnvName::Tgv, Algo::Ql, Variant::Authors).await.unwrap();
    assert_eq!((runs.len(), runs[0].best, runs[0].episodes), (1, BestRule::CurvePeak, 100));
}

#[tokio::test]
async fn a_job_is_leased_with_the_resolution_stored_at_submission() {
    let (_d, q) = queue(3).await;
    let sub = experiment(2);
    let (id, _) = q.submit(&sub).await.unwrap();
    let first = q.lease("w").await.unwrap().unwrap();
    assert_eq!(first.resolution, sub.spec.resolved[0]);
    assert_eq!(first.spec.with_resolution(first.resolution.clone()).unwrap(), first.spec.resolve().unwrap());
    // The stored row is what runs, not the presets of the code that leases
    // it: a resolution that differs from today's presets (as after an
    // upgrade) is leased as stored.
    let (id2, _) = q.submit(&sub).await.unwrap();
    sqlx::query("UPDATE experiments SET spec = json_set(spec, '$.resolved[0].algo.gamma', 0.5) WHERE id = ?")
        .bind(id2)
        .execute(q.w())
        .await
        .unwrap();
    let second = q.lease("w").await.unwrap().unwrap();
    assert_eq!(second.experiment_id, id);
    let third = q.lease("w").await.unwrap().unwrap();
    assert_eq!(third.experiment_id, id2);
    let run = third.spec.with_resolution(third.resolution.clone()).unwrap();
    assert!(matches!(run.algo, rlflow_core::algo::AlgoConfig::Ppo(c) if c.gamma == 0.5));
    // The experiment's view reports the same stored resolution (what an
    // export records as the hyperparameters that ran).
    assert_eq!(q.experiment(id2).await.unwrap().resolved, vec![third.resolution]);
    assert_eq!(q.experiment(id).await.unwrap().resolved, sub.spec.resolved);
}

#[tokio::test]
async fn a_stored_spec_that_does_not_read_back_is_an_error() {
    let (_d, q) = queue(3).await;
    let (id, jobs) = q.submit(&experiment(1)).await.unwrap();
    let (_, next) = q.submit(&experiment(1)).await.unwrap();
    sqlx::query("UPDATE experiments SET spec = '{\"algo\":\"dqn\"}' WHERE id = ?")
        .bind(id)
        .execute(q.w())
        .await
        .unwrap();
    assert!(matches!(q.experiment(id).await, Err(Error::Corrupt(_))));
    // Its job fails with the reason, and the queue goes on with the next one.
    let leased = q.lease("w").await.unwrap().unwrap();
    assert_eq!(leased.lease.job_id, next[0]);
    let j = q.job(jobs[0]).await.unwrap();
    assert_eq!(j.state, JobState::Failed);
    assert!(j.error.unwrap().contains("does not read back"));
}

#[tokio::test]
async fn a_lease_that_expired_while_the_server_was_down_gets_one_ttl_to_come_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("q.sqlite");
    let (lease, other) = {
        let q = Queue::new(Db::open(&path).await.unwrap(), Duration::from_secs(60), 1);
        q.submit(&experiment(2)).await.unwrap();
        let a = q.lease("a").await.unwrap().unwrap().lease;
        let b = q.lease("b").await.unwrap().unwrap().lease;
        // Both leases ran out while the server was away.
        sqlx::query("UPDATE jobs SET lease_expires_at = 1").execute(q.w()).await.unwrap();
        (a, b)
    };
    let q = Queue::new(Db::open(&path).await.unwrap(), Duration::from_secs(60), 1);
    // Within the first TTL nothing is reaped, by the reaper or by a lease.
    assert_eq!(q.requeue_expired(now_ms()).await.unwrap(), 0);
    assert!(q.lease("c").await.unwrap().is_none());
    // A worker that comes back renews its lease; the attempt is not spent.
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert_eq!(q.heartbeat(lease, 10).await.unwrap(), Heartbeat::Alive);
    // Once the grace is over, the lease nobody renewed is reaped: its one attempt is gone.
    assert_eq!(q.requeue_expired(q.grace_until.load(Ordering::SeqCst)).await.unwrap(), 1);
    let failed = q.job(other.job_id).await.unwrap();
    assert_eq!(failed.state, JobState::Failed);
    assert_eq!(q.job(lease.job_id).await.unwrap().state, JobState::Running);
    // And a failed job can be retried, attempts reset.
    q.retry_job(other.job_id).await.unwrap();
    let again = q.job(other.job_id).await.unwrap();
    assert_eq!((again.state, again.attempts), (JobState::Queued, 0));
    let e = q.retry_job(lease.job_id).await.unwrap_err().to_string();
    assert!(e.contains("running") && e.contains("failed or cancelled"), "{e}");
}

fn sweep(seeds: u32) -> Submission {
    let r = SubmitRequest {
        episodes: Some(1000),
        eval_episodes: Some(10),
        sweep: Some(rlflow_api::SweepRequest::new(
            &["actor_lr=1e-4,1e-3".parse().unwrap(), "clip=0.1,0.2,0.3".parse().unwrap()],
            None,
            None,
            None,
        )),
        ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, seeds)
    };
    r.validate(&TrainOptions::default()).unwrap()
}

#[tokio::test]
async fn a_sweep_expands_into_one_job_per_configuration_and_seed_each_leased_with_its_overrides() {
    let (_d, q) = queue(3).await;
    let (id, jobs) = q.submit(&sweep(2)).await.unwrap();
    assert_eq!(jobs.len(), 12);
    let e = q.experiment(id).await.unwrap();
    let order: Vec<(u32, u64)> = e.jobs.iter().map(|j| (j.config, j.seed)).collect();
    assert_eq!(order[..3], [(0, 0), (0, 1), (1, 0)]);
    assert_eq!((e.configs.len(), e.seeds, e.sweep.as_ref().unwrap().params.len()), (6, 2, 2));
    let mut leased = Vec::new();
    while let Some(l) = q.lease("w").await.unwrap() {
        leased.push(l);
    }
    assert_eq!(leased.len(), 12);
    let last = &leased[11];
    assert_eq!((last.spec.seed, last.spec.overrides.pairs()), (1, e.configs[5].clone()));
    assert_eq!(
        last.spec.overrides.pairs(),
        [("actor_lr".to_string(), "1e-3".to_string()), ("clip".to_string(), "0.3".to_string())]
    );
    // A sweep's seeds are not Table 3's.
    for l in &leased {
        q.succeed(l.lease, &result()).await.unwrap();
    }
    assert!(q.latest_scores(EnvName::Tgv, Algo::Ppo, Variant::Paper).await.unwrap().is_empty());
    let curves = q.curves(id).await.unwrap();
    assert_eq!((curves[11].config, curves[11].seed), (5, 1));

    // Cancelling the sweep cancels every job of every configuration.
    let (id, _) = q.submit(&sweep(1)).await.unwrap();
    q.lease("w").await.unwrap().unwrap();
    assert_eq!(q.cancel_experiment(id).await.unwrap(), 6);
    assert!(q.experiment(id).await.unwrap().jobs.iter().all(|j| j.state == JobState::Cancelled));
}

#[tokio::test]
async fn a_sweep_ranks_configurations_by_the_iqm_of_their_seeds_and_finds_the_paper_s() {
    let (_d, q) = queue(3).await;
    let (id, _) = q.submit(&sweep(3)).await.unwrap();
    // Score = 1 + config/10 + seed/100, except configuration 4, which is the best.
    while let Some(l) = q.lease("w").await.unwrap() {
        let (config, seed) = (l.spec.overrides.pairs(), l.spec.seed);
        let c = q.experiment(id).await.unwrap().configs.iter().position(|x| *x == config).unwrap();
        let score = if c == 4 { 2.0 } else { 1.0 + c as f64 / 10.0 } + seed as f64 / 100.0;
        if (c, seed) == (2, 2) {
            q.fail(l.lease, "diverged", false).await.unwrap();
            continue;
        }
        q.succeed(l.lease, &JobResult { eval_mean: score, ..result() }).await.unwrap();
    }
    let sub = q.spec(id).await.unwrap();
    let r = crate::sweep::results(&q.experiment(id).await.unwrap(), &sub.spec, &[]);
    let ranked: Vec<u32> = r.configs.iter().map(|c| c.config).collect();
    assert_eq!(ranked, [4, 5, 3, 2, 1, 0]);
    let best = &r.configs[0];
    assert_eq!((best.rank, best.iqm, best.best_seed, best.best_score), (1, Some(2.01), Some(2), Some(2.02)));
    let [lo, hi] = best.iqm_ci95.unwrap();
    assert!(lo <= 2.01 && 2.01 <= hi && lo >= 2.0 && hi <= 2.02, "{lo} {hi}");
    let two = r.configs.iter().find(|c| c.config == 2).unwrap();
    assert_eq!((two.scores.clone(), two.jobs_finished), (vec![Some(1.2), Some(1.21), None], 3));
    // The paper's PPO TGV is actor_lr 1e-4, clip 0.1: configuration 0, last here.
    assert_eq!((r.preset_rank, r.configs[5].preset), (Some(6), true));
    assert_eq!(r.episodes_spent, 17 * 1000);
}

#[tokio::test]
async fn a_database_of_the_previous_schema_migrates_with_its_jobs_curves_and_id_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.sqlite");
    {
        // A database of the first schema, with a job deleted; opening it applies the rest.
        let options =
            sqlx::sqlite::SqliteConnectOptions::new().filename(&path).create_if_missing(true).foreign_keys(true);
        let pool = SqlitePool::connect_with(options).await.unwrap();
        crate::db::MIGRATOR.run_to(1, &pool).await.unwrap();
        sqlx::raw_sql(
            "INSERT INTO experiments (algo, env, seeds, episodes_total, curve_every, checkpoint_every, eval_episodes, created_at)
                 VALUES ('ppo', 'TGV', 3, 1000, 100, 500, 10, 0);
             INSERT INTO jobs (experiment_id, seed, max_attempts, created_at) VALUES (1, 0, 3, 0), (1, 1, 3, 0), (1, 2, 3, 0);
             INSERT INTO curve_points VALUES (1, 100, 0.5);
             DELETE FROM jobs WHERE id = 3;",
        )
        .execute(&pool)
        .await
        .unwrap();
        pool.close().await;
    }
    let q = Queue::new(Db::open(&path).await.unwrap(), Duration::from_secs(60), 3);
    let e = q.experiment(1).await.unwrap();
    let jobs: Vec<(i64, u32, u64)> = e.jobs.iter().map(|j| (j.id, j.config, j.seed)).collect();
    assert_eq!((jobs, e.sweep, e.configs.len()), (vec![(1, 0, 0), (2, 0, 1)], None, 0));
    assert_eq!(q.curves(1).await.unwrap()[0].points.len(), 1, "dropping the old table cascaded to nothing");
    let (_, new) = q.submit(&experiment(1)).await.unwrap();
    assert_eq!(new, [4], "no id of a deleted job is handed out again");
    let fks: i64 = sqlx::query_scalar("PRAGMA foreign_keys").fetch_one(&q.db.write).await.unwrap();
    assert_eq!(fks, 1, "foreign keys are back on after the rebuild");
    // The columns that repeated the spec are gone; the experiment reads
    // back from its spec (written from them by the migration that added it).
    let columns: Vec<String> = sqlx::query_scalar("SELECT name FROM pragma_table_info('experiments') ORDER BY cid")
        .fetch_all(&q.db.write)
        .await
        .unwrap();
    assert_eq!(columns, ["id", "algo", "env", "episodes_total", "created_at", "spec", "variant", "best"]);
    assert_eq!(
        (e.seeds, e.options.curve_every, e.options.checkpoint_every, e.options.eval_episodes),
        (3, 100, 500, 10)
    );
}

#[tokio::test]
async fn early_stopping_pauses_jobs_at_a_rung_then_keeps_the_best_third_and_stops_the_rest() {
    let (_d, q) = queue(3).await;
    let r = SubmitRequest {
        episodes: Some(1000),
        eval_episodes: Some(10),
        sweep: Some(rlflow_api::SweepRequest::new(
            &["clip=0.1,0.2,0.3".parse().unwrap()],
            None,
            None,
            Some(rlflow_core::sweep::EarlyStop { rungs: vec![300], eta: 3, score: RungScore::Curve }),
        )),
        ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, 2)
    };
    let (id, jobs) = q.submit(&r.validate(&TrainOptions::default()).unwrap()).await.unwrap();
    let mut leased = Vec::new();
    while let Some(l) = q.lease("w").await.unwrap() {
        leased.push(l);
    }
    assert_eq!(leased.len(), 6);
    let config_of = |l: &LeasedJob| ((l.lease.job_id - jobs[0]) / 2) as usize;
    // Configuration c scores c/10 on its curve, so configuration 2 is the best.
    let curve = |c: usize, to: u64| -> Vec<CurvePoint> {
        (1..=to / 100)
            .map(|k| CurvePoint { episode: k * 100, score: c as f64 / 10.0 + k as f64 / 1e4, eval: None })
            .collect()
    };
    for (i, l) in leased.iter().enumerate() {
        q.record_points(l.lease, &curve(config_of(l), 200)).await.unwrap();
        assert_eq!(q.heartbeat(l.lease, 200).await.unwrap(), Heartbeat::Alive, "before the rung");
        q.record_points(l.lease, &curve(config_of(l), 300)).await.unwrap();
        assert_eq!(q.heartbeat(l.lease, 300).await.unwrap(), Heartbeat::Pause, "at the rung");
        q.give_back(l.lease).await.unwrap();
        if i < 5 {
            assert!(q.lease("w").await.unwrap().is_none(), "a paused job waits for the rung's decision");
            assert!(q.rung_decisions(id).await.unwrap().is_empty(), "decided before every job reached the rung");
        }
    }
    // Decided: configuration 2 goes on, 0 and 1 are stopped with their curves.
    let d = q.rung_decisions(id).await.unwrap();
    assert_eq!(d.iter().map(|d| (d.1, d.4)).collect::<Vec<_>>(), [(0, false), (1, false), (2, true)]);
    assert!((d[2].3.unwrap() - 0.2003).abs() < 1e-12, "{d:?}");
    let e = q.experiment(id).await.unwrap();
    for j in &e.jobs {
        if j.config < 2 {
            assert_eq!(j.state, JobState::Cancelled, "{j:?}");
            assert!(j.error.as_deref().unwrap().starts_with("stopped early at rung 1 (300 episodes)"), "{j:?}");
        } else {
            assert_eq!(j.state, JobState::Queued, "{j:?}");
        }
    }
    assert_eq!(q.curves(id).await.unwrap()[0].points.len(), 3, "a stopped job keeps its curve");
    // Only configuration 2's jobs are leased again, and run to the end.
    for _ in 0..2 {
        let l = q.lease("w").await.unwrap().unwrap();
        assert_eq!(config_of(&l), 2);
        q.record_points(l.lease, &curve(2, 1000)).await.unwrap();
        assert_eq!(q.heartbeat(l.lease, 1000).await.unwrap(), Heartbeat::Alive, "no rung ahead");
        q.succeed(l.lease, &result()).await.unwrap();
    }
    assert!(q.lease("w").await.unwrap().is_none());
    let sub = q.spec(id).await.unwrap();
    let r = crate::sweep::results(&q.experiment(id).await.unwrap(), &sub.spec, &q.rung_decisions(id).await.unwrap());
    let order: Vec<(u32, Option<u64>)> = r.configs.iter().map(|c| (c.config, c.stopped_at)).collect();
    assert_eq!(order, [(2, None), (1, Some(300)), (0, Some(300))]);
    assert_eq!(r.episodes_spent, 4 * 300 + 2 * 1000);
    assert_eq!((r.preset_rank, r.early_stop.unwrap().rungs), (Some(3), vec![300]));
}

#[tokio::test]
async fn a_lease_finds_an_expired_job_but_not_one_whose_lease_was_renewed() {
    // Real time: leases look for expired jobs only once one may have
    // expired (the watermark), and renewals must not be mistaken for expiry.
    let ttl = Duration::from_millis(300);
    let dir = tempfile::tempdir().unwrap();
    let q = Queue::new(Db::open(&dir.path().join("q.sqlite")).await.unwrap(), ttl, 3);
    let (_, jobs) = q.submit(&experiment(2)).await.unwrap();
    tokio::time::sleep(ttl + Duration::from_millis(50)).await; // the grace after opening
    let a = q.lease("a").await.unwrap().unwrap();
    let b = q.lease("b").await.unwrap().unwrap();
    assert_eq!((a.lease.job_id, b.lease.job_id), (jobs[0], jobs[1]));
    // Half a TTL later `a` renews; `b` does not.
    tokio::time::sleep(ttl / 2).await;
    assert_eq!(q.heartbeat(a.lease, 1).await.unwrap(), Heartbeat::Alive);
    tokio::time::sleep(ttl / 2 + Duration::from_millis(50)).await;
    // `b`'s lease ran out: the next lease takes its job, as a second attempt.
    let c = q.lease("c").await.unwrap().unwrap();
    assert_eq!((c.lease.job_id, c.attempt), (jobs[1], 2));
    assert!(matches!(q.heartbeat(b.lease, 1).await, Err(Error::LeaseLost { .. })));
    // `a`'s renewed lease still holds: nothing else to lease.
    assert!(q.lease("d").await.unwrap().is_none());
    assert_eq!(q.heartbeat(a.lease, 2).await.unwrap(), Heartbeat::Alive);
}

#[tokio::test]
async fn leases_of_one_experiment_read_its_spec_once_and_all_get_it() {
    let (_d, q) = queue(3).await;
    let (id, _) = q.submit(&experiment(3)).await.unwrap();
    let first = q.lease("w").await.unwrap().unwrap();
    // Later leases of the experiment use the checked spec of the first.
    assert!(q.specs.lock().unwrap().contains_key(&id));
    let rest = [q.lease("w").await.unwrap().unwrap(), q.lease("w").await.unwrap().unwrap()];
    for (seed, j) in rest.iter().enumerate() {
        assert_eq!(j.spec.seed, seed as u64 + 1);
        assert_eq!((&j.spec.overrides, j.spec.algo), (&first.spec.overrides, first.spec.algo));
    }
}

#[tokio::test]
async fn early_stopping_by_eval_waits_for_an_evaluation_past_the_rung_and_ranks_by_it() {
    let (_d, q) = queue(3).await;
    let request = |best: &str| SubmitRequest {
        episodes: Some(1000),
        eval_episodes: Some(10),
        best: Some(best.parse().unwrap()),
        sweep: Some(rlflow_api::SweepRequest::new(
            &["clip=0.1,0.2,0.3".parse().unwrap()],
            None,
            None,
            Some(rlflow_core::sweep::EarlyStop { rungs: vec![300], eta: 3, score: RungScore::Eval }),
        )),
        ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, 2)
    };
    // Ranking by evaluations needs them at the rung.
    for bad in ["curve_peak", "eval_peak:200:10"] {
        let e = request(bad).validate(&TrainOptions::default()).unwrap_err().0;
        assert!(e.contains("early stopping by eval") && e.contains("expected"), "{bad}: {e}");
    }
    let (id, jobs) = q.submit(&request("eval_peak:300:10").validate(&TrainOptions::default()).unwrap()).await.unwrap();
    let config_of = |l: &LeasedJob| ((l.lease.job_id - jobs[0]) / 2) as usize;
    // The curve favours configuration 2 (c/10), the evaluations configuration 0.
    let curve = |c: usize, from: u64, to: u64| -> Vec<CurvePoint> {
        (from / 100..=to / 100)
            .map(|k| CurvePoint { episode: k * 100, score: c as f64 / 10.0 + k as f64 / 1e4, eval: None })
            .collect()
    };
    let eval = |l: &LeasedJob, episode: u64| CurvePoint {
        episode,
        score: 0.5,
        eval: Some(1.0 - config_of(l) as f64 / 10.0 + l.spec.seed as f64 / 100.0),
    };
    // A curve point past the rung does not pause a job that ranks by
    // evaluations, and a job given back there is leased again.
    let first = q.lease("w").await.unwrap().unwrap();
    q.record_points(first.lease, &curve(0, 100, 300)).await.unwrap();
    assert_eq!(q.heartbeat(first.lease, 300).await.unwrap(), Heartbeat::Alive, "past the rung, no evaluation yet");
    q.give_back(first.lease).await.unwrap();
    let bad = CurvePoint { eval: Some(f64::NAN), ..eval(&first, 320) };
    let mut leased = Vec::new();
    while let Some(l) = q.lease("w").await.unwrap() {
        leased.push(l);
    }
    assert_eq!(leased.len(), 6, "the job given back before its evaluation is leased again");
    let e = q.record_points(leased[0].lease, &[bad]).await.unwrap_err().to_string();
    assert!(e.contains("eval NaN") && e.contains("expected a finite number"), "{e}");
    for (i, l) in leased.iter().enumerate() {
        q.record_points(l.lease, &curve(config_of(l), 100, 300)).await.unwrap();
        // The evaluation of the period that ends at the rung, made at the
        // first boundary past it, on a point of its own.
        q.record_points(l.lease, &[eval(l, 350)]).await.unwrap();
        assert_eq!(q.heartbeat(l.lease, 350).await.unwrap(), Heartbeat::Pause, "at the rung");
        q.give_back(l.lease).await.unwrap();
        if i < 5 {
            assert!(q.lease("w").await.unwrap().is_none(), "a paused job waits for the rung's decision");
        }
    }
    // Decided on the evaluations (mean over the two seeds), not the curve.
    let d = q.rung_decisions(id).await.unwrap();
    assert_eq!(d.iter().map(|d| (d.1, d.4)).collect::<Vec<_>>(), [(0, true), (1, false), (2, false)]);
    assert!((d[0].3.unwrap() - 1.005).abs() < 1e-12 && (d[2].3.unwrap() - 0.805).abs() < 1e-12, "{d:?}");
    let measures: Vec<String> =
        sqlx::query_scalar("SELECT measure FROM rung_decisions WHERE experiment_id = ? ORDER BY config")
            .bind(id)
            .fetch_all(&q.db.write)
            .await
            .unwrap();
    assert_eq!(measures, ["eval"; 3]);
    let e = q.experiment(id).await.unwrap();
    let stopped = e.jobs.iter().find(|j| j.config == 2).unwrap();
    assert!(stopped.error.as_deref().unwrap().contains("mean eval score 0.805"), "{stopped:?}");
    // The curves keep the evaluations.
    let curves = q.curves(id).await.unwrap();
    let evals: Vec<(u64, Option<f64>)> = curves[0].points.iter().map(|p| (p.episode, p.eval)).collect();
    assert_eq!(evals, [(100, None), (200, None), (300, None), (350, Some(1.0))]);
    // Configuration 0 goes on to the end: no rung ahead.
    let l = q.lease("w").await.unwrap().unwrap();
    assert_eq!(config_of(&l), 0);
    q.record_points(l.lease, &[eval(&l, 650)]).await.unwrap();
    assert_eq!(q.heartbeat(l.lease, 650).await.unwrap(), Heartbeat::Alive);
}

#[tokio::test]
async fn a_reaper_tick_after_the_server_stood_still_gives_leases_one_ttl() {
    let dir = tempfile::tempdir().unwrap();
    // Ticks every eighth of a second: a loaded machine's hiccups stay well
    // inside the half-TTL gap that means a stall.
    let ttl = Duration::from_secs(1);
    let q = Queue::new(Db::open(&dir.path().join("q.sqlite")).await.unwrap(), ttl, 1);
    q.submit(&experiment(1)).await.unwrap();
    // Past the restart grace, with the reaper ticking.
    tokio::time::sleep(ttl + Duration::from_millis(20)).await;
    assert_eq!(q.reaper_tick().await.unwrap(), 0);
    let lease = q.lease("a").await.unwrap().unwrap().lease;
    // The server stands still for three TTLs: no tick, no heartbeat.
    tokio::time::sleep(3 * ttl).await;
    // The first tick after it sees the gap: the lease is not reaped, and its
    // worker's held-up heartbeat renews it.
    assert_eq!(q.reaper_tick().await.unwrap(), 0);
    assert_eq!(q.job(lease.job_id).await.unwrap().state, JobState::Running);
    assert_eq!(q.heartbeat(lease, 5).await.unwrap(), Heartbeat::Alive);
    // Nothing is reaped within that grace; a lease nobody renews is reaped
    // once it is over and the lease has expired, ticks being regular again.
    let end = q.grace_until.load(Ordering::SeqCst);
    while q.clock() < end {
        assert_eq!(q.job(lease.job_id).await.unwrap().state, JobState::Running);
        q.reaper_tick().await.unwrap();
        tokio::time::sleep(ttl / 8).await;
    }
    for _ in 0..12 {
        tokio::time::sleep(ttl / 8).await;
        q.reaper_tick().await.unwrap();
    }
    assert_eq!(q.job(lease.job_id).await.unwrap().state, JobState::Failed);
}
