//! `rlflow-cli`: everything a person or a script does with rlflow.
//!
//! Each subcommand lives in its own module; this file only parses arguments
//! and turns errors into the one-line messages that docs/contract.md promises.

mod args;
mod envs;
mod eval_cmd;
mod flow_cmd;
mod plot;
mod progress;
mod service;
mod train_cmd;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

/// Train and judge reinforcement-learning agents that navigate in flows.
#[derive(Debug, Parser)]
#[command(name = "rlflow-cli", version, about)]
struct Cli {
    /// Server URL for the service commands.
    #[arg(long, global = true, env = "RLFLOW_SERVER", default_value = "http://127.0.0.1:7878")]
    server: String,
    /// Bearer token for writes (and for reads on a server beyond loopback).
    #[arg(long, global = true, env = "RLFLOW_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// PEM file of the CA that signed an https:// server's certificate
    /// (default: the system's trusted roots).
    #[arg(long, global = true, env = "RLFLOW_CA_FILE", value_name = "FILE")]
    ca_file: Option<std::path::PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Score a policy: naive, surf, surf-discrete (or model:PATH).
    Eval(eval_cmd::EvalArgs),
    /// Score surfing over a list of τ and report the best (the paper's Fig. 5).
    SweepTau(eval_cmd::SweepArgs),
    /// Train one agent in-process (no server): ALGO ENV, with the paper's presets.
    Train(train_cmd::TrainArgs),
    /// Draw the paper's figures as SVG and PNG files.
    Plot(plot::PlotArgs),
    /// The TURB dataset: generate, stats, verify.
    Flow(flow_cmd::FlowArgs),
    /// Submit an experiment (ALGO ENV × seeds, or a --sweep of configurations × seeds) to a server.
    Submit(service::SubmitArgs),
    /// Jobs of one experiment, or of all of them.
    Status(service::StatusArgs),
    /// Live progress bars until an experiment ends.
    Watch(service::WatchArgs),
    /// Cancel an experiment's unfinished jobs.
    Cancel(service::CancelArgs),
    /// Requeue a failed or cancelled job from its last checkpoint.
    Retry(service::RetryArgs),
    /// A sweep's configurations ranked over their seeds: markdown, csv, latex or JSON.
    Sweep(service::SweepArgs),
    /// Table 3 from a server: markdown, csv, latex or JSON.
    Table(service::TableArgs),
    /// The whole Table-3 grid of a protocol, on an embedded server with
    /// in-process workers (or on a running one with --server).
    Reproduce(service::ReproduceArgs),
    /// Write finished experiments of a server to a results bundle directory.
    Export(service::ExportArgs),
    /// Load a results bundle into a server.
    Import(service::ImportArgs),
    /// The best agents of the committed results bundle (`zoo:ALGO/ENV`).
    Zoo(service::ZooArgs),
}

fn main() {
    let parsed = Cli::command().try_get_matches().and_then(|m| {
        let given = m.value_source("server") == Some(clap::parser::ValueSource::CommandLine);
        Cli::from_arg_matches(&m).map(|cli| (cli, given))
    });
    let (cli, server_given) = match parsed {
        Ok(parsed) => parsed,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion)
                || matches!(e.kind(), ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand)
            {
                e.exit();
            }
            // clap's message on one line, as docs/contract.md promises: the
            // bad value or the missing argument by name, what is allowed,
            // the usage (exit status 2).
            eprintln!("{}", rlflow_api::usage::one_line(&e.render().to_string()));
            std::process::exit(2);
        }
    };
    let conn =
        service::Conn { server: cli.server.clone(), token: cli.token.clone(), server_given, ca_file: cli.ca_file };
    let result = match cli.command {
        Command::Eval(a) => eval_cmd::eval(a),
        Command::SweepTau(a) => eval_cmd::sweep_tau(a),
        Command::Train(a) => train_cmd::train_cmd(a),
        Command::Plot(a) => plot::plot(a, &conn),
        Command::Flow(a) => flow_cmd::run(a),
        Command::Submit(a) => service::submit(a, &conn),
        Command::Status(a) => service::status(a, &conn),
        Command::Watch(a) => service::watch(a, &conn),
        Command::Cancel(a) => service::cancel(a, &conn),
        Command::Retry(a) => service::retry(a, &conn),
        Command::Sweep(a) => service::sweep(a, &conn),
        Command::Table(a) => service::table(a, &conn),
        Command::Reproduce(a) => service::reproduce(a, &conn),
        Command::Export(a) => service::export(a, &conn),
        Command::Import(a) => service::import(a, &conn),
        Command::Zoo(a) => service::zoo(a),
    };
    if let Err(e) = result {
        // `{:#}` joins anyhow's context chain on one line.
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
