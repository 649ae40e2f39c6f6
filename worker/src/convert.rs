//! Core types to wire types and back: the worker is the only crate that
//! joins the core to the network, so the conversions live here.
//!
//! Both sides are foreign to this crate, so the orphan rule forbids
//! `impl From<core::X> for pb::X` here; the local [`IntoWire`] trait plays
//! that part instead.

use rlflow_core::algo::UnknownAlgo;
use rlflow_core::env::{EnvError, EnvName};
use rlflow_core::train::{Checkpoint, CurvePoint, TrainOptions, TrainOutcome, TrainSpec};
use rlflow_proto as pb;

/// A core value's wire form.
pub trait IntoWire {
    type Wire;
    fn into_wire(self) -> Self::Wire;
}

impl IntoWire for CurvePoint {
    type Wire = pb::CurvePoint;
    fn into_wire(self) -> pb::CurvePoint {
        pb::CurvePoint { episode: self.episode, score: self.score }
    }
}

impl IntoWire for Checkpoint {
    type Wire = pb::Checkpoint;
    fn into_wire(self) -> pb::Checkpoint {
        pb::Checkpoint { episodes_done: self.episodes_done, bytes: self.bytes.into() }
    }
}

/// Wrapper so that `From` can target a core type from a wire type.
#[derive(Debug, Clone, PartialEq)]
pub struct CoreCheckpoint(pub Checkpoint);

impl From<pb::Checkpoint> for CoreCheckpoint {
    fn from(c: pb::Checkpoint) -> Self {
        CoreCheckpoint(Checkpoint { episodes_done: c.episodes_done, bytes: c.bytes.to_vec() })
    }
}

impl IntoWire for TrainOutcome {
    type Wire = pb::Success;
    fn into_wire(self) -> pb::Success {
        let o = self;
        pb::Success {
            episodes: o.episodes,
            best_episode: o.best_episode,
            best_curve_score: o.best_curve_score,
            eval_mean: o.eval_mean,
            eval_ci95: o.eval_ci95,
            eval_episodes: o.eval_episodes as u64,
            model: o.model.into(),
        }
    }
}

/// A wire spec that names an unknown env or algorithm.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error(transparent)]
    Algo(#[from] UnknownAlgo),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("the job has no spec")]
    Missing,
}

/// The core spec of a leased job.
pub fn train_spec(s: &pb::TrainSpec) -> Result<TrainSpec, SpecError> {
    Ok(TrainSpec {
        overrides: s.overrides.iter().map(|o| (o.key.clone(), o.value.clone())).collect(),
        ..TrainSpec::new(s.algo.parse()?, s.env.parse::<EnvName>()?, s.seed, s.episodes)
    })
}

/// The core options of a leased job (zeros fall back to the defaults).
pub fn train_options(o: Option<&pb::TrainOptions>) -> TrainOptions {
    let d = TrainOptions::default();
    match o {
        None => d,
        Some(o) => TrainOptions {
            curve_every: if o.curve_every > 0 { o.curve_every } else { d.curve_every },
            checkpoint_every: if o.checkpoint_every > 0 { o.checkpoint_every } else { d.checkpoint_every },
            eval_episodes: if o.eval_episodes > 0 { o.eval_episodes as usize } else { d.eval_episodes },
            ..d
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_core::algo::Algo;

    #[test]
    fn specs_round_trip_and_bad_names_are_named() {
        let wire = pb::TrainSpec {
            algo: "PPO".into(),
            env: "tgv".into(),
            seed: 3,
            episodes: Some(500),
            overrides: vec![pb::Override { key: "v".into(), value: "0.5".into() }],
        };
        let s = train_spec(&wire).unwrap();
        assert_eq!((s.algo, s.env, s.seed, s.episodes), (Algo::Ppo, EnvName::Tgv, 3, Some(500)));
        assert_eq!(s.overrides, vec![("v".to_string(), "0.5".to_string())]);
        let bad = pb::TrainSpec { algo: "dqn".into(), ..wire };
        assert!(train_spec(&bad).unwrap_err().to_string().contains("dqn"));
    }

    #[test]
    fn zero_options_mean_defaults() {
        let o = train_options(Some(&pb::TrainOptions { curve_every: 10, checkpoint_every: 0, eval_episodes: 50 }));
        assert_eq!(
            (o.curve_every, o.checkpoint_every, o.eval_episodes),
            (10, TrainOptions::default().checkpoint_every, 50)
        );
    }
}
