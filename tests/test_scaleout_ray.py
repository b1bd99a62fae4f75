"""Ray: a Tune sweep of train.py runs that finishes, is interrupted and
resumes without redoing finished trials; RLlib PPO through the native vector env, exported
to a policy cpa_gym_agents.evaluation.evaluate reads."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("ray")
pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "agents" / "configs" / "sweeps" / "smoke.yaml"


def _sweep(args, **kw):
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_ADDRESS="")
    env.pop("RAY_ADDRESS")
    return subprocess.Popen(
        [sys.executable, "-m", "cpa_gym_agents", "sweep", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def _started(run: Path) -> str:
    return json.loads((run / "meta.json").read_text())["started"]


@pytest.mark.slow
def test_sweep_is_killed_then_resumes_without_redoing_finished_trials(tmp_path):
    # smoke.yaml, one trial at a time and longer, so the kill falls inside the second trial
    spec = yaml.safe_load(SMOKE.read_text())
    spec.update(max_concurrent_trials=1, timesteps=8192)
    cfg = tmp_path / "smoke1.yaml"
    cfg.write_text(yaml.safe_dump(spec))
    out = tmp_path / "sweep"
    runs = [out / "runs" / f"CPABicycle-v0-ppo-default-seed{s}" for s in (0, 1)]

    p = _sweep([str(cfg), "--out", str(out), "--verbose", "0"], start_new_session=True)
    t0 = time.time()
    while not ((runs[0] / "eval.json").is_file() and (runs[1] / "meta.json").is_file()):
        assert p.poll() is None, p.communicate()[0][-3000:]
        assert time.time() - t0 < 300, "the first trial did not finish in 300 s"
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGKILL)  # the driver, its local Ray and the trial, at once
    p.communicate(timeout=60)
    first = _started(runs[0])
    interrupted = not (runs[1] / "eval.json").is_file()

    p = _sweep([str(cfg), "--out", str(out), "--verbose", "0"])
    log = p.communicate(timeout=600)[0]
    assert p.returncode == 0, log[-3000:]
    assert _started(runs[0]) == first  # the finished trial was not trained again
    res = json.loads((out / "sweep_results.json").read_text())
    assert res["n_trials"] == 2 and len(res["trials"]) == 2 and not res["errors"]
    if interrupted:
        assert (runs[1] / "eval.json").is_file()
    for r in res["trials"]:
        rep = json.loads((Path(r["run_dir"]) / "eval.json").read_text())
        assert r["success"] == rep["policies"]["ppo"]["summary"]["overall"]["success"]
    (g,) = res["groups"]
    assert g["seeds"] == [0, 1] and 0.0 <= g["success_mean"] <= 1.0
    assert re.search(r"CPABicycle-v0\s+default\s+2\s+\S+% ± ", log), log[-2000:]

    # the finished sweep run again: Tune restores it and nothing is trained
    second = _started(runs[1])
    p = _sweep([str(cfg), "--out", str(out), "--verbose", "0"])
    log = p.communicate(timeout=300)[0]
    assert p.returncode == 0, log[-3000:]
    assert "resuming the sweep" in log
    assert [_started(r) for r in runs] == [first, second]


@pytest.mark.slow
def test_sweep_smoke_config_runs_concurrently(tmp_path):
    """The README's single-machine command, as it is (2 trials at once on 2 CPUs)."""
    p = _sweep(
        [
            str(SMOKE.relative_to(ROOT)),
            "--out",
            str(tmp_path / "smoke"),
            "--verbose",
            "0",
            "--num-cpus",
            "2",
        ]
    )
    log = p.communicate(timeout=600)[0]
    assert p.returncode == 0, log[-3000:]
    res = json.loads((tmp_path / "smoke" / "sweep_results.json").read_text())
    assert len(res["trials"]) == 2 and not res["errors"]
    for r in res["trials"]:
        run = Path(r["run_dir"])
        for f in ("meta.json", "model.zip", "vecnormalize.pkl", "eval.json"):
            assert (run / f).is_file(), f


@pytest.mark.slow
def test_rllib_ppo_two_iterations_export_evaluates(tmp_path, capsys):
    import ray

    from cpa_gym_agents.evaluation.evaluate import main as evaluate_main
    from cpa_gym_agents.scaleout import rllib as rllib_ppo

    out = tmp_path / "rllib"
    try:
        rc = rllib_ppo.main(
            [
                "--iterations",
                "2",
                "--num-envs",
                "8",
                "--rollout-fragment-length",
                "64",
                "--minibatch",
                "128",
                "--epochs",
                "2",
                "--out",
                str(out),
                "--eval-episodes",
                "0",
            ]
        )
    finally:
        ray.shutdown()
    assert rc == 0
    text = capsys.readouterr().out
    diff = float(re.search(r"max \|action difference\| (\S+)\)", text).group(1))
    assert diff < 1e-5, text  # the export acts as the RLModule does
    meta = json.loads((out / "meta.json").read_text())
    assert meta["source"] == "rllib" and meta["obs_filter"] is True
    assert len(meta["history"]) == 2
    for row in meta["history"]:
        assert math.isfinite(row["episode_return_mean"]), meta["history"]
    assert meta["history"][-1]["env_steps"] >= 1024
    assert (out / "rllib_checkpoint").is_dir()

    rc = evaluate_main(
        [
            "--policy",
            str(out),
            "lqr",
            "--episodes",
            "4",
            "--seed",
            "7000000",
            "--json",
            str(tmp_path / "e.json"),
            "--no-progress",
        ]
    )
    assert rc == 0
    rep = json.loads((tmp_path / "e.json").read_text())
    assert set(rep["policies"]) == {"rllib-ppo", "lqr"}
    assert rep["policies"]["rllib-ppo"]["summary"]["overall"]["episodes"] == 4
