//! Pseudo-spectral direct numerical simulation of forced homogeneous isotropic
//! 3D turbulence: the flow of a future TURB3D environment, which will
//! interpolate the velocity and its gradient from this solver's grid fields.
//!
//! The velocity of an incompressible flow on the 2π-periodic cube obeys
//!
//! ```text
//! ∂t u = u × ω − ∇(p + ½|u|²) + ν ∇²u + f,      ∇·u = 0,  ω = ∇ × u
//! ```
//!
//! (the nonlinear term in rotational form). In Fourier space the pressure is
//! removed by the projection `P(k) = I − k kᵀ/k²` onto solenoidal fields:
//!
//! ```text
//! ∂t û = P(k) [u × ω]^ − ν k² û + f̂
//! ```
//!
//! Spectral coefficients are normalised so that `u(x) = Σ_k û_k e^{i k·x}`,
//! hence `E = ½ <|u|²> = ½ Σ_k |û_k|²` (Parseval).
//!
//! **Dealiasing**: spherical 2/3 rule. Only modes with `|k| < N/3` are kept;
//! every component of a kept mode is then below `N/3`, so the sum of two kept
//! modes has components below `2N/3` and its alias (a shift by `N` in some
//! component) has a component above `N/3`, outside the kept ball. The product
//! `u × ω` formed on the grid is therefore exact on the kept modes, and the
//! scheme is a Galerkin truncation: with `ν = 0` and no forcing it conserves
//! energy up to the time-stepping error (`u · (u × ω) = 0` pointwise). The
//! largest resolved wavenumber is `k_max = N/3`.
//!
//! **Forcing**: constant power in the band `0 < |k| ≤ k_f`:
//! `f̂_k = ε_target û_k / (2 E_f)` on those modes, with `E_f = ½ Σ_{0<|k|≤k_f} |û_k|²`
//! the energy of the band. The injection `Σ_k Re(û_k* · f̂_k)` is then exactly
//! `ε_target` at every instant, so in a stationary state the mean dissipation
//! must equal `ε_target`: the energy balance is a real check on the solver.
//! The forcing is deterministic (the only randomness is the initial
//! condition), solenoidal (parallel to `û`) and isotropic on average. It is
//! part of the nonlinear right-hand side (it depends on `E_f`), not of the
//! integrating factor.
//!
//! **Time stepping**: classical RK4 with an integrating factor `e^{−ν k² t}`,
//! so the viscous term is exact and the step is limited only by advection:
//! `dt (max|u_x| + max|u_y| + max|u_z|) / dx ≤ CFL` (RK4 on the imaginary
//! axis is stable up to `2√2`, and `k_max dx = 2π/3`, hence CFL ≲ 1.35).
//! [`Dns3d::advance_to`] re-chooses the step after each step so that it lands
//! exactly on the requested time.
//!
//! **Viscosity**: a configuration field. [`viscosity_for_resolution`] gives
//! the `ν` for which the Kolmogorov scale `η = (ν³/ε)^{1/4}` satisfies
//! `k_max η = c` (the usual resolution criterion is `c ≥ 1`) at mean
//! dissipation `ε`: `ν = ε^{1/3} (c / k_max)^{4/3}`. With constant-power
//! forcing the mean dissipation is `ε_target`, so the criterion holds on
//! average by construction.
//!
//! **Initial condition**: [`Dns3d::new`] draws a random solenoidal, real
//! (Hermitian) field from the seed with shell spectrum
//! `E(k) ∝ k⁴ exp(−2 (k/k0)²)` and total energy `initial_energy`;
//! [`Dns3d::set_velocity`] and [`Dns3d::set_velocity_fn`] set any field
//! (projected on the kept solenoidal modes), for tests.
//!
//! **FFTs**: a complex 3D FFT is three passes of 1D FFTs over contiguous lines
//! with a transpose between passes. Physical fields are `[z][y][x]`
//! (`x` fastest); spectra are `[k_x][k_y][k_z]` (`k_z` fastest), because the
//! forward transform is then `x`-lines, an in-slab transpose, `y`-lines, one
//! `N × N²` transpose and `z`-lines, and the inverse the same backwards. Real
//! fields are packed two per complex transform (`a + i b`) and separated by
//! Hermitian symmetry, so a right-hand side costs 5 complex FFTs (3 inverse
//! for `u` and `ω`, 2 forward for `u × ω`) instead of 9.
//!
//! **Memory**: 12 complex `N³` fields (state, RK4 accumulator, stage, three
//! FFT work buffers), i.e. **192 bytes per grid point** (50 MB at 64³, 403 MB
//! at 128³, 3.2 GB at 256³), all allocated once; tables are `O(N²)`.
//! [`Dns3d::fields`] returns 12 real fields (96 bytes per point) on top.
//! The spectra are stored in full, not in half (Hermitian) storage: simpler,
//! at twice the minimum memory.
//!
//! Results depend only on the configuration (including the seed) and on the
//! FFT kernels that rustfft selects for the CPU; they do not depend on the
//! number of threads: threads only split independent lines and points, and
//! every sum is taken in a fixed order (per-plane partials, then in sequence).

use rand::Rng as _;
use rayon::prelude::*;

use rlflow_num::rng::{self, Rng};

use crate::dns::LineFft;
pub use crate::dns::C64;

const I: C64 = C64 { re: 0.0, im: 1.0 };

/// Parameters of the 3D simulation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Dns3dConfig {
    /// Collocation points per direction (even, ≥ 8).
    pub n: usize,
    /// Kinematic viscosity `ν` (see [`viscosity_for_resolution`]).
    pub viscosity: f64,
    /// Power `ε_target` injected by the forcing; 0 switches the forcing off.
    pub energy_injection: f64,
    /// Forced band `0 < |k| ≤ forcing_k`.
    pub forcing_k: f64,
    /// CFL number `dt (max|u_x| + max|u_y| + max|u_z|) / dx`; RK4 is stable up to ≈ 1.35.
    pub cfl: f64,
    /// Energy of the random initial condition.
    pub initial_energy: f64,
    /// Peak wavenumber `k0` of the initial spectrum `k⁴ exp(−2 (k/k0)²)`.
    pub initial_k0: f64,
    /// Seed of the initial condition.
    pub seed: u64,
}

impl Default for Dns3dConfig {
    /// 64³, `ε = 0.1`, `k_f = 2.5` and `ν` for `k_max η = 1`. The initial
    /// energy is close to the stationary one of this configuration
    /// (docs/turb3d.md), to shorten the spin-up.
    fn default() -> Self {
        Self::for_resolution(64, 0.1, 1.0)
    }
}

impl Dns3dConfig {
    /// The default configuration at `n³` with injection `eps` and the
    /// viscosity for which `k_max η = kmax_eta` at mean dissipation `eps`.
    pub fn for_resolution(n: usize, eps: f64, kmax_eta: f64) -> Self {
        Self {
            n,
            viscosity: viscosity_for_resolution(n, eps, kmax_eta),
            energy_injection: eps,
            forcing_k: 2.5,
            cfl: 0.8,
            initial_energy: 0.5,
            initial_k0: 3.0,
            seed: 0,
        }
    }
}

/// Largest resolved wavenumber of the spherical 2/3 rule on an `n`-point grid: `n/3`.
pub fn dealias_kmax(n: usize) -> f64 {
    n as f64 / 3.0
}

/// The viscosity for which `k_max η = kmax_eta` when the mean dissipation is
/// `eps`: from `η = (ν³/ε)^{1/4} = kmax_eta / k_max`, `ν = ε^{1/3} (kmax_eta / k_max)^{4/3}`
/// with `k_max = n/3`.
pub fn viscosity_for_resolution(n: usize, eps: f64, kmax_eta: f64) -> f64 {
    eps.cbrt() * (kmax_eta / dealias_kmax(n)).powf(4.0 / 3.0)
}

/// Signed wavenumber of FFT index `m` on an `n`-point grid.
#[inline]
fn wavenumber(m: usize, n: usize) -> i64 {
    if m <= n / 2 {
        m as i64
    } else {
        m as i64 - n as i64
    }
}

/// Out-of-place transpose of the row-major `rows × cols` matrix `a`:
/// `out[c][r] = a[r][c]`, in tiles, parallel over blocks of output rows.
fn transpose(a: &[C64], out: &mut [C64], rows: usize, cols: usize) {
    const B: usize = 16;
    out.par_chunks_mut(B * rows).enumerate().for_each(|(cb, block)| {
        let c0 = cb * B;
        let nc = block.len() / rows;
        for r0 in (0..rows).step_by(B) {
            for r in r0..(r0 + B).min(rows) {
                let src = &a[r * cols + c0..r * cols + c0 + nc];
                for (c, &x) in src.iter().enumerate() {
                    block[c * rows + r] = x;
                }
            }
        }
    });
}

/// Transpose the last two axes of `[s][r][c]` (`n` slabs of `n × n`), parallel over slabs.
fn transpose_slabs(n: usize, a: &[C64], out: &mut [C64]) {
    out.par_chunks_mut(n * n).zip(a.par_chunks(n * n)).for_each(|(o, s)| {
        const B: usize = 16;
        for r0 in (0..n).step_by(B) {
            for c0 in (0..n).step_by(B) {
                for r in r0..(r0 + B).min(n) {
                    for c in c0..(c0 + B).min(n) {
                        o[c * n + r] = s[r * n + c];
                    }
                }
            }
        }
    });
}

/// A 3D FFT planned once, with its scratch buffers.
struct Fft3 {
    n: usize,
    lines: LineFft,
}

impl Fft3 {
    fn new(n: usize) -> Self {
        // A few chunks per thread, so that a thread slowed by other load
        // does not hold the pass up; the chunking never changes the result.
        Self { n, lines: LineFft::new(n, n * n, 4 * rayon::current_num_threads()) }
    }

    /// 1D FFTs of all `n²` contiguous lines of `a`.
    fn lines(&mut self, a: &mut [C64], forward: bool) {
        self.lines.lines(a, forward);
    }

    /// Physical `[z][y][x]` field `a` to its unnormalised spectrum
    /// `[k_x][k_y][k_z]`, in place; `tmp` is scratch of the same size.
    fn forward(&mut self, a: &mut [C64], tmp: &mut [C64]) {
        let n = self.n;
        self.lines(a, true); // [z][y][k_x]
        transpose_slabs(n, a, tmp); // [z][k_x][y]
        self.lines(tmp, true); // [z][k_x][k_y]
        transpose(tmp, a, n, n * n); // [k_x][k_y][z]
        self.lines(a, true); // [k_x][k_y][k_z]
    }

    /// Spectrum `[k_x][k_y][k_z]` to the physical `[z][y][x]` field (the sum
    /// `Σ_k a_k e^{i k·x}`, unnormalised), in place; `tmp` is scratch.
    fn inverse(&mut self, a: &mut [C64], tmp: &mut [C64]) {
        let n = self.n;
        self.lines(a, false); // [k_x][k_y][z]
        transpose(a, tmp, n * n, n); // [z][k_x][k_y]
        self.lines(tmp, false); // [z][k_x][y]
        transpose_slabs(n, tmp, a); // [z][y][k_x]
        self.lines(a, false); // [z][y][x]
    }
}

/// Wavenumber tables of the spectral layout.
#[derive(Debug, Clone)]
struct Waves {
    n: usize,
    /// Signed wavenumber of each FFT index.
    k: Vec<i64>,
    /// The same as `f64`.
    kf: Vec<f64>,
    /// 1 on kept modes (`0 < |k|² < N²/9`), 0 elsewhere, indexed by the integer `|k|²`.
    keep: Vec<f64>,
}

impl Waves {
    fn new(n: usize) -> Self {
        let k: Vec<i64> = (0..n).map(|m| wavenumber(m, n)).collect();
        let kf = k.iter().map(|&m| m as f64).collect();
        let n2 = (n * n) as i64;
        let keep = (0..=3 * n2 / 4).map(|k2| if k2 > 0 && 9 * k2 < n2 { 1.0 } else { 0.0 }).collect();
        Self { n, k, kf, keep }
    }

    /// `|k|²` (an integer) of spectral row `row = i_x n + i_y` and column `iz`.
    #[inline]
    fn k2(&self, row: usize, iz: usize) -> usize {
        let (a, b, c) = (self.k[row / self.n], self.k[row % self.n], self.k[iz]);
        (a * a + b * b + c * c) as usize
    }

    /// Wavevector of spectral row `row` and column `iz`.
    #[inline]
    fn vec(&self, row: usize, iz: usize) -> [f64; 3] {
        [self.kf[row / self.n], self.kf[row % self.n], self.kf[iz]]
    }

    /// Spectral index of `−k` for the mode at `row`, `iz`.
    #[inline]
    fn mirror(&self, row: usize, iz: usize) -> usize {
        let n = self.n;
        let neg = |m: usize| (n - m) % n;
        (neg(row / n) * n + neg(row % n)) * n + neg(iz)
    }

    /// Spectral index of the wavevector `(kx, ky, kz)`.
    fn index(&self, kx: i64, ky: i64, kz: i64) -> usize {
        let n = self.n as i64;
        ((kx.rem_euclid(n) * n + ky.rem_euclid(n)) * n + kz.rem_euclid(n)) as usize
    }
}

/// Three complex `N³` fields: the components of a vector spectrum.
type Vec3 = [Vec<C64>; 3];

/// Separate the spectra of the real fields packed in `z0 = a + i b`,
/// `z1 = c` (unnormalised forward transforms) by Hermitian symmetry, scale by
/// `1/N³`, project on solenoidal fields and keep the dealiased modes:
/// `out = keep · P(k) (â, b̂, ĉ)`. The result is exactly Hermitian (the
/// arithmetic at `−k` is the mirror image of that at `k`).
fn unpack_project(w: &Waves, z0: &[C64], z1: &[C64], out: &mut Vec3) {
    let n = w.n;
    let half = 0.5 / (n * n * n) as f64;
    let [ox, oy, oz] = out;
    ox.par_chunks_mut(n).zip(oy.par_chunks_mut(n)).zip(oz.par_chunks_mut(n)).enumerate().for_each(
        |(row, ((ox, oy), oz))| {
            for iz in 0..n {
                let k2 = w.k2(row, iz);
                if w.keep[k2] == 0.0 {
                    (ox[iz], oy[iz], oz[iz]) = (C64::default(), C64::default(), C64::default());
                    continue;
                }
                let (i, j) = (row * n + iz, w.mirror(row, iz));
                let (a, am) = (z0[i], z0[j].conj());
                let (c, cm) = (z1[i], z1[j].conj());
                let nx = (a + am) * half;
                let ny = (a - am) * C64::new(0.0, -half); // (a − ā)/(2i)
                let nz = (c + cm) * half;
                let [kx, ky, kz] = w.vec(row, iz);
                let s = (kx * nx + ky * ny + kz * nz) / k2 as f64;
                ox[iz] = nx - kx * s;
                oy[iz] = ny - ky * s;
                oz[iz] = nz - kz * s;
            }
        },
    );
}

/// The velocity and its gradient on the grid, each field `[z][y][x]` with
/// `x` fastest (index `(i_z N + i_y) N + i_x`, point `2π (i_x, i_y, i_z) / N`).
#[derive(Debug, Clone, PartialEq)]
pub struct GridFields {
    /// `u_x, u_y, u_z`.
    pub velocity: [Vec<f64>; 3],
    /// `A_ij = ∂_j u_i` at `gradient[3 i + j]`.
    pub gradient: [Vec<f64>; 9],
}

impl GridFields {
    /// Zeroed fields for an `n³` grid.
    pub fn new(n: usize) -> Self {
        Self {
            velocity: std::array::from_fn(|_| vec![0.0; n * n * n]),
            gradient: std::array::from_fn(|_| vec![0.0; n * n * n]),
        }
    }
}

/// Index of grid point `(ix, iy, iz)` in a physical field.
#[inline]
pub fn point_index(n: usize, ix: usize, iy: usize, iz: usize) -> usize {
    (iz * n + iy) * n + ix
}

/// One-point statistics at one instant, from the spectrum.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Diagnostics3d {
    pub time: f64,
    /// `E = ½ <|u|²>`.
    pub energy: f64,
    /// `ε = ν <|ω|²> = 2ν Σ k² E(k)`.
    pub dissipation: f64,
    /// Injection `Σ Re(û*·f̂)` of the forcing (`ε_target`, or 0 unforced).
    pub injection: f64,
    /// `u_rms = sqrt(2E/3)`, the rms of one component.
    pub u_rms: f64,
    /// Taylor microscale `λ = sqrt(15 ν u_rms² / ε)`.
    pub taylor_microscale: f64,
    /// `Re_λ = u_rms λ / ν`.
    pub re_lambda: f64,
    /// Kolmogorov length `η = (ν³/ε)^{1/4}`.
    pub eta: f64,
    /// Kolmogorov time `τ_η = sqrt(ν/ε)`.
    pub tau_eta: f64,
    /// Integral scale `L = π/(2 u_rms²) Σ_k E_k/|k|` (the sum over modes, the
    /// lattice form of `∫ E(k)/k dk`).
    pub integral_scale: f64,
    /// Large-eddy time `T_L = L / u_rms`.
    pub large_eddy_time: f64,
    /// `k_max η` with `k_max = N/3`.
    pub kmax_eta: f64,
    /// `max_k |k·û_k|`.
    pub max_divergence: f64,
    /// `max_k |k·û_k| / max_k |k| |û_k|`: 0 up to round-off for a solenoidal field.
    pub relative_divergence: f64,
}

/// Energy budget integrated (trapezoidal rule over the steps) since the last
/// [`Dns3d::reset_budget`]: `energy_now − energy_start ≈ injected − dissipated`
/// up to the time-stepping error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Budget {
    pub duration: f64,
    pub energy_start: f64,
    /// `∫ P dt`.
    pub injected: f64,
    /// `∫ ε dt`.
    pub dissipated: f64,
    /// `∫ E dt`, for the time-averaged energy.
    pub energy_integral: f64,
}

/// Energy, dissipation and injection at one instant.
#[derive(Debug, Clone, Copy, Default)]
struct Rates {
    energy: f64,
    dissipation: f64,
    injection: f64,
}

/// Which spectrum the right-hand side reads.
#[derive(Clone, Copy)]
enum Src {
    State,
    Stage,
}

/// The 3D solver: state, plans and scratch.
pub struct Dns3d {
    cfg: Dns3dConfig,
    waves: Waves,
    fft: Fft3,
    /// Spectral indices of the forced modes, in increasing order (sums over
    /// them are taken in this order).
    forced: Vec<usize>,
    /// `σ û` on the forced modes for the right-hand side being evaluated.
    forced_vals: Vec<[C64; 3]>,
    /// Integrating factors `e^{−ν k² dt}`, `e^{−ν k² dt/2}` times the
    /// dealiasing mask, indexed by the integer `|k|²`.
    e_full: Vec<f64>,
    e_half: Vec<f64>,
    factor_dt: f64,
    u: Vec3,
    acc: Vec3,
    /// RK4 stage; also holds each right-hand side, and is FFT scratch.
    stage: Vec3,
    work: Vec3,
    /// Per-plane partial sums, so that totals do not depend on the threads.
    partials: Vec<[f64; 2]>,
    time: f64,
    steps: u64,
    /// `max|u_x| + max|u_y| + max|u_z|` at the last evaluation on the state (0: unknown).
    speed: f64,
    rates: Rates,
    budget: Budget,
}

/// Standard complex normal `ξ` with `E|ξ|² = 1` (Box–Muller).
fn complex_normal(rng: &mut Rng) -> C64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]: ln is finite
    let u2: f64 = rng.random::<f64>();
    let r = (-u1.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    C64::new(r * c, r * s)
}

impl Dns3d {
    /// A new simulation at `t = 0` from the seeded random initial condition
    /// (solenoidal, spectrum `∝ k⁴ exp(−2 (k/k0)²)`, energy `initial_energy`).
    pub fn new(cfg: Dns3dConfig) -> Self {
        let mut dns = Self::zero(cfg);
        dns.random_initial_condition();
        dns
    }

    /// A simulation with zero velocity; set it with [`Self::set_velocity`].
    pub fn zero(cfg: Dns3dConfig) -> Self {
        let n = cfg.n;
        assert!(n >= 8 && n.is_multiple_of(2), "grid size {n} must be even and ≥ 8");
        assert!(cfg.cfl > 0.0 && cfg.viscosity >= 0.0, "cfl must be > 0 and viscosity ≥ 0");
        assert!(
            cfg.energy_injection <= 0.0 || (cfg.forcing_k >= 1.0 && cfg.forcing_k < dealias_kmax(n)),
            "forcing band |k| ≤ {} must contain |k| = 1 and lie below k_max = {}",
            cfg.forcing_k,
            dealias_kmax(n)
        );
        let waves = Waves::new(n);
        let mut forced = Vec::new();
        if cfg.energy_injection > 0.0 {
            let kf = cfg.forcing_k.floor() as i64;
            for kx in -kf..=kf {
                for ky in -kf..=kf {
                    for kz in -kf..=kf {
                        let k2 = (kx * kx + ky * ky + kz * kz) as f64;
                        if k2 > 0.0 && k2 <= cfg.forcing_k * cfg.forcing_k {
                            forced.push(waves.index(kx, ky, kz));
                        }
                    }
                }
            }
            forced.sort_unstable();
        }
        let zeros = || vec![C64::default(); n * n * n];
        let vec3 = || [zeros(), zeros(), zeros()];
        let table = waves.keep.len();
        Self {
            fft: Fft3::new(n),
            forced_vals: vec![[C64::default(); 3]; forced.len()],
            forced,
            e_full: vec![0.0; table],
            e_half: vec![0.0; table],
            factor_dt: f64::NAN,
            u: vec3(),
            acc: vec3(),
            stage: vec3(),
            work: vec3(),
            partials: vec![[0.0; 2]; n],
            time: 0.0,
            steps: 0,
            speed: 0.0,
            rates: Rates::default(),
            budget: Budget { duration: 0.0, energy_start: 0.0, injected: 0.0, dissipated: 0.0, energy_integral: 0.0 },
            waves,
            cfg,
        }
    }

    pub fn config(&self) -> &Dns3dConfig {
        &self.cfg
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Steps taken since construction.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Number of forced modes (both `±k`).
    pub fn forced_modes(&self) -> usize {
        self.forced.len()
    }

    /// Bytes held by the solver's field buffers (12 complex `N³` fields).
    pub fn memory_bytes(&self) -> usize {
        let fields: usize = [&self.u, &self.acc, &self.stage, &self.work]
            .iter()
            .flat_map(|v| v.iter())
            .map(|f| f.capacity() * std::mem::size_of::<C64>())
            .sum();
        let scratch: usize = self.fft.lines.scratch.iter().map(|s| s.capacity() * std::mem::size_of::<C64>()).sum();
        fields + scratch
    }

    /// The velocity spectrum `[û_x, û_y, û_z]`, each `[k_x][k_y][k_z]`.
    pub fn velocity_spectrum(&self) -> &[Vec<C64>; 3] {
        &self.u
    }

    /// Spectral index of the wavevector `(kx, ky, kz)` in [`Self::velocity_spectrum`].
    pub fn spectral_index(&self, kx: i64, ky: i64, kz: i64) -> usize {
        self.waves.index(kx, ky, kz)
    }

    /// Replace the velocity by the physical field `(ux, uy, uz)` (each
    /// `[z][y][x]`, length `N³`); it is projected on the kept solenoidal modes
    /// and its mean is removed.
    pub fn set_velocity(&mut self, ux: &[f64], uy: &[f64], uz: &[f64]) {
        let len = self.cfg.n.pow(3);
        assert!(ux.len() == len && uy.len() == len && uz.len() == len, "velocity field of the wrong size");
        let [w0, w1, w2] = &mut self.work;
        w0.par_iter_mut().zip(ux.par_iter().zip(uy.par_iter())).for_each(|(w, (&a, &b))| *w = C64::new(a, b));
        w1.par_iter_mut().zip(uz.par_iter()).for_each(|(w, &c)| *w = C64::new(c, 0.0));
        self.fft.forward(w0, w2);
        self.fft.forward(w1, w2);
        unpack_project(&self.waves, w0, w1, &mut self.u);
        self.state_changed();
    }

    /// [`Self::set_velocity`] from a function of the point `(x, y, z)`.
    pub fn set_velocity_fn(&mut self, f: impl Fn(f64, f64, f64) -> [f64; 3] + Sync) {
        let n = self.cfg.n;
        let h = std::f64::consts::TAU / n as f64;
        let vals: Vec<[f64; 3]> = (0..n * n * n)
            .into_par_iter()
            .map(|i| f((i % n) as f64 * h, ((i / n) % n) as f64 * h, (i / (n * n)) as f64 * h))
            .collect();
        let comp = |c: usize| vals.iter().map(|v| v[c]).collect::<Vec<f64>>();
        let (ux, uy, uz) = (comp(0), comp(1), comp(2));
        self.set_velocity(&ux, &uy, &uz);
    }

    /// The seeded random initial condition, drawn mode by mode in index order
    /// (so independent of the threads), made Hermitian and solenoidal, then
    /// scaled shell by shell to the prescribed spectrum.
    fn random_initial_condition(&mut self) {
        let n = self.cfg.n;
        let w = &self.waves;
        let mut rng = rng::stream(self.cfg.seed, rng::purpose::FLOW + 3);
        for i in 0..n * n * n {
            let (row, iz) = (i / n, i % n);
            let kept = w.keep[w.k2(row, iz)] != 0.0;
            for c in 0..3 {
                let xi = complex_normal(&mut rng);
                self.u[c][i] = if kept { xi } else { C64::default() };
            }
        }
        // Hermitian (û(−k) = conj û(k)) and solenoidal, pair by pair.
        for i in 0..n * n * n {
            let (row, iz) = (i / n, i % n);
            let j = w.mirror(row, iz);
            if j < i || w.keep[w.k2(row, iz)] == 0.0 {
                continue;
            }
            let v: [C64; 3] = std::array::from_fn(|c| 0.5 * (self.u[c][i] + self.u[c][j].conj()));
            let k = w.vec(row, iz);
            let s = (k[0] * v[0] + k[1] * v[1] + k[2] * v[2]) / w.k2(row, iz) as f64;
            for c in 0..3 {
                let p = v[c] - k[c] * s;
                self.u[c][i] = p;
                self.u[c][j] = p.conj();
            }
        }
        let shells = self.shell_count();
        let mut have = vec![0.0; shells];
        for i in 0..n * n * n {
            let k2 = w.k2(i / n, i % n);
            if w.keep[k2] == 0.0 {
                continue;
            }
            have[(k2 as f64).sqrt().round() as usize] += 0.5 * (0..3).map(|c| self.u[c][i].norm_sqr()).sum::<f64>();
        }
        let k0 = self.cfg.initial_k0;
        let shape: Vec<f64> = (0..shells)
            .map(|s| if s == 0 { 0.0 } else { (s as f64).powi(4) * (-2.0 * (s as f64 / k0).powi(2)).exp() })
            .collect();
        let total: f64 = shape.iter().zip(&have).filter(|(_, &h)| h > 0.0).map(|(s, _)| s).sum();
        let gain: Vec<f64> = shape
            .iter()
            .zip(&have)
            .map(|(&s, &h)| if h > 0.0 { (self.cfg.initial_energy * s / total / h).sqrt() } else { 0.0 })
            .collect();
        for i in 0..n * n * n {
            let k2 = w.k2(i / n, i % n);
            if w.keep[k2] == 0.0 {
                continue;
            }
            let g = gain[(k2 as f64).sqrt().round() as usize];
            for c in 0..3 {
                self.u[c][i] *= g;
            }
        }
        self.state_changed();
    }

    /// After the state was replaced: forget the cached speed, restart the budget.
    fn state_changed(&mut self) {
        self.speed = 0.0;
        self.rates = self.compute_rates();
        self.reset_budget();
    }

    /// Number of unit shells `k − ½ ≤ |k| < k + ½` holding kept modes.
    fn shell_count(&self) -> usize {
        dealias_kmax(self.cfg.n).round() as usize + 1
    }

    /// Forcing coefficient `σ = ε_target / (2 E_f)` of the field `v` (0 when
    /// unforced or when the band is empty), summed in index order.
    fn forcing_rate(eps: f64, forced: &[usize], v: &Vec3) -> (f64, f64) {
        let two_ef: f64 = forced.iter().map(|&i| v[0][i].norm_sqr() + v[1][i].norm_sqr() + v[2][i].norm_sqr()).sum();
        let sigma = if eps > 0.0 && two_ef > 0.0 { eps / two_ef } else { 0.0 };
        (sigma, two_ef)
    }

    /// Right-hand side `P[u × ω]^ + f̂` of the spectrum `src` into `stage`
    /// (which may be `src`); returns `max|u_x| + max|u_y| + max|u_z|`.
    fn rhs(&mut self, src: Src) -> f64 {
        let n = self.cfg.n;
        let eps = self.cfg.energy_injection;
        let Self { u, stage, work, fft, waves: w, forced, forced_vals, .. } = self;
        let v: &Vec3 = match src {
            Src::State => u,
            Src::Stage => stage,
        };
        let (sigma, _) = Self::forcing_rate(eps, forced, v);
        for (slot, &i) in forced_vals.iter_mut().zip(forced.iter()) {
            *slot = [sigma * v[0][i], sigma * v[1][i], sigma * v[2][i]];
        }
        // Packed spectra of the six real fields: (u_x + i u_y, u_z + i ω_x, ω_y + i ω_z), ω̂ = i k × û.
        let [w0, w1, w2] = work;
        w0.par_chunks_mut(n).zip(w1.par_chunks_mut(n)).zip(w2.par_chunks_mut(n)).enumerate().for_each(
            |(row, ((a, b), c))| {
                for iz in 0..n {
                    let i = row * n + iz;
                    let [kx, ky, kz] = w.vec(row, iz);
                    let (vx, vy, vz) = (v[0][i], v[1][i], v[2][i]);
                    let ox = I * (ky * vz - kz * vy);
                    let oy = I * (kz * vx - kx * vz);
                    let oz = I * (kx * vy - ky * vx);
                    a[iz] = vx + I * vy;
                    b[iz] = vz + I * ox;
                    c[iz] = oy + I * oz;
                }
            },
        );
        let scratch = &mut stage[0];
        fft.inverse(w0, scratch);
        fft.inverse(w1, scratch);
        fft.inverse(w2, scratch);
        // u × ω on the grid, packed as (c_x + i c_y, c_z); max is exact in any order.
        let m = w0
            .par_chunks_mut(n)
            .zip(w1.par_chunks_mut(n))
            .zip(w2.par_chunks(n))
            .map(|((a, b), c)| {
                let mut m = [0.0f64; 3];
                for j in 0..n {
                    let (ux, uy, uz) = (a[j].re, a[j].im, b[j].re);
                    let (ox, oy, oz) = (b[j].im, c[j].re, c[j].im);
                    m = [m[0].max(ux.abs()), m[1].max(uy.abs()), m[2].max(uz.abs())];
                    a[j] = C64::new(uy * oz - uz * oy, uz * ox - ux * oz);
                    b[j] = C64::new(ux * oy - uy * ox, 0.0);
                }
                m
            })
            .reduce(|| [0.0; 3], |p, q| [p[0].max(q[0]), p[1].max(q[1]), p[2].max(q[2])]);
        fft.forward(w0, w2);
        fft.forward(w1, w2);
        unpack_project(w, w0, w1, stage);
        for (vals, &i) in forced_vals.iter().zip(forced.iter()) {
            for c in 0..3 {
                stage[c][i] += vals[c];
            }
        }
        m[0] + m[1] + m[2]
    }

    fn set_factors(&mut self, dt: f64) {
        if dt == self.factor_dt {
            return;
        }
        for (k2, &keep) in self.waves.keep.iter().enumerate() {
            let nu_k2 = self.cfg.viscosity * k2 as f64;
            self.e_full[k2] = keep * (-nu_k2 * dt).exp();
            self.e_half[k2] = keep * (-nu_k2 * 0.5 * dt).exp();
        }
        self.factor_dt = dt;
    }

    /// `f(e_full, e_half, u, acc, stage)` at every mode, in parallel.
    fn update<F>(&mut self, f: F)
    where
        F: Fn(f64, f64, &mut C64, &mut C64, &mut C64) + Sync,
    {
        let n = self.cfg.n;
        let (w, ef, eh) = (&self.waves, &self.e_full, &self.e_half);
        for c in 0..3 {
            self.u[c]
                .par_chunks_mut(n)
                .zip(self.acc[c].par_chunks_mut(n))
                .zip(self.stage[c].par_chunks_mut(n))
                .enumerate()
                .for_each(|(row, ((u, a), s))| {
                    for iz in 0..n {
                        let k2 = w.k2(row, iz);
                        f(ef[k2], eh[k2], &mut u[iz], &mut a[iz], &mut s[iz]);
                    }
                });
        }
    }

    /// One integrating-factor RK4 step of length `dt`, in low storage: the
    /// accumulator gathers `E u + dt/6 (E k1 + 2 E_h k2 + 2 E_h k3 + k4)` as
    /// the stages come, and each stage's right-hand side overwrites the stage.
    pub fn step(&mut self, dt: f64) {
        self.set_factors(dt);
        let (h, d6, d3) = (0.5 * dt, dt / 6.0, dt / 3.0);
        self.speed = self.rhs(Src::State);
        self.update(|ef, eh, u, acc, k| {
            *acc = ef * (*u + d6 * *k);
            *k = eh * (*u + h * *k);
        });
        self.rhs(Src::Stage);
        self.update(|_, eh, u, acc, k| {
            *acc += d3 * eh * *k;
            *k = eh * *u + h * *k;
        });
        self.rhs(Src::Stage);
        self.update(|ef, eh, u, acc, k| {
            *acc += d3 * eh * *k;
            *k = ef * *u + dt * eh * *k;
        });
        self.rhs(Src::Stage);
        self.update(|_, _, u, acc, k| *u = *acc + d6 * *k);
        self.time += dt;
        self.steps += 1;
        let (old, new) = (self.rates, self.compute_rates());
        self.budget.duration += dt;
        self.budget.injected += h * (old.injection + new.injection);
        self.budget.dissipated += h * (old.dissipation + new.dissipation);
        self.budget.energy_integral += h * (old.energy + new.energy);
        self.rates = new;
    }

    /// `max|u_x| + max|u_y| + max|u_z|` (one right-hand side if unknown).
    fn current_speed(&mut self) -> f64 {
        if self.speed == 0.0 {
            self.speed = self.rhs(Src::State);
        }
        self.speed
    }

    /// The CFL step; also short against the forcing's growth time `1/σ`, which
    /// matters only when the forced band holds almost no energy.
    fn max_dt(&mut self) -> f64 {
        let dx = std::f64::consts::TAU / self.cfg.n as f64;
        let speed = self.current_speed().max(1e-12);
        let (sigma, _) = Self::forcing_rate(self.cfg.energy_injection, &self.forced, &self.u);
        let dt = self.cfg.cfl * dx / speed;
        if sigma > 0.0 {
            dt.min(0.5 / sigma)
        } else {
            dt
        }
    }

    /// Advance to exactly `t_end`; each step is the remaining span split
    /// evenly into as many steps as the current CFL limit needs, so the step
    /// follows the flow and the last one lands on `t_end`. Returns the number
    /// of steps taken.
    pub fn advance_to(&mut self, t_end: f64) -> usize {
        assert!(t_end >= self.time, "cannot go back in time from {} to {t_end}", self.time);
        let mut steps = 0;
        loop {
            let span = t_end - self.time;
            if span <= 1e-12 * t_end.abs().max(1.0) {
                break;
            }
            let left = (span / self.max_dt()).ceil().max(1.0);
            self.step(span / left);
            steps += 1;
            if left == 1.0 {
                break;
            }
        }
        self.time = t_end;
        steps
    }

    /// Energy, dissipation and injection of the state, summed in a fixed order.
    fn compute_rates(&mut self) -> Rates {
        let n = self.cfg.n;
        let w = &self.waves;
        let [ux, uy, uz] = &self.u;
        self.partials
            .par_iter_mut()
            .zip(ux.par_chunks(n * n).zip(uy.par_chunks(n * n)).zip(uz.par_chunks(n * n)))
            .enumerate()
            .for_each(|(plane, (p, ((a, b), c)))| {
                let (mut e, mut d) = (0.0, 0.0);
                for j in 0..n * n {
                    let k2 = w.k2(plane * n + j / n, j % n) as f64;
                    let s = a[j].norm_sqr() + b[j].norm_sqr() + c[j].norm_sqr();
                    e += s;
                    d += k2 * s;
                }
                *p = [e, d];
            });
        let (mut e, mut d) = (0.0, 0.0);
        for p in &self.partials {
            e += p[0];
            d += p[1];
        }
        let (sigma, two_ef) = Self::forcing_rate(self.cfg.energy_injection, &self.forced, &self.u);
        Rates { energy: 0.5 * e, dissipation: self.cfg.viscosity * d, injection: sigma * two_ef }
    }

    /// Injection rate `Σ_k Re(û_k* · f̂_k)` of the forcing now, summed over the
    /// forced modes from the forcing itself (equal to `ε_target` up to round-off).
    pub fn injection_rate(&self) -> f64 {
        let (sigma, _) = Self::forcing_rate(self.cfg.energy_injection, &self.forced, &self.u);
        self.forced
            .iter()
            .map(|&i| (0..3).map(|c| (self.u[c][i].conj() * (sigma * self.u[c][i])).re).sum::<f64>())
            .sum()
    }

    /// The energy budget since the last [`Self::reset_budget`].
    pub fn budget(&self) -> Budget {
        self.budget
    }

    /// Restart the budget integrals from the current state.
    pub fn reset_budget(&mut self) {
        self.budget = Budget {
            duration: 0.0,
            energy_start: self.rates.energy,
            injected: 0.0,
            dissipated: 0.0,
            energy_integral: 0.0,
        };
    }

    /// Energy now (cheap: cached after each step).
    pub fn energy(&self) -> f64 {
        self.rates.energy
    }

    /// Dissipation `ε = ν <|ω|²>` now (cached after each step).
    pub fn dissipation(&self) -> f64 {
        self.rates.dissipation
    }

    /// Energy spectrum `E(k)` summed over unit shells: the energy of the
    /// modes with `k − ½ ≤ |k| < k + ½`, for `k = 0 ..= round(N/3)`, so that
    /// `Σ_k E(k) = E` exactly.
    pub fn energy_spectrum(&self) -> Vec<f64> {
        self.spectrum_and_moments().0
    }

    /// Shell-averaged energy spectrum `E(k) = V_k <½|û|²>_shell`: the mean
    /// energy per mode of the unit shell times the shell's volume
    /// `V_k = 4πk² + π/3`. The number of lattice points in a unit shell
    /// scatters about `V_k` (by −13 % at k = 3 and +4 % at k = 4, say), which
    /// puts a ±15 % saw-tooth on the summed spectrum at low k; the average
    /// removes it (`Σ_k E(k)` is then `E` only approximately). The last shell
    /// is cut by the dealiasing at `N/3` and is extrapolated to a full shell.
    pub fn energy_spectrum_shell_averaged(&self) -> Vec<f64> {
        let (sum, count) = (self.spectrum_and_moments().0, self.shell_modes());
        sum.iter()
            .zip(&count)
            .enumerate()
            .map(|(k, (&e, &c))| {
                let v = 4.0 * std::f64::consts::PI * (k * k) as f64 + std::f64::consts::PI / 3.0;
                if c > 0 {
                    e * v / c as f64
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Number of kept modes in each unit shell.
    pub fn shell_modes(&self) -> Vec<usize> {
        let n = self.cfg.n;
        let mut count = vec![0; self.shell_count()];
        for row in 0..n * n {
            for iz in 0..n {
                let k2 = self.waves.k2(row, iz);
                if self.waves.keep[k2] != 0.0 {
                    count[(k2 as f64).sqrt().round() as usize] += 1;
                }
            }
        }
        count
    }

    /// The spectrum, `Σ_k E_k/|k|`, `max|k·û|` and `max |k||û|`, from per-plane partials.
    fn spectrum_and_moments(&self) -> (Vec<f64>, f64, f64, f64) {
        let n = self.cfg.n;
        let w = &self.waves;
        let shells = self.shell_count();
        let [ux, uy, uz] = &self.u;
        let planes: Vec<(Vec<f64>, f64, f64, f64)> = ux
            .par_chunks(n * n)
            .zip(uy.par_chunks(n * n).zip(uz.par_chunks(n * n)))
            .enumerate()
            .map(|(plane, (a, (b, c)))| {
                let mut spec = vec![0.0; shells];
                let (mut inv_k, mut div, mut ku) = (0.0, 0.0f64, 0.0f64);
                for j in 0..n * n {
                    let (row, iz) = (plane * n + j / n, j % n);
                    let k2 = w.k2(row, iz);
                    if w.keep[k2] == 0.0 {
                        continue;
                    }
                    let k = (k2 as f64).sqrt();
                    let s = a[j].norm_sqr() + b[j].norm_sqr() + c[j].norm_sqr();
                    spec[k.round() as usize] += 0.5 * s;
                    inv_k += 0.5 * s / k;
                    let kv = w.vec(row, iz);
                    div = div.max((kv[0] * a[j] + kv[1] * b[j] + kv[2] * c[j]).norm());
                    ku = ku.max(k * s.sqrt());
                }
                (spec, inv_k, div, ku)
            })
            .collect();
        let mut spec = vec![0.0; shells];
        let (mut inv_k, mut div, mut ku) = (0.0, 0.0f64, 0.0f64);
        for (s, i, d, k) in planes {
            spec.iter_mut().zip(&s).for_each(|(a, b)| *a += b);
            inv_k += i;
            div = div.max(d);
            ku = ku.max(k);
        }
        (spec, inv_k, div, ku)
    }

    /// All one-point statistics now (one pass over the spectrum).
    pub fn diagnostics(&self) -> Diagnostics3d {
        let (_, inv_k, div, ku) = self.spectrum_and_moments();
        let Rates { energy, dissipation, injection } = self.rates;
        let nu = self.cfg.viscosity;
        let u_rms = (2.0 * energy / 3.0).sqrt();
        let lambda = (15.0 * nu * u_rms * u_rms / dissipation).sqrt();
        let eta = (nu.powi(3) / dissipation).powf(0.25);
        let l = std::f64::consts::PI / (2.0 * u_rms * u_rms) * inv_k;
        Diagnostics3d {
            time: self.time,
            energy,
            dissipation,
            injection,
            u_rms,
            taylor_microscale: lambda,
            re_lambda: u_rms * lambda / nu,
            eta,
            tau_eta: (nu / dissipation).sqrt(),
            integral_scale: l,
            large_eddy_time: l / u_rms,
            kmax_eta: dealias_kmax(self.cfg.n) * eta,
            max_divergence: div,
            relative_divergence: if ku > 0.0 { div / ku } else { 0.0 },
        }
    }

    /// Exact spectral evaluation of the velocity and its gradient
    /// `A_ij = ∂_j u_i` at any point `x`: the truth against which a record's
    /// interpolation is measured. Sums over the kept modes (`|k_i| < N/3`
    /// for every component), in a fixed order.
    pub fn evaluate(&self, x: [f64; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
        let kmax = (self.cfg.n as f64 / 3.0).ceil() as i64;
        let phases = |c: usize| -> Vec<C64> { (-kmax..=kmax).map(|k| C64::from_polar(1.0, k as f64 * x[c])).collect() };
        let (ex, ey, ez) = (phases(0), phases(1), phases(2));
        let mut u = [0.0; 3];
        let mut a = [[0.0; 3]; 3];
        for (ix, kx) in (-kmax..=kmax).enumerate() {
            for (iy, ky) in (-kmax..=kmax).enumerate() {
                let exy = ex[ix] * ey[iy];
                for (iz, kz) in (-kmax..=kmax).enumerate() {
                    let i = self.waves.index(kx, ky, kz);
                    let e = exy * ez[iz];
                    let k = [kx as f64, ky as f64, kz as f64];
                    for c in 0..3 {
                        let v = self.u[c][i] * e;
                        u[c] += v.re;
                        // ∂_j of û e^{ik·x} is i k_j û e^{ik·x}: real part −k_j Im.
                        for j in 0..3 {
                            a[c][j] -= k[j] * v.im;
                        }
                    }
                }
            }
        }
        (u, a)
    }

    /// The velocity and its nine gradient components on the grid, by six
    /// packed inverse FFTs.
    pub fn fields(&mut self) -> GridFields {
        let mut out = GridFields::new(self.cfg.n);
        self.fields_into(&mut out);
        out
    }

    /// [`Self::fields`] into preallocated fields (no allocation).
    pub fn fields_into(&mut self, out: &mut GridFields) {
        let n = self.cfg.n;
        let len = n * n * n;
        let mut targets: Vec<&mut Vec<f64>> = out.velocity.iter_mut().chain(out.gradient.iter_mut()).collect();
        assert!(targets.iter().all(|t| t.len() == len), "grid fields of the wrong size");
        let Self { u, work, fft, waves: w, .. } = self;
        let [w0, w1, _] = work;
        // Field f's spectrum at mode i: û_f for f < 3, else i k_j û_c with f − 3 = 3c + j.
        let spec = |f: usize, row: usize, iz: usize| -> C64 {
            let i = row * n + iz;
            if f < 3 {
                u[f][i]
            } else {
                let (c, j) = ((f - 3) / 3, (f - 3) % 3);
                I * w.vec(row, iz)[j] * u[c][i]
            }
        };
        for pair in 0..6 {
            let (fa, fb) = (2 * pair, 2 * pair + 1);
            w0.par_chunks_mut(n).enumerate().for_each(|(row, a)| {
                for iz in 0..n {
                    a[iz] = spec(fa, row, iz) + I * spec(fb, row, iz);
                }
            });
            fft.inverse(w0, w1);
            let (ta, tb) = targets.split_at_mut(fb);
            ta[fa].par_iter_mut().zip(tb[0].par_iter_mut()).zip(w0.par_iter()).for_each(|((a, b), z)| {
                *a = z.re;
                *b = z.im;
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use std::f64::consts::TAU;

    #[test]
    fn point_evaluation_matches_the_grid_fields() {
        let mut d = Dns3d::new(Dns3dConfig { n: 16, ..Dns3dConfig::for_resolution(16, 0.1, 1.0) });
        d.advance_to(0.3);
        let f = d.fields();
        let h = TAU / 16.0;
        for (ix, iy, iz) in [(0, 0, 0), (3, 7, 11), (15, 2, 9)] {
            let (u, a) = d.evaluate([ix as f64 * h, iy as f64 * h, iz as f64 * h]);
            let p = point_index(16, ix, iy, iz);
            for c in 0..3 {
                assert!((u[c] - f.velocity[c][p]).abs() < 1e-12, "u[{c}] at {ix},{iy},{iz}");
                for j in 0..3 {
                    assert!((a[c][j] - f.gradient[3 * c + j][p]).abs() < 1e-11, "A[{c}][{j}] at {ix},{iy},{iz}");
                }
            }
        }
    }

    fn unforced(n: usize, nu: f64) -> Dns3dConfig {
        Dns3dConfig { n, viscosity: nu, energy_injection: 0.0, cfl: 0.5, ..Dns3dConfig::for_resolution(n, 0.1, 1.0) }
    }

    /// `(index, x, y, z)` of every grid point.
    fn grid_points(n: usize) -> impl Iterator<Item = (usize, f64, f64, f64)> {
        let h = TAU / n as f64;
        (0..n * n * n).map(move |i| (i, (i % n) as f64 * h, ((i / n) % n) as f64 * h, (i / (n * n)) as f64 * h))
    }

    /// ABC flow of wavenumber 1: a Beltrami field, `ω = u`.
    fn abc(a: f64, b: f64, c: f64) -> impl Fn(f64, f64, f64) -> [f64; 3] + Sync {
        move |x, y, z| [a * z.sin() + c * y.cos(), b * x.sin() + a * z.cos(), c * y.sin() + b * x.cos()]
    }

    fn taylor_green(x: f64, y: f64, z: f64) -> [f64; 3] {
        [x.sin() * y.cos() * z.cos(), -x.cos() * y.sin() * z.cos(), 0.0]
    }

    /// `max |a − b| / max |b|` over the three components.
    fn rel_diff(a: &[Vec<C64>; 3], b: &[Vec<C64>; 3]) -> f64 {
        let (mut d, mut m) = (0.0f64, 0.0f64);
        for c in 0..3 {
            for (x, y) in a[c].iter().zip(&b[c]) {
                d = d.max((x - y).norm());
                m = m.max(y.norm());
            }
        }
        d / m
    }

    #[test]
    fn abc_flow_is_a_steady_inviscid_solution() {
        // u × ω = u × u = 0 and the field is solenoidal, so with ν = 0 and no
        // forcing nothing may change beyond round-off.
        let mut dns = Dns3d::zero(unforced(16, 0.0));
        dns.set_velocity_fn(abc(1.0, 1.0, 1.0));
        let before = dns.velocity_spectrum().clone();
        assert!((dns.diagnostics().energy - 1.5).abs() < 1e-14, "E = ½(A² + B² + C²)");
        let steps = dns.advance_to(2.0);
        assert!(steps >= 10, "only {steps} steps");
        let d = rel_diff(dns.velocity_spectrum(), &before);
        assert!(d < 1e-10, "ABC flow drifted by {d:e}");
    }

    #[test]
    fn viscous_abc_flow_decays_as_exp_minus_nu_t() {
        // A k = 1 Beltrami field stays an exact solution with viscosity, its
        // amplitude decaying as exp(−ν k² t) with k² = 1.
        let nu = 0.1;
        let mut dns = Dns3d::zero(unforced(16, nu));
        dns.set_velocity_fn(abc(1.0, 1.0, 1.0));
        let before = dns.velocity_spectrum().clone();
        dns.advance_to(2.0);
        let decay = (-nu * 2.0f64).exp();
        let expect: [Vec<C64>; 3] = std::array::from_fn(|c| before[c].iter().map(|x| x * decay).collect());
        let d = rel_diff(dns.velocity_spectrum(), &expect);
        assert!(d < 1e-10, "decay off by {d:e}");
        let e = dns.diagnostics().energy;
        assert!((e / (1.5 * decay * decay) - 1.0).abs() < 1e-10, "energy {e}");
    }

    #[test]
    fn taylor_green_dissipation_and_early_decay() {
        // u = (sin x cos y cos z, −cos x sin y cos z, 0): <|u|²> = 1/8 + 1/8, so
        // E0 = 1/8; ω = (−cos x sin y sin z, −sin x cos y sin z, 2 sin x sin y cos z),
        // so <|ω|²> = 1/8 + 1/8 + 4/8 = 3/4 (= k² <|u|²> with k² = 3), and
        // dE/dt(0) = −ε = −(3/4) ν.
        let n = 16;
        let nu = 0.01;
        let mut dns = Dns3d::zero(Dns3dConfig { cfl: 0.25, ..unforced(n, nu) });
        dns.set_velocity_fn(taylor_green);
        let d0 = dns.diagnostics();
        assert!((d0.energy - 0.125).abs() < 1e-15, "E0 = {}", d0.energy);
        assert!((d0.dissipation - 0.75 * nu).abs() < 1e-15 * nu, "ε0 = {}", d0.dissipation);
        // dE/dt from one short step: the error is dt · ½ E''/E' = dt · 3ν (E'' = 4.5 ν²).
        let dt = 1e-4;
        dns.step(dt);
        let slope = (dns.diagnostics().energy - d0.energy) / dt;
        assert!((slope / -d0.dissipation - 1.0).abs() < 1e-5, "dE/dt = {slope}, −ε = {}", -d0.dissipation);

        // Inviscid enstrophy series. The nonlinear term first feeds modes with
        // k² = 8: u1 = ∂t u(0) = P[u × ω] =
        // (−⅛ sin 2x cos 2z, −⅛ sin 2y cos 2z, ⅛ sin 2z (cos 2x + cos 2y)),
        // <|u1|²> = 1/64; energy being conserved by the nonlinear term,
        // <|ω|²> = 3/4 + (8 − 3) t²/64 + b t⁴ + O(t⁶) (even in t: −u is a
        // translate of u). Richardson extrapolation from t = 0.1 and 0.2
        // removes b t⁴ and must give 5/64; the difference gives b.
        let mut inv = Dns3d::zero(Dns3dConfig { cfl: 0.25, ..unforced(n, 0.0) });
        inv.set_velocity_fn(taylor_green);
        let mut coef = Vec::new();
        for t in [0.1, 0.2] {
            inv.advance_to(t);
            // <|ω|²> = Σ k² |û|² (ν = 0, so not from the dissipation).
            let spec = inv.velocity_spectrum();
            let w = &inv.waves;
            let mut s = 0.0;
            for i in 0..n * n * n {
                let k2 = w.k2(i / n, i % n) as f64;
                s += k2 * (0..3).map(|c| spec[c][i].norm_sqr()).sum::<f64>();
            }
            coef.push((s - 0.75) / (t * t));
        }
        let extrapolated = (4.0 * coef[0] - coef[1]) / 3.0;
        assert!((extrapolated / (5.0 / 64.0) - 1.0).abs() < 1e-4, "t² coefficient {coef:?} → {extrapolated}");
        let b = (coef[1] - coef[0]) / (0.2f64.powi(2) - 0.1f64.powi(2));

        // Early viscous decay. Every mode of the TGV has k² = 3, so without
        // nonlinear transfer E = E0 exp(−2ν k² t) = E0 exp(−6νt) (the velocity
        // decays as exp(−3νt), the energy twice as fast). The transfer moves
        // energy E_v to the k² = 8 modes, which dissipate faster:
        // dE/dt = −6ν E − 10ν E_v, with E_v = ½ <|u1|²> g(t)² and
        // g = e^{−8νt} (e^{2νt} − 1) / 2ν (u1 driven by the decaying base, damped at
        // ν k² = 8ν); the inviscid t⁴ term adds −ν b t⁵/5. Up to t = 1 the
        // nonlinear correction is only 0.2 % of E (the flow "follows the
        // viscous exponential" to that precision). This two-mode model of the
        // correction leaves out the viscous damping of the t⁴ term, O(ν² t⁶):
        // its error grows as t³ (measured 0.02 %, 0.16 %, 1.4 % of the
        // correction at t = 0.25, 0.5, 1), hence the tolerance 2 % · t³ + 0.05 %.
        let g = |s: f64| (-8.0 * nu * s).exp() * ((2.0 * nu * s).exp() - 1.0) / (2.0 * nu);
        let model = |t: f64| {
            let m = 2000; // Simpson's rule for ∫0^t e^{6νs} E_v(s) ds
            let f = |s: f64| (6.0 * nu * s).exp() * g(s).powi(2) / 128.0;
            let h = t / m as f64;
            let sum: f64 = (0..=m)
                .map(|i| f(i as f64 * h) * if i == 0 || i == m { 1.0 } else { 2.0 + 2.0 * (i % 2) as f64 })
                .sum();
            (-6.0 * nu * t).exp() * (-10.0 * nu * sum * h / 3.0) - nu * b * t.powi(5) / 5.0
        };
        for t in [0.25, 0.5, 1.0] {
            dns.advance_to(t);
            let e = dns.diagnostics().energy;
            let pure = 0.125 * (-6.0 * nu * t).exp();
            assert!((e / pure - 1.0).abs() < 3e-3, "t = {t}: E = {e}, viscous exponential {pure}");
            let (got, want) = (e - pure, model(t));
            assert!(
                (got / want - 1.0).abs() < 0.02 * t.powi(3) + 5e-4,
                "t = {t}: nonlinear correction {got:e}, model {want:e}"
            );
        }
    }

    #[test]
    fn forced_random_field_stays_divergence_free() {
        let cfg = Dns3dConfig { n: 16, ..Dns3dConfig::for_resolution(16, 0.1, 1.0) };
        let mut dns = Dns3d::new(cfg);
        let d = dns.diagnostics();
        assert!(d.relative_divergence < 1e-14, "initial divergence {:e}", d.relative_divergence);
        assert!((d.energy / 0.5 - 1.0).abs() < 1e-12, "initial energy {}", d.energy);
        for k in 1..=4 {
            dns.advance_to(0.25 * k as f64);
            let d = dns.diagnostics();
            assert!(d.relative_divergence < 1e-12, "t = {}: divergence {:e}", d.time, d.relative_divergence);
        }
        assert!(dns.steps() >= 8);
    }

    #[test]
    fn truncated_euler_conserves_energy() {
        // ν = 0, no forcing: the dealiased scheme conserves energy exactly in
        // continuous time (u·(u×ω) = 0 at each grid point), so only RK4's error is left.
        let mut dns = Dns3d::new(Dns3dConfig { cfl: 0.2, ..unforced(16, 0.0) });
        let e0 = dns.diagnostics().energy;
        let before = dns.velocity_spectrum().clone();
        dns.advance_to(1.0);
        let e1 = dns.diagnostics().energy;
        // The flow must actually have changed, or the test proves nothing.
        let change = rel_diff(dns.velocity_spectrum(), &before);
        assert!(change > 0.1, "the flow barely evolved ({change})");
        assert!((e1 / e0 - 1.0).abs() < 1e-6, "energy {e0} → {e1}");
    }

    #[test]
    fn forcing_injects_exactly_the_target_power() {
        let cfg = Dns3dConfig { n: 16, ..Dns3dConfig::for_resolution(16, 0.1, 1.0) };
        let eps = cfg.energy_injection;
        let mut dns = Dns3d::new(cfg);
        // Band 0 < |k| ≤ 2.5: |k|² ∈ {1, 2, 3, 4, 5, 6}: 6 + 12 + 8 + 6 + 24 + 24 modes.
        assert_eq!(dns.forced_modes(), 80);
        for _ in 0..20 {
            let p = dns.injection_rate();
            assert!((p / eps - 1.0).abs() < 1e-13, "injection {p} vs {eps}");
            assert!((dns.diagnostics().injection / eps - 1.0).abs() < 1e-13);
            let dt = dns.max_dt();
            dns.step(dt);
        }
        let b = dns.budget();
        assert!((b.injected / (eps * b.duration) - 1.0).abs() < 1e-13);
    }

    #[test]
    fn energy_budget_closes_to_second_order() {
        // ΔE = ∫(P − ε) dt; the budget integrates the rates by the trapezoidal
        // rule over the steps, so its mismatch with ΔE is O(dt²): halving the
        // CFL number must cut it about four times.
        let mismatch = |cfl: f64| {
            let cfg = Dns3dConfig { n: 16, cfl, ..Dns3dConfig::for_resolution(16, 0.1, 1.0) };
            let mut dns = Dns3d::new(cfg);
            dns.advance_to(1.0);
            let b = dns.budget();
            let de = dns.energy() - b.energy_start;
            ((de - (b.injected - b.dissipated)) / b.dissipated, de)
        };
        let (coarse, de) = mismatch(0.8);
        let (fine, _) = mismatch(0.4);
        assert!(de.abs() > 0.1, "the energy barely changed ({de})");
        assert!(coarse.abs() < 2e-3, "budget mismatch {coarse:e}");
        let ratio = coarse / fine;
        assert!((3.0..5.5).contains(&ratio), "mismatch {coarse:e} → {fine:e} (ratio {ratio}) is not O(dt²)");
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut dns = Dns3d::new(Dns3dConfig { n: 16, ..Dns3dConfig::for_resolution(16, 0.1, 1.0) });
                dns.advance_to(0.3);
                let f = dns.fields();
                (dns.velocity_spectrum().clone(), f, dns.diagnostics(), dns.steps())
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(a.3 >= 3, "only {} steps", a.3);
        assert!(a.0 == b.0, "spectra differ between 1 and 2 threads");
        assert!(a.1 == b.1, "grid fields differ between 1 and 2 threads");
        assert_eq!(a.2, b.2);
    }

    #[test]
    fn grid_fields_match_the_analytic_gradients() {
        // Each case: the velocity and its gradient A_ij = ∂_j u_i, row by row.
        type Field = Box<dyn Fn(f64, f64, f64) -> ([f64; 3], [f64; 9]) + Sync>;
        let (a, b, c) = (1.0, 0.7, 0.4);
        let cases: Vec<Field> = vec![
            // ABC with distinct amplitudes, so a swapped axis shows.
            Box::new(move |x: f64, y: f64, z: f64| {
                let u = abc(a, b, c)(x, y, z);
                #[rustfmt::skip]
                let g = [
                    0.0, -c * y.sin(), a * z.cos(),
                    b * x.cos(), 0.0, -a * z.sin(),
                    -b * x.sin(), c * y.cos(), 0.0,
                ];
                (u, g)
            }),
            // u_x(y, z), u_y(x, z), u_z(x, y): solenoidal with unequal wavenumbers.
            Box::new(|x: f64, y: f64, z: f64| {
                let (p, q) = (y + 2.0 * z, 3.0 * x - z);
                let u = [p.sin(), q.cos(), (2.0 * x).sin() * y.cos()];
                #[rustfmt::skip]
                let g = [
                    0.0, p.cos(), 2.0 * p.cos(),
                    -3.0 * q.sin(), 0.0, q.sin(),
                    2.0 * (2.0 * x).cos() * y.cos(), -(2.0 * x).sin() * y.sin(), 0.0,
                ];
                (u, g)
            }),
        ];
        let n = 16;
        for exact in cases {
            let mut dns = Dns3d::zero(unforced(n, 0.0));
            dns.set_velocity_fn(|x, y, z| exact(x, y, z).0);
            let f = dns.fields();
            let mut grid_energy = 0.0;
            for (i, x, y, z) in grid_points(n) {
                let (u, g) = exact(x, y, z);
                for k in 0..3 {
                    let got = f.velocity[k][i];
                    assert!((got - u[k]).abs() < 1e-12, "u_{k} at ({x}, {y}, {z}): {got} vs {}", u[k]);
                    grid_energy += 0.5 * got * got / (n * n * n) as f64;
                }
                for k in 0..9 {
                    let got = f.gradient[k][i];
                    assert!((got - g[k]).abs() < 1e-12, "A[{k}] at ({x}, {y}, {z}): {got} vs {}", g[k]);
                }
            }
            // Parseval through the packed transforms.
            let e = dns.diagnostics().energy;
            assert!((grid_energy - e).abs() < 1e-12, "grid energy {grid_energy} vs spectral {e}");
        }
    }

    #[test]
    fn random_initial_condition_is_real_and_has_the_prescribed_spectrum() {
        let cfg = Dns3dConfig { n: 16, initial_k0: 2.0, ..Dns3dConfig::for_resolution(16, 0.1, 1.0) };
        let mut dns = Dns3d::new(cfg.clone());
        let spec = dns.energy_spectrum();
        let shape = |k: f64| k.powi(4) * (-2.0 * (k / 2.0).powi(2)).exp();
        for k in 2..spec.len() {
            let want = spec[1] * shape(k as f64) / shape(1.0);
            assert!((spec[k] / want - 1.0).abs() < 1e-12, "shell {k}: {} vs {want}", spec[k]);
        }
        // Hermitian: the grid field of the packed transforms carries the full energy.
        let f = dns.fields();
        let grid: f64 = f.velocity.iter().flatten().map(|u| 0.5 * u * u).sum::<f64>() / 16f64.powi(3);
        assert!((grid / cfg.initial_energy - 1.0).abs() < 1e-12, "grid energy {grid}");
        // Same seed, same field; another seed, another field.
        assert!(Dns3d::new(cfg.clone()).velocity_spectrum() == dns.velocity_spectrum());
        assert!(Dns3d::new(Dns3dConfig { seed: 1, ..cfg }).velocity_spectrum() != dns.velocity_spectrum());
    }

    #[test]
    fn shell_averaged_spectrum_corrects_the_lattice_count() {
        // A field with the same energy in every kept mode: the shell-averaged
        // spectrum must be exactly (4πk² + π/3) times that energy.
        let n = 16;
        let mut dns = Dns3d::zero(unforced(n, 0.0));
        for c in 0..3 {
            dns.u[c].iter_mut().for_each(|x| *x = C64::new(1.0, 0.0));
        }
        let w = dns.waves.clone();
        for (i, x) in dns.u.iter_mut().flat_map(|f| f.iter_mut()).enumerate() {
            let j = i % (n * n * n);
            *x *= w.keep[w.k2(j / n, j % n)];
        }
        let (sum, avg, count) = (dns.energy_spectrum(), dns.energy_spectrum_shell_averaged(), dns.shell_modes());
        assert_eq!(count.iter().sum::<usize>(), dns.u[0].iter().filter(|x| x.re != 0.0).count());
        for k in 1..sum.len() {
            assert!((sum[k] - 1.5 * count[k] as f64).abs() < 1e-12, "shell {k}: {}", sum[k]);
            let v = 4.0 * std::f64::consts::PI * (k * k) as f64 + std::f64::consts::PI / 3.0;
            assert!((avg[k] / (1.5 * v) - 1.0).abs() < 1e-14, "shell {k}: {}", avg[k]);
        }
        // Shell 3 of the lattice holds 98 modes for a volume of 114.1.
        assert_eq!(count[3], 98);
    }

    #[test]
    fn viscosity_helper_gives_the_requested_resolution() {
        for (n, eps, c) in [(64, 0.1, 1.0), (96, 1.0, 1.5), (32, 0.3, 2.0)] {
            let nu = viscosity_for_resolution(n, eps, c);
            let eta = (nu.powi(3) / eps).powf(0.25);
            assert!((dealias_kmax(n) * eta / c - 1.0).abs() < 1e-14);
        }
    }
}
