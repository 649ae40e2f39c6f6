//! `rlflow-cli eval` and `sweep-tau` as a script sees them: JSON documents on
//! stdout, and errors whose first line names the bad value and what is
//! allowed for every bad argument (clap may add its hint and usage after).

use std::process::{Command, Output};

fn cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rlflow-cli")).args(args).output().expect("run rlflow-cli")
}

/// A bad argument: non-zero exit, nothing on stdout, a first line on stderr
/// that contains every `expect` fragment; any further lines are clap's
/// (the allowed values, a hint, the usage).
fn check_refused(args: &[&str], expect: &[&str]) {
    let out = cli(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(out.stdout.is_empty(), "{args:?} printed on stdout");
    let first = err.lines().next().unwrap_or_default();
    assert!(first.starts_with("error: "), "{args:?}: {err}");
    for e in expect {
        assert!(first.contains(e), "{args:?}: {first:?} does not mention {e:?}");
    }
    for line in err.lines().skip(1).filter(|l| !l.trim().is_empty()) {
        let clap = ["For more information", "Usage:", "  tip:", "  [possible values"];
        assert!(clap.iter().any(|c| line.starts_with(c)), "{args:?}: unexpected line {line:?} in {err}");
    }
}

#[test]
fn bad_arguments_get_one_line_errors() {
    check_refused(&["eval", "surf", "TGW"], &["\"TGW\"", "TGV, ABC, TURB"]);
    check_refused(&["eval", "surff", "TGV"], &["\"surff\"", "naive, surf, surf-discrete"]);
    check_refused(&["eval", "naive", "TGV", "--episodes", "0"], &["0", "[1, 10000000]"]);
    check_refused(&["eval", "naive", "TGV", "--episodes", "-3"], &["-3", "[1, 10000000]"]);
    check_refused(&["eval", "naive", "TGV", "--episodes", "many"], &["many", "integer"]);
    check_refused(&["eval", "surf", "TGV", "--tau", "-1"], &["-1", "[0, 100]"]);
    check_refused(&["eval", "surf", "TGV", "--tau", "NaN"], &["NaN", "[0, 100]"]);
    check_refused(&["eval", "surf", "TGV", "--tau", "1e50"], &["1e50", "[0, 100]"]);
    check_refused(&["eval", "surf", "TGV", "--decision-interval", "0.015"], &["0.015", "multiple of dt"]);
    check_refused(&["eval", "surf", "TGV", "--decision-interval", "0.3"], &["0.3", "episode duration"]);
    check_refused(&["eval", "surf", "TGV", "--decision-interval", "nan"], &["nan", "finite"]);
    check_refused(&["eval", "surf", "TGV", "--set", "speeed=1"], &["\"speeed\"", "decision_interval"]);
    check_refused(&["eval", "surf", "TGV", "--set", "v=NaN"], &["NaN", "a number in [0, 100]"]);
    check_refused(&["eval", "surf", "TGV", "--set", "observable=vorticity"], &["vorticity", "2D"]);
    check_refused(&["eval", "surf", "TGV", "--split", "validation"], &["validation", "train or test"]);
    check_refused(&["sweep-tau", "TGV", "--taus", "1,x"], &["\"x\"", "[0, 100]"]);
    check_refused(&["eval", "surf", "TGV", "--set", "decisions=9223372036854775807"], &["[1, 1000000]"]);
}

#[test]
fn eval_json_is_one_document_with_the_contract_fields() {
    let out = cli(&["eval", "surf", "tgv", "--tau", "2", "--episodes", "200", "--seed", "3", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON document");
    assert_eq!(doc["env"], "TGV");
    assert_eq!(doc["policy"], "surf");
    assert_eq!(doc["tau"], 2.0);
    assert_eq!(doc["episodes"], 200);
    let (mean, ci) = (doc["mean"].as_f64().unwrap(), doc["ci95"].as_f64().unwrap());
    assert!(mean > 1.2 && mean < 1.7 && ci > 0.0 && ci < 0.1, "{doc}");
    // The same seed gives the same number.
    let again = cli(&["eval", "surf", "TGV", "--tau", "2", "--episodes", "200", "--seed", "3", "--json"]);
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(again["mean"], doc["mean"]);
}

#[test]
fn sweep_tau_finds_an_interior_optimum_in_tgv() {
    let out = cli(&["sweep-tau", "TGV", "--taus", "0,1,2,4", "--episodes", "400", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let points = doc["points"].as_array().unwrap();
    assert_eq!(points.len(), 4);
    // τ = 0 is naive; the optimum of Fig. 5 lies inside the grid, at τ* = 2.
    assert!((points[0]["mean"].as_f64().unwrap() - 1.0).abs() < 0.1);
    assert_eq!(doc["tau_star"], 2.0);
}
