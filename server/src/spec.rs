//! Checking a submission at the edge, before anything reaches the queue.
//!
//! Names parse with the core's `FromStr` (whose messages name the bad value),
//! budgets and seeds must be sane, and the overrides must make a spec that
//! the core's `TrainSpec::resolve` accepts, so a bad experiment is refused with a
//! message instead of failing later on a worker.

use rlflow_core::algo::{Algo, UnknownAlgo};
use rlflow_core::env::EnvName;
use rlflow_core::spec::{self as core_spec, TrainSpec};

use crate::queue::{JobOptions, NewExperiment};

/// The core's limits, as the signed integers SQL and JSON carry.
pub const MAX_SEEDS: i64 = core_spec::MAX_SEEDS as i64;
pub const MAX_EPISODES: i64 = core_spec::MAX_EPISODES as i64;
pub const MAX_EVAL_EPISODES: i64 = core_spec::MAX_EVAL_EPISODES as i64;
/// At most this many overrides.
pub const MAX_OVERRIDES: usize = 64;

/// A submission as it arrives, before validation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Submission {
    pub algo: String,
    pub env: String,
    pub seeds: i64,
    pub episodes: Option<i64>,
    pub overrides: Vec<(String, String)>,
    pub curve_every: Option<i64>,
    pub checkpoint_every: Option<i64>,
    pub eval_episodes: Option<i64>,
}

/// Why a submission was refused: a message for the client.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Invalid(pub String);

fn in_range(name: &str, value: i64, lo: i64, hi: i64) -> Result<u64, Invalid> {
    if (lo..=hi).contains(&value) {
        Ok(value as u64)
    } else {
        Err(Invalid(format!("{name} = {value} is not allowed (expected {lo} to {hi})")))
    }
}

/// Validate `s`; `defaults` fills the reporting options it leaves out.
pub fn validate(s: &Submission, defaults: &JobOptions) -> Result<NewExperiment, Invalid> {
    let algo: Algo = s.algo.parse().map_err(|e: UnknownAlgo| Invalid(e.to_string()))?;
    let env: EnvName = s.env.parse().map_err(|e: rlflow_core::env::EnvError| Invalid(e.to_string()))?;
    let seeds = in_range("seeds", s.seeds, 1, MAX_SEEDS)? as u32;
    let episodes = s.episodes.map(|n| in_range("episodes", n, 1, MAX_EPISODES)).transpose()?;
    if s.overrides.len() > MAX_OVERRIDES {
        return Err(Invalid(format!("{} overrides is too many (at most {MAX_OVERRIDES})", s.overrides.len())));
    }
    if let Some((k, _)) = s.overrides.iter().find(|(k, _)| k.trim().is_empty()) {
        return Err(Invalid(format!("override key {k:?} is empty")));
    }
    let options = JobOptions {
        curve_every: match s.curve_every {
            Some(n) => in_range("curve_every", n, 1, MAX_EPISODES)?,
            None => defaults.curve_every,
        },
        checkpoint_every: match s.checkpoint_every {
            Some(n) => in_range("checkpoint_every", n, 1, MAX_EPISODES)?,
            None => defaults.checkpoint_every,
        },
        eval_episodes: match s.eval_episodes {
            Some(n) => in_range("eval_episodes", n, 1, MAX_EVAL_EPISODES)?,
            None => defaults.eval_episodes,
        },
    };
    let spec = TrainSpec { overrides: s.overrides.clone(), ..TrainSpec::new(algo, env, 0, episodes) };
    let episodes_total = spec.resolve().map_err(Invalid)?.budget;
    Ok(NewExperiment { algo, env, seeds, episodes, episodes_total, overrides: s.overrides.clone(), options })
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFAULTS: JobOptions = JobOptions { curve_every: 100, checkpoint_every: 5000, eval_episodes: 4000 };

    fn ok() -> Submission {
        Submission { algo: "PPO".into(), env: "tgv".into(), seeds: 2, episodes: Some(1000), ..Default::default() }
    }

    fn check(change: impl FnOnce(&mut Submission), expect: &str) {
        let mut s = ok();
        change(&mut s);
        let e = validate(&s, &DEFAULTS).unwrap_err().0;
        assert!(e.contains(expect), "{e:?} should contain {expect:?}");
    }

    #[test]
    fn a_good_submission_resolves_names_and_defaults() {
        let e = validate(&ok(), &DEFAULTS).unwrap();
        assert_eq!((e.algo, e.env, e.seeds, e.episodes_total), (Algo::Ppo, EnvName::Tgv, 2, 1000));
        assert_eq!(e.options, DEFAULTS);
        let mut s = ok();
        s.episodes = None;
        let e = validate(&s, &DEFAULTS).unwrap();
        assert_eq!(e.episodes_total, core_spec::default_episodes(Algo::Ppo, EnvName::Tgv));
    }

    #[test]
    fn bad_submissions_are_named() {
        check(|s| s.algo = "dqn".into(), r#"unknown algorithm "dqn""#);
        check(|s| s.env = "TGW".into(), r#"unknown env "TGW""#);
        check(|s| s.seeds = 0, "seeds = 0 is not allowed");
        check(|s| s.seeds = 1_000_000, "seeds = 1000000 is not allowed");
        check(|s| s.episodes = Some(0), "episodes = 0");
        check(|s| s.checkpoint_every = Some(-3), "checkpoint_every = -3");
        check(|s| s.overrides = vec![("speeed".into(), "1".into())], "speeed");
        check(|s| s.overrides = vec![(" ".into(), "1".into())], "empty");
    }
}
