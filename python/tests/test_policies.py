"""Baselines and saved models as callables on observations."""

from __future__ import annotations

import numpy as np
import pytest

import rlflow
from rlflow import policies


def test_naive_swims_up_in_2d_and_3d():
    np.testing.assert_array_equal(policies.naive()([0.3, -0.1]), [0.0, 1.0])
    np.testing.assert_array_equal(policies.naive(env="ABC")(np.ones(3)), [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(policies.naive(env="TURB")(np.ones((4, 3))), np.tile([0.0, 1.0], (4, 1)))


def test_a_batch_is_the_rows_one_by_one_and_tau_zero_is_naive():
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(50, 3))
    for p in (policies.surfing(env="ABC"), policies.surfing_discrete(0.72, env="ABC")):
        batch = p(obs)
        assert batch.shape == (50, 3) and batch.dtype == np.float64
        for row, o in zip(batch, obs):
            np.testing.assert_array_equal(row, p(o))
        np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(policies.surfing(0.0)([0.4, -0.2]), [0.0, 1.0], atol=1e-15)
    # Lists and float32 arrays are accepted, converted to float64.
    surf = policies.surfing(1.0)
    np.testing.assert_array_equal(surf([0.1, 0.2]), surf(np.array([0.1, 0.2])))
    np.testing.assert_array_equal(surf(np.float32([0.5, 0.25])), surf(np.array([0.5, 0.25])))


def test_discrete_surfing_takes_axis_actions():
    rng = np.random.default_rng(4)
    d = policies.surfing_discrete(2.0)(rng.normal(size=(100, 2)) * 0.5)
    assert set(map(tuple, d)) <= {(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)}


def test_policies_describe_themselves():
    s = policies.surfing(env="TURB")
    assert (s.kind, s.tau, s.env, s.observable) == ("surf", 0.23, "TURB", "triple")
    assert repr(s) == 'rlflow.policies.surfing(tau=0.23, env="TURB")'
    assert policies.naive().tau is None
    env = rlflow.make("TGV", observable="gradient")
    g = policies.surfing(2.0, env=env)
    assert g.observable == "gradient" and g(np.zeros(4)).shape == (2,)


def test_the_shipped_models_load_and_act(repo):
    for name, dim, od in [("tgv", 2, 2), ("abc", 3, 3), ("turb", 2, 3)]:
        m = rlflow.load_model(repo / "docs" / "data" / f"ppo-{name}.json")
        assert (m.algo, m.env, m.dim, m.obs_dim) == ("ppo", name.upper(), dim, od)
        obs = np.random.default_rng(0).normal(size=(10, od)) * 0.3
        batch = m.predict(obs)
        assert batch.shape == (10, dim)
        np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, atol=1e-12)
        # A network's batched forward pass may round differently from a single
        # row's (matrixmultiply picks its kernel by size), hence a tolerance.
        np.testing.assert_allclose(batch[3], m(obs[3]), rtol=0, atol=1e-14)
        assert rlflow.model_env_config(m)["name"] == name.upper()
        with pytest.raises(ValueError, match=rf"this policy reads {od} numbers"):
            m.predict(np.zeros(od + 1))


def test_a_trained_model_beats_naive_in_tgv(repo):
    # The shipped TGV agent scores about 1.5 (BENCHMARKS.md), well above naive.
    m = rlflow.load_model(repo / "docs" / "data" / "ppo-tgv.json")
    r = rlflow.evaluate("TGV", m, 500, seed=0)
    assert r.mean > 1.3


def test_a_model_refuses_an_env_it_was_not_trained_in(repo):
    m = rlflow.load_model(repo / "docs" / "data" / "ppo-tgv.json")
    with pytest.raises(ValueError, match="trained on TGV, not ABC"):
        rlflow.evaluate("ABC", m, 10)
    with pytest.raises(ValueError, match="observes pair, not gradient"):
        rlflow.evaluate("TGV", m, 10, observable="gradient")
