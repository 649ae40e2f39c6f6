//! Results bundles: `export` writes finished experiments of a server to a
//! directory, `import` loads one into a server, `table --from` prints the
//! Table 3 of a bundle, and `zoo:ALGO/ENV[/seedN]` names a bundle's best
//! agents.
//!
//! A bundle is a directory:
//!
//! - `bundle.json`, the manifest: the format, and per experiment its spec
//!   (what the server stored at submission), the hyperparameters it was
//!   resolved to at submission (what its jobs ran), and per succeeded job its result (scores,
//!   best episode, CPU seconds, host CPU and SIMD level) with the paths and
//!   sha256 of its two files; plus the cached Table-3 baselines;
//! - `ALGO-ENV-VARIANT-EPISODES/seedS.model.json`: the best agent as a saved
//!   model (`rlflow_core::model`), loadable by `eval model:PATH`;
//! - `…/seedS.curve.csv`: the learning curve (`episode,score,eval`), every
//!   point up to [`CURVE_FULL_UNTIL`] episodes (the paper's Fig. 4 range),
//!   then every point at a multiple of [`CURVE_THIN_EVERY`], every point
//!   that carries an evaluation, and the last point.
//!
//! Every file is checked against its sha256 before anything is imported,
//! and the server checks every value again (`POST /api/v1/import`), so a
//! corrupted or foreign bundle is refused whole and changes nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use rlflow_api::{
    BaselineList, CurvePoint, Curves, ExperimentSpec, ExperimentView, Host, ImportExperiment, ImportJob, ImportRequest,
    ImportResponse, JobState, Table, BUNDLE_FORMAT,
};
use rlflow_core::overrides::Overrides;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::client::Client;
use super::{block_on, Conn};

/// Curve points kept at full resolution: the paper's learning curves show
/// the first 10⁵ episodes.
pub const CURVE_FULL_UNTIL: u64 = 100_000;
/// Past [`CURVE_FULL_UNTIL`], one point per this many episodes.
pub const CURVE_THIN_EVERY: u64 = 1000;
/// The manifest's file name.
pub const MANIFEST: &str = "bundle.json";

/// The manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    /// The rlflow version that wrote it.
    pub written_by: String,
    pub experiments: Vec<BundledExperiment>,
    pub baselines: Vec<rlflow_api::BaselineEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundledExperiment {
    /// The spec as the server stored it.
    pub spec: ExperimentSpec,
    /// Its directory in the bundle.
    pub dir: String,
    /// The hyperparameters of configuration 0 as the server resolved them
    /// at submission (the values that produced the runs; from a server
    /// that does not report them, as the exporting build resolves them).
    pub resolved: serde_json::Value,
    pub jobs: Vec<BundledJob>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundledJob {
    pub config: u32,
    pub seed: u64,
    pub episodes: u64,
    pub best_episode: u64,
    pub best_curve_score: Option<f64>,
    pub eval_mean: f64,
    pub eval_ci95: Option<f64>,
    pub eval_episodes: u64,
    pub cpu_s: Option<f64>,
    pub host: Option<Host>,
    pub model: String,
    pub model_sha256: String,
    pub curve: String,
    pub curve_sha256: String,
    /// Points of the curve on the server, before thinning.
    pub curve_points: usize,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The experiments to export (their succeeded jobs).
    #[arg(required = true)]
    pub ids: Vec<i64>,
    /// The bundle directory (created; an existing bundle there is added to,
    /// and the seeds of a cell it holds already join that cell).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The bundle directory.
    pub dir: PathBuf,
    #[arg(long)]
    pub json: bool,
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The points a bundle keeps (see the module docs).
pub fn thin(points: &[CurvePoint]) -> Vec<CurvePoint> {
    let last = points.last().map(|p| p.episode);
    points
        .iter()
        .filter(|p| {
            p.episode <= CURVE_FULL_UNTIL
                || p.episode % CURVE_THIN_EVERY == 0
                || p.eval.is_some()
                || Some(p.episode) == last
        })
        .copied()
        .collect()
}

fn curve_csv(points: &[CurvePoint]) -> String {
    let mut out = String::from("episode,score,eval\n");
    let num = |x: Option<f64>| x.map(|v| format!("{v:?}")).unwrap_or_default();
    for p in points {
        out.push_str(&format!("{},{},{}\n", p.episode, num(p.score), num(p.eval)));
    }
    out
}

/// A bundle's `seedS.curve.csv` (its header checked, every number parsed).
pub fn read_curve_csv(text: &str) -> Result<Vec<CurvePoint>> {
    let mut lines = text.lines();
    if lines.next() != Some("episode,score,eval") {
        bail!("not a curve file (expected the header episode,score,eval)");
    }
    lines
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |s: &str| -> Result<Option<f64>> {
                if s.is_empty() {
                    Ok(None)
                } else {
                    Ok(Some(s.parse().with_context(|| format!("line {}: {s:?} is not a number", i + 2))?))
                }
            };
            if f.len() != 3 {
                bail!("line {}: expected 3 fields, found {}", i + 2, f.len());
            }
            Ok(CurvePoint {
                episode: f[0].parse().with_context(|| format!("line {}: bad episode {:?}", i + 2, f[0]))?,
                score: num(f[1])?,
                eval: num(f[2])?,
            })
        })
        .collect()
}

/// The spec a server stored for `e` (its budget and rule as resolved).
fn spec_of(e: &ExperimentView) -> Result<ExperimentSpec> {
    let typed = |pairs: &[(String, String)]| {
        Overrides::parse(e.algo, pairs.iter().map(|(k, v)| (k, v)))
            .with_context(|| format!("experiment {}: its overrides do not read back", e.experiment_id))
    };
    Ok(ExperimentSpec {
        algo: e.algo,
        env: e.env,
        seeds: e.seeds,
        episodes: Some(e.episodes),
        overrides: typed(&e.overrides)?,
        variant: e.variant,
        best: Some(e.best),
        options: e.options.clone(),
        sweep: e.sweep.clone(),
        configs: e.configs.iter().map(|c| typed(c)).collect::<Result<_>>()?,
        // Resolved when the importing server checks it.
        resolved: Vec::new(),
    })
}

/// The hyperparameters the experiment's jobs ran: those the server stored
/// when it was submitted (its first configuration's), or, from a server
/// that does not report them, the spec resolved by this build.
fn resolved_of(e: &ExperimentView, spec: &ExperimentSpec) -> serde_json::Value {
    let algo = match e.resolved.first() {
        Some(r) => Some(r.algo.clone()),
        None => spec.train_spec(0, 0).resolve().ok().map(|r| r.algo),
    };
    algo.and_then(|a| serde_json::to_value(&a).ok()).unwrap_or(serde_json::Value::Null)
}

/// Read and check a bundle: the manifest, then every file against its sha256.
pub fn read(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let m: Manifest =
        serde_json::from_str(&text).with_context(|| format!("{} is not an rlflow bundle manifest", path.display()))?;
    if m.format != BUNDLE_FORMAT {
        bail!("{}: bundle format {} is not one this build reads (expected {BUNDLE_FORMAT})", path.display(), m.format);
    }
    for e in &m.experiments {
        for j in &e.jobs {
            for (file, sum) in [(&j.model, &j.model_sha256), (&j.curve, &j.curve_sha256)] {
                if file.contains("..") || Path::new(file).is_absolute() {
                    bail!("{}: file {file:?} lies outside the bundle", path.display());
                }
                let p = dir.join(file);
                let bytes = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
                if &sha256_hex(&bytes) != sum {
                    bail!("{} does not match its sha256 in the manifest (corrupted or changed)", p.display());
                }
            }
        }
    }
    Ok(m)
}

/// The import requests of a bundle: one per experiment (the baselines with the first).
fn requests(dir: &Path, m: &Manifest) -> Result<Vec<ImportRequest>> {
    let mut out = Vec::new();
    for (i, e) in m.experiments.iter().enumerate() {
        let mut jobs = Vec::new();
        for j in &e.jobs {
            let model = std::fs::read_to_string(dir.join(&j.model))
                .with_context(|| format!("model {} is not text", j.model))?;
            let curve = read_curve_csv(&std::fs::read_to_string(dir.join(&j.curve))?)
                .with_context(|| format!("curve {}", j.curve))?;
            jobs.push(ImportJob {
                config: j.config,
                seed: j.seed,
                episodes: j.episodes,
                best_episode: j.best_episode,
                best_curve_score: j.best_curve_score,
                eval_mean: j.eval_mean,
                eval_ci95: j.eval_ci95,
                eval_episodes: j.eval_episodes,
                cpu_s: j.cpu_s,
                host: j.host.clone(),
                model,
                curve,
            });
        }
        out.push(ImportRequest {
            format: BUNDLE_FORMAT,
            experiments: vec![ImportExperiment { spec: serde_json::to_value(&e.spec)?, jobs }],
            baselines: if i == 0 { m.baselines.clone() } else { Vec::new() },
        });
    }
    if out.is_empty() {
        out.push(ImportRequest { format: BUNDLE_FORMAT, experiments: Vec::new(), baselines: m.baselines.clone() });
    }
    Ok(out)
}

/// Load a checked bundle into the server behind `client`; the new experiment ids.
pub async fn import_into(client: &Client, dir: &Path) -> Result<(Vec<i64>, u64)> {
    let m = read(dir)?;
    let mut ids = Vec::new();
    let mut baselines = 0;
    for r in requests(dir, &m)? {
        let answer: ImportResponse = client.post("/api/v1/import", &r).await?;
        ids.extend(answer.experiment_ids);
        baselines += answer.baselines;
    }
    Ok((ids, baselines))
}

pub fn export(a: ExportArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let client = Client::new(conn)?;
        std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
        let mut m = if a.out.join(MANIFEST).exists() {
            read(&a.out)?
        } else {
            Manifest {
                format: BUNDLE_FORMAT,
                written_by: format!("rlflow {}", env!("CARGO_PKG_VERSION")),
                experiments: Vec::new(),
                baselines: Vec::new(),
            }
        };
        for &id in &a.ids {
            let e: ExperimentView = client.get(&format!("/api/v1/experiments/{id}")).await?;
            let spec = spec_of(&e)?;
            let curves: Curves = client.get(&format!("/api/v1/experiments/{id}/curves")).await?;
            let resolved = resolved_of(&e, &spec);
            // The same cell exported before (some of its seeds, from this
            // server or another): its seeds are added to that entry, so a
            // cell run over several machines or days is one experiment.
            let earlier = m.experiments.iter().position(|x| x.spec == spec && x.resolved == resolved);
            let dir = match earlier {
                Some(i) => m.experiments[i].dir.clone(),
                None => {
                    let mut dir = format!("{}-{}-{}-{}", e.algo, e.env, e.variant, e.episodes);
                    let mut k = 2;
                    while m.experiments.iter().any(|x| x.dir == dir) {
                        dir = format!("{}-{}-{}-{}-{k}", e.algo, e.env, e.variant, e.episodes);
                        k += 1;
                    }
                    dir
                }
            };
            std::fs::create_dir_all(a.out.join(&dir))?;
            let mut jobs = Vec::new();
            let before: &[BundledJob] = earlier.map_or(&[], |i| &m.experiments[i].jobs);
            for j in e.jobs.iter().filter(|j| j.state == JobState::Succeeded) {
                let model = client.get_bytes(&format!("/api/v1/jobs/{}/model", j.id)).await?;
                if let Some(b) = before.iter().find(|b| (b.config, b.seed) == (j.config, j.seed)) {
                    // Runs are reproducible: the same seed of the same cell
                    // gives the same agent, so a different one is refused
                    // rather than replacing what the bundle holds.
                    if b.model_sha256 != sha256_hex(&model) {
                        bail!(
                            "{dir}: config {} seed {} is in the bundle with a different model \
                             (sha256 {}); remove it from {MANIFEST} to replace it",
                            j.config,
                            j.seed,
                            b.model_sha256
                        );
                    }
                    continue;
                }
                let points = curves.jobs.iter().find(|c| c.job_id == j.id).map(|c| c.points.as_slice()).unwrap_or(&[]);
                let stem = if spec.n_configs() > 1 {
                    format!("{dir}/config{}-seed{}", j.config, j.seed)
                } else {
                    format!("{dir}/seed{}", j.seed)
                };
                let csv = curve_csv(&thin(points));
                let (model_file, curve_file) = (format!("{stem}.model.json"), format!("{stem}.curve.csv"));
                std::fs::write(a.out.join(&model_file), &model)?;
                std::fs::write(a.out.join(&curve_file), &csv)?;
                let (Some(eval_mean), Some(best_episode)) = (j.eval_mean, j.best_episode) else {
                    bail!("job {} succeeded without a result", j.id);
                };
                jobs.push(BundledJob {
                    config: j.config,
                    seed: j.seed,
                    episodes: j.episodes_done,
                    best_episode,
                    best_curve_score: j.best_curve_score,
                    eval_mean,
                    eval_ci95: j.eval_ci95,
                    eval_episodes: j.eval_episodes.unwrap_or(spec.options.eval_episodes as u64),
                    cpu_s: j.cpu_s,
                    host: j.host.clone(),
                    model_sha256: sha256_hex(&model),
                    model: model_file,
                    curve_sha256: sha256_hex(csv.as_bytes()),
                    curve: curve_file,
                    curve_points: points.len(),
                });
            }
            eprintln!("experiment {id}: {} {} ({} succeeded jobs new) → {dir}", e.algo, e.env, jobs.len());
            match earlier {
                Some(i) => {
                    let x = &mut m.experiments[i];
                    x.jobs.extend(jobs);
                    x.jobs.sort_by_key(|j| (j.config, j.seed));
                }
                None => m.experiments.push(BundledExperiment { resolved, spec, dir, jobs }),
            }
        }
        let baselines: BaselineList = client.get("/api/v1/baselines").await?;
        for b in baselines.baselines {
            if !m
                .baselines
                .iter()
                .any(|x| (x.env, &x.policy, x.episodes, x.seed) == (b.env, &b.policy, b.episodes, b.seed))
            {
                m.baselines.push(b);
            }
        }
        std::fs::write(a.out.join(MANIFEST), serde_json::to_string_pretty(&m)? + "\n")?;
        let bytes = dir_size(&a.out);
        if a.json {
            println!(
                "{}",
                serde_json::json!({"path": a.out.display().to_string(), "experiments": m.experiments.len(), "bytes": bytes})
            );
        } else {
            println!("{}: {} experiments, {:.1} MB", a.out.display(), m.experiments.len(), bytes as f64 / 1e6);
        }
        Ok(())
    })
}

fn dir_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| match e.metadata() {
            Ok(md) if md.is_dir() => dir_size(&e.path()),
            Ok(md) => md.len(),
            Err(_) => 0,
        })
        .sum()
}

pub fn import(a: ImportArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let client = Client::new(conn)?;
        let (ids, baselines) =
            import_into(&client, &a.dir).await.with_context(|| format!("importing {}", a.dir.display()))?;
        if a.json {
            println!("{}", serde_json::json!({"experiment_ids": ids, "baselines": baselines}));
        } else {
            println!(
                "imported {} experiments ({}) and {baselines} baselines",
                ids.len(),
                ids.iter().map(i64::to_string).collect::<Vec<_>>().join(" ")
            );
        }
        Ok(())
    })
}

/// Table 3 of a bundle: the bundle imported into an embedded server on a
/// temporary database (no workers), whose table is the same function of the
/// same rows as any server's.
pub async fn table_from(dir: &Path, variant: rlflow_core::spec::Variant) -> Result<Table> {
    let m = read(dir)?;
    let tmp = tempfile::tempdir()?;
    let mut cfg = rlflow_node::ServerConfig::new("127.0.0.1:0".parse()?, tmp.path().to_path_buf());
    cfg.token = Some("embedded-bundle-table-token".into());
    // The bundle's baselines are found under their own episode count; a
    // bundle without them gets none computed (the embedded server has no
    // TURB record), which the table says.
    if let Some(b) = m.baselines.first() {
        cfg.baseline_episodes = b.episodes;
    }
    let node = rlflow_node::start(cfg, 0).await?;
    let client = Client::new(&Conn::local(node.url(), node.server.token.clone()))?;
    let result = async {
        import_into(&client, dir).await?;
        client.get::<Table>(&format!("/api/v1/table?variant={variant}")).await
    }
    .await;
    node.shutdown().await?;
    result
}

/// A `zoo:ALGO/ENV[/seedN]` reference: the saved model of that cell's best
/// seed (or of seed N) in the bundle at [`zoo_dir`].
pub fn zoo_model(reference: &str) -> Result<(PathBuf, BundledJob, ExperimentSpec)> {
    let rest = reference.strip_prefix("zoo:").unwrap_or(reference);
    let parts: Vec<&str> = rest.split('/').collect();
    let (algo, env, seed) = match parts.as_slice() {
        [a, e] => (*a, *e, None),
        [a, e, s] => {
            let n = s
                .strip_prefix("seed")
                .and_then(|n| n.parse::<u64>().ok())
                .with_context(|| format!("bad zoo seed {s:?} (expected seedN, e.g. seed5)"))?;
            (*a, *e, Some(n))
        }
        _ => bail!("bad zoo reference {reference:?} (expected zoo:ALGO/ENV or zoo:ALGO/ENV/seedN, e.g. zoo:ppo/TGV)"),
    };
    let algo: rlflow_core::algo::Algo =
        algo.parse().map_err(|e: rlflow_core::algo::UnknownAlgo| anyhow::anyhow!("{e}"))?;
    let env: rlflow_core::env::EnvName = env.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    let dir = zoo_dir()?;
    let m = read(&dir)?;
    let cells = zoo_cells(&m);
    let Some(e) = cells.get(&(algo.as_str().to_string(), env.as_str().to_string())) else {
        bail!(
            "the zoo ({}) has no {algo} {env} agent (it has: {})",
            dir.display(),
            cells.keys().map(|(a, e)| format!("{a}/{e}")).collect::<Vec<_>>().join(", ")
        );
    };
    let job = match seed {
        None => e.jobs.iter().max_by(|a, b| a.eval_mean.total_cmp(&b.eval_mean)),
        Some(s) => e.jobs.iter().find(|j| j.seed == s && j.config == 0),
    }
    .with_context(|| format!("the zoo's {algo} {env} cell has no seed {}", seed.unwrap_or(0)))?;
    Ok((dir.join(&job.model), job.clone(), e.spec.clone()))
}

/// Per (algo, env) the zoo's cell: the paper variant's experiment with the
/// largest budget (the latest of equals).
pub fn zoo_cells(m: &Manifest) -> BTreeMap<(String, String), &BundledExperiment> {
    let mut cells: BTreeMap<(String, String), &BundledExperiment> = BTreeMap::new();
    for e in m.experiments.iter().filter(|e| e.spec.variant == rlflow_core::spec::Variant::Paper && !e.jobs.is_empty())
    {
        let key = (e.spec.algo.as_str().to_string(), e.spec.env.as_str().to_string());
        let better = cells.get(&key).is_none_or(|old| e.spec.episodes >= old.spec.episodes);
        if better {
            cells.insert(key, e);
        }
    }
    cells
}

/// Where the zoo is: `RLFLOW_ZOO`, else `docs/results` of the checkout the
/// command runs in (looked for from the current directory up, then from the
/// executable's directory up).
pub fn zoo_dir() -> Result<PathBuf> {
    if let Some(d) = std::env::var_os("RLFLOW_ZOO").filter(|d| !d.is_empty()) {
        return Ok(PathBuf::from(d));
    }
    let mut starts = vec![std::env::current_dir()?];
    if let Some(exe) = std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf)) {
        starts.push(exe);
    }
    for start in starts {
        for d in start.ancestors() {
            let candidate = d.join("docs").join("results");
            if candidate.join(MANIFEST).is_file() {
                return Ok(candidate);
            }
        }
    }
    bail!("no zoo found: set RLFLOW_ZOO to a bundle directory, or run inside an rlflow checkout (docs/results)")
}

#[derive(Debug, Args)]
pub struct ZooArgs {
    #[command(subcommand)]
    pub command: ZooCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum ZooCommand {
    /// Every cell's agents: the best seed, its score, budget and rule.
    List {
        #[arg(long)]
        json: bool,
    },
}

pub fn zoo(a: ZooArgs) -> Result<()> {
    match a.command {
        ZooCommand::List { json } => {
            let dir = zoo_dir()?;
            let m = read(&dir)?;
            let cells = zoo_cells(&m);
            let rows: Vec<serde_json::Value> = cells
                .iter()
                .map(|((algo, env), e)| {
                    let best = e.jobs.iter().max_by(|a, b| a.eval_mean.total_cmp(&b.eval_mean)).expect("cells have jobs");
                    serde_json::json!({
                        "name": format!("zoo:{algo}/{env}"), "algo": algo, "env": env, "seeds": e.jobs.iter().map(|j| j.seed).collect::<Vec<_>>(),
                        "best_seed": best.seed, "eval_mean": best.eval_mean, "eval_ci95": best.eval_ci95,
                        "episodes": e.spec.episodes, "best": e.spec.best.map(|b| b.to_string()), "model": dir.join(&best.model).display().to_string(),
                    })
                })
                .collect();
            if json {
                println!("{}", serde_json::json!({"zoo": dir.display().to_string(), "agents": rows}));
            } else {
                println!("zoo at {}", dir.display());
                for r in rows {
                    println!(
                        "{:<16} best seed {:>2}: {:.3} ± {:.3}  ({} episodes, {}, seeds {})",
                        r["name"].as_str().unwrap_or(""),
                        r["best_seed"],
                        r["eval_mean"].as_f64().unwrap_or(f64::NAN),
                        r["eval_ci95"].as_f64().unwrap_or(f64::NAN),
                        r["episodes"],
                        r["best"].as_str().unwrap_or(""),
                        r["seeds"].as_array().map_or(0, Vec::len)
                    );
                }
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_the_first_hundred_thousand_episodes_evaluations_and_the_end() {
        let points: Vec<CurvePoint> = (1..=3000)
            .map(|k| CurvePoint { episode: k * 100, score: Some(k as f64), eval: (k % 700 == 0).then_some(1.0) })
            .collect();
        let kept = thin(&points);
        assert!(kept.iter().filter(|p| p.episode <= CURVE_FULL_UNTIL).count() == 1000);
        assert!(kept.iter().all(|p| p.episode <= CURVE_FULL_UNTIL || p.episode % 1000 == 0 || p.eval.is_some()));
        assert!(kept.iter().any(|p| p.episode == 2100 * 100), "the evaluation at 210,000 is kept");
        assert_eq!(kept.last().unwrap().episode, 300_000);
        let back = read_curve_csv(&curve_csv(&kept)).unwrap();
        assert_eq!(back, kept, "the CSV reads back bit for bit");
    }

    #[test]
    fn bad_curve_files_and_zoo_names_are_refused_with_what_is_allowed() {
        assert!(read_curve_csv("x\n1,2,3\n").unwrap_err().to_string().contains("header"));
        let e = read_curve_csv("episode,score,eval\n10,abc,\n").unwrap_err();
        assert!(format!("{e:#}").contains("\"abc\""), "{e:#}");
        let e = zoo_model("zoo:ppo").unwrap_err().to_string();
        assert!(e.contains("zoo:ALGO/ENV"), "{e}");
        let e = zoo_model("zoo:ppo/TGV/five").unwrap_err().to_string();
        assert!(e.contains("seedN"), "{e}");
    }
}
