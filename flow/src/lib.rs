//! rlflow-flow: the physics of the navigation problem.
//!
//! The flows ([`flow`]: TGV, ABC and TURB interpolated from its record) and
//! their SIMD kernels over a [`flow::Swarm`] of agents; the environments
//! built on them ([`env`]: presets, observables, starts); the batched agent
//! dynamics the learners and the evaluator step ([`vecenv`]), also several
//! runs' batches as one ([`lockstep`]); the analytic
//! baseline policies ([`policy`]); and where data lives ([`paths`]).
//!
//! Adding a flow touches this crate only (plus its name in [`env`]): nothing
//! here knows about networks or learners.

pub mod env;
pub mod flow;
pub mod lockstep;
pub mod params;
pub mod paths;
pub mod policy;
pub mod preset;
pub mod vecenv;
