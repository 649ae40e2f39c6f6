"""The package builds core against the same dependency versions as the binaries."""

from __future__ import annotations

import pytest

tomllib = pytest.importorskip("tomllib")


def test_every_shared_dependency_has_the_root_workspaces_version(repo):
    # python/ is its own Cargo workspace with its own Cargo.lock; if a crate
    # that core uses drifted from the root lock, the Python package and the
    # CLI could round differently (nalgebra's expm, rand's streams).
    root = tomllib.loads((repo / "Cargo.lock").read_text())["package"]
    ours = tomllib.loads((repo / "python" / "Cargo.lock").read_text())["package"]
    versions: dict[str, set[str]] = {}
    for p in root:
        versions.setdefault(p["name"], set()).add(p["version"])
    drifted = [
        f"{p['name']} {p['version']} (root: {', '.join(sorted(versions[p['name']]))})"
        for p in ours
        if p["name"] in versions and p["version"] not in versions[p["name"]]
    ]
    assert not drifted, "python/Cargo.lock differs from Cargo.lock: " + "; ".join(drifted)
