-- no-transaction
-- Sweeps: an experiment may run several configurations (api crate's
-- ExperimentSpec::configs, stored in its spec), each over the same seeds, so
-- a job is one (configuration, seed): the jobs table gains `config` and its
-- uniqueness becomes (experiment_id, config, seed). SQLite cannot change a
-- table's UNIQUE constraint in place, so the table is rebuilt the way SQLite
-- documents (ALTER TABLE, "Making Other Kinds Of Table Schema Changes"):
-- foreign keys off, so that dropping the old table cascades to nothing, the
-- copy checked before it commits. Every job stored before is configuration 0.
--
-- Early stopping (synchronous successive halving, the core's
-- sweep::EarlyStop): `pause_at` is the episode count of the next rung a
-- job must wait at (NULL: none). A queued job with a curve point at or past
-- it is paused: it is not leased until the rung's decision, recorded in
-- `rung_decisions`, moves `pause_at` on (its configuration goes on) or
-- cancels it (it does not).
PRAGMA foreign_keys = OFF;
BEGIN IMMEDIATE;
CREATE TABLE jobs_new (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    experiment_id    INTEGER NOT NULL REFERENCES experiments (id) ON DELETE CASCADE,
    config           INTEGER NOT NULL DEFAULT 0 CHECK (config >= 0),
    seed             INTEGER NOT NULL,
    state            TEXT    NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0,
    max_attempts     INTEGER NOT NULL,
    lease_token      INTEGER NOT NULL DEFAULT 0,
    lease_expires_at INTEGER,
    worker_id        TEXT,
    episodes_done    INTEGER NOT NULL DEFAULT 0,
    error            TEXT,
    created_at       INTEGER NOT NULL,
    started_at       INTEGER,
    finished_at      INTEGER,
    pause_at         INTEGER,
    UNIQUE (experiment_id, config, seed)
);
INSERT INTO jobs_new (id, experiment_id, config, seed, state, attempts, max_attempts, lease_token,
                      lease_expires_at, worker_id, episodes_done, error, created_at, started_at, finished_at)
SELECT id, experiment_id, 0, seed, state, attempts, max_attempts, lease_token,
       lease_expires_at, worker_id, episodes_done, error, created_at, started_at, finished_at
FROM jobs;
-- Keep the id sequence, so that no id of a deleted job is handed out again.
INSERT INTO sqlite_sequence (name, seq)
    SELECT 'jobs_new', 0 WHERE NOT EXISTS (SELECT 1 FROM sqlite_sequence WHERE name = 'jobs_new');
UPDATE sqlite_sequence SET seq = MAX(seq, COALESCE((SELECT seq FROM sqlite_sequence WHERE name = 'jobs'), 0))
    WHERE name = 'jobs_new';
DROP TABLE jobs;
ALTER TABLE jobs_new RENAME TO jobs;
CREATE INDEX jobs_by_state ON jobs (state, id);
CREATE INDEX jobs_by_experiment ON jobs (experiment_id);
-- One row per (rung, configuration still in the race) of a decided rung:
-- the configuration's score there (the mean over its seeds of their first
-- curve point at or past the rung; NULL: none) and whether it went on.
CREATE TABLE rung_decisions (
    experiment_id INTEGER NOT NULL REFERENCES experiments (id) ON DELETE CASCADE,
    rung          INTEGER NOT NULL CHECK (rung >= 0),
    config        INTEGER NOT NULL CHECK (config >= 0),
    episodes      INTEGER NOT NULL,
    score         REAL,
    kept          INTEGER NOT NULL CHECK (kept IN (0, 1)),
    decided_at    INTEGER NOT NULL,
    PRIMARY KEY (experiment_id, rung, config)
) WITHOUT ROWID;
COMMIT;
PRAGMA foreign_keys = ON;
