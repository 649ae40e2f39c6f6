//! Gymnasium sub-environments over core's vector environments, in plain Rust.
//!
//! A [`Batch`] holds `n` agents of one environment as a few core
//! [`VecEnvironment`]s (chunks of consecutive agents) and steps the chunks in
//! parallel on rayon's pool. Each agent is one Gymnasium sub-environment: it
//! has a seed and an episode counter, and episode `k` of seed `s` starts where
//! the evaluator starts its episode `k` of seed `s`
//! ([`rlflow_core::eval::start_episode`]). So an agent's episodes do not depend
//! on which chunk it sits in, on the number of agents or on the number of
//! threads, and a single environment reset with seed `s` replays the
//! evaluator's episodes 0, 1, 2, … of seed `s`.
//!
//! Episodes end only by their time limit (a truncation), after the same number
//! of decisions in every agent. What happens next is the autoreset mode of
//! Gymnasium 1.x ([`Autoreset`]).

use std::ops::Range;

use rlflow_core::env::Environment;
use rlflow_core::eval::start_episode;
use rlflow_core::vecenv::{AutoReset, StepOutput, VecEnvironment};

/// Agents per chunk below which splitting a batch over threads costs more
/// than it gains (a chunk step then takes well under a millisecond).
pub const MIN_CHUNK: usize = 64;

/// Episode numbers stay below this so that the evaluator's episode streams
/// never run into the streams of another purpose (`rng::purpose` tags are
/// multiples of 2^40).
pub const MAX_EPISODE: u64 = 1 << 40;

/// Most environments of one vector env (a 2²⁰-agent batch holds a few
/// hundred MB of state; more would ask the allocator for more than a
/// machine has, which aborts the interpreter instead of raising).
pub const MAX_NUM_ENVS: usize = 1 << 20;

/// What an agent does after the decision that ends its episode (Gymnasium's
/// `AutoresetMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autoreset {
    /// The next step ignores the agent's action and starts its next episode,
    /// returning the first observation with reward 0 (Gymnasium's default).
    NextStep,
    /// The ending step starts the next episode at once and returns its first
    /// observation; the final observation is returned beside it.
    SameStep,
    /// The agent stays finished until the batch is reset (a single `Env`).
    Disabled,
}

/// Bad input to a batch: the caller's mistake, reported as a Python exception.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BatchError {
    #[error(
        "action {action:?} of sub-environment {slot} is not finite (a swimming direction needs finite components)"
    )]
    NotFinite { slot: usize, action: Vec<f64> },
    #[error("the episode of sub-environment {0} is over: call reset() before stepping again")]
    Finished(usize),
    #[error("step() before reset(): call reset() first")]
    NotReset,
    #[error("episode {0} is out of range (expected 0 ≤ episode < 2^40)")]
    EpisodeRange(u64),
}

/// One chunk: a core vector environment over agents `range`, and the
/// Gymnasium state of those agents.
struct Chunk {
    venv: Box<dyn VecEnvironment>,
    range: Range<usize>,
    actions: Vec<f64>,
    out: StepOutput,
    seeds: Vec<u64>,
    episodes: Vec<u64>,
    /// [`Autoreset::NextStep`]: the agent's episode ended; the next step restarts it.
    pending: Vec<bool>,
    /// [`Autoreset::Disabled`]: the agent's episode ended; only a reset restarts it.
    finished: Vec<bool>,
}

/// What a reset or a step returns, one row per agent (row-major).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Transition {
    /// `n × obs_dim`: the observation after the call (after any restart).
    pub obs: Vec<f64>,
    /// z-displacement during the decision (0 for an agent restarted instead of stepped).
    pub rewards: Vec<f64>,
    /// The agent's episode reached its time limit with this step.
    pub truncated: Vec<bool>,
    /// Score `Z/(vT)` of the episode that ended with this step, NaN otherwise.
    pub scores: Vec<f64>,
    /// The agent started a new episode with this call.
    pub started: Vec<bool>,
    /// Episode number (in its seed's sequence) the agent is in after the call.
    pub episodes: Vec<u64>,
    /// `n × obs_dim`, [`Autoreset::SameStep`] only: the observation at the end
    /// of the episode that ended (rows of other agents are zero).
    pub final_obs: Vec<f64>,
}

/// One chunk's rows of a [`Transition`].
struct Rows<'a> {
    obs: &'a mut [f64],
    rewards: &'a mut [f64],
    truncated: &'a mut [bool],
    scores: &'a mut [f64],
    started: &'a mut [bool],
    episodes: &'a mut [u64],
    final_obs: &'a mut [f64],
}

/// `n` agents of one environment.
pub struct Batch {
    chunks: Vec<Chunk>,
    n: usize,
    obs_dim: usize,
    act_dim: usize,
    mode: Autoreset,
    was_reset: bool,
}

/// Run `f` on every item in parallel: the calling thread takes the first
/// item itself while rayon's threads take the others. Between two steps the
/// caller runs Python, long enough for idle pool threads to fall asleep; this
/// way waking one is hidden behind the caller's own share of the work.
pub fn for_each_parallel<T: Send>(items: Vec<T>, f: impl Fn(T) + Sync) {
    let mut items = items.into_iter();
    let Some(first) = items.next() else { return };
    let f = &f;
    rayon::in_place_scope(|s| {
        for item in items {
            s.spawn(move |_| f(item));
        }
        f(first);
    });
}

/// Split `n` agents into at most `threads` nearly equal chunks of at least
/// [`MIN_CHUNK`] agents (one chunk when `n` is small).
pub fn chunk_ranges(n: usize, threads: usize) -> Vec<Range<usize>> {
    let k = threads.max(1).min(n.div_ceil(MIN_CHUNK)).max(1);
    let (base, extra) = (n / k, n % k);
    let mut start = 0;
    (0..k)
        .map(|c| {
            let len = base + usize::from(c < extra);
            let r = start..start + len;
            start += len;
            r
        })
        .collect()
}

impl Batch {
    /// `n ≥ 1` agents of `env`, not yet reset.
    pub fn new(env: &Environment, n: usize, mode: Autoreset) -> Self {
        assert!(n >= 1, "a batch needs at least one agent");
        let chunks: Vec<Chunk> = chunk_ranges(n, rayon::current_num_threads())
            .into_iter()
            .map(|range| {
                let m = range.len();
                // The chunk's own stream is never used: every agent starts
                // from its episode's stream (`start_episode`).
                let venv = env.vec_env(m, AutoReset::Off, 0);
                let actions = vec![0.0; m * venv.act_dim()];
                Chunk {
                    venv,
                    range,
                    actions,
                    out: StepOutput::default(),
                    seeds: vec![0; m],
                    episodes: vec![0; m],
                    pending: vec![false; m],
                    finished: vec![false; m],
                }
            })
            .collect();
        let (obs_dim, act_dim) = (chunks[0].venv.obs_dim(), chunks[0].venv.act_dim());
        Self { chunks, n, obs_dim, act_dim, mode, was_reset: false }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    pub fn mode(&self) -> Autoreset {
        self.mode
    }

    /// Number of chunks, i.e. of tasks per step.
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    /// Start every agent `i` on episode `episodes[i]` of seed `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64], episodes: &[u64]) -> Result<Transition, BatchError> {
        assert!(seeds.len() == self.n && episodes.len() == self.n, "one seed and one episode per agent");
        if let Some(&e) = episodes.iter().find(|&&e| e >= MAX_EPISODE) {
            return Err(BatchError::EpisodeRange(e));
        }
        self.was_reset = true;
        let mut t = self.empty_transition();
        let rows = self.rows(&mut t);
        for_each_parallel(self.chunks.iter_mut().zip(rows).collect(), |(c, rows)| {
            let r = c.range.clone();
            c.seeds.copy_from_slice(&seeds[r.clone()]);
            c.episodes.copy_from_slice(&episodes[r]);
            c.pending.fill(false);
            c.finished.fill(false);
            for j in 0..c.seeds.len() {
                start_episode(c.venv.as_mut(), j, c.seeds[j], c.episodes[j]);
            }
            rows.started.fill(true);
            rows.episodes.copy_from_slice(&c.episodes);
            c.venv.observe(rows.obs);
        });
        Ok(t)
    }

    /// One decision of every agent with directions `actions` (`n × act_dim`).
    pub fn step(&mut self, actions: &[f64]) -> Result<Transition, BatchError> {
        assert_eq!(actions.len(), self.n * self.act_dim, "one direction per agent");
        if !self.was_reset {
            return Err(BatchError::NotReset);
        }
        let ad = self.act_dim;
        for c in &self.chunks {
            for (j, i) in c.range.clone().enumerate() {
                let a = &actions[i * ad..(i + 1) * ad];
                if c.finished[j] {
                    return Err(BatchError::Finished(i));
                }
                // An agent about to restart ignores its action, as Gymnasium says.
                if !c.pending[j] && !a.iter().all(|x| x.is_finite()) {
                    return Err(BatchError::NotFinite { slot: i, action: a.to_vec() });
                }
            }
        }
        let mut t = self.empty_transition();
        let (od, mode) = (self.obs_dim, self.mode);
        let rows = self.rows(&mut t);
        for_each_parallel(self.chunks.iter_mut().zip(rows).collect(), |(c, rows)| {
            let a = &actions[c.range.start * ad..c.range.end * ad];
            step_chunk(c, a, mode, od, rows);
        });
        Ok(t)
    }

    /// Unwrapped positions (`n × act_dim`) and flow times of every agent.
    pub fn positions_and_times(&self) -> (Vec<f64>, Vec<f64>) {
        let mut pos = Vec::with_capacity(self.n * self.act_dim);
        let mut times = Vec::with_capacity(self.n);
        for c in &self.chunks {
            for j in 0..c.range.len() {
                pos.extend(c.venv.position(j));
                times.push(c.venv.time(j));
            }
        }
        (pos, times)
    }

    fn empty_transition(&self) -> Transition {
        let (n, od) = (self.n, self.obs_dim);
        Transition {
            obs: vec![0.0; n * od],
            rewards: vec![0.0; n],
            truncated: vec![false; n],
            scores: vec![f64::NAN; n],
            started: vec![false; n],
            episodes: vec![0; n],
            final_obs: if self.mode == Autoreset::SameStep { vec![0.0; n * od] } else { Vec::new() },
        }
    }

    /// `t` cut into the rows of each chunk.
    fn rows<'a>(&self, t: &'a mut Transition) -> Vec<Rows<'a>> {
        let od = self.obs_dim;
        let same_step = self.mode == Autoreset::SameStep;
        let (mut obs, mut rewards, mut truncated) = (&mut t.obs[..], &mut t.rewards[..], &mut t.truncated[..]);
        let (mut scores, mut started, mut episodes) = (&mut t.scores[..], &mut t.started[..], &mut t.episodes[..]);
        let mut final_obs = &mut t.final_obs[..];
        self.chunks
            .iter()
            .map(|c| {
                let m = c.range.len();
                Rows {
                    obs: take(&mut obs, m * od),
                    rewards: take(&mut rewards, m),
                    truncated: take(&mut truncated, m),
                    scores: take(&mut scores, m),
                    started: take(&mut started, m),
                    episodes: take(&mut episodes, m),
                    final_obs: take(&mut final_obs, if same_step { m * od } else { 0 }),
                }
            })
            .collect()
    }
}

/// The first `len` elements of `buf`, leaving the rest in `buf`.
fn take<'a, T>(buf: &mut &'a mut [T], len: usize) -> &'a mut [T] {
    let (head, tail) = std::mem::take(buf).split_at_mut(len);
    *buf = tail;
    head
}

/// Step one chunk and fill its rows of the transition.
fn step_chunk(c: &mut Chunk, actions: &[f64], mode: Autoreset, od: usize, rows: Rows<'_>) {
    let ad = c.venv.act_dim();
    // When every agent restarts (the usual case: episodes have one length, so
    // agents finish together), nothing moves; otherwise the restarting agents
    // are carried along without swimming, and restarted afterwards.
    if !c.pending.iter().all(|&p| p) {
        for (j, (dst, src)) in c.actions.chunks_exact_mut(ad).zip(actions.chunks_exact(ad)).enumerate() {
            if c.pending[j] {
                dst.fill(0.0);
            } else {
                dst.copy_from_slice(src);
            }
        }
        c.venv.step(&c.actions, &mut c.out);
    }
    for j in 0..c.range.len() {
        if c.pending[j] {
            c.pending[j] = false;
            c.episodes[j] += 1;
            start_episode(c.venv.as_mut(), j, c.seeds[j], c.episodes[j]);
            rows.started[j] = true;
            continue;
        }
        rows.rewards[j] = c.out.rewards[j];
        if c.out.dones[j] {
            rows.truncated[j] = true;
            rows.scores[j] = c.out.scores[j];
            match mode {
                Autoreset::NextStep => c.pending[j] = true,
                Autoreset::Disabled => c.finished[j] = true,
                Autoreset::SameStep => {
                    rows.final_obs[j * od..(j + 1) * od].copy_from_slice(&c.out.terminal_obs[j * od..(j + 1) * od]);
                    c.episodes[j] += 1;
                    start_episode(c.venv.as_mut(), j, c.seeds[j], c.episodes[j]);
                    rows.started[j] = true;
                }
            }
        }
    }
    rows.episodes.copy_from_slice(&c.episodes);
    c.venv.observe(rows.obs);
}
