"""The vector env: Gymnasium's reference vectoriser as the oracle, both
autoreset modes, thread-count independence, the interpreter released.

Gymnasium ships no checker for vector environments; its own tests compare a
vector env against `SyncVectorEnv` over the single env, which is what these
do, with exact equality, plus the checks of `env_checker` that apply to a
vector env's spaces and data (spaces batched from the single spaces, data in
the spaces, seeded determinism, fresh arrays on every call)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.passive_env_checker import data_shares_objects
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space

import rlflow

# Short episodes so that several end and restart within a few steps.
SHORT = {"decisions": 3}


def reference(name: str, n: int, mode: AutoresetMode, **kw) -> SyncVectorEnv:
    return SyncVectorEnv([lambda: rlflow.make(name, **kw) for _ in range(n)], autoreset_mode=mode, copy=True)


def rollout(envs, seed: int, steps: int, action_seed: int = 0):
    """Everything the env returns for a seeded reset and random actions."""
    rng = np.random.default_rng(action_seed)
    shape = envs.action_space.shape
    calls = [envs.reset(seed=seed)]
    for _ in range(steps):
        calls.append(envs.step(rng.uniform(-1, 1, shape)))
    return calls


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(("name", "n"), [("TGV", 5), ("ABC", 3), ("TGV", 150)])
def test_the_vector_env_is_gymnasiums_sync_vector_env_of_single_envs(name, n, mode):
    fast = rlflow.make_vec(name, n, autoreset_mode=mode, **SHORT)
    slow = reference(name, n, mode, **SHORT)
    assert fast.metadata["autoreset_mode"] == mode == slow.metadata["autoreset_mode"]
    assert fast.single_observation_space == slow.single_observation_space
    assert fast.single_action_space == slow.single_action_space
    assert fast.observation_space == slow.observation_space == batch_space(fast.single_observation_space, n)
    assert fast.action_space == slow.action_space
    steps = 10  # three episodes and a bit, with their restarts
    got, want = rollout(fast, 4, steps), rollout(slow, 4, steps)
    for k, (g, w) in enumerate(zip(got, want)):
        assert data_equivalence(g, w, exact=True), f"call {k}: {g} != {w}"
    # A later unseeded reset continues every sub-environment's seed.
    assert data_equivalence(fast.reset(), slow.reset(), exact=True)


def test_the_vector_env_passes_the_checks_that_apply():
    envs = rlflow.make_vec("TGV", 6)
    obs, info = envs.reset(seed=123)
    assert obs in envs.observation_space and isinstance(info, dict)
    obs2, _ = envs.reset(seed=123)
    assert data_equivalence(obs, obs2, exact=True)
    envs.action_space.seed(0)
    a = envs.action_space.sample()
    assert a in envs.action_space
    calls = [envs.reset(seed=1)]
    for _ in range(3):
        o, r, te, tr, i = envs.step(a)
        assert o in envs.observation_space
        assert r.dtype == np.float64 and te.dtype == tr.dtype == np.bool_ and r.shape == te.shape == (6,)
        calls.append((o, i))
    for x in range(len(calls)):
        for y in range(x):
            assert not data_shares_objects(calls[x], calls[y])
    # Seeded steps are deterministic.
    envs.reset(seed=9)
    one = deepcopy(envs.step(a))
    envs.reset(seed=9)
    assert data_equivalence(one, envs.step(a), exact=True)


def test_gymnasium_make_vec_uses_the_rust_vector_env():
    envs = gym.make_vec("rlflow/TGV-v0", num_envs=4, vectorization_mode="vector_entry_point", decisions=7)
    assert isinstance(envs.unwrapped, rlflow.FlowVecEnv) and envs.num_envs == 4
    assert envs.unwrapped.handle.decisions == 7


def test_gymnasiums_vector_wrappers_see_the_episodes():
    envs = gym.wrappers.vector.RecordEpisodeStatistics(rlflow.make_vec("TGV", 4, **SHORT))
    envs.reset(seed=0)
    for _ in range(3):
        _, _, _, truncated, info = envs.step(np.tile([0.0, 1.0], (4, 1)))
    assert truncated.all()
    assert np.all(info["episode"]["l"] == 3)
    np.testing.assert_allclose(info["episode"]["r"] / (0.25 * 3.0), info["score"], atol=1e-12)


def test_all_sub_environments_restart_together_on_the_step_after_the_time_limit():
    envs = rlflow.make_vec("TGV", 4, **SHORT)
    obs0, _ = envs.reset(seed=0)
    for _ in range(3):
        _, _, _, truncated, info = envs.step(np.tile([0.0, 1.0], (4, 1)))
    assert truncated.all() and np.all(np.isfinite(info["score"]))
    obs, rewards, _, truncated, info = envs.step(np.full((4, 2), np.nan))  # ignored: a restart step
    assert not truncated.any() and np.all(rewards == 0.0)
    np.testing.assert_array_equal(info["episode_index"], [1, 1, 1, 1])
    single = rlflow.make("TGV", **SHORT)
    single.reset(seed=2)
    np.testing.assert_array_equal(obs[2], single.reset()[0])  # sub-env 2 = seed 2, next episode


RUN = """
import sys, numpy as np, rlflow
envs = rlflow.make_vec("TGV", 300, decisions=4)
obs, _ = envs.reset(seed=5)
rng = np.random.default_rng(1)
out = [obs]
for _ in range(9):
    out += list(envs.step(rng.uniform(-1, 1, (300, 2)))[:4])
print(envs._sim.chunks, np.concatenate([np.ravel(np.asarray(x, dtype=float)) for x in out]).tobytes().hex())
"""


def test_results_do_not_depend_on_the_number_of_threads():
    def run(threads: int) -> tuple[str, str]:
        env = {**os.environ, "RAYON_NUM_THREADS": str(threads)}
        out = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True, env=env, check=True)
        chunks, data = out.stdout.split()
        return chunks, data

    (c1, one), (c3, three) = run(1), run(3)
    assert (c1, c3) == ("1", "3")
    assert one == three


def longest_pause_beside(call) -> tuple[float, float]:
    """Run `call` in a thread while this thread runs a Python loop; return
    the call's duration and the longest pause of the loop during it."""
    window: list[float] = []
    done = threading.Event()

    def work():
        window.append(time.perf_counter())
        call()
        window.append(time.perf_counter())
        done.set()

    pauses: list[tuple[float, float]] = []
    t = threading.Thread(target=work)
    last = time.perf_counter()
    t.start()
    while not done.is_set():
        now = time.perf_counter()
        if now - last > 1e-3:
            pauses.append((last, now))
        last = now
    t.join()
    t0, t1 = window
    inside = [min(b, t1) - max(a, t0) for a, b in pauses if b > t0 and a < t1]
    return t1 - t0, max(inside, default=0.0)


@pytest.mark.parametrize("what", ["step", "evaluate"])
def test_long_calls_release_the_interpreter(what):
    # Had the call held the interpreter, this thread's loop would stop for
    # the whole call; scheduling alone never pauses it for half of it.
    if what == "step":
        envs = rlflow.make_vec("TGV", 100_000)
        envs.reset(seed=0)
        a = np.tile([0.0, 1.0], (100_000, 1))
        call = lambda: envs.step(a)  # noqa: E731
    else:
        call = lambda: rlflow.evaluate("TGV", rlflow.policies.naive(), 8000)  # noqa: E731
    duration, pause = longest_pause_beside(call)
    assert duration > 0.05, "the call is too short to tell"
    assert pause < 0.5 * duration, f"the loop stopped for {pause:.3f} s of a {duration:.3f} s call"
