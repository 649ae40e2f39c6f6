//! rlflow's gRPC API, generated from `proto/rlflow.proto` (nothing else lives here).
//!
//! Conversions from core types to these wire types live in the worker, which
//! is the only crate that joins the core to the network.

#![allow(clippy::all, missing_docs)]

pub mod v1 {
    tonic::include_proto!("rlflow.v1");
}

pub use v1::*;
