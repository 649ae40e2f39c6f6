//! A 16-lane `f32` vector with one meaning on every machine.
//!
//! The fast networks ([`super::net`]) are written once against [`V16`] and
//! compiled three times: for AVX-512 (one `zmm` register), for AVX2 + FMA
//! (two `ymm` registers) and for any other target (a plain `[f32; 16]`).
//! [`Isa::detect`] follows the process's one SIMD choice
//! ([`rlflow_num::fastmath::simd_level`]).
//!
//! The lane count is the same everywhere, and so is every operation: each
//! lane is a sequence of correctly rounded IEEE operations (`fma` rounds once
//! on every path; the portable one calls the C library's `fmaf`), and the one
//! horizontal operation, [`V16::hsum`], adds in a fixed tree. So a network
//! computes bit-identical results on every machine whatever instruction set
//! it uses — a resumed run may move to another worker and continue exactly.
//! Only speed differs: the portable path is for machines without FMA, which
//! the training service does not expect.
//!
//! Why not a crate: `wide` picks its instructions at compile time (baseline
//! x86-64 means SSE2), and `pulp` gives each instruction set its own lane
//! count, so sums would be split differently on different machines.

/// Sixteen `f32` lanes, with the operations the network kernels need.
///
/// # Safety
/// Implementations for an instruction set may only be *called* from code
/// compiled with that instruction set enabled (see [`Isa`]), which the
/// dispatching functions of [`super::net`] guarantee.
pub(crate) unsafe trait V16: Copy {
    /// How many vectors of accumulators a kernel tile may keep in registers.
    const ACC_BUDGET: usize;
    /// How a product's tiles use the registers (see `kernels::tile_shape`).
    const TILE: super::kernels::Tiling = super::kernels::Tiling::Budget;

    fn splat(x: f32) -> Self;
    /// # Safety
    /// `p` must be valid for reading 16 `f32`.
    unsafe fn load(p: *const f32) -> Self;
    /// # Safety
    /// `p` must be valid for writing 16 `f32`.
    unsafe fn store(self, p: *mut f32);
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    fn sqrt(self) -> Self;
    /// `self · b + c`, rounded once.
    fn mul_add(self, b: Self, c: Self) -> Self;
    /// Per lane `if self > o { self } else { o }` (x86's `max`, also for NaN).
    fn max(self, o: Self) -> Self;
    /// Per lane `if self > 0 { t } else { f }`.
    fn select_positive(self, t: Self, f: Self) -> Self;
    /// Per lane `if |self| < t { 0 } else { self }`.
    fn zero_below(self, t: Self) -> Self;
    /// `2ⁿ` for lanes holding integers `n` in `[-126, 127]`.
    fn pow2i(self) -> Self;
    /// Sum of the lanes: `(l + h)` of the two halves, recursively (8, 4, 2, 1).
    fn hsum(self) -> f32;
    /// The 16 × 16 transpose: lane `j` of output `i` is lane `i` of input `j`.
    fn transpose16(rows: [Self; 16]) -> [Self; 16];

    #[inline(always)]
    fn zero() -> Self {
        Self::splat(0.0)
    }
}

/// The instruction set a network pass is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// `[f32; 16]` lanes: any target.
    Portable,
    /// Two 8-lane AVX2 registers with FMA.
    Avx2,
    /// One 16-lane AVX-512 register.
    Avx512,
}

impl Isa {
    /// The instruction set of the process's one SIMD choice
    /// ([`rlflow_num::fastmath::simd_level`]: the widest the CPU has, within
    /// `RLFLOW_SIMD` and any test's limit), so that flows and networks
    /// always run at the same level.
    pub fn detect() -> Isa {
        match rlflow_num::fastmath::simd_level() {
            rlflow_num::fastmath::SimdLevel::Avx512 => Isa::Avx512,
            rlflow_num::fastmath::SimdLevel::Avx2 => Isa::Avx2,
            rlflow_num::fastmath::SimdLevel::Baseline => Isa::Portable,
        }
    }

    fn best() -> Isa {
        match rlflow_num::fastmath::widest_simd_level() {
            rlflow_num::fastmath::SimdLevel::Avx512 => Isa::Avx512,
            rlflow_num::fastmath::SimdLevel::Avx2 => Isa::Avx2,
            rlflow_num::fastmath::SimdLevel::Baseline => Isa::Portable,
        }
    }

    /// Every instruction set this CPU runs (for tests that compare them).
    pub fn available() -> Vec<Isa> {
        let best = Self::best();
        [Isa::Portable, Isa::Avx2, Isa::Avx512].into_iter().filter(|&i| i as u8 <= best as u8).collect()
    }
}

/// Define `pub(crate) unsafe fn $name(isa: Isa, args…)`, which runs the
/// generic `#[inline(always)]` function `$kernel::<V>(args…)` compiled for
/// `isa`: one copy per instruction set, each with its target features, so
/// that everything the kernel inlines is compiled with them.
///
/// Callers must pass an `isa` the CPU supports ([`Isa::detect`],
/// [`Isa::available`]) and meet the kernel's own safety contract.
macro_rules! entry_point {
    ($(#[$doc:meta])* $name:ident => $kernel:ident ( $($arg:ident : $ty:ty),* $(,)? ) $(-> $ret:ty)?) => {
        $(#[$doc])*
        #[allow(clippy::too_many_arguments, unused_unsafe)]
        pub(crate) unsafe fn $name(isa: $crate::simd::Isa, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512dq,fma,avx2")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                // SAFETY: forwarded from the entry point's contract.
                unsafe { $kernel::<$crate::simd::Avx512>($($arg),*) }
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                // SAFETY: forwarded from the entry point's contract.
                unsafe { $kernel::<$crate::simd::Avx2>($($arg),*) }
            }
            match isa {
                // SAFETY: the caller passes an instruction set the CPU has.
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Isa::Avx512 => unsafe { avx512($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Isa::Avx2 => unsafe { avx2($($arg),*) },
                // SAFETY: the portable lanes run anywhere.
                _ => unsafe { $kernel::<$crate::simd::Portable>($($arg),*) },
            }
        }
    };
}
pub(crate) use entry_point;

/// The portable lanes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Portable([f32; 16]);

#[inline(always)]
fn lanes(f: impl Fn(usize) -> f32) -> Portable {
    Portable(std::array::from_fn(f))
}

// SAFETY: plain Rust, valid on every target.
unsafe impl V16 for Portable {
    const ACC_BUDGET: usize = 4;

    #[inline(always)]
    fn splat(x: f32) -> Self {
        Portable([x; 16])
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        // SAFETY: the caller guarantees 16 readable lanes.
        Portable(unsafe { p.cast::<[f32; 16]>().read_unaligned() })
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        // SAFETY: the caller guarantees 16 writable lanes.
        unsafe { p.cast::<[f32; 16]>().write_unaligned(self.0) }
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        lanes(|i| self.0[i] + o.0[i])
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        lanes(|i| self.0[i] - o.0[i])
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        lanes(|i| self.0[i] * o.0[i])
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        lanes(|i| self.0[i] / o.0[i])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        lanes(|i| self.0[i].sqrt())
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        lanes(|i| self.0[i].mul_add(b.0[i], c.0[i]))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        lanes(|i| if self.0[i] > o.0[i] { self.0[i] } else { o.0[i] })
    }
    #[inline(always)]
    fn select_positive(self, t: Self, f: Self) -> Self {
        lanes(|i| if self.0[i] > 0.0 { t.0[i] } else { f.0[i] })
    }
    #[inline(always)]
    fn zero_below(self, t: Self) -> Self {
        lanes(|i| if self.0[i].abs() < t.0[i] { 0.0 } else { self.0[i] })
    }
    #[inline(always)]
    fn pow2i(self) -> Self {
        lanes(|i| f32::from_bits((((self.0[i] as i32) + 127) as u32) << 23))
    }
    #[inline(always)]
    fn hsum(self) -> f32 {
        let mut v = self.0;
        let mut n = 16;
        while n > 1 {
            n /= 2;
            for i in 0..n {
                v[i] += v[i + n];
            }
        }
        v[0]
    }
    #[inline(always)]
    fn transpose16(rows: [Self; 16]) -> [Self; 16] {
        std::array::from_fn(|i| lanes(|j| rows[j].0[i]))
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::V16;
    use std::arch::x86_64::*;

    /// One AVX-512 register.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx512(__m512);

    // SAFETY: only called under `dispatch!`'s AVX-512 arm (see the trait).
    // Every intrinsic below is a single correctly rounded lane-wise operation.
    unsafe impl V16 for Avx512 {
        const ACC_BUDGET: usize = 24;

        #[inline(always)]
        fn splat(x: f32) -> Self {
            unsafe { Avx512(_mm512_set1_ps(x)) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            unsafe { Avx512(_mm512_loadu_ps(p)) }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            unsafe { _mm512_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_add_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_sub_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_mul_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_div_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            unsafe { Avx512(_mm512_sqrt_ps(self.0)) }
        }
        #[inline(always)]
        fn mul_add(self, b: Self, c: Self) -> Self {
            unsafe { Avx512(_mm512_fmadd_ps(self.0, b.0, c.0)) }
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            // vmaxps returns its second operand unless the first is greater.
            unsafe { Avx512(_mm512_max_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn select_positive(self, t: Self, f: Self) -> Self {
            unsafe {
                let m = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(self.0, _mm512_setzero_ps());
                Avx512(_mm512_mask_blend_ps(m, f.0, t.0))
            }
        }
        #[inline(always)]
        fn zero_below(self, t: Self) -> Self {
            unsafe {
                let m = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(_mm512_abs_ps(self.0), t.0);
                Avx512(_mm512_mask_blend_ps(m, self.0, _mm512_setzero_ps()))
            }
        }
        #[inline(always)]
        fn pow2i(self) -> Self {
            unsafe {
                let n = _mm512_cvttps_epi32(self.0);
                let e = _mm512_slli_epi32::<23>(_mm512_add_epi32(n, _mm512_set1_epi32(127)));
                Avx512(_mm512_castsi512_ps(e))
            }
        }
        #[inline(always)]
        fn hsum(self) -> f32 {
            unsafe {
                let lo = _mm512_castps512_ps256(self.0);
                let hi = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(self.0)));
                hsum8(_mm256_add_ps(lo, hi))
            }
        }
        #[inline(always)]
        fn transpose16(rows: [Self; 16]) -> [Self; 16] {
            unsafe {
                let r = rows.map(|x| x.0);
                // Pairs of rows interleaved, then pairs of pairs: 4 × 4 blocks
                // transposed inside each 128-bit lane.
                let t: [__m512; 16] = std::array::from_fn(|i| {
                    let (a, b) = (r[2 * (i / 2)], r[2 * (i / 2) + 1]);
                    if i % 2 == 0 {
                        _mm512_unpacklo_ps(a, b)
                    } else {
                        _mm512_unpackhi_ps(a, b)
                    }
                });
                let u: [__m512; 16] = std::array::from_fn(|i| {
                    // Within each group of 4 rows: (t0,t2) lo/hi, (t1,t3) lo/hi.
                    let g = 4 * (i / 4);
                    let (a, b) = (t[g + (i % 4) / 2], t[g + 2 + (i % 4) / 2]);
                    if i % 2 == 0 {
                        _mm512_shuffle_ps::<0x44>(a, b)
                    } else {
                        _mm512_shuffle_ps::<0xEE>(a, b)
                    }
                });
                // Then the 128-bit blocks: groups 4 apart, then 8 apart.
                let v: [__m512; 16] = std::array::from_fn(|i| {
                    let g = 8 * (i / 8);
                    let (a, b) = (u[g + i % 4], u[g + 4 + i % 4]);
                    if i % 8 < 4 {
                        _mm512_shuffle_f32x4::<0x88>(a, b)
                    } else {
                        _mm512_shuffle_f32x4::<0xDD>(a, b)
                    }
                });
                std::array::from_fn(|i| {
                    let (a, b) = (v[i % 8], v[8 + i % 8]);
                    Avx512(if i < 8 { _mm512_shuffle_f32x4::<0x88>(a, b) } else { _mm512_shuffle_f32x4::<0xDD>(a, b) })
                })
            }
        }
    }

    /// `(l + h)` of the halves of 8 lanes, recursively.
    #[inline(always)]
    fn hsum8(v: __m256) -> f32 {
        unsafe {
            let q = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
            let d = _mm_add_ps(q, _mm_movehl_ps(q, q));
            let s = _mm_add_ss(d, _mm_shuffle_ps::<0b01>(d, d));
            _mm_cvtss_f32(s)
        }
    }

    /// Two AVX2 registers: lanes 0–7 and 8–15.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx2(__m256, __m256);

    macro_rules! both {
        ($f:ident, $a:expr, $b:expr) => {
            unsafe { Avx2($f($a.0, $b.0), $f($a.1, $b.1)) }
        };
    }

    // SAFETY: only called under `dispatch!`'s AVX2 arm (see the trait).
    unsafe impl V16 for Avx2 {
        const ACC_BUDGET: usize = 6;
        const TILE: crate::kernels::Tiling = crate::kernels::Tiling::Sixteen;

        #[inline(always)]
        fn splat(x: f32) -> Self {
            unsafe { Avx2(_mm256_set1_ps(x), _mm256_set1_ps(x)) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            unsafe { Avx2(_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            unsafe {
                _mm256_storeu_ps(p, self.0);
                _mm256_storeu_ps(p.add(8), self.1);
            }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            both!(_mm256_add_ps, self, o)
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            both!(_mm256_sub_ps, self, o)
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            both!(_mm256_mul_ps, self, o)
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            both!(_mm256_div_ps, self, o)
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            unsafe { Avx2(_mm256_sqrt_ps(self.0), _mm256_sqrt_ps(self.1)) }
        }
        #[inline(always)]
        fn mul_add(self, b: Self, c: Self) -> Self {
            unsafe { Avx2(_mm256_fmadd_ps(self.0, b.0, c.0), _mm256_fmadd_ps(self.1, b.1, c.1)) }
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            both!(_mm256_max_ps, self, o)
        }
        #[inline(always)]
        fn select_positive(self, t: Self, f: Self) -> Self {
            unsafe {
                let z = _mm256_setzero_ps();
                let m0 = _mm256_cmp_ps::<_CMP_GT_OQ>(self.0, z);
                let m1 = _mm256_cmp_ps::<_CMP_GT_OQ>(self.1, z);
                Avx2(_mm256_blendv_ps(f.0, t.0, m0), _mm256_blendv_ps(f.1, t.1, m1))
            }
        }
        #[inline(always)]
        fn zero_below(self, t: Self) -> Self {
            unsafe {
                let sign = _mm256_set1_ps(-0.0);
                let z = _mm256_setzero_ps();
                let m0 = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_andnot_ps(sign, self.0), t.0);
                let m1 = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_andnot_ps(sign, self.1), t.1);
                Avx2(_mm256_blendv_ps(self.0, z, m0), _mm256_blendv_ps(self.1, z, m1))
            }
        }
        #[inline(always)]
        fn pow2i(self) -> Self {
            unsafe {
                let bias = _mm256_set1_epi32(127);
                let e0 = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvttps_epi32(self.0), bias));
                let e1 = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvttps_epi32(self.1), bias));
                Avx2(_mm256_castsi256_ps(e0), _mm256_castsi256_ps(e1))
            }
        }
        #[inline(always)]
        fn hsum(self) -> f32 {
            unsafe { hsum8(_mm256_add_ps(self.0, self.1)) }
        }
        #[inline(always)]
        fn transpose16(rows: [Self; 16]) -> [Self; 16] {
            // Four 8 × 8 blocks: output rows 0–7 are (block 00ᵀ, block 10ᵀ),
            // rows 8–15 (block 01ᵀ, block 11ᵀ).
            let lo0 = transpose8(std::array::from_fn(|i| rows[i].0));
            let hi0 = transpose8(std::array::from_fn(|i| rows[i].1));
            let lo1 = transpose8(std::array::from_fn(|i| rows[8 + i].0));
            let hi1 = transpose8(std::array::from_fn(|i| rows[8 + i].1));
            std::array::from_fn(|i| if i < 8 { Avx2(lo0[i], lo1[i]) } else { Avx2(hi0[i - 8], hi1[i - 8]) })
        }
    }

    /// The 8 × 8 transpose of AVX2 registers.
    #[inline(always)]
    fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
        unsafe {
            let t: [__m256; 8] = std::array::from_fn(|i| {
                let (a, b) = (r[2 * (i / 2)], r[2 * (i / 2) + 1]);
                if i % 2 == 0 {
                    _mm256_unpacklo_ps(a, b)
                } else {
                    _mm256_unpackhi_ps(a, b)
                }
            });
            let u: [__m256; 8] = std::array::from_fn(|i| {
                let g = 4 * (i / 4);
                let (a, b) = (t[g + (i % 4) / 2], t[g + 2 + (i % 4) / 2]);
                if i % 2 == 0 {
                    _mm256_shuffle_ps::<0x44>(a, b)
                } else {
                    _mm256_shuffle_ps::<0xEE>(a, b)
                }
            });
            std::array::from_fn(|i| {
                let (a, b) = (u[i % 4], u[4 + i % 4]);
                if i < 4 {
                    _mm256_permute2f128_ps::<0x20>(a, b)
                } else {
                    _mm256_permute2f128_ps::<0x31>(a, b)
                }
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every operation of every instruction set, lane by lane, against the portable lanes.
    #[inline(always)]
    unsafe fn ops<V: V16>(a: &[f32; 16], b: &[f32; 16], c: &[f32; 16]) -> Vec<[f32; 16]> {
        let mut out = Vec::new();
        let mut put = |v: V| {
            let mut x = [0.0; 16];
            // SAFETY: x has 16 lanes.
            unsafe { v.store(x.as_mut_ptr()) };
            out.push(x);
        };
        // SAFETY: the arrays have 16 lanes.
        let (va, vb, vc) = unsafe { (V::load(a.as_ptr()), V::load(b.as_ptr()), V::load(c.as_ptr())) };
        put(va.add(vb));
        put(va.sub(vb));
        put(va.mul(vb));
        put(va.div(vb));
        put(va.mul(va).sqrt());
        put(va.mul_add(vb, vc));
        put(va.max(vb));
        put(va.select_positive(vb, vc));
        put(vc.zero_below(V::splat(5e-5)));
        put(V::splat(-3.0).pow2i());
        put(V::splat(va.hsum()));
        out
    }

    #[inline(always)]
    unsafe fn transpose<V: V16>(m: &[f32; 256]) -> [f32; 256] {
        // SAFETY: 16 rows of 16 lanes.
        let rows: [V; 16] = std::array::from_fn(|i| unsafe { V::load(m.as_ptr().add(16 * i)) });
        let mut out = [0.0; 256];
        for (i, r) in V::transpose16(rows).iter().enumerate() {
            // SAFETY: as above.
            unsafe { r.store(out.as_mut_ptr().add(16 * i)) };
        }
        out
    }

    #[test]
    fn the_transpose_transposes_on_every_instruction_set() {
        entry_point!(transpose_on => transpose(m: &[f32; 256]) -> [f32; 256]);
        let m: [f32; 256] = std::array::from_fn(|k| k as f32);
        for isa in Isa::available() {
            // SAFETY: an available instruction set.
            let t = unsafe { transpose_on(isa, &m) };
            for i in 0..16 {
                for j in 0..16 {
                    assert_eq!(t[16 * i + j], m[16 * j + i], "{isa:?} ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn every_instruction_set_computes_the_same_bits() {
        let a: [f32; 16] = std::array::from_fn(|i| (i as f32 - 7.3) * 0.37 + 1e-3);
        let b: [f32; 16] = std::array::from_fn(|i| 1.7 - (i as f32) * 0.11);
        let c: [f32; 16] = std::array::from_fn(|i| (i as f32).sin() * 1e-4);
        entry_point!(ops_on => ops(a: &[f32; 16], b: &[f32; 16], c: &[f32; 16]) -> Vec<[f32; 16]>);
        // SAFETY: plain lanes.
        let want = unsafe { ops::<Portable>(&a, &b, &c) };
        // fma is rounded once: it differs from a·b + c rounded twice here.
        assert!((0..16).any(|i| want[5][i] != a[i] * b[i] + c[i]));
        assert_eq!(want[9], [0.125; 16]);
        assert!(want[8].contains(&0.0) && want[8].iter().any(|&x| x != 0.0));
        for isa in Isa::available() {
            // SAFETY: an available instruction set.
            let got = unsafe { ops_on(isa, &a, &b, &c) };
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                let (g, w): (Vec<u32>, Vec<u32>) =
                    (g.iter().map(|x| x.to_bits()).collect(), w.iter().map(|x| x.to_bits()).collect());
                assert_eq!(g, w, "{isa:?}, operation {k}");
            }
        }
    }
}
