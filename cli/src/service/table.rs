//! `table`: Table 3 from a server, as markdown, CSV, LaTeX or JSON.

use anyhow::Result;
use rlflow_api::{Cell, Table};
use rlflow_core::spec::Variant;

use super::client::Client;
use super::{block_on, Conn};

/// The columns of Table 3 and their headings.
pub const COLUMNS: [(&str, &str); 9] = [
    ("ppo", "PPO"),
    ("a2c", "A2C"),
    ("ql", "QL"),
    ("gsurf", "Gen. surfing"),
    ("sac", "SAC"),
    ("td3", "TD3"),
    ("surf", "Surfing"),
    ("surf-discrete", "Discrete surfing"),
    ("naive", "Naive"),
];

/// The learned columns.
const LEARNED: &[(&str, &str)] =
    &[("ppo", "PPO"), ("a2c", "A2C"), ("ql", "QL"), ("gsurf", "Gen. surfing"), ("sac", "SAC"), ("td3", "TD3")];

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Markdown,
    Csv,
    Latex,
}

#[derive(Debug, clap::Args)]
pub struct TableArgs {
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: Format,
    /// Whose runs the learned cells come from: paper (Table 3) or authors.
    #[arg(long, default_value = "paper", value_parser = crate::args::variant)]
    pub variant: Variant,
    /// Print the JSON document instead.
    #[arg(long)]
    pub json: bool,
    /// Table 3 of a results bundle directory (`export`) instead of a server.
    #[arg(long, value_name = "BUNDLE")]
    pub from: Option<std::path::PathBuf>,
}

/// `1.62 ± 0.01`, or `—` for an empty cell.
fn cell_text(c: &Cell, pm: &str) -> String {
    match (c.mean, c.ci95) {
        (Some(m), Some(ci)) => format!("{m:.2}{pm}{ci:.2}"),
        (Some(m), None) => format!("{m:.2}"),
        _ => "—".into(),
    }
}

fn iqm_text(c: &Cell) -> String {
    match (c.iqm, c.iqm_ci95) {
        (Some(m), Some([lo, hi])) => format!("{m:.2} [{lo:.2}, {hi:.2}]"),
        (Some(m), None) => format!("{m:.2}"),
        _ => "—".into(),
    }
}

fn spread_text(c: &Cell, sep: &str) -> String {
    match c.spread {
        Some(s) => format!("{:.2}{sep}{:.2}{sep}{:.2}", s.min, s.median, s.max),
        None => "—".into(),
    }
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|x| x.to_string()).unwrap_or_else(|| "—".into())
}

fn norm_text(c: &Cell) -> String {
    c.normalized.map(|x| format!("{x:.2}")).unwrap_or_else(|| "—".into())
}

fn cell<'a>(t: &'a Table, row: usize, column: &str) -> &'a Cell {
    t.rows[row].cell(column).expect("a column of Table 3")
}

/// The table as text in `format`.
pub fn render(t: &Table, format: Format) -> String {
    let mut out = String::new();
    match format {
        Format::Markdown => {
            out.push_str("| env | ");
            out.push_str(&COLUMNS.map(|c| c.1).join(" | "));
            out.push_str(" |\n|---|");
            out.push_str(&"---|".repeat(COLUMNS.len()));
            out.push('\n');
            for (i, r) in t.rows.iter().enumerate() {
                let cells: Vec<String> = COLUMNS.iter().map(|(k, _)| cell_text(cell(t, i, k), " ± ")).collect();
                out.push_str(&format!("| {} | {} |\n", r.env, cells.join(" | ")));
            }
            out.push_str(&format!(
                "\nLearned cells: the best seed's agent ({} variant), Z/(vT) ± 95% CI. Robustness across seeds:\n\n",
                t.variant
            ));
            out.push_str(
                "| env | algo | best-agent rule | episodes | seeds | min / median / max | IQM [95% stratified-bootstrap CI] | best, normalised (naive 0, surfing 1) |\n",
            );
            out.push_str("|---|---|---|---|---|---|---|---|\n");
            for (i, r) in t.rows.iter().enumerate() {
                for (k, name) in LEARNED {
                    let c = cell(t, i, k);
                    out.push_str(&format!(
                        "| {} | {name} | {} | {} | {} | {} | {} | {} |\n",
                        r.env,
                        opt(c.best_rule),
                        opt(c.episodes),
                        c.seeds.unwrap_or(0),
                        spread_text(c, " / "),
                        iqm_text(c),
                        norm_text(c)
                    ));
                }
            }
            out.push_str("\nAll envs, IQM of normalised per-seed scores [95% stratified-bootstrap CI]: ");
            let parts: Vec<String> = LEARNED
                .iter()
                .map(|(k, name)| match t.aggregate.get(*k) {
                    Some(a) => match (a.iqm_normalized, a.ci95) {
                        (Some(m), Some([lo, hi])) => format!("{name} {m:.2} [{lo:.2}, {hi:.2}]"),
                        _ => format!("{name} —"),
                    },
                    None => format!("{name} —"),
                })
                .collect();
            out.push_str(&parts.join(", "));
            out.push('\n');
        }
        Format::Csv => {
            out.push_str(
                "env,column,mean,ci95,seeds,variant,best_rule,episodes,min,median,max,iqm,iqm_ci95_low,iqm_ci95_high,normalized\n",
            );
            let f = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
            let s = |v: Option<String>| v.unwrap_or_default();
            for (i, r) in t.rows.iter().enumerate() {
                for (k, _) in COLUMNS {
                    let c = cell(t, i, k);
                    let ci = c.iqm_ci95;
                    out.push_str(&format!(
                        "{},{k},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                        r.env,
                        f(c.mean),
                        f(c.ci95),
                        s(c.seeds.map(|n| n.to_string())),
                        s(c.variant.map(|v| v.to_string())),
                        s(c.best_rule.map(|b| b.to_string())),
                        s(c.episodes.map(|n| n.to_string())),
                        f(c.spread.map(|x| x.min)),
                        f(c.spread.map(|x| x.median)),
                        f(c.spread.map(|x| x.max)),
                        f(c.iqm),
                        f(ci.map(|c| c[0])),
                        f(ci.map(|c| c[1])),
                        f(c.normalized),
                    ));
                }
            }
        }
        Format::Latex => {
            out.push_str("\\begin{tabular}{l");
            out.push_str(&"c".repeat(COLUMNS.len()));
            out.push_str("}\n\\hline\n & ");
            out.push_str(&COLUMNS.map(|c| c.1).join(" & "));
            out.push_str(" \\\\\n\\hline\n");
            for (i, r) in t.rows.iter().enumerate() {
                let cells: Vec<String> = COLUMNS.iter().map(|(k, _)| cell_text(cell(t, i, k), " $\\pm$ ")).collect();
                out.push_str(&format!("{} & {} \\\\\n", r.env, cells.join(" & ")));
            }
            out.push_str("\\hline\n\\end{tabular}\n\n");
            out.push_str(&format!("% Robustness over seeds ({} variant)\n", t.variant));
            out.push_str("\\begin{tabular}{llllll}\n\\hline\nenv & algo & rule & seeds & min / median / max & IQM [95\\% CI] \\\\\n\\hline\n");
            for (i, r) in t.rows.iter().enumerate() {
                for (k, name) in LEARNED {
                    let c = cell(t, i, k);
                    out.push_str(&format!(
                        "{} & {name} & {} & {} & {} & {} \\\\\n",
                        r.env,
                        opt(c.best_rule).replace('_', "\\_"),
                        c.seeds.unwrap_or(0),
                        spread_text(c, " / "),
                        iqm_text(c)
                    ));
                }
            }
            out.push_str("\\hline\n\\end{tabular}\n");
        }
    }
    out
}

pub fn table(a: TableArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let t: Table = match &a.from {
            Some(dir) => super::bundle::table_from(dir, a.variant).await?,
            None => Client::new(conn)?.get(&format!("/api/v1/table?variant={}", a.variant)).await?,
        };
        if a.json {
            println!("{}", serde_json::to_string(&t)?);
        } else {
            print!("{}", render(&t, a.format));
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_api::{Aggregate, Row};
    use rlflow_core::env::EnvName;
    use rlflow_core::spec::BestRule;
    use rlflow_core::stats::spread;

    fn doc() -> Table {
        let learned = Cell {
            mean: Some(1.623),
            ci95: Some(0.011),
            seeds: Some(3),
            iqm: Some(1.5),
            iqm_ci95: Some([1.4, 1.6]),
            normalized: Some(1.3),
            variant: Some(Variant::Paper),
            best_rule: Some(BestRule::EvalPeak { every: 100, episodes: 50 }),
            episodes: Some(1000),
            spread: spread(&[1.4, 1.5, 1.623]),
            ..Cell::default()
        };
        let empty = Cell { seeds: Some(0), ..Cell::default() };
        let base = |m, n| Cell { mean: Some(m), ci95: Some(0.01), normalized: n, ..Cell::default() };
        Table {
            variant: Variant::Paper,
            rows: vec![Row {
                env: EnvName::Tgv,
                ppo: learned,
                a2c: empty.clone(),
                ql: empty.clone(),
                gsurf: empty.clone(),
                sac: empty.clone(),
                td3: empty,
                surf: base(1.48, Some(1.0)),
                surf_discrete: base(1.47, None),
                naive: base(1.0, Some(0.0)),
            }],
            aggregate: [("ppo".to_string(), Aggregate { iqm_normalized: Some(1.2), ci95: Some([1.1, 1.3]), runs: 3 })]
                .into(),
            baseline_episodes: 100,
            bootstrap_resamples: 10,
        }
    }

    #[test]
    fn markdown_has_every_column_and_the_robustness() {
        let md = render(&doc(), Format::Markdown);
        assert!(
            md.starts_with(
                "| env | PPO | A2C | QL | Gen. surfing | SAC | TD3 | Surfing | Discrete surfing | Naive |\n"
            ),
            "{md}"
        );
        assert!(
            md.contains("| TGV | 1.62 ± 0.01 | — | — | — | — | — | 1.48 ± 0.01 | 1.47 ± 0.01 | 1.00 ± 0.01 |"),
            "{md}"
        );
        assert!(
            md.contains("| TGV | PPO | eval_peak:100:50 | 1000 | 3 | 1.40 / 1.50 / 1.62 | 1.50 [1.40, 1.60] | 1.30 |"),
            "{md}"
        );
        assert!(md.contains("(paper variant)"), "{md}");
        assert!(md.contains("PPO 1.20 [1.10, 1.30]"), "{md}");
    }

    #[test]
    fn csv_and_latex_have_one_line_per_cell_or_row_and_the_robustness() {
        let csv = render(&doc(), Format::Csv);
        assert_eq!(csv.lines().count(), 1 + COLUMNS.len());
        assert!(
            csv.contains("TGV,ppo,1.623,0.011,3,paper,eval_peak:100:50,1000,1.4,1.5,1.623,1.5,1.4,1.6,1.3"),
            "{csv}"
        );
        assert!(csv.contains("TGV,a2c,,,0,,,,,,,,,,"), "{csv}");
        let tex = render(&doc(), Format::Latex);
        assert!(tex.contains("TGV & 1.62 $\\pm$ 0.01 & — &"), "{tex}");
        assert!(tex.contains("TGV & PPO & eval\\_peak:100:50 & 3 & 1.40 / 1.50 / 1.62 & 1.50 [1.40, 1.60]"), "{tex}");
        assert!(tex.trim_end().ends_with("\\end{tabular}"));
    }
}
