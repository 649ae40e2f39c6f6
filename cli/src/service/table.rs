//! `table`: Table 3 from a server, as markdown, CSV, LaTeX or JSON.

use anyhow::Result;
use serde_json::Value;

use super::client::Client;
use super::{block_on, Conn};

/// The columns of Table 3 and their headings.
pub const COLUMNS: [(&str, &str); 6] = [
    ("ppo", "PPO"),
    ("a2c", "A2C"),
    ("ql", "QL"),
    ("surf", "Surfing"),
    ("surf-discrete", "Discrete surfing"),
    ("naive", "Naive"),
];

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
    /// Print the JSON document instead.
    #[arg(long)]
    pub json: bool,
}

fn num(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// `1.62 ± 0.01`, or `—` for an empty cell.
fn cell_text(c: &Value, pm: &str) -> String {
    match (num(&c["mean"]), num(&c["ci95"])) {
        (Some(m), Some(ci)) => format!("{m:.2}{pm}{ci:.2}"),
        (Some(m), None) => format!("{m:.2}"),
        _ => "—".into(),
    }
}

fn iqm_text(c: &Value) -> String {
    match (num(&c["iqm"]), c["iqm_ci95"].as_array()) {
        (Some(m), Some(ci)) if ci.len() == 2 => {
            format!("{m:.2} [{:.2}, {:.2}]", ci[0].as_f64().unwrap_or(f64::NAN), ci[1].as_f64().unwrap_or(f64::NAN))
        }
        (Some(m), _) => format!("{m:.2}"),
        _ => "—".into(),
    }
}

fn norm_text(c: &Value) -> String {
    num(&c["normalized"]).map(|x| format!("{x:.2}")).unwrap_or_else(|| "—".into())
}

/// The table as text in `format`.
pub fn render(t: &Value, format: Format) -> String {
    let rows = t["rows"].as_array().cloned().unwrap_or_default();
    let mut out = String::new();
    match format {
        Format::Markdown => {
            out.push_str("| env | ");
            out.push_str(&COLUMNS.map(|c| c.1).join(" | "));
            out.push_str(" |\n|---|");
            out.push_str(&"---|".repeat(COLUMNS.len()));
            out.push('\n');
            for r in &rows {
                let cells: Vec<String> = COLUMNS.iter().map(|(k, _)| cell_text(&r[*k], " ± ")).collect();
                out.push_str(&format!("| {} | {} |\n", r["env"].as_str().unwrap_or("?"), cells.join(" | ")));
            }
            out.push_str("\nBest agent per algorithm (over its seeds), Z/(vT) ± 95% CI. Robustness across seeds:\n\n");
            out.push_str(
                "| env | algo | seeds | IQM [95% stratified-bootstrap CI] | best, normalised (naive 0, surfing 1) |\n",
            );
            out.push_str("|---|---|---|---|---|\n");
            for r in &rows {
                for (k, name) in &COLUMNS[..3] {
                    let c = &r[*k];
                    out.push_str(&format!(
                        "| {} | {name} | {} | {} | {} |\n",
                        r["env"].as_str().unwrap_or("?"),
                        c["seeds"].as_u64().unwrap_or(0),
                        iqm_text(c),
                        norm_text(c)
                    ));
                }
            }
            if let Some(agg) = t["aggregate"].as_object() {
                out.push_str("\nAll envs, IQM of normalised per-seed scores [95% stratified-bootstrap CI]: ");
                let parts: Vec<String> = COLUMNS[..3]
                    .iter()
                    .map(|(k, name)| {
                        let a = agg.get(*k).unwrap_or(&Value::Null);
                        match (num(&a["iqm_normalized"]), a["ci95"].as_array()) {
                            (Some(m), Some(ci)) => format!(
                                "{name} {m:.2} [{:.2}, {:.2}]",
                                ci[0].as_f64().unwrap_or(f64::NAN),
                                ci[1].as_f64().unwrap_or(f64::NAN)
                            ),
                            _ => format!("{name} —"),
                        }
                    })
                    .collect();
                out.push_str(&parts.join(", "));
                out.push('\n');
            }
        }
        Format::Csv => {
            out.push_str("env,column,mean,ci95,seeds,iqm,iqm_ci95_low,iqm_ci95_high,normalized\n");
            let f = |v: &Value| v.as_f64().map(|x| x.to_string()).unwrap_or_default();
            for r in &rows {
                for (k, _) in COLUMNS {
                    let c = &r[k];
                    let ci = c["iqm_ci95"].as_array().cloned().unwrap_or_default();
                    out.push_str(&format!(
                        "{},{k},{},{},{},{},{},{},{}\n",
                        r["env"].as_str().unwrap_or("?"),
                        f(&c["mean"]),
                        f(&c["ci95"]),
                        c["seeds"].as_u64().map(|n| n.to_string()).unwrap_or_default(),
                        f(&c["iqm"]),
                        ci.first().map(f).unwrap_or_default(),
                        ci.get(1).map(f).unwrap_or_default(),
                        f(&c["normalized"]),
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
            for r in &rows {
                let cells: Vec<String> = COLUMNS.iter().map(|(k, _)| cell_text(&r[*k], " $\\pm$ ")).collect();
                out.push_str(&format!("{} & {} \\\\\n", r["env"].as_str().unwrap_or("?"), cells.join(" & ")));
            }
            out.push_str("\\hline\n\\end{tabular}\n");
        }
    }
    out
}

pub fn table(a: TableArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let t = Client::new(conn).get("/api/v1/table").await?;
        if a.json {
            println!("{t}");
        } else {
            print!("{}", render(&t, a.format));
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn doc() -> Value {
        let learned =
            json!({"mean": 1.623, "ci95": 0.011, "seeds": 3, "iqm": 1.5, "iqm_ci95": [1.4, 1.6], "normalized": 1.3});
        let empty = json!({"mean": null, "ci95": null, "seeds": 0});
        json!({"rows": [{"env": "TGV", "ppo": learned, "a2c": empty, "ql": empty,
                          "surf": {"mean": 1.48, "ci95": 0.01, "seeds": null, "normalized": 1.0},
                          "surf-discrete": {"mean": 1.47, "ci95": 0.01, "seeds": null},
                          "naive": {"mean": 1.0, "ci95": 0.01, "seeds": null, "normalized": 0.0}}],
               "aggregate": {"ppo": {"iqm_normalized": 1.2, "ci95": [1.1, 1.3]}}})
    }

    #[test]
    fn markdown_has_every_column_and_the_robustness() {
        let md = render(&doc(), Format::Markdown);
        assert!(md.starts_with("| env | PPO | A2C | QL | Surfing | Discrete surfing | Naive |\n"), "{md}");
        assert!(md.contains("| TGV | 1.62 ± 0.01 | — | — | 1.48 ± 0.01 | 1.47 ± 0.01 | 1.00 ± 0.01 |"), "{md}");
        assert!(md.contains("| TGV | PPO | 3 | 1.50 [1.40, 1.60] | 1.30 |"), "{md}");
        assert!(md.contains("PPO 1.20 [1.10, 1.30]"), "{md}");
    }

    #[test]
    fn csv_and_latex_have_one_line_per_cell_or_row() {
        let csv = render(&doc(), Format::Csv);
        assert_eq!(csv.lines().count(), 1 + 6);
        assert!(csv.contains("TGV,ppo,1.623,0.011,3,1.5,1.4,1.6,1.3"), "{csv}");
        assert!(csv.contains("TGV,a2c,,,0,,,,"), "{csv}");
        let tex = render(&doc(), Format::Latex);
        assert!(tex.contains("TGV & 1.62 $\\pm$ 0.01 & — &"), "{tex}");
        assert!(tex.trim_end().ends_with("\\end{tabular}"));
    }
}
