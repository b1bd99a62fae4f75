"""rl-baselines3-zoo runs on our configs unchanged: the README's zoo
commands, with only the budgets shrunk (``-n``, trial counts)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")

import pickle  # noqa: E402

import numpy as np  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from cpa_gym.envs import OBS_NAMES  # noqa: E402
from cpa_gym_agents.policies.mirror import ACTION_SIGNS, MirrorActorCriticPolicy, obs_signs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONF = "agents/configs/ppo.yaml"


def _run(args, timeout=600):
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    r = subprocess.run(
        [sys.executable, "-m", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    return r.stdout + r.stderr


def _enjoy(env_id, logs, *packages):
    """rl_zoo3.enjoy of the first run in ``logs``, deterministic, 200 steps, no window."""
    return _run(
        [
            "rl_zoo3.enjoy",
            "--algo",
            "ppo",
            "--env",
            env_id,
            "--gym-packages",
            *packages,
            "-f",
            str(logs),
            "--exp-id",
            "1",
            "-n",
            "200",
            "--no-render",
            "--deterministic",
        ]
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_id, extra",
    [
        ("CPABicycle-v0", []),  # the config block as it is
        ("CPABicycleFullRange-v0", ["--hyperparams", "n_envs:4"]),  # smaller first rollout
    ],
)
def test_zoo_train_then_enjoy(tmp_path, env_id, extra):
    logs = tmp_path / "logs"
    out = _run(
        [
            "rl_zoo3.train",
            "--algo",
            "ppo",
            "--env",
            env_id,
            "--gym-packages",
            "cpa_gym",
            "--conf-file",
            CONF,
            "-f",
            str(logs),
            "-n",
            "4096",
            "--seed",
            "0",
            "--eval-freq",
            "-1",
            "--log-interval",
            "-1",
            *extra,
        ]
    )
    assert "Normalization activated" in out  # our normalize block, read by the zoo
    run = logs / "ppo" / f"{env_id}_1"
    assert (run / f"{env_id}.zip").is_file()
    assert (run / env_id / "vecnormalize.pkl").is_file()
    out = _enjoy(env_id, logs, "cpa_gym")
    assert "Loading running average" in out  # replays with the saved statistics


@pytest.mark.slow
def test_zoo_optimize_two_trials_into_sqlite(tmp_path):
    db = tmp_path / "study.db"
    _run(
        [
            "rl_zoo3.train",
            "--algo",
            "ppo",
            "--env",
            "CPABicycle-v0",
            "--gym-packages",
            "cpa_gym",
            "--conf-file",
            CONF,
            "-f",
            str(tmp_path / "logs"),
            "-optimize",
            "--n-trials",
            "2",
            "--n-jobs",
            "1",
            "--sampler",
            "random",
            "--pruner",
            "none",
            "--storage",
            f"sqlite:///{db}",
            "--study-name",
            "cpa-ppo",
            "-n",
            "1024",
            "--n-evaluations",
            "1",
            "--eval-episodes",
            "2",
            "--hyperparams",
            "n_envs:1",
            "--seed",
            "0",
        ]
    )
    study = optuna.load_study(study_name="cpa-ppo", storage=f"sqlite:///{db}")
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 2
    assert all(t.value is not None for t in done)


def _check_the_saved_model_is_symmetric(run, env_id):
    """The zoo's model in ``run`` is a MirrorActorCriticPolicy, equivariant under the mirror,
    its statistics' odd observations at mean 0."""
    model = PPO.load(run / f"{env_id}.zip", device="cpu")
    assert isinstance(model.policy, MirrorActorCriticPolicy)
    signs = np.array(obs_signs(OBS_NAMES), np.float32)
    assert model.policy.obs_signs == list(signs)
    with open(run / env_id / "vecnormalize.pkl", "rb") as f:
        stats = pickle.load(f).obs_rms
    assert stats.count > 2048 and np.all(stats.mean[signs < 0] == 0.0)
    obs = np.random.default_rng(0).normal(size=(16, signs.size)).astype(np.float32)
    a, _ = model.predict(obs, deterministic=True)
    b, _ = model.predict(obs * signs, deterministic=True)
    np.testing.assert_allclose(b, a * np.array(ACTION_SIGNS, np.float32), atol=1e-6)


@pytest.mark.slow
def test_zoo_trains_and_enjoys_the_symmetric_full_range_recipe(tmp_path):
    """The issue's command, small: the shipped CPABicycleFullRange-v1 block names the
    symmetric policy by a class path and a callback the zoo imports; the saved model is
    equivariant under the mirror and its statistics keep the odd observations at mean 0."""
    env_id, logs = "CPABicycleFullRange-v1", tmp_path / "logs"
    _run(
        [
            "rl_zoo3.train",
            "--algo",
            "ppo",
            "--env",
            env_id,
            "--gym-packages",
            "cpa_gym",
            "cpa_gym_agents",
            "--conf-file",
            CONF,
            "-f",
            str(logs),
            "-n",
            "2048",
            "--seed",
            "0",
            "--eval-freq",
            "-1",
            "--log-interval",
            "-1",
            "--hyperparams",
            "n_envs:4",
        ]
    )
    _check_the_saved_model_is_symmetric(logs / "ppo" / f"{env_id}_1", env_id)
    out = _enjoy(env_id, logs, "cpa_gym", "cpa_gym_agents")
    assert "Loading running average" in out
