//! The gRPC service: the worker protocol (`Queue`), behind the bearer token.
//! Users' clients (the CLI, the dashboard, scripts) speak REST: one API for
//! them, whose document is generated from the types that validate it; gRPC
//! is the workers' queue only.

use std::sync::Arc;
use std::time::Duration;

use rlflow_proto as pb;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status};
use tracing::Instrument;

use rlflow_core::spec::TrainOptions;

use crate::auth::Token;
use crate::queue::{self, CurvePoint, JobResult, Lease, Queue};

/// Longest long-poll a worker may ask for.
const MAX_LEASE_WAIT: Duration = Duration::from_secs(30);

/// Largest message accepted (checkpoints and models are blobs).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// What both services share.
#[derive(Debug, Clone)]
pub struct GrpcState {
    pub queue: Queue,
    /// Reporting options of experiments that do not set them.
    pub defaults: TrainOptions,
    /// Cancelled when the server shuts down: held calls answer at once.
    pub closing: CancellationToken,
}

impl From<queue::Error> for Status {
    fn from(e: queue::Error) -> Self {
        match e {
            queue::Error::LeaseLost { .. } | queue::Error::Conflict(_) => Status::failed_precondition(e.to_string()),
            queue::Error::Cancelled(_) => Status::aborted(e.to_string()),
            queue::Error::NotFound(_) => Status::not_found(e.to_string()),
            queue::Error::Invalid(_) => Status::invalid_argument(e.to_string()),
            queue::Error::Db(e) => {
                // Database details stay in the log.
                tracing::error!(error = %e, "database error");
                Status::internal("internal error")
            }
            e @ queue::Error::Corrupt(_) => {
                tracing::error!(error = %e, "database error");
                Status::internal("internal error")
            }
        }
    }
}

fn lease_of(lease: Option<pb::Lease>) -> Result<Lease, Status> {
    let l = lease.ok_or_else(|| Status::invalid_argument("missing lease"))?;
    Ok(Lease { job_id: l.job_id, lease_token: l.lease_token })
}

/// Reject calls without `authorization: Bearer TOKEN`.
pub fn interceptor(token: Arc<Token>) -> impl tonic::service::Interceptor + Clone {
    move |req: Request<()>| {
        let given = req.metadata().get_all("authorization").iter().map(|v| v.to_str().ok());
        if token.accepts_headers(given) {
            Ok(req)
        } else {
            Err(Status::unauthenticated("missing or wrong bearer token"))
        }
    }
}

#[derive(Debug, Clone)]
pub struct QueueService(pub GrpcState);

#[tonic::async_trait]
impl pb::queue_server::Queue for QueueService {
    async fn lease(&self, req: Request<pb::LeaseRequest>) -> Result<Response<pb::LeaseResponse>, Status> {
        let req = req.into_inner();
        let q = &self.0.queue;
        let deadline = tokio::time::Instant::now() + Duration::from_millis(req.wait_ms as u64).min(MAX_LEASE_WAIT);
        loop {
            if let Some(job) = q.lease_from(&req.worker_id, req.experiment_id).await? {
                let _span =
                    tracing::info_span!("job", job.id = job.lease.job_id, experiment.id = job.experiment_id).entered();
                tracing::info!(worker = %req.worker_id, attempt = job.attempt, "leased");
                let ttl = q.lease_ttl().as_millis() as u64;
                return Ok(Response::new(pb::LeaseResponse {
                    job: Some(pb::Job {
                        lease: Some(pb::Lease { job_id: job.lease.job_id, lease_token: job.lease.lease_token }),
                        experiment_id: job.experiment_id,
                        spec_json: serde_json::to_string(&job.spec).expect("a train spec serialises"),
                        resolution_json: serde_json::to_string(&job.resolution).expect("a resolution serialises"),
                        options: Some(pb::TrainOptions {
                            curve_every: job.options.curve_every,
                            checkpoint_every: job.options.checkpoint_every,
                            eval_episodes: job.options.eval_episodes as u64,
                            compare_rules: job.options.compare_rules,
                        }),
                        checkpoint: job
                            .checkpoint
                            .map(|(episodes_done, bytes)| pb::Checkpoint { episodes_done, bytes: bytes.into() }),
                        lease_ttl_ms: ttl,
                        attempt: job.attempt,
                    }),
                }));
            }
            let now = tokio::time::Instant::now();
            if now >= deadline {
                return Ok(Response::new(pb::LeaseResponse { job: None }));
            }
            // Submissions wake us at once; expired leases within the reaper's period.
            q.wait_available((deadline - now).min(Duration::from_millis(500))).await;
        }
    }

    async fn heartbeat(&self, req: Request<pb::HeartbeatRequest>) -> Result<Response<pb::HeartbeatResponse>, Status> {
        let req = req.into_inner();
        let lease = lease_of(req.lease)?;
        let q = &self.0.queue;
        let answer = |h: queue::Heartbeat| {
            Ok(Response::new(pb::HeartbeatResponse {
                cancel: h == queue::Heartbeat::Cancelled,
                pause: h == queue::Heartbeat::Pause,
                lease_ttl_ms: q.lease_ttl().as_millis() as u64,
            }))
        };
        // Subscribed before the lease is checked, so no cancel falls between.
        let mut cancels = q.subscribe_cancels();
        let h = q.heartbeat(lease, req.episodes_done).await?;
        if h != queue::Heartbeat::Alive {
            return answer(h);
        }
        // Held at most half a TTL, so the lease renewed above cannot expire
        // before the worker's next heartbeat.
        let hold = Duration::from_millis(req.wait_ms as u64).min(q.lease_ttl() / 2);
        let deadline = tokio::time::Instant::now() + hold;
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(deadline) => return answer(queue::Heartbeat::Alive),
                _ = self.0.closing.cancelled() => return answer(queue::Heartbeat::Alive),
                changed = cancels.changed() => {
                    if changed.is_err() {
                        return answer(queue::Heartbeat::Alive);
                    }
                    if q.is_cancelled(lease).await? {
                        return answer(queue::Heartbeat::Cancelled);
                    }
                    if q.at_rung(lease.job_id).await? {
                        return answer(queue::Heartbeat::Pause);
                    }
                }
            }
        }
    }

    async fn record(
        &self,
        req: Request<tonic::Streaming<pb::RecordRequest>>,
    ) -> Result<Response<pb::RecordResponse>, Status> {
        let mut stream = req.into_inner();
        let q = &self.0.queue;
        let mut ack = pb::RecordResponse::default();
        while let Some(msg) = stream.message().await? {
            let lease = lease_of(msg.lease)?;
            match msg.item {
                Some(pb::record_request::Item::Points(p)) => {
                    let points: Vec<CurvePoint> = p
                        .points
                        .iter()
                        .map(|p| CurvePoint { episode: p.episode, score: p.score, eval: p.eval })
                        .collect();
                    q.record_points(lease, &points).await?;
                    ack.points += points.len() as u64;
                }
                Some(pb::record_request::Item::Checkpoint(c)) => {
                    q.record_checkpoint(lease, c.episodes_done, &c.bytes).await?;
                    tracing::debug!(job.id = lease.job_id, episodes = c.episodes_done, "checkpoint stored");
                    ack.checkpoints += 1;
                }
                None => return Err(Status::invalid_argument("empty record message")),
            }
            ack.messages += 1;
        }
        Ok(Response::new(ack))
    }

    async fn report(&self, req: Request<pb::ReportRequest>) -> Result<Response<pb::ReportResponse>, Status> {
        let req = req.into_inner();
        let lease = lease_of(req.lease)?;
        let q = &self.0.queue;
        let span = tracing::info_span!("job", job.id = lease.job_id);
        async move {
            match req.outcome {
                Some(pb::report_request::Outcome::Success(s)) => {
                    let r = JobResult {
                        episodes: s.episodes,
                        best_episode: s.best_episode,
                        best_curve_score: s.best_curve_score,
                        eval_mean: s.eval_mean,
                        eval_ci95: s.eval_ci95,
                        eval_episodes: s.eval_episodes,
                        model: s.model.to_vec(),
                        cpu_s: s.cpu_s.filter(|c| c.is_finite() && *c >= 0.0),
                        host: (!s.host_cpu.is_empty() || !s.host_simd.is_empty())
                            .then(|| rlflow_api::Host { cpu: s.host_cpu.clone(), simd: s.host_simd.clone() }),
                    };
                    q.succeed(lease, &r).await?;
                    tracing::info!(eval_mean = s.eval_mean, eval_ci95 = s.eval_ci95, "succeeded");
                }
                Some(pb::report_request::Outcome::Failure(f)) => {
                    q.fail(lease, &f.message, f.retryable).await?;
                    tracing::warn!(error = %f.message, retryable = f.retryable, "failed");
                }
                Some(pb::report_request::Outcome::GiveBack(_)) => {
                    q.give_back(lease).await?;
                    tracing::info!("given back");
                }
                None => return Err(Status::invalid_argument("missing outcome")),
            }
            Ok(Response::new(pb::ReportResponse {}))
        }
        .instrument(span)
        .await
    }
}
