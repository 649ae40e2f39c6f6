"""Trained agents saved by `rlflow-cli train --out` or downloaded from a server."""

from __future__ import annotations

import json
import os
from typing import Any

from ._rlflow import Model

__all__ = ["Model", "load_model"]


def load_model(path: str | os.PathLike[str]) -> Model:
    """Read and check a saved model (the versioned JSON format of
    `rlflow-cli train --out`). `model.predict(obs)` gives its deterministic
    direction for one observation or a batch; `model(obs)` is the same."""
    return Model.load(os.fspath(path))


def model_env_config(model: Model) -> dict[str, Any]:
    """The configuration of the environment `model` was trained in."""
    return json.loads(model.env_config_json())
