"""SB3 PPO on the Rust vector env (`rlflow.sb3.make_vec_env`) against SB3's
own `make_vec_env("rlflow/TGV-v0")` (a DummyVecEnv of single Python
environments): decisions per second of the whole `learn()` and the score of
the trained policy, same seeds, same hyperparameters, alternating runs.

    pip install ./python stable-baselines3
    python3 bench/sb3_vecenv.py [--env TGV] [--n-envs 64] [--timesteps 200000] [--seeds 0 1 2]
        [--n-steps N] [--batch-size 256] [--n-epochs 10]

`--paper` sets SB3's PPO to the paper's PPO TGV hyperparameters instead
(100 environments, rollouts of 10 decisions, 5 minibatches of 200, 4
epochs, learning rate 1e-4): how an SB3 user would reproduce the paper's
learner on this env.

Prints the vector env's own stepping rate under SB3's interface (random
directions), then one line per training run and a summary: speed-up (median of the per-seed
ratios) and the paired score differences with their 95% CI. Both envs give
the same episodes for the same seeds and actions (python/tests/test_sb3.py),
so the learning may differ only through SB3's own non-determinism (none on
one CPU thread: the runs are repeatable).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

import rlflow
import rlflow.sb3


def run(kind: str, env: str, n_envs: int, timesteps: int, seed: int, eval_episodes: int, ppo: dict) -> dict:
    if kind == "rust":
        venv = rlflow.sb3.make_vec_env(env, n_envs, seed=seed, progress=None)
    else:
        venv = sb3_make_vec_env(f"rlflow/{env}-v0", n_envs=n_envs, seed=seed)
    decisions = rlflow.make(env, progress=None).handle.decisions
    kw = {"n_steps": max(decisions, 4096 // n_envs), "batch_size": 256, "learning_rate": 3e-4} | ppo
    model = PPO("MlpPolicy", venv, seed=seed, verbose=0, device="cpu", **kw)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    model.learn(total_timesteps=timesteps)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    venv.close()
    r = rlflow.evaluate(env, model, eval_episodes, seed=0)
    return {
        "kind": kind,
        "seed": seed,
        "timesteps": model.num_timesteps,
        "wall_s": wall,
        "cpu_s": cpu,
        "decisions_per_s": model.num_timesteps / wall,
        "decisions_per_cpu_s": model.num_timesteps / cpu,
        "score": r.mean,
        "ci95": r.ci95,
    }


def stepping(kind: str, env: str, n_envs: int, steps: int) -> float:
    """Decisions per CPU-second of the vector env alone under SB3's
    interface (random directions, no learner): what the env costs SB3."""
    if kind == "rust":
        venv = rlflow.sb3.make_vec_env(env, n_envs, seed=0, progress=None)
    else:
        venv = sb3_make_vec_env(f"rlflow/{env}-v0", n_envs=n_envs, seed=0)
    venv.reset()
    actions = np.random.default_rng(0).normal(size=(steps, n_envs, venv.action_space.shape[0])).astype(np.float32)
    cpu0 = time.process_time()
    for a in actions:
        venv.step(a)
    cpu = time.process_time() - cpu0
    venv.close()
    return steps * n_envs / cpu


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="TGV")
    p.add_argument("--n-envs", type=int, default=64)
    p.add_argument("--timesteps", type=int, default=200_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--eval-episodes", type=int, default=4000)
    p.add_argument("--n-steps", type=int, help="decisions per env per rollout (default: max(T, 4096 / n_envs))")
    p.add_argument("--batch-size", type=int, help="SB3's minibatch size (default 256)")
    p.add_argument("--n-epochs", type=int, help="SB3's epochs per update (default SB3's, 10)")
    p.add_argument("--learning-rate", type=float, help="default 3e-4")
    p.add_argument("--paper", action="store_true", help="the paper's PPO TGV hyperparameters (see the module doc)")
    a = p.parse_args()
    if a.paper:
        a.n_envs = 100
        ppo = {"n_steps": 10, "batch_size": 200, "n_epochs": 4, "learning_rate": 1e-4}
    else:
        ppo = {}
    for key, value in [("n_steps", a.n_steps), ("batch_size", a.batch_size), ("n_epochs", a.n_epochs),
                       ("learning_rate", a.learning_rate)]:
        if value is not None:
            ppo[key] = value
    torch.set_num_threads(1)  # one thread for torch: the small networks gain nothing from more
    for kind in ("rust", "dummy", "rust", "dummy"):
        rate = stepping(kind, a.env, a.n_envs, 2000)
        print(json.dumps({"kind": kind, "stepping_decisions_per_cpu_s": rate}), flush=True)
    rows = []
    for seed in a.seeds:
        # Alternate the two kinds so that the machine's load falls on both.
        for kind in ("rust", "dummy") if seed % 2 == 0 else ("dummy", "rust"):
            r = run(kind, a.env, a.n_envs, a.timesteps, seed, a.eval_episodes, ppo)
            print(json.dumps(r), flush=True)
            rows.append(r)
    by = {(r["kind"], r["seed"]): r for r in rows}
    ratios = [by["rust", s]["decisions_per_cpu_s"] / by["dummy", s]["decisions_per_cpu_s"] for s in a.seeds]
    diffs = np.array([by["rust", s]["score"] - by["dummy", s]["score"] for s in a.seeds])
    half = 1.96 * diffs.std(ddof=1) / np.sqrt(len(diffs)) if len(diffs) > 1 else float("nan")
    print(
        json.dumps(
            {
                "env": a.env,
                "n_envs": a.n_envs,
                "ppo": ppo,
                "timesteps": a.timesteps,
                "speedup_per_cpu_s_median": statistics.median(ratios),
                "speedups": ratios,
                "score_diff_mean": float(diffs.mean()),
                "score_diff_ci95": float(half),
            }
        )
    )


if __name__ == "__main__":
    main()
