//! The experiment queue: every SQL statement the server runs lives here.
//!
//! A job moves `queued → running → succeeded | failed | cancelled`. Leasing a
//! job claims the oldest queued one in a single `UPDATE … WHERE id = (SELECT …)
//! RETURNING`, bumps its attempt count and its lease token, and sets a lease
//! expiry. Every later write by the worker (heartbeat, points, checkpoint,
//! report) names `(job_id, lease_token)` and is refused unless the job is still
//! running under that very token: a worker that lost its lease cannot write
//! (fencing). Expired leases go back to the queue until a job has used
//! `max_attempts` attempts; then it fails.
//!
//! Every committed write that a client could see also bumps a [`Change`]
//! counter in a `watch` channel ([`Queue::subscribe`]): the server-sent
//! events of `GET /api/v1/events` follow it, so whoever writes (REST, gRPC,
//! the reaper, the Table-3 baselines) is heard without knowing about events.

use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rlflow_api::{
    Change, ChangeKind, ExperimentSpec, ExperimentState, ExperimentView, JobCurve, JobState, JobView, Submission,
};
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::spec::{BestRule, Resolution, TrainOptions, Variant};
use rlflow_core::sweep::RungScore;
use rlflow_core::train::TrainSpec;
use sqlx::{Row, SqlitePool};
use tokio::sync::{watch, Notify};

use crate::db::Db;

/// Why a queue operation failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Db(#[from] sqlx::Error),
    /// The job is no longer running under this lease token.
    #[error("lease lost: job {job_id} is no longer held with lease token {lease_token}")]
    LeaseLost { job_id: i64, lease_token: i64 },
    /// The job was cancelled while the worker held it.
    #[error("job {0} was cancelled")]
    Cancelled(i64),
    #[error("{0} not found")]
    NotFound(String),
    /// A write that no run can make (a curve point outside the budget, or
    /// going back): refused, with what is allowed.
    #[error("{0}")]
    Invalid(String),
    /// A request the item's current state does not allow (retrying a job
    /// that has not failed): a 409, not a 422, since the same request may
    /// succeed later.
    #[error("{0}")]
    Conflict(String),
    /// A stored row that does not read back (a damaged or foreign database).
    #[error("corrupt row: {0}")]
    Corrupt(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The SQL condition "job `$j` is at its next early-stopping rung": it has a
/// curve point at or past `pause_at` — one carrying a deterministic
/// evaluation when its rungs rank by evaluations (`pause_on_eval`). The
/// lease, the heartbeat and the rung decisions all ask it, in these words.
macro_rules! at_rung {
    ($j:literal) => {
        concat!(
            "(",
            $j,
            ".pause_at IS NOT NULL AND EXISTS (SELECT 1 FROM curve_points c WHERE c.job_id = ",
            $j,
            ".id AND c.episode >= ",
            $j,
            ".pause_at AND (",
            $j,
            ".pause_on_eval = 0 OR c.eval IS NOT NULL)))"
        )
    };
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// The credentials of a worker's write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lease {
    pub job_id: i64,
    pub lease_token: i64,
}

/// A job handed to a worker, with everything it needs to run it.
#[derive(Debug, Clone, PartialEq)]
pub struct LeasedJob {
    pub lease: Lease,
    pub experiment_id: i64,
    /// The run: the experiment's spec for this job's seed.
    pub spec: TrainSpec,
    /// What the spec resolved to when the experiment was submitted: what
    /// the job runs.
    pub resolution: Resolution,
    pub options: TrainOptions,
    pub attempt: u32,
    /// `(episodes_done, bytes)` of the last checkpoint a previous attempt stored.
    pub checkpoint: Option<(u64, Vec<u8>)>,
}

/// What a heartbeat learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heartbeat {
    Alive,
    Cancelled,
    /// The job reached its sweep's next early-stopping rung: it should be
    /// given back until the rung is decided.
    Pause,
}

/// What a finished run delivers.
#[derive(Debug, Clone, PartialEq)]
pub struct JobResult {
    pub episodes: u64,
    pub best_episode: u64,
    pub best_curve_score: f64,
    pub eval_mean: f64,
    pub eval_ci95: f64,
    pub eval_episodes: u64,
    pub model: Vec<u8>,
    /// CPU seconds of the run, when measured.
    pub cpu_s: Option<f64>,
    /// The machine that ran it.
    pub host: Option<rlflow_api::Host>,
}

/// A curve point as a worker reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    pub episode: u64,
    pub score: f64,
    /// The deterministic evaluation made at this episode count, if any.
    pub eval: Option<f64>,
}

/// One succeeded run, as Table 3 needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunScore {
    pub experiment_id: i64,
    pub job_id: i64,
    pub seed: u64,
    pub eval_mean: f64,
    /// `None` when the evaluation stored none (a single episode has no CI).
    pub eval_ci95: Option<f64>,
    /// The experiment's budget per seed and best-agent rule.
    pub episodes: u64,
    pub best: BestRule,
}

/// A cached baseline score.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineScore {
    pub mean: f64,
    pub ci95: f64,
    pub tau: Option<f64>,
}

/// The queue over a database.
#[derive(Debug, Clone)]
pub struct Queue {
    db: Db,
    lease_ttl: Duration,
    max_attempts: u32,
    /// Woken whenever a job may have become available to lease.
    available: Arc<Notify>,
    /// The last committed change; subscribers see the latest one only.
    changes: Arc<watch::Sender<Change>>,
    /// Bumped by every cancellation: held heartbeats wake on it.
    cancels: Arc<watch::Sender<u64>>,
    /// No lease is reaped before this (queue-clock ms): one TTL after the
    /// queue opened, so that workers whose leases expired while the server
    /// was down can come back and renew them, and one TTL after the server
    /// is found to have stood still (a SIGSTOP, a VM pause, a stalled disk:
    /// [`Self::reaper_tick`]), for the same reason. A server outage or
    /// stall is not a worker's failure and costs no attempt.
    grace_until: Arc<AtomicI64>,
    /// The queue's clock: wall-clock milliseconds when the queue opened plus
    /// the monotonic time since. Leases are timed on it, so a step of the
    /// wall clock (NTP, a VM restored from a snapshot) neither expires nor
    /// prolongs them; across restarts it starts again from the wall clock,
    /// which the restart grace covers.
    opened: Instant,
    opened_wall_ms: i64,
    /// Queue-clock ms of the reaper's last tick (`i64::MIN`: no reaper runs).
    last_tick: Arc<AtomicI64>,
    /// No running job's lease expires before this (ms since the epoch): the
    /// earliest expiry seen by the last scan, lowered by every lease granted
    /// since. Heartbeats only push expiries later, so it never overstates;
    /// a lease looks for expired jobs only once it is due. It changes only
    /// while the writer connection is held (`i64::MIN`: scan first).
    no_expiry_before: Arc<AtomicI64>,
    /// Experiments' checked specs, which never change once stored: a lease
    /// reads and checks a spec once per experiment rather than once per job.
    specs: Arc<Mutex<HashMap<i64, Arc<Submission>>>>,
}

/// Specs kept in [`Queue`]'s cache before it starts again from empty.
const SPEC_CACHE: usize = 4096;

impl Queue {
    pub fn new(db: Db, lease_ttl: Duration, max_attempts: u32) -> Self {
        assert!(max_attempts >= 1, "max_attempts must be ≥ 1");
        let (changes, _) = watch::channel(Change { seq: 0, kind: ChangeKind::Start });
        Self {
            db,
            lease_ttl,
            max_attempts,
            available: Arc::new(Notify::new()),
            changes: Arc::new(changes),
            cancels: Arc::new(watch::channel(0).0),
            grace_until: Arc::new(AtomicI64::new(now_ms() + lease_ttl.as_millis() as i64)),
            opened: Instant::now(),
            opened_wall_ms: now_ms(),
            last_tick: Arc::new(AtomicI64::new(i64::MIN)),
            no_expiry_before: Arc::new(AtomicI64::new(i64::MIN)),
            specs: Arc::new(Mutex::new(HashMap::new())),
        }
    }

    /// Follow cancellations (a counter; the receiver starts at the current value).
    pub fn subscribe_cancels(&self) -> watch::Receiver<u64> {
        self.cancels.subscribe()
    }

    /// Whether the job of `lease` was cancelled while this lease held it.
    pub async fn is_cancelled(&self, lease: Lease) -> Result<bool> {
        let state: Option<(String, i64)> = sqlx::query_as("SELECT state, lease_token FROM jobs WHERE id = ?")
            .bind(lease.job_id)
            .fetch_optional(self.r())
            .await?;
        Ok(matches!(state, Some((s, token)) if s == "cancelled" && token == lease.lease_token))
    }

    /// Follow the queue's changes (the receiver starts at the current one).
    pub fn subscribe(&self) -> watch::Receiver<Change> {
        self.changes.subscribe()
    }

    /// Announce a committed write (works with no subscriber too).
    fn changed(&self, kind: ChangeKind) {
        self.changes.send_modify(|c| {
            c.seq += 1;
            c.kind = kind;
        });
    }

    /// The number of the last committed write a client could see: what
    /// is read between two equal numbers is the same.
    pub fn seq(&self) -> u64 {
        self.changes.borrow().seq
    }

    pub fn lease_ttl(&self) -> Duration {
        self.lease_ttl
    }

    /// The queue's clock (ms): see [`Queue`]'s `opened`.
    pub fn clock(&self) -> i64 {
        self.opened_wall_ms.saturating_add(self.opened.elapsed().as_millis() as i64)
    }

    /// A gap between the reaper's ticks longer than this means the server
    /// stood still (ticks come every quarter TTL).
    fn stall_gap(&self) -> i64 {
        self.lease_ttl.as_millis() as i64 / 2
    }

    /// Note a stall if the reaper's last tick is too long ago: nothing is
    /// reaped for one TTL from `now`, so that the heartbeats held up by the
    /// stall arrive and renew their leases first.
    fn note_stall(&self, now: i64) {
        let last = self.last_tick.load(Ordering::SeqCst);
        if last != i64::MIN && now - last > self.stall_gap() {
            let until = now + self.lease_ttl.as_millis() as i64;
            if self.grace_until.fetch_max(until, Ordering::SeqCst) < until {
                tracing::warn!(
                    stood_still_ms = now - last,
                    grace_ms = self.lease_ttl.as_millis() as u64,
                    "the server stood still: leases get one TTL to be renewed before any is reaped"
                );
            }
        }
    }

    /// The reaper's tick (every quarter TTL): requeue expired leases,
    /// after checking that the server did not stand still since the last
    /// tick. Returns how many leases were reaped.
    pub async fn reaper_tick(&self) -> Result<u64> {
        let now = self.clock();
        self.note_stall(now);
        self.last_tick.store(now, Ordering::SeqCst);
        self.requeue_expired(now).await
    }

    fn w(&self) -> &SqlitePool {
        &self.db.write
    }

    fn r(&self) -> &SqlitePool {
        &self.db.read
    }

    /// Wait until a job may be available, or `timeout` passes.
    pub async fn wait_available(&self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.available.notified()).await;
    }

    /// Store a checked experiment and its jobs (seeds `0..seeds` of each
    /// configuration, configuration by configuration), all queued.
    ///
    /// The spec is stored whole, as one JSON document that every later read
    /// checks again; `algo`, `env`, `variant` and `best` are also columns, for
    /// Table 3's queries.
    pub async fn submit(&self, sub: &Submission) -> Result<(i64, Vec<i64>)> {
        let now = now_ms();
        let e = &sub.spec;
        let mut tx = self.w().begin().await?;
        let experiment_id = insert_experiment(&mut tx, sub, now).await?;
        let mut job_ids = Vec::with_capacity(e.n_configs() * e.seeds as usize);
        let early_stop = e.sweep.as_ref().and_then(|s| s.early_stop.as_ref());
        let pause_at = early_stop.map(|es| es.rungs[0] as i64);
        let pause_on_eval = early_stop.is_some_and(|es| es.score == RungScore::Eval);
        for config in 0..e.n_configs() {
            for seed in 0..e.seeds {
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO jobs (experiment_id, config, seed, max_attempts, created_at, pause_at, pause_on_eval)
                     VALUES (?, ?, ?, ?, ?, ?, ?) RETURNING id",
                )
                .bind(experiment_id)
                .bind(config as i64)
                .bind(seed as i64)
                .bind(self.max_attempts as i64)
                .bind(now)
                .bind(pause_at)
                .bind(pause_on_eval)
                .fetch_one(&mut *tx)
                .await?;
                job_ids.push(id);
            }
        }
        tx.commit().await?;
        self.available.notify_waiters();
        self.changed(ChangeKind::Submitted);
        Ok((experiment_id, job_ids))
    }

    /// Put running jobs whose lease expired before `now` back in the queue,
    /// or fail them once they used all their attempts. Returns how many.
    ///
    /// Nothing is reaped within one TTL of the queue's opening: every lease
    /// granted since then is younger than that anyway, and a lease that
    /// expired while the server was down gets that long to be renewed.
    pub async fn requeue_expired(&self, now: i64) -> Result<u64> {
        let mut conn = self.w().acquire().await?;
        let n = self.requeue_expired_in(&mut conn, now).await?;
        drop(conn);
        self.announce_requeued(n);
        if n > 0 {
            // A job that failed on its last attempt may be the one a rung waited for.
            let racing: Vec<i64> = sqlx::query_scalar(
                "SELECT DISTINCT experiment_id FROM jobs WHERE pause_at IS NOT NULL AND state IN ('queued', 'running')",
            )
            .fetch_all(self.r())
            .await?;
            for id in racing {
                if let Err(e) = self.decide_rungs(id).await {
                    tracing::error!(experiment.id = id, error = %e, "early-stopping decision failed");
                }
            }
        }
        Ok(n)
    }

    /// [`Self::requeue_expired`] on `conn` (inside a caller's transaction);
    /// the caller announces the result with [`Self::announce_requeued`]
    /// once it is committed.
    async fn requeue_expired_in(&self, conn: &mut sqlx::SqliteConnection, now: i64) -> Result<u64> {
        // A lease request may come before the reaper's first tick after a
        // stall: it checks for one too.
        self.note_stall(self.clock());
        if now < self.grace_until.load(Ordering::SeqCst) {
            return Ok(0);
        }
        let n = sqlx::query(
            "UPDATE jobs
             SET state = CASE WHEN attempts >= max_attempts THEN 'failed' ELSE 'queued' END,
                 error = CASE WHEN attempts >= max_attempts
                              THEN 'lease expired on the last of ' || max_attempts || ' attempts'
                              ELSE error END,
                 finished_at = CASE WHEN attempts >= max_attempts THEN ? ELSE NULL END,
                 worker_id = NULL, lease_expires_at = NULL
             WHERE state = 'running' AND lease_expires_at < ?",
        )
        .bind(now)
        .bind(now)
        .execute(&mut *conn)
        .await?
        .rows_affected();
        let earliest: Option<i64> =
            sqlx::query_scalar("SELECT MIN(lease_expires_at) FROM jobs WHERE state = 'running'")
                .fetch_one(&mut *conn)
                .await?;
        self.no_expiry_before.store(earliest.unwrap_or(i64::MAX), Ordering::SeqCst);
        Ok(n)
    }

    fn announce_requeued(&self, n: u64) {
        if n > 0 {
            tracing::warn!(jobs = n, "leases expired");
            self.available.notify_waiters();
            self.changed(ChangeKind::Job);
        }
    }

    /// Claim the oldest queued job for `worker_id`.
    ///
    /// A job whose experiment's stored spec does not read back is failed
    /// with the reason (it could never run) and the next one is claimed.
    pub async fn lease(&self, worker_id: &str) -> Result<Option<LeasedJob>> {
        self.lease_from(worker_id, None).await
    }

    /// [`Self::lease`], of a job of `experiment` only when given (the rest
    /// of a worker's lockstep group).
    pub async fn lease_from(&self, worker_id: &str, experiment: Option<i64>) -> Result<Option<LeasedJob>> {
        loop {
            match self.lease_one(worker_id, experiment).await {
                Err(Error::Corrupt(why)) => tracing::error!(error = %why, "a job with an unreadable spec failed"),
                other => return other,
            }
        }
    }

    async fn lease_one(&self, worker_id: &str, experiment: Option<i64>) -> Result<Option<LeasedJob>> {
        let now = self.clock();
        let expires = now + self.lease_ttl.as_millis() as i64;
        // The writer connection, held until the claim is made: grants and the
        // expiry watermark change only under it.
        let mut conn = self.w().acquire().await?;
        // Expired leases first, when one may have expired.
        let requeued = if now >= self.no_expiry_before.load(Ordering::SeqCst) {
            self.requeue_expired_in(&mut conn, now).await?
        } else {
            0
        };
        // The claim is one statement (so it needs no transaction) that also
        // returns what the worker needs: the job's checkpoint and its
        // experiment's spec.
        let row = sqlx::query(concat!(
            "UPDATE jobs
             SET state = 'running', attempts = attempts + 1, lease_token = lease_token + 1,
                 lease_expires_at = ?, worker_id = ?, started_at = COALESCE(started_at, ?),
                 -- The new attempt starts from the checkpoint: its progress, not
                 -- the furthest any earlier attempt got.
                 episodes_done = COALESCE((SELECT c.episodes_done FROM checkpoints c WHERE c.job_id = jobs.id), 0)
             WHERE id = (SELECT id FROM jobs WHERE state = 'queued' AND (? IS NULL OR experiment_id = ?) AND NOT ",
            at_rung!("jobs"),
            " ORDER BY id LIMIT 1)
             RETURNING id, experiment_id, config, seed, attempts, lease_token,
                       (SELECT c.episodes_done FROM checkpoints c WHERE c.job_id = jobs.id) AS checkpoint_episodes,
                       (SELECT c.bytes FROM checkpoints c WHERE c.job_id = jobs.id) AS checkpoint,
                       (SELECT e.spec FROM experiments e WHERE e.id = jobs.experiment_id) AS spec",
        ))
        .bind(expires)
        .bind(worker_id)
        .bind(now)
        .bind(experiment)
        .bind(experiment)
        .fetch_optional(&mut *conn)
        .await?;
        self.announce_requeued(requeued);
        let Some(row) = row else {
            return Ok(None);
        };
        self.no_expiry_before.fetch_min(expires, Ordering::SeqCst);
        let job_id: i64 = row.get("id");
        let experiment_id: i64 = row.get("experiment_id");
        let config = row.get::<i64, _>("config") as usize;
        let run = self.spec_of(experiment_id, row.get("spec")).and_then(|sub| {
            let resolution = sub.spec.resolved.get(config).cloned().ok_or_else(|| {
                Error::Corrupt(format!("job {job_id}: experiment {experiment_id} has no configuration {config}"))
            })?;
            Ok((sub, resolution))
        });
        let (sub, resolution) = match run {
            Ok(run) => run,
            Err(e) => {
                sqlx::query(
                    "UPDATE jobs SET state = 'failed', error = ?, finished_at = ?, worker_id = NULL,
                                     lease_expires_at = NULL
                     WHERE id = ?",
                )
                .bind(e.to_string())
                .bind(now)
                .bind(job_id)
                .execute(&mut *conn)
                .await?;
                self.changed(ChangeKind::Job);
                return Err(e);
            }
        };
        drop(conn);
        self.changed(ChangeKind::Job);
        let checkpoint = row
            .get::<Option<i64>, _>("checkpoint_episodes")
            .zip(row.get::<Option<Vec<u8>>, _>("checkpoint"))
            .map(|(episodes, bytes)| (episodes as u64, bytes));
        Ok(Some(LeasedJob {
            lease: Lease { job_id, lease_token: row.get("lease_token") },
            experiment_id,
            spec: sub.spec.train_spec(config, row.get::<i64, _>("seed") as u64),
            resolution,
            options: sub.spec.options.clone(),
            attempt: row.get::<i64, _>("attempts") as u32,
            checkpoint,
        }))
    }

    /// The checked spec of an experiment: from the cache, or checked once
    /// from its stored `json`.
    fn spec_of(&self, experiment_id: i64, json: Option<String>) -> Result<Arc<Submission>> {
        if let Some(sub) = self.specs.lock().expect("spec cache").get(&experiment_id) {
            return Ok(sub.clone());
        }
        let sub = Arc::new(stored_spec(experiment_id, json.as_deref())?);
        let mut cache = self.specs.lock().expect("spec cache");
        if cache.len() >= SPEC_CACHE {
            cache.clear();
        }
        cache.insert(experiment_id, sub.clone());
        Ok(sub)
    }

    /// Why a write under `lease` was refused: cancelled or lost.
    async fn refusal(&self, conn: &mut sqlx::SqliteConnection, lease: Lease) -> Error {
        let state: Option<(String, i64)> = sqlx::query_as("SELECT state, lease_token FROM jobs WHERE id = ?")
            .bind(lease.job_id)
            .fetch_optional(conn)
            .await
            .unwrap_or(None);
        match state {
            Some((s, token)) if s == "cancelled" && token == lease.lease_token => Error::Cancelled(lease.job_id),
            _ => Error::LeaseLost { job_id: lease.job_id, lease_token: lease.lease_token },
        }
    }

    /// Check, inside a transaction, that `lease` still holds its job.
    async fn check_lease(&self, conn: &mut sqlx::SqliteConnection, lease: Lease) -> Result<()> {
        let held: Option<i64> =
            sqlx::query_scalar("SELECT 1 FROM jobs WHERE id = ? AND lease_token = ? AND state = 'running'")
                .bind(lease.job_id)
                .bind(lease.lease_token)
                .fetch_optional(&mut *conn)
                .await?;
        match held {
            Some(_) => Ok(()),
            None => Err(self.refusal(conn, lease).await),
        }
    }

    /// Extend a lease; says whether the job was cancelled meanwhile.
    pub async fn heartbeat(&self, lease: Lease, episodes_done: u64) -> Result<Heartbeat> {
        let expires = self.clock() + self.lease_ttl.as_millis() as i64;
        let mut conn = self.w().acquire().await?;
        let n = sqlx::query(
            "UPDATE jobs SET lease_expires_at = ?, episodes_done = MAX(episodes_done, ?)
             WHERE id = ? AND lease_token = ? AND state = 'running'",
        )
        .bind(expires)
        .bind(episodes_done as i64)
        .bind(lease.job_id)
        .bind(lease.lease_token)
        .execute(&mut *conn)
        .await?
        .rows_affected();
        if n == 1 {
            self.changed(ChangeKind::Progress);
            drop(conn);
            return Ok(if self.at_rung(lease.job_id).await? { Heartbeat::Pause } else { Heartbeat::Alive });
        }
        match self.refusal(&mut conn, lease).await {
            Error::Cancelled(_) => Ok(Heartbeat::Cancelled),
            e => Err(e),
        }
    }

    /// Whether a job has reached its next early-stopping rung (a curve
    /// point at or past it; one carrying an evaluation, when its rungs rank
    /// by evaluations): it must wait there for the rung's decision.
    pub async fn at_rung(&self, job_id: i64) -> Result<bool> {
        let at: Option<i64> = sqlx::query_scalar(concat!("SELECT 1 FROM jobs j WHERE j.id = ? AND ", at_rung!("j")))
            .bind(job_id)
            .fetch_optional(self.r())
            .await?;
        Ok(at.is_some())
    }

    /// Store curve points (idempotent per episode). Returns how many were new.
    ///
    /// A job's curve only goes forward within its budget: a point must lie in
    /// `[1, budget]` and come after every point already stored, unless it is
    /// one of them sent again (a worker resending what was not confirmed, or
    /// a resumed attempt replaying what the last one had stored), which is
    /// accepted and changes nothing. Anything else refuses the whole batch.
    pub async fn record_points(&self, lease: Lease, points: &[CurvePoint]) -> Result<u64> {
        let mut tx = self.w().begin().await?;
        self.check_lease(&mut tx, lease).await?;
        let (budget, stored_last, pause_at, pause_on_eval): (i64, Option<i64>, Option<i64>, bool) = sqlx::query_as(
            "SELECT e.episodes_total, (SELECT MAX(episode) FROM curve_points WHERE job_id = j.id), j.pause_at,
                    j.pause_on_eval
             FROM jobs j JOIN experiments e ON e.id = j.experiment_id WHERE j.id = ?",
        )
        .bind(lease.job_id)
        .fetch_one(&mut *tx)
        .await?;
        let budget = budget as u64;
        let mut newest = stored_last.unwrap_or(0) as u64;
        let mut new = 0;
        let mut fresh = Vec::with_capacity(points.len());
        for p in points {
            if !(1..=budget).contains(&p.episode) {
                return Err(Error::Invalid(format!(
                    "curve point at episode {} of job {} is outside its budget (expected an episode in [1, {budget}])",
                    p.episode, lease.job_id
                )));
            }
            if !p.score.is_finite() {
                return Err(Error::Invalid(format!(
                    "curve point at episode {} of job {} has score {} (expected a finite number)",
                    p.episode, lease.job_id, p.score
                )));
            }
            if let Some(x) = p.eval.filter(|x| !x.is_finite()) {
                return Err(Error::Invalid(format!(
                    "curve point at episode {} of job {} has eval {x} (expected a finite number, or none)",
                    p.episode, lease.job_id
                )));
            }
            if p.episode <= newest {
                let stored: Option<i64> =
                    sqlx::query_scalar("SELECT 1 FROM curve_points WHERE job_id = ? AND episode = ?")
                        .bind(lease.job_id)
                        .bind(p.episode as i64)
                        .fetch_optional(&mut *tx)
                        .await?;
                if stored.is_none() {
                    return Err(Error::Invalid(format!(
                        "curve point at episode {} of job {} comes after episode {newest} (a curve's episodes increase)",
                        p.episode, lease.job_id
                    )));
                }
                continue;
            }
            newest = p.episode;
            fresh.push(p);
        }
        // One multi-row INSERT per chunk rather than one statement per point.
        for chunk in fresh.chunks(INSERT_CHUNK) {
            let mut q =
                sqlx::QueryBuilder::<sqlx::Sqlite>::new("INSERT INTO curve_points (job_id, episode, score, eval) ");
            q.push_values(chunk, |mut row, p| {
                row.push_bind(lease.job_id).push_bind(p.episode as i64).push_bind(finite(p.score)).push_bind(p.eval);
            });
            q.push(" ON CONFLICT (job_id, episode) DO NOTHING");
            new += q.build().execute(&mut *tx).await?.rows_affected();
        }
        let last = fresh.last().map_or(0, |p| p.episode);
        sqlx::query("UPDATE jobs SET episodes_done = MAX(episodes_done, ?) WHERE id = ?")
            .bind(last as i64)
            .bind(lease.job_id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        if new > 0 {
            self.changed(ChangeKind::Curve);
        }
        let before = stored_last.unwrap_or(0);
        let reached = |p: i64| match pause_on_eval {
            false => before < p && p <= last as i64,
            // The first evaluation at or past the rung (or one sent again).
            true => fresh.iter().any(|q| q.episode as i64 >= p && q.eval.is_some()),
        };
        if pause_at.is_some_and(reached) {
            // The job just reached its rung: wake its held heartbeat to pause it.
            self.cancels.send_modify(|c| *c += 1);
        }
        Ok(new)
    }

    /// Keep `bytes` as the job's checkpoint unless a later one is stored.
    pub async fn record_checkpoint(&self, lease: Lease, episodes_done: u64, bytes: &[u8]) -> Result<()> {
        let mut tx = self.w().begin().await?;
        self.check_lease(&mut tx, lease).await?;
        sqlx::query(
            "INSERT INTO checkpoints (job_id, episodes_done, bytes, created_at) VALUES (?, ?, ?, ?)
             ON CONFLICT (job_id) DO UPDATE
             SET episodes_done = excluded.episodes_done, bytes = excluded.bytes, created_at = excluded.created_at
             WHERE excluded.episodes_done >= checkpoints.episodes_done",
        )
        .bind(lease.job_id)
        .bind(episodes_done as i64)
        .bind(bytes)
        .bind(now_ms())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Finish a job with its result and best agent.
    pub async fn succeed(&self, lease: Lease, r: &JobResult) -> Result<()> {
        let now = now_ms();
        let mut tx = self.w().begin().await?;
        // Both statements in one round trip, each under the lease's own
        // check: both change a row or neither does. (sqlx binds the unused
        // numbers below a statement's highest `?NNN` positionally, and stops
        // binding once that count passes the arguments: the second
        // statement's six gaps stay below its ten, so ?9 and ?10 are bound.
        // Every test that finishes a job fails if they are not.)
        let changed = sqlx::query(
            "INSERT OR REPLACE INTO results (job_id, episodes, best_episode, best_curve_score, eval_mean,
                                             eval_ci95, eval_episodes, model, created_at,
                                             cpu_s, host_cpu, host_simd)
             SELECT ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?11, ?12, ?13
             WHERE EXISTS (SELECT 1 FROM jobs WHERE id = ?1 AND lease_token = ?10 AND state = 'running');
             UPDATE jobs SET state = 'succeeded', finished_at = ?9, episodes_done = MAX(episodes_done, ?2),
                             lease_expires_at = NULL, error = NULL
             WHERE id = ?1 AND lease_token = ?10 AND state = 'running';",
        )
        .bind(lease.job_id)
        .bind(r.episodes as i64)
        .bind(r.best_episode as i64)
        .bind(finite(r.best_curve_score))
        .bind(finite(r.eval_mean))
        .bind(finite(r.eval_ci95))
        .bind(r.eval_episodes as i64)
        .bind(&r.model)
        .bind(now)
        .bind(lease.lease_token)
        .bind(r.cpu_s.filter(|c| c.is_finite()))
        .bind(r.host.as_ref().map(|h| h.cpu.as_str()))
        .bind(r.host.as_ref().map(|h| h.simd.as_str()))
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if changed == 0 {
            return Err(self.refusal(&mut tx, lease).await);
        }
        tx.commit().await?;
        self.changed(ChangeKind::Result);
        self.decide_rungs_of_job(lease.job_id).await
    }

    /// A run failed. A retryable failure goes back to the queue while the
    /// job has attempts left.
    pub async fn fail(&self, lease: Lease, message: &str, retryable: bool) -> Result<()> {
        let mut tx = self.w().begin().await?;
        self.check_lease(&mut tx, lease).await?;
        sqlx::query(
            "UPDATE jobs
             SET state = CASE WHEN ? AND attempts < max_attempts THEN 'queued' ELSE 'failed' END,
                 finished_at = CASE WHEN ? AND attempts < max_attempts THEN NULL ELSE ? END,
                 error = ?, worker_id = NULL, lease_expires_at = NULL
             WHERE id = ?",
        )
        .bind(retryable)
        .bind(retryable)
        .bind(now_ms())
        .bind(message)
        .bind(lease.job_id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        self.available.notify_waiters();
        self.changed(ChangeKind::Job);
        self.decide_rungs_of_job(lease.job_id).await
    }

    /// A worker shutting down (or pausing at an early-stopping rung)
    /// returns a job; the attempt does not count.
    pub async fn give_back(&self, lease: Lease) -> Result<()> {
        let mut tx = self.w().begin().await?;
        self.check_lease(&mut tx, lease).await?;
        sqlx::query(
            "UPDATE jobs SET state = 'queued', attempts = MAX(attempts - 1, 0), worker_id = NULL,
                             lease_expires_at = NULL
             WHERE id = ?",
        )
        .bind(lease.job_id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        self.available.notify_waiters();
        self.changed(ChangeKind::Job);
        self.decide_rungs_of_job(lease.job_id).await
    }

    /// [`Self::decide_rungs`] of a job's experiment.
    async fn decide_rungs_of_job(&self, job_id: i64) -> Result<()> {
        let experiment_id: Option<i64> = sqlx::query_scalar("SELECT experiment_id FROM jobs WHERE id = ?")
            .bind(job_id)
            .fetch_optional(self.r())
            .await?;
        if let Some(id) = experiment_id {
            // The write that called this is committed; a decision that cannot
            // be made now is made at the sweep's next write.
            if let Err(e) = self.decide_rungs(id).await {
                tracing::error!(experiment.id = id, error = %e, "early-stopping decision failed");
            }
        }
        Ok(())
    }

    /// Decide every early-stopping rung of a sweep that is ready (see the
    /// core's `sweep::EarlyStop`): a rung is ready when every job of every
    /// configuration still in the race has finished or is paused there.
    /// Each decision is stored in `rung_decisions`; the jobs of the
    /// configurations that go on move to the next rung (and may be leased
    /// again), the unfinished jobs of the others are cancelled with the
    /// reason, their curves kept.
    pub async fn decide_rungs(&self, experiment_id: i64) -> Result<()> {
        let sub = self.spec(experiment_id).await?;
        let Some(es) = sub.spec.sweep.as_ref().and_then(|s| s.early_stop.clone()) else {
            return Ok(());
        };
        loop {
            let mut tx = self.w().begin().await?;
            let decided: i64 =
                sqlx::query_scalar("SELECT COUNT(DISTINCT rung) FROM rung_decisions WHERE experiment_id = ?")
                    .bind(experiment_id)
                    .fetch_one(&mut *tx)
                    .await?;
            let k = decided as usize;
            let Some(&episodes) = es.rungs.get(k) else { return Ok(()) };
            let alive: Vec<usize> = if k == 0 {
                (0..sub.spec.n_configs()).collect()
            } else {
                let kept: Vec<i64> = sqlx::query_scalar(
                    "SELECT config FROM rung_decisions WHERE experiment_id = ? AND rung = ? AND kept = 1 ORDER BY config",
                )
                .bind(experiment_id)
                .bind(k as i64 - 1)
                .fetch_all(&mut *tx)
                .await?;
                kept.into_iter().map(|c| c as usize).collect()
            };
            // (config, state, paused at the rung, first score at or past it), seed order.
            type JobRow = (i64, String, bool, Option<f64>);
            let query = match es.score {
                RungScore::Curve => concat!(
                    "SELECT j.config, j.state, ",
                    at_rung!("j"),
                    ", (SELECT c.score FROM curve_points c WHERE c.job_id = j.id AND c.episode >= ?
                        ORDER BY c.episode LIMIT 1)
                     FROM jobs j WHERE j.experiment_id = ? ORDER BY j.config, j.seed"
                ),
                RungScore::Eval => concat!(
                    "SELECT j.config, j.state, ",
                    at_rung!("j"),
                    ", (SELECT c.eval FROM curve_points c WHERE c.job_id = j.id AND c.episode >= ? AND c.eval IS NOT NULL
                        ORDER BY c.episode LIMIT 1)
                     FROM jobs j WHERE j.experiment_id = ? ORDER BY j.config, j.seed"
                ),
            };
            let jobs: Vec<JobRow> =
                sqlx::query_as(query).bind(episodes as i64).bind(experiment_id).fetch_all(&mut *tx).await?;
            let racing = |c: &i64| alive.contains(&(*c as usize));
            let ready = jobs.iter().filter(|j| racing(&j.0)).all(|(_, state, paused, _)| {
                matches!(state.as_str(), "succeeded" | "failed" | "cancelled") || (state == "queued" && *paused)
            });
            if !ready {
                return Ok(());
            }
            let scores: Vec<(usize, f64)> = alive
                .iter()
                .map(|&c| {
                    let s: Vec<f64> = jobs
                        .iter()
                        .filter(|j| j.0 as usize == c)
                        .filter_map(|j| j.3)
                        .filter(|x| x.is_finite())
                        .collect();
                    let mean = if s.is_empty() { f64::NEG_INFINITY } else { s.iter().sum::<f64>() / s.len() as f64 };
                    (c, mean)
                })
                .collect();
            let survivors = es.survivors(&scores);
            let now = now_ms();
            let next = es.rungs.get(k + 1).map(|&r| r as i64);
            for &(c, score) in &scores {
                let kept = survivors.contains(&c);
                sqlx::query(
                    "INSERT INTO rung_decisions (experiment_id, rung, config, episodes, score, kept, decided_at, measure)
                     VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                )
                .bind(experiment_id)
                .bind(k as i64)
                .bind(c as i64)
                .bind(episodes as i64)
                .bind(finite(score))
                .bind(kept)
                .bind(now)
                .bind(es.score.name())
                .execute(&mut *tx)
                .await?;
                if kept {
                    sqlx::query("UPDATE jobs SET pause_at = ? WHERE experiment_id = ? AND config = ?")
                        .bind(next)
                        .bind(experiment_id)
                        .bind(c as i64)
                        .execute(&mut *tx)
                        .await?;
                } else {
                    let why = format!(
                        "stopped early at rung {} ({episodes} episodes): mean {} score {score:.3}, not in the best {} of {}",
                        k + 1,
                        es.score,
                        survivors.len(),
                        scores.len()
                    );
                    sqlx::query(
                        "UPDATE jobs SET state = 'cancelled', error = ?, finished_at = ?, lease_expires_at = NULL,
                                         worker_id = NULL
                         WHERE experiment_id = ? AND config = ? AND state IN ('queued', 'running')",
                    )
                    .bind(why)
                    .bind(now)
                    .bind(experiment_id)
                    .bind(c as i64)
                    .execute(&mut *tx)
                    .await?;
                    // Out of the race: a retried job runs to the end.
                    sqlx::query("UPDATE jobs SET pause_at = NULL WHERE experiment_id = ? AND config = ?")
                        .bind(experiment_id)
                        .bind(c as i64)
                        .execute(&mut *tx)
                        .await?;
                }
            }
            tx.commit().await?;
            tracing::info!(experiment.id = experiment_id, rung = k + 1, episodes, kept = ?survivors, "early-stopping rung decided");
            self.available.notify_waiters();
            self.changed(ChangeKind::Cancelled);
            self.cancels.send_modify(|c| *c += 1);
        }
    }

    /// Cancel every unfinished job of an experiment. Running ones learn it at
    /// once from a held heartbeat, else at their next heartbeat or write.
    pub async fn cancel_experiment(&self, experiment_id: i64) -> Result<u64> {
        let exists: Option<i64> = sqlx::query_scalar("SELECT id FROM experiments WHERE id = ?")
            .bind(experiment_id)
            .fetch_optional(self.w())
            .await?;
        if exists.is_none() {
            return Err(Error::NotFound(format!("experiment {experiment_id}")));
        }
        let n = sqlx::query(
            "UPDATE jobs SET state = 'cancelled', finished_at = ?, lease_expires_at = NULL
             WHERE experiment_id = ? AND state IN ('queued', 'running')",
        )
        .bind(now_ms())
        .bind(experiment_id)
        .execute(self.w())
        .await?
        .rows_affected();
        if n > 0 {
            self.changed(ChangeKind::Cancelled);
            self.cancels.send_modify(|c| *c += 1);
        }
        Ok(n)
    }

    /// Put a failed or cancelled job back in the queue with its attempts
    /// reset; it resumes from its last checkpoint. Returns its experiment.
    pub async fn retry_job(&self, job_id: i64) -> Result<i64> {
        let mut tx = self.w().begin().await?;
        let row: Option<(i64, String)> = sqlx::query_as("SELECT experiment_id, state FROM jobs WHERE id = ?")
            .bind(job_id)
            .fetch_optional(&mut *tx)
            .await?;
        let (experiment_id, state) = row.ok_or_else(|| Error::NotFound(format!("job {job_id}")))?;
        if state != "failed" && state != "cancelled" {
            return Err(Error::Conflict(format!(
                "job {job_id} is {state}; only a failed or cancelled job can be retried"
            )));
        }
        sqlx::query(
            "UPDATE jobs SET state = 'queued', attempts = 0, error = NULL, finished_at = NULL, worker_id = NULL,
                             lease_expires_at = NULL
             WHERE id = ?",
        )
        .bind(job_id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        self.available.notify_waiters();
        self.changed(ChangeKind::Job);
        Ok(experiment_id)
    }

    // ---- reads -------------------------------------------------------------

    /// The jobs of experiments whose ids lie in `[first, last]`, in
    /// (configuration, seed) order within each, in one query; `budgets` caps
    /// each one's `episodes_done`.
    async fn jobs_between(
        &self,
        first: i64,
        last: i64,
        budgets: &std::collections::HashMap<i64, u64>,
    ) -> Result<std::collections::HashMap<i64, Vec<JobView>>> {
        let rows = sqlx::query(
            "SELECT j.id, j.experiment_id, j.config, j.seed, j.state, j.episodes_done, j.attempts, j.max_attempts, j.error,
                    r.eval_mean, r.eval_ci95, r.best_episode, j.worker_id,
                    r.best_curve_score, r.eval_episodes, r.cpu_s, r.host_cpu, r.host_simd
             FROM jobs j LEFT JOIN results r ON r.job_id = j.id
             WHERE j.experiment_id BETWEEN ? AND ? ORDER BY j.experiment_id, j.config, j.seed",
        )
        .bind(first)
        .bind(last)
        .fetch_all(self.r())
        .await?;
        let mut out: std::collections::HashMap<i64, Vec<JobView>> = Default::default();
        for j in &rows {
            let id: i64 = j.get("id");
            let experiment_id: i64 = j.get("experiment_id");
            let Some(&episodes_total) = budgets.get(&experiment_id) else { continue };
            out.entry(experiment_id).or_default().push(JobView {
                id,
                experiment_id,
                config: j.get::<i64, _>("config") as u32,
                seed: j.get::<i64, _>("seed") as u64,
                state: job_state(id, j.get("state"))?,
                episodes_done: (j.get::<i64, _>("episodes_done") as u64).min(episodes_total),
                episodes_total,
                attempts: j.get::<i64, _>("attempts") as u32,
                max_attempts: j.get::<i64, _>("max_attempts") as u32,
                error: j.get("error"),
                eval_mean: j.get("eval_mean"),
                eval_ci95: j.get("eval_ci95"),
                best_episode: j.get::<Option<i64>, _>("best_episode").map(|n| n as u64),
                worker: j.get("worker_id"),
                best_curve_score: j.get("best_curve_score"),
                eval_episodes: j.get::<Option<i64>, _>("eval_episodes").map(|n| n as u64),
                cpu_s: j.get("cpu_s"),
                host: match (j.get::<Option<String>, _>("host_cpu"), j.get::<Option<String>, _>("host_simd")) {
                    (Some(cpu), Some(simd)) => Some(rlflow_api::Host { cpu, simd }),
                    _ => None,
                },
            });
        }
        Ok(out)
    }

    async fn jobs_of(&self, experiment_id: i64, episodes_total: u64) -> Result<Vec<JobView>> {
        let budgets = [(experiment_id, episodes_total)].into_iter().collect();
        Ok(self.jobs_between(experiment_id, experiment_id, &budgets).await?.remove(&experiment_id).unwrap_or_default())
    }

    /// Experiments from their rows and their jobs (already fetched).
    fn views(
        rows: &[sqlx::sqlite::SqliteRow],
        subs: Vec<Submission>,
        mut jobs: std::collections::HashMap<i64, Vec<JobView>>,
    ) -> Vec<ExperimentView> {
        rows.iter()
            .zip(subs)
            .map(|(e, sub)| {
                let id: i64 = e.get("id");
                let jobs = jobs.remove(&id).unwrap_or_default();
                let busy = jobs.iter().any(|j| !j.state.is_finished());
                ExperimentView {
                    experiment_id: id,
                    algo: sub.spec.algo,
                    env: sub.spec.env,
                    seeds: sub.spec.seeds,
                    episodes: sub.budget,
                    overrides: sub.spec.overrides.pairs(),
                    variant: sub.spec.variant,
                    best: sub.best,
                    options: sub.spec.options.clone(),
                    state: if busy { ExperimentState::Running } else { ExperimentState::Done },
                    created_at: e.get("created_at"),
                    sweep: sub.spec.sweep.clone(),
                    configs: (0..sub.spec.configs.len()).map(|c| sub.spec.config_pairs(c)).collect(),
                    resolved: sub.spec.resolved.clone(),
                    jobs,
                }
            })
            .collect()
    }

    /// Experiments of `rows` (ascending ids) with their jobs: one more query.
    async fn experiments_of(&self, rows: &[sqlx::sqlite::SqliteRow]) -> Result<Vec<ExperimentView>> {
        let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
            return Ok(Vec::new());
        };
        let subs = rows.iter().map(|e| stored_spec(e.get("id"), e.get("spec"))).collect::<Result<Vec<_>>>()?;
        let budgets = rows.iter().zip(&subs).map(|(e, s)| (e.get::<i64, _>("id"), s.budget)).collect();
        let jobs = self.jobs_between(first.get("id"), last.get("id"), &budgets).await?;
        Ok(Self::views(rows, subs, jobs))
    }

    pub async fn experiment(&self, experiment_id: i64) -> Result<ExperimentView> {
        let e = sqlx::query("SELECT id, spec, created_at FROM experiments WHERE id = ?")
            .bind(experiment_id)
            .fetch_optional(self.r())
            .await?
            .ok_or_else(|| Error::NotFound(format!("experiment {experiment_id}")))?;
        Ok(self.experiments_of(std::slice::from_ref(&e)).await?.remove(0))
    }

    /// The checked spec an experiment was stored with (cached).
    pub async fn spec(&self, experiment_id: i64) -> Result<Arc<Submission>> {
        if let Some(sub) = self.specs.lock().expect("spec cache").get(&experiment_id) {
            return Ok(sub.clone());
        }
        let spec: Option<Option<String>> = sqlx::query_scalar("SELECT spec FROM experiments WHERE id = ?")
            .bind(experiment_id)
            .fetch_optional(self.r())
            .await?;
        let spec = spec.ok_or_else(|| Error::NotFound(format!("experiment {experiment_id}")))?;
        self.spec_of(experiment_id, spec)
    }

    /// The early-stopping decisions of an experiment: `(rung, config,
    /// episodes, score, kept)`, by rung then configuration.
    pub async fn rung_decisions(&self, experiment_id: i64) -> Result<Vec<(u32, u32, u64, Option<f64>, bool)>> {
        let rows: Vec<(i64, i64, i64, Option<f64>, bool)> = sqlx::query_as(
            "SELECT rung, config, episodes, score, kept FROM rung_decisions WHERE experiment_id = ? ORDER BY rung, config",
        )
        .bind(experiment_id)
        .fetch_all(self.r())
        .await?;
        Ok(rows.into_iter().map(|(r, c, e, s, k)| (r as u32, c as u32, e as u64, s, k)).collect())
    }

    /// Every experiment, oldest first: two queries whatever their number.
    pub async fn experiments(&self) -> Result<Vec<ExperimentView>> {
        let rows = sqlx::query("SELECT id, spec, created_at FROM experiments ORDER BY id").fetch_all(self.r()).await?;
        self.experiments_of(&rows).await
    }

    /// Up to `limit` experiments with ids above `after`, oldest first, and
    /// the cursor of the next page (`None` on the last): two queries.
    pub async fn experiments_page(&self, after: i64, limit: u32) -> Result<(Vec<ExperimentView>, Option<i64>)> {
        let mut rows = sqlx::query("SELECT id, spec, created_at FROM experiments WHERE id > ? ORDER BY id LIMIT ?")
            .bind(after)
            .bind(limit as i64 + 1)
            .fetch_all(self.r())
            .await?;
        let more = rows.len() > limit as usize;
        rows.truncate(limit as usize);
        let page = self.experiments_of(&rows).await?;
        let next = if more { page.last().map(|e| e.experiment_id) } else { None };
        Ok((page, next))
    }

    pub async fn job(&self, job_id: i64) -> Result<JobView> {
        let experiment_id: Option<(i64, i64)> = sqlx::query_as(
            "SELECT e.id, e.episodes_total FROM jobs j JOIN experiments e ON e.id = j.experiment_id WHERE j.id = ?",
        )
        .bind(job_id)
        .fetch_optional(self.r())
        .await?;
        let (experiment_id, total) = experiment_id.ok_or_else(|| Error::NotFound(format!("job {job_id}")))?;
        let jobs = self.jobs_of(experiment_id, total as u64).await?;
        jobs.into_iter().find(|j| j.id == job_id).ok_or_else(|| Error::NotFound(format!("job {job_id}")))
    }

    /// Every job's learning curve, episodes in increasing order.
    pub async fn curves(&self, experiment_id: i64) -> Result<Vec<JobCurve>> {
        let e = self.experiment(experiment_id).await?;
        let mut out = Vec::with_capacity(e.jobs.len());
        for j in &e.jobs {
            let points: Vec<(i64, Option<f64>, Option<f64>)> =
                sqlx::query_as("SELECT episode, score, eval FROM curve_points WHERE job_id = ? ORDER BY episode")
                    .bind(j.id)
                    .fetch_all(self.r())
                    .await?;
            out.push(JobCurve {
                job_id: j.id,
                config: j.config,
                seed: j.seed,
                points: points
                    .into_iter()
                    .map(|(e, s, v)| rlflow_api::CurvePoint {
                        episode: e as u64,
                        score: s.filter(|x| x.is_finite()),
                        eval: v.filter(|x| x.is_finite()),
                    })
                    .collect(),
            });
        }
        Ok(out)
    }

    /// The best agent of a succeeded job.
    pub async fn model(&self, job_id: i64) -> Result<Vec<u8>> {
        sqlx::query_scalar("SELECT model FROM results WHERE job_id = ?")
            .bind(job_id)
            .fetch_optional(self.r())
            .await?
            .ok_or_else(|| Error::NotFound(format!("model of job {job_id}")))
    }

    /// The stored checkpoint of a job, if any: `(episodes_done, bytes)`.
    pub async fn checkpoint(&self, job_id: i64) -> Result<Option<(u64, Vec<u8>)>> {
        let row: Option<(i64, Vec<u8>)> =
            sqlx::query_as("SELECT episodes_done, bytes FROM checkpoints WHERE job_id = ?")
                .bind(job_id)
                .fetch_optional(self.r())
                .await?;
        Ok(row.map(|(n, b)| (n as u64, b)))
    }

    /// Succeeded runs of `(env, algo)` from the latest experiment of
    /// `variant` that has any (a table never mixes variants). Sweeps are not
    /// Table 3's: their seeds ran different configurations.
    /// Whether a worker holds a job in `env` now (a lease that is running).
    pub async fn running_in(&self, env: EnvName) -> Result<bool> {
        let found: Option<i64> = sqlx::query_scalar(
            "SELECT 1 FROM jobs j JOIN experiments e ON e.id = j.experiment_id
             WHERE j.state = 'running' AND e.env = ? LIMIT 1",
        )
        .bind(env.as_str())
        .fetch_optional(&self.db.read)
        .await?;
        Ok(found.is_some())
    }

    pub async fn latest_scores(&self, env: EnvName, algo: Algo, variant: Variant) -> Result<Vec<RunScore>> {
        // (experiment, job, seed, eval mean, eval CI, budget, spec)
        type Row = (i64, i64, i64, f64, Option<f64>, i64, String);
        let rows: Vec<Row> = sqlx::query_as(
            "SELECT j.experiment_id, j.id, j.seed, r.eval_mean, r.eval_ci95, e.episodes_total, e.spec
             FROM jobs j JOIN results r ON r.job_id = j.id JOIN experiments e ON e.id = j.experiment_id
             WHERE j.state = 'succeeded' AND r.eval_mean IS NOT NULL AND j.experiment_id = (
                 SELECT MAX(j2.experiment_id) FROM jobs j2 JOIN experiments e2 ON e2.id = j2.experiment_id
                 WHERE j2.state = 'succeeded' AND e2.env = ? AND e2.algo = ? AND e2.variant = ?
                   AND json_extract(e2.spec, '$.sweep') IS NULL)
             ORDER BY j.seed",
        )
        .bind(env.as_str())
        .bind(algo.as_str())
        .bind(variant.as_str())
        .fetch_all(self.r())
        .await?;
        rows.into_iter()
            .map(|(experiment_id, job_id, seed, eval_mean, eval_ci95, episodes, spec)| {
                // The rule as the spec resolves it: the `best` column is
                // for SQL to compare, never read back into a rule.
                let best = ExperimentSpec::from_json(&spec)
                    .map_err(|e| Error::Corrupt(format!("experiment {experiment_id}: {e}")))?
                    .best;
                Ok(RunScore {
                    experiment_id,
                    job_id,
                    seed: seed as u64,
                    eval_mean,
                    eval_ci95,
                    episodes: episodes as u64,
                    best,
                })
            })
            .collect()
    }

    pub async fn baseline(
        &self,
        env: EnvName,
        policy: &str,
        episodes: u64,
        seed: u64,
    ) -> Result<Option<BaselineScore>> {
        let row: Option<(f64, f64, Option<f64>)> = sqlx::query_as(
            "SELECT mean, ci95, tau FROM baselines WHERE env = ? AND policy = ? AND episodes = ? AND seed = ?",
        )
        .bind(env.as_str())
        .bind(policy)
        .bind(episodes as i64)
        .bind(seed as i64)
        .fetch_optional(self.r())
        .await?;
        Ok(row.map(|(mean, ci95, tau)| BaselineScore { mean, ci95, tau }))
    }

    pub async fn store_baseline(
        &self,
        env: EnvName,
        policy: &str,
        episodes: u64,
        seed: u64,
        score: &BaselineScore,
    ) -> Result<()> {
        sqlx::query(
            "INSERT OR REPLACE INTO baselines (env, policy, tau, episodes, seed, mean, ci95) VALUES (?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(env.as_str())
        .bind(policy)
        .bind(score.tau)
        .bind(episodes as i64)
        .bind(seed as i64)
        .bind(score.mean)
        .bind(score.ci95)
        .execute(self.w())
        .await?;
        self.changed(ChangeKind::Baseline);
        Ok(())
    }
}

impl Queue {
    /// Every cached baseline.
    pub async fn baselines(&self) -> Result<Vec<rlflow_api::BaselineEntry>> {
        let rows = sqlx::query(
            "SELECT env, policy, tau, episodes, seed, mean, ci95 FROM baselines ORDER BY env, policy, episodes, seed",
        )
        .fetch_all(self.r())
        .await?;
        rows.into_iter()
            .map(|r| {
                let env: String = r.get("env");
                let env = env.parse().map_err(|_| Error::Corrupt(format!("baseline of unknown env {env:?}")))?;
                Ok(rlflow_api::BaselineEntry {
                    env,
                    policy: r.get("policy"),
                    tau: r.get("tau"),
                    episodes: r.get::<i64, _>("episodes") as u64,
                    seed: r.get::<i64, _>("seed") as u64,
                    mean: r.get("mean"),
                    ci95: r.get("ci95"),
                })
            })
            .collect()
    }

    /// Store finished experiments and baselines from a results bundle, all
    /// or nothing: each experiment with its given jobs succeeded (curves,
    /// results and models as given) and every other (configuration, seed)
    /// of it queued. A baseline already cached is kept. `experiments` are
    /// checked by the caller (`crate::import`).
    pub async fn import(
        &self,
        experiments: &[(Submission, Vec<ImportedJob>)],
        baselines: &[rlflow_api::BaselineEntry],
    ) -> Result<(Vec<i64>, u64)> {
        let now = now_ms();
        let mut tx = self.w().begin().await?;
        let mut ids = Vec::with_capacity(experiments.len());
        for (sub, jobs) in experiments {
            let e = &sub.spec;
            let experiment_id = insert_experiment(&mut tx, sub, now).await?;
            for config in 0..e.n_configs() as u32 {
                for seed in 0..e.seeds as u64 {
                    let done = jobs.iter().find(|j| j.config == config && j.seed == seed);
                    let id: i64 = sqlx::query_scalar(
                        "INSERT INTO jobs (experiment_id, config, seed, max_attempts, created_at, state,
                                           episodes_done, started_at, finished_at)
                         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
                    )
                    .bind(experiment_id)
                    .bind(config as i64)
                    .bind(seed as i64)
                    .bind(self.max_attempts as i64)
                    .bind(now)
                    .bind(if done.is_some() { "succeeded" } else { "queued" })
                    .bind(done.map_or(0, |j| j.result.episodes as i64))
                    .bind(done.map(|_| now))
                    .bind(done.map(|_| now))
                    .fetch_one(&mut *tx)
                    .await?;
                    let Some(j) = done else { continue };
                    let r = &j.result;
                    sqlx::query(
                        "INSERT INTO results (job_id, episodes, best_episode, best_curve_score, eval_mean,
                                              eval_ci95, eval_episodes, model, created_at, cpu_s, host_cpu, host_simd)
                         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    )
                    .bind(id)
                    .bind(r.episodes as i64)
                    .bind(r.best_episode as i64)
                    .bind(finite(r.best_curve_score))
                    .bind(finite(r.eval_mean))
                    .bind(finite(r.eval_ci95))
                    .bind(r.eval_episodes as i64)
                    .bind(&r.model)
                    .bind(now)
                    .bind(r.cpu_s.filter(|c| c.is_finite()))
                    .bind(r.host.as_ref().map(|h| h.cpu.as_str()))
                    .bind(r.host.as_ref().map(|h| h.simd.as_str()))
                    .execute(&mut *tx)
                    .await?;
                    for chunk in j.curve.chunks(INSERT_CHUNK) {
                        let mut q = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                            "INSERT INTO curve_points (job_id, episode, score, eval) ",
                        );
                        q.push_values(chunk, |mut b, p| {
                            b.push_bind(id).push_bind(p.episode as i64).push_bind(finite(p.score)).push_bind(p.eval);
                        });
                        q.build().execute(&mut *tx).await?;
                    }
                }
            }
            ids.push(experiment_id);
        }
        let mut stored = 0;
        for b in baselines {
            stored += sqlx::query(
                "INSERT OR IGNORE INTO baselines (env, policy, tau, episodes, seed, mean, ci95) VALUES (?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(b.env.as_str())
            .bind(&b.policy)
            .bind(b.tau)
            .bind(b.episodes as i64)
            .bind(b.seed as i64)
            .bind(b.mean)
            .bind(b.ci95)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        }
        tx.commit().await?;
        self.available.notify_waiters();
        self.changed(ChangeKind::Submitted);
        Ok((ids, stored))
    }
}

/// The `experiments` row of a checked submission (a submitted experiment's
/// and an imported one's alike); its id.
async fn insert_experiment(tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>, sub: &Submission, now: i64) -> Result<i64> {
    let e = &sub.spec;
    // The spec holds everything else (seeds, overrides, options); these
    // columns are what queries select and join on.
    Ok(sqlx::query_scalar(
        "INSERT INTO experiments (algo, env, episodes_total, created_at, spec, variant, best)
         VALUES (?, ?, ?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(e.algo.as_str())
    .bind(e.env.as_str())
    .bind(sub.budget as i64)
    .bind(now)
    .bind(e.to_json())
    .bind(e.variant.as_str())
    .bind(sub.best.to_string())
    .fetch_one(&mut **tx)
    .await?)
}

/// A succeeded job of an imported experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedJob {
    pub config: u32,
    pub seed: u64,
    pub result: JobResult,
    pub curve: Vec<CurvePoint>,
}

/// Curve points per INSERT statement (3 bound values each, well under
/// SQLite's 32766 variables).
const INSERT_CHUNK: usize = 512;

/// SQLite stores NaN as NULL: say so explicitly.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The checked spec of a stored experiment.
fn stored_spec(experiment_id: i64, json: Option<&str>) -> Result<Submission> {
    let json = json.ok_or_else(|| Error::Corrupt(format!("experiment {experiment_id} has no spec")))?;
    ExperimentSpec::from_json(json).map_err(|e| Error::Corrupt(format!("experiment {experiment_id}: {e}")))
}

/// A stored job state; anything else is a corrupt row.
fn job_state(job_id: i64, state: &str) -> Result<JobState> {
    state.parse().map_err(|e| Error::Corrupt(format!("job {job_id}: {e}")))
}

#[cfg(test)]
mod tests;
