"""Scores as the paper reports them: the evaluator of `rlflow-cli eval`."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from . import _rlflow
from ._common import PathLike, Progress, check_seed, env_handle, print_progress

#: Episodes `rlflow-cli eval` runs by default (the paper's reference scores).
DEFAULT_EPISODES = 4000


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """A policy's score `Z/(vT)`: mean and 95% CI half-width over `episodes`
    episodes (`scores` in episode order), as `rlflow-cli eval --json` reports."""

    env: str
    split: str
    episodes: int
    seed: int
    mean: float
    ci95: float
    scores: np.ndarray = dataclasses.field(repr=False)

    def __getitem__(self, key: str) -> Any:
        """`result["mean"]`, as for the CLI's JSON document."""
        return getattr(self, key)


def _batch_callable(policy: Any) -> Any:
    """A baseline or a model as is; anything else as `f(obs (n, obs_dim)) ->
    (n, dim)` float64: a callable, or an object with `predict` (such as a
    Stable-Baselines3 model, asked for its deterministic action).

    The evaluator's threads call a Python policy one at a time. The GIL alone
    does not serialise them: native code inside the policy (torch) releases
    it, and a policy may keep the batch in flight on itself — SB3's keeps
    its action distribution on the policy object, so two batches evaluated
    at once could swap their actions. Stepping the swimmers stays parallel.
    """
    if isinstance(policy, (_rlflow.Baseline, _rlflow.Model)):
        return policy
    if callable(policy):
        fn: Callable[[np.ndarray], Any] = policy
    elif callable(getattr(policy, "predict", None)):
        def fn(obs: np.ndarray) -> Any:
            return policy.predict(obs, deterministic=True)
    else:
        raise TypeError(f"policy {policy!r} is neither callable nor has a predict method")
    one_at_a_time = threading.Lock()

    def batch(obs: np.ndarray) -> np.ndarray:
        with one_at_a_time:
            out = fn(obs)
            if isinstance(out, tuple):  # (actions, state), as SB3's predict answers
                out = out[0]
            return np.ascontiguousarray(out, dtype=np.float64)

    return batch


def _eval_handle(env: Any, overrides: dict[str, Any], data_dir: PathLike | None, progress: Progress | None):
    # Like `rlflow-cli eval`, a named env is judged on the test part of an
    # unsteady record unless told otherwise.
    if isinstance(env, str):
        overrides = {"split": "test", **overrides}
    return env_handle(env, overrides, data_dir, progress)


def evaluate(
    env: Any,
    policy: Any,
    episodes: int = DEFAULT_EPISODES,
    seed: int = 0,
    *,
    data_dir: PathLike | None = None,
    progress: Progress | None = print_progress,
    **overrides: Any,
) -> EvalResult:
    """Score `policy` in `env` over `episodes` episodes from `seed`, exactly
    as `rlflow-cli eval POLICY ENV --episodes N --seed S` does.

    `env` is a name (then with keyword overrides; the split defaults to
    `test`, as in the CLI) or an rlflow environment (its own config, split
    included). `policy` is a baseline from `rlflow.policies`, a model from
    `rlflow.load_model`, or any callable on a batch of observations
    `(n, obs_dim)` returning directions `(n, dim)` (or an object with
    `predict`, such as a Stable-Baselines3 model). Baselines and models run
    entirely in Rust on every core; a Python policy is called once per batch
    of 64 episodes and decision.
    """
    if (
        isinstance(episodes, bool)
        or not isinstance(episodes, (int, np.integer))
        or not 1 <= episodes <= _rlflow.MAX_EVAL_EPISODES
    ):
        raise ValueError(f"episodes={episodes!r}: expected an integer in [1, {_rlflow.MAX_EVAL_EPISODES}]")
    handle = _eval_handle(env, overrides, data_dir, progress)
    seed = check_seed(seed)
    mean, ci95, scores = _rlflow.evaluate(handle, _batch_callable(policy), int(episodes), seed)
    return EvalResult(handle.name, handle.split, int(episodes), seed, mean, ci95, scores)


def trajectory(
    env: Any,
    policy: Any,
    seed: int = 0,
    episode: int = 0,
    *,
    data_dir: PathLike | None = None,
    progress: Progress | None = print_progress,
    **overrides: Any,
) -> dict[str, Any]:
    """Episode `episode` of the evaluator's `seed`, decision by decision, run
    in Rust: `positions` (decisions + 1, dim; unwrapped), `times`,
    `observations` (decisions + 1, obs_dim), `actions`, `rewards`, `score`.
    The environment is taken as by `evaluate` (a name is on the test split)."""
    handle = _eval_handle(env, overrides, data_dir, progress)
    return _rlflow.trajectory(handle, _batch_callable(policy), check_seed(seed), check_seed(episode, "episode"))
