//! Trained agents: what a learner hands over when asked for its policy, and
//! the deterministic policy each one acts by.
//!
//! An [`Agent`] is an actor network with the scaler of its inputs (A2C,
//! PPO: the saved policy swims along the mean direction of its
//! distribution), a surfing-horizon network (the generalised surfer: the
//! saved policy surfs with `τ*(G) = e^{μ(G)}`, `μ` the mean of its
//! `log τ`), or a Q-table over tercile states (QL: the greedy axis
//! action). It knows nothing of the algorithm that trained it or of the file
//! it is saved in ([`crate::model`]), so learners depend on it and not the
//! other way round.

use crate::dist::Directions;
use crate::env::Observable;
use crate::nn::{Mlp, Workspace};
use crate::normalise::{tercile_state, Normaliser};
use crate::policy::{generalised_surfing_direction, horizon, Policy};

/// A trained agent, without its environment.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Agent {
    /// An actor network (A2C, PPO) and the scaler of its inputs.
    Actor { normaliser: Normaliser, actor: Mlp },
    /// A network of the surfing log-horizon `log τ*` (one output) and the
    /// scaler of its inputs (the generalised surfer); `observable` says how
    /// the observation holds `G`.
    Surfer { normaliser: Normaliser, actor: Mlp, observable: Observable },
    /// A Q-table over tercile states (QL).
    Table { cuts: Vec<[f64; 2]>, q: Vec<f64>, n_actions: usize },
}

impl Agent {
    /// Check the agent's shapes against an environment's observation
    /// dimension `od` and swimming dimension `dim`.
    pub fn validate(&self, od: usize, dim: usize) -> Result<(), String> {
        match self {
            Agent::Actor { normaliser, actor } => {
                actor.validate()?;
                normaliser.validate(od)?;
                if actor.n_in() != od || actor.n_out() != dim {
                    return Err(format!(
                        "actor maps {} inputs to {} outputs; the environment needs {od} to {dim}",
                        actor.n_in(),
                        actor.n_out()
                    ));
                }
            }
            Agent::Surfer { normaliser, actor, observable } => {
                actor.validate()?;
                normaliser.validate(od)?;
                if !observable.fits(dim) || observable.len(dim) != od {
                    return Err(format!("observable {observable} does not fit {od} observations in {dim}D"));
                }
                if actor.n_in() != od || actor.n_out() != 1 {
                    return Err(format!(
                        "surfing-horizon network maps {} inputs to {} outputs; the environment needs {od} to 1",
                        actor.n_in(),
                        actor.n_out()
                    ));
                }
            }
            Agent::Table { cuts, q, n_actions } => {
                if cuts.len() != od || *n_actions != 2 * dim || q.len() != 3usize.pow(od as u32) * n_actions {
                    return Err(format!("Q-table shape does not fit {od} observations in {dim}D"));
                }
                if q.iter().chain(cuts.iter().flatten()).any(|x| !x.is_finite()) {
                    return Err("non-finite Q value or cut".into());
                }
            }
        }
        Ok(())
    }

    /// The deterministic policy of this agent in dimension `dim` (mean
    /// direction; argmax Q).
    pub fn policy(&self, dim: usize) -> Box<dyn Policy> {
        match self {
            Agent::Actor { normaliser, actor } => Box::new(ActorPolicy {
                normaliser: normaliser.clone(),
                actor: actor.clone(),
                dist: Directions::for_dim(dim),
            }),
            Agent::Surfer { normaliser, actor, observable } => Box::new(SurferPolicy {
                normaliser: normaliser.clone(),
                actor: actor.clone(),
                observable: *observable,
                dim,
            }),
            Agent::Table { cuts, q, n_actions } => {
                Box::new(TablePolicy { cuts: cuts.clone(), q: q.clone(), n_actions: *n_actions, dim })
            }
        }
    }
}

/// Axis action `k` in dimension `dim`: `+e_{k/2}` for even `k`, `−e_{k/2}` for odd.
pub fn axis_action(k: usize, dim: usize, out: &mut [f64]) {
    out[..dim].fill(0.0);
    out[k / 2] = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
}

/// The greedy action of row `q` (ties to the first, for a deterministic policy).
pub fn argmax(q: &[f64]) -> usize {
    q.iter().enumerate().fold(0, |best, (k, &v)| if v > q[best] { k } else { best })
}

/// The mean direction of an actor network's distribution.
pub struct ActorPolicy {
    pub normaliser: Normaliser,
    pub actor: Mlp,
    pub dist: Directions,
}

impl Policy for ActorPolicy {
    fn act(&self, obs: &[f64], dir: &mut [f64]) {
        self.act_batch(obs, obs.len(), dir, dir.len());
    }

    fn act_batch(&self, obs: &[f64], obs_dim: usize, dirs: &mut [f64], act_dim: usize) {
        assert_eq!(obs_dim, self.actor.n_in(), "observation of the wrong dimension for this model");
        let n = obs.len() / obs_dim;
        // One batched forward pass per call; the buffers are per call because
        // a Policy is shared between evaluator threads (Sync, no interior state).
        let mut x = obs.to_vec();
        self.normaliser.apply(&mut x);
        let mut ws = Workspace::default();
        let eta = self.actor.forward(&x, n, &mut ws);
        for (e, d) in eta.chunks_exact(act_dim).zip(dirs.chunks_exact_mut(act_dim)) {
            self.dist.mean_direction(e, d);
        }
    }
}

/// The generalised surfer's deterministic policy: surfing with the horizon
/// `τ*(G) = e^{μ(G)}` of its network.
pub struct SurferPolicy {
    pub normaliser: Normaliser,
    pub actor: Mlp,
    pub observable: Observable,
    pub dim: usize,
}

impl SurferPolicy {
    /// `log τ*` of every observation of `obs` (row-major) into `out`.
    pub fn log_tau(&self, obs: &[f64], out: &mut [f64]) {
        let od = self.actor.n_in();
        assert_eq!(obs.len(), od * out.len(), "observations of the wrong dimension for this model");
        let mut x = obs.to_vec();
        self.normaliser.apply(&mut x);
        out.copy_from_slice(self.actor.forward(&x, out.len(), &mut Workspace::default()));
    }

    /// The horizon `τ*` of one observation.
    pub fn tau(&self, obs: &[f64]) -> f64 {
        let mut a = [0.0];
        self.log_tau(obs, &mut a);
        horizon(a[0])
    }
}

impl Policy for SurferPolicy {
    fn act(&self, obs: &[f64], dir: &mut [f64]) {
        self.act_batch(obs, obs.len(), dir, dir.len());
    }

    fn act_batch(&self, obs: &[f64], obs_dim: usize, dirs: &mut [f64], act_dim: usize) {
        // Buffers per call, as for ActorPolicy: a Policy is shared between threads.
        let mut a = vec![0.0; obs.len() / obs_dim];
        self.log_tau(obs, &mut a);
        for ((&a, o), d) in a.iter().zip(obs.chunks_exact(obs_dim)).zip(dirs.chunks_exact_mut(act_dim)) {
            generalised_surfing_direction(a, o, self.observable, self.dim, d);
        }
    }
}

/// The greedy axis action of a Q-table.
pub struct TablePolicy {
    pub cuts: Vec<[f64; 2]>,
    pub q: Vec<f64>,
    pub n_actions: usize,
    pub dim: usize,
}

impl Policy for TablePolicy {
    fn act(&self, obs: &[f64], dir: &mut [f64]) {
        let s = tercile_state(&self.cuts, obs);
        let k = argmax(&self.q[s * self.n_actions..(s + 1) * self.n_actions]);
        axis_action(k, self.dim, dir);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_policy_takes_the_greedy_axis_action() {
        // State (bin 2, bin 0) = 6; its best action is 3 = −z.
        let mut q = vec![0.0; 9 * 4];
        q[6 * 4 + 3] = 1.0;
        let p = TablePolicy { cuts: vec![[-1.0, 1.0], [-1.0, 1.0]], q, n_actions: 4, dim: 2 };
        let mut d = [0.0; 2];
        p.act(&[5.0, -5.0], &mut d);
        assert_eq!(d, [0.0, -1.0]);
    }
}
