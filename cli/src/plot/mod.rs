//! `plot`: the paper's figures as SVG and PNG files.
//!
//! - `plot curves`: learning curves, rows envs, columns algorithms (Fig. 4);
//! - `plot trajectories`: naive versus another policy over the flow (Figs. 1–3);
//! - `plot policy-map`: the swimming-direction field of policies (Figs. 1–3, top right);
//! - `plot tau-sweep`: the surfing score as a function of τ (Fig. 5);
//! - `plot tau-map`: a generalised surfer's horizon τ*(G) over its observations (§4.3).
//!
//! Every figure is drawn once by a function generic over plotters'
//! `DrawingBackend` ([`render::Figure`]) and written through the SVG and the
//! bitmap backends, so both files show the same picture. Text uses DejaVu Sans
//! embedded in the binary, so plotting needs no font on the machine.

mod curves;
mod field;
pub(crate) mod policies;
mod policy_map;
mod render;
mod tau_map;
mod tau_sweep;
mod trajectories;

use anyhow::Result;

/// Which figure to draw.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    #[command(subcommand)]
    pub figure: FigureCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum FigureCommand {
    /// Learning curves per (env, algorithm): one line per seed, their mean and a band (Fig. 4).
    Curves(curves::CurvesArgs),
    /// Trajectories of naive and other policies over the flow's vorticity (Figs. 1–3).
    Trajectories(trajectories::TrajectoriesArgs),
    /// The swimming-direction field of policies over the flow (Figs. 1–3, top right).
    PolicyMap(policy_map::PolicyMapArgs),
    /// The surfing score as a function of τ, with 95% CIs and τ* marked (Fig. 5).
    TauSweep(tau_sweep::TauSweepArgs),
    /// A generalised surfer's horizon τ*(G) over a plane of its observations (§4.3).
    TauMap(tau_map::TauMapArgs),
}

pub fn plot(a: PlotArgs, conn: &crate::service::Conn) -> Result<()> {
    match a.figure {
        FigureCommand::Curves(c) => curves::run(c, conn),
        FigureCommand::Trajectories(t) => trajectories::run(t),
        FigureCommand::PolicyMap(p) => policy_map::run(p),
        FigureCommand::TauSweep(t) => tau_sweep::run(t),
        FigureCommand::TauMap(t) => tau_map::run(t),
    }
}
