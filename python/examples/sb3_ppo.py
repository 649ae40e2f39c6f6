"""Stable-Baselines3 PPO on `rlflow.make_vec("TGV", N)`, scored by rlflow's evaluator.

    pip install ./python stable-baselines3      # SB3 brings torch
    python python/examples/sb3_ppo.py [--env TGV] [--num-envs 16] [--timesteps 400000] [--seed 0]

`rlflow.sb3.make_vec_env` gives SB3 its own vector-env interface over the
Rust vector env: the swimmers are stepped together in Rust, the final
observation of each episode is passed as `terminal_observation` and the time
limit marked as `TimeLimit.truncated`, so that PPO bootstraps through it.

At the end the deterministic policy (SB3's `predict(..., deterministic=True)`)
is scored by `rlflow.evaluate`, as `rlflow-cli eval` would score it.
"""

from __future__ import annotations

import argparse
import time

import torch
from stable_baselines3 import PPO

import rlflow
import rlflow.sb3


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="TGV")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--timesteps", type=int, default=400_000, help="decisions in all, over every swimmer")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=4000)
    a = p.parse_args()

    torch.set_num_threads(1)  # small networks: one thread is fastest, and the swimmers use the cores
    venv = rlflow.sb3.make_vec_env(a.env, a.num_envs, seed=a.seed)
    decisions = venv.envs.handle.decisions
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
