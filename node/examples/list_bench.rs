//! List benchmark: latency of `GET /api/v1/experiments` with many
//! experiments and many concurrent clients, against a real server (SQLite
//! file in a temporary directory, loopback, no workers).
//!
//! `cargo run --profile test -p rlflow-node --example list_bench -- [EXPERIMENTS] [CLIENTS] [REQUESTS_PER_CLIENT] [pages|all|table]`
//!
//! Each client asks, in turn, for the first page (`?limit=100`) and a page in
//! the middle (`?limit=100&cursor=N/2`) — with `all`, the whole list instead,
//! with `table`, `GET /api/v1/table` (each kind measured in its own run, so
//! one does not slow the other's figures); the latencies
//! of each kind are reported as p50 and p99 (milliseconds), with the size of
//! one answer.
//!
//! With `LIST_BENCH_URL=http://HOST:PORT` (and `RLFLOW_TOKEN`) the server is
//! that one, in another process, and the experiments are submitted to it
//! over REST: run the server pinned to one core and this to the other
//! (`taskset -c 0 rlflow-server …`, `taskset -c 1 …list_bench`), so that
//! the load generator does not take the server's CPU.

use std::time::Instant;

use rlflow_api::SubmitRequest;
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::spec::TrainOptions;
use rlflow_server::ServerConfig;

/// Seeds (jobs) per experiment, as in a typical submission.
const SEEDS: u32 = 3;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let experiments: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1000);
    let clients: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(32);
    let requests: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(20);
    let mode = args.next().unwrap_or_else(|| "pages".into());
    let dir = tempfile::tempdir()?;
    let http = reqwest::Client::new();
    let request = SubmitRequest { episodes: Some(10_000), ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, SEEDS) };
    let (server, url, queue_ms) = match std::env::var("LIST_BENCH_URL") {
        Ok(url) => {
            let token =
                std::env::var("RLFLOW_TOKEN").map_err(|_| anyhow::anyhow!("LIST_BENCH_URL needs RLFLOW_TOKEN"))?;
            for _ in 0..experiments {
                let r =
                    http.post(format!("{url}/api/v1/experiments")).bearer_auth(&token).json(&request).send().await?;
                anyhow::ensure!(r.status().is_success(), "submitting: {}", r.status());
            }
            (None, url, None)
        }
        Err(_) => {
            let mut cfg = ServerConfig::new("127.0.0.1:0".parse()?, dir.path().to_path_buf());
            cfg.token = Some("list-bench-token-0123".into());
            let server = rlflow_server::start(cfg).await?;
            let defaults = TrainOptions::default();
            for _ in 0..experiments {
                server.queue.submit(&request.validate(&defaults).unwrap()).await?;
            }
            // The queue alone (two queries and the specs read back), without HTTP.
            let t = Instant::now();
            for _ in 0..50 {
                server.queue.experiments_page(0, 100).await?;
            }
            let queue_ms = t.elapsed().as_secs_f64() * 1e3 / 50.0;
            eprintln!("queue: {queue_ms:.2} ms per page of 100");
            let url = server.url();
            (Some(server), url, Some(queue_ms))
        }
    };
    let kinds = match mode.as_str() {
        "all" => vec![("whole list", format!("{url}/api/v1/experiments"))],
        "table" => vec![("table", format!("{url}/api/v1/table"))],
        _ => vec![
            ("first page", format!("{url}/api/v1/experiments?limit=100")),
            ("middle page", format!("{url}/api/v1/experiments?limit=100&cursor={}", experiments / 2)),
        ],
    };
    let mut sizes = Vec::new();
    // Also the warm-up: the table's first answer computes its baselines.
    for (_, u) in &kinds {
        sizes.push(http.get(u).send().await?.bytes().await?.len());
    }
    let t = Instant::now();
    let tasks: Vec<_> = (0..clients)
        .map(|_| {
            let (http, kinds) = (http.clone(), kinds.clone());
            tokio::spawn(async move {
                let mut lat = vec![Vec::new(); kinds.len()];
                for _ in 0..requests {
                    for (k, (_, u)) in kinds.iter().enumerate() {
                        let t = Instant::now();
                        let r = http.get(u).send().await.unwrap();
                        assert!(r.status().is_success());
                        r.bytes().await.unwrap();
                        lat[k].push(t.elapsed().as_secs_f64() * 1e3);
                    }
                }
                lat
            })
        })
        .collect();
    let mut all = vec![Vec::new(); kinds.len()];
    for t in tasks {
        for (k, l) in t.await?.into_iter().enumerate() {
            all[k].extend(l);
        }
    }
    let wall_s = t.elapsed().as_secs_f64();
    let mut report = Vec::new();
    for (k, (name, _)) in kinds.iter().enumerate() {
        all[k].sort_by(f64::total_cmp);
        let (p50, p99) = (percentile(&all[k], 0.5), percentile(&all[k], 0.99));
        eprintln!("{name}: p50 {p50:.1} ms, p99 {p99:.1} ms ({} requests, {} bytes each)", all[k].len(), sizes[k]);
        report.push(serde_json::json!({"kind": name, "p50_ms": p50, "p99_ms": p99, "requests": all[k].len(), "bytes": sizes[k]}));
    }
    println!(
        "{}",
        serde_json::json!({"experiments": experiments, "seeds": SEEDS, "clients": clients, "wall_s": wall_s,
                           "queue_page_ms": queue_ms, "kinds": report})
    );
    if let Some(server) = server {
        server.shutdown().await?;
    }
    Ok(())
}
