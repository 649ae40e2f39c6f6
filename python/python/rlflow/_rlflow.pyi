"""Type stubs of the native module `rlflow._rlflow` (python/src/*.rs)."""

from collections.abc import Callable, Sequence
from os import PathLike
from pathlib import Path
from typing import Any, Literal, final

import numpy as np
import numpy.typing as npt

_F64 = npt.NDArray[np.float64]

__all__ = [
    "EnvHandle",
    "Simulator",
    "Baseline",
    "Model",
    "evaluate",
    "trajectory",
    "bench_core",
    "data_dir",
    "dataset_path",
    "write_test_turb_record",
    "write_test_turb3d_record",
    "DATA_DIR_ENV",
    "ENV_NAMES",
    "MAX_EVAL_EPISODES",
    "MAX_NUM_ENVS",
]

DATA_DIR_ENV: str
ENV_NAMES: list[str]
MAX_EVAL_EPISODES: int
MAX_NUM_ENVS: int

def data_dir(explicit: str | PathLike[str] | None = None) -> Path: ...
def dataset_path(data_dir: str | PathLike[str]) -> Path: ...

@final
class EnvHandle:
    """A validated environment: preset, overrides and flow."""

    def __new__(
        cls,
        name: str,
        overrides: dict[str, float | int | str] | None = None,
        data_dir: str | PathLike[str] | None = None,
        progress: Callable[[str], Any] | None = None,
    ) -> EnvHandle: ...
    @property
    def name(self) -> Literal["TGV", "ABC", "TURB"]: ...
    @property
    def dim(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def observable(self) -> str: ...
    @property
    def split(self) -> str: ...
    @property
    def speed(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def decision_interval(self) -> float: ...
    @property
    def decisions(self) -> int: ...
    @property
    def episode_time(self) -> float: ...
    @property
    def tau_star(self) -> float: ...
    @property
    def dataset(self) -> Path | None: ...
    def vorticity_slice(
        self, t: float, xs: Sequence[float], zs: Sequence[float], y: float = 0.0
    ) -> _F64: ...
    def config_json(self) -> str: ...

@final
class Simulator:
    """`num_envs` agents stepped together in Rust."""

    def __new__(
        cls, env: EnvHandle, num_envs: int, autoreset: Literal["next_step", "same_step", "disabled"]
    ) -> Simulator: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    @property
    def chunks(self) -> int: ...
    @property
    def autoreset(self) -> str: ...
    def reset(self, seeds: list[int], episodes: list[int]) -> tuple[_F64, npt.NDArray[np.uint64]]: ...
    def step(
        self, actions: _F64
    ) -> tuple[
        _F64,
        _F64,
        npt.NDArray[np.bool_],
        _F64,
        npt.NDArray[np.bool_],
        npt.NDArray[np.uint64],
        _F64 | None,
    ]: ...
    def positions(self) -> tuple[_F64, _F64]: ...

@final
class Baseline:
    """An analytic baseline policy: observations → unit directions."""

    def __new__(
        cls,
        kind: Literal["naive", "surf", "surf-discrete"],
        tau: float | None = None,
        env: str | EnvHandle | None = None,
        observable: str | None = None,
    ) -> Baseline: ...
    @property
    def kind(self) -> str: ...
    @property
    def tau(self) -> float | None: ...
    @property
    def env(self) -> str | None: ...
    @property
    def observable(self) -> str | None: ...
    def __call__(self, obs: npt.ArrayLike) -> _F64: ...

@final
class Model:
    """A saved model's deterministic policy."""

    @staticmethod
    def load(path: str | PathLike[str]) -> Model: ...
    @staticmethod
    def from_bytes(data: bytes) -> Model: ...
    @property
    def algo(self) -> Literal["ql", "a2c", "ppo", "gsurf", "sac", "td3"]: ...
    @property
    def env(self) -> Literal["TGV", "ABC", "TURB"]: ...
    @property
    def observable(self) -> str: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def episode(self) -> int: ...
    def env_config_json(self) -> str: ...
    def predict(self, obs: npt.ArrayLike) -> _F64: ...
    def __call__(self, obs: npt.ArrayLike) -> _F64: ...

def evaluate(
    env: EnvHandle, policy: Baseline | Model | Callable[[_F64], _F64], episodes: int, seed: int
) -> tuple[float, float, _F64]: ...
def trajectory(
    env: EnvHandle, policy: Baseline | Model | Callable[[_F64], _F64], seed: int, episode: int
) -> dict[str, Any]: ...
def bench_core(env: EnvHandle, num_envs: int, steps: int, seed: int) -> float: ...
def write_test_turb_record(data_dir: str | PathLike[str]) -> Path: ...
def write_test_turb3d_record(data_dir: str | PathLike[str]) -> Path: ...
