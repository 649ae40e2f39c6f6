"""The model zoo: the best agents of a results bundle, by name.

A results bundle is the directory `rlflow-cli export` writes (its manifest
`bundle.json`, and per job a saved model and a curve; docs/contract.md,
"Results bundles"). The zoo is the bundle in `$RLFLOW_ZOO`, else the
`docs/results` of the rlflow checkout this runs in, so that on a fresh clone

    policy = rlflow.zoo.load("ppo", "ABC")
    rlflow.evaluate("ABC", policy, episodes=4000, seed=0)

scores the paper protocol's best PPO agent with no training. Names are those
of `rlflow-cli eval zoo:ALGO/ENV[/seedN]` and `rlflow-cli zoo list`, and the
same cell and seed are picked: the paper variant's experiment with the
largest budget, and in it the seed with the highest evaluation.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .models import Model, load_model

__all__ = ["ZOO_ENV", "Agent", "agents", "load", "zoo_dir"]

ZOO_ENV = "RLFLOW_ZOO"
"""The environment variable that names the zoo's bundle directory."""

_MANIFEST = "bundle.json"
_FORMAT = 1


@dataclass(frozen=True)
class Agent:
    """One seed of a zoo cell: its score and where its model is."""

    algo: str
    env: str
    seed: int
    eval_mean: float
    eval_ci95: float | None
    episodes: int
    model_path: Path


def zoo_dir() -> Path:
    """The zoo's bundle directory: `$RLFLOW_ZOO`, else `docs/results` of the
    checkout found from the current directory upwards."""
    explicit = os.environ.get(ZOO_ENV)
    if explicit:
        return Path(explicit)
    for d in [Path.cwd(), *Path.cwd().parents]:
        if (d / "docs" / "results" / _MANIFEST).is_file():
            return d / "docs" / "results"
    raise FileNotFoundError(f"no zoo found: set {ZOO_ENV} to a bundle directory, or run inside an rlflow checkout")


def _manifest(directory: Path) -> dict[str, Any]:
    path = directory / _MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not an rlflow bundle manifest: {e}") from e
    if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT:
        raise ValueError(f"{path}: not a bundle of format {_FORMAT}")
    return manifest


def _cells(manifest: dict[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    for e in manifest["experiments"]:
        spec = e["spec"]
        if spec.get("variant", "paper") != "paper" or not e["jobs"]:
            continue
        key = (spec["algo"], spec["env"])
        old = cells.get(key)
        if old is None or (spec.get("episodes") or 0) >= (old["spec"].get("episodes") or 0):
            cells[key] = e
    return cells


def agents() -> list[Agent]:
    """The best seed of every zoo cell, as `rlflow-cli zoo list` lists them."""
    directory = zoo_dir()
    out = []
    for (algo, env), e in sorted(_cells(_manifest(directory)).items()):
        best = max(e["jobs"], key=lambda j: j["eval_mean"])
        out.append(_agent(directory, algo, env, e, best))
    return out


def _agent(directory: Path, algo: str, env: str, e: dict[str, Any], job: dict[str, Any]) -> Agent:
    return Agent(
        algo=algo,
        env=env,
        seed=int(job["seed"]),
        eval_mean=float(job["eval_mean"]),
        eval_ci95=job.get("eval_ci95"),
        episodes=int(e["spec"].get("episodes") or 0),
        model_path=directory / job["model"],
    )


def load(algo: str, env: str, seed: int | None = None) -> Model:
    """The saved model of the zoo's `algo` `env` cell: its best seed, or
    `seed`. The model is checked against the sha256 in the manifest; it is
    a policy that `rlflow.evaluate` and Gymnasium loops take (`model(obs)`)."""
    directory = zoo_dir()
    cells = _cells(_manifest(directory))
    key = (algo.lower(), env.upper())
    if key not in cells:
        have = ", ".join(f"{a}/{e}" for a, e in sorted(cells))
        raise KeyError(f"the zoo ({directory}) has no {algo} {env} agent (it has: {have})")
    e = cells[key]
    if seed is None:
        job = max(e["jobs"], key=lambda j: j["eval_mean"])
    else:
        matching = [j for j in e["jobs"] if j["seed"] == seed and j.get("config", 0) == 0]
        if not matching:
            seeds = sorted(j["seed"] for j in e["jobs"])
            raise KeyError(f"the zoo's {algo} {env} cell has no seed {seed} (it has {seeds})")
        job = matching[0]
    path = directory / job["model"]
    if hashlib.sha256(path.read_bytes()).hexdigest() != job["model_sha256"]:
        raise ValueError(f"{path} does not match its sha256 in the manifest (corrupted or changed)")
    return load_model(path)
