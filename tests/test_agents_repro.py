"""Reproduction: on one machine, a run is a function of its command line: the same
seed gives bit-identical weights and statistics, in this process or a fresh interpreter;
meta.json records what a rerun elsewhere would need to match."""

import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.training.train import parse_args, train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ARGS = [
    "--timesteps",
    "1024",
    "--n-envs",
    "4",
    "--checkpoint-every",
    "512",
    "--eval-episodes",
    "0",
    "--no-progress",
    "--hyperparams",
    json.dumps({"n_steps": 64, "batch_size": 64, "n_epochs": 2}),
]


def _weights(run: Path):
    from stable_baselines3 import PPO

    model = PPO.load(run / "model.zip", device="cpu")
    with open(run / "vecnormalize.pkl", "rb") as f:
        vn = pickle.load(f)
    w = {k: v.numpy().copy() for k, v in model.policy.state_dict().items()}
    w.update(obs_mean=vn.obs_rms.mean, obs_var=vn.obs_rms.var, ret_var=vn.ret_rms.var)
    return w


def _identical(a, b) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k]) and a[k].dtype == b[k].dtype for k in a
    )


@pytest.mark.slow
def test_same_seed_gives_bit_identical_weights_in_process_and_in_a_fresh_interpreter(tmp_path):
    train(parse_args([*ARGS, "--seed", "3", "--out", str(tmp_path / "a")]))
    r = subprocess.run(
        [sys.executable, "train.py", *ARGS, "--seed", "3", "--out", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    a, b = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert _identical(a, b)
    # Not vacuous: another seed trains other weights.
    train(parse_args([*ARGS, "--seed", "4", "--out", str(tmp_path / "c")]))
    assert not _identical(a, _weights(tmp_path / "c"))

    meta = json.loads((tmp_path / "b" / "meta.json").read_text())
    for dist in ("python", "numpy", "numba", "torch", "stable-baselines3", "gymnasium"):
        assert meta["versions"][dist], dist
    assert meta["cpu"] and meta["torch_threads"] == 1
    assert meta["train_seconds"] > 0 and meta["status"] == "done"
    assert meta["command"].startswith("python train.py") and "--seed 3" in meta["command"]
    assert meta["seed"] == 3 and meta["env_id"] == "CPABicycleFullRange-v1"  # the main job's
    assert meta["timesteps"] >= 1024


@pytest.mark.slow
def test_torch_threads_flag_is_recorded_and_a_two_thread_run_is_bit_reproducible(tmp_path):
    args = [*ARGS, "--seed", "5", "--torch-threads", "2"]
    train(parse_args([*args, "--out", str(tmp_path / "a")]))
    train(parse_args([*args, "--out", str(tmp_path / "b")]))
    assert _identical(_weights(tmp_path / "a"), _weights(tmp_path / "b"))
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    assert meta["torch_threads"] == 2
    import torch

    assert torch.get_num_threads() == 2  # train() set it; restore the suite's
    torch.set_num_threads(1)


def test_torch_threads_flag_is_validated():
    with pytest.raises(SystemExit):
        parse_args([*ARGS, "--torch-threads", "0", "--out", "/nonexistent/x"])


@pytest.mark.slow
def test_a_resumed_run_with_another_seed_trains_other_weights(tmp_path):
    """--seed on --resume reseeds (SB3's load alone reseeds with the checkpoint's seed, so
    two fine-tunings that asked for seeds 20 and 21 were one run)."""
    base = [*ARGS, "--seed", "3", "--timesteps", "512"]
    train(parse_args([*base, "--out", str(tmp_path / "a")]))
    ckpt = tmp_path / "a" / "model.zip"
    runs = {}
    for s in (20, 21, 20):
        out = tmp_path / f"r{s}-{len(runs)}"
        train(
            parse_args(
                [
                    *ARGS,
                    "--resume",
                    str(ckpt),
                    "--seed",
                    str(s),
                    "--timesteps",
                    "1024",
                    "--out",
                    str(out),
                ]
            )
        )
        runs[(s, len(runs))] = _weights(out)
    (a, b, c) = runs.values()
    assert not _identical(a, b)
    assert _identical(a, c)


def test_lin_schedules_decay_the_learning_rate_to_zero_and_bad_ones_are_refused(tmp_path):
    from cpa_gym_agents.training.train import UsageError

    hp = {"n_steps": 64, "batch_size": 64, "n_epochs": 1, "learning_rate": "lin_3e-4"}
    args = [*ARGS[:-1], json.dumps(hp), "--timesteps", "256", "--seed", "0"]
    model, _, _ = train(parse_args([*args, "--out", str(tmp_path / "lin")]))
    assert model.lr_schedule(1.0) == pytest.approx(3e-4)
    assert model.lr_schedule(0.25) == pytest.approx(0.75e-4)
    assert model.lr_schedule(0.0) == 0.0
    bad = json.dumps({**hp, "learning_rate": "exp_3e-4"})
    with pytest.raises(UsageError, match="lin_<number>"):
        train(parse_args([*ARGS[:-1], bad, "--out", str(tmp_path / "bad")]))


def test_the_foreach_adam_step_trains_the_same_weights_bit_for_bit(tmp_path, monkeypatch):
    import cpa_gym_agents.training.train as train_mod

    def weights(model, venv):
        w = {k: v.numpy().copy() for k, v in model.policy.state_dict().items()}
        w.update(obs_mean=venv.obs_rms.mean.copy(), ret_var=np.array(venv.ret_rms.var))
        return w

    model, venv, _ = train(parse_args([*ARGS, "--out", str(tmp_path / "foreach")]))
    assert [g["foreach"] for g in model.policy.optimizer.param_groups] == [True]
    fast = weights(model, venv)
    monkeypatch.setattr(train_mod, "foreach_optimizers", lambda model: 0)
    model, venv, _ = train(parse_args([*ARGS, "--out", str(tmp_path / "single")]))
    assert not model.policy.optimizer.param_groups[0]["foreach"]
    assert _identical(fast, weights(model, venv))
