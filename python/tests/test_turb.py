"""TURB from Python reads the dataset of the data-directory rule."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rlflow


def test_the_explicit_directory_and_the_environment_variable_find_the_same_record(turb_dir, monkeypatch):
    env = rlflow.make("TURB", data_dir=turb_dir)
    assert env.handle.dataset == rlflow.turb_dataset_path(turb_dir)
    assert env.handle.dataset.parent == turb_dir
    monkeypatch.setenv(rlflow.DATA_DIR_ENV, str(turb_dir))
    assert rlflow.data_dir() == turb_dir
    assert rlflow.data_dir("/elsewhere") == Path("/elsewhere")
    by_env = rlflow.make("TURB")
    assert by_env.handle.dataset == env.handle.dataset
    a, _ = env.reset(seed=1)
    b, _ = by_env.reset(seed=1)
    np.testing.assert_array_equal(a, b)


def test_train_and_test_splits_start_in_their_parts_of_the_record(turb_dir):
    train = rlflow.make_vec("TURB", 200, data_dir=turb_dir)
    test = rlflow.make_vec("TURB", 200, data_dir=turb_dir, split="test")
    train.reset(seed=0)
    test.reset(seed=0)
    # Frames [0, 3500] start training episodes, [4000, 4500] test episodes.
    assert train.times.min() >= 0.0 and train.times.max() <= 35.0
    assert test.times.min() >= 40.0 and test.times.max() <= 45.0
    assert len(np.unique(train.times)) > 100


def test_a_missing_record_is_generated_with_progress(tmp_path):
    # The default record takes minutes on two cores: this test runs only
    # when asked for (RUN_SLOW_TESTS=1), by hand; docs/python.md says so.
    if not os.environ.get("RUN_SLOW_TESTS"):
        pytest.skip("generates the full TURB record (minutes); set RUN_SLOW_TESTS=1")
    lines: list[str] = []
    env = rlflow.make("TURB", data_dir=tmp_path, progress=lines.append)
    assert lines[0].startswith("generating the TURB dataset into ")
    assert any(line.startswith("frame 5000/5001") for line in lines), lines
    assert env.handle.dataset.exists()
    # A second process opens it without generating.
    code = f"import rlflow; rlflow.make('TURB', data_dir={str(tmp_path)!r}, progress=print)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "generating" not in out.stdout
