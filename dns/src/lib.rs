//! rlflow-dns: the pseudo-spectral direct numerical simulations of forced 2D
//! turbulence ([`dns`]) and of forced 3D homogeneous isotropic turbulence
//! ([`dns3d`]), and the memory-mappable frame dataset the 2D one writes
//! ([`dataset`]), from which the TURB environment interpolates its flow.
//!
//! A crate of its own because it is the slowest code to test and the one a
//! learner never touches: a change to a learner rebuilds none of it.

pub mod dataset;
pub mod dns;
pub mod dns3d;
