//! Queue benchmark: leases per second, jobs leased and reported per second,
//! and curve points ingested per second, with 8 concurrent fake workers
//! driving the gRPC API directly against a real server (SQLite file in a
//! temporary directory, loopback).
//!
//! `cargo run --profile test -p rlflow-node --example queue_bench -- [JOBS] [POINTS_PER_WORKER]`

use std::time::Instant;

use rlflow_api::SubmitRequest;
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::spec::TrainOptions;
use rlflow_proto as pb;
use rlflow_server::ServerConfig;

const WORKERS: usize = 8;
const TOKEN: &str = "queue-bench-token-0123";

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let jobs: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(2000);
    let points_per_worker: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(50_000);
    let dir = tempfile::tempdir()?;
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse()?, dir.path().to_path_buf());
    cfg.token = Some(TOKEN.into());
    let server = rlflow_server::start(cfg).await?;
    let url = server.url();
    let defaults = TrainOptions { curve_every: 1, checkpoint_every: 1000, eval_episodes: 1, compare_rules: false };
    let submit = |seeds: usize| {
        SubmitRequest { episodes: Some(1_000_000), ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, seeds as u32) }
            .validate(&defaults)
            .unwrap()
    };

    let submit_all = || async {
        let mut ids = Vec::new();
        let mut left = jobs;
        while left > 0 {
            let n = left.min(100);
            ids.push(server.queue.submit(&submit(n)).await.unwrap().0);
            left -= n;
        }
        ids
    };
    let clients: Vec<_> = (0..WORKERS).map(|_| rlflow_worker::client(&url, TOKEN, None).unwrap()).collect();

    // Phase 0: leases alone, as fast as 8 workers can take them; then the
    // jobs are cancelled, so that none of them expires into phase 1.
    let experiments = submit_all().await;
    let t = Instant::now();
    let tasks: Vec<_> = clients
        .iter()
        .cloned()
        .enumerate()
        .map(|(i, mut c)| {
            tokio::spawn(async move {
                let mut leased = 0u64;
                while let Some(_job) = c
                    .lease(pb::LeaseRequest { worker_id: format!("bench/{i}"), wait_ms: 0, experiment_id: None })
                    .await
                    .unwrap()
                    .into_inner()
                    .job
                {
                    leased += 1;
                }
                leased
            })
        })
        .collect();
    let mut leased = 0;
    for t in tasks {
        leased += t.await?;
    }
    let leases_s = t.elapsed().as_secs_f64();
    assert_eq!(leased as usize, jobs, "every job leased once");
    for id in experiments {
        server.queue.cancel_experiment(id).await?;
    }

    // Phase 1: lease + report as fast as 8 workers can.
    submit_all().await;
    let t = Instant::now();
    let tasks: Vec<_> = clients
        .iter()
        .cloned()
        .enumerate()
        .map(|(i, mut c)| {
            tokio::spawn(async move {
                let mut done = 0u64;
                loop {
                    let r = c
                        .lease(pb::LeaseRequest { worker_id: format!("bench/{i}"), wait_ms: 0, experiment_id: None })
                        .await
                        .unwrap();
                    let Some(job) = r.into_inner().job else { break };
                    let success = pb::Success {
                        episodes: 1,
                        eval_episodes: 1,
                        model: vec![0u8; 64].into(),
                        ..Default::default()
                    };
                    c.report(pb::ReportRequest {
                        lease: job.lease,
                        outcome: Some(pb::report_request::Outcome::Success(success)),
                    })
                    .await
                    .unwrap();
                    done += 1;
                }
                done
            })
        })
        .collect();
    let mut leased = 0;
    for t in tasks {
        leased += t.await?;
    }
    let lease_s = t.elapsed().as_secs_f64();
    assert_eq!(leased as usize, jobs, "every job leased once");

    // Phase 2: 8 workers each stream points for their own job, in Record
    // streams of 1024 points in messages of 256, as the real worker does.
    let (ingest_exp, _) = server.queue.submit(&submit(WORKERS)).await?;
    let mut leases = Vec::new();
    for c in clients.iter().take(WORKERS) {
        let mut c = c.clone();
        let r = c.lease(pb::LeaseRequest { worker_id: "bench".into(), wait_ms: 0, experiment_id: None }).await?;
        leases.push(r.into_inner().job.unwrap().lease.unwrap());
    }
    let t = Instant::now();
    let tasks: Vec<_> = clients
        .iter()
        .cloned()
        .zip(leases)
        .map(|(mut c, lease)| {
            tokio::spawn(async move {
                let mut episode = 0u64;
                while episode < points_per_worker {
                    let mut messages = Vec::new();
                    for _ in 0..4 {
                        let points = (0..256)
                            .map(|_| {
                                episode += 1;
                                pb::CurvePoint { episode, score: 1.0 + (episode % 7) as f64 * 0.01, eval: None }
                            })
                            .collect();
                        messages.push(pb::RecordRequest {
                            lease: Some(lease),
                            item: Some(pb::record_request::Item::Points(pb::CurvePoints { points })),
                        });
                    }
                    c.record(tokio_stream::iter(messages)).await.unwrap();
                }
                episode
            })
        })
        .collect();
    let mut points = 0;
    for t in tasks {
        points += t.await?;
    }
    let ingest_s = t.elapsed().as_secs_f64();
    let stored: i64 =
        server.queue.curves(ingest_exp).await.map(|c| c.iter().map(|j| j.points.len() as i64).sum()).unwrap_or(-1);

    let doc = serde_json::json!({
        "workers": WORKERS, "jobs": jobs, "leases_s": leases_s, "leases_per_s": jobs as f64 / leases_s,
        "lease_report_s": lease_s, "jobs_per_s": jobs as f64 / lease_s,
        "points": points, "points_stored": stored, "ingest_s": ingest_s, "points_per_s": points as f64 / ingest_s,
    });
    println!("{doc}");
    eprintln!(
        "{WORKERS} fake workers: {:.0} leases per second; {:.0} jobs leased+reported per second ({jobs} jobs in {lease_s:.2} s); \
         {:.0} curve points ingested per second ({points} points in {ingest_s:.2} s)",
        jobs as f64 / leases_s,
        jobs as f64 / lease_s,
        points as f64 / ingest_s
    );
    server.shutdown().await?;
    Ok(())
}
