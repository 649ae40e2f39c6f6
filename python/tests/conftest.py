"""Fixtures: a small TURB record, the repository's files, the rlflow-cli binary."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from rlflow import _rlflow

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def turb_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data directory holding a 32² TURB record under the default record's
    name (the real one takes minutes to generate; this one is read by the
    same code)."""
    d = tmp_path_factory.mktemp("rlflow-data")
    _rlflow.write_test_turb_record(d)
    return d


@pytest.fixture(scope="session")
def turb3d_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data directory holding a 16³ TURB3D record under the default
    record's name (the real one takes ten minutes)."""
    d = tmp_path_factory.mktemp("rlflow-data-3d")
    _rlflow.write_test_turb3d_record(d)
    return d


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


def _find_cli() -> str | None:
    explicit = os.environ.get("RLFLOW_CLI")
    if explicit:
        return explicit
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "rlflow-cli"
        if p.exists():
            return str(p)
    return shutil.which("rlflow-cli")


@pytest.fixture(scope="session")
def cli():
    """Run `rlflow-cli ARGS --json` and parse its one JSON document.

    CI builds the binary (.ci/run); elsewhere the tests that need it are
    skipped when it is not built (`cargo build -p rlflow-cli`)."""
    exe = _find_cli()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("rlflow-cli not found: set RLFLOW_CLI or build it into target/")
        pytest.skip("rlflow-cli not built (cargo build -p rlflow-cli, or set RLFLOW_CLI)")

    def run(*args: str) -> dict:
        out = subprocess.run([exe, *args, "--json"], capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, f"rlflow-cli {' '.join(args)} failed: {out.stderr}"
        return json.loads(out.stdout)

    run.exe = exe  # type: ignore[attr-defined]
    return run
