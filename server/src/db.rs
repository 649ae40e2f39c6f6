//! Opening the SQLite database: WAL, a busy timeout, foreign keys, migrations.
//!
//! SQLite admits one writer at a time. Rather than let several pooled
//! connections race for the write lock (and fail with `SQLITE_BUSY` when a
//! deferred transaction tries to upgrade), every write goes through a pool of
//! exactly one connection; reads use a separate pool and, thanks to WAL, never
//! wait for the writer.
//!
//! Each statement is a round trip to the connection's own thread (sqlx runs
//! SQLite there), and those hand-offs, not SQLite, are most of what a queue
//! operation costs (BENCHMARKS.md, "Service"): the hot paths are written as
//! few statements as they can be.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};

/// The migrations of `migrations/`, embedded at compile time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

/// The two pools over one database file.
#[derive(Debug, Clone)]
pub struct Db {
    pub write: SqlitePool,
    pub read: SqlitePool,
}

/// Mode of the database and its WAL and shared-memory files: the owner's
/// only. They hold every model, checkpoint and curve; SQLite gives the WAL
/// and shared-memory files the mode of the database file.
#[cfg(unix)]
pub const FILE_MODE: u32 = 0o600;

/// Create the database file with [`FILE_MODE`], or take group and other
/// access away from an existing one (and from its WAL and shared-memory
/// files, which an older build created 0644).
fn restrict(path: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
        match std::fs::OpenOptions::new().write(true).create_new(true).mode(FILE_MODE).open(path) {
            Ok(_) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(e),
        }
        for suffix in ["", "-wal", "-shm"] {
            let mut name = path.as_os_str().to_owned();
            name.push(suffix);
            let file = Path::new(&name);
            let Ok(meta) = std::fs::metadata(file) else { continue };
            if meta.permissions().mode() & 0o077 != 0 {
                // A file this process may not chmod (another owner's volume)
                // is still served: said, not refused.
                match std::fs::set_permissions(file, std::fs::Permissions::from_mode(FILE_MODE)) {
                    Ok(()) => {
                        tracing::info!(file = %file.display(), "database file made readable by its owner only (0600)")
                    }
                    Err(e) => {
                        tracing::warn!(file = %file.display(), error = %e, "database file is readable by others and could not be restricted")
                    }
                }
            }
        }
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

impl Db {
    /// Open (creating if needed, mode 0600) and migrate the database at `path`.
    pub async fn open(path: &Path) -> Result<Self, sqlx::Error> {
        restrict(path)?;
        let options = SqliteConnectOptions::from_str("sqlite:")?
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // NORMAL is durable across process crashes in WAL mode (only a
            // power loss can drop the last transactions).
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        // No ping before each acquire: a connection to a local file cannot go
        // stale, and the ping is a round trip to the connection's thread that
        // costs as much as the statement it precedes.
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .test_before_acquire(false)
            .connect_with(options.clone())
            .await?;
        MIGRATOR.run(&write).await?;
        let read = SqlitePoolOptions::new().max_connections(4).test_before_acquire(false).connect_with(options).await?;
        Ok(Self { write, read })
    }
}

#[cfg(all(test, unix))]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    fn mode(p: &Path) -> u32 {
        std::fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[tokio::test]
    async fn the_database_and_its_wal_are_the_owners_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.sqlite");
        let db = Db::open(&path).await.unwrap();
        sqlx::query("CREATE TABLE t (x INTEGER)").execute(&db.write).await.unwrap();
        for file in [path.clone(), dir.path().join("r.sqlite-wal"), dir.path().join("r.sqlite-shm")] {
            assert_eq!(mode(&file), FILE_MODE, "{}", file.display());
        }
        drop(db);
        // A database an older build left readable by all is restricted on open.
        let old = dir.path().join("old.sqlite");
        std::fs::write(&old, "").unwrap();
        std::fs::set_permissions(&old, std::fs::Permissions::from_mode(0o644)).unwrap();
        Db::open(&old).await.unwrap();
        assert_eq!(mode(&old), FILE_MODE);
    }
}
