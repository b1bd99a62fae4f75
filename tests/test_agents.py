"""Agents: baselines, the shipped policy, evaluation and a short train/save/resume cycle."""

import json
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.evaluation.evaluate import main as evaluate_main
from cpa_gym_agents.policies.baselines import LQRPolicy, PassivePolicy  # noqa: E402
from cpa_gym_agents.policies.loading import load_policy  # noqa: E402
from cpa_gym_agents.policies.mirror import MirrorRunningMeanStd  # noqa: E402
from cpa_gym_agents.rollouts.episodes import evaluate  # noqa: E402
from cpa_gym_agents.rollouts.metrics import summarize  # noqa: E402
from cpa_gym_agents.rundir import (  # noqa: E402
    checkpoint_model,
    checkpoint_stats,
    checkpoint_steps,
    latest_checkpoint,
    stats_for,
)
from cpa_gym_agents.tasks import make_env, task_info  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained" / "v0" / "ppo"  # a CPABicycle-v0 policy
FRESH_SEED = 7_000_000  # disjoint from training (0..), EvalCallback (1e6..) and train.py's eval


@pytest.fixture(scope="module")
def env():
    return make_env()


@pytest.mark.slow
def test_shipped_ppo_balances_below_the_weave_speed_on_course():
    """The shipped ppo on CPABicycle-v1, 200 episodes on seeds only this test uses, targets
    drawn from the default range: >= 99 % balanced (heading criterion included), all
    survive."""
    policy = load_policy(ROOT / "agents" / "pretrained" / "ppo")
    assert policy.env_id == "CPABicycle-v1"
    s = summarize(evaluate(policy, 200, 9_100_000, env_id="CPABicycle-v1"))["overall"]
    assert s["success"] >= 0.99, s
    assert s["survival"] == 1.0


def test_passive_fails_where_lqr_succeeds_at_low_speed(env):
    speeds = [0.6 * task_info(env).weave_speed]
    passive = summarize(evaluate(PassivePolicy(), 10, FRESH_SEED, speeds=speeds))["overall"]
    lqr = summarize(evaluate(LQRPolicy.from_env(env), 10, FRESH_SEED, speeds=speeds))["overall"]
    assert passive["success"] == 0.0 and passive["survival"] == 0.0
    assert lqr["success"] == 1.0 and lqr["survival"] == 1.0


def test_lqr_gain_schedule_interpolates_the_analysis_gains(env):
    from cpa_gym.analysis.control import heading_lqr_gain, lqr_gain

    pol = LQRPolicy.from_env(env)
    bike = task_info(env).bike
    for chi in (20.0, 55.5, 64.0):
        np.testing.assert_allclose(
            pol.gain(np.array([chi]))[0][:4], lqr_gain(bike, chi).ravel(), rtol=2e-2
        )
        np.testing.assert_allclose(
            pol.gain(np.array([chi]))[0][4], heading_lqr_gain(bike, chi)[0, 4], rtol=2e-2
        )
    flat = LQRPolicy.from_env(env, heading=False)  # the 4-state LQR, no heading loop
    for chi in (20.0, 55.5, 64.0):
        np.testing.assert_allclose(
            flat.gain(np.array([chi]))[0], np.r_[lqr_gain(bike, chi).ravel(), 0.0], rtol=2e-2
        )


def test_load_policy_rejects_corrupt_and_mismatched_files(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not an SB3 model"):
        load_policy(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nothing")
    # A model of another environment: right file format, wrong spaces.
    import gymnasium as gym
    from stable_baselines3 import PPO

    m = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, batch_size=64, device="cpu")
    other = tmp_path / "other"
    other.mkdir()
    m.save(other / "model.zip")
    with pytest.raises(ValueError, match="not the CPA bicycle tasks"):
        load_policy(other, normalize=False, trust_pickle=True)  # an SB3 .zip is a pickle


def test_evaluate_cli_writes_json_and_rejects_bad_arguments(tmp_path, capsys):
    out = tmp_path / "lqr.json"
    assert (
        evaluate_main(
            [
                "--policy",
                "lqr",
                "--episodes",
                "3",
                "--seed",
                "1",
                "--speeds",
                "2.5",
                "--max-roll",
                "10",
                "--json",
                str(out),
                "--plot",
                str(tmp_path / "p.png"),
            ]
        )
        == 0
    )
    d = json.loads(out.read_text())
    assert list(d["policies"]) == ["lqr"] and len(d["policies"]["lqr"]["episodes"]) == 3
    assert d["policies"]["lqr"]["summary"]["by_speed"]["2.5"]["episodes"] == 3
    assert (tmp_path / "p.png").stat().st_size > 1000
    for bad in (
        ["--policy", "lqr", "--episodes", "0"],
        ["--policy", "lqr", "--max-roll", "45"],
        ["--policy", str(tmp_path / "missing")],
        ["--episodes", "3"],
    ):
        with pytest.raises(SystemExit) as e:
            evaluate_main(bad)
        assert e.value.code == 2


@pytest.mark.slow
def test_train_saves_loads_resumes_and_evaluates(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        "--env",
        "CPABicycle-v1",
        "--timesteps",
        "2048",
        "--n-envs",
        "4",
        "--checkpoint-every",
        "1024",
        "--eval-episodes",
        "4",
        "--no-progress",
        "--out",
        str(out),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    for f in ("model.zip", "vecnormalize.pkl", "meta.json", "eval.json", "success_vs_speed.png"):
        assert (out / f).exists(), f
    table = {
        line.split()[0]: line.split()
        for line in r.stdout.splitlines()
        if line.split() and line.split()[0] in ("ppo", "lqr", "passive")
    }
    assert set(table) == {"ppo", "lqr", "passive"}
    assert table["lqr"][1:4] == ["4", "100.0%", "100.0%"]  # episodes, balanced, survived
    ckpt = checkpoint_model(out, 1024)
    assert ckpt.exists() and checkpoint_stats(out, 1024).exists()
    for d in (out, out / "checkpoints", out / "eval"):  # atomic writes leave no debris
        assert not list(d.glob(".*tmp*"))
    policy = load_policy(out)
    assert policy.act(np.zeros((3, 9), np.float32)).shape == (3, 2)

    out2 = tmp_path / "resumed"
    r = subprocess.run(
        cmd[:-1] + [str(out2), "--resume", str(ckpt), "--timesteps", "3072"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert "resumed from" in r.stdout
    meta = json.loads((out2 / "meta.json").read_text())
    assert meta["timesteps"] >= 3072


def _complete_checkpoints(out):
    """The checkpoints in ``out`` written with their statistics."""
    return [
        z
        for z in (out / "checkpoints").glob("*.zip")
        if checkpoint_steps(z) and stats_for(z).exists()
    ]


def _train_until_killed(cmd, out, checkpoints):
    """Run the training command ``cmd`` until ``out`` holds ``checkpoints`` complete
    checkpoints (fail after 300 s), then SIGKILL it."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while time.time() < deadline:
            if len(_complete_checkpoints(out)) >= checkpoints:
                break
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoints written")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()


@pytest.mark.slow
def test_killed_run_resumes_from_its_last_checkpoint_with_its_statistics(tmp_path):
    """SIGKILL a training run after a few checkpoints, resume from the run directory: the
    newest complete checkpoint is used and its VecNormalize statistics carry on (the
    observation count continues from the checkpoint's instead of restarting)."""
    out = tmp_path / "run"
    base = [
        sys.executable,
        str(ROOT / "train.py"),
        "--n-envs",
        "4",
        "--checkpoint-every",
        "512",
        "--eval-episodes",
        "0",
        "--no-progress",
        "--out",
        str(out),
    ]
    _train_until_killed(base + ["--timesteps", "10000000"], out, checkpoints=3)
    ckpt = latest_checkpoint(out)
    steps = checkpoint_steps(ckpt)
    with open(stats_for(ckpt), "rb") as f:
        saved = pickle.load(f)
    r = subprocess.run(
        base[:-1]
        + [str(tmp_path / "resumed"), "--resume", str(out), "--timesteps", str(steps + 1024)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert f"resumed from {ckpt}" in r.stdout
    with open(tmp_path / "resumed" / "vecnormalize.pkl", "rb") as f:
        final = pickle.load(f)
    # The task's recipe trains the symmetric policy, whose statistics count each observation
    # with its mirror image: 1024 more env steps on 4 envs = 256 more batches of 8.
    assert isinstance(saved.obs_rms, MirrorRunningMeanStd)
    assert isinstance(final.obs_rms, MirrorRunningMeanStd)
    assert final.obs_rms.count == pytest.approx(saved.obs_rms.count + 2 * 1024, abs=16)


def test_resume_rejects_a_corrupt_checkpoint(tmp_path):
    ck = checkpoint_model(tmp_path, 100)
    ck.parent.mkdir()
    ck.write_bytes(b"garbage")
    checkpoint_stats(tmp_path, 100).write_bytes(b"garbage")
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "--resume",
            str(ck),
            "--out",
            str(tmp_path / "o"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert r.returncode != 0
    assert "cannot resume from" in r.stderr


def test_predict_follows_sb3s_convention_for_policies_and_baselines(env):
    """One observation in, (action, state) out, as SB3's model.predict: code written for an
    SB3 model runs unchanged; a batch gives a batch; act() is the batch form."""
    policy = load_policy(ROOT / "agents" / "pretrained" / "ppo")
    v1 = make_env("CPABicycle-v1")
    obs, _ = v1.reset(seed=3)
    action, state = policy.predict(obs, deterministic=True)
    assert action.shape == (2,) and state is None
    np.testing.assert_array_equal(action, policy.act(obs[None])[0])
    batch, _ = policy.predict(np.stack([obs, obs]))
    assert batch.shape == (2, 2)
    sampled, _ = policy.predict(obs, deterministic=False)  # SB3's stochastic actions
    assert sampled.shape == (2,) and not np.array_equal(sampled, action)
    for base in (PassivePolicy(), LQRPolicy.from_env(env)):
        o, _ = env.reset(seed=0)
        a, s = base.predict(o, episode_start=[True])
        assert a.shape == (2,) and s is None
    with pytest.raises(ValueError, match="one flag per observation"):
        policy.predict(obs, episode_start=[True, False])
    # The loop of SB3's documentation, unchanged:
    obs, _ = v1.reset(seed=4)
    for _ in range(5):
        action, _states = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = v1.step(action)
    assert not terminated
