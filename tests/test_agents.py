"""Agents: baselines, the shipped policy, evaluation and a short train/save/resume cycle."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.baselines import LQRPolicy, PassivePolicy  # noqa: E402
from agents.evaluate import _make_env, evaluate, main as evaluate_main, summarize  # noqa: E402
from agents.policies import load_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained" / "ppo"
FRESH_SEED = 7_000_000  # disjoint from training (0..), EvalCallback (1e6..) and train.py's eval


@pytest.fixture(scope="module")
def env():
    return _make_env({})


@pytest.mark.slow
def test_shipped_ppo_balances_below_the_weave_speed():
    """100 fresh-seed episodes at targets drawn from the default range: >= 95% success."""
    res = evaluate(load_policy(PRETRAINED), 100, FRESH_SEED)
    assert all(r["max_speed"] <= r["weave_speed"] for r in res if r["success"])
    assert summarize(res)["overall"]["success_rate"] >= 0.95


def test_passive_fails_where_lqr_succeeds_at_low_speed(env):
    speeds = [0.6 * env.cfg.weave_speed]
    passive = summarize(evaluate(PassivePolicy(), 10, FRESH_SEED, speeds=speeds))
    lqr = summarize(evaluate(LQRPolicy.from_env(env), 10, FRESH_SEED, speeds=speeds))
    assert passive["overall"]["success_rate"] == 0.0
    assert lqr["overall"]["success_rate"] == 1.0


def test_lqr_gain_schedule_interpolates_the_analysis_gains(env):
    from cpa_gym.analysis.control import lqr_gain
    pol = LQRPolicy.from_env(env)
    for chi in (20.0, 55.5, 64.0):
        np.testing.assert_allclose(pol.gain(np.array([chi]))[0], lqr_gain(env.cfg.bike, chi).ravel(),
                                   rtol=2e-2)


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
    with pytest.raises(ValueError, match="not CPABicycle-v0"):
        load_policy(other)


def test_evaluate_cli_writes_json_and_rejects_bad_arguments(tmp_path, capsys):
    out = tmp_path / "lqr.json"
    assert evaluate_main(["--policy", "lqr", "--episodes", "3", "--seed", "1", "--speeds", "2.5",
                          "--max-roll", "10", "--json", str(out), "--plot",
                          str(tmp_path / "p.png")]) == 0
    d = json.loads(out.read_text())
    assert d["policy"] == "lqr" and len(d["episodes"]) == 3
    assert (tmp_path / "p.png").stat().st_size > 1000
    for bad in (["--policy", "lqr", "--episodes", "0"], ["--policy", "lqr", "--max-roll", "45"],
                ["--policy", str(tmp_path / "missing")], ["--episodes", "3"]):
        with pytest.raises(SystemExit) as e:
            evaluate_main(bad)
        assert e.value.code == 2


@pytest.mark.slow
def test_train_saves_loads_resumes_and_evaluates(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), "--timesteps", "2048", "--n-envs", "4",
           "--checkpoint-every", "1024", "--eval-episodes", "4", "--no-progress", "--out",
           str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    for f in ("model.zip", "vecnormalize.pkl", "meta.json", "eval.json", "success_vs_speed.png"):
        assert (out / f).exists(), f
    assert "passive" in r.stdout and "lqr" in r.stdout
    ckpt = out / "checkpoints" / "ckpt_1024_steps.zip"
    assert ckpt.exists() and (out / "checkpoints" / "ckpt_vecnormalize_1024_steps.pkl").exists()
    assert not list((out / "checkpoints").glob(".*tmp*"))   # atomic writes leave no debris
    policy = load_policy(out)
    assert policy.predict(np.zeros((3, 8), np.float32)).shape == (3, 2)

    out2 = tmp_path / "resumed"
    r = subprocess.run(cmd[:-1] + [str(out2), "--resume", str(ckpt), "--timesteps", "3072"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "resumed from" in r.stdout
    meta = json.loads((out2 / "meta.json").read_text())
    assert meta["timesteps"] >= 3072


@pytest.mark.slow
def test_killed_run_resumes_from_its_last_checkpoint_with_its_statistics(tmp_path):
    """SIGKILL a training run after a few checkpoints, resume from the run directory: the
    newest complete checkpoint is used and its VecNormalize statistics carry on (the
    observation count continues from the checkpoint's instead of restarting)."""
    import pickle
    import signal
    import time

    from agents.callbacks import latest_checkpoint

    out = tmp_path / "run"
    base = [sys.executable, str(ROOT / "train.py"), "--n-envs", "4", "--checkpoint-every",
            "512", "--eval-episodes", "0", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(base + ["--timesteps", "10000000"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while time.time() < deadline:
            if len(list((out / "checkpoints").glob("ckpt_vecnormalize_*.pkl"))) >= 3:
                break
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoints written")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ckpt = latest_checkpoint(out)
    steps = int(ckpt.name.split("_")[1])
    with open(ckpt.with_name(f"ckpt_vecnormalize_{steps}_steps.pkl"), "rb") as f:
        saved = pickle.load(f)
    r = subprocess.run(base[:-1] + [str(tmp_path / "resumed"), "--resume", str(out),
                                    "--timesteps", str(steps + 1024)],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    assert f"resumed from {ckpt}" in r.stdout
    with open(tmp_path / "resumed" / "vecnormalize.pkl", "rb") as f:
        final = pickle.load(f)
    # 1024 more env steps on 4 envs = 256 more batches of 4 observations.
    assert final.obs_rms.count == pytest.approx(saved.obs_rms.count + 1024, abs=8)


def test_resume_rejects_a_corrupt_checkpoint(tmp_path):
    ck = tmp_path / "ckpt_100_steps.zip"
    ck.write_bytes(b"garbage")
    (tmp_path / "ckpt_vecnormalize_100_steps.pkl").write_bytes(b"garbage")
    r = subprocess.run([sys.executable, str(ROOT / "train.py"), "--resume", str(ck),
                        "--out", str(tmp_path / "o"), "--no-progress"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode != 0
    assert "cannot resume from" in r.stderr
