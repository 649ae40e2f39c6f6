//! rlflow-core: the science of rlflow, as a plain library.
//!
//! An agent swims at constant speed in a periodic flow, senses the local velocity
//! gradient and chooses its swimming direction once per decision interval; the
//! goal is to go as far as possible along `+z`. This crate holds the flows
//! ([`flow`]), the environments built on them ([`env`]), the batched agent
//! dynamics ([`vecenv`]), the analytic baseline policies ([`policy`]) and the
//! evaluator that scores a policy as the paper does ([`eval`]).
//!
//! Architecture invariant: nothing here is async and nothing touches the
//! network, so nothing here can fail for network reasons. Parallelism is data
//! parallelism over episodes (rayon), arranged so that results never depend on
//! the number of threads.

pub mod agent;
pub mod algo;
pub mod dataset;
pub mod dist;
pub mod dns;
pub mod env;
pub mod eval;
pub mod fastmath;
pub mod flow;
pub mod model;
pub mod nn;
pub mod normalise;
pub mod paths;
pub mod policy;
pub mod protocol;
pub mod rng;
pub mod spec;
pub mod stats;
pub mod sweep;
pub mod train;
pub mod vecenv;

pub use env::{EnvConfig, EnvName, Observable};
pub use eval::{evaluate, EvalConfig, EvalResult};
pub use policy::Policy;
