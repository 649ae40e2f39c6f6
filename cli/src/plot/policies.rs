//! Policies named on the command line of the figures, with their legend labels.

use anyhow::{bail, Context, Result};
use rlflow_core::env::EnvConfig;
use rlflow_core::model::Model;
use rlflow_core::policy::{baseline, BaselineName, Policy};

/// A policy and how a legend names it.
pub struct NamedPolicy {
    pub label: String,
    pub policy: Box<dyn Policy>,
}

/// `naive`, `surf`, `surf-discrete` (τ from `tau`, default the env's τ*) or
/// `model:PATH` (a trained model file) or `zoo:ALGO/ENV[/seedN]` (an agent
/// of the results bundle).
pub fn parse(spec: &str, cfg: &EnvConfig, tau: Option<f64>) -> Result<NamedPolicy> {
    if spec.starts_with("zoo:") {
        let (path, _, _) = crate::service::bundle::zoo_model(spec)?;
        return parse(&format!("model:{}", path.display()), cfg, tau);
    }
    if let Some(path) = spec.strip_prefix("model:") {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read model {path:?}"))?;
        let model = Model::from_bytes(&bytes).with_context(|| format!("model {path:?}"))?;
        if model.env.name != cfg.name || model.env.observable != cfg.observable {
            bail!(
                "model {path:?} was trained in {} observing {}, not in {} observing {}",
                model.env.name,
                model.env.observable,
                cfg.name,
                cfg.observable
            );
        }
        let label =
            format!("{} (seed {}, episode {})", model.algo.to_string().to_uppercase(), model.seed, model.episode);
        return Ok(NamedPolicy { label, policy: model.policy() });
    }
    let name: BaselineName = spec.parse()?;
    let tau = tau.unwrap_or(cfg.name.tau_star());
    let label = match name {
        BaselineName::Naive => "naive".to_string(),
        BaselineName::Surf => format!("surfing (τ = {tau})"),
        BaselineName::SurfDiscrete => format!("discrete surfing (τ = {tau})"),
    };
    Ok(NamedPolicy { label, policy: baseline(name, tau, cfg.observable, cfg.dim())? })
}
