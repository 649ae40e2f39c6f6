//! Building an environment from command-line choices: preset, split, overrides.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rlflow_core::env::{EnvConfig, EnvName, Environment, IfMissing, Split};

/// What every command that simulates needs to know about its environment.
#[derive(Debug, Clone, clap::Args)]
pub struct EnvArgs {
    /// Part of an unsteady flow's record to use: train or test (TURB).
    #[arg(long, value_parser = crate::args::split)]
    pub split: Option<Split>,
    /// Time between decisions, a positive multiple of dt.
    #[arg(long, allow_negative_numbers = true, value_parser = crate::args::positive_f64)]
    pub decision_interval: Option<f64>,
    /// Override an environment parameter (v, dt, decision_interval, decisions, observable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = crate::args::key_value)]
    pub set: Vec<(String, String)>,
    /// Where the TURB dataset lives (default: RLFLOW_DATA_DIR, else the
    /// per-user data directory); generated there on first use.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
}

/// The config for `name` with the command line's changes, validated.
pub fn env_config(name: EnvName, args: &EnvArgs, default_split: Split) -> Result<EnvConfig> {
    let mut cfg = EnvConfig::preset(name);
    cfg.set_split(args.split.unwrap_or(default_split));
    if let Some(d) = args.decision_interval {
        cfg.set("decision_interval", &d.to_string())?;
    }
    for (k, v) in &args.set {
        cfg.set(k, v)?;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// The environment for `cfg`; TURB's record comes from `data_dir` (default:
/// `RLFLOW_DATA_DIR`, else the per-user data directory) and is generated there
/// if missing. The core's one constructor, as in the worker and the server.
pub fn build_in(cfg: EnvConfig, data_dir: Option<&Path>) -> Result<Environment> {
    let name = cfg.name;
    let dir = rlflow_core::paths::data_dir(data_dir);
    let mut progress = crate::progress::Progress::new("generating the TURB record", crate::progress::RECORD_UNIT, 0);
    let env = Environment::open(cfg, &dir, IfMissing::Generate, &mut progress.turb());
    env.with_context(|| format!("cannot build {name}"))
}
