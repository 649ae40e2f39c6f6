//! TURB3D: forced homogeneous isotropic turbulence from rlflow's own 3D DNS
//! ([`rlflow_dns::dns3d`]), recorded once into a memory-mapped file and
//! interpolated in space and time (docs/turb3d.md).
//!
//! Why a record and not the solver beside the swimmers: one solver step at
//! 64³ costs about 0.1 s of CPU and an episode spans about 420 of them, so a
//! simulated flow would cost ~40 s of CPU per episode batch, where the record
//! costs the DNS once (minutes) and then a few microseconds per sample. The
//! record is also what makes test episodes reproducible and unseen: they
//! start in a later part of it than any training episode.
//!
//! What is stored: the velocity `(u_x, u_y, u_z)` at the solver's `N³` grid
//! points (exact grid values, f32), every `frame_dt`. The gradient
//! `A_ij = ∂_j u_i` is the derivative of the interpolant: a tensor-product
//! Lagrange polynomial of degree 5 on a 6 × 6 × 6 stencil in space, and a
//! cubic Lagrange polynomial through four frames in time. Errors: O(h⁶) on
//! `u` and O(h⁵) on `∇u` in space, O(Δt⁴) in time (tested on an analytic
//! field); on the real record, against the exact spectral values stored as
//! probes at frame times and half-way between frames, [`Turb3dFlow::stats`]
//! reports the rms relative errors. The interpolated gradient is not exactly
//! trace-free (the interpolant of a solenoidal field is not solenoidal), but
//! the trace is small (also reported).
//!
//! Times outside the record are clamped to its ends.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rand::Rng as _;
use sha2::{Digest, Sha256};

use super::turb::{stencil_axis, GenProgress, GenSchedule, STENCIL};
use super::{Flow, Gradient, PERIOD};
use crate::preset::{EnvFlow, Observable, PaperEnv, Preset, Split, StartTimes};
use rlflow_dns::dataset::{self, DatasetError, Format, Mapped, Writer};
use rlflow_dns::dns3d::{Diagnostics3d, Dns3d, Dns3dConfig};
use rlflow_num::rng;

/// The 3D record's container format (the TURB record's layout, its own magic).
pub const FORMAT: Format = Format { magic: b"RLFLOW3D", version: 1, name: "TURB3D record" };

/// Names of the stored fields, interleaved per point.
pub const FIELDS: [&str; 3] = ["u_x", "u_y", "u_z"];

/// Time between the frames of the default record.
pub const TURB3D_FRAME_DT: f64 = 0.05;

/// Frames the time interpolation reads (cubic: four).
const TIME_NODES: usize = 4;

/// How to make a TURB3D record. The default is docs/turb3d.md's flow.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Turb3dRecordConfig {
    pub dns: Dns3dConfig,
    /// Frames recorded. Default 801 (frames 0..=800: 40 time units).
    pub frames: usize,
    /// Time between frames. Default 0.05 (≈ τ_η / 5.6).
    pub frame_dt: f64,
    /// Simulated time discarded before frame 0. Default 20 (≈ 10 large-eddy times).
    pub spinup_time: f64,
    /// Every this many frames, probe the exact fields (at the frame and half a
    /// frame later). Default 40.
    pub probe_every: usize,
    /// Random points per probed instant. Default 10.
    pub probes_per_frame: usize,
}

impl Default for Turb3dRecordConfig {
    fn default() -> Self {
        Self {
            dns: Dns3dConfig::default(),
            frames: 801,
            frame_dt: TURB3D_FRAME_DT,
            spinup_time: 20.0,
            probe_every: 40,
            probes_per_frame: 10,
        }
    }
}

impl Turb3dRecordConfig {
    /// A short identity of the configuration (part of the file name).
    pub fn id(&self) -> String {
        let json = serde_json::to_vec(self).expect("config serialises");
        dataset::hex(&Sha256::digest(&json)[..6])
    }

    /// File name of this record inside a data directory.
    pub fn file_name(&self) -> String {
        format!("turb3d-v{}-{}.rlf3d", FORMAT.version, self.id())
    }

    /// A toy record for tests and smoke runs: the default's frames and
    /// times on a 16³ grid (its own viscosity for `k_max η = 1`) after a
    /// short spin-up, in seconds. Never for results.
    pub fn small() -> Self {
        let d = Self::default();
        Self { dns: Dns3dConfig::for_resolution(16, d.dns.energy_injection, 1.0), spinup_time: 2.0, ..d }
    }
}

/// Where the default record lives in `data_dir`.
pub fn record_path(data_dir: &Path) -> PathBuf {
    data_dir.join(Turb3dRecordConfig::default().file_name())
}

/// The exact velocity and gradient at one point and instant of the record.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Probe3d {
    /// Flow time (a frame's, or half-way between two frames).
    pub t: f64,
    pub x: [f64; 3],
    pub u: [f64; 3],
    /// `A_ij = ∂_j u_i`.
    pub grad: [[f64; 3]; 3],
}

/// Everything a reader needs to know about a record, stored as JSON.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Header3d {
    /// Always `"rlflow-turb3d"`.
    pub format: String,
    pub version: u32,
    pub fields: Vec<String>,
    pub layout: String,
    /// Points per direction (the solver's grid).
    pub grid: usize,
    pub frames: usize,
    pub frame_dt: f64,
    pub spinup_time: f64,
    /// The solver's parameters; `None` for a synthetic (test) record.
    pub dns: Option<Dns3dConfig>,
    pub data_sha256: String,
    /// The solver's statistics at every frame (empty for a synthetic record).
    pub frame_stats: Vec<Diagnostics3d>,
    /// Shell-averaged energy spectrum, averaged over every tenth frame.
    pub spectrum: Vec<f64>,
    pub probes: Vec<Probe3d>,
    pub generator: String,
    pub solver_steps: usize,
}

impl Header3d {
    fn frame_len(&self) -> usize {
        self.grid.pow(3) * FIELDS.len()
    }
}

/// What a generation did.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateReport3d {
    pub path: PathBuf,
    pub sha256: String,
    pub frames: usize,
    pub grid: usize,
    pub wall_s: f64,
}

fn velocity_frame(fields: &rlflow_dns::dns3d::GridFields, frame: &mut [f32]) {
    for (p, out) in frame.chunks_exact_mut(3).enumerate() {
        for c in 0..3 {
            out[c] = fields.velocity[c][p] as f32;
        }
    }
}

/// Simulate and write the record `cfg` to `path` (atomically). `progress`
/// hears how far it is about a hundred times, with a line for a log now and then.
pub fn generate(
    path: &Path,
    cfg: &Turb3dRecordConfig,
    progress: &mut dyn FnMut(&GenProgress),
) -> Result<GenerateReport3d, DatasetError> {
    let n = cfg.dns.n;
    let bad_time = |v: f64, min_excl: bool| v.is_nan() || v < 0.0 || (min_excl && v == 0.0);
    if cfg.frames < TIME_NODES || bad_time(cfg.frame_dt, true) || bad_time(cfg.spinup_time, false) {
        return Err(DatasetError::Generate(format!(
            "{} frames every {} after {} of spin-up: need ≥ {TIME_NODES} frames, frame_dt > 0 and spin-up ≥ 0",
            cfg.frames, cfg.frame_dt, cfg.spinup_time
        )));
    }
    let started = Instant::now();
    let mut dns = Dns3d::new(cfg.dns.clone());
    let mut steps = 0;
    let plan = GenSchedule::new(cfg.spinup_time, cfg.frame_dt, cfg.frames);
    let (n_spin, total) = (plan.n_spin, plan.total);
    let report_every = (total / 100).max(1);
    progress(&GenProgress { done: 0, total, line: None });
    for k in 1..=n_spin {
        steps += dns.advance_to(cfg.spinup_time * k as f64 / n_spin as f64);
        let line = (k % 50 == 0).then(|| {
            let d = dns.diagnostics();
            format!(
                "spin-up t = {:.1}/{}: u_rms = {:.3}, Re_λ = {:.1}, ε = {:.4} ({:.0} s)",
                d.time,
                cfg.spinup_time,
                d.u_rms,
                d.re_lambda,
                d.dissipation,
                started.elapsed().as_secs_f64()
            )
        });
        progress(&GenProgress { done: plan.after_slice(k), total, line: line.as_deref() });
    }
    let t0 = dns.time();
    let frame_len = n.pow(3) * FIELDS.len();
    let mut writer = Writer::create_format(path, frame_len, FORMAT)?;
    let mut frame = vec![0f32; frame_len];
    let mut fields = rlflow_dns::dns3d::GridFields::new(n);
    let mut frame_stats = Vec::with_capacity(cfg.frames);
    let mut spectrum: Vec<f64> = Vec::new();
    let mut spectrum_count = 0.0f64;
    let mut probes = Vec::new();
    let mut probe_rng = rng::stream(cfg.dns.seed, rng::purpose::FLOW + 3);
    let mut probe = |dns: &Dns3d, t: f64, probes: &mut Vec<Probe3d>| {
        for _ in 0..cfg.probes_per_frame {
            let x: [f64; 3] = std::array::from_fn(|_| probe_rng.random::<f64>() * PERIOD);
            let (u, grad) = dns.evaluate(x);
            probes.push(Probe3d { t, x, u, grad });
        }
    };
    for k in 0..cfg.frames {
        let t_rec = k as f64 * cfg.frame_dt;
        steps += dns.advance_to(t0 + t_rec);
        dns.fields_into(&mut fields);
        velocity_frame(&fields, &mut frame);
        writer.push_frame(&frame)?;
        let d = dns.diagnostics();
        frame_stats.push(Diagnostics3d { time: t_rec, ..d });
        if k % 10 == 0 {
            let e = dns.energy_spectrum_shell_averaged();
            spectrum.resize(e.len(), 0.0);
            spectrum.iter_mut().zip(e).for_each(|(s, e)| *s += e);
            spectrum_count += 1.0;
        }
        let probed = cfg.probe_every > 0 && k % cfg.probe_every == 0;
        if probed {
            probe(&dns, t_rec, &mut probes);
        }
        // Half a frame later too, where the time interpolation is least accurate.
        if probed && k + 1 < cfg.frames {
            steps += dns.advance_to(t0 + t_rec + 0.5 * cfg.frame_dt);
            probe(&dns, t_rec + 0.5 * cfg.frame_dt, &mut probes);
        }
        if k % 100 == 0 {
            let line = format!(
                "frame {k}/{}: u_rms = {:.3}, Re_λ = {:.1} ({:.0} s)",
                cfg.frames,
                d.u_rms,
                d.re_lambda,
                started.elapsed().as_secs_f64()
            );
            progress(&GenProgress { done: plan.after_frame(k), total, line: Some(&line) });
        } else if plan.after_frame(k).is_multiple_of(report_every) || k + 1 == cfg.frames {
            progress(&GenProgress { done: plan.after_frame(k), total, line: None });
        }
    }
    spectrum.iter_mut().for_each(|s| *s /= spectrum_count.max(1.0));
    let header = Header3d {
        format: "rlflow-turb3d".into(),
        version: FORMAT.version,
        fields: FIELDS.iter().map(|s| s.to_string()).collect(),
        layout: layout(n),
        grid: n,
        frames: cfg.frames,
        frame_dt: cfg.frame_dt,
        spinup_time: cfg.spinup_time,
        dns: Some(cfg.dns.clone()),
        data_sha256: String::new(),
        frame_stats,
        spectrum,
        probes,
        generator: format!("rlflow-flow {}", env!("CARGO_PKG_VERSION")),
        solver_steps: steps,
    };
    let sha256 = finish(writer, header)?;
    Ok(GenerateReport3d {
        path: path.to_path_buf(),
        sha256,
        frames: cfg.frames,
        grid: n,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn layout(n: usize) -> String {
    format!(
        "frame-major f32 little-endian; per frame {n}×{n}×{n} points, [z][y][x] with x fastest \
         (point 2π(i, j, k)/{n}), the three velocity components interleaved per point"
    )
}

fn finish(writer: Writer, mut header: Header3d) -> Result<String, DatasetError> {
    assert_eq!(header.frames, writer.frames(), "header frame count differs from the frames written");
    writer.finish_json(FIELDS.len() as u32, |sha| {
        header.data_sha256 = sha.to_string();
        serde_json::to_vec(&header).map_err(|e| DatasetError::Generate(e.to_string()))
    })
}

/// Write a record of the analytic field `u(x, t)` sampled on a `grid³` grid
/// every `frame_dt`, with no solver: for tests of the interpolation (its
/// order in space and time) and of the environment at a size a test affords.
pub fn write_analytic(
    path: &Path,
    grid: usize,
    frames: usize,
    frame_dt: f64,
    u: impl Fn([f64; 3], f64) -> [f64; 3],
) -> Result<String, DatasetError> {
    let frame_len = grid.pow(3) * 3;
    let mut writer = Writer::create_format(path, frame_len, FORMAT)?;
    let h = PERIOD / grid as f64;
    let mut frame = vec![0f32; frame_len];
    for k in 0..frames {
        let t = k as f64 * frame_dt;
        for iz in 0..grid {
            for iy in 0..grid {
                for ix in 0..grid {
                    let v = u([ix as f64 * h, iy as f64 * h, iz as f64 * h], t);
                    let p = ((iz * grid + iy) * grid + ix) * 3;
                    for c in 0..3 {
                        frame[p + c] = v[c] as f32;
                    }
                }
            }
        }
        writer.push_frame(&frame)?;
    }
    let header = Header3d {
        format: "rlflow-turb3d".into(),
        version: FORMAT.version,
        fields: FIELDS.iter().map(|s| s.to_string()).collect(),
        layout: layout(grid),
        grid,
        frames,
        frame_dt,
        spinup_time: 0.0,
        dns: None,
        data_sha256: String::new(),
        frame_stats: Vec::new(),
        spectrum: Vec::new(),
        probes: Vec::new(),
        generator: "analytic (test record)".into(),
        solver_steps: 0,
    };
    finish(writer, header)
}

/// The default record in `data_dir`: opened if it is there (and refused if
/// it is damaged), generated first if it is not.
pub fn ensure_record_with(
    data_dir: &Path,
    cfg: &Turb3dRecordConfig,
    progress: &mut dyn FnMut(&GenProgress),
) -> Result<Turb3dFlow, DatasetError> {
    let path = data_dir.join(cfg.file_name());
    if !path.exists() {
        let line = format!("generating the TURB3D record into {}", path.display());
        progress(&GenProgress { done: 0, total: 0, line: Some(&line) });
        generate(&path, cfg, progress)?;
    }
    Turb3dFlow::open(&path)
}

struct Inner {
    header: Header3d,
    mapped: Mapped,
}

/// The recorded 3D flow: cheap to clone (an `Arc` to the mmap).
#[derive(Clone)]
pub struct Turb3dFlow {
    inner: Arc<Inner>,
    grid: usize,
    inv_h: f64,
    frames: usize,
    inv_frame_dt: f64,
}

impl std::fmt::Debug for Turb3dFlow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Turb3dFlow")
            .field("path", &self.path())
            .field("grid", &self.grid)
            .field("frames", &self.frames)
            .field("sha256", &self.sha256())
            .finish()
    }
}

/// Statistics of a record: the flow's (time averages over its frames) and
/// the interpolation's error at its probes.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Turb3dStats {
    pub grid: usize,
    pub frames: usize,
    pub frame_dt: f64,
    pub duration: f64,
    pub u_rms: f64,
    pub dissipation: f64,
    pub re_lambda: f64,
    pub eta: f64,
    pub tau_eta: f64,
    pub integral_scale: f64,
    pub large_eddy_time: f64,
    pub kmax_eta: f64,
    /// rms relative error of the interpolated `u` and `∇u` at the probes
    /// at frame times, and at the probes half-way between frames.
    pub interp_rel_err_u: f64,
    pub interp_rel_err_grad: f64,
    pub interp_rel_err_u_mid: f64,
    pub interp_rel_err_grad_mid: f64,
    /// rms of the interpolated trace `A_ii` over rms `|A|` at the probes.
    pub rel_trace: f64,
    pub probes: usize,
}

impl Turb3dFlow {
    /// Open and check a record file.
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        let (raw, sha256) = dataset::open_checked_format(path, FORMAT)?;
        let bad = |why: String| DatasetError::Header { path: path.to_path_buf(), why };
        let header: Header3d = serde_json::from_slice(&raw.json).map_err(|e| bad(e.to_string()))?;
        if header.format != "rlflow-turb3d" || header.version != FORMAT.version {
            return Err(bad(format!("format {:?} version {}", header.format, header.version)));
        }
        if header.fields != FIELDS || raw.fields as usize != FIELDS.len() {
            return Err(bad(format!("fields {:?}, expected {:?}", header.fields, FIELDS)));
        }
        if header.frames < TIME_NODES || header.grid < STENCIL || header.frame_dt.is_nan() || header.frame_dt <= 0.0 {
            return Err(bad(format!(
                "{} frames of {}³ points every {} (need ≥ {TIME_NODES} frames of ≥ {STENCIL}³)",
                header.frames, header.grid, header.frame_dt
            )));
        }
        if (header.frames * header.frame_len() * 4) as u64 != raw.data_len {
            return Err(bad(format!("{} data bytes for {} frames of {}³", raw.data_len, header.frames, header.grid)));
        }
        if header.data_sha256 != raw.data_sha256() {
            return Err(bad("its data sha256 differs from the prefix's".into()));
        }
        let mapped = Mapped::map(path, sha256, raw.data_offset, raw.data_len)?;
        let (grid, frames, frame_dt) = (header.grid, header.frames, header.frame_dt);
        Ok(Turb3dFlow {
            inner: Arc::new(Inner { header, mapped }),
            grid,
            inv_h: grid as f64 / PERIOD,
            frames,
            inv_frame_dt: 1.0 / frame_dt,
        })
    }

    #[inline]
    fn data(&self) -> &[f32] {
        self.inner.mapped.data()
    }

    pub fn path(&self) -> &Path {
        self.inner.mapped.path()
    }

    /// sha256 of the whole file.
    pub fn sha256(&self) -> &str {
        self.inner.mapped.sha256()
    }

    pub fn header(&self) -> &Header3d {
        &self.inner.header
    }

    pub fn grid(&self) -> usize {
        self.grid
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Duration of the record, `(frames − 1) Δt`.
    pub fn duration(&self) -> f64 {
        (self.frames - 1) as f64 / self.inv_frame_dt
    }

    /// The record's statistics and the interpolation's error at its probes.
    pub fn stats(&self) -> Turb3dStats {
        let h = self.header();
        let n = h.frame_stats.len().max(1) as f64;
        let mean = |f: &dyn Fn(&Diagnostics3d) -> f64| h.frame_stats.iter().map(f).sum::<f64>() / n;
        let (energy, eps) = (mean(&|d| d.energy), mean(&|d| d.dissipation));
        let nu = h.dns.as_ref().map_or(0.0, |c| c.viscosity);
        let u_rms = (2.0 * energy / 3.0).sqrt();
        let lambda = (15.0 * nu * u_rms * u_rms / eps).sqrt();
        let eta = (nu.powi(3) / eps).powf(0.25);
        let integral_scale = mean(&|d| d.integral_scale);
        let kmax = h.dns.as_ref().map_or(0.0, |c| rlflow_dns::dns3d::dealias_kmax(c.n));
        let mid = |p: &Probe3d| ((p.t * self.inv_frame_dt).fract() - 0.5).abs() < 1e-6;
        let (eu, eg, tr) = self.probe_errors(|p| !mid(p));
        let (eu_mid, eg_mid, _) = self.probe_errors(mid);
        Turb3dStats {
            grid: h.grid,
            frames: h.frames,
            frame_dt: h.frame_dt,
            duration: self.duration(),
            u_rms,
            dissipation: eps,
            re_lambda: u_rms * lambda / nu,
            eta,
            tau_eta: (nu / eps).sqrt(),
            integral_scale,
            large_eddy_time: integral_scale / u_rms,
            kmax_eta: kmax * eta,
            interp_rel_err_u: eu,
            interp_rel_err_grad: eg,
            interp_rel_err_u_mid: eu_mid,
            interp_rel_err_grad_mid: eg_mid,
            rel_trace: tr,
            probes: h.probes.len(),
        }
    }

    /// rms relative errors of `u` and `∇u` over the probes `keep` selects
    /// (`‖error‖ / ‖exact‖`, each summed over the probes), and the rms trace
    /// of the interpolated gradient relative to its rms norm.
    fn probe_errors(&self, keep: impl Fn(&Probe3d) -> bool) -> (f64, f64, f64) {
        let (mut du, mut nu, mut dg, mut ng, mut tr) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for p in self.header().probes.iter().filter(|p| keep(p)) {
            let (u, a) = self.velocity_gradient(&p.x, p.t);
            for i in 0..3 {
                du += (u[i] - p.u[i]).powi(2);
                nu += p.u[i].powi(2);
                for j in 0..3 {
                    dg += (a[i][j] - p.grad[i][j]).powi(2);
                    ng += p.grad[i][j].powi(2);
                }
            }
            tr += (a[0][0] + a[1][1] + a[2][2]).powi(2);
        }
        if nu == 0.0 {
            return (0.0, 0.0, 0.0);
        }
        ((du / nu).sqrt(), (dg / ng).sqrt(), (tr / ng).sqrt())
    }

    /// First frame of the four the time interpolation reads at `t`, and their
    /// cubic Lagrange weights (exactly 1 and 0s at a frame's time).
    #[inline]
    fn time_weights(&self, t: f64) -> (usize, [f64; TIME_NODES]) {
        let last = (self.frames - 1) as f64;
        let f = (t * self.inv_frame_dt).clamp(0.0, last);
        let first = (f.floor() as usize).saturating_sub(1).min(self.frames - TIME_NODES);
        let s = f - first as f64;
        let w = std::array::from_fn(|m| {
            let mut w = 1.0;
            for j in 0..TIME_NODES {
                if j != m {
                    w *= (s - j as f64) / (m as f64 - j as f64);
                }
            }
            w
        });
        (first, w)
    }

    /// Stencil nodes and Lagrange weights (value and, for `D = 2`, first
    /// derivative in grid units) along one direction.
    #[inline]
    fn axis<const D: usize>(&self, x: f64) -> ([usize; STENCIL], [[f64; STENCIL]; D]) {
        stencil_axis::<D>(x, self.inv_h, self.grid)
    }

    /// The interpolant and, with `D = 2`, its first derivatives:
    /// `out[0]` the velocity, `out[1 + j]` its derivative along `j`.
    #[inline]
    fn interpolate<const D: usize>(&self, x: &[f64; 3], t: f64) -> [[f64; 3]; 4] {
        let data = self.data();
        let n = self.grid;
        let frame_len = n * n * n * 3;
        let (f0, wt) = self.time_weights(t);
        let (ix, wx) = self.axis::<D>(x[0]);
        let (iy, wy) = self.axis::<D>(x[1]);
        let (iz, wz) = self.axis::<D>(x[2]);
        let mut out = [[0.0; 3]; 4];
        for a in 0..STENCIL {
            // Sums over the plane z = iz[a]: value, ∂x, ∂y.
            let (mut q0, mut qx, mut qy) = ([0.0; 3], [0.0; 3], [0.0; 3]);
            for b in 0..STENCIL {
                let row = (iz[a] * n + iy[b]) * n;
                let (mut r0, mut r1) = ([0.0; 3], [0.0; 3]);
                for m in 0..STENCIL {
                    let p = (row + ix[m]) * 3;
                    let mut v = [0.0; 3];
                    for (f, w) in wt.iter().enumerate() {
                        let q = (f0 + f) * frame_len + p;
                        for c in 0..3 {
                            v[c] += w * data[q + c] as f64;
                        }
                    }
                    for c in 0..3 {
                        r0[c] += wx[0][m] * v[c];
                        if D > 1 {
                            r1[c] += wx[1][m] * v[c];
                        }
                    }
                }
                for c in 0..3 {
                    q0[c] += wy[0][b] * r0[c];
                    if D > 1 {
                        qx[c] += wy[0][b] * r1[c];
                        qy[c] += wy[1][b] * r0[c];
                    }
                }
            }
            for c in 0..3 {
                out[0][c] += wz[0][a] * q0[c];
                if D > 1 {
                    out[1][c] += wz[0][a] * qx[c];
                    out[2][c] += wz[0][a] * qy[c];
                    out[3][c] += wz[1][a] * q0[c];
                }
            }
        }
        out
    }
}

impl EnvFlow<3> for Turb3dFlow {
    const ABOUT: &'static str = "3D forced isotropic turbulence recorded from rlflow's own DNS (64³, Re_λ ≈ 47), \
         interpolated in space and time; not in the paper";
    /// `v = 0.3 ≈ u_rms/2` (u_rms = 0.58); decisions every 0.1 ≈ τ_η/2.8;
    /// 50 decisions, so an episode lasts T = 5 ≈ 18 τ_η ≈ 2.4 large-eddy times.
    const PRESET: Preset =
        Preset { speed: 0.3, dt: 0.025, decision_interval: 0.1, decisions: 50, observable: Observable::Gradient };
    /// `rlflow-cli sweep-tau TURB3D --split test --episodes 4000`: the best
    /// of τ = 0.1 … 3 is 0.7 (refined 0.67, ≈ 2.4 τ_η), docs/turb3d.md.
    const TAU_STAR: f64 = 0.7;
    const LEARNERS: PaperEnv = PaperEnv::Abc;

    /// Training episodes start in [0, 25] (they end by t = 30), test
    /// episodes in [30, 35]: test episodes see flow no training episode saw.
    fn starts(split: Split) -> StartTimes {
        let (first, last) = match split {
            Split::Train => (0.0, 25.0),
            Split::Test => (30.0, 35.0),
        };
        StartTimes { first, last, step: TURB3D_FRAME_DT }
    }

    fn analytic() -> Option<Self> {
        None
    }
}

impl Flow<3> for Turb3dFlow {
    fn same_field(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner) || self.sha256() == other.sha256()
    }

    #[inline]
    fn velocity(&self, x: &[f64; 3], t: f64) -> [f64; 3] {
        self.interpolate::<1>(x, t)[0]
    }

    fn velocity_gradient(&self, x: &[f64; 3], t: f64) -> ([f64; 3], Gradient<3>) {
        let r = self.interpolate::<2>(x, t);
        let h = self.inv_h;
        // A_ij = ∂_j u_i: r[1 + j][i] in grid units.
        let a = std::array::from_fn(|i| std::array::from_fn(|j| r[1 + j][i] * h));
        (r[0], a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_dns::dataset::testing::temp_dir;
    use std::fs;

    /// A solenoidal, unsteady analytic field with several wavenumbers: an ABC
    /// flow of modes 1 and 2 whose amplitudes oscillate in time.
    fn field(x: [f64; 3], t: f64) -> [f64; 3] {
        let (a, b, c) = (1.0 + 0.3 * (2.0 * t).sin(), 0.7 * (1.3 * t).cos(), 0.4);
        let k = 2.0;
        [
            a * x[2].sin() + c * x[1].cos() + 0.2 * (k * x[2]).cos(),
            b * x[0].sin() + a * x[2].cos() + 0.2 * (k * x[0]).sin(),
            c * x[1].sin() + b * x[0].cos() + 0.2 * (k * x[1]).cos(),
        ]
    }

    fn field_gradient(x: [f64; 3], t: f64) -> Gradient<3> {
        let (a, b, c) = (1.0 + 0.3 * (2.0 * t).sin(), 0.7 * (1.3 * t).cos(), 0.4);
        let k = 2.0;
        [
            [0.0, -c * x[1].sin(), a * x[2].cos() - 0.2 * k * (k * x[2]).sin()],
            [b * x[0].cos() + 0.2 * k * (k * x[0]).cos(), 0.0, -a * x[2].sin()],
            [-b * x[0].sin(), c * x[1].cos() - 0.2 * k * (k * x[1]).sin(), 0.0],
        ]
    }

    fn record(grid: usize, frames: usize, frame_dt: f64) -> Turb3dFlow {
        let dir = temp_dir("turb3d");
        let path = dir.join("analytic.rlf3d");
        write_analytic(&path, grid, frames, frame_dt, field).unwrap();
        Turb3dFlow::open(&path).unwrap()
    }

    /// Max errors of u and ∇u (relative to the field's scale, 1) over points
    /// spread in the cell, at times between frames.
    fn errors(flow: &Turb3dFlow) -> (f64, f64) {
        let (mut eu, mut eg) = (0.0f64, 0.0f64);
        for (k, x) in crate::flow::testing::sample_points::<3>(200).into_iter().enumerate() {
            let t = 0.3 + 0.37 * (k as f64 * 0.618).fract();
            let (u, a) = flow.velocity_gradient(&x, t);
            let (ue, ae) = (field(x, t), field_gradient(x, t));
            for i in 0..3 {
                eu = eu.max((u[i] - ue[i]).abs());
                for j in 0..3 {
                    eg = eg.max((a[i][j] - ae[i][j]).abs());
                }
            }
        }
        (eu, eg)
    }

    #[test]
    fn grid_values_at_frame_times_are_exact() {
        let flow = record(8, 6, 0.1);
        let h = PERIOD / 8.0;
        for (ix, iy, iz, k) in [(0, 0, 0, 0), (3, 5, 7, 2), (7, 1, 4, 5)] {
            let x = [ix as f64 * h, iy as f64 * h, iz as f64 * h];
            let t = k as f64 * 0.1;
            let u = flow.velocity(&x, t);
            let e = field(x, t);
            for c in 0..3 {
                assert_eq!(u[c], e[c] as f32 as f64, "u[{c}] at grid point {ix},{iy},{iz}, frame {k}");
            }
        }
    }

    #[test]
    fn gradient_is_the_derivative_of_the_interpolated_velocity() {
        let flow = record(12, 6, 0.1);
        for x in crate::flow::testing::sample_points::<3>(50) {
            let (u, a) = flow.velocity_gradient(&x, 0.23);
            assert_eq!(u, flow.velocity(&x, 0.23));
            let fd = crate::flow::testing::fd_gradient(&flow, &x, 0.23, 1e-6);
            for i in 0..3 {
                for j in 0..3 {
                    assert!(
                        (a[i][j] - fd[i][j]).abs() < 1e-6,
                        "A[{i}][{j}] {} vs finite differences {}",
                        a[i][j],
                        fd[i][j]
                    );
                }
            }
        }
    }

    #[test]
    fn interpolation_converges_at_its_stated_orders() {
        // Space: with a fine time step, halving h divides the gradient error
        // by about 2⁵ (degree-5 interpolant, first derivative) and the
        // velocity error by about 2⁶.
        let (eu16, eg16) = errors(&record(16, 40, 0.02));
        let (eu32, eg32) = errors(&record(32, 40, 0.02));
        assert!(eg16 < 5e-3 && eu16 < 5e-4, "errors at 16³: u {eu16:e}, ∇u {eg16:e}");
        assert!(eg16 / eg32 > 20.0, "∇u error 16³ → 32³: {eg16:e} → {eg32:e} (order 5 expected)");
        assert!(eu16 / eu32 > 35.0, "u error 16³ → 32³: {eu16:e} → {eu32:e} (order 6 expected)");
        // Time: at 48³ (space error ≈ 1e-5), halving Δt divides the error by
        // about 2⁴ (cubic through four frames).
        let (_, eg_coarse) = errors(&record(48, 5, 0.4));
        let (_, eg_fine) = errors(&record(48, 9, 0.2));
        assert!(eg_coarse / eg_fine > 10.0, "∇u error Δt 0.4 → 0.2: {eg_coarse:e} → {eg_fine:e} (order 4 expected)");
    }

    #[test]
    fn a_damaged_record_is_refused() {
        let flow = record(8, 4, 0.1);
        let path = flow.path().to_path_buf();
        drop(flow);
        let mut bytes = fs::read(&path).unwrap();
        bytes[5000] ^= 1;
        fs::write(&path, &bytes).unwrap();
        let e = Turb3dFlow::open(&path).unwrap_err();
        assert!(matches!(e, DatasetError::Checksum { what: "data", .. }), "{e}");
        // A TURB (2D) reader refuses it by its magic, and says what it expected.
        let e = dataset::check_cheap(&path).unwrap_err().to_string();
        assert!(e.contains("is not an rlflow TURB dataset"), "{e}");
    }

    #[test]
    fn a_small_generated_record_matches_its_probes() {
        let dir = temp_dir("turb3d-gen");
        let cfg = Turb3dRecordConfig {
            dns: Dns3dConfig::for_resolution(16, 0.1, 1.0),
            frames: 9,
            frame_dt: 0.05,
            spinup_time: 1.0,
            probe_every: 4,
            probes_per_frame: 5,
        };
        let mut lines = 0;
        let flow = ensure_record_with(&dir, &cfg, &mut |p| lines += p.line.is_some() as usize).unwrap();
        assert!(lines >= 1);
        let s = flow.stats();
        assert_eq!((s.grid, s.frames, s.probes), (16, 9, 25));
        // At 16³ every mode up to |k| = 5 is kept and the stencil sees about
        // three points per shortest wavelength: errors of a few per cent.
        assert!(s.interp_rel_err_u < 0.03 && s.interp_rel_err_grad < 0.1, "{s:?}");
        assert!(s.interp_rel_err_grad_mid < 0.1 && s.rel_trace < 0.1, "{s:?}");
        assert!(s.re_lambda > 1.0 && s.u_rms > 0.1, "{s:?}");
        // The same configuration makes the same file.
        let again = temp_dir("turb3d-gen");
        let other = ensure_record_with(&again, &cfg, &mut |_| {}).unwrap();
        assert_eq!(flow.sha256(), other.sha256());
    }
}
