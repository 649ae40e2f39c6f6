//! Pseudo-spectral direct numerical simulation of forced 2D turbulence.
//!
//! The vorticity `ω = ∂x u_z − ∂z u_x` of an incompressible flow on the
//! 2π-periodic square obeys
//!
//! ```text
//! ∂t ω + u·∇ω = −ν (−∇²)^p ω − α ω + f,      u = (∂z ψ, −∂x ψ),  ω = −∇²ψ
//! ```
//!
//! with a hyperviscosity of order `p` that removes enstrophy at small scales, a
//! linear (Ekman) drag `α` that removes the energy the inverse cascade brings
//! to the largest scales, and a large-scale random forcing `f`: every Fourier
//! mode in the shell `k_min ≤ |k| ≤ k_max` is an independent complex
//! Ornstein–Uhlenbeck process. Its amplitude is set from the energy injection
//! rate it would have in the white-noise limit, so the knob is physical.
//!
//! Spatial derivatives are spectral, products are formed on the grid and
//! dealiased by the 2/3 rule (modes with `|k_x|` or `|k_z| ≥ N/3` are kept at
//! zero), which makes the scheme a Galerkin truncation: without forcing and
//! dissipation it conserves energy and enstrophy up to the time-stepping error.
//! Time stepping is fourth-order Runge–Kutta with an integrating factor, so the
//! stiff linear terms are exact and the step is limited only by advection
//! (CFL). Steps are chosen so that the solver lands exactly on requested
//! times (the recorded frames).
//!
//! Layout: physical fields are row-major `[z][x]`; spectra are stored
//! transposed, `[k_x][k_z]`, because a 2D FFT is then two passes of row FFTs
//! with a single transpose between them. Spectral coefficients are normalised
//! so that `ω(x) = Σ_k ω̂_k e^{i k·x}`.
//!
//! Results depend only on the configuration (including the seed) and on the
//! FFT kernels that rustfft selects for the CPU; they do not depend on the
//! number of threads, because threads only split independent rows.

use std::sync::Arc;

use rand::Rng as _;
use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use rlflow_num::rng::{self, Rng};

/// Complex double, the solver's scalar.
pub type C64 = Complex<f64>;

/// Parameters of the simulation. The defaults are the TURB flow of docs/science.md §6.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DnsConfig {
    /// Collocation points per direction. Default 256 (docs/science.md §6).
    pub n: usize,
    /// Hyperviscosity coefficient `ν` of `−ν (−∇²)^p ω`.
    pub hyperviscosity: f64,
    /// Order `p` of the hyperviscosity (1 is ordinary viscosity).
    pub hyper_order: u32,
    /// Linear drag `α`.
    pub drag: f64,
    /// Forced shell, lower bound of `|k|`.
    pub forcing_k_min: f64,
    /// Forced shell, upper bound of `|k|`.
    pub forcing_k_max: f64,
    /// Energy injection rate `ε` of the forcing (white-noise limit).
    pub energy_injection: f64,
    /// Correlation time `τ_f` of the Ornstein–Uhlenbeck forcing.
    pub forcing_time: f64,
    /// CFL number `(max|u_x| + max|u_z|) dt / dx`; RK4 is stable up to ≈ 1.3.
    pub cfl: f64,
    /// Seed of the forcing and of the initial condition.
    pub seed: u64,
}

impl Default for DnsConfig {
    /// A forcing correlation time five times shorter than `τ_ω` makes the
    /// forcing white in time for the flow, so the injection rate is `ε`
    /// whatever the flow does (with `τ_f ≈ τ_ω` it follows the flow's own
    /// correlation with the forcing). docs/turb.md has the pilot runs.
    fn default() -> Self {
        Self {
            n: 256,
            hyperviscosity: 1.681e-14,
            hyper_order: 4,
            drag: 0.842,
            forcing_k_min: 2.0,
            forcing_k_max: 3.0,
            energy_injection: 11.92,
            forcing_time: 0.0215,
            cfl: 0.8,
            seed: 0,
        }
    }
}

/// Wavenumber of FFT index `m` on an `n`-point grid.
#[inline]
fn wavenumber(m: usize, n: usize) -> f64 {
    if m <= n / 2 {
        m as f64
    } else {
        m as f64 - n as f64
    }
}

/// Largest wavenumber kept by the 2/3 rule: `3 k_keep < n`, so that the
/// aliases of a product of two kept modes all fall outside the kept set.
pub fn dealias_kmax(n: usize) -> usize {
    (n - 1) / 3
}

/// 1D FFTs of length `n` over every contiguous line of a buffer, planned
/// once, the lines split into chunks that run on the rayon pool (one
/// scratch per chunk). Each line is transformed alone, so the chunking never
/// changes the result. The 2D and the 3D solver ([`crate::dns3d`]) build
/// their transforms from it.
pub(crate) struct LineFft {
    n: usize,
    fwd: Arc<dyn Fft<f64>>,
    inv: Arc<dyn Fft<f64>>,
    /// One scratch per chunk of lines, so chunks can run on different threads.
    pub(crate) scratch: Vec<Vec<C64>>,
    lines_per_chunk: usize,
}

impl LineFft {
    /// Plans for `lines` lines of length `n`, cut into `chunks` chunks.
    pub(crate) fn new(n: usize, lines: usize, chunks: usize) -> Self {
        let mut planner = FftPlanner::new();
        let fwd = planner.plan_fft_forward(n);
        let inv = planner.plan_fft_inverse(n);
        let lines_per_chunk = lines.div_ceil(chunks.clamp(1, lines));
        let len = fwd.get_inplace_scratch_len().max(inv.get_inplace_scratch_len());
        let scratch = (0..lines.div_ceil(lines_per_chunk)).map(|_| vec![C64::default(); len]).collect();
        Self { n, fwd, inv, scratch, lines_per_chunk }
    }

    /// The forward (or inverse, unnormalised) FFT of every line of `a`.
    pub(crate) fn lines(&mut self, a: &mut [C64], forward: bool) {
        let fft = if forward { &self.fwd } else { &self.inv };
        a.par_chunks_mut(self.lines_per_chunk * self.n)
            .zip(self.scratch.par_iter_mut())
            .for_each(|(chunk, s)| fft.process_with_scratch(chunk, s));
    }
}

/// A 2D FFT planned once, with its scratch buffers.
struct Fft2 {
    n: usize,
    rows: LineFft,
}

impl Fft2 {
    fn new(n: usize) -> Self {
        Self { n, rows: LineFft::new(n, n, rayon::current_num_threads()) }
    }

    fn rows(&mut self, a: &mut [C64], forward: bool) {
        self.rows.lines(a, forward);
    }

    fn transpose(n: usize, a: &[C64], out: &mut [C64]) {
        const B: usize = 16;
        out.par_chunks_mut(B * n).enumerate().for_each(|(rb, block)| {
            let r0 = rb * B;
            let rows = block.len() / n;
            for c0 in (0..n).step_by(B) {
                for r in 0..rows {
                    for c in c0..(c0 + B).min(n) {
                        block[r * n + c] = a[c * n + r0 + r];
                    }
                }
            }
        });
    }

    /// Physical `[z][x]` field `a` (overwritten) to its unnormalised spectrum
    /// `[k_x][k_z]` in `out`.
    fn forward(&mut self, a: &mut [C64], out: &mut [C64]) {
        self.rows(a, true);
        Self::transpose(self.n, a, out);
        self.rows(out, true);
    }

    /// Spectrum `[k_x][k_z]` (overwritten) to the physical `[z][x]` field in `out`.
    fn inverse(&mut self, a: &mut [C64], out: &mut [C64]) {
        self.rows(a, false);
        Self::transpose(self.n, a, out);
        self.rows(out, false);
    }
}

/// Wavevectors of the spectral layout and the dealiasing mask.
#[derive(Debug, Clone)]
struct Grid {
    n: usize,
    kx: Vec<f64>,
    kz: Vec<f64>,
    k2: Vec<f64>,
    /// `1/k²`, 0 at `k = 0`.
    inv_k2: Vec<f64>,
    /// 1 for kept modes, 0 for those the 2/3 rule removes.
    keep: Vec<f64>,
}

impl Grid {
    fn new(n: usize) -> Self {
        let kmax = dealias_kmax(n) as f64;
        let mut g = Grid {
            n,
            kx: vec![0.0; n * n],
            kz: vec![0.0; n * n],
            k2: vec![0.0; n * n],
            inv_k2: vec![0.0; n * n],
            keep: vec![0.0; n * n],
        };
        for a in 0..n {
            for b in 0..n {
                let idx = a * n + b;
                let (kx, kz) = (wavenumber(a, n), wavenumber(b, n));
                let k2 = kx * kx + kz * kz;
                g.kx[idx] = kx;
                g.kz[idx] = kz;
                g.k2[idx] = k2;
                g.inv_k2[idx] = if k2 > 0.0 { 1.0 / k2 } else { 0.0 };
                g.keep[idx] = if kx.abs() <= kmax && kz.abs() <= kmax { 1.0 } else { 0.0 };
            }
        }
        g
    }

    /// Spectral index of the wavevector `(kx, kz)`.
    fn index(&self, kx: i64, kz: i64) -> usize {
        let n = self.n as i64;
        (kx.rem_euclid(n) * n + kz.rem_euclid(n)) as usize
    }
}

/// The velocity, its gradient and the vorticity at a point, computed exactly
/// from the spectrum: `[u_x, u_z, ∂x u_x, ∂x u_z, ∂z u_x]`.
pub type PointFields = [f64; 5];

/// Energy, enstrophy and the rms values at one instant.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Diagnostics {
    pub time: f64,
    /// `E = ½ <|u|²>`.
    pub energy: f64,
    /// `Z = ½ <ω²>`.
    pub enstrophy: f64,
    /// `sqrt(<|u|²>)`.
    pub u_rms: f64,
    /// `sqrt(<ω²>)`.
    pub omega_rms: f64,
}

/// One forced mode: its index, its mirror `−k`'s index and its OU amplitude.
#[derive(Debug, Clone)]
struct ForcedMode {
    idx: usize,
    mirror: usize,
    amp: C64,
}

/// The solver: state, plans and scratch.
pub struct Dns {
    cfg: DnsConfig,
    grid: Grid,
    fft: Fft2,
    /// Linear operator `L(k) = −ν k^{2p} − α` on kept modes.
    lin: Vec<f64>,
    omega: Vec<C64>,
    forced: Vec<ForcedMode>,
    /// Stationary std of each forced mode's OU amplitude.
    forcing_sigma: f64,
    force: Vec<C64>,
    rng: Rng,
    time: f64,
    /// `max|u_x| + max|u_z|` at the last evaluation of the nonlinear term.
    speed: f64,
    // Integrating factors for the cached step length.
    factor_dt: f64,
    e_full: Vec<f64>,
    e_half: Vec<f64>,
    // Scratch, allocated once.
    k: [Vec<C64>; 4],
    stage: Vec<C64>,
    buf_a: Vec<C64>,
    buf_b: Vec<C64>,
    buf_c: Vec<C64>,
}

/// Standard complex normal `ξ` with `E|ξ|² = 1` (Box–Muller).
fn complex_normal(rng: &mut Rng) -> C64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]: ln is finite
    let u2: f64 = rng.random::<f64>();
    let r = (-u1.ln()).sqrt(); // |ξ|² ~ Exp(1)
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    C64::new(r * c, r * s)
}

impl Dns {
    /// A new simulation at `t = 0`, started from random vorticity in the forced
    /// shell with roughly the stationary energy, to shorten the spin-up.
    pub fn new(cfg: DnsConfig) -> Self {
        let mut dns = Self::unforced(cfg.clone());
        let mut rng = rng::stream(cfg.seed, rng::purpose::FLOW + 1);
        let target_energy = cfg.energy_injection / (2.0 * cfg.drag.max(1e-12));
        let pairs: Vec<(usize, usize)> = dns.forced.iter().map(|m| (m.idx, m.mirror)).collect();
        for (idx, mirror) in pairs {
            let w = complex_normal(&mut rng);
            dns.omega[idx] = w;
            dns.omega[mirror] = w.conj();
        }
        let e = dns.diagnostics().energy;
        if e > 0.0 {
            let s = (target_energy / e).sqrt();
            dns.omega.iter_mut().for_each(|w| *w *= s);
        }
        dns
    }

    /// A simulation with zero initial vorticity; set it with [`Self::set_vorticity`].
    pub fn unforced(cfg: DnsConfig) -> Self {
        assert!(cfg.n >= 8 && cfg.n.is_multiple_of(2), "grid size {} must be even and ≥ 8", cfg.n);
        assert!(cfg.cfl > 0.0 && cfg.forcing_time > 0.0, "cfl and forcing_time must be > 0");
        let n = cfg.n;
        let grid = Grid::new(n);
        let lin = (0..n * n)
            .map(|i| {
                if grid.keep[i] == 0.0 {
                    return 0.0;
                }
                -cfg.hyperviscosity * grid.k2[i].powi(cfg.hyper_order as i32) - cfg.drag
            })
            .collect();
        // Forced modes: one representative per ± pair (kz > 0, or kz = 0 and kx > 0).
        let mut forced = Vec::new();
        let mut sum_inv_k2 = 0.0;
        let kf = cfg.forcing_k_max.ceil() as i64;
        for kx in -kf..=kf {
            for kz in 0..=kf {
                if kz == 0 && kx <= 0 {
                    continue;
                }
                let k = ((kx * kx + kz * kz) as f64).sqrt();
                if k >= cfg.forcing_k_min && k <= cfg.forcing_k_max && cfg.energy_injection > 0.0 {
                    forced.push(ForcedMode {
                        idx: grid.index(kx, kz),
                        mirror: grid.index(-kx, -kz),
                        amp: C64::default(),
                    });
                    sum_inv_k2 += 2.0 / (k * k);
                }
            }
        }
        // White-noise limit of the OU forcing: intensity 2σ²τ_f per mode, which
        // injects ε = ½ Σ_k 2σ²τ_f / k² of energy (sum over both ±k).
        let forcing_sigma =
            if forced.is_empty() { 0.0 } else { (cfg.energy_injection / (cfg.forcing_time * sum_inv_k2)).sqrt() };
        let mut rng = rng::stream(cfg.seed, rng::purpose::FLOW);
        for m in &mut forced {
            m.amp = forcing_sigma * complex_normal(&mut rng);
        }
        let zeros = || vec![C64::default(); n * n];
        let mut dns = Dns {
            fft: Fft2::new(n),
            lin,
            omega: zeros(),
            forced,
            forcing_sigma,
            force: zeros(),
            rng,
            time: 0.0,
            speed: 0.0,
            factor_dt: f64::NAN,
            e_full: vec![0.0; n * n],
            e_half: vec![0.0; n * n],
            k: [zeros(), zeros(), zeros(), zeros()],
            stage: zeros(),
            buf_a: zeros(),
            buf_b: zeros(),
            buf_c: zeros(),
            grid,
            cfg,
        };
        dns.fill_force();
        dns
    }

    pub fn config(&self) -> &DnsConfig {
        &self.cfg
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Number of forced ± mode pairs.
    pub fn forced_modes(&self) -> usize {
        self.forced.len()
    }

    /// Replace the vorticity by the physical field `w` (`[z][x]`, length `n²`);
    /// it is projected on the kept (dealiased) modes.
    pub fn set_vorticity(&mut self, w: &[f64]) {
        let n = self.cfg.n;
        assert_eq!(w.len(), n * n, "vorticity field of the wrong size");
        for (b, &x) in self.buf_a.iter_mut().zip(w) {
            *b = C64::new(x, 0.0);
        }
        self.fft.forward(&mut self.buf_a, &mut self.omega);
        let norm = 1.0 / (n * n) as f64;
        for (w, &keep) in self.omega.iter_mut().zip(&self.grid.keep) {
            *w *= norm * keep;
        }
        self.speed = 0.0;
    }

    /// The vorticity spectrum, layout `[k_x][k_z]`.
    pub fn vorticity_spectrum(&self) -> &[C64] {
        &self.omega
    }

    fn fill_force(&mut self) {
        self.force.iter_mut().for_each(|f| *f = C64::default());
        for m in &self.forced {
            self.force[m.idx] = m.amp;
            self.force[m.mirror] = m.amp.conj();
        }
    }

    /// Advance the OU forcing by `dt` (exact update of the linear SDE).
    fn advance_forcing(&mut self, dt: f64) {
        let a = (-dt / self.cfg.forcing_time).exp();
        let b = self.forcing_sigma * (1.0 - a * a).sqrt();
        for m in &mut self.forced {
            m.amp = a * m.amp + b * complex_normal(&mut self.rng);
        }
        self.fill_force();
    }

    /// `out = P[−u·∇ω] + f` for vorticity spectrum `v`; returns `max|u_x| + max|u_z|`.
    fn nonlinear(&mut self, v_src: Source, out_slot: usize) -> f64 {
        let n = self.cfg.n;
        let g = &self.grid;
        let v: &[C64] = match v_src {
            Source::Omega => &self.omega,
            Source::Stage => &self.stage,
        };
        // Packed spectra: (u_x + i u_z)^ = (kx + i kz) ψ̂ and (∂xω + i ∂zω)^ = i (kx + i kz) ω̂.
        self.buf_a.par_iter_mut().zip(self.buf_b.par_iter_mut()).enumerate().for_each(|(i, (a, b))| {
            let kk = C64::new(g.kx[i], g.kz[i]);
            let w = v[i];
            *a = kk * (w * g.inv_k2[i]);
            *b = C64::new(0.0, 1.0) * kk * w;
        });
        self.fft.inverse(&mut self.buf_a, &mut self.buf_c);
        std::mem::swap(&mut self.buf_a, &mut self.buf_c); // buf_a: u
        self.fft.inverse(&mut self.buf_b, &mut self.buf_c); // buf_c: ∇ω
        let (mx, mz) = self
            .buf_a
            .par_iter_mut()
            .zip(self.buf_c.par_iter())
            .map(|(u, dw)| {
                let (ux, uz) = (u.re, u.im);
                *u = C64::new(ux * dw.re + uz * dw.im, 0.0);
                (ux.abs(), uz.abs())
            })
            .reduce(|| (0.0, 0.0), |p, q| (p.0.max(q.0), p.1.max(q.1)));
        self.fft.forward(&mut self.buf_a, &mut self.buf_b);
        let norm = -1.0 / (n * n) as f64;
        let (keep, force) = (&self.grid.keep, &self.force);
        self.k[out_slot].par_iter_mut().enumerate().for_each(|(i, o)| {
            *o = (self.buf_b[i] * norm + force[i]) * keep[i];
        });
        mx + mz
    }

    fn set_factors(&mut self, dt: f64) {
        if dt == self.factor_dt {
            return;
        }
        for i in 0..self.lin.len() {
            self.e_full[i] = (self.lin[i] * dt).exp();
            self.e_half[i] = (self.lin[i] * 0.5 * dt).exp();
        }
        self.factor_dt = dt;
    }

    /// One integrating-factor RK4 step of length `dt`.
    pub fn step(&mut self, dt: f64) {
        self.set_factors(dt);
        let h = 0.5 * dt;
        self.speed = self.nonlinear(Source::Omega, 0);
        {
            let (w, k1, eh) = (&self.omega, &self.k[0], &self.e_half);
            self.stage.par_iter_mut().enumerate().for_each(|(i, s)| *s = eh[i] * (w[i] + h * k1[i]));
        }
        self.nonlinear(Source::Stage, 1);
        {
            let (w, k2, eh) = (&self.omega, &self.k[1], &self.e_half);
            self.stage.par_iter_mut().enumerate().for_each(|(i, s)| *s = eh[i] * w[i] + h * k2[i]);
        }
        self.nonlinear(Source::Stage, 2);
        {
            let (w, k3, eh, ef) = (&self.omega, &self.k[2], &self.e_half, &self.e_full);
            self.stage.par_iter_mut().enumerate().for_each(|(i, s)| *s = ef[i] * w[i] + dt * eh[i] * k3[i]);
        }
        self.nonlinear(Source::Stage, 3);
        {
            let [k1, k2, k3, k4] = &self.k;
            let (eh, ef) = (&self.e_half, &self.e_full);
            self.omega.par_iter_mut().enumerate().for_each(|(i, w)| {
                *w = ef[i] * *w + dt / 6.0 * (ef[i] * k1[i] + 2.0 * eh[i] * (k2[i] + k3[i]) + k4[i]);
            });
        }
        self.advance_forcing(dt);
        self.time += dt;
    }

    /// `max|u_x| + max|u_z|` now (one pass of the nonlinear term if unknown).
    fn current_speed(&mut self) -> f64 {
        if self.speed == 0.0 {
            self.speed = self.nonlinear(Source::Omega, 0);
        }
        self.speed
    }

    /// Advance to exactly `t_end` in equal steps that respect the CFL number;
    /// returns the number of steps taken.
    pub fn advance_to(&mut self, t_end: f64) -> usize {
        let span = t_end - self.time;
        assert!(span >= 0.0, "cannot go back in time from {} to {t_end}", self.time);
        if span == 0.0 {
            return 0;
        }
        let dx = std::f64::consts::TAU / self.cfg.n as f64;
        let speed = self.current_speed().max(1e-12);
        // The forcing is held constant over a step, so a step must also be
        // short against its correlation time, or it would inject too much.
        let max_dt = (self.cfg.cfl * dx / speed).min(0.2 * self.cfg.forcing_time);
        let steps = ((span / max_dt).ceil() as usize).max(1);
        let dt = span / steps as f64;
        let t0 = self.time;
        for s in 0..steps {
            self.step(dt);
            // From the count, so that frame times carry no accumulated rounding.
            self.time = t0 + (s + 1) as f64 * dt;
        }
        self.time = t_end;
        steps
    }

    /// Energy, enstrophy and rms values, from the spectrum (Parseval).
    pub fn diagnostics(&self) -> Diagnostics {
        let (mut e, mut z) = (0.0, 0.0);
        for (i, w) in self.omega.iter().enumerate() {
            let a = w.norm_sqr();
            z += a;
            e += a * self.grid.inv_k2[i];
        }
        Diagnostics { time: self.time, energy: 0.5 * e, enstrophy: 0.5 * z, u_rms: e.sqrt(), omega_rms: z.sqrt() }
    }

    /// Energy spectrum `E(k)` in unit shells `k − ½ ≤ |k| < k + ½`, for `k = 0 ..`.
    pub fn energy_spectrum(&self) -> Vec<f64> {
        let kmax = dealias_kmax(self.cfg.n);
        let mut spec = vec![0.0; (kmax as f64 * std::f64::consts::SQRT_2).ceil() as usize + 2];
        for (i, w) in self.omega.iter().enumerate() {
            let shell = self.grid.k2[i].sqrt().round() as usize;
            if shell < spec.len() {
                spec[shell] += 0.5 * w.norm_sqr() * self.grid.inv_k2[i];
            }
        }
        spec
    }

    /// The five fields `[u_x, u_z, ∂x u_x, ∂x u_z, ∂z u_x]` on the grid, each
    /// row-major `[z][x]`, by three packed inverse FFTs.
    pub fn fields(&mut self) -> [Vec<f64>; 5] {
        let n = self.cfg.n;
        let g = &self.grid;
        let w = &self.omega;
        let mut out: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; n * n]);
        // (u_x + i u_z)^ = (kx + i kz)ψ̂; (A_xx + i A_zx)^ = i kx (kx + i kz)ψ̂; (A_xz + i ω)^ = −kz²ψ̂ + i ω̂.
        for pass in 0..3 {
            for i in 0..n * n {
                let psi = w[i] * g.inv_k2[i];
                let kk = C64::new(g.kx[i], g.kz[i]);
                self.buf_a[i] = match pass {
                    0 => kk * psi,
                    1 => C64::new(0.0, g.kx[i]) * kk * psi,
                    _ => -g.kz[i] * g.kz[i] * psi + C64::new(0.0, 1.0) * w[i],
                };
            }
            self.fft.inverse(&mut self.buf_a, &mut self.buf_c);
            let (re, im) = match pass {
                0 => (0, Some(1)),
                1 => (2, Some(3)),
                _ => (4, None),
            };
            for (i, c) in self.buf_c.iter().enumerate() {
                out[re][i] = c.re;
                if let Some(im) = im {
                    out[im][i] = c.im;
                }
            }
        }
        out
    }

    /// The stream function `ψ` on the grid (row-major `[z][x]`): the one field
    /// from which the velocity and its gradient follow by differentiation.
    pub fn stream_function(&mut self) -> Vec<f64> {
        for i in 0..self.omega.len() {
            self.buf_a[i] = self.omega[i] * self.grid.inv_k2[i];
        }
        self.fft.inverse(&mut self.buf_a, &mut self.buf_c);
        self.buf_c.iter().map(|c| c.re).collect()
    }

    /// Exact spectral evaluation of the five fields at the point `(x, z)`:
    /// the truth against which interpolation from stored frames is measured.
    pub fn evaluate(&self, x: f64, z: f64) -> PointFields {
        let n = self.cfg.n;
        let kmax = dealias_kmax(n) as i64;
        let phase = |k: i64, y: f64| C64::from_polar(1.0, k as f64 * y);
        let ez: Vec<C64> = (-kmax..=kmax).map(|k| phase(k, z)).collect();
        let mut acc = [0.0; 5];
        for kx in -kmax..=kmax {
            let ex = phase(kx, x);
            // Σ over kz of ψ̂ e^{i kz z} weighted by 1, kz, kz² for this kx.
            let (mut s0, mut s1, mut s2) = (C64::default(), C64::default(), C64::default());
            for (j, kz) in (-kmax..=kmax).enumerate() {
                let i = self.grid.index(kx, kz);
                let psi = self.omega[i] * self.grid.inv_k2[i] * ez[j];
                let kzf = kz as f64;
                s0 += psi;
                s1 += psi * kzf;
                s2 += psi * kzf * kzf;
            }
            let (s0, s1, s2) = (s0 * ex, s1 * ex, s2 * ex);
            let kxf = kx as f64;
            let i = C64::new(0.0, 1.0);
            acc[0] += (i * s1).re; // u_x = ∂z ψ
            acc[1] += (-i * kxf * s0).re; // u_z = −∂x ψ
            acc[2] += (-kxf * s1).re; // ∂x u_x = −∂x∂z ψ
            acc[3] += (kxf * kxf * s0).re; // ∂x u_z = −∂x² ψ
            acc[4] += (-s2).re; // ∂z u_x = ∂z² ψ
        }
        acc
    }
}

/// Which spectrum the nonlinear term reads.
#[derive(Clone, Copy)]
enum Source {
    Omega,
    Stage,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inviscid(n: usize) -> DnsConfig {
        DnsConfig {
            n,
            hyperviscosity: 0.0,
            hyper_order: 1,
            drag: 0.0,
            energy_injection: 0.0,
            cfl: 0.5,
            ..DnsConfig::default()
        }
    }

    fn grid_points(n: usize) -> impl Iterator<Item = (usize, f64, f64)> {
        let h = std::f64::consts::TAU / n as f64;
        (0..n * n).map(move |i| (i, (i % n) as f64 * h, (i / n) as f64 * h))
    }

    #[test]
    fn decaying_taylor_green_vortex_decays_at_the_viscous_rate() {
        // ω = 2 sin x sin z is an exact solution: u·∇ω = 0, and with viscosity
        // ν (p = 1) it decays as exp(−ν k² t) with k² = 2.
        let nu = 0.05;
        let cfg = DnsConfig { hyperviscosity: nu, hyper_order: 1, ..inviscid(32) };
        let mut dns = Dns::unforced(cfg);
        let w0: Vec<f64> = grid_points(32).map(|(_, x, z)| 2.0 * x.sin() * z.sin()).collect();
        dns.set_vorticity(&w0);
        dns.advance_to(2.0);
        let decay = (-nu * 2.0 * 2.0f64).exp();
        let fields = dns.fields();
        for (i, x, z) in grid_points(32) {
            // ψ = sin x sin z, so u_x = ∂zψ = sin x cos z.
            let expect_ux = decay * x.sin() * z.cos();
            assert!((fields[0][i] - expect_ux).abs() < 1e-12, "u_x {} vs {expect_ux}", fields[0][i]);
        }
        let d = dns.diagnostics();
        // E = ½<|u|²> = ½ · ½ · decay² for this vortex.
        assert!((d.energy - 0.25 * decay * decay).abs() < 1e-12, "energy {}", d.energy);
    }

    #[test]
    fn spectral_fields_match_the_analytic_derivatives() {
        // ψ = sin(x + 2z) + 0.3 cos(3x − z): ω = −∇²ψ = 5 sin(x+2z) + 3 cos(3x−z).
        let n = 32;
        let mut dns = Dns::unforced(inviscid(n));
        let w: Vec<f64> =
            grid_points(n).map(|(_, x, z)| 5.0 * (x + 2.0 * z).sin() + 3.0 * (3.0 * x - z).cos()).collect();
        dns.set_vorticity(&w);
        let f = dns.fields();
        let exact = |x: f64, z: f64| -> PointFields {
            let (a, b) = (x + 2.0 * z, 3.0 * x - z);
            // u_x = ∂zψ, u_z = −∂xψ
            let ux = 2.0 * a.cos() + 0.3 * b.sin();
            let uz = -(a.cos() - 0.9 * b.sin());
            let dxux = -2.0 * a.sin() + 0.9 * b.cos();
            let dxuz = a.sin() + 2.7 * b.cos();
            let dzux = -4.0 * a.sin() - 0.3 * b.cos();
            [ux, uz, dxux, dxuz, dzux]
        };
        let psi = dns.stream_function();
        for (i, x, z) in grid_points(n) {
            let e = exact(x, z);
            for c in 0..5 {
                assert!((f[c][i] - e[c]).abs() < 1e-12, "field {c} at ({x}, {z}): {} vs {}", f[c][i], e[c]);
            }
            let expect_psi = (x + 2.0 * z).sin() + 0.3 * (3.0 * x - z).cos();
            assert!((psi[i] - expect_psi).abs() < 1e-12, "ψ at ({x}, {z}): {} vs {expect_psi}", psi[i]);
        }
        // Off-grid, the exact spectral sum must agree too.
        for (x, z) in [(0.123, 4.56), (3.3, 0.7), (6.0, 6.2)] {
            let (p, e) = (dns.evaluate(x, z), exact(x, z));
            for c in 0..5 {
                assert!((p[c] - e[c]).abs() < 1e-12, "field {c} at ({x}, {z}): {} vs {}", p[c], e[c]);
            }
        }
    }

    #[test]
    fn truncated_euler_conserves_energy_and_enstrophy() {
        // A random multi-mode field with no forcing and no dissipation: the
        // dealiased scheme conserves both invariants up to RK4's error.
        let n = 32;
        let mut dns = Dns::unforced(DnsConfig { cfl: 0.25, ..inviscid(n) });
        let mut rng = rng::stream(3, 0);
        let modes: Vec<(f64, f64, f64, f64)> = (0..12)
            .map(|_| (rng.random_range(-5..=5) as f64, rng.random_range(-5..=5) as f64, rng.random(), rng.random()))
            .collect();
        let w: Vec<f64> = grid_points(n)
            .map(|(_, x, z)| modes.iter().map(|&(a, b, amp, ph)| amp * (a * x + b * z + 6.0 * ph).cos()).sum())
            .collect();
        dns.set_vorticity(&w);
        let d0 = dns.diagnostics();
        let before = dns.vorticity_spectrum().to_vec();
        dns.advance_to(3.0);
        let d1 = dns.diagnostics();
        // The flow must actually have changed, or the test proves nothing.
        let change: f64 = dns.vorticity_spectrum().iter().zip(&before).map(|(a, b)| (a - b).norm_sqr()).sum();
        assert!(change > 0.1 * d0.enstrophy, "the flow barely evolved ({change})");
        assert!((d1.energy / d0.energy - 1.0).abs() < 1e-6, "energy {} → {}", d0.energy, d1.energy);
        assert!((d1.enstrophy / d0.enstrophy - 1.0).abs() < 1e-6, "enstrophy {} → {}", d0.enstrophy, d1.enstrophy);
    }

    #[test]
    fn forcing_and_drag_reach_the_injection_balance() {
        // With drag only (no viscosity) the stationary energy is ≈ ε / 2α.
        let cfg = DnsConfig {
            n: 32,
            hyperviscosity: 1e-6,
            hyper_order: 2,
            drag: 2.0,
            energy_injection: 1.0,
            forcing_time: 0.02,
            ..DnsConfig::default()
        };
        let mut dns = Dns::new(cfg);
        dns.advance_to(2.0);
        let mut e = 0.0;
        for k in 1..=200 {
            dns.advance_to(2.0 + 0.05 * k as f64);
            e += dns.diagnostics().energy / 200.0;
        }
        assert!((e / 0.25 - 1.0).abs() < 0.3, "mean energy {e}, expected ≈ 0.25");
    }

    #[test]
    fn same_seed_same_flow_other_seed_other_flow() {
        let cfg = DnsConfig { n: 32, ..DnsConfig::default() };
        let run = |seed| {
            let mut d = Dns::new(DnsConfig { seed, ..cfg.clone() });
            d.advance_to(0.1);
            d.vorticity_spectrum().to_vec()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }
}
