//! The learners' networks in `f32`, laid out for the kernels of
//! [`super::kernels`]: the fast twin of the reference [`Mlp`].
//!
//! A [`Net`] computes what an [`Mlp`] of the same weights computes, in single
//! precision (within the tolerances its tests state), and converts to and
//! from one exactly: `Mlp → Net` rounds each weight to `f32`, `Net → Mlp`
//! widens it, so a saved model or checkpoint holds the same numbers as the
//! learner and parses back to the same bits.
//!
//! Layout. A row of activations of width `w` is `stride(w)` floats (a
//! multiple of 16): the `w` values, then a constant 1, then zeros. The 1 is
//! what multiplies the bias, so a layer is a single product with its bias as
//! one more row (or column) of its weight matrix, and the bias gradient falls
//! out of the weight gradient. A layer with more than [`THIN_MAX`] outputs
//! ("wide": the hidden layers) stores `Wᵀ` with the bias appended, `(in + 1)
//! × stride(out)`, because its forward pass broadcasts an input and runs
//! along the outputs. Its input-gradient pass runs along the inputs, so for
//! a batch of [`COPY_MIN_BATCH`] rows or more it reads a copy of `W`, made
//! again after each optimiser step when first needed; smaller batches (A2C's
//! one sample, ABC's 20) take dot products against `Wᵀ` instead, cheaper
//! than making the copy. A layer with few outputs
//! ("thin": the actor's 2 or 3 and the critic's 1) stores `W` with the bias
//! appended, `out × stride(in)`, and computes its outputs as dot products —
//! padding its one to three outputs to a 16-lane vector would waste up to 15
//! lanes in every product. Padding entries are zero in weights, moments and
//! gradients, and stay zero under Adam.

use super::kernels::{self, AdamStep, Epilogue};
use super::simd::Isa;
use super::{Adam, Mlp};

/// Lanes of a vector: every row and every block of parameters is a multiple.
pub const LANES: usize = 16;

/// Layers with at most this many outputs are stored output-major ("thin").
pub const THIN_MAX: usize = 4;

/// From this batch size on, a wide layer's input gradient reads a copy of
/// `W` (one transposition per optimiser step) instead of taking dot products
/// against `Wᵀ` (a cross-lane sum per element). The two sum in different
/// orders, so a gradient's last bits depend on which side of this its batch is.
pub const COPY_MIN_BATCH: usize = 32;

/// Floats in a row of activations of `width` values: the values, the
/// constant 1 the next layer's bias multiplies, zeros up to a multiple of 16.
pub fn stride(width: usize) -> usize {
    (width + 1).div_ceil(LANES) * LANES
}

/// 16 floats on a cache line of their own, so every vector load is aligned.
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug, PartialEq)]
struct Block([f32; LANES]);

/// A zero-initialised, 64-byte-aligned run of `f32`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Buf {
    blocks: Vec<Block>,
}

impl Buf {
    /// `n` zeros (rounded up to whole vectors).
    pub fn zeros(n: usize) -> Self {
        Self { blocks: vec![Block([0.0; LANES]); n.div_ceil(LANES)] }
    }

    pub fn as_slice(&self) -> &[f32] {
        // SAFETY: Block is repr(C) around [f32; 16], so the blocks are contiguous f32s.
        unsafe { std::slice::from_raw_parts(self.blocks.as_ptr().cast(), self.blocks.len() * LANES) }
    }

    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        // SAFETY: as in as_slice, and the borrow is unique.
        unsafe { std::slice::from_raw_parts_mut(self.blocks.as_mut_ptr().cast(), self.blocks.len() * LANES) }
    }

    pub fn len(&self) -> usize {
        self.blocks.len() * LANES
    }

    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Grow to at least `n` floats (new ones zero); never shrinks.
    fn reserve_zeroed(&mut self, n: usize) {
        let want = n.div_ceil(LANES);
        if self.blocks.len() < want {
            self.blocks.resize(want, Block([0.0; LANES]));
        }
    }

    pub fn fill(&mut self, x: f32) {
        self.as_mut_slice().fill(x);
    }
}

/// How one layer is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// `Wᵀ` plus a bias row: `(n_in + 1) × s_out`.
    Wide,
    /// `W` plus a bias column: `n_out × s_in`.
    Thin,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layer {
    n_in: usize,
    n_out: usize,
    s_in: usize,
    s_out: usize,
    kind: Kind,
    /// Offset of the layer's block in the parameter vector.
    offset: usize,
    /// Offset of the `n_out × s_in` copy of `W` (wide layers after the first).
    copy: Option<usize>,
}

impl Layer {
    fn len(&self) -> usize {
        match self.kind {
            Kind::Wide => (self.n_in + 1) * self.s_out,
            Kind::Thin => self.n_out * self.s_in,
        }
    }

    /// Packed index of weight `(j, k)` (output `j`, input `k`; `k = n_in` is the bias).
    fn index(&self, j: usize, k: usize) -> usize {
        self.offset
            + match self.kind {
                Kind::Wide => k * self.s_out + j,
                Kind::Thin => j * self.s_in + k,
            }
    }
}

/// A multilayer perceptron in `f32`: ELU hidden layers, linear output.
#[derive(Debug, Clone)]
pub struct Net {
    sizes: Vec<usize>,
    layers: Vec<Layer>,
    params: Buf,
    /// Copies of `W` for the input-gradient passes of wide layers, and
    /// whether they hold the current weights.
    copies: Buf,
    copies_fresh: bool,
    isa: Isa,
}

impl Net {
    /// The `f32` twin of `mlp` (each weight rounded to nearest).
    pub fn from_mlp(mlp: &Mlp) -> Self {
        let sizes = mlp.sizes.clone();
        assert!(sizes.len() >= 2 && sizes.iter().all(|&s| s > 0), "bad layer sizes {sizes:?}");
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        let (mut offset, mut copy_offset) = (0, 0);
        for (l, w) in sizes.windows(2).enumerate() {
            let (n_in, n_out) = (w[0], w[1]);
            let kind = if n_out <= THIN_MAX { Kind::Thin } else { Kind::Wide };
            let copy = (kind == Kind::Wide && l > 0).then(|| {
                let c = copy_offset;
                copy_offset += n_out * stride(n_in);
                c
            });
            let layer = Layer { n_in, n_out, s_in: stride(n_in), s_out: stride(n_out), kind, offset, copy };
            offset += layer.len();
            layers.push(layer);
        }
        let mut net = Self {
            sizes,
            layers,
            params: Buf::zeros(offset),
            copies: Buf::zeros(copy_offset),
            copies_fresh: false,
            isa: Isa::detect(),
        };
        assert_eq!(mlp.params.len(), Mlp::count_params(&net.sizes), "parameters do not fit the sizes");
        net.pack(&mlp.params, |x| x as f32);
        net
    }

    /// Write canonical (`Mlp`-ordered) values into the parameter layout.
    fn pack(&mut self, canonical: &[f64], f: impl Fn(f64) -> f32) {
        let layers = self.layers.clone();
        let p = self.params.as_mut_slice();
        pack_into(&layers, canonical, p, f);
    }

    /// The reference network with these weights (exactly, widened to `f64`).
    pub fn to_mlp(&self) -> Mlp {
        Mlp { sizes: self.sizes.clone(), params: self.unpack(&self.params) }
    }

    /// Canonical (`Mlp`-ordered) `f64` values of a buffer in this net's layout.
    pub fn unpack(&self, buf: &Buf) -> Vec<f64> {
        let b = buf.as_slice();
        let mut out = Vec::with_capacity(Mlp::count_params(&self.sizes));
        for l in &self.layers {
            for j in 0..l.n_out {
                for k in 0..l.n_in {
                    out.push(b[l.index(j, k)] as f64);
                }
            }
            for j in 0..l.n_out {
                out.push(b[l.index(j, l.n_in)] as f64);
            }
        }
        out
    }

    /// A buffer in this net's layout from canonical values (each rounded to `f32`).
    pub fn pack_buf(&self, canonical: &[f64]) -> Buf {
        let mut b = Buf::zeros(self.params.len());
        pack_into(&self.layers, canonical, b.as_mut_slice(), |x| x as f32);
        b
    }

    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    pub fn n_in(&self) -> usize {
        self.sizes[0]
    }

    pub fn n_out(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Row stride of the input rows ([`Workspace::input_mut`]).
    pub fn in_stride(&self) -> usize {
        stride(self.n_in())
    }

    /// Row stride of the output rows ([`Workspace::output`], [`Workspace::d_out_mut`]).
    pub fn out_stride(&self) -> usize {
        self.layers.last().unwrap().s_out
    }

    /// The parameter vector (padded layout; padding is zero).
    pub fn params(&self) -> &Buf {
        &self.params
    }

    /// A zero buffer the shape of the parameters (for gradients, moments).
    pub fn zeros_like(&self) -> Buf {
        Buf::zeros(self.params.len())
    }

    /// The instruction set this net's passes run on.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Run on another instruction set (which the CPU must support: one of
    /// [`Isa::available`]). Results are the same bits; only speed changes.
    pub fn set_isa(&mut self, isa: Isa) {
        assert!(Isa::available().contains(&isa), "{isa:?} is not supported by this CPU");
        self.isa = isa;
    }

    /// Buffers for passes of up to `batch` rows (they grow if needed).
    pub fn workspace(&self, batch: usize) -> Workspace {
        let mut ws = Workspace { strides: self.layers.iter().map(|l| l.s_in).collect(), ..Workspace::default() };
        ws.strides.push(self.out_stride());
        ws.reserve(batch);
        ws
    }

    /// Rebuild the `W` copies of wide layers from the parameters, if stale.
    fn refresh_copies(&mut self) {
        if self.copies_fresh {
            return;
        }
        self.copies_fresh = true;
        let p = self.params.as_slice().as_ptr();
        let c = self.copies.as_mut_slice().as_mut_ptr();
        for l in &self.layers {
            let Some(co) = l.copy else { continue };
            // SAFETY: the layer's Wᵀ block lies in params, its copy in copies
            // (n_out rows of s_in, from_mlp), and the isa is the CPU's.
            unsafe {
                kernels::transpose_weights_on(self.isa, p.add(l.offset), l.n_in, l.s_out, l.n_out, c.add(co), l.s_in)
            };
        }
    }

    /// Forward pass of the `batch` input rows in `ws` ([`Workspace::input_mut`]);
    /// the outputs are in [`Workspace::output`], and `ws` keeps what
    /// [`Self::backward`] needs.
    pub fn forward(&self, ws: &mut Workspace) {
        let m = ws.batch;
        assert!(
            ws.strides.len() == self.layers.len() + 1 && ws.strides[0] == self.in_stride(),
            "workspace of another net"
        );
        let p = self.params.as_slice().as_ptr();
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, after) = ws.acts.split_at_mut(l + 1);
            let x = before[l].as_slice().as_ptr();
            let y = after[0].as_mut_slice();
            let hidden = l < last;
            // SAFETY: x holds m rows of s_in, y m rows of s_out (Workspace::reserve),
            // the layer's block is in bounds of params.
            unsafe {
                let w = p.add(layer.offset);
                match layer.kind {
                    Kind::Wide => {
                        let epi = if hidden { Epilogue::Elu } else { Epilogue::Store };
                        kernels::gemm_on(
                            self.isa,
                            m,
                            layer.n_in + 1,
                            layer.s_out / LANES,
                            x,
                            layer.s_in,
                            1,
                            w,
                            layer.s_out,
                            y.as_mut_ptr(),
                            layer.s_out,
                            epi,
                        );
                    }
                    Kind::Thin => {
                        let nv = layer.s_in / LANES;
                        let yp = y.as_mut_ptr();
                        kernels::dots_on(self.isa, m, nv, x, layer.s_in, w, layer.s_in, layer.n_out, yp, layer.s_out);
                        if hidden {
                            kernels::elu_rows_on(self.isa, m, layer.s_out / LANES, yp, layer.s_out);
                        }
                    }
                }
            }
            if hidden {
                for row in y[..m * layer.s_out].chunks_exact_mut(layer.s_out) {
                    row[layer.n_out] = 1.0;
                }
            }
        }
    }

    /// Backward pass after [`Self::forward`] on the same `ws`: from the output
    /// gradients in [`Workspace::d_out_mut`] (padding lanes zero), *writes*
    /// the gradient of every parameter into `grad` (the shape of
    /// [`Self::zeros_like`]; padding entries come out zero).
    pub fn backward(&mut self, ws: &mut Workspace, grad: &mut Buf) {
        let m = ws.batch;
        assert_eq!(grad.len(), self.params.len(), "gradient of the wrong shape");
        let use_copies = m >= COPY_MIN_BATCH;
        if use_copies {
            self.refresh_copies();
        }
        let g = grad.as_mut_slice().as_mut_ptr();
        let copies = self.copies.as_slice().as_ptr();
        let p = self.params.as_slice().as_ptr();
        // δ of the current layer's output: first d_out, then the two scratch buffers in turn.
        let mut src = 2usize; // 0, 1: delta[0], delta[1]; 2: d_out
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let delta = match src {
                2 => ws.d_out.as_slice().as_ptr(),
                s => ws.delta[s].as_slice().as_ptr(),
            };
            let x = ws.acts[l].as_slice().as_ptr();
            // SAFETY: every operand is sized by Workspace::reserve for m rows of
            // its layer's stride, and the parameter blocks lie inside params.
            unsafe {
                let gl = g.add(layer.offset);
                match layer.kind {
                    // dWᵀ[k, ·] = Σ_i x[i, k] δ[i, ·], k ≤ n_in (the 1 gives the bias).
                    Kind::Wide => kernels::gemm_on(
                        self.isa,
                        layer.n_in + 1,
                        m,
                        layer.s_out / LANES,
                        x,
                        1,
                        layer.s_in,
                        delta,
                        layer.s_out,
                        gl,
                        layer.s_out,
                        Epilogue::Store,
                    ),
                    // dW[j, ·] = Σ_i δ[i, j] x[i, ·].
                    Kind::Thin => kernels::gemm_on(
                        self.isa,
                        layer.n_out,
                        m,
                        layer.s_in / LANES,
                        delta,
                        1,
                        layer.s_out,
                        x,
                        layer.s_in,
                        gl,
                        layer.s_in,
                        Epilogue::Store,
                    ),
                }
            }
            if l == 0 {
                ws.top = src;
                break;
            }
            // δ_prev[i, ·] = (Σ_j δ[i, j] W[j, ·]) ⊙ elu′(x[i, ·]).
            let dst = if src == 0 { 1 } else { 0 };
            let out = ws.delta[dst].as_mut_slice();
            if layer.kind == Kind::Wide && !use_copies {
                // SAFETY: δ holds m rows of s_out, the layer's Wᵀ n_in rows of
                // s_out; out and x hold m rows of s_in.
                unsafe {
                    kernels::dots_elu_grad_on(
                        self.isa,
                        m,
                        layer.s_out / LANES,
                        delta,
                        layer.s_out,
                        p.add(layer.offset),
                        layer.s_out,
                        layer.n_in,
                        out.as_mut_ptr(),
                        layer.s_in,
                        layer.s_in / LANES,
                        x,
                        layer.s_in,
                    );
                }
                src = dst;
                continue;
            }
            let w = match layer.kind {
                // SAFETY: wide layers after the first have a copy (from_mlp), fresh (above).
                Kind::Wide => unsafe { copies.add(layer.copy.expect("copy of a wide layer")) },
                // SAFETY: the layer's block is inside params.
                Kind::Thin => unsafe { p.add(layer.offset) },
            };
            // SAFETY: as above; delta[dst] has room for m rows of s_in and is not delta.
            unsafe {
                kernels::gemm_on(
                    self.isa,
                    m,
                    layer.n_out,
                    layer.s_in / LANES,
                    delta,
                    layer.s_out,
                    1,
                    w,
                    layer.s_in,
                    out.as_mut_ptr(),
                    layer.s_in,
                    Epilogue::EluGrad { x, ldx: layer.s_in },
                );
            }
            // The constant-1 lane carries no gradient (a thin layer's bias column would put one there).
            for row in out[..m * layer.s_in].chunks_exact_mut(layer.s_in) {
                row[layer.n_in] = 0.0;
            }
            src = dst;
        }
    }
}

impl Net {
    /// The gradient of the loss with respect to the inputs of the last
    /// [`Self::backward`] on `ws`: `batch × n_in` values, row-major, into
    /// `out`. (SAC's actor climbs the critic along its action inputs.) The
    /// first layer's input gradient is `Wᵀ δ`; its inputs are few, so this is
    /// a plain loop, in a fixed order.
    pub fn input_grad(&self, ws: &Workspace, out: &mut [f64]) {
        let layer = &self.layers[0];
        let (m, n_in) = (ws.batch, layer.n_in);
        assert_eq!(out.len(), m * n_in, "input gradient of the wrong length");
        let delta = match ws.top {
            2 => ws.d_out.as_slice(),
            s => ws.delta[s].as_slice(),
        };
        let p = self.params.as_slice();
        for i in 0..m {
            let d = &delta[i * layer.s_out..i * layer.s_out + layer.n_out];
            for k in 0..n_in {
                out[i * n_in + k] = d.iter().enumerate().map(|(j, &dj)| dj as f64 * p[layer.index(j, k)] as f64).sum();
            }
        }
    }

    /// Polyak averaging towards `online` (same shape): `θ ← (1 − τ) θ + τ θ_online`,
    /// in `f32`, padding staying zero (the target networks of SAC).
    pub fn polyak_towards(&mut self, online: &Net, tau: f64) {
        assert_eq!(self.sizes, online.sizes, "polyak: networks of different shapes");
        let (t, keep) = (tau as f32, (1.0 - tau) as f32);
        for (p, &q) in self.params.as_mut_slice().iter_mut().zip(online.params.as_slice()) {
            *p = keep * *p + t * q;
        }
        self.copies_fresh = false;
    }
}

impl PartialEq for Net {
    /// Same shape and weights (the copies and the instruction set are not state).
    fn eq(&self, other: &Self) -> bool {
        self.sizes == other.sizes && self.params == other.params
    }
}

fn pack_into(layers: &[Layer], canonical: &[f64], p: &mut [f32], f: impl Fn(f64) -> f32) {
    let mut it = canonical.iter();
    for l in layers {
        for j in 0..l.n_out {
            for k in 0..l.n_in {
                p[l.index(j, k)] = f(*it.next().expect("too few canonical values"));
            }
        }
        for j in 0..l.n_out {
            p[l.index(j, l.n_in)] = f(*it.next().expect("too few canonical values"));
        }
    }
    assert!(it.next().is_none(), "too many canonical values");
}

/// Buffers for the passes of one [`Net`]: activations of every layer, the
/// output gradient and two scratch gradients. Sized for a batch; grows.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    /// Row stride of each layer's activations, input first, output last.
    strides: Vec<usize>,
    acts: Vec<Buf>,
    d_out: Buf,
    delta: [Buf; 2],
    /// Which buffer holds the first layer's output gradient after a backward
    /// pass (0, 1: `delta`; 2: `d_out`), for [`Net::input_grad`].
    top: usize,
    batch: usize,
    capacity: usize,
}

impl Workspace {
    fn reserve(&mut self, batch: usize) {
        if batch <= self.capacity && !self.acts.is_empty() {
            return;
        }
        let cap = batch.max(1);
        self.acts.resize_with(self.strides.len(), Buf::default);
        for (a, &s) in self.acts.iter_mut().zip(&self.strides) {
            a.reserve_zeroed(cap * s);
        }
        let widest = self.strides.iter().copied().max().unwrap_or(LANES);
        for d in &mut self.delta {
            d.reserve_zeroed(cap * widest);
        }
        self.d_out.reserve_zeroed(cap * self.strides.last().copied().unwrap_or(LANES));
        self.capacity = cap;
    }

    /// Set the batch to `batch` rows and give their input rows, `batch ×
    /// in_stride` floats: per row the observation, then 1, then zeros (see
    /// [`write_row`]). Rows keep what was written last at that place.
    pub fn input_mut(&mut self, batch: usize) -> &mut [f32] {
        self.reserve(batch);
        self.batch = batch;
        let s = self.strides[0];
        &mut self.acts[0].as_mut_slice()[..batch * s]
    }

    /// The outputs of the last forward pass: `batch × out_stride`, the
    /// network's outputs first in each row.
    pub fn output(&self) -> &[f32] {
        let s = *self.strides.last().unwrap();
        &self.acts.last().unwrap().as_slice()[..self.batch * s]
    }

    /// The gradient of the loss with respect to the outputs, `batch ×
    /// out_stride`: write the first `n_out` lanes of each row; the others
    /// must stay zero.
    pub fn d_out_mut(&mut self) -> &mut [f32] {
        let s = *self.strides.last().unwrap();
        &mut self.d_out.as_mut_slice()[..self.batch * s]
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Keep only the first `batch` rows of the last forward pass (their
    /// activations are row by row, so a backward pass then sees just them).
    pub fn truncate(&mut self, batch: usize) {
        assert!(batch <= self.batch, "truncate to {batch} rows of {}", self.batch);
        self.batch = batch;
    }
}

/// Write `values` into an input row: the values, 1, then zeros.
pub fn write_row(row: &mut [f32], values: &[f64]) {
    let n = values.len();
    for (r, v) in row.iter_mut().zip(values) {
        *r = *v as f32;
    }
    row[n] = 1.0;
    row[n + 1..].fill(0.0);
}

/// Adam over a [`Net`]'s parameters, with the global gradient-norm clip
/// fused in: one pass for the norm, one for the update. The `f32` twin of
/// [`Adam`] (same step, moments rounded to `f32`).
#[derive(Debug, Clone, PartialEq)]
pub struct Adam32 {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub t: u64,
    m: Buf,
    v: Buf,
}

impl Adam32 {
    /// Zero moments for `net`.
    pub fn new(net: &Net, eps: f64) -> Self {
        Self::from_adam(&Adam::new(Mlp::count_params(net.sizes()), eps), net)
    }

    /// The moments of a reference `Adam` over the same parameters (rounded to `f32`).
    pub fn from_adam(a: &Adam, net: &Net) -> Self {
        Self { beta1: a.beta1, beta2: a.beta2, eps: a.eps, t: a.t, m: net.pack_buf(&a.m), v: net.pack_buf(&a.v) }
    }

    /// The reference form of this state (exact: `f32` widened).
    pub fn to_adam(&self, net: &Net) -> Adam {
        Adam {
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            m: net.unpack(&self.m),
            v: net.unpack(&self.v),
            t: self.t,
        }
    }

    /// Clip `grad` to norm `max_norm` (`inf`: no clip) and take one step of
    /// size `lr`; returns the norm before clipping (`None` without a clip:
    /// it is not computed).
    pub fn step(&mut self, net: &mut Net, grad: &Buf, lr: f64, max_norm: f64) -> Option<f64> {
        let (c, norm) = self.begin(net, grad, lr, max_norm);
        // SAFETY: begin checked the shapes; these are all the vectors.
        unsafe { self.apply_vectors(net, grad, &c, 0, grad.len() / LANES) };
        norm
    }

    /// The first half of [`Self::step`]: count the step and fix its
    /// constants (the clip needs the whole gradient). [`Self::apply_vectors`]
    /// then updates the parameters, in one pass or in several pieces.
    pub fn begin(&mut self, net: &Net, grad: &Buf, lr: f64, max_norm: f64) -> (AdamStep, Option<f64>) {
        assert!(grad.len() == net.params.len() && self.m.len() == grad.len(), "adam: shape mismatch");
        let norm = (max_norm < f64::INFINITY)
            // SAFETY: a net's isa is always one the CPU has (Isa::detect, set_isa).
            .then(|| (unsafe { kernels::sum_squares_on(net.isa, grad.as_slice()) } as f64).sqrt());
        let scale = match norm {
            Some(norm) if norm > max_norm && norm.is_finite() => max_norm / norm,
            _ => 1.0,
        };
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let (b1, b2) = (self.beta1, self.beta2);
        let c = AdamStep {
            grad_scale: scale as f32,
            beta1: b1 as f32,
            one_minus_beta1: (1.0 - b1) as f32,
            beta2: b2 as f32,
            one_minus_beta2: (1.0 - b2) as f32,
            step: (lr / (1.0 - b1.powi(t))) as f32,
            inv_sqrt_bc2: (1.0 / (1.0 - b2.powi(t)).sqrt()) as f32,
            eps: self.eps as f32,
        };
        (c, norm)
    }

    /// The update of [`Self::begin`]'s step on the parameter vectors `first
    /// .. first + count` (of [`LANES`] floats), unchecked: the lean form for a
    /// step taken in many small pieces. Each parameter is updated alone, so
    /// the pieces give the bits of one pass.
    ///
    /// # Safety
    /// `grad` must have the shape of `net`'s parameters and of this
    /// optimiser's moments, and `first + count` ≤ `grad.len() / LANES`.
    #[inline]
    pub unsafe fn apply_vectors(&mut self, net: &mut Net, grad: &Buf, c: &AdamStep, first: usize, count: usize) {
        let k = first * LANES;
        net.copies_fresh = false;
        // SAFETY: the caller's contract; a net's isa is one the CPU has.
        unsafe {
            kernels::adam_vectors_on(
                net.isa,
                net.params.as_mut_slice().as_mut_ptr().add(k),
                grad.as_slice().as_ptr().add(k),
                self.m.as_mut_slice().as_mut_ptr().add(k),
                self.v.as_mut_slice().as_mut_ptr().add(k),
                count,
                c,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{LastLayerInit, Workspace as RefWorkspace};
    use rand::Rng as _;
    use rlflow_num::rng;

    fn random(n: usize, seed: u64) -> Vec<f64> {
        let mut r = rng::stream(seed, 9);
        (0..n).map(|_| r.random_range(-1.5..1.5)).collect()
    }

    /// A random reference net whose weights are `f32` numbers, and its twin.
    fn nets(sizes: &[usize], seed: u64) -> (Mlp, Net) {
        let mut r = rng::stream(seed, 1);
        let mut mlp = Mlp::new(sizes, LastLayerInit::Glorot, &mut r);
        // Non-zero biases, so that the bias paths are exercised.
        let n = mlp.params.len();
        for (p, b) in mlp.params.iter_mut().zip(random(n, seed + 100)) {
            *p = (*p + 0.1 * b) as f32 as f64;
        }
        let net = Net::from_mlp(&mlp);
        (mlp, net)
    }

    fn fill_input(net: &Net, ws: &mut Workspace, x: &[f64], batch: usize) {
        let (s, n) = (net.in_stride(), net.n_in());
        let rows = ws.input_mut(batch);
        for i in 0..batch {
            write_row(&mut rows[i * s..(i + 1) * s], &x[i * n..(i + 1) * n]);
        }
    }

    fn outputs(net: &Net, ws: &Workspace) -> Vec<f64> {
        let (s, n) = (net.out_stride(), net.n_out());
        ws.output().chunks_exact(s).flat_map(|r| r[..n].iter().map(|&y| y as f64)).collect()
    }

    fn set_d_out(net: &Net, ws: &mut Workspace, d: &[f64]) {
        let (s, n) = (net.out_stride(), net.n_out());
        for (row, d) in ws.d_out_mut().chunks_exact_mut(s).zip(d.chunks_exact(n)) {
            for (r, d) in row.iter_mut().zip(d) {
                *r = *d as f32;
            }
        }
    }

    const SHAPES: &[&[usize]] = &[
        &[3, 7, 5, 2],
        &[2, 40, 40, 2],
        &[3, 40, 40, 3],
        &[2, 100, 100, 1],
        &[3, 16, 31, 3],
        &[5, 17, 4, 6],
        &[15, 2, 1],
    ];

    #[test]
    fn forward_and_backward_match_the_f64_reference() {
        // The f32 network computes the reference's outputs and gradients to
        // within 2e-5 of their largest magnitude (f32 carries 6e-8 relative;
        // sums of up to 101 products and the ELU's exp lose a few hundred ulp at most).
        for (si, sizes) in SHAPES.iter().enumerate() {
            let (mlp, mut net) = nets(sizes, si as u64);
            for batch in [1, 3, 8, 20, 37] {
                let x = random(batch * net.n_in(), 7 + batch as u64);
                let x32: Vec<f64> = x.iter().map(|&v| v as f32 as f64).collect();
                let d = random(batch * net.n_out(), 8 + batch as u64);
                let d32: Vec<f64> = d.iter().map(|&v| v as f32 as f64).collect();
                let mut rws = RefWorkspace::default();
                let want_y = mlp.forward(&x32, batch, &mut rws).to_vec();
                let mut want_g = vec![0.0; mlp.params.len()];
                mlp.backward(&d32, &mut rws, &mut want_g);

                let mut ws = net.workspace(batch);
                fill_input(&net, &mut ws, &x, batch);
                net.forward(&mut ws);
                let got_y = outputs(&net, &ws);
                set_d_out(&net, &mut ws, &d);
                let mut grad = net.zeros_like();
                net.backward(&mut ws, &mut grad);
                let got_g = net.unpack(&grad);

                let close = |got: &[f64], want: &[f64], what: &str| {
                    let scale = want.iter().fold(1e-3f64, |a, w| a.max(w.abs()));
                    for (k, (g, w)) in got.iter().zip(want).enumerate() {
                        assert!((g - w).abs() <= 2e-5 * scale, "{sizes:?} batch {batch} {what}[{k}]: {g} vs {w}");
                    }
                };
                close(&got_y, &want_y, "output");
                close(&got_g, &want_g, "gradient");
                // Padding stays zero.
                let packed_again = net.pack_buf(&got_g);
                assert_eq!(packed_again.as_slice(), grad.as_slice(), "{sizes:?}: non-zero gradient in padding");
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences_for_every_parameter() {
        // Central differences of the f32 network itself: L = Σ c·y + ½y²
        // summed in f64, step 1e-2 (f32 rounding over h stays ~1e-5, the
        // O(h²) term below 1e-4 of the curvature).
        // Batches on both sides of COPY_MIN_BATCH.
        for (sizes, batch) in
            [(&[3usize, 7, 5, 2][..], 5), (&[3, 7, 5, 2], 40), (&[2, 20, 18, 1], 5), (&[3, 17, 4, 3], 33)]
        {
            let (mlp, mut net) = nets(sizes, 3);
            let x = random(batch * net.n_in(), 11);
            let c = random(batch * net.n_out(), 12);
            let loss = |net: &Net| {
                let mut ws = net.workspace(batch);
                fill_input(net, &mut ws, &x, batch);
                net.forward(&mut ws);
                outputs(net, &ws).iter().zip(&c).map(|(y, c)| c * y + 0.5 * y * y).sum::<f64>()
            };
            let mut ws = net.workspace(batch);
            fill_input(&net, &mut ws, &x, batch);
            net.forward(&mut ws);
            let y = outputs(&net, &ws);
            let d: Vec<f64> = y.iter().zip(&c).map(|(y, c)| c + y).collect();
            set_d_out(&net, &mut ws, &d);
            let mut grad = net.zeros_like();
            net.backward(&mut ws, &mut grad);
            let g = net.unpack(&grad);
            let h = 1e-2;
            for k in 0..mlp.params.len() {
                let (mut plus, mut minus) = (mlp.clone(), mlp.clone());
                plus.params[k] += h;
                minus.params[k] -= h;
                let fd = (loss(&Net::from_mlp(&plus)) - loss(&Net::from_mlp(&minus))) / (2.0 * h);
                assert!(
                    (fd - g[k]).abs() < 2e-3 * (1.0 + fd.abs()),
                    "{sizes:?} batch {batch} parameter {k}: backprop {} vs fd {fd}",
                    g[k]
                );
            }
        }
    }

    #[test]
    fn input_gradients_match_finite_differences() {
        // The same loss as above, differentiated with respect to the inputs
        // (in f64 inputs through f32 rows: step 1e-2 as above). One-, two-
        // and three-layer nets, thin and wide first layers, batches on both
        // sides of COPY_MIN_BATCH.
        for (sizes, batch) in [
            (&[5usize, 100, 100, 1][..], 3),
            (&[6, 100, 100, 1], 40),
            (&[4, 3, 2], 5),
            (&[3, 2], 2),
            (&[4, 17, 4, 3], 33),
        ] {
            let (_, mut net) = nets(sizes, 4);
            let frozen = net.clone();
            let n_in = net.n_in();
            let x = random(batch * n_in, 13);
            let c = random(batch * net.n_out(), 14);
            let loss = |x: &[f64]| {
                let mut ws = frozen.workspace(batch);
                fill_input(&frozen, &mut ws, x, batch);
                frozen.forward(&mut ws);
                outputs(&frozen, &ws).iter().zip(&c).map(|(y, c)| c * y + 0.5 * y * y).sum::<f64>()
            };
            let mut ws = net.workspace(batch);
            fill_input(&net, &mut ws, &x, batch);
            net.forward(&mut ws);
            let y = outputs(&net, &ws);
            let d: Vec<f64> = y.iter().zip(&c).map(|(y, c)| c + y).collect();
            set_d_out(&net, &mut ws, &d);
            let mut grad = net.zeros_like();
            net.backward(&mut ws, &mut grad);
            let mut g = vec![0.0; batch * n_in];
            net.input_grad(&ws, &mut g);
            let h = 1e-2;
            for k in 0..x.len() {
                let (mut plus, mut minus) = (x.clone(), x.clone());
                plus[k] += h;
                minus[k] -= h;
                let fd = (loss(&plus) - loss(&minus)) / (2.0 * h);
                assert!(
                    (fd - g[k]).abs() < 2e-3 * (1.0 + fd.abs()),
                    "{sizes:?} batch {batch} input {k}: {} vs fd {fd}",
                    g[k]
                );
            }
        }
    }

    #[test]
    fn polyak_averaging_blends_and_keeps_padding_zero() {
        let (a, mut target) = nets(&[3, 40, 40, 4], 5);
        let (b, online) = nets(&[3, 40, 40, 4], 6);
        target.polyak_towards(&online, 0.25);
        let got = target.to_mlp();
        for (k, ((g, a), b)) in got.params.iter().zip(&a.params).zip(&b.params).enumerate() {
            assert!((g - (0.75 * a + 0.25 * b)).abs() < 1e-6, "parameter {k}");
        }
        assert_eq!(target.pack_buf(&got.params), target.params, "padding moved");
    }

    /// Outputs, gradients and one Adam step, as bits.
    fn run(net: &Net, batch: usize, x: &[f64], d: &[f64]) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
        let mut net = net.clone();
        let net = &mut net;
        let mut ws = net.workspace(1);
        fill_input(net, &mut ws, x, batch);
        net.forward(&mut ws);
        let y = ws.output().iter().map(|v| v.to_bits()).collect();
        set_d_out(net, &mut ws, d);
        let mut grad = net.zeros_like();
        net.backward(&mut ws, &mut grad);
        let g = grad.as_slice().iter().map(|v| v.to_bits()).collect();
        let mut n2 = net.clone();
        let mut adam = Adam32::new(&n2, 1e-5);
        adam.step(&mut n2, &grad, 1e-3, 0.5);
        adam.step(&mut n2, &grad, 1e-3, f64::INFINITY);
        let p = n2.params.as_slice().iter().map(|v| v.to_bits()).collect();
        (y, g, p)
    }

    #[test]
    fn every_instruction_set_and_batch_gives_the_same_bits() {
        for (si, sizes) in SHAPES.iter().enumerate() {
            let (_, net) = nets(sizes, 20 + si as u64);
            // Both sides of COPY_MIN_BATCH.
            for batch in [7, 40] {
                let x = random(batch * net.n_in(), 21);
                let d = random(batch * net.n_out(), 22);
                let want = run(&net, batch, &x, &d);
                for isa in Isa::available() {
                    let mut n = net.clone();
                    n.set_isa(isa);
                    assert!(run(&n, batch, &x, &d) == want, "{sizes:?} batch {batch}: {isa:?} differs");
                }
            }
            let batch = 23;
            let x = random(batch * net.n_in(), 21);
            let d = random(batch * net.n_out(), 22);
            let want = run(&net, batch, &x, &d);
            // A row's outputs do not depend on the batch it is in.
            let (s, ni) = (net.out_stride(), net.n_in());
            for i in [0, 5, 22] {
                let alone = run(&net, 1, &x[i * ni..(i + 1) * ni], &d[..net.n_out()]).0;
                assert_eq!(alone[..], want.0[i * s..(i + 1) * s], "{sizes:?}: row {i} alone");
            }
        }
    }

    #[test]
    fn adam_matches_the_reference_and_keeps_padding_zero() {
        let (mlp, mut net) = nets(&[2, 40, 40, 2], 30);
        let mut reference = mlp.clone();
        let mut ref_adam = Adam::new(mlp.params.len(), 1e-5);
        let mut adam = Adam32::new(&net, 1e-5);
        for step in 0..5 {
            let g: Vec<f64> = random(mlp.params.len(), 40 + step).iter().map(|&v| (v * 0.3) as f32 as f64).collect();
            let mut gc = g.clone();
            crate::clip_grad_norm(&mut gc, 0.5);
            ref_adam.step(&mut reference.params, &gc, 1e-3);
            let packed = net.pack_buf(&g);
            let norm = adam.step(&mut net, &packed, 1e-3, 0.5).unwrap();
            let want = g.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((norm - want).abs() < 1e-5 * want);
        }
        let got = net.to_mlp();
        for (k, (a, b)) in got.params.iter().zip(&reference.params).enumerate() {
            assert!((a - b).abs() < 1e-6, "parameter {k}: {a} vs {b}");
        }
        assert_eq!(net.pack_buf(&got.params), net.params, "padding moved");
        // The moments convert to the reference form and back exactly.
        let back = Adam32::from_adam(&adam.to_adam(&net), &net);
        assert_eq!(back, adam);
    }

    #[test]
    fn conversion_to_and_from_the_reference_is_exact() {
        for sizes in SHAPES {
            let (mlp, net) = nets(sizes, 50);
            assert_eq!(net.to_mlp(), mlp);
            assert_eq!(Net::from_mlp(&net.to_mlp()), net);
        }
    }
}
