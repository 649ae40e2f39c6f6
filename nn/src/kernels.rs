//! The arithmetic of the fast networks, generic in the vector type.
//!
//! Every function here is `#[inline(always)]` so that it is compiled inside
//! the instruction-set-specific entry points at the bottom (see
//! [`super::simd`]); those are the only ones the network code calls.
//!
//! One product shape covers all three passes of a dense layer:
//! `C[i, ·] = Σ_p A(i, p) · B[p, ·]`, where a row of `B` and of `C` is a run
//! of 16-lane vectors and `A` is read one scalar at a time (broadcast) through
//! arbitrary strides. The forward pass (`A` = the inputs, `B` = the weights
//! stored input-major), the weight gradient (`A` = the inputs transposed, `B`
//! = the output gradients) and the input gradient (`A` = the output gradients,
//! `B` = the weights stored output-major) differ only in strides. Each element
//! of `C` is one chain of fused multiply-adds in increasing `p`, whatever the
//! tile it falls in, so results do not depend on the batch size, on a row's
//! place in the batch or on the instruction set. Nothing is packed or
//! allocated: at these sizes (K ≤ 101, at most 8 vectors per row) the
//! operands stay in L1/L2 and packing would cost more than it saves.

#[cfg(test)]
use super::simd::Isa;
use super::simd::{entry_point, V16};

/// What a finished tile of the product becomes.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Epilogue {
    /// The product itself.
    Store,
    /// ELU of the product (a hidden layer's forward pass).
    Elu,
    /// The product times ELU′ of the layer output stored at `x` (row stride
    /// `ldx`, the same shape as C): the backward pass through an activation.
    EluGrad { x: *const f32, ldx: usize },
}

/// Largest tile: rows × vectors of accumulators.
const MAX_ROWS: usize = 8;
const MAX_VECS: usize = 8;

/// `expm1(x)` for `x ≤ 0` (larger lanes are clamped to 0): `x = n ln 2 + r`
/// with `|r| ≤ ln 2 / 2`, `expm1 = 2ⁿ expm1(r) + (2ⁿ − 1)`, and `expm1(r)` by
/// its Taylor series to `r⁷` (truncation below 0.25 ulp). Within 2 ulp of the
/// exact value (checked against `f64::exp_m1` in the tests).
#[inline(always)]
pub(crate) fn expm1_nonpositive<V: V16>(x: V) -> V {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer
    const INV_LN2: f32 = std::f32::consts::LOG2_E;
    // ln 2 = LN2_HI + LN2_LO, LN2_HI with few bits so that n · LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_375;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let xn = x.select_positive(V::zero(), x).max(V::splat(-30.0));
    let n = xn.mul_add(V::splat(INV_LN2), V::splat(MAGIC)).sub(V::splat(MAGIC));
    let r = n.mul_add(V::splat(-LN2_HI), xn);
    let r = n.mul_add(V::splat(-LN2_LO), r);
    let mut q = V::splat(1.0 / 5040.0);
    for c in [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5] {
        q = q.mul_add(r, V::splat(c));
    }
    let p = q.mul_add(r.mul(r), r);
    let s = n.pow2i();
    s.mul_add(p, s.sub(V::splat(1.0)))
}

/// `elu(x) = x` for `x > 0`, `eˣ − 1` otherwise (α = 1).
#[inline(always)]
pub(crate) fn elu<V: V16>(x: V) -> V {
    x.select_positive(x, expm1_nonpositive(x))
}

/// ELU′ from the ELU's output `y`: 1 for `y > 0`, `y + 1` otherwise.
#[inline(always)]
pub(crate) fn elu_grad<V: V16>(y: V) -> V {
    let one = V::splat(1.0);
    y.select_positive(one, y.add(one))
}

/// One tile: `MR` rows × `NR` vectors of C over the whole of K.
///
/// # Safety
/// The pointers must cover the tile as [`gemm`] describes.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<V: V16, const MR: usize, const NR: usize>(
    k: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    epi: Epilogue,
) {
    let mut acc = [[V::zero(); NR]; MR];
    for p in 0..k {
        // SAFETY (whole function): the caller guarantees every index below.
        let bp = unsafe { b.add(p * ldb) };
        let mut bv = [V::zero(); NR];
        for (v, x) in bv.iter_mut().enumerate() {
            *x = unsafe { V::load(bp.add(16 * v)) };
        }
        for (r, row) in acc.iter_mut().enumerate() {
            let ar = V::splat(unsafe { *a.add(r * rsa + p * csa) });
            for (x, b) in row.iter_mut().zip(&bv) {
                *x = ar.mul_add(*b, *x);
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (v, &x) in row.iter().enumerate() {
            let y = match epi {
                Epilogue::Store => x,
                Epilogue::Elu => elu(x),
                Epilogue::EluGrad { x: out, ldx } => x.mul(elu_grad(unsafe { V::load(out.add(r * ldx + 16 * v)) })),
            };
            unsafe { y.store(c.add(r * ldc + 16 * v)) };
        }
    }
}

/// The tile `(rows, vectors)` for a product of `m` rows with `nv` vectors
/// left to cover: the instruction set's [`V16::ACC_BUDGET`] shared out,
/// unless its [`V16::TILE`] says otherwise. The tiling changes no bit (each
/// element is the same chain whatever tile it falls in), only speed.
#[inline(always)]
fn tile_shape<V: V16>(m: usize, nv: usize) -> (usize, usize) {
    match V::TILE {
        Tiling::Budget => {
            // Many rows: tiles of at most 4 vectors (B's block is then 4
            // vectors wide, stays in L1 across the rows, and tiles have 6
            // rows to share each load of B); a few rows: as many vectors as
            // fit, for more independent chains. (Measured at the critic's
            // shapes; blocking K as well was slower.)
            let max_vecs = V::ACC_BUDGET.min(if m >= 8 { 4 } else { MAX_VECS });
            let nr = nv.min(max_vecs);
            ((V::ACC_BUDGET / nr).clamp(1, MAX_ROWS), nr)
        }
        Tiling::Sixteen => {
            // Sixteen registers of 8 lanes, two to a vector: 6 rows × 1
            // vector is 12 accumulators, 2 registers for the row of B and 1
            // for the broadcast (the classic 6 × 16 kernel), 12 independent
            // chains for the two FMA pipes. Below 4 rows that is too few
            // chains, so one row takes up to 7 vectors (14 accumulators, B
            // read by the FMAs straight from memory). Every wider tile of
            // several rows spills accumulators to the stack.
            if m >= 4 {
                (6, 1)
            } else {
                (1, nv.min(7))
            }
        }
    }
}

/// How an instruction set shares its registers among a tile's accumulators.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Tiling {
    /// `ACC_BUDGET` vectors of accumulators, shared as [`tile_shape`] says.
    Budget,
    /// Sixteen 8-lane registers (AVX2): see [`tile_shape`].
    Sixteen,
}

/// `C (m × nv vectors) = Σ_{p < k} A(i, p) · B[p]`, then `epi`.
///
/// `A(i, p)` is `a[i·rsa + p·csa]`; row `p` of B starts at `b + p·ldb`, row
/// `i` of C at `c + i·ldc`, each `16·nv` floats long.
///
/// # Safety
/// Every element named above must be in bounds, C must not overlap A or B,
/// and for `EluGrad` the pointer must cover C's shape with its stride.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm<V: V16>(
    m: usize,
    k: usize,
    nv: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    epi: Epilogue,
) {
    let mut v0 = 0;
    while v0 < nv {
        let (full, nr) = tile_shape::<V>(m, nv - v0);
        let mut i = 0;
        while i < m {
            let mr = (m - i).min(full);
            // SAFETY: offsets inside the operands the caller vouched for.
            unsafe {
                let (a, b, c) = (a.add(i * rsa), b.add(16 * v0), c.add(i * ldc + 16 * v0));
                let epi = match epi {
                    Epilogue::EluGrad { x, ldx } => Epilogue::EluGrad { x: x.add(i * ldx + 16 * v0), ldx },
                    e => e,
                };
                tile_dispatch::<V>(mr, nr, k, a, rsa, csa, b, ldb, c, ldc, epi);
            }
            i += mr;
        }
        v0 += nr;
    }
}

/// The tile for `(mr, nr)`, `mr · nr ≤ 24`, both at most 8.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_dispatch<V: V16>(
    mr: usize,
    nr: usize,
    k: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    epi: Epilogue,
) {
    macro_rules! arms {
        ($(($r:literal, $n:literal)),* $(,)?) => {
            match (mr, nr) {
                // SAFETY: forwarded from gemm.
                $(($r, $n) => unsafe { tile::<V, $r, $n>(k, a, rsa, csa, b, ldb, c, ldc, epi) },)*
                _ => unreachable!("tile {mr}×{nr} outside the register budget"),
            }
        };
    }
    arms!(
        (1, 1),
        (2, 1),
        (3, 1),
        (4, 1),
        (5, 1),
        (6, 1),
        (7, 1),
        (8, 1),
        (1, 2),
        (2, 2),
        (3, 2),
        (4, 2),
        (5, 2),
        (6, 2),
        (7, 2),
        (8, 2),
        (1, 3),
        (2, 3),
        (3, 3),
        (4, 3),
        (5, 3),
        (6, 3),
        (7, 3),
        (8, 3),
        (1, 4),
        (2, 4),
        (3, 4),
        (4, 4),
        (5, 4),
        (6, 4),
        (1, 5),
        (2, 5),
        (3, 5),
        (4, 5),
        (1, 6),
        (2, 6),
        (3, 6),
        (4, 6),
        (1, 7),
        (2, 7),
        (3, 7),
        (1, 8),
        (2, 8),
        (3, 8),
    )
}

/// `y[i·ldy + j] = Σ_v x[i, v] · w[j, v]` summed lane-wise over the `nv`
/// vectors of a row, then across lanes ([`V16::hsum`]): a layer with few
/// outputs (`n_out` ≤ 16), whose weights are stored output-major.
///
/// # Safety
/// `x` covers `m` rows of stride `ldx`, `w` covers `n_out` rows of stride
/// `ldw`, both `16·nv` long; `y` covers `m` rows of stride `ldy ≥ n_out`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn dots<V: V16>(
    m: usize,
    nv: usize,
    x: *const f32,
    ldx: usize,
    w: *const f32,
    ldw: usize,
    n_out: usize,
    y: *mut f32,
    ldy: usize,
) {
    for i in 0..m {
        for j in 0..n_out {
            let mut acc = V::zero();
            for v in 0..nv {
                // SAFETY: in bounds by the caller's contract.
                acc = unsafe { V::load(x.add(i * ldx + 16 * v)).mul_add(V::load(w.add(j * ldw + 16 * v)), acc) };
            }
            // SAFETY: as above.
            unsafe { *y.add(i * ldy + j) = acc.hsum() };
        }
    }
}

/// The input gradient of a layer from its output gradients by dot products
/// (no transposed weights needed): for each row `i`,
/// `y[i, k] = (Σ_v d[i, v] · w[k, v]) · elu′(x[i, k])` for `k < n_out`, summed
/// as in [`dots`], and `y[i, k] = 0` for the other lanes of its `nvy` vectors.
///
/// # Safety
/// As [`dots`] for `d`, `w`, `y`; `y` and `x` cover `m` rows of `16·nvy`
/// floats with strides `ldy`, `ldx`, and `n_out ≤ 16·nvy`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn dots_elu_grad<V: V16>(
    m: usize,
    nv: usize,
    d: *const f32,
    ldd: usize,
    w: *const f32,
    ldw: usize,
    n_out: usize,
    y: *mut f32,
    ldy: usize,
    nvy: usize,
    x: *const f32,
    ldx: usize,
) {
    for i in 0..m {
        // SAFETY: in bounds by the caller's contract.
        unsafe {
            dots::<V>(1, nv, d.add(i * ldd), ldd, w, ldw, n_out, y.add(i * ldy), ldy);
            for k in n_out..16 * nvy {
                *y.add(i * ldy + k) = 0.0;
            }
            for v in 0..nvy {
                let p = y.add(i * ldy + 16 * v);
                V::load(p).mul(elu_grad(V::load(x.add(i * ldx + 16 * v)))).store(p);
            }
        }
    }
}

/// `W` from a wide layer's `Wᵀ` (`n_in + 1` rows of stride `s_out`, the
/// last one the bias): `w[j, k] = wt[k, j]` for `j < n_out`, `k < n_in`, and
/// zero for the other lanes of `w`'s rows (stride `s_in`), 16 × 16 blocks
/// at a time.
///
/// # Safety
/// `wt` covers `n_in + 1` rows of `s_out ≥ 16·⌈n_out/16⌉` floats; `w` covers
/// `n_out` rows of `s_in` floats, `s_in` a multiple of 16 above `n_in`.
#[inline(always)]
pub(crate) unsafe fn transpose_weights<V: V16>(
    wt: *const f32,
    n_in: usize,
    s_out: usize,
    n_out: usize,
    w: *mut f32,
    s_in: usize,
) {
    for k0 in (0..s_in).step_by(16) {
        for j0 in (0..n_out).step_by(16) {
            // SAFETY: rows k < n_in of wt, lanes j0..j0 + 16 ≤ s_out.
            let rows: [V; 16] = std::array::from_fn(|r| {
                if k0 + r < n_in {
                    unsafe { V::load(wt.add((k0 + r) * s_out + j0)) }
                } else {
                    V::zero()
                }
            });
            for (q, t) in V::transpose16(rows).iter().enumerate().take(n_out - j0) {
                // SAFETY: row j0 + q < n_out of w, lanes k0..k0 + 16 ≤ s_in.
                unsafe { t.store(w.add((j0 + q) * s_in + k0)) };
            }
        }
    }
}

/// ELU of `m` rows of `nv` vectors, in place.
///
/// # Safety
/// `y` covers `m` rows of stride `ldy`, `16·nv` long.
#[inline(always)]
pub(crate) unsafe fn elu_rows<V: V16>(m: usize, nv: usize, y: *mut f32, ldy: usize) {
    for i in 0..m {
        for v in 0..nv {
            // SAFETY: in bounds by the caller's contract.
            unsafe {
                let p = y.add(i * ldy + 16 * v);
                elu(V::load(p)).store(p);
            }
        }
    }
}

/// `Σ g²` over `g` (a whole number of vectors): four lane-wise running sums
/// (vector `q` goes to sum `q mod 4`, so four chains run at once), then
/// `(s₀ + s₁) + (s₂ + s₃)` across lanes.
#[inline(always)]
pub(crate) fn sum_squares<V: V16>(g: &[f32]) -> f32 {
    let mut acc = [V::zero(); 4];
    for (q, c) in g.chunks_exact(16).enumerate() {
        // SAFETY: the chunk has 16 lanes.
        let x = unsafe { V::load(c.as_ptr()) };
        acc[q % 4] = x.mul_add(x, acc[q % 4]);
    }
    acc[0].add(acc[1]).add(acc[2].add(acc[3])).hsum()
}

/// The constants of one Adam step, rounded to `f32` once.
#[derive(Debug, Clone, Copy)]
pub struct AdamStep {
    /// Multiplies the gradient first (the clip factor, else 1).
    pub grad_scale: f32,
    pub beta1: f32,
    pub one_minus_beta1: f32,
    pub beta2: f32,
    pub one_minus_beta2: f32,
    /// `lr / (1 − β₁ᵗ)`.
    pub step: f32,
    /// `1 / √(1 − β₂ᵗ)`.
    pub inv_sqrt_bc2: f32,
    pub eps: f32,
}

/// Below this, a moment is set to zero. A moment that decays for want of
/// gradient (a saturated unit) would otherwise go through the subnormal
/// numbers, which cost about a hundred cycles per operation on x86. At this
/// size it moves no parameter: `m` contributes < 1e-30 · lr / ε and `√v`
/// < 1e-15 ≪ ε ≥ 1e-8 to the step.
pub(crate) const MOMENT_FLOOR: f32 = 1e-30;

/// One Adam step over `vectors` × 16 floats, in one pass:
/// `g ← s·g; m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²; p ← p − step · m / (√v / √bc₂ + ε)`,
/// with moments below [`MOMENT_FLOOR`] set to zero. Raw pointers, because a
/// caller that updates a network piece by piece calls it many times per step.
///
/// # Safety
/// Each pointer must be valid for `16 × vectors` floats, `p`, `m`, `v`
/// writable and none overlapping another.
#[inline(always)]
pub(crate) unsafe fn adam_vectors<V: V16>(
    p: *mut f32,
    g: *const f32,
    m: *mut f32,
    v: *mut f32,
    vectors: usize,
    c: &AdamStep,
) {
    let (s, b1, ob1, b2, ob2) = (
        V::splat(c.grad_scale),
        V::splat(c.beta1),
        V::splat(c.one_minus_beta1),
        V::splat(c.beta2),
        V::splat(c.one_minus_beta2),
    );
    let (step, ibc, eps) = (V::splat(-c.step), V::splat(c.inv_sqrt_bc2), V::splat(c.eps));
    let floor = V::splat(MOMENT_FLOOR);
    for k in (0..vectors * 16).step_by(16) {
        // SAFETY: k + 16 ≤ 16 × vectors for all four (the caller's contract).
        unsafe {
            let gk = V::load(g.add(k)).mul(s);
            let mk = b1.mul_add(V::load(m.add(k)), ob1.mul(gk)).zero_below(floor);
            let vk = b2.mul_add(V::load(v.add(k)), ob2.mul(gk).mul(gk)).zero_below(floor);
            let denom = vk.sqrt().mul_add(ibc, eps);
            let pk = step.mul_add(mk.div(denom), V::load(p.add(k)));
            mk.store(m.add(k));
            vk.store(v.add(k));
            pk.store(p.add(k));
        }
    }
}

// ---------------------------------------------------------------------------
// Entry points: one compiled copy per instruction set, chosen by `isa`.

entry_point!(
    /// [`gemm`] for `isa`.
    gemm_on => gemm(m: usize, k: usize, nv: usize, a: *const f32, rsa: usize, csa: usize, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, epi: Epilogue)
);
entry_point!(
    /// [`dots`] for `isa`.
    dots_on => dots(m: usize, nv: usize, x: *const f32, ldx: usize, w: *const f32, ldw: usize, n_out: usize, y: *mut f32, ldy: usize)
);
entry_point!(
    /// [`dots_elu_grad`] for `isa`.
    dots_elu_grad_on => dots_elu_grad(m: usize, nv: usize, d: *const f32, ldd: usize, w: *const f32, ldw: usize, n_out: usize, y: *mut f32, ldy: usize, nvy: usize, x: *const f32, ldx: usize)
);
entry_point!(
    /// [`transpose_weights`] for `isa`.
    transpose_weights_on => transpose_weights(wt: *const f32, n_in: usize, s_out: usize, n_out: usize, w: *mut f32, s_in: usize)
);
entry_point!(
    /// [`elu_rows`] for `isa`.
    elu_rows_on => elu_rows(m: usize, nv: usize, y: *mut f32, ldy: usize)
);
entry_point!(
    /// [`sum_squares`] for `isa`.
    sum_squares_on => sum_squares(g: &[f32]) -> f32
);
entry_point!(
    /// [`adam_vectors`] for `isa`.
    adam_vectors_on => adam_vectors(p: *mut f32, g: *const f32, m: *mut f32, v: *mut f32, vectors: usize, c: &AdamStep)
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::Portable;

    #[test]
    fn expm1_is_within_two_ulp_for_nonpositive_arguments() {
        let mut worst = 0.0f64;
        let n = 200_000;
        for i in 0..=n {
            // Dense near 0, out to −40 (where the result is −1 to f32 precision).
            let t = i as f64 / n as f64;
            let x = -(40.0 * t * t * t) as f32;
            let xs = [x; 16];
            // SAFETY: 16 lanes.
            let got = unsafe { expm1_nonpositive(Portable::load(xs.as_ptr())) }.hsum() / 16.0;
            let want = (x as f64).exp_m1();
            let ulp = (want.abs() as f32).max(f32::MIN_POSITIVE);
            let ulp = (f32::from_bits(ulp.to_bits() + 1) - ulp) as f64;
            worst = worst.max((got as f64 - want).abs() / ulp);
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
        let e = |x: f32| {
            let xs = [x; 16];
            // SAFETY: 16 lanes.
            unsafe { elu(Portable::load(xs.as_ptr())) }.hsum() / 16.0
        };
        assert_eq!(e(0.0), 0.0);
        assert_eq!(e(2.5), 2.5);
        assert_eq!(e(-1e30), -1.0);
        assert!(e(-1e-30) == -1e-30);
    }

    #[test]
    fn gemm_matches_a_plain_triple_loop_for_every_tile_shape() {
        // Every (rows, vectors) up to past one full tile, for all three epilogues.
        for isa in Isa::available() {
            for m in [1, 2, 3, 5, 7, 8, 9, 13] {
                for nv in 1..=9 {
                    let k = 5;
                    let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.25).collect();
                    let b: Vec<f32> = (0..k * nv * 16).map(|i| ((i * 13 % 17) as f32 - 8.0) * 0.125).collect();
                    let x: Vec<f32> = (0..m * nv * 16).map(|i| ((i * 7 % 5) as f32 - 2.0) * 0.5).collect();
                    for epi in [Epilogue::Store, Epilogue::Elu, Epilogue::EluGrad { x: x.as_ptr(), ldx: nv * 16 }] {
                        let mut c = vec![f32::NAN; m * nv * 16];
                        // SAFETY: A is m × k (rsa = k), B is k × nv vectors, C and x are m × nv vectors.
                        unsafe {
                            gemm_on(isa, m, k, nv, a.as_ptr(), k, 1, b.as_ptr(), nv * 16, c.as_mut_ptr(), nv * 16, epi)
                        };
                        for i in 0..m {
                            for j in 0..nv * 16 {
                                let mut s = 0.0f32;
                                for p in 0..k {
                                    s = a[i * k + p].mul_add(b[p * nv * 16 + j], s);
                                }
                                let want = match epi {
                                    Epilogue::Store => s,
                                    Epilogue::Elu => {
                                        if s > 0.0 {
                                            s
                                        } else {
                                            (s as f64).exp_m1() as f32
                                        }
                                    }
                                    Epilogue::EluGrad { .. } => {
                                        let y = x[i * nv * 16 + j];
                                        s * if y > 0.0 { 1.0 } else { y + 1.0 }
                                    }
                                };
                                let got = c[i * nv * 16 + j];
                                let exact = !matches!(epi, Epilogue::Elu) || s > 0.0;
                                assert!(
                                    if exact { got == want } else { (got - want).abs() <= 2.0 * f32::EPSILON },
                                    "{isa:?} m={m} nv={nv} {epi:?} ({i}, {j}): {got} vs {want}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}
