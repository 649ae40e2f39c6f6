"""The same physics: episodes stepped through the Python API are the Rust
evaluator's episodes, and `rlflow.evaluate` is `rlflow-cli eval --json`."""

from __future__ import annotations

import numpy as np
import pytest

import rlflow
from rlflow import policies

ENVS = ["TGV", "ABC", "TURB"]


def env_kwargs(name: str, turb_dir) -> dict:
    # The evaluator judges on the test part of TURB's record, as the CLI does.
    return {"data_dir": turb_dir, "split": "test"} if name == "TURB" else {}


def python_episode(env: rlflow.FlowEnv, policy, seed: int, episode: int):
    """Step one episode in a Python loop: positions, rewards and the score."""
    obs, info = env.reset(seed=seed, options={"episode": episode})
    assert info["episode_index"] == episode
    positions, rewards = [env.position.copy()], []
    truncated = False
    while not truncated:
        obs, reward, _, truncated, info = env.step(policy(obs))
        positions.append(env.position.copy())
        rewards.append(reward)
    return np.array(positions), np.array(rewards), info["score"]


@pytest.mark.parametrize("name", ENVS)
@pytest.mark.parametrize("kind", ["naive", "surfing", "surfing_discrete"])
def test_an_episode_stepped_from_python_is_the_evaluators(name, kind, turb_dir):
    kw = env_kwargs(name, turb_dir)
    env = rlflow.make(name, **kw)
    policy = getattr(policies, kind)(env=env) if kind != "naive" else policies.naive(env=env)
    seed, episode = 7, 70  # episode 70 lies in the evaluator's second batch of 64
    pos, rewards, score = python_episode(env, policy, seed, episode)

    reference = rlflow.trajectory(env, policy, seed=seed, episode=episode)
    assert np.max(np.abs(pos - reference["positions"])) <= 1e-12
    assert np.max(np.abs(rewards - reference["rewards"])) <= 1e-12
    scores = rlflow.evaluate(env, policy, episodes=episode + 1, seed=seed).scores
    assert abs(score - scores[episode]) <= 1e-12
    assert abs(reference["score"] - scores[episode]) <= 1e-12
    v, T = env.handle.speed, env.handle.episode_time
    assert abs((pos[-1, -1] - pos[0, -1]) / (v * T) - score) <= 1e-12


def test_successive_episodes_of_one_seed_are_the_evaluators_episodes_in_order():
    env = rlflow.make("TGV")
    surf = policies.surfing(2.0)
    scores = []
    for k in range(5):
        obs, info = env.reset(seed=3) if k == 0 else env.reset()
        assert info["episode_index"] == k
        truncated = False
        while not truncated:
            obs, _, _, truncated, info = env.step(surf(obs))
        scores.append(info["score"])
    np.testing.assert_array_equal(scores, rlflow.evaluate("TGV", surf, 5, seed=3).scores)


def test_wrapped_envs_are_evaluated_in_their_own_configuration():
    import gymnasium as gym

    wrapped = gym.make("rlflow/TGV-v0", decision_interval=0.5)
    surf = policies.surfing(env=wrapped)
    r = rlflow.evaluate(wrapped, surf, 100, seed=0)
    assert r.scores.shape == (100,) and surf.env == "TGV"
    np.testing.assert_array_equal(r.scores, rlflow.evaluate("TGV", surf, 100, seed=0, decision_interval=0.5).scores)


def test_a_python_callable_policy_is_evaluated_like_the_native_one():
    surf = policies.surfing(2.0)
    native = rlflow.evaluate("TGV", surf, 200, seed=1)
    wrapped = rlflow.evaluate("TGV", lambda obs: surf(obs), 200, seed=1)
    np.testing.assert_array_equal(native.scores, wrapped.scores)
    assert (native.mean, native.ci95) == (wrapped.mean, wrapped.ci95)


def test_a_policy_that_keeps_its_batch_on_itself_is_called_one_batch_at_a_time():
    # SB3's policies keep the action distribution of the batch in flight on
    # the policy object, and torch releases the GIL: evaluated from several
    # threads at once, two batches swapped actions (or shapes). This one
    # does the same, and sleeps (releasing the GIL) between the two.
    import time

    class KeepsItsBatch:
        def predict(self, obs, deterministic=True):
            self.batch = obs
            time.sleep(0.0005)
            return np.tile([0.0, 1.0], (len(self.batch), 1)), None

    # 2000 episodes: batches of 64 and a last one of 16, on the evaluator's threads.
    racy = rlflow.evaluate("TGV", KeepsItsBatch(), 2000, seed=4)
    naive = rlflow.evaluate("TGV", policies.naive(env="TGV"), 2000, seed=4)
    np.testing.assert_array_equal(racy.scores, naive.scores)


def test_surfing_is_expm_of_the_observed_gradient():
    # An independent check of the formula p ∝ expm(τ G)ᵀ ẑ: Taylor series in numpy.
    def expm(m: np.ndarray) -> np.ndarray:
        out, term = np.eye(len(m)), np.eye(len(m))
        for k in range(1, 60):
            term = term @ m / k
            out = out + term
        return out

    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.normal(size=2) * 0.5
        g = np.array([[a, b], [-b, -a]])  # TGV's pair observable (a, b) stands for this gradient
        want = expm(2.0 * g)[-1]
        want /= np.linalg.norm(want)
        got = policies.surfing(2.0, env="TGV")(np.array([a, b]))
        np.testing.assert_allclose(got, want, atol=1e-12)
        w = rng.normal(size=3)
        half = 0.5 * w
        omega = np.array([[0, -half[2], half[1]], [half[2], 0, -half[0]], [-half[1], half[0], 0]])
        want = expm(0.72 * omega)[-1]
        np.testing.assert_allclose(policies.surfing(0.72, env="ABC")(w), want / np.linalg.norm(want), atol=1e-12)


def test_naive_scores_one_in_still_water_and_about_one_in_tgv():
    r = rlflow.evaluate("TGV", policies.naive(), 1000, seed=1)
    assert abs(r.mean - 1.0) < 2 * r.ci95 + 0.02
    # The paper's surfing reference: 1.46 ± 0.01 (4000 episodes, TGV, τ = 2).
    s = rlflow.evaluate("TGV", policies.surfing(2.0), 4000, seed=0)
    assert abs(s.mean - 1.46) < s.ci95 + 0.01


@pytest.mark.parametrize(
    ("policy", "cli_policy", "tau", "env"),
    [
        (policies.naive(), "naive", None, "TGV"),
        (policies.surfing(2.0), "surf", 2.0, "TGV"),
        (policies.surfing_discrete(2.0), "surf-discrete", 2.0, "TGV"),
        (policies.surfing(0.72, env="ABC"), "surf", 0.72, "ABC"),
        (policies.naive(env="ABC"), "naive", None, "ABC"),
        (policies.surfing(0.23, env="TURB"), "surf", 0.23, "TURB"),
    ],
)
def test_evaluate_equals_the_cli(policy, cli_policy, tau, env, cli, turb_dir):
    episodes, seed = 300, 11
    args = ["eval", cli_policy, env, "--episodes", str(episodes), "--seed", str(seed)]
    kw = {}
    if tau is not None:
        args += ["--tau", str(tau)]
    if env == "TURB":
        args += ["--data-dir", str(turb_dir)]
        kw["data_dir"] = turb_dir
    doc = cli(*args)
    r = rlflow.evaluate(env, policy, episodes, seed, **kw)
    assert (doc["env"], doc["episodes"], doc["split"]) == (r.env, r.episodes, r.split)
    assert abs(r.mean - doc["mean"]) <= 1e-12 and abs(r.ci95 - doc["ci95"]) <= 1e-12
    assert r["mean"] == r.mean


def test_saved_models_evaluate_as_the_cli_evaluates_them(cli, repo, tmp_path):
    # A model the repository ships, and one the CLI trains now (QL: a second).
    shipped = repo / "docs" / "data" / "ppo-tgv.json"
    trained = tmp_path / "ql-tgv.json"
    cli("train", "ql", "TGV", "--episodes", "300", "--seed", "2", "--out", str(trained))
    for path in (shipped, trained):
        model = rlflow.load_model(path)
        assert model.env == "TGV"
        doc = cli("eval", f"model:{path}", "TGV", "--episodes", "200", "--seed", "4")
        r = rlflow.evaluate("TGV", model, 200, 4)
        assert abs(r.mean - doc["mean"]) <= 1e-12 and abs(r.ci95 - doc["ci95"]) <= 1e-12


def test_the_zoo_loads_a_bundles_best_agent_as_the_cli_names_it(cli, tmp_path, monkeypatch):
    # A bundle of two QL seeds, written by hand in the format `rlflow-cli
    # export` writes, read by both the CLI (`zoo:`) and rlflow.zoo.
    import hashlib
    import json

    cell = tmp_path / "bundle" / "ql-TGV-paper-300"
    cell.mkdir(parents=True)
    jobs = []
    for seed in (0, 1):
        model = cell / f"seed{seed}.model.json"
        cli("train", "ql", "TGV", "--episodes", "300", "--seed", str(seed), "--eval-episodes", "50", "--out", str(model))
        r = rlflow.evaluate("TGV", rlflow.load_model(model), 50, 0)
        curve = cell / f"seed{seed}.curve.csv"
        curve.write_text("episode,score,eval\n300,1.0,\n")
        jobs.append({
            "config": 0, "seed": seed, "episodes": 300, "best_episode": 300, "best_curve_score": 1.0,
            "eval_mean": r.mean, "eval_ci95": r.ci95, "eval_episodes": 50, "cpu_s": None, "host": None,
            "model": f"ql-TGV-paper-300/seed{seed}.model.json",
            "model_sha256": hashlib.sha256(model.read_bytes()).hexdigest(),
            "curve": f"ql-TGV-paper-300/seed{seed}.curve.csv",
            "curve_sha256": hashlib.sha256(curve.read_bytes()).hexdigest(), "curve_points": 1,
        })
    spec = {"algo": "ql", "env": "TGV", "seeds": 2, "episodes": 300, "overrides": [], "variant": "paper",
            "best": {"rule": "curve_peak"},
            "options": {"curve_every": 100, "checkpoint_every": 1000, "eval_episodes": 50, "compare_rules": False}}
    manifest = {"format": 1, "written_by": "test", "baselines": [],
                "experiments": [{"spec": spec, "dir": "ql-TGV-paper-300", "resolved": None, "jobs": jobs}]}
    (tmp_path / "bundle" / "bundle.json").write_text(json.dumps(manifest))
    monkeypatch.setenv("RLFLOW_ZOO", str(tmp_path / "bundle"))

    best = max(jobs, key=lambda j: j["eval_mean"])
    [agent] = rlflow.zoo.agents()
    assert (agent.algo, agent.env, agent.seed) == ("ql", "TGV", best["seed"])
    policy = rlflow.zoo.load("ql", "TGV")
    mine = rlflow.evaluate("TGV", policy, 200, 4)
    doc = cli("eval", "zoo:ql/TGV", "TGV", "--episodes", "200", "--seed", "4")
    assert abs(mine.mean - doc["mean"]) <= 1e-12
    other = rlflow.zoo.load("ql", "TGV", seed=1 - best["seed"])
    doc = cli("eval", f"zoo:ql/TGV/seed{1 - best['seed']}", "TGV", "--episodes", "200", "--seed", "4")
    assert abs(rlflow.evaluate("TGV", other, 200, 4).mean - doc["mean"]) <= 1e-12
    with pytest.raises(KeyError, match="no ppo ABC agent"):
        rlflow.zoo.load("ppo", "ABC")
    with pytest.raises(KeyError, match="no seed 7"):
        rlflow.zoo.load("ql", "TGV", seed=7)
    model_file = tmp_path / "bundle" / best["model"]
    model_file.write_bytes(model_file.read_bytes().replace(b"{", b"{ ", 1))
    with pytest.raises(ValueError, match="sha256"):
        rlflow.zoo.load("ql", "TGV")
