//! Core types to wire types and back: the worker is the only crate that
//! joins the core to the network, so the conversions live here.
//!
//! Both sides are foreign to this crate, so the orphan rule forbids
//! `impl From<core::X> for pb::X` here; the local [`IntoWire`] trait plays
//! that part instead.

use rlflow_core::spec::{Resolution, ResolvedSpec};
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
        pb::CurvePoint { episode: self.episode, score: self.score, eval: self.eval }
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
            cpu_s: None,
            host_cpu: String::new(),
            host_simd: String::new(),
        }
    }
}

/// A leased job whose spec or options cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("the job's spec does not read back: {0}")]
    Spec(#[from] serde_json::Error),
    #[error("the job has no options")]
    Missing,
}

/// The core spec of a leased job: the JSON document the server checked at
/// submission, read with the core's own types.
pub fn train_spec(job: &pb::Job) -> Result<TrainSpec, SpecError> {
    Ok(serde_json::from_str(&job.spec_json)?)
}

/// The run of a leased job: its spec with the resolution the server stored
/// at submission, checked as a whole by the core (a server older than
/// leased resolutions sends none: the spec is resolved here then).
pub fn run(job: &pb::Job, spec: &TrainSpec) -> Result<ResolvedSpec, String> {
    if job.resolution_json.is_empty() {
        return spec.resolve().map_err(|e| format!("bad spec: {e}"));
    }
    let r: Resolution = serde_json::from_str(&job.resolution_json)
        .map_err(|e| format!("the job's resolution does not read back: {e}"))?;
    spec.with_resolution(r).map_err(|e| format!("bad resolution: {e}"))
}

/// The core options of a leased job (checked by the core when it trains).
pub fn train_options(o: Option<&pb::TrainOptions>) -> Result<TrainOptions, SpecError> {
    let o = o.ok_or(SpecError::Missing)?;
    Ok(TrainOptions {
        curve_every: o.curve_every,
        checkpoint_every: o.checkpoint_every,
        eval_episodes: o.eval_episodes as usize,
        compare_rules: o.compare_rules,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_core::algo::Algo;
    use rlflow_core::env::EnvName;
    use rlflow_core::spec::{BestRule, Variant};

    #[test]
    fn specs_cross_as_the_cores_document_and_bad_ones_are_named() {
        let spec = TrainSpec {
            variant: Variant::Authors,
            best: Some(BestRule::EvalPeak { every: 10, episodes: 5 }),
            ..TrainSpec::new(Algo::Ql, EnvName::Abc, 3, Some(500))
        }
        .with_overrides([("v", "0.5")])
        .unwrap();
        let job = pb::Job { spec_json: serde_json::to_string(&spec).unwrap(), ..Default::default() };
        assert_eq!(train_spec(&job).unwrap(), spec);
        let bad = pb::Job { spec_json: r#"{"algo":"dqn"}"#.into(), ..Default::default() };
        let e = train_spec(&bad).unwrap_err().to_string();
        assert!(e.contains("does not read back") && e.contains("dqn"), "{e}");
    }

    #[test]
    fn a_job_runs_the_resolution_it_was_leased_with() {
        let spec = TrainSpec::new(Algo::Ql, EnvName::Tgv, 3, Some(500));
        let resolved = spec.resolve().unwrap();
        let mut r = resolved.resolution();
        r.env.speed = 0.2;
        let job = |r: &Resolution| pb::Job {
            spec_json: serde_json::to_string(&spec).unwrap(),
            resolution_json: serde_json::to_string(r).unwrap(),
            ..Default::default()
        };
        // As leased, not as the presets would resolve it now.
        assert_eq!(run(&job(&r), &spec).unwrap().env.speed, 0.2);
        // A server older than leased resolutions: resolved here.
        let old = pb::Job { resolution_json: String::new(), ..job(&r) };
        assert_eq!(run(&old, &spec).unwrap(), resolved);
        r.env.speed = -1.0;
        let e = run(&job(&r), &spec).unwrap_err();
        assert!(e.starts_with("bad resolution") && e.contains("v"), "{e}");
        let garbled = pb::Job { resolution_json: "{".into(), ..job(&r) };
        assert!(run(&garbled, &spec).unwrap_err().contains("does not read back"));
    }

    #[test]
    fn options_cross_as_they_are() {
        let o = train_options(Some(&pb::TrainOptions {
            curve_every: 10,
            checkpoint_every: 7,
            eval_episodes: 50,
            compare_rules: true,
        }))
        .unwrap();
        assert_eq!((o.curve_every, o.checkpoint_every, o.eval_episodes, o.compare_rules), (10, 7, 50, true));
        assert!(train_options(None).is_err());
    }
}
