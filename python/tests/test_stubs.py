"""The type stubs describe the native module (mypy's stubtest).

`mypy --ignore-missing-imports -p rlflow` also type-checks the Python layer
against them; it is not run here because it reads numpy's and Gymnasium's
sources too, which takes a minute on two cores."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("mypy")


def test_the_stubs_match_the_native_module():
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "rlflow._rlflow"], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stdout + out.stderr
