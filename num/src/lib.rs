//! rlflow-num: the numerics every room of rlflow shares.
//!
//! [`fastmath`] holds the process's one SIMD level (the single piece of
//! global state in the simulation and learning crates, chosen once and
//! narrowed only by tests or `RLFLOW_SIMD`), the batch width of the flows'
//! kernels and the vectorised sines they use. [`rng`] holds the seeded
//! streams every random choice is drawn from. Both sit below the flows and
//! the networks so that neither depends on the other.

pub mod fastmath;
pub mod rng;
