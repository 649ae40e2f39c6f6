//! The environment a job trains in, built by the core's one constructor
//! (`Environment::open`), and the TURB record it needs.
//!
//! In-process workers share the server's data directory and open (or
//! generate) the record there; a remote worker downloads the server's file
//! once, checks its sha256 against the one the server announces, and keeps it
//! in its own data directory.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rlflow_core::dataset;
use rlflow_core::env::{EnvConfig, EnvError, EnvName, Environment, IfMissing};
use rlflow_core::flow::turb;
use tokio::io::AsyncWriteExt;

/// Where a worker gets the TURB dataset when its data directory lacks it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetSource {
    /// Generate it in the data directory (in-process workers).
    Generate,
    /// Download it from the server (remote workers).
    Server,
}

/// One record generation at a time per process: slots that start TURB or
/// TURB3D jobs together on a fresh data directory wait for the first one's
/// record.
static OPENING_RECORD: Mutex<()> = Mutex::new(());

/// The environment of `config`, its flow loaded from `data_dir`.
pub fn environment(config: EnvConfig, data_dir: &Path) -> Result<Environment, EnvError> {
    let recorded = matches!(config.name, EnvName::Turb | EnvName::Turb3d);
    let _one = recorded.then(|| OPENING_RECORD.lock().unwrap_or_else(|e| e.into_inner()));
    Environment::open(config, data_dir, IfMissing::Generate, &mut |p| {
        if let Some(line) = p.line {
            tracing::info!("{line}");
        }
    })
}

/// Download the server's TURB dataset into `data_dir` unless it is there,
/// and check its sha256. Returns the local path.
pub async fn download_turb(
    server: &str,
    token: &str,
    ca_file: Option<&Path>,
    data_dir: &Path,
) -> Result<PathBuf, String> {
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
    let http = match rlflow_tls::Scheme::of(server)? {
        rlflow_tls::Scheme::Http => reqwest::Client::builder(),
        rlflow_tls::Scheme::Https => {
            let tls = rlflow_tls::client_config(ca_file, &[b"http/1.1"]).map_err(|e| e.to_string())?;
            reqwest::Client::builder().tls_backend_preconfigured(tls).https_only(true)
        }
    };
    let http = http.build().map_err(|e| format!("cannot set up the HTTP client: {e}"))?;
    let mut resp = http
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
pub(crate) async fn prepare(ctx: &crate::Ctx, config: EnvConfig) -> Result<Environment, String> {
    let data_dir = rlflow_core::paths::data_dir(ctx.cfg.data_dir.as_deref());
    let name = config.name;
    if name == EnvName::Turb && ctx.cfg.dataset == DatasetSource::Server {
        download_turb(&ctx.cfg.server, &ctx.cfg.token, ctx.cfg.ca_file.as_deref(), &data_dir).await?;
    }
    tokio::task::spawn_blocking(move || environment(config, &data_dir))
        .await
        .map_err(|e| format!("building the {name} environment panicked: {e}"))?
        .map_err(|e| e.to_string())
}
