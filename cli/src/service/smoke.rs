//! `reproduce --smoke`: the whole pipeline in about a minute, for users' CI.
//!
//! A small TURB record (32², generated in a second) in a fresh temporary data
//! directory; an embedded server with in-process workers; every env ×
//! algorithm with two seeds on tiny budgets, through REST, the queue, gRPC
//! leases, the workers' streams and checkpoints; every curve; Table 3 with
//! its baselines and robustness columns. Each part is checked and timed, and
//! the command fails if any of them fails, naming it. The numbers it prints
//! mean nothing: the budgets are far too small to learn.

use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use rlflow_api::{Curves, ExperimentView, JobState, Overrides, SubmitRequest, SubmitResponse, Table};
use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvName, PaperEnv};
use rlflow_core::flow::turb;
use rlflow_node::ServerConfig;
use serde::Serialize;

use super::client::Client;
use super::table::{render, Format};
use super::Conn;
use crate::flow_cmd::RecordSize;
use crate::progress::Progress;

/// Seeds per cell: two, so that the robustness columns have a spread.
const SEEDS: u32 = 2;
/// Episodes of each baseline of the smoke table.
const BASELINE_EPISODES: u64 = 200;

/// A tiny budget per environment (a TURB episode is 500 decisions, TGV's 40).
fn episodes(env: EnvName) -> i64 {
    match env.learners() {
        PaperEnv::Tgv => 200,
        PaperEnv::Abc => 60,
        PaperEnv::Turb => 40,
    }
}

/// One checked part of the pipeline.
#[derive(Debug, Clone, Serialize)]
pub struct Part {
    pub part: &'static str,
    pub ok: bool,
    pub seconds: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What `reproduce --smoke --json` prints.
#[derive(Debug, Serialize)]
pub struct SmokeReport {
    pub ok: bool,
    pub wall_s: f64,
    pub parts: Vec<Part>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub table: Option<Table>,
}

/// The submissions: every (env, algorithm), two seeds, tiny budgets.
pub fn requests() -> Vec<SubmitRequest> {
    let mut out = Vec::new();
    for env in EnvName::PAPER {
        for algo in Algo::ALL {
            let mut r = SubmitRequest::new(algo, env, SEEDS);
            r.episodes = Some(episodes(env));
            // Fewer samples for the feature scaler than the paper's 10⁶:
            // the smoke run checks the plumbing, not the science.
            let mut overrides = vec!["norm_samples=20000".to_string()];
            if matches!(algo, Algo::Sac | Algo::Td3) {
                // One update per ten transitions, not ABC's and TURB's one
                // per transition: the plumbing in seconds, not minutes.
                overrides.push("updates_per_step=1".into());
            }
            r.overrides = Some(Overrides::List(overrides));
            r.curve_every = Some(10);
            r.checkpoint_every = Some(20);
            r.eval_episodes = Some(50);
            out.push(r);
        }
    }
    out
}

/// Every job succeeded with a finite score.
pub fn check_jobs(experiments: &[ExperimentView]) -> Result<()> {
    for e in experiments {
        for j in &e.jobs {
            if j.state != JobState::Succeeded {
                bail!(
                    "{} {} seed {}: {} ({})",
                    e.algo,
                    e.env,
                    j.seed,
                    j.state,
                    j.error.as_deref().unwrap_or("no error")
                );
            }
            if !j.eval_mean.is_some_and(f64::is_finite) {
                bail!("{} {} seed {}: no finite score", e.algo, e.env, j.seed);
            }
        }
        if e.jobs.len() != e.seeds as usize {
            bail!("{} {}: {} jobs for {} seeds", e.algo, e.env, e.jobs.len(), e.seeds);
        }
    }
    Ok(())
}

/// Every curve: episodes strictly increasing up to the budget, scores finite.
pub fn check_curves(e: &ExperimentView, c: &Curves) -> Result<()> {
    if c.jobs.len() != e.jobs.len() {
        bail!("{} {}: {} curves for {} jobs", e.algo, e.env, c.jobs.len(), e.jobs.len());
    }
    for j in &c.jobs {
        let last = j.points.last().map(|p| p.episode);
        if last != Some(e.episodes) || !j.points.windows(2).all(|w| w[0].episode < w[1].episode) {
            bail!("{} {} job {}: curve ends at {last:?}, not at episode {}", e.algo, e.env, j.job_id, e.episodes);
        }
        if j.points.iter().any(|p| !p.score.is_some_and(f64::is_finite)) {
            bail!("{} {} job {}: a curve point is not finite", e.algo, e.env, j.job_id);
        }
    }
    Ok(())
}

/// Every cell of Table 3 has its number; learned cells their seeds' spread.
pub fn check_table(t: &Table) -> Result<()> {
    if t.rows.len() != EnvName::PAPER.len() {
        bail!("{} rows instead of {}", t.rows.len(), EnvName::PAPER.len());
    }
    for r in &t.rows {
        for column in rlflow_api::COLUMNS {
            let c = r.cell(column).expect("a column of Table 3");
            if !c.mean.is_some_and(f64::is_finite) {
                bail!("{} {column}: no score ({})", r.env, c.note.as_deref().unwrap_or("no note"));
            }
        }
        for column in ["ppo", "a2c", "ql", "gsurf", "sac", "td3"] {
            let c = r.cell(column).expect("a learned column");
            match (c.seeds, c.spread, c.best_rule, c.iqm_ci95) {
                (Some(n), Some(s), Some(_), Some(_)) if n == SEEDS as usize && s.n == n => {}
                _ => bail!("{} {column}: the robustness over {SEEDS} seeds is missing", r.env),
            }
        }
    }
    Ok(())
}

/// Run `f` as part `name`, timing it; a failure stops the run.
async fn part<T>(
    parts: &mut Vec<Part>,
    name: &'static str,
    f: impl std::future::Future<Output = Result<T>>,
) -> Result<T> {
    let started = Instant::now();
    eprintln!("smoke: {name}…");
    let r = f.await;
    let seconds = started.elapsed().as_secs_f64();
    parts.push(Part { part: name, ok: r.is_ok(), seconds, error: r.as_ref().err().map(|e| format!("{e:#}")) });
    match &r {
        Ok(_) => eprintln!("smoke: {name} ok ({seconds:.1} s)"),
        Err(e) => eprintln!("smoke: {name} FAILED ({seconds:.1} s): {e:#}"),
    }
    r.with_context(|| format!("smoke part {name:?} failed"))
}

/// The whole smoke run; `Err` names the first part that failed.
pub async fn smoke(workers: usize, json: bool, format: Format) -> Result<()> {
    let started = Instant::now();
    let mut parts = Vec::new();
    let mut table = None;
    let outcome = run(&mut parts, &mut table, workers).await;
    let report = SmokeReport { ok: outcome.is_ok(), wall_s: started.elapsed().as_secs_f64(), parts, table };
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        if let Some(t) = &report.table {
            print!("{}", render(t, format));
        }
        for p in &report.parts {
            eprintln!("  {:<10} {:<6} {:>6.1} s", p.part, if p.ok { "ok" } else { "FAILED" }, p.seconds);
        }
        eprintln!("reproduce --smoke: {} in {:.1} s", if report.ok { "ok" } else { "FAILED" }, report.wall_s);
    }
    outcome
}

async fn run(parts: &mut Vec<Part>, table: &mut Option<Table>, workers: usize) -> Result<()> {
    let dir = tempfile::Builder::new().prefix("rlflow-smoke-").tempdir().context("a temporary data directory")?;
    let data_dir = dir.path().to_path_buf();

    let record = turb::dataset_path(&data_dir);
    part(parts, "turb", async {
        tokio::task::spawn_blocking(move || {
            let mut progress = Progress::new("generating the small TURB record", crate::progress::RECORD_UNIT, 0);
            let made = turb::generate(&record, &RecordSize::Small.config("turb"), &mut progress.turb());
            made.map(|_| ())
        })
        .await?
        .context("generating the small TURB record")
    })
    .await?;

    let node = part(parts, "server", async {
        let mut cfg = ServerConfig::new("127.0.0.1:0".parse()?, data_dir.clone());
        cfg.baseline_episodes = BASELINE_EPISODES;
        cfg.lease_ttl = Duration::from_secs(10);
        Ok(rlflow_node::start(cfg, workers).await?)
    })
    .await?;
    let client = Client::new(&Conn::local(node.url(), node.server.token.clone()))?;

    let result = async {
        let ids = part(parts, "submit", async {
            let mut ids = Vec::new();
            for r in requests() {
                let s: SubmitResponse = client.post("/api/v1/experiments", &r).await?;
                ids.push(s.experiment_id);
            }
            Ok(ids)
        })
        .await?;
        let experiments = part(parts, "train", async {
            let mut progress = Progress::new("smoke", "episodes", 0);
            let deadline = Instant::now() + Duration::from_secs(600);
            loop {
                let mut all = Vec::new();
                for &id in &ids {
                    all.push(client.get::<ExperimentView>(&format!("/api/v1/experiments/{id}")).await?);
                }
                let jobs = all.iter().flat_map(|e| &e.jobs);
                progress.set_total(jobs.clone().map(|j| j.episodes_total).sum());
                progress.set(jobs.clone().map(|j| j.episodes_done).sum());
                if jobs.clone().all(|j| j.state.is_finished()) {
                    progress.finish();
                    check_jobs(&all)?;
                    return Ok(all);
                }
                if Instant::now() > deadline {
                    bail!("jobs still running after 10 minutes");
                }
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        })
        .await?;
        part(parts, "curves", async {
            for e in &experiments {
                let c: Curves = client.get(&format!("/api/v1/experiments/{}/curves", e.experiment_id)).await?;
                check_curves(e, &c)?;
            }
            Ok(())
        })
        .await?;
        let t = part(parts, "table", async {
            let t: Table = client.get("/api/v1/table").await?;
            check_table(&t)?;
            Ok(t)
        })
        .await?;
        *table = Some(t);
        Ok(())
    }
    .await;
    let stopped = part(parts, "shutdown", async { Ok(node.shutdown().await?) }).await;
    result.and(stopped)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_api::{Cell, Row};
    use rlflow_core::spec::{BestRule, TrainOptions, Variant};
    use rlflow_core::stats::spread;

    fn table() -> Table {
        let learned = Cell {
            mean: Some(1.1),
            seeds: Some(2),
            spread: spread(&[1.0, 1.1]),
            best_rule: Some(BestRule::CurvePeak),
            iqm_ci95: Some([1.0, 1.1]),
            ..Cell::default()
        };
        let base = Cell { mean: Some(1.0), ..Cell::default() };
        let row = |env| Row {
            env,
            ppo: learned.clone(),
            a2c: learned.clone(),
            ql: learned.clone(),
            gsurf: learned.clone(),
            sac: learned.clone(),
            td3: learned.clone(),
            surf: base.clone(),
            surf_discrete: base.clone(),
            naive: base.clone(),
        };
        Table {
            variant: Variant::Paper,
            rows: EnvName::PAPER.map(row).to_vec(),
            aggregate: Default::default(),
            baseline_episodes: 10,
            bootstrap_resamples: 10,
        }
    }

    #[test]
    fn the_requests_cover_every_cell_and_are_valid() {
        let r = requests();
        assert_eq!(r.len(), EnvName::PAPER.len() * Algo::ALL.len());
        for s in &r {
            s.validate(&TrainOptions::default()).unwrap();
        }
    }

    #[test]
    fn a_missing_part_of_the_table_fails_the_smoke_run() {
        check_table(&table()).unwrap();
        let mut t = table();
        t.rows[2].a2c.mean = None;
        t.rows[2].a2c.note = Some("no succeeded run".into());
        let e = check_table(&t).unwrap_err().to_string();
        assert!(e.contains("TURB a2c") && e.contains("no succeeded run"), "{e}");
        let mut t = table();
        t.rows[0].ql.spread = None;
        assert!(check_table(&t).unwrap_err().to_string().contains("TGV ql"));
        let mut t = table();
        t.rows.pop();
        assert!(check_table(&t).is_err());
    }
}
