//! rlflow-nn: the learners' numerics. Small dense networks for the actor and the critic: batched forward and
//! backward passes as matrix products, and the Adam optimiser.
//!
//! The networks of the paper (Table A1) are tiny — 2×40 and 2×100 ELU layers —
//! so a general-purpose tensor library would spend more time on bookkeeping
//! than on arithmetic. Here a network is one flat parameter vector (each
//! layer's weights, row-major `out × in`, then its biases), which makes Adam,
//! gradient clipping, checkpoints and finite-difference checks one loop each.
//! Batches are row-major `batch × features`; every product goes through
//! `matrixmultiply::dgemm`, which picks AVX2/AVX-512 kernels at run time and is
//! single-threaded, hence deterministic. A [`Workspace`] holds every buffer a
//! pass needs and grows only when a larger batch arrives, so the training loop
//! allocates nothing per sample.

pub mod adam;
pub mod dist;
pub(crate) mod kernels;
pub mod net;
pub mod simd;

pub use adam::Adam;
pub use kernels::AdamStep;
pub use net::{Adam32, Buf, Net};
pub use simd::Isa;

use rand::Rng as _;

use rlflow_num::rng::Rng;

/// How a network's weights start (Glorot-uniform everywhere, except the last
/// layer, which may be drawn smaller so the first outputs are close to zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LastLayerInit {
    /// Glorot-uniform like the hidden layers.
    Glorot,
    /// Uniform in `±limit` (the critic's ±0.005 of Table A1; the actor's small
    /// start that makes the first policy nearly uniform).
    Uniform(f64),
}

/// A multilayer perceptron with ELU hidden activations and a linear output.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mlp {
    /// Layer widths, input first: `[in, h1, h2, out]`.
    pub sizes: Vec<usize>,
    /// All weights and biases, layer by layer: `W` (`out × in`) then `b`.
    pub params: Vec<f64>,
}

/// `elu(x) = x` for `x > 0`, `eˣ − 1` otherwise (α = 1).
#[inline]
fn elu(x: f64) -> f64 {
    if x > 0.0 {
        x
    } else {
        x.exp_m1()
    }
}

/// ELU's derivative written in terms of its output `y`: 1 for `y > 0`, `y + 1`
/// otherwise, so the backward pass needs only the stored activations.
#[inline]
fn elu_grad_from_output(y: f64) -> f64 {
    if y > 0.0 {
        1.0
    } else {
        y + 1.0
    }
}

/// Buffers for batched passes through one network.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    /// `acts[0]` is the input batch, `acts[l]` the output of layer `l`.
    acts: Vec<Vec<f64>>,
    /// Gradient with respect to the current layer's output, and its input.
    delta: Vec<f64>,
    delta_in: Vec<f64>,
    batch: usize,
}

impl Workspace {
    /// The input rows of the last forward pass.
    pub fn input(&self) -> &[f64] {
        &self.acts[0]
    }

    /// The outputs of the last forward pass.
    pub fn output(&self) -> &[f64] {
        self.acts.last().map(Vec::as_slice).unwrap_or(&[])
    }
}

/// `C (m×n) = alpha · A (m×k) · B (k×n) + beta · C`, with explicit strides.
#[allow(clippy::too_many_arguments)]
#[inline]
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    rsa: usize,
    csa: usize,
    b: &[f64],
    rsb: usize,
    csb: usize,
    beta: f64,
    c: &mut [f64],
    rsc: usize,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    assert!(a.len() > (m - 1) * rsa + (k - 1) * csa, "gemm: A too short");
    assert!(b.len() > (k - 1) * rsb + (n - 1) * csb, "gemm: B too short");
    assert!(c.len() >= (m - 1) * rsc + n, "gemm: C too short");
    if m <= SMALL_ROWS {
        gemm_small(m, k, n, alpha, a, rsa, csa, b, rsb, csb, beta, c, rsc);
        return;
    }
    // SAFETY: the asserts above bound every index dgemm touches within the
    // three slices, and `c` does not alias `a` or `b` (it is `&mut`).
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            rsc as isize,
            1,
        );
    }
}

/// Below this many rows, plain loops beat dgemm, whose packing of the
/// weight matrix costs more than the product itself (one-sample A2C steps,
/// the few agents whose episodes end at a step).
const SMALL_ROWS: usize = 4;

/// [`gemm`] by plain loops, with the inner loop over contiguous memory.
#[allow(clippy::too_many_arguments)]
fn gemm_small(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    rsa: usize,
    csa: usize,
    b: &[f64],
    rsb: usize,
    csb: usize,
    beta: f64,
    c: &mut [f64],
    rsc: usize,
) {
    for i in 0..m {
        let row = &mut c[i * rsc..i * rsc + n];
        if beta == 0.0 {
            row.fill(0.0);
        } else if beta != 1.0 {
            row.iter_mut().for_each(|x| *x *= beta);
        }
        if csb == 1 {
            // Rows of B are contiguous: accumulate α a_il · B[l, :].
            for l in 0..k {
                let s = alpha * a[i * rsa + l * csa];
                let brow = &b[l * rsb..l * rsb + n];
                for (x, y) in row.iter_mut().zip(brow) {
                    *x += s * y;
                }
            }
        } else {
            // Columns of B are contiguous (B = Wᵀ): one dot product per output.
            for (j, x) in row.iter_mut().enumerate() {
                let col = &b[j * csb..];
                let mut dot = 0.0;
                for l in 0..k {
                    dot += a[i * rsa + l * csa] * col[l * rsb];
                }
                *x += alpha * dot;
            }
        }
    }
}

impl Mlp {
    /// A network of widths `sizes`, Glorot-uniform initialised from `rng`
    /// (biases zero), with the last layer drawn as `last` says.
    pub fn new(sizes: &[usize], last: LastLayerInit, rng: &mut Rng) -> Self {
        assert!(sizes.len() >= 2 && sizes.iter().all(|&s| s > 0), "bad layer sizes {sizes:?}");
        let n_params = Self::count_params(sizes);
        let mut params = Vec::with_capacity(n_params);
        let n_layers = sizes.len() - 1;
        for l in 0..n_layers {
            let (fan_in, fan_out) = (sizes[l], sizes[l + 1]);
            let limit = match (l + 1 == n_layers, last) {
                (true, LastLayerInit::Uniform(limit)) => limit,
                _ => (6.0 / (fan_in + fan_out) as f64).sqrt(),
            };
            for _ in 0..fan_in * fan_out {
                params.push(rng.random_range(-limit..=limit));
            }
            params.extend(std::iter::repeat_n(0.0, fan_out));
        }
        Self { sizes: sizes.to_vec(), params }
    }

    pub fn count_params(sizes: &[usize]) -> usize {
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Check that the parameter vector fits the layer sizes (loading a model).
    pub fn validate(&self) -> Result<(), String> {
        if self.sizes.len() < 2 || self.sizes.contains(&0) {
            return Err(format!("bad layer sizes {:?}", self.sizes));
        }
        let want = Self::count_params(&self.sizes);
        if self.params.len() != want {
            return Err(format!("{} parameters for layer sizes {:?} (expected {want})", self.params.len(), self.sizes));
        }
        if let Some(p) = self.params.iter().find(|p| !p.is_finite()) {
            return Err(format!("non-finite parameter {p}"));
        }
        Ok(())
    }

    pub fn n_in(&self) -> usize {
        self.sizes[0]
    }

    pub fn n_out(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// (weights offset, bias offset) of layer `l`.
    fn offsets(&self, l: usize) -> (usize, usize) {
        let w = self.sizes.windows(2).take(l).map(|w| w[0] * w[1] + w[1]).sum::<usize>();
        (w, w + self.sizes[l] * self.sizes[l + 1])
    }

    /// Forward pass of `batch` rows of `input` (`batch × n_in`); returns the
    /// outputs (`batch × n_out`), kept in `ws` for [`Self::backward`].
    pub fn forward<'w>(&self, input: &[f64], batch: usize, ws: &'w mut Workspace) -> &'w [f64] {
        let n_layers = self.sizes.len() - 1;
        assert_eq!(input.len(), batch * self.n_in(), "forward: input of the wrong length");
        ws.acts.resize_with(n_layers + 1, Vec::new);
        ws.batch = batch;
        for (l, &width) in self.sizes.iter().enumerate() {
            let need = batch * width;
            if ws.acts[l].len() != need {
                ws.acts[l].resize(need, 0.0);
            }
        }
        ws.acts[0].copy_from_slice(input);
        for l in 0..n_layers {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.offsets(l);
            let w = &self.params[wo..bo];
            let b = &self.params[bo..bo + fan_out];
            let (before, after) = ws.acts.split_at_mut(l + 1);
            let x = &before[l];
            let y = &mut after[0];
            // Broadcast the bias, then accumulate X · Wᵀ on top (beta = 1).
            for row in y.chunks_exact_mut(fan_out) {
                row.copy_from_slice(b);
            }
            gemm(batch, fan_in, fan_out, 1.0, x, fan_in, 1, w, 1, fan_in, 1.0, y, fan_out);
            if l + 1 < n_layers {
                for v in y.iter_mut() {
                    *v = elu(*v);
                }
            }
        }
        &ws.acts[n_layers]
    }

    /// Backward pass after [`Self::forward`] on the same `ws`: given the
    /// gradient of the loss with respect to the outputs (`batch × n_out`),
    /// *adds* the gradient with respect to the parameters into `grad`.
    pub fn backward(&self, d_out: &[f64], ws: &mut Workspace, grad: &mut [f64]) {
        let n_layers = self.sizes.len() - 1;
        let batch = ws.batch;
        assert_eq!(d_out.len(), batch * self.n_out(), "backward: output gradient of the wrong length");
        assert_eq!(grad.len(), self.params.len(), "backward: gradient of the wrong length");
        ws.delta.clear();
        ws.delta.extend_from_slice(d_out);
        for l in (0..n_layers).rev() {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.offsets(l);
            let x = &ws.acts[l];
            // dW += δᵀ · X  (out × in), db += Σ_rows δ.
            gemm(fan_out, batch, fan_in, 1.0, &ws.delta, 1, fan_out, x, fan_in, 1, 1.0, &mut grad[wo..bo], fan_in);
            let gb = &mut grad[bo..bo + fan_out];
            for row in ws.delta.chunks_exact(fan_out) {
                for (g, d) in gb.iter_mut().zip(row) {
                    *g += d;
                }
            }
            if l == 0 {
                break;
            }
            // δ_in = (δ · W) ⊙ elu'(x): the previous layer's output gradient.
            ws.delta_in.resize(batch * fan_in, 0.0);
            let w = &self.params[wo..bo];
            gemm(batch, fan_out, fan_in, 1.0, &ws.delta, fan_out, 1, w, fan_in, 1, 0.0, &mut ws.delta_in, fan_in);
            for (d, &y) in ws.delta_in.iter_mut().zip(x.iter()) {
                *d *= elu_grad_from_output(y);
            }
            std::mem::swap(&mut ws.delta, &mut ws.delta_in);
        }
    }
}

/// Scale `grad` so that its Euclidean norm is at most `max_norm`; returns the
/// norm before clipping.
pub fn clip_grad_norm(grad: &mut [f64], max_norm: f64) -> f64 {
    let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
    if norm > max_norm && norm.is_finite() {
        let s = max_norm / norm;
        grad.iter_mut().for_each(|g| *g *= s);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_num::rng;

    /// A scalar loss of the outputs with a known gradient: Σ c_ij y_ij + ½ y_ij².
    fn loss(y: &[f64], c: &[f64]) -> f64 {
        y.iter().zip(c).map(|(y, c)| c * y + 0.5 * y * y).sum()
    }

    fn loss_grad(y: &[f64], c: &[f64]) -> Vec<f64> {
        y.iter().zip(c).map(|(y, c)| c + y).collect()
    }

    fn random_vec(n: usize, seed: u64) -> Vec<f64> {
        let mut r = rng::stream(seed, 0);
        (0..n).map(|_| r.random_range(-1.5..1.5)).collect()
    }

    #[test]
    fn gradients_match_finite_differences_for_every_parameter() {
        // Batches of 1 and 4 take the small-matrix loops, 7 the dgemm path.
        for batch in [1, 4, 7] {
            check_gradients(batch);
        }
    }

    fn check_gradients(batch: usize) {
        let mut r = rng::stream(1, 2);
        let net = Mlp::new(&[3, 7, 5, 2], LastLayerInit::Glorot, &mut r);
        let x = random_vec(batch * 3, 3);
        let c = random_vec(batch * 2, 4);
        let mut ws = Workspace::default();
        let y = net.forward(&x, batch, &mut ws).to_vec();
        let mut grad = vec![0.0; net.params.len()];
        net.backward(&loss_grad(&y, &c), &mut ws, &mut grad);
        let h = 1e-6;
        for k in 0..net.params.len() {
            let (mut plus, mut minus) = (net.clone(), net.clone());
            plus.params[k] += h;
            minus.params[k] -= h;
            let lp = loss(plus.forward(&x, batch, &mut ws), &c);
            let lm = loss(minus.forward(&x, batch, &mut ws), &c);
            let fd = (lp - lm) / (2.0 * h);
            assert!((fd - grad[k]).abs() < 1e-6 * (1.0 + fd.abs()), "parameter {k}: backprop {} vs fd {fd}", grad[k]);
        }
    }

    #[test]
    fn batch_gradient_is_the_mean_of_per_sample_gradients() {
        let mut r = rng::stream(5, 2);
        let net = Mlp::new(&[2, 40, 40, 2], LastLayerInit::Uniform(0.005), &mut r);
        let batch = 9;
        let x = random_vec(batch * 2, 6);
        let c = random_vec(batch * 2, 7);
        let mut ws = Workspace::default();
        let y = net.forward(&x, batch, &mut ws).to_vec();
        let d: Vec<f64> = loss_grad(&y, &c).iter().map(|g| g / batch as f64).collect();
        let mut batch_grad = vec![0.0; net.params.len()];
        net.backward(&d, &mut ws, &mut batch_grad);
        let mut mean = vec![0.0; net.params.len()];
        for i in 0..batch {
            let yi = net.forward(&x[i * 2..i * 2 + 2], 1, &mut ws).to_vec();
            let mut g = vec![0.0; net.params.len()];
            net.backward(&loss_grad(&yi, &c[i * 2..i * 2 + 2]), &mut ws, &mut g);
            for (m, g) in mean.iter_mut().zip(&g) {
                *m += g / batch as f64;
            }
        }
        for (a, b) in batch_grad.iter().zip(&mean) {
            assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn init_follows_glorot_and_the_small_last_layer() {
        let mut r = rng::stream(8, 2);
        let net = Mlp::new(&[2, 100, 100, 1], LastLayerInit::Uniform(0.005), &mut r);
        let (wo, bo) = net.offsets(1);
        let limit = (6.0f64 / 200.0).sqrt();
        let w1 = &net.params[wo..bo];
        assert!(w1.iter().all(|w| w.abs() <= limit));
        // Uniform(−a, a) has variance a²/3.
        let var = w1.iter().map(|w| w * w).sum::<f64>() / w1.len() as f64;
        assert!((var / (limit * limit / 3.0) - 1.0).abs() < 0.05, "variance {var}");
        let (wo, bo) = net.offsets(2);
        assert!(net.params[wo..bo].iter().all(|w| w.abs() <= 0.005));
        assert!(net.params[bo..].iter().all(|&b| b == 0.0));
        net.validate().unwrap();
    }
}
