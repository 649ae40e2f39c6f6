//! The environment a job trains in, built by the core's one constructor
//! (`Environment::open`), and the TURB record it needs.
//!
//! In-process workers share the server's data directory and open (or
//! generate) the record there; a remote worker downloads the server's file
//! once, checks its sha256 against the one the server announces, and keeps it
//! in its own data directory. A server that has no record generates it when
//! a worker holding a TURB job asks (its record is the one every worker
//! trains on; another machine's generation could differ in its last bits,
//! docs/turb.md) and answers 503 with `Retry-After` meanwhile: the worker
//! waits, its leases kept alive, and asks again.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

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

/// One record generation at a time per process: slots that start jobs of a
/// recorded flow (TURB, TURB2D, TURB3D) together on a fresh data directory
/// wait for the first one's record instead of each making it.
static OPENING_RECORD: Mutex<()> = Mutex::new(());

/// The environment of `config`, its flow loaded from `data_dir`.
pub fn environment(config: EnvConfig, data_dir: &Path) -> Result<Environment, EnvError> {
    let recorded = config.name.is_recorded();
    let _one = recorded.then(|| OPENING_RECORD.lock().unwrap_or_else(|e| e.into_inner()));
    Environment::open(config, data_dir, IfMissing::Generate, &mut |p| {
        if let Some(line) = p.line {
            tracing::info!("{line}");
        }
    })
}

/// Why a download of the server's record failed.
#[derive(Debug, thiserror::Error)]
pub enum DownloadError {
    /// The transfer broke off or the server answered with an error: another
    /// attempt may succeed.
    #[error("{0}")]
    Transfer(String),
    /// What arrived is damaged or is not what the server announced.
    #[error("{0}")]
    Bad(String),
    /// The server is generating its record: ask again after `retry_after`.
    #[error("{message}")]
    Generating { message: String, retry_after: Duration },
}

/// The longest wait between two requests for a record being generated,
/// whatever `Retry-After` says.
const MAX_RECORD_WAIT: Duration = Duration::from_secs(60);

/// Download the server's TURB dataset into `data_dir` unless it is there,
/// and check its sha256. Returns the local path, or `None` when the server
/// has no record (it answered 404).
pub async fn download_turb(
    server: &str,
    token: &str,
    ca_file: Option<&Path>,
    data_dir: &Path,
) -> Result<Option<PathBuf>, DownloadError> {
    use DownloadError::{Bad, Transfer};
    // One download at a time per process; the others find the file.
    static DOWNLOAD: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    let _one = DOWNLOAD.lock().await;
    let path = turb::dataset_path(data_dir);
    if path.exists() {
        return Ok(Some(path));
    }
    tokio::fs::create_dir_all(data_dir).await.map_err(|e| Bad(format!("cannot create {}: {e}", data_dir.display())))?;
    let url = format!("{}/api/v1/datasets/turb", server.trim_end_matches('/'));
    tracing::info!(%url, to = %path.display(), "downloading the TURB dataset");
    let http = match rlflow_tls::Scheme::of(server).map_err(Bad)? {
        rlflow_tls::Scheme::Http => reqwest::Client::builder(),
        rlflow_tls::Scheme::Https => {
            let tls = rlflow_tls::client_config(ca_file, &[b"http/1.1"]).map_err(|e| Bad(e.to_string()))?;
            reqwest::Client::builder().tls_backend_preconfigured(tls).https_only(true)
        }
    };
    let http = http.build().map_err(|e| Bad(format!("cannot set up the HTTP client: {e}")))?;
    let mut resp = http
        .get(&url)
        .bearer_auth(token)
        .send()
        .await
        .map_err(|e| Transfer(format!("cannot download the TURB dataset from {url}: {e}")))?;
    if resp.status() == reqwest::StatusCode::NOT_FOUND {
        return Ok(None);
    }
    if resp.status() == reqwest::StatusCode::SERVICE_UNAVAILABLE {
        if let Some(secs) = resp.headers().get(reqwest::header::RETRY_AFTER).and_then(|v| v.to_str().ok()?.parse().ok())
        {
            let message = resp.text().await.unwrap_or_default();
            return Err(DownloadError::Generating { message, retry_after: Duration::from_secs(secs) });
        }
    }
    if !resp.status().is_success() {
        return Err(Transfer(format!("the server did not send its TURB dataset ({} from {url})", resp.status())));
    }
    let announced = resp
        .headers()
        .get("x-sha256")
        .and_then(|v| v.to_str().ok())
        .map(str::to_ascii_lowercase)
        .ok_or_else(|| Bad("the server did not announce the dataset's sha256".to_string()))?;
    let tmp = path.with_extension(format!("part-{}", std::process::id()));
    let mut f = tokio::fs::File::create(&tmp).await.map_err(|e| Bad(format!("cannot write {}: {e}", tmp.display())))?;
    while let Some(chunk) = resp.chunk().await.map_err(|e| Transfer(format!("download of {url} failed: {e}")))? {
        f.write_all(&chunk).await.map_err(|e| Bad(format!("cannot write {}: {e}", tmp.display())))?;
    }
    f.flush().await.map_err(|e| Bad(e.to_string()))?;
    drop(f);
    let check = tmp.clone();
    let sha = tokio::task::spawn_blocking(move || dataset::verify(&check))
        .await
        .map_err(|e| Bad(e.to_string()))?
        .map_err(|e| e.to_string());
    match sha {
        Ok(sha) if sha == announced => {
            tokio::fs::rename(&tmp, &path).await.map_err(|e| Bad(format!("cannot move {}: {e}", tmp.display())))?;
            // The verified marker was written for the temporary name; the
            // next open verifies again under the final name.
            let _ = tokio::fs::remove_file(format!("{}.verified", tmp.display())).await;
            tracing::info!(sha256 = %sha, "TURB dataset downloaded and verified");
            Ok(Some(path))
        }
        Ok(sha) => {
            let _ = tokio::fs::remove_file(&tmp).await;
            Err(Bad(format!("the downloaded TURB dataset has sha256 {sha}, but the server announced {announced}")))
        }
        Err(e) => {
            let _ = tokio::fs::remove_file(&tmp).await;
            Err(Bad(format!("the downloaded TURB dataset is damaged: {e}")))
        }
    }
}

/// Why a job's environment could not be built.
#[derive(Debug)]
pub(crate) enum PrepareError {
    Failed {
        message: String,
        /// A download that failed on the way (network, server): the job
        /// goes back to the queue. A bad configuration or a damaged record
        /// does not.
        retryable: bool,
    },
    /// The worker is shutting down while it waited for the server's record.
    Stopped,
}

fn failed(message: String, retryable: bool) -> PrepareError {
    PrepareError::Failed { message, retryable }
}

/// The environment for a job, fetching what its flow needs first.
pub(crate) async fn prepare(ctx: &crate::Ctx, config: EnvConfig) -> Result<Environment, PrepareError> {
    let data_dir = rlflow_core::paths::data_dir(ctx.cfg.data_dir.as_deref());
    let name = config.name;
    if name == EnvName::Turb && ctx.cfg.dataset == DatasetSource::Server {
        loop {
            match download_turb(&ctx.cfg.server, &ctx.cfg.token, ctx.cfg.ca_file.as_deref(), &data_dir).await {
                Ok(Some(_)) => break,
                Ok(None) => {
                    return Err(failed(
                        "the server has no TURB record and does not make one (a server older than on-demand \
                         records): generate it there with `rlflow-cli flow generate turb --data-dir DIR`"
                            .into(),
                        false,
                    ))
                }
                Err(DownloadError::Generating { message, retry_after }) => {
                    tracing::info!(%message, "waiting for the server's TURB record");
                    tokio::select! {
                        _ = ctx.shutdown.cancelled() => return Err(PrepareError::Stopped),
                        _ = tokio::time::sleep(retry_after.clamp(Duration::from_secs(1), MAX_RECORD_WAIT)) => {}
                    }
                }
                Err(e) => {
                    let retryable = matches!(e, DownloadError::Transfer(_));
                    return Err(failed(e.to_string(), retryable));
                }
            }
        }
    }
    tokio::task::spawn_blocking(move || environment(config, &data_dir))
        .await
        .map_err(|e| failed(format!("building the {name} environment panicked: {e}"), false))?
        .map_err(|e| failed(e.to_string(), false))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    /// A one-request HTTP server on loopback that answers `status`.
    fn answering(status: &'static str) -> String {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            let mut buf = [0u8; 4096];
            let _ = s.read(&mut buf);
            let body = r#"{"error":"no"}"#;
            let _ = write!(s, "HTTP/1.1 {status}\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}", body.len());
        });
        url
    }

    #[tokio::test]
    async fn a_server_without_the_record_is_told_apart_from_a_failed_transfer() {
        let dir = tempfile::tempdir().unwrap();
        // No record on the server, and none coming.
        let none = download_turb(&answering("404 Not Found"), "t", None, dir.path()).await.unwrap();
        assert!(none.is_none());
        // One being generated: wait as long as the server says.
        let e = download_turb(&answering("503 Service Unavailable\r\nretry-after: 7"), "t", None, dir.path())
            .await
            .unwrap_err();
        assert!(matches!(e, DownloadError::Generating { retry_after, .. } if retry_after == Duration::from_secs(7)));
        // A server error or no server at all: worth another attempt.
        let e = download_turb(&answering("503 Service Unavailable"), "t", None, dir.path()).await.unwrap_err();
        assert!(matches!(&e, DownloadError::Transfer(m) if m.contains("503")), "{e:?}");
        let gone = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}", gone.local_addr().unwrap());
        drop(gone);
        let e = download_turb(&url, "t", None, dir.path()).await.unwrap_err();
        assert!(matches!(e, DownloadError::Transfer(_)), "{e:?}");
        // A 200 without the announced sha256: what arrives cannot be trusted.
        let e = download_turb(&answering("200 OK"), "t", None, dir.path()).await.unwrap_err();
        assert!(matches!(&e, DownloadError::Bad(m) if m.contains("sha256")), "{e:?}");
        assert!(!turb::dataset_path(dir.path()).exists(), "nothing was kept");
    }
}
