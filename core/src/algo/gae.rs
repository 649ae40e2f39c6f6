//! Generalised advantage estimation (Schulman et al. 2016) over a
//! fixed-length segment of a vectorised rollout.
//!
//! Layout: step-major, `[t * n_envs + env]`. An episode that ends inside the
//! segment ended by the clock (its length is fixed and the agent does not
//! observe time), so it is a *truncation*: its last TD error bootstraps from
//! the value of the observation it ended in, and the advantage recursion is
//! cut there so the next episode's rewards do not leak into it. At the end of
//! the segment the recursion bootstraps from the value of the current
//! observation, as if the segment went on.

/// One segment's data for [`gae`].
#[derive(Debug, Clone, Copy)]
pub struct Segment<'a> {
    pub n_envs: usize,
    pub rewards: &'a [f64],
    /// `V(o_t)` for every step.
    pub values: &'a [f64],
    /// Whether the episode ended with the action of step `t`.
    pub dones: &'a [bool],
    /// For ended episodes: `V(o_terminal)`; ignored elsewhere.
    pub terminal_values: &'a [f64],
    /// `V(o_T)`: the value of each agent's observation after the last step.
    pub last_values: &'a [f64],
}

/// Advantages and returns (`advantage + value`) of `seg`, written into the two outputs.
pub fn gae(seg: &Segment<'_>, gamma: f64, lambda: f64, advantages: &mut [f64], returns: &mut [f64]) {
    let n = seg.n_envs;
    let len = seg.rewards.len();
    assert!(
        len.is_multiple_of(n)
            && seg.values.len() == len
            && seg.dones.len() == len
            && seg.terminal_values.len() == len
            && seg.last_values.len() == n
            && advantages.len() == len
            && returns.len() == len,
        "gae: inconsistent segment lengths"
    );
    let steps = len / n;
    for env in 0..n {
        let mut running = 0.0;
        for t in (0..steps).rev() {
            let k = t * n + env;
            let (next_value, carry) = if seg.dones[k] {
                (seg.terminal_values[k], 0.0)
            } else if t + 1 == steps {
                (seg.last_values[env], 1.0)
            } else {
                (seg.values[k + n], 1.0)
            };
            let delta = seg.rewards[k] + gamma * next_value - seg.values[k];
            running = delta + gamma * lambda * carry * running;
            advantages[k] = running;
            returns[k] = running + seg.values[k];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_hand_computed_segment() {
        // One agent, 3 steps, its episode ends after step 1 (index 1).
        // γ = 0.5, λ = 0.5:
        //   δ2 = r2 + γ V_last − V2  = 1 + 0.5·4 − 2   = 1
        //   δ1 = r1 + γ V_term − V1  = 2 + 0.5·6 − 1   = 4     (truncated: bootstrap, cut)
        //   δ0 = r0 + γ V1 − V0      = 0 + 0.5·1 − 3   = −2.5
        //   A2 = 1, A1 = 4, A0 = −2.5 + 0.25·4 = −1.5
        let (r, v, d, tv, last) = ([0.0, 2.0, 1.0], [3.0, 1.0, 2.0], [false, true, false], [0.0, 6.0, 0.0], [4.0]);
        let seg = Segment { n_envs: 1, rewards: &r, values: &v, dones: &d, terminal_values: &tv, last_values: &last };
        let (mut a, mut ret) = ([0.0; 3], [0.0; 3]);
        gae(&seg, 0.5, 0.5, &mut a, &mut ret);
        assert_eq!(a, [-1.5, 4.0, 1.0]);
        assert_eq!(ret, [1.5, 5.0, 3.0]);
    }

    #[test]
    fn lambda_one_without_ends_is_the_discounted_return_minus_the_value() {
        // Two interleaved agents; agent 1 has different rewards.
        let gamma: f64 = 0.9;
        let r = [1.0, 0.0, 2.0, 1.0, 3.0, 0.0];
        let v = [0.5, 0.1, 0.2, 0.3, 0.4, 0.6];
        let d = [false; 6];
        let last = [10.0, 20.0];
        let seg =
            Segment { n_envs: 2, rewards: &r, values: &v, dones: &d, terminal_values: &[0.0; 6], last_values: &last };
        let (mut a, mut ret) = ([0.0; 6], [0.0; 6]);
        gae(&seg, gamma, 1.0, &mut a, &mut ret);
        let g0 = 1.0 + gamma * 2.0 + gamma.powi(2) * 3.0 + gamma.powi(3) * 10.0;
        let g1 = 0.0 + gamma * 1.0 + gamma.powi(2) * 0.0 + gamma.powi(3) * 20.0;
        assert!((ret[0] - g0).abs() < 1e-12 && (ret[1] - g1).abs() < 1e-12);
        assert!((a[0] - (g0 - 0.5)).abs() < 1e-12);
    }
}
