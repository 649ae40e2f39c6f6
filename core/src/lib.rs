//! rlflow-core: the science of rlflow, as a plain library.
//!
//! An agent swims at constant speed in a periodic flow, senses the local velocity
//! gradient and chooses its swimming direction once per decision interval; the
//! goal is to go as far as possible along `+z`. This crate holds the learners
//! ([`algo`]), the agents they produce and the files those are saved in
//! ([`agent`], [`model`]), the training loop ([`train`]), the evaluator that
//! scores a policy as the paper does ([`eval`]) and the experiment contract:
//! specifications, protocols, statistics and sweeps ([`spec`], [`protocol`],
//! [`stats`], [`sweep`]). The physics lives in `rlflow-flow` (with the DNS in
//! `rlflow-dns`) and the networks in `rlflow-nn`; this crate re-exports them
//! under their module names, so that the service crates name one dependency.
//!
//! Architecture invariant: nothing here is async and nothing touches the
//! network, so nothing here can fail for network reasons. Parallelism is data
//! parallelism over episodes (rayon), arranged so that results never depend on
//! the number of threads.

pub mod agent;
pub mod algo;
pub mod eval;
pub mod model;
pub mod normalise;
pub mod overrides;
pub mod protocol;
pub mod spec;
pub mod stats;
pub mod sweep;
pub mod train;

// The rooms below, under the names the service crates and the Python
// package use: they depend on this crate alone.
pub use rlflow_dns::{dataset, dns, dns3d};
pub use rlflow_flow::{env, flow, lockstep, paths, policy, vecenv};
pub use rlflow_nn as nn;
pub use rlflow_nn::dist;
pub use rlflow_num::{fastmath, rng};

pub use env::{EnvConfig, EnvName, Observable};
pub use eval::{evaluate, EvalConfig, EvalResult};
pub use policy::Policy;
