"""Scale-out measurements.

    python benchmarks/bench_scaleout.py                 # defaults below (a few minutes)
    python benchmarks/bench_scaleout.py --quick         # smaller budgets
    python benchmarks/bench_scaleout.py --json out/bench_scaleout.json

1. Sweep: 8 short train.py trials (8 seeds of PPO on CPABicycle-v0) through a local Ray Tune
   sweep (``cpa_gym_agents.scaleout.sweep``, 1 CPU a trial, ``--num-cpus`` CPUs) against the same 8
   trials run one after another in one process (``cpa_gym_agents.training.main.main`` with the same
   arguments): wall-clock times and their ratio. Ray's start-up is inside its time.
2. Throughput: RLlib PPO (``cpa_gym_agents.scaleout.rllib``: native vector env, 16 envs x 256 steps
a
   rollout, minibatch 1024, 10 epochs) against SB3 PPO with the same settings on the batched
   SB3 VecEnv (train.py's path): env steps per second of training, sampling and updates
   included, after one warm-up iteration each. RLlib once sampling in the driver
   (``num_env_runners=0``) and once in one remote EnvRunner.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")


def sweep_vs_sequential(
    n_trials: int, timesteps: int, eval_episodes: int, num_cpus: int, tmp: Path
) -> dict:
    """Wall time of ``n_trials`` trials as a Ray Tune sweep and one after the other."""
    import ray

    from cpa_gym_agents.scaleout import sweep
    from cpa_gym_agents.training import main as train

    spec = dict(
        name="bench",
        algo="ppo",
        tasks=["CPABicycle-v0"],
        seeds=list(range(n_trials)),
        timesteps=timesteps,
        eval_episodes=eval_episodes,
        hyperparams={"n_envs": 8, "n_steps": 256, "batch_size": 512, "n_epochs": 4},
        grid={},
        train_args=["--checkpoint-every", str(10 * timesteps)],
        cpus_per_trial=1.0,
        max_concurrent_trials=None,
        out=None,
    )
    t0 = time.time()
    for tr in sweep.trial_specs(spec, tmp / "seq"):
        train.main(tr["argv"] + ["--out", tr["run_dir"]])
    seq = time.time() - t0

    t0 = time.time()
    res = sweep.run_sweep(spec, tmp / "ray", num_cpus=num_cpus, fresh=True, verbose=0)
    par = time.time() - t0
    ray.shutdown()
    assert len(res["trials"]) == n_trials, res["errors"]
    return dict(
        trials=n_trials,
        timesteps=timesteps,
        eval_episodes=eval_episodes,
        num_cpus=num_cpus,
        sequential_s=round(seq, 1),
        ray_s=round(par, 1),
        speedup=round(seq / par, 2),
    )


def sb3_steps_per_s(steps: int) -> dict:
    """SB3 PPO env steps per second on the vector env (one learn call of ``steps``)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from cpa_gym_agents.tasks import make_sb3_env

    torch.set_num_threads(1)
    venv = VecNormalize(VecMonitor(make_sb3_env("CPABicycle-v0", 16, 0)))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=256,
        batch_size=1024,
        n_epochs=10,
        seed=0,
        device="cpu",
        verbose=0,
        policy_kwargs=dict(net_arch=[64, 64], log_std_init=-1.0),
    )
    model.learn(16 * 256)  # warm-up (numba, torch)
    t0 = time.time()
    model.learn(steps, reset_num_timesteps=False)
    dt = time.time() - t0
    n = model.num_timesteps - 16 * 256
    return dict(env_steps=int(n), seconds=round(dt, 2), steps_per_s=round(n / dt))


def rllib_steps_per_s(steps: int, num_env_runners: int) -> dict:
    """RLlib PPO env steps per second with ``num_env_runners`` remote runners."""
    import ray

    from cpa_gym_agents.scaleout import rllib as rllib_ppo

    rllib_ppo.init_ray(2)
    cfg = rllib_ppo.build_config(
        "CPABicycle-v0",
        num_envs=16,
        num_env_runners=num_env_runners,
        rollout_fragment_length=256,
        train_batch=4096,
        minibatch=1024,
        epochs=10,
    )
    algo, _ = rllib_ppo.train(cfg, iterations=1, log=lambda *a: None)  # warm-up
    s0 = algo.train()["env_runners"]["num_env_steps_sampled_lifetime"]
    t0 = time.time()
    n = 0
    while n < steps:
        r = algo.train()
        n = r["env_runners"]["num_env_steps_sampled_lifetime"] - s0
    dt = time.time() - t0
    algo.stop()
    ray.shutdown()
    return dict(
        num_env_runners=num_env_runners,
        env_steps=int(n),
        seconds=round(dt, 2),
        steps_per_s=round(n / dt),
    )


def main(argv=None) -> int:
    """Run the benchmark and print (and optionally write) its results; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--num-cpus", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--only", choices=("sweep", "throughput"))
    a = ap.parse_args(argv)
    timesteps, eval_eps, steps = (4096, 20, 3 * 4096) if a.quick else (16384, 50, 10 * 4096)
    tmp = Path(tempfile.mkdtemp(prefix="bench_scaleout_"))
    try:
        out = dict(machine=dict(cpus=os.cpu_count(), load_avg=os.getloadavg()))
        if a.only != "throughput":
            out["sweep"] = sweep_vs_sequential(a.trials, timesteps, eval_eps, a.num_cpus, tmp)
            print(
                f"sweep of {a.trials} trials ({timesteps} steps + {eval_eps}-episode "
                f"evaluations each): one after another {out['sweep']['sequential_s']} s, Ray on "
                f"{a.num_cpus} CPUs {out['sweep']['ray_s']} s, ratio "
                f"{out['sweep']['speedup']}x",
                flush=True,
            )
        if a.only != "sweep":
            out["sb3_ppo"] = sb3_steps_per_s(steps)
            print(f"SB3 PPO:   {out['sb3_ppo']['steps_per_s']} env steps/s", flush=True)
            out["rllib_ppo"] = [rllib_steps_per_s(steps, r) for r in (0, 1)]
            for r in out["rllib_ppo"]:
                print(
                    f"RLlib PPO ({r['num_env_runners']} remote EnvRunners): "
                    f"{r['steps_per_s']} env steps/s",
                    flush=True,
                )
        out["machine"]["load_avg_after"] = os.getloadavg()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
