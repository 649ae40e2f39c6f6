"""The single environment: Gymnasium's checker, spaces, episodes, seeding, overrides."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlflow

PRESETS = {
    # name: (obs_dim, dim, decisions)
    "TGV": (2, 2, 40),
    "ABC": (3, 3, 200),
    "TURB": (3, 2, 500),
    # The nine components of ∇u, a direction in 3D, T = 5 in decisions of 0.1.
    "TURB3D": (9, 3, 50),
}


@pytest.fixture(scope="module")
def turb_dir(turb_dir, turb3d_dir):
    """The data directory each recorded env reads (the small records)."""
    return {"TURB": turb_dir, "TURB3D": turb3d_dir}


def make(name: str, dirs, **kw) -> rlflow.FlowEnv:
    if name in dirs:
        kw.setdefault("data_dir", dirs[name])
    return rlflow.make(name, **kw)


@pytest.mark.parametrize("name", list(PRESETS))
def test_gymnasium_env_checker_passes(name, turb_dir):
    env = make(name, turb_dir)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # The only warnings allowed are about the unbounded observation box.
    others = [str(w.message) for w in seen if "infinity" not in str(w.message)]
    assert not others, others


@pytest.mark.parametrize("name", list(PRESETS))
def test_registered_ids_make_the_same_env(name, turb_dir):
    kw = {"data_dir": turb_dir[name]} if name in turb_dir else {}
    env = gym.make(f"rlflow/{name}-v0", **kw)
    check_env(env.unwrapped, skip_render_check=True)
    a, _ = env.reset(seed=3)
    b, _ = make(name, turb_dir).reset(seed=3)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", list(PRESETS))
def test_spaces_and_episode_length_are_the_presets(name, turb_dir):
    od, dim, decisions = PRESETS[name]
    env = make(name, turb_dir)
    assert env.observation_space.shape == (od,) and env.observation_space.dtype == np.float64
    assert env.action_space.shape == (dim,)
    obs, info = env.reset(seed=0)
    assert obs.shape == (od,) and obs.dtype == np.float64 and info == {"episode_index": 0}
    up = np.zeros(dim)
    up[-1] = 1.0
    for k in range(decisions):
        obs, reward, terminated, truncated, info = env.step(up)
        assert terminated is False
        assert truncated is (k == decisions - 1)
        assert isinstance(reward, float)
    assert set(info) == {"score"}
    with pytest.raises(ValueError, match="call reset"):
        env.step(up)


def test_the_time_limit_truncates_and_the_score_is_the_z_displacement():
    env = rlflow.make("TGV")
    env.reset(seed=11)
    z0 = env.position[-1]
    total = 0.0
    truncated = False
    while not truncated:
        _, r, _, truncated, info = env.step([0.3, 1.0])
        total += r
    v, T = env.handle.speed, env.handle.episode_time
    assert env.position[-1] - z0 == pytest.approx(total, abs=1e-12)
    assert info["score"] == pytest.approx(total / (v * T), abs=1e-12)
    assert env.time == pytest.approx(T)


def test_seeds_replay_and_successive_resets_play_the_next_episodes():
    env = rlflow.make("ABC")
    first, _ = env.reset(seed=5)
    second, info = env.reset()
    assert info["episode_index"] == 1
    again, _ = env.reset(seed=5)
    np.testing.assert_array_equal(first, again)
    direct, info = env.reset(seed=5, options={"episode": 1})
    np.testing.assert_array_equal(second, direct)
    assert info["episode_index"] == 1 and env.seed_value == 5
    other, _ = env.reset(seed=6)
    assert not np.array_equal(first, other)


def test_an_unseeded_env_takes_its_seed_from_gymnasiums_generator():
    a, b = rlflow.make("TGV"), rlflow.make("TGV")
    a.np_random, _ = gym.utils.seeding.np_random(42)
    b.np_random, _ = gym.utils.seeding.np_random(42)
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    assert a.seed_value == b.seed_value


def test_overrides_change_the_preset():
    env = rlflow.make("TGV", decision_interval=0.1)
    assert (env.handle.decisions, env.handle.decision_interval) == (400, 0.1)
    assert env.handle.episode_time == pytest.approx(40.0)
    env = rlflow.make("tgv", observable="gradient", v=0.5, decisions=10)
    assert env.observation_space.shape == (4,)
    assert (env.handle.speed, env.handle.decisions, env.handle.name) == (0.5, 10, "TGV")


def test_a_passive_tracer_stays_in_its_cell():
    # v = 0: the agent is a tracer of the steady TGV and follows a closed
    # streamline, so it never leaves its cell whatever it "chooses".
    env = rlflow.make("TGV", v=0)
    env.reset(seed=2)
    x0 = env.position.copy()
    for _ in range(40):
        env.step([1.0, 0.0])
    # ψ = U cos x cos z: cells are bounded by the lines cos x = 0 and cos z = 0.
    cell = np.floor((x0 - np.pi / 2) / np.pi)
    assert np.array_equal(np.floor((env.position - np.pi / 2) / np.pi), cell)
