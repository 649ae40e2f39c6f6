"""`rlflow.sb3`: SB3's vector-env interface over the Rust vector env, the
same episodes as SB3's own `make_vec_env` of single environments (skipped
where Stable-Baselines3 is not installed)."""

from __future__ import annotations

import numpy as np
import pytest

env_util = pytest.importorskip("stable_baselines3.common.env_util")

import rlflow  # noqa: E402
import rlflow.sb3  # noqa: E402


def test_the_rust_vector_env_steps_the_episodes_of_sb3s_own():
    n, seed = 4, 11
    ours = rlflow.sb3.make_vec_env("TGV", n, seed=seed, progress=None)
    theirs = env_util.make_vec_env("rlflow/TGV-v0", n_envs=n, seed=seed)
    a, b = ours.reset(), theirs.reset()
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    ended = 0
    for step in range(90):  # two episodes of 40 decisions and a bit
        actions = rng.normal(size=(n, 2)).astype(np.float32)
        ours.step_async(actions)
        theirs.step_async(actions)
        (oa, ra, da, ia), (ob, rb, db, ib) = ours.step_wait(), theirs.step_wait()
        np.testing.assert_array_equal(oa, ob, err_msg=f"step {step}")
        np.testing.assert_array_equal(ra, rb.astype(np.float32))
        np.testing.assert_array_equal(da, db)
        for i in np.flatnonzero(da):
            ended += 1
            np.testing.assert_array_equal(ia[i]["terminal_observation"], ib[i]["terminal_observation"])
            assert ia[i]["TimeLimit.truncated"] is True
            assert ia[i]["episode"]["l"] == 40
            assert np.isfinite(ia[i]["score"])
    assert ended == 2 * n
    ours.close()
    theirs.close()


def test_sb3_ppo_trains_on_it_reproducibly():
    ppo = pytest.importorskip("stable_baselines3").PPO

    def run() -> np.ndarray:
        venv = rlflow.sb3.make_vec_env("TGV", 8, progress=None)
        model = ppo("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=3, device="cpu")
        model.learn(512)
        assert len(model.ep_info_buffer) > 0, "finished episodes reach SB3's logger"
        return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])

    np.testing.assert_array_equal(run(), run())


def test_frames_for_sb3s_video_recorder():
    venv = rlflow.sb3.make_vec_env("TGV", 2, seed=0, render_mode="rgb_array", progress=None)
    venv.reset()
    frames = venv.get_images()
    assert len(frames) == 2
    assert all(f is not None and f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3 for f in frames)


def test_it_refuses_a_vector_env_of_the_other_autoreset_mode():
    with pytest.raises(ValueError, match="SAME_STEP"):
        rlflow.sb3.RustVecEnv(rlflow.make_vec("TGV", 2, progress=None))
