//! `eval` and `sweep-tau`: scoring baseline policies.

use std::time::Instant;

use anyhow::{Context, Result};
use rlflow_core::env::{EnvName, Environment, Split};
use rlflow_core::eval::{evaluate, mean_angle, EvalConfig};
use rlflow_core::policy::{baseline, BaselineName, Policy, Surfing};
use rlflow_core::spec::DEFAULT_EVAL_EPISODES;
use serde_json::json;

use crate::envs::{self, EnvArgs};

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// naive, surf, surf-discrete, model:PATH (a saved model) or zoo:ALGO/ENV[/seedN] (an agent of the results bundle).
    pub policy: String,
    /// The environment: TGV, ABC, TURB (the paper's) or another of `rlflow-cli flow list`.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    /// Surfing parameter τ (default: the env's τ*).
    #[arg(long, allow_negative_numbers = true, value_parser = crate::args::tau)]
    pub tau: Option<f64>,
    #[arg(long, default_value_t = DEFAULT_EVAL_EPISODES, allow_negative_numbers = true, value_parser = crate::args::eval_episodes)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = crate::args::seed)]
    pub seed: u64,
    /// Also the mean angle between this policy's direction and another's
    /// (naive, surf, surf-discrete, model:PATH or zoo:ALGO/ENV[/seedN]) over the states this one visits.
    #[arg(long, value_name = "POLICY")]
    pub angle_to: Option<String>,
    #[command(flatten)]
    pub env_args: EnvArgs,
    /// Print one JSON document instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The `--angle-to` measurement, as JSON fields and a line of text (none without the flag).
pub fn angle_report(a: &EvalArgs, env: &Environment, policy: &dyn Policy) -> Result<(serde_json::Value, String)> {
    let Some(spec) = &a.angle_to else { return Ok((json!({}), String::new())) };
    let other = crate::plot::policies::parse(spec, &env.config, a.tau)?;
    let r = mean_angle(
        env,
        policy,
        other.policy.as_ref(),
        &EvalConfig { episodes: a.episodes, seed: a.seed, ..EvalConfig::default() },
    );
    let doc = json!({ "angle_to": spec, "mean_angle_deg": r.mean, "mean_angle_ci95": r.ci95 });
    Ok((doc, format!("\n  mean angle to {spec}: {:.2}° ± {:.2}° over the states visited", r.mean, r.ci95)))
}

/// `doc` with the fields of `extra` added.
pub fn merged(mut doc: serde_json::Value, extra: serde_json::Value) -> serde_json::Value {
    if let (Some(d), serde_json::Value::Object(e)) = (doc.as_object_mut(), extra) {
        d.extend(e);
    }
    doc
}

pub fn eval(a: EvalArgs) -> Result<()> {
    if let Some(path) = a.policy.strip_prefix("model:") {
        return eval_model(path, None, &a);
    }
    if a.policy.starts_with("zoo:") {
        let (path, _, _) = crate::service::bundle::zoo_model(&a.policy)?;
        return eval_model(&path.display().to_string(), Some(&a.policy), &a);
    }
    let name: BaselineName = a.policy.parse()?;
    // Baselines are judged on unseen flow, like the learners (docs/science.md §5).
    let cfg = envs::env_config(a.env, &a.env_args, Split::Test)?;
    cfg.validate_scored()?;
    let tau = a.tau.unwrap_or(a.env.tau_star());
    let policy = baseline(name, tau, cfg.observable, cfg.dim())?;
    let env = envs::build_in(cfg, a.env_args.data_dir.as_deref())?;
    let started = Instant::now();
    let r =
        evaluate(&env, policy.as_ref(), &EvalConfig { episodes: a.episodes, seed: a.seed, ..EvalConfig::default() });
    let wall_s = started.elapsed().as_secs_f64();
    let (angle_doc, angle_text) = angle_report(&a, &env, policy.as_ref())?;
    let tau_field = if name == BaselineName::Naive { None } else { Some(tau) };
    if a.json {
        let doc = json!({
            "env": a.env.as_str(), "policy": name.to_string(), "tau": tau_field,
            "episodes": r.episodes, "mean": r.mean, "ci95": r.ci95, "seed": a.seed,
            "split": env.config.split.to_string(), "decision_interval": env.config.decision_interval,
            "wall_s": wall_s, "host": rlflow_api::host::host_json(),
        });
        println!("{}", merged(doc, angle_doc));
    } else {
        let tau_text = tau_field.map(|t| format!(" τ={t}")).unwrap_or_default();
        println!(
            "{name} {}{tau_text}: Z/(vT) = {:.3} ± {:.3}  ({} episodes, seed {}, {:.2} s){angle_text}",
            a.env, r.mean, r.ci95, r.episodes, a.seed, wall_s
        );
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// The environment: TGV, ABC, TURB (the paper's) or another of `rlflow-cli flow list`.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    /// Comma-separated τ values.
    #[arg(long, value_parser = crate::args::tau_list, default_value = "0,0.25,0.5,1,1.5,2,2.5,3,4")]
    pub taus: crate::args::TauList,
    #[arg(long, default_value = "2000", allow_negative_numbers = true, value_parser = crate::args::eval_episodes)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = crate::args::seed)]
    pub seed: u64,
    #[command(flatten)]
    pub env_args: EnvArgs,
    #[arg(long)]
    pub json: bool,
}

/// The vertex of the parabola through three points: τ* between grid values.
fn parabola_vertex(x: [f64; 3], y: [f64; 3]) -> Option<f64> {
    let d = (x[0] - x[1]) * (x[0] - x[2]) * (x[1] - x[2]);
    let a = (x[2] * (y[1] - y[0]) + x[1] * (y[0] - y[2]) + x[0] * (y[2] - y[1])) / d;
    let b = (x[2] * x[2] * (y[0] - y[1]) + x[1] * x[1] * (y[2] - y[0]) + x[0] * x[0] * (y[1] - y[2])) / d;
    (a < 0.0).then(|| -b / (2.0 * a))
}

pub fn sweep_tau(a: SweepArgs) -> Result<()> {
    let cfg = envs::env_config(a.env, &a.env_args, Split::Test)?;
    cfg.validate_scored()?;
    let env = envs::build_in(cfg, a.env_args.data_dir.as_deref())?;
    let mut taus = a.taus.0.clone();
    taus.sort_by(f64::total_cmp);
    taus.dedup();
    let eval_cfg = EvalConfig { episodes: a.episodes, seed: a.seed, ..EvalConfig::default() };
    let started = Instant::now();
    let mut points = Vec::new();
    for &tau in &taus {
        let p = Surfing::new(tau, env.config.observable, env.config.dim())?;
        let r = evaluate(&env, &p, &eval_cfg);
        if !a.json {
            eprintln!("τ = {tau:<6} Z/(vT) = {:.3} ± {:.3}", r.mean, r.ci95);
        }
        points.push((tau, r.mean, r.ci95));
    }
    let best = points.iter().enumerate().max_by(|x, y| x.1 .1.total_cmp(&y.1 .1)).map(|(i, _)| i).unwrap();
    let refined = (best > 0 && best + 1 < points.len())
        .then(|| {
            parabola_vertex(
                [points[best - 1].0, points[best].0, points[best + 1].0],
                [points[best - 1].1, points[best].1, points[best + 1].1],
            )
        })
        .flatten();
    let wall_s = started.elapsed().as_secs_f64();
    if a.json {
        let doc = json!({
            "env": a.env.as_str(), "episodes": a.episodes, "seed": a.seed,
            "points": points.iter().map(|(t, m, c)| json!({"tau": t, "mean": m, "ci95": c})).collect::<Vec<_>>(),
            "tau_star": points[best].0, "best_mean": points[best].1, "best_ci95": points[best].2,
            "tau_star_refined": refined, "wall_s": wall_s,
        });
        println!("{doc}");
    } else {
        println!("{:>8}  {:>7}  {:>6}", "tau", "Z/(vT)", "ci95");
        for (i, (t, m, c)) in points.iter().enumerate() {
            let bar = "#".repeat(((m - 0.5).max(0.0) * 30.0) as usize);
            let mark = if i == best { " <- τ*" } else { "" };
            println!("{t:>8.3}  {m:>7.3}  {c:>6.3}  {bar}{mark}");
        }
        match refined {
            Some(r) => println!(
                "τ* = {} on the grid (parabolic estimate {r:.3}); Z/(vT) = {:.3} ± {:.3}",
                points[best].0, points[best].1, points[best].2
            ),
            None => {
                println!("τ* = {} on the grid; Z/(vT) = {:.3} ± {:.3}", points[best].0, points[best].1, points[best].2)
            }
        }
    }
    Ok(())
}

/// `eval model:PATH ENV` (or a `zoo:` name, `label`, that resolved to
/// PATH): the deterministic policy of a saved model.
pub fn eval_model(path: &str, label: Option<&str>, a: &EvalArgs) -> Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read model {path:?}"))?;
    let model = rlflow_core::model::Model::from_bytes(&bytes).with_context(|| format!("cannot load model {path:?}"))?;
    if model.env.name != a.env {
        anyhow::bail!("model {path:?} was trained on {}, not {}", model.env.name, a.env);
    }
    // Judged on unseen flow, like the baselines (docs/science.md §5); the model fixes
    // what the agent observes.
    let cfg = envs::env_config(a.env, &a.env_args, Split::Test)?;
    cfg.validate_scored()?;
    if cfg.observable != model.env.observable {
        anyhow::bail!("model {path:?} observes {}, not {}", model.env.observable, cfg.observable);
    }
    let env = envs::build_in(cfg, a.env_args.data_dir.as_deref())?;
    let policy = model.policy();
    let started = Instant::now();
    let r =
        evaluate(&env, policy.as_ref(), &EvalConfig { episodes: a.episodes, seed: a.seed, ..EvalConfig::default() });
    let wall_s = started.elapsed().as_secs_f64();
    let (angle_doc, angle_text) = angle_report(a, &env, policy.as_ref())?;
    let label = label.map_or_else(|| format!("model:{path}"), str::to_string);
    if a.json {
        let doc = json!({
            "env": a.env.as_str(), "policy": label, "algo": model.algo.as_str(), "tau": null,
            "episodes": r.episodes, "mean": r.mean, "ci95": r.ci95, "seed": a.seed,
            "split": env.config.split.to_string(), "decision_interval": env.config.decision_interval,
            "wall_s": wall_s, "host": rlflow_api::host::host_json(),
        });
        println!("{}", merged(doc, angle_doc));
    } else {
        println!(
            "{label} ({}) {}: Z/(vT) = {:.3} ± {:.3}  ({} episodes, seed {}, {:.2} s){angle_text}",
            model.algo, a.env, r.mean, r.ci95, r.episodes, a.seed, wall_s
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn parabola_vertex_finds_the_maximum() {
        let v = super::parabola_vertex([1.0, 2.0, 3.0], [0.0, 1.0, 0.0]).unwrap();
        assert!((v - 2.0).abs() < 1e-12);
        assert!(super::parabola_vertex([1.0, 2.0, 3.0], [1.0, 0.0, 1.0]).is_none());
    }
}
