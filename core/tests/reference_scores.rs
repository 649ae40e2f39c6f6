//! The reference scores of docs/science.md §3, measured by an independent implementation
//! (4000 episodes, deterministic policies): ours must fall inside their CIs.

use rlflow_core::env::{EnvConfig, EnvName, Environment};
use rlflow_core::eval::{evaluate, EvalConfig, EvalResult};
use rlflow_core::policy::{Naive, Policy, Surfing};

fn env(name: EnvName, decision_interval: Option<&str>) -> Environment {
    let mut cfg = EnvConfig::preset(name);
    if let Some(d) = decision_interval {
        cfg.set("decision_interval", d).unwrap();
    }
    Environment::analytic(cfg).unwrap()
}

fn score(env: &Environment, policy: &dyn Policy) -> EvalResult {
    evaluate(env, policy, &EvalConfig { episodes: 4000, seed: 2024, ..EvalConfig::default() })
}

/// `got` agrees with `reference ± ci` when their intervals overlap.
fn check(what: &str, got: &EvalResult, reference: f64, ci: f64) {
    assert!(
        (got.mean - reference).abs() <= ci + got.ci95,
        "{what}: {:.4} ± {:.4}, reference {reference} ± {ci}",
        got.mean,
        got.ci95
    );
}

#[test]
fn surfing_tgv_at_decision_interval_one() {
    let e = env(EnvName::Tgv, None);
    let s = Surfing::new(2.0, e.config.observable, 2).unwrap();
    check("surf TGV τ=2", &score(&e, &s), 1.46, 0.01);
}

#[test]
fn surfing_tgv_at_decision_interval_a_tenth() {
    let e = env(EnvName::Tgv, Some("0.1"));
    assert_eq!(e.config.decisions, 400, "a finer decision interval keeps T = 40");
    let s = Surfing::new(2.0, e.config.observable, 2).unwrap();
    check("surf TGV τ=2, decision interval 0.1", &score(&e, &s), 1.48, 0.01);
}

#[test]
fn surfing_abc() {
    let e = env(EnvName::Abc, None);
    let s = Surfing::new(0.72, e.config.observable, 3).unwrap();
    check("surf ABC τ=0.72", &score(&e, &s), 2.08, 0.02);
}

#[test]
fn naive_scores_one() {
    for name in [EnvName::Tgv, EnvName::Abc] {
        check(&format!("naive {name}"), &score(&env(name, None), &Naive), 1.0, 0.03);
    }
}
