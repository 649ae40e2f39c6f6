//! `flow list`: the environments and their flows; `flow generate|stats|verify
//! turb|turb3d`: the recorded flows (the TURB dataset, the TURB3D record),
//! made, described and checked.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rlflow_core::dataset;
use rlflow_core::flow::turb::{self, TurbDatasetConfig, TurbFlow};
use rlflow_core::flow::turb2d;
use rlflow_core::flow::turb3d::{self, Turb3dFlow, Turb3dRecordConfig};
use serde_json::json;

#[derive(Debug, clap::Args)]
pub struct FlowArgs {
    #[command(subcommand)]
    pub command: FlowCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum FlowCommand {
    /// The environments: name, dimension, preset, τ* of surfing, and where
    /// their learners' hyperparameters come from.
    List(ListArgs),
    /// Simulate the flow and write its dataset (reused if already there).
    Generate(GenerateArgs),
    /// Statistics of the dataset: u_rms, ω_rms, τ_ω, interpolation error.
    Stats(FlowOpts),
    /// Check the whole dataset's sha256 (slow: reads every byte).
    Verify(FlowOpts),
}

#[derive(Debug, clap::Args)]
pub struct ListArgs {
    /// Print one JSON document instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct FlowOpts {
    /// The recorded flow: turb (2D, the paper's), turb2d (2D at 4× the
    /// Reynolds number) or turb3d.
    #[arg(value_parser = flow_name)]
    pub flow: String,
    /// Data directory (default: RLFLOW_DATA_DIR, else the per-user data
    /// directory, e.g. ~/.local/share/rlflow).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Print one JSON document instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct GenerateArgs {
    #[command(flatten)]
    pub opts: FlowOpts,
    /// Regenerate even if a dataset is already there (replacing a damaged one).
    #[arg(long)]
    pub force: bool,
    /// full (the paper's flow: 256² solver, minutes; TURB3D: 64³, about 15
    /// minutes on 2 cores) or small (a 32² or 16³ toy record in seconds,
    /// under the same name: for tests and `reproduce --smoke`, never for
    /// results).
    #[arg(long, value_enum, default_value = "full")]
    pub size: RecordSize,
}

/// Which TURB record to make.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RecordSize {
    Full,
    Small,
}

impl RecordSize {
    /// The 2D record of `flow` (turb or turb2d) at this size.
    pub fn config(self, flow: &str) -> TurbDatasetConfig {
        let mut cfg = if flow == "turb2d" { turb2d::record_config() } else { TurbDatasetConfig::default() };
        if self == RecordSize::Small {
            // The same frames, times and layout on a 32² grid; hyperviscosity
            // raised to keep the coarse grid stable, a short spin-up.
            cfg.dns.n = 32;
            cfg.dns.hyperviscosity = 1e-7;
            cfg.spinup_time = 1.0;
        }
        cfg
    }

    pub fn config3d(self) -> Turb3dRecordConfig {
        match self {
            RecordSize::Full => Turb3dRecordConfig::default(),
            RecordSize::Small => Turb3dRecordConfig::small(),
        }
    }
}

fn flow_name(s: &str) -> Result<String, String> {
    match s.to_ascii_lowercase().as_str() {
        "turb" => Ok("turb".into()),
        "turb2d" => Ok("turb2d".into()),
        "turb3d" => Ok("turb3d".into()),
        _ => Err(format!("unknown flow {s:?} (expected turb, turb2d or turb3d: the other flows are analytic)")),
    }
}

/// The data directory: the flag's, else `RLFLOW_DATA_DIR`, else the per-user default.
pub fn data_dir(flag: Option<&Path>) -> PathBuf {
    rlflow_core::paths::data_dir(flag)
}

fn list(a: ListArgs) -> Result<()> {
    use rlflow_core::env::{EnvConfig, EnvName};
    let rows: Vec<serde_json::Value> = EnvName::ALL
        .into_iter()
        .map(|e| {
            let c = EnvConfig::preset(e);
            json!({
                "env": e, "dim": e.dim(), "paper": e.is_paper(), "about": e.about(),
                "v": c.speed, "dt": c.dt, "decision_interval": c.decision_interval, "decisions": c.decisions,
                "observable": c.observable, "start_times": c.start.count(), "tau_star": e.tau_star(),
                "learners_from": e.learners().env(),
            })
        })
        .collect();
    if a.json {
        println!("{}", json!({ "envs": rows }));
        return Ok(());
    }
    for (e, r) in EnvName::ALL.into_iter().zip(&rows) {
        let c = EnvConfig::preset(e);
        let from = if e.is_paper() { String::new() } else { format!(", learners as {}", e.learners().env()) };
        println!("{:<5} {}D  {}", e.as_str(), e.dim(), e.about());
        println!(
            "      v = {}, {} decisions of {} (dt {}), observable {}, τ* = {}{from}",
            c.speed, c.decisions, c.decision_interval, c.dt, c.observable, r["tau_star"]
        );
    }
    Ok(())
}

pub fn run(a: FlowArgs) -> Result<()> {
    match a.command {
        FlowCommand::List(a) => list(a),
        FlowCommand::Generate(g) => generate(g),
        FlowCommand::Stats(o) => stats(o),
        FlowCommand::Verify(o) => verify(o),
    }
}

fn generate(a: GenerateArgs) -> Result<()> {
    if a.opts.flow == "turb3d" {
        return generate3d(a);
    }
    let dir = data_dir(a.opts.data_dir.as_deref());
    let cfg = a.size.config(&a.opts.flow);
    // The small record takes the full one's name (for tests and the smoke run).
    let path = record_path_2d(&dir, &a.opts.flow);
    let what = a.opts.flow.to_uppercase();
    let started = Instant::now();
    let (sha256, generated) = if path.exists() && !a.force {
        // Already there: check it (refusing a damaged one) rather than redo ten minutes of work.
        let flow = TurbFlow::open(&path)?;
        (flow.sha256().to_string(), false)
    } else {
        eprintln!(
            "generating the {what} dataset ({} frames, {}² solver grid) into {}",
            cfg.frames,
            cfg.dns.n,
            path.display()
        );
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let label = format!("generating the {what} record");
        let mut progress = crate::progress::Progress::new(&label, crate::progress::RECORD_UNIT, 0);
        let report = turb::generate(&path, &cfg, &mut progress.turb())?;
        progress.finish();
        (report.sha256, true)
    };
    let flow = TurbFlow::open(&path)?;
    let shape = Generated { frames: flow.frames(), grid: flow.grid(), solver_grid: flow.header().dns.n, dims: "²" };
    report_generated(&a.opts, &format!("{what} dataset"), &path, &shape, &sha256, generated, started)
}

/// What a generation made, for its report.
struct Generated {
    frames: usize,
    grid: usize,
    solver_grid: usize,
    /// "²" or "³".
    dims: &'static str,
}

/// The one report of `flow generate`: a JSON document, or a line.
fn report_generated(
    o: &FlowOpts,
    what: &str,
    path: &Path,
    g: &Generated,
    sha256: &str,
    generated: bool,
    started: Instant,
) -> Result<()> {
    let wall_s = started.elapsed().as_secs_f64();
    let size = std::fs::metadata(path).with_context(|| format!("cannot stat {}", path.display()))?.len();
    if o.json {
        let doc = json!({
            "path": path.display().to_string(), "frames": g.frames, "grid": g.grid,
            "solver_grid": g.solver_grid, "sha256": sha256, "bytes": size,
            "generated": generated, "wall_s": wall_s,
        });
        println!("{doc}");
    } else {
        let how = if generated { "generated" } else { "already present" };
        println!(
            "{what} {how}: {} ({} frames, {}{} stored, {:.2} GB, sha256 {sha256}, {:.1} s)",
            path.display(),
            g.frames,
            g.grid,
            g.dims,
            size as f64 / 1e9,
            wall_s
        );
    }
    Ok(())
}

fn generate3d(a: GenerateArgs) -> Result<()> {
    let dir = data_dir(a.opts.data_dir.as_deref());
    let path = turb3d::record_path(&dir);
    let started = Instant::now();
    let (sha256, generated) = if path.exists() && !a.force {
        (Turb3dFlow::open(&path)?.sha256().to_string(), false)
    } else {
        let cfg = a.size.config3d();
        eprintln!(
            "generating the TURB3D record ({} frames, {}³ solver grid) into {}",
            cfg.frames,
            cfg.dns.n,
            path.display()
        );
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut progress =
            crate::progress::Progress::new("generating the TURB3D record", crate::progress::RECORD_UNIT, 0);
        let report = turb3d::generate(&path, &cfg, &mut progress.turb())?;
        progress.finish();
        (report.sha256, true)
    };
    let flow = Turb3dFlow::open(&path)?;
    let shape = Generated { frames: flow.frames(), grid: flow.grid(), solver_grid: flow.grid(), dims: "³" };
    report_generated(&a.opts, "TURB3D record", &path, &shape, &sha256, generated, started)
}

fn stats3d(o: &FlowOpts) -> Result<()> {
    let dir = data_dir(o.data_dir.as_deref());
    let path = turb3d::record_path(&dir);
    if !path.exists() {
        bail!("no TURB3D record at {} (run `rlflow-cli flow generate turb3d`)", path.display());
    }
    let flow = Turb3dFlow::open(&path)?;
    let s = flow.stats();
    if o.json {
        let mut doc = serde_json::to_value(&s)?;
        doc["path"] = json!(flow.path().display().to_string());
        doc["sha256"] = json!(flow.sha256());
        println!("{doc}");
    } else {
        println!("TURB3D record {}", flow.path().display());
        println!("  {}³ grid, {} frames every {} (t = 0 … {})", s.grid, s.frames, s.frame_dt, s.duration);
        println!("  u_rms = {:.4}, ε = {:.4}, Re_λ = {:.1}", s.u_rms, s.dissipation, s.re_lambda);
        println!(
            "  η = {:.4}, τ_η = {:.4}, L = {:.3}, T_L = {:.3}, k_max η = {:.2}",
            s.eta, s.tau_eta, s.integral_scale, s.large_eddy_time, s.kmax_eta
        );
        println!(
            "  interpolation rms relative error at {} exact probes: u {:.2e}, ∇u {:.2e} (at frames), u {:.2e}, ∇u {:.2e} (half-way); trace {:.2e}",
            s.probes, s.interp_rel_err_u, s.interp_rel_err_grad, s.interp_rel_err_u_mid, s.interp_rel_err_grad_mid, s.rel_trace
        );
        println!("  sha256 = {}", flow.sha256());
    }
    Ok(())
}

/// Where the 2D record of `flow` (turb or turb2d) lives in `dir`.
fn record_path_2d(dir: &Path, flow: &str) -> PathBuf {
    dir.join(RecordSize::Full.config(flow).file_name())
}

fn open_existing(o: &FlowOpts) -> Result<TurbFlow> {
    let dir = data_dir(o.data_dir.as_deref());
    let path = record_path_2d(&dir, &o.flow);
    if !path.exists() {
        let what = o.flow.to_uppercase();
        bail!("no {what} dataset at {} (run `rlflow-cli flow generate {}`)", path.display(), o.flow);
    }
    Ok(TurbFlow::open(&path)?)
}

fn stats(o: FlowOpts) -> Result<()> {
    if o.flow == "turb3d" {
        return stats3d(&o);
    }
    let started = Instant::now();
    let flow = open_existing(&o)?;
    let load_s = started.elapsed().as_secs_f64();
    let s = flow.stats();
    if o.json {
        let doc = json!({
            "u_rms": s.u_rms, "omega_rms": s.omega_rms, "tau_omega": s.tau_omega,
            "frames": s.frames, "grid": s.grid, "solver_grid": s.solver_grid, "frame_dt": flow.header().frame_dt,
            "interp_rel_err_u": s.interp_rel_err_u, "interp_rel_err_grad": s.interp_rel_err_grad, "probes": s.probes,
            "path": flow.path().display().to_string(), "sha256": flow.sha256(), "load_s": load_s,
        });
        println!("{doc}");
    } else {
        println!("TURB dataset {}", flow.path().display());
        println!("  u_rms     = {:.4}   (target 3.78 ± 5%)", s.u_rms);
        println!("  ω_rms     = {:.4}", s.omega_rms);
        println!("  τ_ω       = {:.4}   (target 0.11 ± 15%)", s.tau_omega);
        println!(
            "  frames    = {} every {} ({}² stored from a {}² solver)",
            s.frames,
            flow.header().frame_dt,
            s.grid,
            s.solver_grid
        );
        println!(
            "  interpolation rms relative error at {} exact probes: u {:.2e}, ∇u {:.2e}",
            s.probes, s.interp_rel_err_u, s.interp_rel_err_grad
        );
        println!("  sha256    = {}", flow.sha256());
    }
    Ok(())
}

fn verify(o: FlowOpts) -> Result<()> {
    let dir = data_dir(o.data_dir.as_deref());
    let started = Instant::now();
    let (path, sha256) = if o.flow == "turb3d" {
        let path = turb3d::record_path(&dir);
        let sha = dataset::verify_format(&path, turb3d::FORMAT)?;
        (path, sha)
    } else {
        let path = record_path_2d(&dir, &o.flow);
        let sha = dataset::verify(&path)?;
        (path, sha)
    };
    let wall_s = started.elapsed().as_secs_f64();
    if o.json {
        println!("{}", json!({"path": path.display().to_string(), "sha256": sha256, "ok": true, "wall_s": wall_s}));
    } else {
        println!("{}: ok, sha256 {sha256} ({wall_s:.1} s)", path.display());
    }
    Ok(())
}
