//! `sweep ID`: a sweep's configurations ranked by the IQM of their seeds'
//! scores, as markdown, CSV, LaTeX or JSON, and where the preset's
//! configuration (the paper's hyperparameters) ranks.

use anyhow::Result;
use rlflow_api::{ConfigResult, SweepResults};
use rlflow_core::sweep::{describe, RungScore};

use super::client::Client;
use super::table::Format;
use super::{block_on, Conn};

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    pub experiment_id: i64,
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: Format,
    /// Print the JSON document instead.
    #[arg(long)]
    pub json: bool,
}

fn num(x: Option<f64>) -> String {
    x.map(|x| format!("{x:.3}")).unwrap_or_else(|| "—".into())
}

fn iqm_text(c: &ConfigResult) -> String {
    match (c.iqm, c.iqm_ci95) {
        (Some(m), Some([lo, hi])) => format!("{m:.3} [{lo:.3}, {hi:.3}]"),
        (m, _) => num(m),
    }
}

fn config_text(c: &ConfigResult, preset_mark: &str) -> String {
    let d = describe(&c.overrides);
    let d = if d.is_empty() { "(the experiment's own)".to_string() } else { d };
    if c.preset {
        format!("{d} {preset_mark}")
    } else {
        d
    }
}

fn best_text(c: &ConfigResult) -> String {
    match (c.best_seed, c.best_score) {
        (Some(s), Some(x)) => format!("{x:.3} (seed {s})"),
        _ => "—".into(),
    }
}

/// Where the preset ranks, in words.
fn preset_line(r: &SweepResults) -> String {
    match (r.preset_rank, r.configs.iter().find(|c| c.preset)) {
        (Some(rank), Some(c)) if c.iqm.is_some() => format!(
            "The preset's configuration (the paper's hyperparameters), {}, ranks {rank} of {}.",
            config_text(c, "").trim_end(),
            r.configs.len()
        ),
        (Some(_), Some(c)) => format!(
            "The preset's configuration (the paper's hyperparameters), {}, has no score yet.",
            config_text(c, "").trim_end()
        ),
        _ => "No configuration of this sweep is the preset's (the paper's hyperparameters).".to_string(),
    }
}

/// The ranked table as text in `format`.
pub fn render(r: &SweepResults, format: Format) -> String {
    let mut out = String::new();
    let head = format!(
        "{} {}, {} configurations × {} seeds × {} episodes, best agent by {} ({}; {} episodes spent)",
        r.algo,
        r.env,
        r.configs.len(),
        r.seeds,
        r.episodes,
        r.best,
        r.state,
        r.episodes_spent
    );
    match format {
        Format::Markdown => {
            out.push_str(&format!("Sweep {}: {head}\n\n", r.experiment_id));
            let es = r.early_stop.as_ref();
            out.push_str("| rank | configuration | IQM [95% stratified-bootstrap CI] | best seed | seeds scored | episodes spent |");
            out.push_str(if es.is_some() { " rung scores | stopped at |\n" } else { "\n" });
            out.push_str(if es.is_some() {
                "|---|---|---|---|---|---|---|---|\n"
            } else {
                "|---|---|---|---|---|---|\n"
            });
            for c in &r.configs {
                out.push_str(&format!(
                    "| {} | {} | {} | {} | {}/{} | {} |",
                    c.rank,
                    config_text(c, "**(paper)**"),
                    iqm_text(c),
                    best_text(c),
                    c.scores.iter().flatten().count(),
                    c.jobs,
                    c.episodes_spent
                ));
                if es.is_some() {
                    let rungs: Vec<String> = c.rung_scores.iter().map(|s| num(*s)).collect();
                    let stopped = c.stopped_at.map(|e| format!("{e} episodes")).unwrap_or_else(|| "—".into());
                    out.push_str(&format!(" {} | {stopped} |", rungs.join(", ")));
                }
                out.push('\n');
            }
            if let Some(es) = es {
                out.push_str(&format!(
                    "\nEarly stopping: successive halving at {:?} episodes, the best ⌈n/{}⌉ by mean {} score over seeds go on{}.\n",
                    es.rungs,
                    es.eta,
                    es.score,
                    match es.score {
                        RungScore::Curve => " (the first curve point at or past each rung)",
                        RungScore::Eval => " (the first deterministic evaluation of the best-agent rule at or past each rung)",
                    }
                ));
            }
            out.push_str(&format!(
                "\nScores: each seed's best agent, Z/(vT); IQM over seeds, {} bootstrap resamples. {}\n",
                r.bootstrap_resamples,
                preset_line(r)
            ));
        }
        Format::Csv => {
            out.push_str("rank,config,overrides,preset,iqm,iqm_ci95_low,iqm_ci95_high,best_seed,best_score,seeds_scored,jobs,episodes_spent,stopped_at\n");
            let f = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
            for c in &r.configs {
                let ci = c.iqm_ci95;
                out.push_str(&format!(
                    "{},{},\"{}\",{},{},{},{},{},{},{},{},{},{}\n",
                    c.rank,
                    c.config,
                    describe(&c.overrides).replace('"', "\"\""),
                    c.preset,
                    f(c.iqm),
                    f(ci.map(|c| c[0])),
                    f(ci.map(|c| c[1])),
                    c.best_seed.map(|s| s.to_string()).unwrap_or_default(),
                    f(c.best_score),
                    c.scores.iter().flatten().count(),
                    c.jobs,
                    c.episodes_spent,
                    c.stopped_at.map(|e| e.to_string()).unwrap_or_default()
                ));
            }
        }
        Format::Latex => {
            out.push_str(&format!("% Sweep {}: {head}\n", r.experiment_id));
            out.push_str("\\begin{tabular}{rllll}\n\\hline\nrank & configuration & IQM [95\\% CI] & best seed & episodes \\\\\n\\hline\n");
            for c in &r.configs {
                out.push_str(&format!(
                    "{} & {} & {} & {} & {} \\\\\n",
                    c.rank,
                    config_text(c, "(paper)").replace('_', "\\_"),
                    iqm_text(c),
                    best_text(c),
                    c.episodes_spent
                ));
            }
            out.push_str("\\hline\n\\end{tabular}\n");
            out.push_str(&format!("% {}\n", preset_line(r)));
        }
    }
    out
}

pub fn sweep(a: SweepArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let r: SweepResults = Client::new(conn)?.get(&format!("/api/v1/experiments/{}/sweep", a.experiment_id)).await?;
        if a.json {
            println!("{}", serde_json::to_string(&r)?);
        } else {
            print!("{}", render(&r, a.format));
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_api::ExperimentState;
    use rlflow_core::algo::Algo;
    use rlflow_core::env::EnvName;
    use rlflow_core::spec::BestRule;

    fn config(rank: u32, lr: &str, preset: bool, iqm: Option<f64>) -> ConfigResult {
        ConfigResult {
            rank,
            config: rank - 1,
            overrides: vec![("actor_lr".into(), lr.into())],
            preset,
            scores: vec![iqm, None],
            iqm,
            iqm_ci95: iqm.map(|m| [m - 0.125, m + 0.125]),
            best_seed: iqm.map(|_| 0),
            best_score: iqm,
            episodes_spent: 100,
            jobs_finished: 2,
            jobs: 2,
            rung_scores: vec![],
            stopped_at: None,
        }
    }

    fn results(configs: Vec<ConfigResult>) -> SweepResults {
        SweepResults {
            experiment_id: 4,
            algo: Algo::Ppo,
            env: EnvName::Tgv,
            seeds: 2,
            episodes: 50,
            best: BestRule::CurvePeak,
            state: ExperimentState::Done,
            preset_rank: configs.iter().find(|c| c.preset).map(|c| c.rank),
            episodes_spent: 200,
            configs,
            bootstrap_resamples: rlflow_core::stats::BOOTSTRAP_RESAMPLES,
            early_stop: None,
        }
    }

    #[test]
    fn tables_rank_and_say_where_the_preset_is() {
        let r = results(vec![config(1, "1e-3", false, Some(1.5)), config(2, "1e-4", true, Some(1.2))]);
        let md = render(&r, Format::Markdown);
        assert!(
            md.contains("| 2 | actor_lr=1e-4 **(paper)** | 1.200 [1.075, 1.325] | 1.200 (seed 0) | 1/2 | 100 |"),
            "{md}"
        );
        assert!(md.contains("actor_lr=1e-4, ranks 2 of 2"), "{md}");
        let csv = render(&r, Format::Csv);
        assert_eq!(csv.lines().nth(2).unwrap(), "2,1,\"actor_lr=1e-4\",true,1.2,1.075,1.325,0,1.2,1,2,100,");
        assert!(render(&r, Format::Latex).contains("actor\\_lr=1e-4 (paper)"));
        let none = results(vec![config(1, "1e-3", false, None)]);
        assert!(render(&none, Format::Markdown).contains("No configuration of this sweep is the preset's"));
    }
}
