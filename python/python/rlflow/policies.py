"""The paper's analytic baselines as callables from observations to directions.

Each is a core policy object: called on one observation `(obs_dim,)` or a
batch `(n, obs_dim)` it returns unit directions `(dim,)` or `(n, dim)`,
float64, computed exactly as in the evaluator. A policy reads the velocity
gradient from the observation, so it must know which observable it gets:
give `env=` (a name or an rlflow environment) or `observable=`; without
either it is inferred from the observation's length, which works for TGV
(2 numbers) and for the full gradient (4 or 9) but not for a length of 3
(ABC's vorticity or TURB's triple). `rlflow.evaluate` binds a policy to the
environment it evaluates in.

- `naive()`: swim straight up, `p = ẑ`.
- `surfing(tau)`: `p ∝ expm(τ G)ᵀ ẑ` with `G` the observed gradient
  (Monthiller et al. 2022); with `env=` and no `tau`, that env's τ*
  (TGV 2.0, ABC 0.72, TURB 0.23).
- `surfing_discrete(tau)`: the surfing direction snapped to the nearest axis
  (±x, ±z; in 3D also ±y), the actions of Q-learning.
"""

from __future__ import annotations

from typing import Any

from ._common import handle_of
from ._rlflow import Baseline

__all__ = ["Baseline", "naive", "surfing", "surfing_discrete"]


def _env(env: Any) -> Any:
    handle = handle_of(env)
    return handle if handle is not None else env


def naive(*, env: Any = None, observable: str | None = None) -> Baseline:
    """Swim straight up (`+z`), whatever is observed."""
    return Baseline("naive", None, _env(env), observable)


def surfing(tau: float | None = None, *, env: Any = None, observable: str | None = None) -> Baseline:
    """Surfing with parameter `tau` (default: `env`'s τ*)."""
    return Baseline("surf", tau, _env(env), observable)


def surfing_discrete(tau: float | None = None, *, env: Any = None, observable: str | None = None) -> Baseline:
    """Surfing snapped to the nearest axis direction."""
    return Baseline("surf-discrete", tau, _env(env), observable)
