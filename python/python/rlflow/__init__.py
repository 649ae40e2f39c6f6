"""rlflow: microswimmer navigation in flows, as Gymnasium environments stepped in Rust.

    import rlflow
    env = rlflow.make("TGV")                      # a gymnasium.Env
    envs = rlflow.make_vec("TGV", 1000)           # a gymnasium.vector.VectorEnv
    print(rlflow.evaluate("TGV", rlflow.policies.surfing(2.0), episodes=4000, seed=0))

The physics is rlflow-core's (the same code as `rlflow-cli`, the server and
the workers): a swimmer at constant speed in TGV, ABC or the recorded 2D
turbulence TURB, choosing a direction from the local velocity gradient to go
as far as possible along +z. docs/python.md in the repository has the
details and training examples.
"""

from __future__ import annotations

import os
from pathlib import Path

from . import policies, zoo
from ._rlflow import DATA_DIR_ENV
from ._rlflow import data_dir as _data_dir
from ._rlflow import dataset_path as _dataset_path
from ._common import PathLike
from .envs import ENV_NAMES, FlowEnv, FlowVecEnv, make, make_vec
from .evaluation import DEFAULT_EPISODES, EvalResult, evaluate, trajectory
from .models import Model, fetch_model, load_model, model_env_config

__all__ = [
    "DATA_DIR_ENV",
    "DEFAULT_EPISODES",
    "ENV_NAMES",
    "EvalResult",
    "FlowEnv",
    "FlowVecEnv",
    "Model",
    "data_dir",
    "evaluate",
    "fetch_model",
    "load_model",
    "make",
    "make_vec",
    "model_env_config",
    "policies",
    "turb_dataset_path",
    "trajectory",
    "zoo",
]

__version__ = "0.1.0"


def data_dir(explicit: PathLike | None = None) -> Path:
    """rlflow's data directory: `explicit`, else `$RLFLOW_DATA_DIR`, else the
    platform's per-user data directory (the rule of every rlflow program)."""
    return Path(_data_dir(None if explicit is None else os.fspath(explicit)))


def turb_dataset_path(explicit: PathLike | None = None) -> Path:
    """Where the default TURB dataset is (or will be generated) in the data
    directory that `explicit` and the rule give."""
    return Path(_dataset_path(data_dir(explicit)))
