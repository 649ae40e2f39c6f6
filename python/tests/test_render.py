"""Rendering: frames of the flow around the swimmer (`render_mode`), and the
vorticity behind them against the flows' analytic fields."""

import gymnasium
import numpy as np
import pytest

import rlflow
from rlflow import _rlflow


def test_the_vorticity_behind_a_frame_is_the_flows_own():
    xs, zs = list(np.linspace(-7.0, 7.0, 13)), list(np.linspace(-5.0, 9.0, 11))
    X, Z = np.meshgrid(xs, zs)
    # TGV, ψ = u0 cos x cos z with u0 = 1/2: ∂w/∂x − ∂u/∂z = cos x cos z.
    tgv = np.asarray(_rlflow.EnvHandle("TGV").vorticity_slice(3.0, xs, zs))
    assert tgv.shape == (11, 13)
    np.testing.assert_allclose(tgv, np.cos(X) * np.cos(Z), rtol=0, atol=1e-12)
    # ABC is a Beltrami flow (ω = u): in the x–z plane, ∂w/∂x − ∂u/∂z = −ω_y
    # = −u_y = −(B sin x + A cos z), whatever the slice y.
    abc = np.asarray(_rlflow.EnvHandle("ABC").vorticity_slice(0.0, xs, zs, y=1.3))
    np.testing.assert_allclose(abc, -(np.sqrt(2) * np.sin(X) + np.sqrt(3) * np.cos(Z)), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="at most 2\\^20"):
        _rlflow.EnvHandle("TGV").vorticity_slice(0.0, [0.0] * 2048, [0.0] * 1024)
    with pytest.raises(ValueError, match="finite"):
        _rlflow.EnvHandle("TGV").vorticity_slice(float("nan"), [0.0], [0.0])


@pytest.mark.parametrize("name", ["TGV", "ABC"])
def test_a_frame_shows_the_swimmer_its_trail_and_changes_as_it_swims(name):
    env = rlflow.make(name, render_mode="rgb_array")
    assert env.render_mode == "rgb_array" and "rgb_array" in env.metadata["render_modes"]
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.render()
    env.reset(seed=1)
    first = env.render()
    assert first.shape == (384, 384, 3) and first.dtype == np.uint8
    assert (first[192, 192] == 0).all(), "the swimmer is the black disc at the centre"
    up = np.zeros(env.handle.dim)
    up[-1] = 1.0
    for _ in range(5):
        env.step(up)
    later = env.render()
    assert not np.array_equal(first, later)
    # The trail (dark grey) reaches back to where the episode started.
    trail = np.all(later == 40, axis=-1)
    start, now = env._trail[0], env.position
    px = (start[0] - now[0] + np.pi) * 384 / (2 * np.pi)
    row = 383 - (start[-1] - now[-1] + np.pi) * 384 / (2 * np.pi)
    r, c = int(round(row)), int(round(px))
    assert trail.sum() > 20 and trail[r - 2 : r + 3, c - 2 : c + 3].any(), (r, c)
    # The direction (green) points up: above the centre.
    green = np.all(later == [0, 150, 0], axis=-1)
    assert green.sum() > 20 and np.flatnonzero(green.any(axis=1)).mean() < 192


def test_render_modes_are_gymnasiums():
    env = gymnasium.make("rlflow/TGV-v0", render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (384, 384, 3)
    assert rlflow.make("TGV").render() is None
    with pytest.raises(ValueError, match=r"render_mode='ansi': expected None, 'rgb_array' or 'human'"):
        rlflow.make("TGV", render_mode="ansi")
    venv = rlflow.make_vec("TGV", 3, render_mode="rgb_array")
    venv.reset(seed=4)
    frames = venv.render()
    assert len(frames) == 3 and all(f.shape == (384, 384, 3) for f in frames)
    assert not np.array_equal(frames[0], frames[1]), "three swimmers, three places"
    # Sub-environment i is the FlowEnv reset with seed 4 + i: the same frame.
    one = rlflow.make("TGV", render_mode="rgb_array")
    one.reset(seed=5)
    assert np.array_equal(frames[1], one.render())


def test_an_unrendered_env_keeps_no_trail():
    env = rlflow.make("TGV")
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([0.0, 1.0]))
    assert env._trail == []


def test_sb3_make_vec_env_takes_the_registered_id():
    env_util = pytest.importorskip("stable_baselines3.common.env_util")
    venv = env_util.make_vec_env("rlflow/TGV-v0", n_envs=2)
    venv.reset()
    venv.step(np.array([[0.0, 1.0], [1.0, 0.0]], dtype=np.float32))
    frames = venv.get_images()
    assert len(frames) == 2


def test_gymnasiums_record_video_writes_an_episode(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gymnasium.make("rlflow/TGV-v0", render_mode="rgb_array"),
        str(tmp_path),
        episode_trigger=lambda e: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.array([0.0, 1.0], dtype=np.float32))
        done = terminated or truncated
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 10_000
