"""Bad input raises a Python exception that names the value, never a crash."""

from __future__ import annotations

import numpy as np
import pytest

import rlflow


@pytest.mark.parametrize(
    ("call", "error", "pattern"),
    [
        (lambda: rlflow.make("TGW"), ValueError, r'unknown env "TGW" \(expected TGV, ABC, TURB'),
        (lambda: rlflow.make_vec("XYZ", 4), ValueError, r'unknown env "XYZ"'),
        (lambda: rlflow.make(3), TypeError, r"env=3"),
        (lambda: rlflow.make("TGV", speeed=1), ValueError, r'unknown env parameter "speeed" \(expected one of: v, dt'),
        (lambda: rlflow.make("TGV", v=-1), ValueError, r'invalid value "-1" for v'),
        (lambda: rlflow.make("TGV", dt=float("nan")), ValueError, r'invalid value "NaN" for dt'),
        (lambda: rlflow.make("TGV", decision_interval=0.015), ValueError, r'"0.015" for decision_interval'),
        (lambda: rlflow.make("TGV", decisions=0), ValueError, r'"0" for decisions'),
        (lambda: rlflow.make("TGV", observable="vorticity"), ValueError, r"observable vorticity does not exist in 2D"),
        (
            lambda: rlflow.make("TGV", observable="spin"),
            ValueError,
            r'invalid value "spin" for observable \(expected pair, triple, vorticity or gradient\)',
        ),
        (lambda: rlflow.make("TGV", split="validation"), ValueError, r'"validation" for split'),
        (lambda: rlflow.make("TGV", v=True), TypeError, r"override v=True"),
        (lambda: rlflow.make("TGV", v=[1, 2]), TypeError, r"override v=\[1, 2\]"),
        (lambda: rlflow.make_vec("TGV", 0), ValueError, r"num_envs=0"),
        # Sizes no machine holds are refused, not handed to the allocator
        # (which aborts the interpreter).
        (lambda: rlflow.make_vec("TGV", 10**12), ValueError, r"num_envs=1000000000000: expected an integer in \[1, 1048576\]"),
        (lambda: rlflow.make_vec("TGV", 2**70), ValueError, r"num_envs=1180591620717411303424"),
        (lambda: rlflow.make_vec("TGV", 2, autoreset_mode="sometimes"), ValueError, r"autoreset_mode='sometimes'"),
        (lambda: rlflow.make("TGV").reset(seed=-1), ValueError, r"seed=-1"),
        (lambda: rlflow.make("TGV").reset(seed=2**64), ValueError, r"seed=18446744073709551616"),
        (lambda: rlflow.make("TGV").reset(seed=1.5), TypeError, r"seed=1.5"),
        (lambda: rlflow.make("TGV").reset(options={"episode": 2**41}), ValueError, r"episode 2199023255552"),
        (lambda: rlflow.make("TGV").reset(options={"start": 1}), ValueError, r"unknown reset options \['start'\]"),
        (lambda: rlflow.make("TGV").step([0.0, 1.0]), ValueError, r"step\(\) before reset\(\)"),
        (lambda: rlflow.policies.surfing(-1.0), ValueError, r"invalid tau -1"),
        (lambda: rlflow.policies.surfing(), ValueError, r"surf needs tau"),
        (lambda: rlflow.policies.naive(env="TGX"), ValueError, r'unknown env "TGX"'),
        (lambda: rlflow.policies.naive()(np.zeros(3)), ValueError, r"length 3 is ABC's vorticity or TURB's"),
        (lambda: rlflow.policies.naive()(np.zeros(5)), ValueError, r"observes 5 numbers"),
        (lambda: rlflow.policies.naive()(np.zeros((2, 2, 2))), ValueError, r"shape \(2, 2, 2\)"),
        (lambda: rlflow.policies.surfing(2.0)([np.nan, 0.0]), ValueError, r"component 0 is NaN"),
        (lambda: rlflow.evaluate("TGV", rlflow.policies.naive(), 0), ValueError, r"episodes=0"),
        (
            lambda: rlflow.evaluate("TGV", rlflow.policies.naive(), 10**15),
            ValueError,
            r"episodes=1000000000000000: expected an integer in \[1, 10000000\]",
        ),
        (lambda: rlflow.evaluate("TGV", rlflow.policies.naive(), 2**40), ValueError, r"episodes=1099511627776"),
        (lambda: rlflow.evaluate("TGV", 42), TypeError, r"policy 42"),
        (
            lambda: rlflow.evaluate("ABC", rlflow.policies.surfing(1.0, env="TGV"), 10),
            ValueError,
            r"surf was made for TGV \(observable pair\) but the environment is ABC \(observable vorticity\)",
        ),
        (lambda: rlflow.load_model("/nonexistent/model.json"), OSError, r"cannot read model /nonexistent/model.json"),
    ],
)
def test_bad_input_raises_naming_the_value(call, error, pattern):
    with pytest.raises(error, match=pattern):
        call()


@pytest.mark.parametrize(
    ("action", "error", "pattern"),
    [
        ([0.0, 1.0, 0.0], ValueError, r"action of shape \(3,\): expected \(2,\)"),
        ([[0.0, 1.0]], ValueError, r"action of shape \(1, 2\): expected \(2,\)"),
        (1.0, ValueError, r"action of shape \(\): expected \(2,\)"),
        ([np.nan, 1.0], ValueError, r"action \[NaN, 1.0\] of sub-environment 0 is not finite"),
        ([np.inf, 1.0], ValueError, r"action \[inf, 1.0\] of sub-environment 0 is not finite"),
        (["up", "left"], TypeError, r"action \['up', 'left'\] is not an array of numbers"),
        (None, TypeError, r"action None is not an array of numbers"),
    ],
)
def test_bad_actions_are_refused_before_anything_moves(action, error, pattern):
    env = rlflow.make("TGV")
    env.reset(seed=0)
    before = env.position.copy()
    with pytest.raises(error, match=pattern):
        env.step(action)
    np.testing.assert_array_equal(env.position, before)
    env.step([0.0, 1.0])  # still usable


def test_bad_vector_actions_name_the_sub_environment():
    envs = rlflow.make_vec("ABC", 8)
    envs.reset(seed=0)
    a = np.tile([0.0, 0.0, 1.0], (8, 1))
    with pytest.raises(ValueError, match=r"actions of shape \(8, 2\): expected \(8, 3\)"):
        envs.step(a[:, :2])
    a[5, 1] = np.nan
    with pytest.raises(ValueError, match=r"action \[0.0, NaN, 1.0\] of sub-environment 5 is not finite"):
        envs.step(a)
    with pytest.raises(ValueError, match=r"7 seeds for 8 sub-environments"):
        envs.reset(seed=list(range(7)))


def test_a_damaged_model_file_is_refused(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"format": "rlflow-model", "version": 99}')
    with pytest.raises(ValueError, match=r"cannot load model .*m.json"):
        rlflow.load_model(p)
    p.write_text("not json")
    with pytest.raises(ValueError, match=r"not an rlflow model"):
        rlflow.load_model(p)


def test_a_policy_that_raises_inside_evaluate_raises_out_of_it():
    def broken(obs):
        raise RuntimeError("policy exploded")

    with pytest.raises(RuntimeError, match="policy exploded"):
        rlflow.evaluate("TGV", broken, 100)

    # The evaluator's threads take batches of different sizes (64 and 36 of
    # 100 episodes); whichever fails first is the error raised.
    with pytest.raises(ValueError, match=r"directions of shape \((\d+), 3\) for \1 observations: expected \(\1, 2\)"):
        rlflow.evaluate("TGV", lambda obs: np.zeros((len(obs), 3)), 100)
    with pytest.raises(ValueError, match=r"returned NaN for component 1 of direction 0"):
        rlflow.evaluate("TGV", lambda obs: np.column_stack([np.zeros(len(obs)), np.full(len(obs), np.nan)]), 100)


@pytest.mark.parametrize(
    ("extreme", "plain"),
    [([1e308, 1e308], [1.0, 1.0]), ([1e-320, 0.0], [1.0, 0.0]), ([-1e-160, 3e-160], [-1.0, 3.0])],
)
def test_finite_actions_past_the_range_of_their_squares_swim_their_way(extreme, plain):
    # Their squares overflow or underflow, but the direction is defined:
    # they swim as the plain vector does, not as "do not swim".
    rewards = []
    for action in (extreme, plain, [0.0, 0.0]):
        env = rlflow.make("TGV")
        env.reset(seed=3)
        rewards.append(env.step(np.array(action))[1])
    assert rewards[0] == pytest.approx(rewards[1], abs=1e-12)
    assert rewards[0] != rewards[2]


def test_ctrl_c_stops_a_long_evaluation_with_a_native_policy():
    import signal
    import subprocess
    import sys
    import time

    # Python installs its KeyboardInterrupt handler only where SIGINT is not
    # ignored at start, and a process started in the background by a
    # non-interactive shell (`cmd &`, as CI runners may start this suite)
    # inherits SIGINT ignored; the interactive interpreter this test stands
    # for has the handler, so the child puts it back.
    code = (
        "import rlflow, signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "print('started', flush=True)\n"
        "try:\n"
        "    rlflow.evaluate('TGV', rlflow.policies.naive(), 10**7)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', flush=True)\n"
        "    sys.exit(7)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    assert p.stdout.readline().strip() == "started"
    time.sleep(1.5)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    try:
        rc = p.wait(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    took = time.monotonic() - t0
    assert rc == 7 and "interrupted" in p.stdout.read(), rc
    assert took < 5, f"Ctrl-C took {took:.1f} s"
