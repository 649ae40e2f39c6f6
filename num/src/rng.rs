//! Seeded, portable random streams.
//!
//! Every random choice in rlflow comes from a [`Rng`] derived from a user seed
//! and a stream number (an episode index, an environment slot, a purpose), so
//! results depend on the seed alone, never on thread scheduling. xoshiro256++
//! is fast, has a documented algorithm that will not change under us (unlike
//! `StdRng`), and its 256-bit state serialises into checkpoints.

use rand::SeedableRng;

/// The generator used everywhere in rlflow.
pub type Rng = rand_xoshiro::Xoshiro256PlusPlus;

/// SplitMix64 finaliser: a bijective mixer that decorrelates nearby inputs.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// An independent stream for `(seed, stream)`.
pub fn stream(seed: u64, stream: u64) -> Rng {
    Rng::seed_from_u64(mix64(seed ^ mix64(stream.wrapping_add(0x5851_f42d_4c95_7f2d))))
}

/// Purpose tags, so that two uses of the same seed never share a stream.
pub mod purpose {
    pub const EVAL_EPISODE: u64 = 1 << 40;
    pub const TRAIN_ENV: u64 = 2 << 40;
    pub const INIT: u64 = 3 << 40;
    pub const POLICY: u64 = 4 << 40;
    pub const NORMALISER: u64 = 5 << 40;
    pub const FLOW: u64 = 6 << 40;
    /// The training-split episodes on which the best-agent rule `eval_peak` judges.
    pub const BEST_AGENT: u64 = 7 << 40;
    /// Resampling of Table 3's bootstrap intervals.
    pub const BOOTSTRAP: u64 = 8 << 40;
    /// The configurations of a random-search sweep (plus the configuration's index).
    pub const SWEEP: u64 = 9 << 40;
    /// SAC: which transitions of the replay buffer each update draws.
    pub const REPLAY: u64 = 10 << 40;
    /// SAC: the noise of the actions drawn inside an update.
    pub const UPDATE_NOISE: u64 = 11 << 40;
}
