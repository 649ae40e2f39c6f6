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

impl Db {
    /// Open (creating if needed) and migrate the database at `path`.
    pub async fn open(path: &Path) -> Result<Self, sqlx::Error> {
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
