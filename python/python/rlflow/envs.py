"""The Gymnasium environments: one swimmer (`FlowEnv`) and many stepped
together in Rust (`FlowVecEnv`).

Observation: the paper's local observable of the velocity gradient, float64
(TGV: (∂x u_x, ∂z u_x); ABC: the vorticity (ω_x, ω_y, ω_z); TURB:
(∂x u_x, ∂x u_z, ∂z u_x)). Action: a swimming direction, `Box(-1, 1, (dim,))`
with dim = 2 for (x, z) in TGV and TURB and 3 for (x, y, z) in ABC; the
environment swims along `a/|a|` at the preset speed, so only the direction
counts (an angle θ in the (x, z) plane is the action (cos θ, sin θ); the zero
vector means "do not swim"). Reward: the z-displacement during the decision.
Episodes end only at their time limit, which is a truncation
(`terminated` is always False); the final info holds the episode's score
`Z/(vT)`.

Rendering: `render_mode="rgb_array"` makes `render()` return a frame (one
period of the flow's x–z plane around the swimmer, coloured by vorticity,
with its trajectory and swimming direction; see `rlflow._render`);
`"human"` shows the frames in a matplotlib window as the episode runs. A
vector env's `render()` gives one frame per sub-environment.

Seeding: `reset(seed=s)` starts episode 0 of seed `s`, and every later
`reset()` the next episode of that seed; episode `k` of seed `s` is exactly
the evaluator's episode `k` of seed `s` (`rlflow.evaluate`, `rlflow-cli
eval --seed s`), and `reset(seed=s, options={"episode": k})` goes to it
directly. A vector env's sub-environment `i` reset with seed `s` is a
`FlowEnv` reset with seed `s + i`, so `make_vec(ENV, n)` gives exactly what
`gymnasium.vector.SyncVectorEnv([lambda: make(ENV)] * n)` gives, only faster.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _render, _rlflow
from ._common import PathLike, Progress, as_directions, check_seed, env_handle, print_progress

#: Environment names, as the CLI and the server spell them.
ENV_NAMES: tuple[str, ...] = tuple(_rlflow.ENV_NAMES)

#: Options that `FlowEnv.reset` understands.
_RESET_OPTIONS = {"episode"}


def _spaces(handle: _rlflow.EnvHandle) -> tuple[spaces.Box, spaces.Box]:
    # Velocity gradients have no bound that holds for every override
    # (observable, flow record), so the observation box is unbounded.
    obs = spaces.Box(-np.inf, np.inf, (handle.obs_dim,), np.float64)
    act = spaces.Box(-1.0, 1.0, (handle.dim,), np.float32)
    return obs, act


def _spec(name: str, kwargs: dict[str, Any], vector: bool = False) -> gym.envs.registration.EnvSpec | None:
    """The registered spec of `name` with these keyword arguments, so that
    `env.spec.make()` rebuilds the same environment."""
    try:
        spec = gym.spec(f"rlflow/{name.upper()}-v0")
    except gym.error.Error:
        return None
    return dataclasses.replace(spec, kwargs={**spec.kwargs, **kwargs})


def _random_seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**63))


class FlowEnv(gym.Env[np.ndarray, np.ndarray]):
    """One swimmer in a flow (see the module's documentation).

    `env` is a name of `ENV_NAMES` (TGV, ABC, TURB, …; any case); keyword overrides are the presets'
    parameters (`v`, `dt`, `decision_interval`, `decisions`, `observable`,
    `split`), applied in order. TURB reads its dataset from `data_dir` (else
    `RLFLOW_DATA_DIR`, else the platform's data directory), generating it
    there on first use with progress lines passed to `progress`.
    """

    metadata: dict[str, Any] = {"render_modes": _render.RENDER_MODES, "render_fps": _render.RENDER_FPS}

    def __init__(
        self,
        env: str = "TGV",
        *,
        data_dir: PathLike | None = None,
        progress: Progress | None = print_progress,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode)
        # Kept only when rendering: the positions since the reset and the
        # last swimming direction.
        self._trail: list[np.ndarray] = []
        self._direction: np.ndarray | None = None
        self._window: _render.HumanWindow | None = None
        self.handle = env_handle(env, overrides, data_dir, progress)
        self._sim = _rlflow.Simulator(self.handle, 1, "disabled")
        self.observation_space, self.action_space = _spaces(self.handle)
        self._seed: int | None = None
        self._episode = 0
        self.spec = _spec(self.handle.name, {"data_dir": data_dir, **overrides})

    @property
    def name(self) -> str:
        return self.handle.name

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            seed = check_seed(seed)
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - _RESET_OPTIONS
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)} (expected {sorted(_RESET_OPTIONS)})")
        if seed is not None:
            self._seed, episode = seed, 0
        elif self._seed is None:
            self._seed, episode = _random_seed(self.np_random), 0
        else:
            episode = self._episode + 1
        if "episode" in options:
            episode = check_seed(options["episode"], "episode")
        obs, episodes = self._sim.reset([self._seed], [episode])
        self._episode = int(episodes[0])
        if self.render_mode is not None:
            self._trail, self._direction = [self.position.copy()], None
            if self.render_mode == "human":
                self._show()
        return obs[0], {"episode_index": self._episode}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Swim one decision along `action` (a direction: only `a/|a|`
        counts; the zero vector does not swim). Returns `(observation,
        reward, terminated, truncated, info)`: the reward is the
        z-displacement over the decision, `terminated` is always False, and
        `truncated` is True at the episode's time limit, when `info["score"]`
        holds the episode's score `Z/(vT)`."""
        a = as_directions(action, (self.handle.dim,), "action")
        obs, rewards, truncated, scores, _, _, _ = self._sim.step(a.reshape(1, -1))
        info: dict[str, Any] = {}
        done = bool(truncated[0])
        if done:
            info["score"] = float(scores[0])
        if self.render_mode is not None:
            self._trail.append(self.position.copy())
            self._direction = a.copy()
            if self.render_mode == "human":
                self._show()
        return obs[0], float(rewards[0]), False, done, info

    def render(self) -> np.ndarray | None:
        """With `render_mode="rgb_array"`, the current frame as a
        `(384, 384, 3)` uint8 array; with `"human"`, frames are shown as the
        episode runs and this returns None; without a render mode, None."""
        if self.render_mode == "rgb_array":
            return self._frame()
        if self.render_mode == "human":
            self._show()
        return None

    def _frame(self) -> np.ndarray:
        if not self._trail:
            raise gym.error.ResetNeeded("render() before reset()")
        return _render.frame(self.handle, self._trail, self.time, self._direction)

    def _show(self) -> None:
        if self._window is None:
            self._window = _render.HumanWindow(f"rlflow {self.name}")
        self._window.show(self._frame())

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
        super().close()

    @property
    def seed_value(self) -> int | None:
        """The seed whose episodes this env is playing (None before a reset)."""
        return self._seed

    @property
    def episode_index(self) -> int:
        """The episode of that seed being played (the evaluator's episode number)."""
        return self._episode

    @property
    def position(self) -> np.ndarray:
        """The swimmer's unwrapped position (the score is its z-displacement)."""
        return self._sim.positions()[0][0]

    @property
    def time(self) -> float:
        """The flow's time at the swimmer."""
        return float(self._sim.positions()[1][0])

    def __repr__(self) -> str:
        return f"<FlowEnv {self.handle!r}>"


def _autoreset_mode(mode: Any) -> AutoresetMode:
    """Gymnasium's enum, its value ("NextStep") or a snake-case name ("next_step")."""
    by_name = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}
    by_name.update({e.value: e for e in AutoresetMode})
    found = mode if isinstance(mode, AutoresetMode) else by_name.get(str(mode).lower()) or by_name.get(str(mode))
    if found is None:
        raise ValueError(f"autoreset_mode={mode!r}: expected next_step or same_step")
    m: AutoresetMode = found
    if m == AutoresetMode.DISABLED:
        raise ValueError("autoreset_mode=DISABLED is not supported: use next_step or same_step")
    return m


class FlowVecEnv(VectorEnv):
    """`num_envs` swimmers of one environment, stepped together in Rust with
    the interpreter released (on rayon's threads: `RAYON_NUM_THREADS`).

    Takes the same arguments as `FlowEnv`, and `autoreset_mode`
    (Gymnasium's `AutoresetMode.NEXT_STEP`, the default, or `SAME_STEP`;
    or their names). Sub-environment `i` reset with seed `s` is a `FlowEnv`
    reset with seed `s + i`.
    """

    def __init__(
        self,
        env: str = "TGV",
        num_envs: int = 1,
        *,
        autoreset_mode: Any = AutoresetMode.NEXT_STEP,
        data_dir: PathLike | None = None,
        progress: Progress | None = print_progress,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode)
        self._trails: list[list[np.ndarray]] = []
        self._directions: list[np.ndarray | None] = []
        self._window: _render.HumanWindow | None = None
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or not 1 <= num_envs <= _rlflow.MAX_NUM_ENVS
        ):
            raise ValueError(f"num_envs={num_envs!r}: expected an integer in [1, {_rlflow.MAX_NUM_ENVS}]")
        mode = _autoreset_mode(autoreset_mode)
        self.handle = env_handle(env, overrides, data_dir, progress)
        self.num_envs = int(num_envs)
        self._sim = _rlflow.Simulator(
            self.handle, self.num_envs, "next_step" if mode == AutoresetMode.NEXT_STEP else "same_step"
        )
        self.single_observation_space, self.single_action_space = _spaces(self.handle)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {
            "autoreset_mode": mode,
            "render_modes": _render.RENDER_MODES,
            "render_fps": _render.RENDER_FPS,
        }
        self._mode = mode
        self._seeds: list[int] | None = None
        self._episodes = np.zeros(self.num_envs, dtype=np.int64)
        self.spec = _spec(self.handle.name, {"data_dir": data_dir, **overrides})

    @property
    def name(self) -> str:
        return self.handle.name

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, bool):
            raise TypeError(f"seed={seed!r}: expected an integer or a list of them")
        if isinstance(seed, (int, np.integer)):
            seed = check_seed(seed)
            super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)} (a vector env takes none)")
        n = self.num_envs
        per_env: list[int | None]
        if seed is None:
            per_env = [None] * n
        elif isinstance(seed, (int, np.integer)):
            base = check_seed(seed)
            per_env = [check_seed(base + i, f"seed + {i}") for i in range(n)]
        else:
            per_env = list(seed)
            if len(per_env) != n:
                raise ValueError(f"{len(per_env)} seeds for {n} sub-environments")
        seeds, episodes = [], []
        for i, s in enumerate(per_env):
            if s is not None:
                seeds.append(check_seed(s, f"seed[{i}]"))
                episodes.append(0)
            elif self._seeds is not None:
                seeds.append(self._seeds[i])
                episodes.append(int(self._episodes[i]) + 1)
            else:
                seeds.append(_random_seed(self.np_random))
                episodes.append(0)
        obs, eps = self._sim.reset(seeds, episodes)
        self._seeds = seeds
        self._episodes = eps.astype(np.int64)
        mask = np.ones(n, dtype=np.bool_)
        if self.render_mode is not None:
            self._trails = [[p.copy()] for p in self.positions]
            self._directions = [None] * n
            if self.render_mode == "human":
                self._show()
        return obs, {"episode_index": self._episodes.copy(), "_episode_index": mask}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Swim every sub-environment one decision along its row of
        `actions` (`(num_envs, dim)` directions). Returns `(observations,
        rewards, terminated, truncated, infos)` as Gymnasium's vector API
        defines them: `terminated` is always False, `truncated` marks the
        episodes that reached their time limit (their scores `Z/(vT)` in
        the infos), and sub-environments reset by the autoreset mode."""
        n = self.num_envs
        a = as_directions(actions, (n, self.handle.dim), "actions")
        obs, rewards, truncated, scores, started, eps, final_obs = self._sim.step(a)
        self._episodes = eps.astype(np.int64)
        if self.render_mode is not None:
            for i, p in enumerate(self.positions):
                if started[i]:
                    self._trails[i], self._directions[i] = [p.copy()], None
                else:
                    self._trails[i].append(p.copy())
                    self._directions[i] = a[i].copy()
            if self.render_mode == "human":
                self._show()
        infos: dict[str, Any] = {}
        ended = truncated.any()
        if final_obs is not None and ended:
            final = np.full(n, None, dtype=object)
            for i in np.flatnonzero(truncated):
                final[i] = final_obs[i].copy()
            infos["final_obs"], infos["_final_obs"] = final, truncated.copy()
            infos["final_info"] = {"score": np.where(truncated, scores, 0.0), "_score": truncated.copy()}
            infos["_final_info"] = truncated.copy()
        elif ended:
            infos["score"], infos["_score"] = np.where(truncated, scores, 0.0), truncated.copy()
        if started.any():
            infos["episode_index"] = np.where(started, self._episodes, 0)
            infos["_episode_index"] = started
        return obs, rewards, np.zeros(n, dtype=np.bool_), truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """With `render_mode="rgb_array"`, one frame per sub-environment
        (each as `FlowEnv.render` gives it); with `"human"`, sub-environment
        0 is shown as the episodes run and this returns None."""
        if self.render_mode == "rgb_array":
            return tuple(self._frame(i) for i in range(self.num_envs))
        if self.render_mode == "human":
            self._show()
        return None

    def _frame(self, i: int) -> np.ndarray:
        if not self._trails:
            raise gym.error.ResetNeeded("render() before reset()")
        return _render.frame(self.handle, self._trails[i], float(self.times[i]), self._directions[i])

    def _show(self) -> None:
        if self._window is None:
            self._window = _render.HumanWindow(f"rlflow {self.name} (sub-environment 0)")
        self._window.show(self._frame(0))

    def close_extras(self, **kwargs: Any) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

    @property
    def positions(self) -> np.ndarray:
        """Unwrapped positions of every swimmer, `(num_envs, dim)`."""
        return self._sim.positions()[0]

    @property
    def times(self) -> np.ndarray:
        """The flow's time at every swimmer."""
        return self._sim.positions()[1]

    @property
    def seeds(self) -> list[int] | None:
        """Each sub-environment's seed (None before a reset)."""
        return None if self._seeds is None else list(self._seeds)

    @property
    def episode_indices(self) -> np.ndarray:
        """Each sub-environment's episode of its seed."""
        return self._episodes.copy()

    def __repr__(self) -> str:
        return f"<FlowVecEnv num_envs={self.num_envs} {self.handle!r}>"


def make(
    env: str,
    *,
    data_dir: PathLike | None = None,
    progress: Progress | None = print_progress,
    **overrides: Any,
) -> FlowEnv:
    """A `gymnasium.Env` of `env` (a name of `ENV_NAMES`) with the presets'
    overrides by keyword, e.g. `make("TGV", decision_interval=0.1)`."""
    return FlowEnv(env, data_dir=data_dir, progress=progress, **overrides)


def make_vec(
    env: str,
    num_envs: int,
    *,
    autoreset_mode: Any = AutoresetMode.NEXT_STEP,
    data_dir: PathLike | None = None,
    progress: Progress | None = print_progress,
    **overrides: Any,
) -> FlowVecEnv:
    """A `gymnasium.vector.VectorEnv` of `num_envs` swimmers stepped together in Rust."""
    return FlowVecEnv(
        env, num_envs, autoreset_mode=autoreset_mode, data_dir=data_dir, progress=progress, **overrides
    )


def _register() -> None:
    """`gymnasium.make("rlflow/TGV-v0")` and `gymnasium.make_vec(…)` work too."""
    for name in ENV_NAMES:
        env_id = f"rlflow/{name}-v0"
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="rlflow.envs:FlowEnv",
                vector_entry_point="rlflow.envs:FlowVecEnv",
                kwargs={"env": name},
            )


_register()
