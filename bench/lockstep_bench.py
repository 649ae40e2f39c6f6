#!/usr/bin/env python3
"""Seeds in lockstep against one seed alone, whole `rlflow-cli train` processes.

For each cell, runs `train ALGO ENV --seeds 0-(N-1)` and `--seed 0` at two
budgets, the kinds alternating, and reports the steady-state decisions per
CPU-second per seed: (decisions at the larger budget - at the smaller) x
seeds / (CPU-seconds of the larger run - of the smaller), CPU-seconds being
the process's user + system time (`cpu_s` of its JSON). Every seed's score
is also checked against its run alone (`eval_mean`, bit for bit) for seed 0.

    python3 bench/lockstep_bench.py target/release/rlflow-cli [N] [CELL ...]

A CELL is ALGO:ENV:EPISODES_SMALL:EPISODES_LARGE (default: the list below).
"""
import json
import subprocess
import sys

CLI = sys.argv[1]
N = int(sys.argv[2]) if len(sys.argv) > 2 else 10
CELLS = sys.argv[3:] or [
    "a2c:TGV:1000:4000",
    "a2c:ABC:200:800",
    "a2c:TURB:60:240",
    "ql:TGV:1000:4000",
    "ql:TURB:100:400",
    "ppo:ABC:600:2400",
]


def train(algo, env, episodes, seeds):
    args = [CLI, "train", algo, env, "--episodes", str(episodes), "--eval-episodes", "1",
            "--best", "curve_peak", "--json"]
    args += ["--seeds", f"0-{seeds - 1}"] if seeds > 1 else ["--seed", "0"]
    out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
    docs = [json.loads(line) for line in out.splitlines()]
    return docs


def decisions_per_episode(env):
    out = subprocess.run([CLI, "flow", "list", "--json"], check=True, capture_output=True, text=True).stdout
    for e in json.loads(out)["envs"]:
        if e["env"] == env:
            return e["decisions"]
    raise SystemExit(f"no {env} in flow list")


host = None
print(f"| cell | one seed alone | {N} seeds in lockstep, per seed | ratio | seed 0 bit-identical |")
print("|---|---|---|---|---|")
for cell in CELLS:
    algo, env, small, large = cell.split(":")
    small, large = int(small), int(large)
    per_episode = decisions_per_episode(env)
    rates = {}
    same = True
    for seeds in (1, N):
        a = train(algo, env, small, seeds)
        b = train(algo, env, large, seeds)
        host = b[0]["host"]
        rates[seeds] = (large - small) * per_episode * seeds / (b[0]["cpu_s"] - a[0]["cpu_s"])
        if seeds == 1:
            alone = b[0]["eval_mean"]
        else:
            same = b[0]["eval_mean"] == alone
    print(f"| {algo.upper()} {env} ({small}→{large} episodes) | {rates[1]:,.0f} | {rates[N]:,.0f} | "
          f"{rates[N] / rates[1]:.2f}× | {'yes' if same else 'NO'} |", flush=True)
print(f"\nhost: {host}")
