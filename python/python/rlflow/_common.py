"""What every public function of the package needs: env handles, seeds, arrays."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping
from typing import Any, Union

import numpy as np

from . import _rlflow

#: Largest seed plus one: seeds are unsigned 64-bit integers in the core.
SEED_LIMIT = 2**64

PathLike = Union[str, "os.PathLike[str]"]
Progress = Callable[[str], Any]


def print_progress(line: str) -> None:
    """The default progress display: one line on stderr per report."""
    print(f"rlflow: {line}", file=sys.stderr, flush=True)


def handle_of(env: Any) -> _rlflow.EnvHandle | None:
    """The `EnvHandle` of an rlflow environment (wrapped by Gymnasium or not)."""
    if isinstance(env, _rlflow.EnvHandle):
        return env
    for obj in (env, getattr(env, "unwrapped", None)):
        handle = getattr(obj, "handle", None)
        if isinstance(handle, _rlflow.EnvHandle):
            return handle
    return None


def env_handle(
    env: Any,
    overrides: Mapping[str, Any],
    data_dir: PathLike | None = None,
    progress: Progress | None = print_progress,
) -> _rlflow.EnvHandle:
    """The `EnvHandle` for an env name with overrides, or the handle of an
    rlflow environment (which then takes no overrides)."""
    handle = handle_of(env)
    if handle is not None:
        if overrides:
            raise TypeError(
                f"overrides {sorted(overrides)} given with an environment object; "
                "pass an env name to override its parameters"
            )
        return handle
    if not isinstance(env, str):
        raise TypeError(f"env={env!r}: expected an env name (one of rlflow.ENV_NAMES) or an rlflow environment")
    return _rlflow.EnvHandle(
        env,
        dict(overrides),
        None if data_dir is None else os.fspath(data_dir),
        progress,
    )


def check_seed(seed: Any, what: str = "seed") -> int:
    """`seed` as a core seed (0 ≤ seed < 2^64), or a ValueError naming it."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{what}={seed!r}: expected an integer")
    seed = int(seed)
    if not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"{what}={seed}: expected 0 ≤ {what} < 2^64")
    return seed


def as_directions(action: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """`action` as a C-contiguous float64 array of `shape`, or an exception
    naming it (wrong type or shape). Finiteness is checked by the core."""
    try:
        a = np.asarray(action)
        if a.dtype.kind not in "iuf":
            raise TypeError(f"dtype {a.dtype}")
        a = a.astype(np.float64, copy=False)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{what} {action!r} is not an array of numbers ({e})") from None
    if a.shape != shape:
        raise ValueError(f"{what} of shape {a.shape}: expected {shape} (a swimming direction per agent: x, z in 2D; x, y, z in 3D)")
    return np.ascontiguousarray(a)
