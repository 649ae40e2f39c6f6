//! `submit`, `status`, `watch`, `cancel`: clients of the server's REST API.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::Result;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use serde_json::{json, Value};

use super::client::Client;
use super::{block_on, Conn};

/// `ql`, `a2c` or `ppo`, in any case.
pub fn algo_name(s: &str) -> Result<Algo, String> {
    s.parse().map_err(|e: rlflow_core::algo::UnknownAlgo| e.to_string())
}

#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    /// ql, a2c or ppo.
    #[arg(value_parser = algo_name)]
    pub algo: Algo,
    /// TGV, ABC or TURB.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    /// Number of seeds (one job each).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub seeds: usize,
    /// Training episodes per seed (default: the preset's budget).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub episodes: Option<usize>,
    /// Override an environment parameter or a hyperparameter.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = crate::args::key_value)]
    pub set: Vec<(String, String)>,
    /// Episodes between curve points.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub curve_every: Option<usize>,
    /// Episodes between checkpoints.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub checkpoint_every: Option<usize>,
    /// Episodes to evaluate the best agent.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub eval_episodes: Option<usize>,
    #[arg(long)]
    pub json: bool,
}

/// The request body of a submission.
pub fn submit_body(a: &SubmitArgs) -> Value {
    let mut body = json!({
        "algo": a.algo.as_str(), "env": a.env.as_str(), "seeds": a.seeds,
        "overrides": a.set.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>(),
    });
    for (key, v) in [
        ("episodes", a.episodes),
        ("curve_every", a.curve_every),
        ("checkpoint_every", a.checkpoint_every),
        ("eval_episodes", a.eval_episodes),
    ] {
        if let Some(v) = v {
            body[key] = json!(v);
        }
    }
    body
}

pub fn submit(a: SubmitArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let r = Client::new(conn).post("/api/v1/experiments", &submit_body(&a)).await?;
        if a.json {
            println!("{r}");
        } else {
            println!(
                "experiment {} submitted: {} {} × {} seeds (jobs {})",
                r["experiment_id"], a.algo, a.env, a.seeds, r["jobs"]
            );
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// One experiment (default: all of them).
    pub experiment_id: Option<i64>,
    #[arg(long)]
    pub json: bool,
}

fn print_experiment(e: &Value) {
    println!(
        "experiment {}: {} {} ({} episodes per seed) — {}",
        e["experiment_id"],
        e["algo"].as_str().unwrap_or("?"),
        e["env"].as_str().unwrap_or("?"),
        e["episodes"],
        e["state"].as_str().unwrap_or("?")
    );
    for j in e["jobs"].as_array().into_iter().flatten() {
        let eval = match (j["eval_mean"].as_f64(), j["eval_ci95"].as_f64()) {
            (Some(m), Some(c)) => format!("  Z/(vT) = {m:.3} ± {c:.3}"),
            (Some(m), None) => format!("  Z/(vT) = {m:.3}"),
            _ => String::new(),
        };
        let err = j["error"].as_str().map(|e| format!("  ({e})")).unwrap_or_default();
        println!(
            "  job {:>4} seed {:>2}  {:<9} {:>9}/{:<9} attempts {}{eval}{err}",
            j["id"],
            j["seed"],
            j["state"].as_str().unwrap_or("?"),
            j["episodes_done"],
            j["episodes_total"],
            j["attempts"]
        );
    }
}

pub fn status(a: StatusArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let c = Client::new(conn);
        let docs: Vec<Value> = match a.experiment_id {
            Some(id) => vec![c.get(&format!("/api/v1/experiments/{id}")).await?],
            None => c.get("/api/v1/experiments").await?["experiments"].as_array().cloned().unwrap_or_default(),
        };
        if a.json {
            match a.experiment_id {
                Some(_) => println!("{}", docs[0]),
                None => println!("{}", Value::Array(docs)),
            }
        } else if docs.is_empty() {
            println!("no experiments");
        } else {
            docs.iter().for_each(print_experiment);
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    pub experiment_id: i64,
    /// Seconds between polls.
    #[arg(long, default_value_t = 1.0)]
    pub every: f64,
}

fn finished(state: &str) -> bool {
    matches!(state, "succeeded" | "failed" | "cancelled")
}

/// Live progress bars, one per job, until every job has finished.
pub async fn watch_experiment(c: &Client, id: i64, every: Duration) -> Result<Value> {
    let multi = MultiProgress::new();
    let style = ProgressStyle::with_template("{prefix:>18} [{bar:40}] {pos:>8}/{len:<8} {msg}")
        .expect("valid template")
        .progress_chars("=> ");
    let mut bars: BTreeMap<i64, ProgressBar> = BTreeMap::new();
    loop {
        let e = c.get(&format!("/api/v1/experiments/{id}")).await?;
        let jobs = e["jobs"].as_array().cloned().unwrap_or_default();
        for j in &jobs {
            let job_id = j["id"].as_i64().unwrap_or(0);
            let bar = bars.entry(job_id).or_insert_with(|| {
                let b = multi.add(ProgressBar::new(j["episodes_total"].as_u64().unwrap_or(0)));
                b.set_style(style.clone());
                b.set_prefix(format!(
                    "{} {} seed {}",
                    e["algo"].as_str().unwrap_or(""),
                    e["env"].as_str().unwrap_or(""),
                    j["seed"]
                ));
                b
            });
            bar.set_position(j["episodes_done"].as_u64().unwrap_or(0));
            let state = j["state"].as_str().unwrap_or("?");
            let msg = match j["eval_mean"].as_f64() {
                Some(m) => format!("{state}  Z/(vT) = {m:.3}"),
                None => format!("{state} (attempt {})", j["attempts"]),
            };
            bar.set_message(msg);
            if finished(state) && !bar.is_finished() {
                bar.finish();
            }
        }
        if !jobs.is_empty() && jobs.iter().all(|j| finished(j["state"].as_str().unwrap_or(""))) {
            return Ok(e);
        }
        tokio::time::sleep(every).await;
    }
}

pub fn watch(a: WatchArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let every = Duration::from_secs_f64(a.every.max(0.1));
        let e = watch_experiment(&Client::new(conn), a.experiment_id, every).await?;
        let failed = e["jobs"].as_array().into_iter().flatten().filter(|j| j["state"] == "failed").count();
        if failed > 0 {
            anyhow::bail!("{failed} job(s) of experiment {} failed", a.experiment_id);
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct CancelArgs {
    pub experiment_id: i64,
    #[arg(long)]
    pub json: bool,
}

pub fn cancel(a: CancelArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let r = Client::new(conn).post(&format!("/api/v1/experiments/{}/cancel", a.experiment_id), &json!({})).await?;
        if a.json {
            println!("{r}");
        } else {
            println!("experiment {}: {} job(s) cancelled", a.experiment_id, r["cancelled_jobs"]);
        }
        Ok(())
    })
}
