//! The TURB dataset as the server sees it: a file in its data directory,
//! served to remote workers with its sha256, and generated there by the
//! server itself when a worker asks for a record it does not have yet.
//!
//! The server's record is the experiment's one record: workers on other
//! machines could not regenerate the same bytes (docs/turb.md, "Remote
//! workers"), so a server without one makes it, once, and answers 503 with
//! `Retry-After` until it is there; workers wait and ask again.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rlflow_core::flow::turb::{self, TurbDatasetConfig};

/// A dataset file and its checksum.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetFile {
    pub path: PathBuf,
    pub sha256: String,
}

/// The TURB dataset in `data_dir`, checked (cheaply when a verified marker
/// vouches for it), if it has been generated there; an error names a file
/// that is there but damaged (it is not regenerated over: a person decides).
pub fn turb_file(data_dir: &Path) -> Result<Option<DatasetFile>, String> {
    let path = turb::dataset_path(data_dir);
    if !path.exists() {
        return Ok(None);
    }
    match rlflow_core::dataset::open_checked(&path) {
        Ok((_, sha256)) => Ok(Some(DatasetFile { path, sha256 })),
        Err(e) => {
            tracing::error!(error = %e, "the TURB dataset is damaged");
            Err(format!(
                "the server's TURB record {} is damaged ({e}); remove it to have it generated again",
                path.display()
            ))
        }
    }
}

/// How long a worker is told to wait before asking again while the record
/// is being generated (`Retry-After`, seconds).
pub const RETRY_AFTER_S: u64 = 20;

/// The server's one generation of its TURB record.
#[derive(Debug, Clone)]
pub struct TurbGeneration {
    /// What is generated, at the default record's path. The default record
    /// in production; tests give a small configuration.
    config: Arc<TurbDatasetConfig>,
    state: Arc<Mutex<GenState>>,
}

#[derive(Debug, Clone, PartialEq)]
enum GenState {
    Idle,
    Running {
        done: usize,
        total: usize,
    },
    /// The last attempt's error; the next request starts another.
    Failed(String),
}

impl Default for TurbGeneration {
    fn default() -> Self {
        Self::with_config(TurbDatasetConfig::default())
    }
}

impl TurbGeneration {
    pub fn with_config(config: TurbDatasetConfig) -> Self {
        Self { config: Arc::new(config), state: Arc::new(Mutex::new(GenState::Idle)) }
    }

    /// Whether a generation is running.
    pub fn running(&self) -> bool {
        matches!(*self.state.lock().unwrap_or_else(|e| e.into_inner()), GenState::Running { .. })
    }

    /// Start generating the record in `data_dir` unless a generation is
    /// running, and say how far it is (for the 503's message).
    pub fn start(&self, data_dir: &Path) -> String {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let GenState::Running { done, total } = *state {
            return format!(
                "this server is generating its TURB record ({}% done); retry in {RETRY_AFTER_S} s",
                (100 * done).checked_div(total).unwrap_or(0)
            );
        }
        let earlier = match &*state {
            GenState::Failed(e) => format!(" (the last attempt failed: {e})"),
            _ => String::new(),
        };
        *state = GenState::Running { done: 0, total: 0 };
        drop(state);
        let (path, config, shared) = (turb::dataset_path(data_dir), self.config.clone(), self.state.clone());
        tracing::info!(path = %path.display(), "a worker asked for the TURB record: generating it");
        tokio::task::spawn_blocking(move || {
            let set = |s: GenState| *shared.lock().unwrap_or_else(|e| e.into_inner()) = s;
            let made = std::fs::create_dir_all(path.parent().unwrap_or(Path::new(".")))
                .map_err(|e| e.to_string())
                .and_then(|()| {
                    turb::generate(&path, &config, &mut |p| {
                        if let Some(line) = p.line {
                            tracing::info!("{line}");
                        }
                        set(GenState::Running { done: p.done, total: p.total });
                    })
                    .map_err(|e| e.to_string())
                });
            match made {
                Ok(_) => {
                    tracing::info!(path = %path.display(), "TURB record generated");
                    set(GenState::Idle);
                }
                Err(e) => {
                    tracing::error!(error = %e, "generating the TURB record failed");
                    set(GenState::Failed(e));
                }
            }
        });
        format!("this server has started generating its TURB record{earlier}; retry in {RETRY_AFTER_S} s")
    }
}
