"""Decisions per second from Python against the same stepping in Rust.

    python python/bench/bench_vec.py [--env TGV] [--num-envs 1000] [--steps 300] [--rounds 5] [--json]

Three figures, measured in one run and interleaved round by round so that a
noisy machine weighs on all of them alike:

- rust: core's vector environments (the chunks a `make_vec` env uses, on the
  same rayon threads) stepped with uniform random directions, no Python in
  the loop (`rlflow._rlflow.bench_core`);
- vector: `rlflow.make_vec(ENV, N)` stepped from a Python loop with random
  directions drawn by numpy, autoreset included;
- single: one `rlflow.make(ENV)` stepped from a Python loop, reset at each
  episode's end;
- evaluate: `rlflow.evaluate(ENV, surfing, 4000)`, the evaluator of
  `rlflow-cli eval` (policy and stepping in Rust, batches of 64 episodes).

The binding's cost is `1 - vector / rust`. Threads: `RAYON_NUM_THREADS`
(default: every core). Each figure is the median over rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

import rlflow
from rlflow import _rlflow


def rust_rate(handle, n: int, steps: int, seed: int) -> float:
    return n * steps / _rlflow.bench_core(handle, n, steps, seed)


def vector_rate(envs: rlflow.FlowVecEnv, steps: int, rng: np.random.Generator) -> float:
    n, dim = envs.num_envs, envs.handle.dim
    envs.reset(seed=int(rng.integers(1 << 32)))
    restarts = 0
    started = time.perf_counter()
    for _ in range(steps):
        info = envs.step(rng.uniform(-1.0, 1.0, (n, dim)))[-1]
        # A next-step autoreset step restarts episodes instead of deciding.
        restarts += "episode_index" in info
    return n * (steps - restarts) / (time.perf_counter() - started)


def single_rate(env: rlflow.FlowEnv, steps: int, rng: np.random.Generator) -> float:
    dim = env.handle.dim
    env.reset(seed=int(rng.integers(1 << 32)))
    started = time.perf_counter()
    for _ in range(steps):
        _, _, _, truncated, _ = env.step(rng.uniform(-1.0, 1.0, dim))
        if truncated:
            env.reset()
    return steps / (time.perf_counter() - started)


def evaluate_rate(env: str, episodes: int) -> float:
    handle = rlflow.make(env).handle
    started = time.perf_counter()
    rlflow.evaluate(env, rlflow.policies.surfing(env=env), episodes, seed=0)
    return episodes * handle.decisions / (time.perf_counter() - started)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="TGV")
    p.add_argument("--num-envs", type=int, default=1000)
    p.add_argument("--steps", type=int, default=300, help="vector steps per round")
    p.add_argument("--single-steps", type=int, default=20000, help="single-env steps per round")
    p.add_argument("--eval-episodes", type=int, default=4000)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()

    envs = rlflow.make_vec(a.env, a.num_envs)
    env = rlflow.make(a.env)
    rng = np.random.default_rng(0)
    # Warm up: page in code and data, start rayon's threads.
    rust_rate(envs.handle, a.num_envs, 10, 0)
    vector_rate(envs, 10, rng)
    single_rate(env, 100, rng)

    rounds: dict[str, list[float]] = {"rust": [], "vector": [], "single": [], "evaluate": []}
    for r in range(a.rounds):
        rounds["rust"].append(rust_rate(envs.handle, a.num_envs, a.steps, r))
        rounds["vector"].append(vector_rate(envs, a.steps, rng))
        rounds["single"].append(single_rate(env, a.single_steps, rng))
        rounds["evaluate"].append(evaluate_rate(a.env, a.eval_episodes))
    med = {k: statistics.median(v) for k, v in rounds.items()}
    doc = {
        "env": envs.handle.name,
        "num_envs": a.num_envs,
        "substeps_per_decision": round(envs.handle.decision_interval / envs.handle.dt),
        "threads": int(os.environ.get("RAYON_NUM_THREADS") or os.cpu_count() or 1),
        "chunks": envs._sim.chunks,
        "rounds": a.rounds,
        "rust_decisions_per_s": med["rust"],
        "vector_decisions_per_s": med["vector"],
        "single_decisions_per_s": med["single"],
        "evaluate_decisions_per_s": med["evaluate"],
        "binding_overhead": 1.0 - med["vector"] / med["rust"],
        "all_rounds": rounds,
    }
    if a.json:
        print(json.dumps(doc))
        return
    print(f"{doc['env']}, {a.num_envs} agents, {doc['threads']} threads ({doc['chunks']} chunks), "
          f"median of {a.rounds} rounds")
    print(f"  rust   (core VecEnv, no Python)   {med['rust']:>12,.0f} decisions/s")
    print(f"  vector (make_vec, Python loop)     {med['vector']:>12,.0f} decisions/s"
          f"   binding overhead {100 * doc['binding_overhead']:.1f}%")
    print(f"  single (make, Python loop)         {med['single']:>12,.0f} decisions/s")
    print(f"  evaluate (surfing, {a.eval_episodes} episodes)    {med['evaluate']:>12,.0f} decisions/s")


if __name__ == "__main__":
    main()
