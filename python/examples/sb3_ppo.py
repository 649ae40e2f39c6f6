"""Stable-Baselines3 PPO on `rlflow.make_vec("TGV", N)`, scored by rlflow's evaluator.

    pip install ./python stable-baselines3      # SB3 brings torch
    python python/examples/sb3_ppo.py [--env TGV] [--num-envs 16] [--timesteps 400000] [--seed 0]

SB3 has its own vector-env interface, so `SB3VecEnv` below adapts a
`FlowVecEnv` to it (about forty lines): SB3 expects same-step autoreset with
the last observation of an episode in `infos[i]["terminal_observation"]` and
`infos[i]["TimeLimit.truncated"]` set when an episode is cut by its time limit,
which is how every rlflow episode ends, so that PPO bootstraps from the value
of that observation. The swimmers are still stepped together in Rust.

At the end the deterministic policy (SB3's `predict(..., deterministic=True)`)
is scored by `rlflow.evaluate`, as `rlflow-cli eval` would score it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

import rlflow


class SB3VecEnv(VecEnv):
    """A `FlowVecEnv` (same-step autoreset) behind SB3's `VecEnv` interface."""

    def __init__(self, envs: rlflow.FlowVecEnv):
        assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        self.envs = envs
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self):
        obs, _ = self.envs.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.envs.step(self._actions)
        dones = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["score"] = float(info["final_info"]["score"][i])
        return obs, rewards.astype(np.float32), dones, infos

    def seed(self, seed=None):
        self._seed = seed
        return [seed]

    def close(self):
        self.envs.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.envs, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        setattr(self.envs, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self.envs, method_name)(*args, **kwargs)] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="TGV")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--timesteps", type=int, default=400_000, help="decisions in all, over every swimmer")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=4000)
    a = p.parse_args()

    torch.set_num_threads(1)  # small networks: one thread is fastest, and the swimmers use the cores
    envs = rlflow.make_vec(a.env, a.num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    venv = SB3VecEnv(envs)
    venv.seed(a.seed)
    decisions = envs.handle.decisions
    # One rollout holds a few whole episodes of every swimmer.
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=4 * decisions,
        batch_size=256,
        gamma=0.99,
        learning_rate=3e-4,
        seed=a.seed,
        verbose=0,
        device="cpu",
    )
    started = time.perf_counter()
    model.learn(total_timesteps=a.timesteps)
    wall = time.perf_counter() - started
    r = rlflow.evaluate(a.env, model, a.eval_episodes, seed=0)
    naive = rlflow.evaluate(a.env, rlflow.policies.naive(env=a.env), a.eval_episodes, seed=0)
    print(
        f"SB3 PPO on {a.env}: {a.timesteps} decisions ({a.timesteps // decisions} episodes) "
        f"in {wall:.0f} s; Z/(vT) = {r.mean:.3f} ± {r.ci95:.3f} over {r.episodes} test episodes "
        f"(naive {naive.mean:.3f} ± {naive.ci95:.3f})"
    )


if __name__ == "__main__":
    main()
