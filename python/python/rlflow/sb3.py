"""Stable-Baselines3 over the Rust vector environment.

`make_vec_env("TGV", n_envs=64)` is a drop-in for SB3's own
`make_vec_env("rlflow/TGV-v0", n_envs=64)`: the same spaces, episodes and
rewards, but the swimmers are stepped together in Rust (one call per vector
step, the interpreter released) instead of one Python environment each. SB3
is an optional dependency: importing this module without it raises an
`ImportError` that says what to install.

What SB3 expects, and how it is met: same-step autoreset, the last
observation of an episode in `infos[i]["terminal_observation"]`, and
`infos[i]["TimeLimit.truncated"]` when an episode is cut by its time limit,
which is how every rlflow episode ends, so that PPO, A2C and SAC bootstrap
from the value of that observation. Each finished episode also carries
`infos[i]["episode"] = {"r", "l", "t"}` (what SB3's `Monitor` writes, so
`ep_rew_mean` is logged) and its score `Z/(vT)` in `infos[i]["score"]`.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "rlflow.sb3 needs Stable-Baselines3: pip install stable-baselines3 "
        "(docs/python.md says how to get the CPU-only torch it brings)"
    ) from e

from gymnasium.vector import AutoresetMode

from .envs import FlowVecEnv

__all__ = ["RustVecEnv", "make_vec_env"]


class RustVecEnv(VecEnv):
    """A `FlowVecEnv` (same-step autoreset) behind SB3's `VecEnv` interface.

    Built by `make_vec_env`; `envs` is the underlying `FlowVecEnv`.
    Sub-environment `i` of a run seeded with `s` (SB3's `seed=s`, which
    calls `seed(s)`) is a `FlowEnv` reset with seed `s + i`, as with SB3's
    own vector envs.
    """

    def __init__(self, envs: FlowVecEnv) -> None:
        if envs.metadata["autoreset_mode"] != AutoresetMode.SAME_STEP:
            raise ValueError("RustVecEnv needs a FlowVecEnv with autoreset_mode=SAME_STEP")
        self.envs = envs
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._started = time.monotonic()

    def reset(self) -> np.ndarray:
        """Reset every sub-environment (with the seeds `seed` set, if any)."""
        seeds = list(self._seeds)
        obs, info = self.envs.reset(seed=None if all(s is None for s in seeds) else seeds)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{"episode_index": int(info["episode_index"][i])} for i in range(self.num_envs)]
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Keep the swimming directions for `step_wait`."""
        self._actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Swim one decision; finished episodes restart at once (their last
        observation and score in their infos)."""
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, rewards, terminated, truncated, info = self.envs.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        self._returns += rewards
        self._lengths += 1
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            now = time.monotonic() - self._started
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["score"] = float(info["final_info"]["score"][i])
                infos[i]["episode"] = {"r": float(self._returns[i]), "l": int(self._lengths[i]), "t": round(now, 6)}
            self._returns[dones] = 0.0
            self._lengths[dones] = 0
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.envs.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One RGB frame per sub-environment (with `render_mode="rgb_array"`)."""
        if self.envs.render_mode != "rgb_array":
            return [None] * self.num_envs
        frames = self.envs.render()
        assert frames is not None
        return list(frames)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The vector env's attribute, once per sub-environment asked for."""
        return [getattr(self.envs, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of the vector env (shared by every sub-environment)."""
        setattr(self.envs, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        """Call a method of the vector env once, its answer given per sub-environment."""
        answer = getattr(self.envs, method_name)(*method_args, **method_kwargs)
        return [answer] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """No sub-environment is wrapped."""
        return [False] * len(self._get_indices(indices))


def make_vec_env(
    env: str = "TGV",
    n_envs: int = 8,
    *,
    seed: int | None = None,
    render_mode: str | None = None,
    **kwargs: Any,
) -> RustVecEnv:
    """`n_envs` swimmers of `env` stepped together in Rust, as an SB3 `VecEnv`.

    `seed` seeds sub-environment `i` with `seed + i` at the first reset (as
    SB3's `make_vec_env` does); `kwargs` are `FlowVecEnv`'s (`data_dir`,
    `progress`, and environment overrides such as `decisions=100`).
    """
    envs = FlowVecEnv(env, n_envs, autoreset_mode=AutoresetMode.SAME_STEP, render_mode=render_mode, **kwargs)
    venv = RustVecEnv(envs)
    if seed is not None:
        venv.seed(seed)
    return venv
