//! The TURB dataset as the server sees it: a file in its data directory,
//! served to remote workers with its sha256.

use std::path::{Path, PathBuf};

/// A dataset file and its checksum.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetFile {
    pub path: PathBuf,
    pub sha256: String,
}

/// The TURB dataset in `data_dir`, if it has been generated there.
/// The TURB dataset in `data_dir`, checked (cheaply when a verified marker
/// vouches for it), if it has been generated there.
pub fn turb_file(data_dir: &Path) -> Option<DatasetFile> {
    let path = rlflow_core::flow::turb::dataset_path(data_dir);
    if !path.exists() {
        return None;
    }
    match rlflow_core::dataset::open_checked(&path) {
        Ok((_, sha256)) => Some(DatasetFile { path, sha256 }),
        Err(e) => {
            tracing::error!(error = %e, "the TURB dataset is damaged");
            None
        }
    }
}
