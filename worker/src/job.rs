//! Running one leased job: the core trains on a blocking thread and pushes
//! into a [`StreamSink`]; an uploader task streams what it pushes to the
//! server; a heartbeat task keeps the lease and hears about cancellation.
//! The server holds each heartbeat until the job is cancelled or the period
//! passes, so a cancel reaches the training thread within a round trip, and
//! the training loop asks [`StreamSink::stop_requested`] after every decision:
//! a cancel or a SIGTERM stops a run within a decision, not at its next
//! curve point.
//!
//! ```text
//!  train (blocking thread) ──sink──▶ bounded channel ──▶ uploader ──Record stream──▶ server
//!        ▲ Ok(false) = stop                                  heartbeat ──▶ server (cancel?)
//!        └──────────── Control (stop reason, episodes done) ◀──┘
//! ```
//!
//! The uploader keeps every message until the server confirms the stream
//! that carried it, and resends on failure: points are idempotent per
//! (job, episode), so nothing acknowledged is lost and nothing is duplicated.
//! The bounded channel holds training back while the server is unreachable.

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rlflow_core::env::Environment;
use rlflow_core::spec::ResolvedSpec;
use rlflow_core::train::{self, Checkpoint, CurvePoint, TrainError, TrainOptions, TrainOutcome, TrainSink};
use rlflow_proto as pb;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tonic::Code;
use tracing::Instrument;

use crate::convert::{self, CoreCheckpoint, IntoWire};
use crate::{Client, Ctx};

/// Flush the upload buffer at least this often.
const FLUSH_EVERY: Duration = Duration::from_millis(500);
/// …or when it holds this many points.
const FLUSH_POINTS: usize = 1024;
/// Points per Record message.
const POINTS_PER_MESSAGE: usize = 256;
/// Events buffered between training and the uploader.
const CHANNEL: usize = 1024;

/// Why a run stopped before its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Stop {
    Cancelled = 1,
    LeaseLost = 2,
    Shutdown = 3,
    /// The server refused what the run recorded (INVALID_ARGUMENT): no
    /// retry can change that.
    Refused = 4,
    /// The job reached an early-stopping rung: give it back until the
    /// rung is decided.
    Paused = 5,
}

/// Shared by the training thread and the job's tasks.
#[derive(Debug, Default)]
pub struct Control {
    stop: AtomicU8,
    episodes_done: AtomicU64,
    /// The server's message when it refused a record.
    refusal: std::sync::Mutex<Option<String>>,
}

impl Control {
    /// Record the first reason to stop; later ones do not replace it.
    pub fn stop(&self, why: Stop) {
        let _ = self.stop.compare_exchange(0, why as u8, Ordering::SeqCst, Ordering::SeqCst);
    }

    pub fn stopped(&self) -> Option<Stop> {
        match self.stop.load(Ordering::SeqCst) {
            1 => Some(Stop::Cancelled),
            2 => Some(Stop::LeaseLost),
            3 => Some(Stop::Shutdown),
            4 => Some(Stop::Refused),
            5 => Some(Stop::Paused),
            _ => None,
        }
    }
}

/// What the training thread pushes.
#[derive(Debug)]
enum Event {
    Point(pb::CurvePoint),
    Checkpoint(pb::Checkpoint),
}

/// The uploader is gone (the job is being abandoned).
#[derive(Debug, thiserror::Error)]
#[error("the uploader stopped")]
pub struct UploaderGone;

/// The sink the core trains into: it forwards to the uploader and says stop
/// once the job was cancelled, lost, or the worker is shutting down.
#[derive(Debug)]
pub struct StreamSink {
    tx: mpsc::Sender<Event>,
    control: Arc<Control>,
}

impl StreamSink {
    fn push(&mut self, e: Event, episodes: u64) -> Result<bool, UploaderGone> {
        self.control.episodes_done.fetch_max(episodes, Ordering::SeqCst);
        self.tx.blocking_send(e).map_err(|_| UploaderGone)?;
        Ok(self.control.stopped().is_none())
    }
}

impl TrainSink for StreamSink {
    type Error = UploaderGone;
    fn curve_point(&mut self, p: CurvePoint) -> Result<bool, UploaderGone> {
        self.push(Event::Point(p.into_wire()), p.episode)
    }
    fn checkpoint(&mut self, c: Checkpoint) -> Result<bool, UploaderGone> {
        let n = c.episodes_done;
        self.push(Event::Checkpoint(c.into_wire()), n)
    }
    fn stop_requested(&self) -> bool {
        self.control.stopped().is_some()
    }
}

fn stop_of(status: &tonic::Status) -> Option<Stop> {
    match status.code() {
        Code::FailedPrecondition => Some(Stop::LeaseLost),
        Code::Aborted => Some(Stop::Cancelled),
        Code::InvalidArgument => Some(Stop::Refused),
        _ => None,
    }
}

/// Messages not yet confirmed by the server.
#[derive(Debug, Default)]
struct Pending {
    messages: Vec<pb::RecordRequest>,
    points: usize,
    has_checkpoint: bool,
}

impl Pending {
    fn push(&mut self, lease: pb::Lease, e: Event) {
        use pb::record_request::Item;
        match e {
            Event::Point(p) => {
                self.points += 1;
                if let Some(pb::RecordRequest { item: Some(Item::Points(ps)), .. }) = self.messages.last_mut() {
                    if ps.points.len() < POINTS_PER_MESSAGE {
                        ps.points.push(p);
                        return;
                    }
                }
                self.messages.push(pb::RecordRequest {
                    lease: Some(lease),
                    item: Some(Item::Points(pb::CurvePoints { points: vec![p] })),
                });
            }
            Event::Checkpoint(c) => {
                self.has_checkpoint = true;
                self.messages.push(pb::RecordRequest { lease: Some(lease), item: Some(Item::Checkpoint(c)) });
            }
        }
    }

    fn clear(&mut self) {
        *self = Pending::default();
    }
}

/// Stream everything the run pushes to the server; returns once the run
/// ended (the channel closed) and everything was confirmed.
async fn upload(
    ctx: Arc<Ctx>,
    mut client: Client,
    lease: pb::Lease,
    mut rx: mpsc::Receiver<Event>,
    control: Arc<Control>,
) -> Result<(), Stop> {
    let mut pending = Pending::default();
    let mut closed = false;
    let mut last_flush = Instant::now();
    loop {
        if !closed {
            match tokio::time::timeout(FLUSH_EVERY, rx.recv()).await {
                Ok(Some(e)) => {
                    pending.push(lease, e);
                    while pending.points < FLUSH_POINTS {
                        match rx.try_recv() {
                            Ok(e) => pending.push(lease, e),
                            Err(_) => break,
                        }
                    }
                }
                Ok(None) => closed = true,
                Err(_) => {}
            }
        }
        let due =
            closed || pending.has_checkpoint || pending.points >= FLUSH_POINTS || last_flush.elapsed() >= FLUSH_EVERY;
        if due && !pending.messages.is_empty() {
            let mut failures = 0;
            loop {
                let stream = tokio_stream::iter(pending.messages.clone());
                match client.record(stream).await {
                    Ok(_) => break,
                    Err(s) => {
                        if let Some(why) = stop_of(&s) {
                            if why == Stop::Refused {
                                tracing::error!(error = %s.message(), "the server refused a record");
                                *control.refusal.lock().unwrap_or_else(|e| e.into_inner()) = Some(s.message().into());
                            }
                            control.stop(why);
                            return Err(why);
                        }
                        if ctx.shutdown.is_cancelled() && failures >= 3 {
                            // Shutting down with the server away: the lease
                            // will expire and the job resume from its checkpoint.
                            control.stop(Stop::Shutdown);
                            return Err(Stop::Shutdown);
                        }
                        let wait = ctx.cfg.retry.delay(failures);
                        tracing::warn!(error = %s.message(), code = ?s.code(), retry_in = ?wait, "upload failed");
                        tokio::time::sleep(wait).await;
                        failures += 1;
                    }
                }
            }
            pending.clear();
            last_flush = Instant::now();
        }
        if closed && pending.messages.is_empty() {
            return Ok(());
        }
    }
}

/// Renew the lease every `period` until `done`; hear about cancellation.
///
/// Each call asks the server to hold its answer for `period` (or until the
/// job is cancelled), so heartbeats run back to back and a cancel is heard at
/// once. A server that answers at once (an older one, or one shutting down)
/// is called again only after the rest of the period.
async fn heartbeat(
    mut client: Client,
    lease: pb::Lease,
    control: Arc<Control>,
    period: Duration,
    done: CancellationToken,
) {
    loop {
        let started = Instant::now();
        let req = pb::HeartbeatRequest {
            lease: Some(lease),
            episodes_done: control.episodes_done.load(Ordering::SeqCst),
            wait_ms: period.as_millis() as u32,
        };
        let answer = tokio::select! {
            _ = done.cancelled() => return,
            r = client.heartbeat(req) => r,
        };
        match answer {
            Ok(r) if r.get_ref().cancel => {
                tracing::info!("cancelled by the server");
                control.stop(Stop::Cancelled);
                return;
            }
            Ok(r) if r.get_ref().pause => {
                tracing::info!("paused at an early-stopping rung");
                control.stop(Stop::Paused);
                return;
            }
            Ok(_) => {}
            Err(s) => match stop_of(&s) {
                Some(why) => {
                    tracing::warn!(error = %s.message(), "lease lost");
                    control.stop(why);
                    return;
                }
                None => tracing::warn!(error = %s.message(), code = ?s.code(), "heartbeat failed; retrying"),
            },
        }
        tokio::select! {
            _ = done.cancelled() => return,
            _ = tokio::time::sleep(period.saturating_sub(started.elapsed())) => {}
        }
    }
}

/// Send a report, retrying while the server is unreachable.
async fn report(ctx: &Ctx, client: &mut Client, lease: pb::Lease, outcome: pb::report_request::Outcome) {
    let mut failures = 0;
    loop {
        let req = pb::ReportRequest { lease: Some(lease), outcome: Some(outcome.clone()) };
        match client.report(req).await {
            Ok(_) => return,
            Err(s) if stop_of(&s).is_some() => {
                tracing::warn!(error = %s.message(), "report refused");
                return;
            }
            Err(s) => {
                if ctx.shutdown.is_cancelled() && failures >= 5 {
                    tracing::error!(error = %s.message(), "giving up on the report while shutting down");
                    return;
                }
                let wait = ctx.cfg.retry.delay(failures);
                tracing::warn!(error = %s.message(), code = ?s.code(), retry_in = ?wait, "report failed");
                tokio::time::sleep(wait).await;
                failures += 1;
            }
        }
    }
}

/// A job's CPU time: the process's CPU clock from its start to its end,
/// kept only when the run started from its first episode in this attempt
/// (a resumed run's earlier attempts ran elsewhere) and no other job of the
/// process started or ran in between (with several slots busy, the clock
/// cannot tell whose time it was). A lockstep group of `jobs` seeds that
/// ran alone gives each its share, the group's time over `jobs`.
struct Alone {
    jobs: usize,
    started_jobs: u64,
    was_alone: bool,
    cpu0: Option<f64>,
}

impl Alone {
    fn start(ctx: &Ctx, jobs: usize, resumed: bool) -> Alone {
        let started_jobs = ctx.jobs_started.fetch_add(jobs as u64, Ordering::SeqCst) + jobs as u64;
        let was_alone = ctx.jobs_running.fetch_add(jobs, Ordering::SeqCst) == 0 && !resumed;
        Alone { jobs, started_jobs, was_alone, cpu0: rlflow_api::host::process_cpu_seconds() }
    }

    /// Each job's CPU seconds, if its group ran alone.
    fn finish(self, ctx: &Ctx) -> Option<f64> {
        let cpu1 = rlflow_api::host::process_cpu_seconds();
        ctx.jobs_running.fetch_sub(self.jobs, Ordering::SeqCst);
        let alone = self.was_alone && ctx.jobs_started.load(Ordering::SeqCst) == self.started_jobs;
        match (alone, self.cpu0, cpu1) {
            (true, Some(a), Some(b)) if b >= a => Some((b - a) / self.jobs as f64),
            _ => None,
        }
    }
}

/// How often a leased job's heartbeat beats: three times per lease TTL.
fn heartbeat_period(job: &pb::Job) -> Duration {
    Duration::from_millis(job.lease_ttl_ms.max(300) / 3)
}

fn failure(message: String, retryable: bool) -> pb::report_request::Outcome {
    pb::report_request::Outcome::Failure(pb::Failure { message, retryable })
}

/// Train one leased job to its end (or until it is stopped) and report.
pub async fn run(ctx: Arc<Ctx>, client: Client, job: pb::Job) {
    run_group(ctx, client, vec![job]).await
}

/// A leased job ready to train: what training takes, and the tasks that
/// keep its lease, upload its records and watch for shutdown.
struct Ready {
    lease: pb::Lease,
    span: tracing::Span,
    training: Option<Training>,
    control: Arc<Control>,
    done: CancellationToken,
    hb: tokio::task::JoinHandle<()>,
    up: tokio::task::JoinHandle<Result<(), Stop>>,
    stopper: tokio::task::JoinHandle<()>,
}

/// What the training thread takes of a job.
struct Training {
    spec: ResolvedSpec,
    env: Environment,
    resume: Option<Checkpoint>,
    opts: TrainOptions,
    sink: StreamSink,
}

/// Check a leased job, open its environment and start its tasks; a job
/// that cannot run is reported failed here.
async fn prepare(ctx: &Arc<Ctx>, client: &mut Client, lease: pb::Lease, job: pb::Job) -> Option<Ready> {
    let (spec, opts) =
        match convert::train_spec(&job).and_then(|s| Ok((s, convert::train_options(job.options.as_ref())?))) {
            Ok(s) => s,
            Err(e) => {
                report(ctx, client, lease, failure(e.to_string(), false)).await;
                return None;
            }
        };
    let spec = match convert::run(&job, &spec) {
        Ok(s) => s,
        Err(e) => {
            report(ctx, client, lease, failure(e, false)).await;
            return None;
        }
    };
    let env = match crate::envs::prepare(ctx, spec.env.clone()).await {
        Ok(env) => env,
        Err(crate::envs::PrepareError::Failed { message, retryable }) => {
            report(ctx, client, lease, failure(message, retryable)).await;
            return None;
        }
        Err(crate::envs::PrepareError::Stopped) => {
            tracing::info!("giving the job back");
            report(ctx, client, lease, pb::report_request::Outcome::GiveBack(pb::GiveBack {})).await;
            return None;
        }
    };
    let resume = job.checkpoint.clone().map(|c| CoreCheckpoint::from(c).0);
    tracing::info!(
        algo = %spec.spec.algo, env = %spec.spec.env, seed = spec.spec.seed, variant = %spec.spec.variant,
        best = %spec.best, attempt = job.attempt,
        resume_from = resume.as_ref().map(|c| c.episodes_done), "training"
    );
    let control = Arc::new(Control::default());
    control.episodes_done.store(resume.as_ref().map_or(0, |c| c.episodes_done), Ordering::SeqCst);
    let (tx, rx) = mpsc::channel(CHANNEL);
    let done = CancellationToken::new();
    let period = heartbeat_period(&job);
    let hb = tokio::spawn(heartbeat(client.clone(), lease, control.clone(), period, done.clone()).in_current_span());
    let up = tokio::spawn(upload(ctx.clone(), client.clone(), lease, rx, control.clone()).in_current_span());
    let stopper = {
        let (control, shutdown, done) = (control.clone(), ctx.shutdown.clone(), done.clone());
        tokio::spawn(async move {
            tokio::select! {
                _ = shutdown.cancelled() => control.stop(Stop::Shutdown),
                _ = done.cancelled() => {}
            }
        })
    };
    let sink = StreamSink { tx, control: control.clone() };
    Some(Ready {
        lease,
        span: tracing::Span::current(),
        training: Some(Training { spec, env, resume, opts, sink }),
        control,
        done,
        hb,
        up,
        stopper,
    })
}

/// Train leased jobs (seeds of one experiment) together on one blocking
/// thread, their flows in lockstep (`rlflow_core::lockstep`: each run's
/// results are those it gives alone), and report each. Every job keeps its
/// own lease, heartbeat, uploads, cancellation and fencing; one job that
/// stops does not stop the others.
pub async fn run_group(ctx: Arc<Ctx>, mut client: Client, jobs: Vec<pb::Job>) {
    // Preparing a job may take minutes (a record generated or downloaded
    // on first use) before its own heartbeat starts, and a group prepares
    // its jobs in turn: every lease of the group is kept alive meanwhile,
    // so that none expires while another is being prepared.
    let preparing = CancellationToken::new();
    let keepalive: Vec<_> = jobs
        .iter()
        .filter_map(|job| {
            let lease = job.lease?;
            let control = Arc::new(Control::default());
            control.episodes_done.store(job.checkpoint.as_ref().map_or(0, |c| c.episodes_done), Ordering::SeqCst);
            let period = heartbeat_period(job);
            Some(tokio::spawn(heartbeat(client.clone(), lease, control, period, preparing.clone())))
        })
        .collect();
    let mut ready = Vec::with_capacity(jobs.len());
    for job in jobs {
        let Some(lease) = job.lease else {
            tracing::error!("leased job without a lease");
            continue;
        };
        let span = tracing::info_span!("job", job.id = lease.job_id, experiment.id = job.experiment_id);
        if let Some(r) = prepare(&ctx, &mut client, lease, job).instrument(span).await {
            ready.push(r);
        }
    }
    preparing.cancel();
    for k in keepalive {
        let _ = k.await;
    }
    if ready.is_empty() {
        return;
    }
    if ready.len() > 1 {
        let ids: Vec<i64> = ready.iter().map(|r| r.lease.job_id).collect();
        tracing::info!(jobs = ?ids, "training in lockstep");
    }
    let resumed = ready.iter().any(|r| r.training.as_ref().is_some_and(|t| t.resume.is_some()));
    let started = Instant::now();
    let alone = Alone::start(&ctx, ready.len(), resumed);
    let inputs: Vec<Training> = ready.iter_mut().map(|r| r.training.take().expect("prepared once")).collect();
    let trained = tokio::task::spawn_blocking(move || {
        type Job = Box<dyn FnOnce() -> Result<TrainOutcome, TrainError<UploaderGone>>>;
        let jobs: Vec<Job> = inputs
            .into_iter()
            .map(|mut t| {
                // No span entered per run: the runs are coroutines of one
                // thread, and a span entered in one would be current in
                // the others. The sink goes with the run's end (its
                // uploader then flushes), not with the group's.
                Box::new(move || train::train(&t.spec, &t.env, t.resume.as_ref(), &t.opts, &mut t.sink)) as Job
            })
            .collect();
        rlflow_core::lockstep::run(jobs)
    })
    .await;
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_s = alone.finish(&ctx);
    let trained: Vec<Result<Result<TrainOutcome, TrainError<UploaderGone>>, String>> = match trained {
        Ok(results) => results.into_iter().map(Ok).collect(),
        Err(e) if e.is_panic() => ready.iter().map(|_| Err(format!("training panicked: {e}"))).collect(),
        Err(e) => ready.iter().map(|_| Err(format!("training did not finish: {e}"))).collect(),
    };
    for (r, result) in ready.into_iter().zip(trained) {
        let span = r.span.clone();
        finish(&ctx, &mut client, r, result, wall_s, cpu_s).instrument(span).await;
    }
}

/// Wait for a trained job's tasks and report its outcome.
async fn finish(
    ctx: &Ctx,
    client: &mut Client,
    r: Ready,
    trained: Result<Result<TrainOutcome, TrainError<UploaderGone>>, String>,
    wall_s: f64,
    cpu_s: Option<f64>,
) {
    let uploaded = r.up.await.unwrap_or(Err(Stop::LeaseLost));
    r.done.cancel();
    let _ = r.hb.await;
    let _ = r.stopper.await;
    let control = r.control;
    let outcome = match trained {
        Ok(Ok(o)) if !o.stopped && uploaded.is_ok() => {
            tracing::info!(
                episodes = o.episodes,
                eval_mean = o.eval_mean,
                eval_ci95 = o.eval_ci95,
                wall_s,
                cpu_s,
                "finished"
            );
            let host = rlflow_api::Host::this();
            pb::report_request::Outcome::Success(pb::Success {
                cpu_s,
                host_cpu: host.cpu,
                host_simd: host.simd,
                ..o.into_wire()
            })
        }
        Ok(Err(TrainError::Config(m))) => failure(format!("bad spec: {m}"), false),
        Ok(Err(TrainError::Checkpoint(m))) => failure(format!("bad checkpoint: {m}"), false),
        Err(m) => failure(m, true),
        _ => match control.stopped().or(uploaded.err()) {
            Some(Stop::Cancelled) => return tracing::info!("stopped: cancelled"),
            Some(Stop::LeaseLost) => return tracing::warn!("stopped: lease lost to another worker"),
            Some(Stop::Shutdown | Stop::Paused) if uploaded.is_ok() => {
                tracing::info!("giving the job back");
                pb::report_request::Outcome::GiveBack(pb::GiveBack {})
            }
            Some(Stop::Shutdown) => return tracing::warn!("abandoned at shutdown; its lease will expire"),
            Some(Stop::Paused) => {
                return tracing::warn!("paused, but its records did not all reach the server; its lease will expire")
            }
            Some(Stop::Refused) => {
                let why = control.refusal.lock().unwrap_or_else(|e| e.into_inner()).take().unwrap_or_default();
                failure(format!("the server refused the run's records: {why}"), false)
            }
            None => failure("training stopped without a reason".into(), true),
        },
    };
    report(ctx, client, r.lease, outcome).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lease() -> pb::Lease {
        pb::Lease { job_id: 1, lease_token: 2 }
    }

    #[test]
    fn pending_batches_points_and_keeps_checkpoints_in_order() {
        let mut p = Pending::default();
        for i in 1..=POINTS_PER_MESSAGE as u64 + 1 {
            p.push(lease(), Event::Point(pb::CurvePoint { episode: i, score: 0.0, eval: None }));
        }
        p.push(lease(), Event::Checkpoint(pb::Checkpoint { episodes_done: 300, bytes: vec![1u8].into() }));
        p.push(lease(), Event::Point(pb::CurvePoint { episode: 400, score: 0.0, eval: None }));
        assert_eq!((p.messages.len(), p.points, p.has_checkpoint), (4, POINTS_PER_MESSAGE + 2, true));
        use pb::record_request::Item;
        let kinds: Vec<usize> = p
            .messages
            .iter()
            .map(|m| match &m.item {
                Some(Item::Points(ps)) => ps.points.len(),
                _ => 0,
            })
            .collect();
        assert_eq!(kinds, [POINTS_PER_MESSAGE, 1, 0, 1]);
    }

    #[test]
    fn the_first_stop_reason_wins() {
        let c = Control::default();
        assert_eq!(c.stopped(), None);
        c.stop(Stop::Cancelled);
        c.stop(Stop::Shutdown);
        assert_eq!(c.stopped(), Some(Stop::Cancelled));
    }
}
