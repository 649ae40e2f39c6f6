//! The environment a job trains (or a baseline is evaluated) in: the
//! preset of its name, on the requested split, with its flow loaded.
//!
//! TURB needs its dataset. In-process workers share the server's data
//! directory and open (or generate) it there; a remote worker downloads the
//! server's file once, checks its sha256 against the one the server
//! announces, and keeps it in its own data directory. One mapping of the
//! file serves every job of the process.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rlflow_core::dataset;
use rlflow_core::env::{EnvConfig, EnvName, Environment, Split};
use rlflow_core::flow::turb::{self, TurbFlow};
use tokio::io::AsyncWriteExt;

/// Where a worker gets the TURB dataset when its data directory lacks it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetSource {
    /// Generate it in the data directory (in-process workers, the CLI).
    Generate,
    /// Download it from the server (remote workers).
    Server,
}

/// What to do when the TURB dataset is not in the data directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IfMissing {
    /// Generate it (minutes of simulation).
    Generate,
    /// Say so (the server's Table 3, which must answer quickly).
    Fail,
}

/// The process's TURB flow, opened once.
static TURB: Mutex<Option<TurbFlow>> = Mutex::new(None);

/// The TURB flow of `data_dir`.
pub fn turb_flow(data_dir: &Path, if_missing: IfMissing) -> Result<TurbFlow, String> {
    let mut cached = TURB.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(f) = cached.as_ref().filter(|f| f.path().starts_with(data_dir)) {
        return Ok(f.clone());
    }
    let path = turb::dataset_path(data_dir);
    if if_missing == IfMissing::Fail && !path.exists() {
        return Err(format!("no TURB dataset at {} (run `rlflow-cli flow generate turb`)", path.display()));
    }
    let f =
        turb::ensure_dataset_with(data_dir, &turb::TurbDatasetConfig::default(), &mut |line| tracing::info!("{line}"))
            .map_err(|e| e.to_string())?;
    *cached = Some(f.clone());
    Ok(f)
}

/// The preset environment `name` on `split`. TURB reads (or generates) its
/// dataset in `data_dir` (default: the core's default data directory).
pub fn environment(
    name: EnvName,
    split: Split,
    data_dir: Option<&Path>,
    if_missing: IfMissing,
) -> Result<Environment, String> {
    let mut config = EnvConfig::preset(name);
    config.set_split(split);
    match name {
        EnvName::Turb => {
            let dir = data_dir.map(Path::to_path_buf).unwrap_or_else(turb::default_data_dir);
            let flow = turb_flow(&dir, if_missing)?;
            Environment::turb(config, flow).map_err(|e| e.to_string())
        }
        _ => Environment::analytic(config).map_err(|e| e.to_string()),
    }
}

/// Download the server's TURB dataset into `data_dir` unless it is there,
/// and check its sha256. Returns the local path.
pub async fn download_turb(server: &str, token: &str, data_dir: &Path) -> Result<PathBuf, String> {
    // One download at a time per process; the others find the file.
    static DOWNLOAD: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    let _one = DOWNLOAD.lock().await;
    let path = turb::dataset_path(data_dir);
    if path.exists() {
        return Ok(path);
    }
    tokio::fs::create_dir_all(data_dir).await.map_err(|e| format!("cannot create {}: {e}", data_dir.display()))?;
    let url = format!("{}/api/v1/datasets/turb", server.trim_end_matches('/'));
    tracing::info!(%url, to = %path.display(), "downloading the TURB dataset");
    let mut resp = reqwest::Client::new()
        .get(&url)
        .bearer_auth(token)
        .send()
        .await
        .map_err(|e| format!("cannot download the TURB dataset from {url}: {e}"))?;
    if !resp.status().is_success() {
        return Err(format!("the server has no TURB dataset ({} from {url})", resp.status()));
    }
    let announced = resp
        .headers()
        .get("x-sha256")
        .and_then(|v| v.to_str().ok())
        .map(str::to_ascii_lowercase)
        .ok_or_else(|| "the server did not announce the dataset's sha256".to_string())?;
    let tmp = path.with_extension(format!("part-{}", std::process::id()));
    let mut f = tokio::fs::File::create(&tmp).await.map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    while let Some(chunk) = resp.chunk().await.map_err(|e| format!("download of {url} failed: {e}"))? {
        f.write_all(&chunk).await.map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    }
    f.flush().await.map_err(|e| e.to_string())?;
    drop(f);
    let check = tmp.clone();
    let sha = tokio::task::spawn_blocking(move || dataset::verify(&check))
        .await
        .map_err(|e| e.to_string())?
        .map_err(|e| e.to_string());
    match sha {
        Ok(sha) if sha == announced => {
            tokio::fs::rename(&tmp, &path).await.map_err(|e| format!("cannot move {}: {e}", tmp.display()))?;
            // The verified marker was written for the temporary name; the
            // next open verifies again under the final name.
            let _ = tokio::fs::remove_file(format!("{}.verified", tmp.display())).await;
            tracing::info!(sha256 = %sha, "TURB dataset downloaded and verified");
            Ok(path)
        }
        Ok(sha) => {
            let _ = tokio::fs::remove_file(&tmp).await;
            Err(format!("the downloaded TURB dataset has sha256 {sha}, but the server announced {announced}"))
        }
        Err(e) => {
            let _ = tokio::fs::remove_file(&tmp).await;
            Err(format!("the downloaded TURB dataset is damaged: {e}"))
        }
    }
}

/// The environment for a job, fetching what its flow needs first.
pub(crate) async fn prepare(ctx: &crate::Ctx, name: EnvName, split: Split) -> Result<Environment, String> {
    let data_dir = ctx.cfg.data_dir.clone().unwrap_or_else(turb::default_data_dir);
    if name == EnvName::Turb && ctx.cfg.dataset == DatasetSource::Server {
        download_turb(&ctx.cfg.server, &ctx.cfg.token, &data_dir).await?;
    }
    tokio::task::spawn_blocking(move || environment(name, split, Some(&data_dir), IfMissing::Generate))
        .await
        .map_err(|e| format!("building the {name} environment panicked: {e}"))?
}
