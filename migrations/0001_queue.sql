-- The experiment queue. Times are Unix milliseconds.

-- An experiment is (algorithm × environment × seeds) with one budget and one
-- set of overrides; it expands into one job per seed.
CREATE TABLE experiments (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    algo             TEXT    NOT NULL,
    env              TEXT    NOT NULL,
    seeds            INTEGER NOT NULL CHECK (seeds >= 1),
    -- The budget as submitted (NULL: the preset's default) and as resolved.
    episodes         INTEGER,
    episodes_total   INTEGER NOT NULL,
    -- JSON array of [key, value] pairs, in the order they apply.
    overrides        TEXT    NOT NULL DEFAULT '[]',
    curve_every      INTEGER NOT NULL,
    checkpoint_every INTEGER NOT NULL,
    eval_episodes    INTEGER NOT NULL,
    created_at       INTEGER NOT NULL
);

-- One training run. `lease_token` grows by one each time the job is leased:
-- every write by a worker names the token it holds, and a write with an old
-- token is refused (fencing).
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    experiment_id    INTEGER NOT NULL REFERENCES experiments (id) ON DELETE CASCADE,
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
    UNIQUE (experiment_id, seed)
);

CREATE INDEX jobs_by_state ON jobs (state, id);
CREATE INDEX jobs_by_experiment ON jobs (experiment_id);

-- The learning curve: idempotent per (job, episode), so a resent or
-- re-trained point never duplicates.
CREATE TABLE curve_points (
    job_id  INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    episode INTEGER NOT NULL,
    -- NULL stands for a non-finite score (SQLite stores NaN as NULL).
    score   REAL,
    PRIMARY KEY (job_id, episode)
) WITHOUT ROWID;

-- The latest checkpoint of each job: a re-leased job resumes from it.
CREATE TABLE checkpoints (
    job_id        INTEGER PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    episodes_done INTEGER NOT NULL,
    bytes         BLOB    NOT NULL,
    created_at    INTEGER NOT NULL
);

-- How a succeeded job ended, with its best agent.
CREATE TABLE results (
    job_id           INTEGER PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    episodes         INTEGER NOT NULL,
    best_episode     INTEGER NOT NULL,
    -- Scores are NULL when not finite (a diverged run, a CI of one episode).
    best_curve_score REAL,
    eval_mean        REAL,
    eval_ci95        REAL,
    eval_episodes    INTEGER NOT NULL,
    model            BLOB    NOT NULL,
    created_at       INTEGER NOT NULL
);

-- The analytic baselines of Table 3, computed once by the server.
CREATE TABLE baselines (
    env      TEXT    NOT NULL,
    policy   TEXT    NOT NULL,
    tau      REAL,
    episodes INTEGER NOT NULL,
    seed     INTEGER NOT NULL,
    mean     REAL    NOT NULL,
    ci95     REAL    NOT NULL,
    PRIMARY KEY (env, policy, episodes, seed)
);
