//! Branch-free `sin`/`cos` for the flow kernels.
//!
//! The analytic flows spend nearly all their time in trigonometry: one RK4
//! substep of a Taylor–Green agent costs four velocity evaluations, each a sine
//! and a cosine of both coordinates. `f64::sin_cos` calls into libm twice, with
//! branches that stop the compiler from vectorising a loop over agents. This
//! is the classic fdlibm kernel (Cody–Waite reduction by π/2 in three parts,
//! then the degree-13/14 minimax polynomials on [-π/4, π/4]) written without
//! branches, so a loop over many agents compiles to straight-line SIMD code.
//!
//! [`sin_cos_fused`] is the same kernel with fused multiply-adds (shorter
//! dependency chains, other last bits); TGV uses it, while ABC and the TURB
//! record's forcing keep [`sin_cos`], whose bits their pinned digests and
//! dataset hash hold.
//!
//! Accuracy: within a few ulp of libm for |x| < 1e5, far beyond what the flows
//! need (positions stay within a few hundred of the origin over an episode);
//! tested against `f64::sin`/`f64::cos` below.

const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
// π/2 split into three parts whose products with a small integer are exact.
const PIO2_1: f64 = 1.570_796_326_734_125_614_17;
const PIO2_2: f64 = 6.077_100_506_303_965_976_6e-11;
const PIO2_3: f64 = 2.022_266_248_711_166_455_8e-21;
// 1.5 * 2^52: adding it rounds to the nearest integer and leaves that integer
// in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

const S1: f64 = -1.666_666_666_666_663_243_48e-01;
const S2: f64 = 8.333_333_333_322_489_461_24e-03;
const S3: f64 = -1.984_126_982_985_794_931_34e-04;
const S4: f64 = 2.755_731_370_707_006_767_89e-06;
const S5: f64 = -2.505_076_025_340_686_341_95e-08;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;

const C1: f64 = 4.166_666_666_666_660_190_37e-02;
const C2: f64 = -1.388_888_888_887_410_957_49e-03;
const C3: f64 = 2.480_158_728_947_672_941_78e-05;
const C4: f64 = -2.755_731_435_139_066_330_35e-07;
const C5: f64 = 2.087_572_321_298_174_827_90e-09;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// `(sin x, cos x)`, branch-free (see the module docs for accuracy).
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    let shifted = x * TWO_OVER_PI + ROUND_MAGIC;
    let quadrant = shifted.to_bits();
    let j = shifted - ROUND_MAGIC;
    let r = ((x - j * PIO2_1) - j * PIO2_2) - j * PIO2_3;

    let z = r * r;
    let sin_r = r + r * z * (S1 + z * (S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)))));
    let cos_r = 1.0 - 0.5 * z + z * z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))));

    in_quadrant(quadrant, sin_r, cos_r)
}

/// `(sin x, cos x)` from the sine and cosine of the reduced argument and
/// the quadrant `q` (its low bits): `(s, c), (c, −s), (−s, −c), (−c, s)`.
#[inline(always)]
fn in_quadrant(quadrant: u64, sin_r: f64, cos_r: f64) -> (f64, f64) {
    let swap = quadrant & 1 == 1;
    let (s, c) = if swap { (cos_r, sin_r) } else { (sin_r, cos_r) };
    let sin_sign = (quadrant & 2) << 62;
    let cos_sign = ((quadrant + 1) & 2) << 62;
    (f64::from_bits(s.to_bits() ^ sin_sign), f64::from_bits(c.to_bits() ^ cos_sign))
}

/// [`sin_cos`] with fused multiply-adds: the same reduction and polynomials,
/// each `a · b + c` one rounding instead of two, so the dependency chain from
/// `x` to the result is about 40% shorter (a TGV substep of one agent is four
/// of these in a row). The flows whose bits are pinned elsewhere keep
/// [`sin_cos`]: the TURB record's forcing, ABC. Every instruction-set path
/// fuses (`f64::mul_add` is IEEE `fusedMultiplyAdd`: the hardware FMA in the
/// AVX2 and AVX-512 kernels, libm's exact `fma` on the baseline), so results
/// are the same bits on every machine.
#[inline(always)]
pub fn sin_cos_fused(x: f64) -> (f64, f64) {
    let shifted = x.mul_add(TWO_OVER_PI, ROUND_MAGIC);
    let quadrant = shifted.to_bits();
    let j = shifted - ROUND_MAGIC;
    let r = (-j).mul_add(PIO2_3, (-j).mul_add(PIO2_2, (-j).mul_add(PIO2_1, x)));

    let z = r * r;
    let ps = z.mul_add(z.mul_add(z.mul_add(z.mul_add(z.mul_add(S6, S5), S4), S3), S2), S1);
    let sin_r = (r * z).mul_add(ps, r);
    let pc = z.mul_add(z.mul_add(z.mul_add(z.mul_add(z.mul_add(C6, C5), C4), C3), C2), C1);
    let cos_r = (z * z).mul_add(pc, (-0.5f64).mul_add(z, 1.0));
    in_quadrant(quadrant, sin_r, cos_r)
}

/// Eight f64 lanes: one AVX-512 register, two AVX2 ones, four SSE2 ones.
/// Kernels written as loops over the lanes of such arrays compile to
/// straight-line vector code at whatever width the dispatch chose.
pub type Lanes = [f64; LANES];

/// [`sin_cos`] of every lane of `N` (any multiple of the vector width:
/// several independent vectors in flight hide the latency of the
/// polynomials' dependency chains).
#[inline(always)]
pub fn sin_cos_lanes<const N: usize>(x: &[f64; N]) -> ([f64; N], [f64; N]) {
    each_lane(x, sin_cos)
}

/// [`sin_cos_fused`] of every lane (as [`sin_cos_lanes`]).
#[inline(always)]
pub fn sin_cos_fused_lanes<const N: usize>(x: &[f64; N]) -> ([f64; N], [f64; N]) {
    each_lane(x, sin_cos_fused)
}

#[inline(always)]
fn each_lane<const N: usize>(x: &[f64; N], f: impl Fn(f64) -> (f64, f64)) -> ([f64; N], [f64; N]) {
    let (mut s, mut c) = ([0.0; N], [0.0; N]);
    for l in 0..N {
        (s[l], c[l]) = f(x[l]);
    }
    (s, c)
}

/// Which instruction set the process's kernels run with: the flows'
/// ([`crate::simd_fn!`]) and the networks' (`nn::simd::Isa`, derived from
/// this one). This is the process's one piece of global state: the level is
/// chosen once (the widest the CPU has, or narrower when `RLFLOW_SIMD` asks:
/// `portable`, `avx2` or `avx512`), and tests may narrow it with
/// [`limit_simd`]. Every level computes the same bits, so the choice is
/// speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    Baseline = 0,
    Avx2 = 1,
    Avx512 = 2,
}

impl SimdLevel {
    /// The name reported in `--json` documents and benchmarks: `portable`,
    /// `avx2` (AVX2 + FMA) or `avx512` (AVX-512 F/DQ + FMA).
    pub fn name(self) -> &'static str {
        match self {
            SimdLevel::Baseline => "portable",
            SimdLevel::Avx2 => "avx2",
            SimdLevel::Avx512 => "avx512",
        }
    }
}

/// No limit read yet: [`simd_level`] reads `RLFLOW_SIMD` on first use.
const LIMIT_UNSET: u8 = u8::MAX;
static SIMD_LIMIT: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(LIMIT_UNSET);

/// Use no wider instructions than `level` from now on, in the whole process
/// (all levels give the same bits; tests use this to run every path on a
/// machine that has the widest).
pub fn limit_simd(level: SimdLevel) {
    SIMD_LIMIT.store(level as u8, std::sync::atomic::Ordering::Relaxed);
}

/// The limit `RLFLOW_SIMD` asks for (none, or an unknown name: no limit).
fn limit_from_env() -> u8 {
    match std::env::var("RLFLOW_SIMD").ok().as_deref().map(str::trim) {
        Some("portable") => SimdLevel::Baseline as u8,
        Some("avx2") => SimdLevel::Avx2 as u8,
        _ => SimdLevel::Avx512 as u8,
    }
}

/// The widest level this CPU supports (the standard library caches the
/// detection), within the limit set by `RLFLOW_SIMD` or [`limit_simd`].
#[inline]
pub fn simd_level() -> SimdLevel {
    use std::sync::atomic::Ordering::Relaxed;
    let mut limit = SIMD_LIMIT.load(Relaxed);
    if limit == LIMIT_UNSET {
        limit = limit_from_env();
        // A concurrent `limit_simd` wins over the environment.
        let _ = SIMD_LIMIT.compare_exchange(LIMIT_UNSET, limit, Relaxed, Relaxed);
        limit = SIMD_LIMIT.load(Relaxed);
    }
    level_within(limit)
}

/// The widest level the CPU has at or below `limit`.
#[inline]
fn level_within(limit: u8) -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        if limit >= SimdLevel::Avx512 as u8
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("fma")
        {
            return SimdLevel::Avx512;
        }
        if limit >= SimdLevel::Avx2 as u8
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            return SimdLevel::Avx2;
        }
    }
    let _ = limit;
    SimdLevel::Baseline
}

/// The widest level this CPU has, whatever the limit (for tests that run
/// every level the host has).
pub fn widest_simd_level() -> SimdLevel {
    level_within(SimdLevel::Avx512 as u8)
}

/// Vectors of [`crate::fastmath::LANES`] agents that a flow kernel steps
/// together ([`crate::for_blocks`]): enough independent chains to hide the
/// sines' latency, few enough that the block's variables stay in registers.
/// AVX-512 has 32 registers of 8 lanes (4 vectors: 4 registers a variable);
/// AVX2 has 16 of 4 lanes, where a vector is already two registers and 4
/// vectors spill most of the RK4 state to the stack, so it takes 2. The
/// block changes no bit (every lane is the same operations), only speed.
#[inline]
pub fn block_vectors() -> usize {
    match simd_level() {
        SimdLevel::Avx512 => 4,
        SimdLevel::Avx2 | SimdLevel::Baseline => 1,
    }
}

/// Define `fn $name(args) -> R` that runs the `#[inline(always)]` kernel
/// `$kernel(args)` compiled for AVX-512 when the CPU has it, else for AVX2,
/// else for the baseline target ([`simd_level`]).
///
/// The kernel is inlined into one function per level, each compiled with
/// that level's target features (a closure handed to such a function would
/// be compiled on its own, for the baseline, once too big to inline).
/// Only the vector width changes: Rust never contracts `a * b + c` into a
/// fused multiply-add nor reassociates, so every build performs the same
/// IEEE operations in the same order and results are bit-identical on every
/// x86-64 machine — a requirement for reproducible runs across workers.
#[macro_export]
macro_rules! simd_fn {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $kernel:path;) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512dq")]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $kernel($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $kernel($($arg),*)
                }
                match $crate::fastmath::simd_level() {
                    // SAFETY: the CPU supports AVX-512F/DQ, checked by simd_level.
                    $crate::fastmath::SimdLevel::Avx512 => unsafe { avx512($($arg),*) },
                    // SAFETY: the CPU supports AVX2, checked by simd_level.
                    $crate::fastmath::SimdLevel::Avx2 => unsafe { avx2($($arg),*) },
                    $crate::fastmath::SimdLevel::Baseline => $kernel($($arg),*),
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                $kernel($($arg),*)
            }
        }
    };
}

/// Agents per SIMD batch: a [`Swarm`]'s arrays are padded to a multiple of it,
/// so that a flow's vector kernels never handle a partial vector. Eight f64
/// lanes fill one AVX-512 register (two AVX2 ones).
pub const LANES: usize = 8;

/// Run `$body` once per block of a padded batch of `$len` agents, with
/// `$first` the block's first agent and `$n` its size as a constant (one to
/// four vectors of [`LANES`], at most [`rlflow_num::fastmath::block_vectors`]).
/// The vectors are spread evenly over the blocks, so that no block is a lone
/// vector (one dependency chain, latency-bound) when the batch is not a
/// multiple of the block: 100 agents go as 32 + 24 + 24 + 24, not 32 + 32 +
/// 32 + 8 (AVX-512), or 16 + … + 16 + 8 + 8 … evenly (AVX2).
#[macro_export]
macro_rules! for_blocks {
    ($len:expr, |$first:ident, $n:ident| $body:expr) => {{
        let vectors = $len / $crate::fastmath::LANES;
        let blocks = vectors.div_ceil($crate::fastmath::block_vectors());
        let mut $first = 0;
        for b in 0..blocks {
            let size = vectors / blocks + usize::from(b < vectors % blocks);
            match size {
                4 => {
                    const $n: usize = 4 * $crate::fastmath::LANES;
                    $body
                }
                3 => {
                    const $n: usize = 3 * $crate::fastmath::LANES;
                    $body
                }
                2 => {
                    const $n: usize = 2 * $crate::fastmath::LANES;
                    $body
                }
                _ => {
                    const $n: usize = $crate::fastmath::LANES;
                    $body
                }
            }
            $first += size * $crate::fastmath::LANES;
        }
    }};
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulp_err(a: f64, b: f64) -> f64 {
        // Error in units of the last place of 1.0: the natural scale for a
        // function bounded by one.
        (a - b).abs() / f64::EPSILON
    }

    #[test]
    fn matches_libm_over_a_wide_range() {
        for (name, f) in [("sin_cos", sin_cos as fn(f64) -> (f64, f64)), ("sin_cos_fused", sin_cos_fused)] {
            let mut worst: f64 = 0.0;
            let n = 200_000;
            for i in 0..n {
                let x = -1000.0 + 2000.0 * (i as f64 + 0.37) / n as f64;
                let (s, c) = f(x);
                worst = worst.max(ulp_err(s, x.sin())).max(ulp_err(c, x.cos()));
            }
            assert!(worst < 4.0, "{name}: worst error {worst} ulp");
        }
    }

    #[test]
    fn the_fused_form_differs_from_the_plain_one_only_in_rounding() {
        // Not the same bits (that is the point), but within an ulp or two.
        let (mut differ, n) = (0, 100_000);
        for i in 0..n {
            let x = -50.0 + 100.0 * (i as f64 + 0.61) / n as f64;
            let ((s, c), (fs, fc)) = (sin_cos(x), sin_cos_fused(x));
            assert!(ulp_err(s, fs) <= 4.0 && ulp_err(c, fc) <= 4.0, "x={x}");
            differ += usize::from(s != fs || c != fc);
        }
        assert!(differ > 0, "the fused form gave the plain form's bits everywhere");
    }

    #[test]
    fn exact_at_special_points() {
        for f in [sin_cos as fn(f64) -> (f64, f64), sin_cos_fused] {
            let (s, c) = f(0.0);
            assert_eq!((s, c), (0.0, 1.0));
            for k in -8..=8 {
                let x = k as f64 * std::f64::consts::FRAC_PI_2;
                let (s, c) = f(x);
                assert!(ulp_err(s, x.sin()) < 2.0 && ulp_err(c, x.cos()) < 2.0, "x={x}");
            }
        }
    }
}
