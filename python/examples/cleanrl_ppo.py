"""A CleanRL-style PPO (one file, continuous actions) on `rlflow.make_vec("TGV", N)`.

    pip install ./python torch
    python python/examples/cleanrl_ppo.py [--env TGV] [--num-envs 64] [--timesteps 400000] [--seed 0]

The structure of CleanRL's `ppo_continuous_action.py`: rollouts of
`num_steps` decisions from every swimmer, GAE, clipped surrogate with a
value loss and minibatch epochs. One change matters here: every rlflow
episode ends by its time limit (a truncation, never a termination), so the
value of the episode's final observation is bootstrapped into the last
reward instead of being cut to zero; the vector env runs with same-step
autoreset, which hands that observation over in `info["final_obs"]`.

The deterministic policy (the Gaussian's mean) is then scored by
`rlflow.evaluate`, exactly as `rlflow-cli eval` would score it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from torch import nn
from torch.distributions.normal import Normal

import rlflow


def layer(i: int, o: int, std: float = np.sqrt(2)) -> nn.Linear:
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.constant_(lin.bias, 0.0)
    return lin


class Agent(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.critic = nn.Sequential(layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, 1.0))
        self.actor_mean = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, act_dim, 0.01)
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="TGV")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--num-steps", type=int, default=80, help="decisions per swimmer per rollout")
    p.add_argument("--timesteps", type=int, default=400_000)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--minibatches", type=int, default=8)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--vf-coef", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=4000)
    a = p.parse_args()

    torch.manual_seed(a.seed)
    torch.set_num_threads(1)  # the swimmers use the cores
    envs = rlflow.make_vec(a.env, a.num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    n, od, ad = a.num_envs, envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    agent = Agent(od, ad)
    opt = torch.optim.Adam(agent.parameters(), lr=a.lr, eps=1e-5)

    T = a.num_steps
    obs_buf = torch.zeros(T, n, od)
    act_buf = torch.zeros(T, n, ad)
    logp_buf, rew_buf, val_buf = torch.zeros(T, n), torch.zeros(T, n), torch.zeros(T, n)
    done_buf = torch.zeros(T, n)  # the episode ended with the decision at t
    next_obs = torch.tensor(envs.reset(seed=a.seed)[0], dtype=torch.float32)
    updates = a.timesteps // (T * n)
    started = time.perf_counter()
    for update in range(updates):
        opt.param_groups[0]["lr"] = a.lr * (1.0 - update / updates)
        for t in range(T):
            obs_buf[t] = next_obs
            with torch.no_grad():
                action, logp, _, value = agent.act(next_obs)
            act_buf[t], logp_buf[t], val_buf[t] = action, logp, value.flatten()
            obs, reward, _, truncated, info = envs.step(action.numpy().astype(np.float64))
            reward = torch.tensor(reward, dtype=torch.float32)
            if truncated.any():
                # Bootstrap through the time limit from the final observation.
                final = torch.tensor(np.stack([info["final_obs"][i] for i in np.flatnonzero(truncated)]),
                                     dtype=torch.float32)
                with torch.no_grad():
                    reward[torch.from_numpy(truncated)] += a.gamma * agent.value(final).flatten()
            rew_buf[t] = reward
            done_buf[t] = torch.from_numpy(truncated).float()
            next_obs = torch.tensor(obs, dtype=torch.float32)
        # GAE. After a truncation the next observation is a new episode's
        # first, so the recursion stops there (its value is in the reward).
        with torch.no_grad():
            next_value = agent.value(next_obs).flatten()
        adv = torch.zeros(T, n)
        gae = torch.zeros(n)
        for t in reversed(range(T)):
            cont = 1.0 - done_buf[t]
            nv = next_value if t == T - 1 else val_buf[t + 1]
            delta = rew_buf[t] + a.gamma * nv * cont - val_buf[t]
            gae = delta + a.gamma * a.gae_lambda * cont * gae
            adv[t] = gae
        returns = adv + val_buf

        b_obs, b_act = obs_buf.reshape(-1, od), act_buf.reshape(-1, ad)
        b_logp, b_adv, b_ret = logp_buf.reshape(-1), adv.reshape(-1), returns.reshape(-1)
        size = T * n
        mb = size // a.minibatches
        for _ in range(a.epochs):
            perm = torch.randperm(size)
            for start in range(0, size, mb):
                idx = perm[start:start + mb]
                _, logp, ent, value = agent.act(b_obs[idx], b_act[idx])
                ratio = (logp - b_logp[idx]).exp()
                adv_mb = (b_adv[idx] - b_adv[idx].mean()) / (b_adv[idx].std() + 1e-8)
                pg = torch.max(-adv_mb * ratio, -adv_mb * ratio.clamp(1 - a.clip, 1 + a.clip)).mean()
                v_loss = 0.5 * ((value.flatten() - b_ret[idx]) ** 2).mean()
                loss = pg - a.ent_coef * ent.mean() + a.vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                opt.step()
    wall = time.perf_counter() - started

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return agent.actor_mean(torch.tensor(obs, dtype=torch.float32)).double().numpy()

    r = rlflow.evaluate(a.env, policy, a.eval_episodes, seed=0)
    decisions = envs.handle.decisions
    print(
        f"CleanRL-style PPO on {a.env}: {updates * T * n} decisions ({updates * T * n // decisions} episodes) "
        f"in {wall:.0f} s; Z/(vT) = {r.mean:.3f} ± {r.ci95:.3f} over {r.episodes} test episodes"
    )


if __name__ == "__main__":
    main()
