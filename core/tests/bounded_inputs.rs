//! A property test of the edge: random numbers, from NaN and 10³⁰⁸ to
//! subnormals and i64::MAX, for every number a user can send (τ, v, dt, the
//! decision interval, decisions, every hyperparameter, budgets and counts).
//! Each is either refused with a message that names the value and what is
//! allowed, or accepted — and then an evaluation with it ends with a finite
//! score. Never a hang, a panic or a NaN.
//!
//! Seeded (xoshiro), so a failure replays; the case that failed is printed.

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rlflow_core::algo::{Algo, AlgoConfig};
use rlflow_core::env::{EnvConfig, EnvName, Environment, Split};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::policy::{baseline, BaselineName};
use rlflow_core::spec::{TrainOptions, TrainSpec};

/// A number as a user might type it: special values, huge and tiny
/// magnitudes of either sign, integers up to i64::MAX, plain small values.
fn number(rng: &mut Xoshiro256PlusPlus) -> String {
    const SPECIAL: &[&str] = &[
        "NaN",
        "inf",
        "-inf",
        "0",
        "-0",
        "1e308",
        "-1e308",
        "1e-320",
        "5e-324",
        "9223372036854775807",
        "18446744073709551615",
        "-1",
        "1e50",
        "1e20",
        "1e5",
        "0.5",
        "1",
        "2",
        "100",
        "1000000",
    ];
    match rng.random_range(0..4) {
        0 => SPECIAL[rng.random_range(0..SPECIAL.len())].to_string(),
        1 => {
            // Log-uniform magnitude in [1e-320, 1e308], either sign.
            let x = 10f64.powf(rng.random_range(-320.0..308.0));
            let x = if rng.random_bool(0.2) { -x } else { x };
            format!("{x:e}")
        }
        2 => {
            let shift = rng.random_range(0..63);
            rng.random_range(0..=i64::MAX as u64 >> shift).to_string()
        }
        _ => format!("{}", rng.random_range(0.0..4.0)),
    }
}

/// A refusal must name the value it refused and what is allowed.
fn check_message(what: &str, value: &str, message: &str) {
    let parsed = value.parse::<f64>().ok().map(|x| x.to_string());
    let named = message.contains(value) || parsed.is_some_and(|p| message.contains(&p));
    assert!(named, "{what}={value}: the message does not name the value: {message}");
    let range = ["expected", "at most", "allowed", "needs", "exceeds"];
    assert!(range.iter().any(|r| message.contains(r)), "{what}={value}: no allowed range in: {message}");
}

#[test]
fn environment_numbers_are_refused_or_evaluate_to_a_finite_score() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
    let (mut accepted, mut refused) = (0, 0);
    for case in 0..600 {
        let name = [EnvName::Tgv, EnvName::Abc][case % 2];
        let mut cfg = EnvConfig::preset(name);
        cfg.set_split(Split::Test);
        let key = ["v", "dt", "decision_interval", "decisions", "tau", "episodes"][rng.random_range(0..6)];
        let value = number(&mut rng);
        let mut tau = name.tau_star();
        let mut episodes = 2;
        let outcome: Result<(), String> = match key {
            "tau" => {
                value.parse::<f64>().map_err(|_| format!("invalid tau {value} (expected a number)")).and_then(|t| {
                    baseline(BaselineName::Surf, t, cfg.observable, cfg.dim())
                        .map(|_| tau = t)
                        .map_err(|e| e.to_string())
                })
            }
            "episodes" => match value.parse::<usize>() {
                Ok(n) if (1..=rlflow_core::spec::MAX_EVAL_EPISODES).contains(&n) => {
                    // Accepted counts are bounded; a couple of them is enough to run.
                    episodes = n.min(3);
                    Ok(())
                }
                _ => Err(format!("invalid episodes {value} (expected an integer in [1, …])")),
            },
            _ => cfg.set(key, &value).and_then(|()| cfg.validate_scored()).map_err(|e| e.to_string()),
        };
        match outcome {
            Err(message) => {
                refused += 1;
                if key != "tau" && key != "episodes" {
                    check_message(key, &value, &message);
                }
            }
            Ok(()) => {
                accepted += 1;
                let env = Environment::analytic(cfg.clone()).unwrap();
                let policy = baseline(BaselineName::Surf, tau, cfg.observable, cfg.dim()).unwrap();
                let r = evaluate(&env, policy.as_ref(), &EvalConfig { episodes, seed: case as u64, batch: 64 });
                assert!(
                    r.mean.is_finite() && r.scores.iter().all(|s| s.is_finite()),
                    "case {case}: {name} {key}={value} τ={tau}: score {} ± {}",
                    r.mean,
                    r.ci95
                );
            }
        }
    }
    assert!(accepted > 50 && refused > 50, "both sides exercised: {accepted} accepted, {refused} refused");
}

#[test]
fn every_training_number_is_refused_with_a_message_or_resolves() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(13);
    let mut seen = 0;
    for case in 0..3000 {
        let algo = Algo::ALL[case % Algo::ALL.len()];
        let env = EnvName::ALL[(case / Algo::ALL.len()) % 3];
        let keys: Vec<&str> = AlgoConfig::preset(algo, env)
            .keys()
            .iter()
            .copied()
            .chain(["v", "dt", "decision_interval", "decisions"])
            .collect();
        let key = keys[rng.random_range(0..keys.len())];
        let value = number(&mut rng);
        let spec = TrainSpec::new(algo, env, 0, Some(rng.random_range(1..=1000))).with_overrides([(key, &value)]);
        match spec.and_then(|s| s.resolve()) {
            Err(e) => check_message(key, &value, &e.to_string()),
            Ok(r) => {
                seen += 1;
                // Accepted numbers are finite (inf only where it means "no limit").
                let json = serde_json::to_value(&r.algo).unwrap();
                for (k, v) in json.as_object().unwrap() {
                    if let Some(x) = v.as_f64() {
                        assert!(x.is_finite(), "{algo} {env} {key}={value}: {k} = {x}");
                    }
                }
                assert!(r.env.validate_scored().is_ok());
            }
        }
    }
    assert!(seen > 100, "only {seen} accepted");

    // Budgets and counts.
    for n in [0u64, 1, 1_000_000_000, 1_000_000_001, i64::MAX as u64, u64::MAX] {
        let r = TrainSpec::new(Algo::Ppo, EnvName::Tgv, 0, Some(n)).resolve();
        let ok = (1..=1_000_000_000).contains(&n);
        assert_eq!(r.is_ok(), ok, "episodes {n}");
        if let Err(e) = r {
            check_message("episodes", &n.to_string(), &e.to_string());
        }
        let o = TrainOptions { curve_every: n, checkpoint_every: 1, ..TrainOptions::default() };
        assert_eq!(o.validate().is_ok(), ok, "curve_every {n}");
        let o = TrainOptions { checkpoint_every: n, ..TrainOptions::default() };
        if let Err(e) = o.validate() {
            check_message("checkpoint_every", &n.to_string(), &e.to_string());
        }
    }
}
