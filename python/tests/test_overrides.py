"""An override is one typed value across the system: Python's `make` refuses
an out-of-bounds value with the very message the CLI (and the REST API, see
tests/tests/edges.rs) gives, because all three read it into the same typed
environment partial."""

from __future__ import annotations

import subprocess

import pytest

import rlflow

SPEED = 'invalid value "1000" for v (expected a number in [0, 100])'


@pytest.mark.parametrize("value", [1000, 1000.0, "1000"])
def test_an_out_of_bounds_speed_is_the_same_named_error_as_the_clis(cli, value):
    with pytest.raises(ValueError) as e:
        rlflow.make("TGV", v=value)
    assert str(e.value) == SPEED
    out = subprocess.run(
        [cli.exe, "eval", "surf", "TGV", "--set", "v=1000", "--episodes", "10"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0
    assert SPEED in out.stderr, out.stderr


def test_every_key_python_accepts_is_one_the_cli_accepts(cli):
    env = rlflow.make("TGV", v=0.5, dt=0.005, decisions=100, observable="pair")
    assert (env.unwrapped.handle.speed, env.unwrapped.handle.decisions) == (0.5, 100)
    doc = cli("eval", "surf", "TGV", "--tau", "2", "--set", "v=0.5", "--set", "dt=0.005", "--set", "decisions=100", "--episodes", "4")
    assert doc["episodes"] == 4
