"""Train a Stable-Baselines3 agent to balance the CPA bicycle below its self-stable speed.

    python train.py                      # PPO, defaults of agents/configs/ppo.yaml
    python train.py --algo sac --seed 1 --timesteps 100000 --out runs/sac1
    python train.py --resume runs/ppo-seed0/checkpoints/ckpt_200000_steps.zip

Trains on the batched vector env (one compiled call steps every sub-environment), normalises
observations and rewards with VecNormalize (its statistics are saved with the model),
evaluates during training (EvalCallback) and checkpoints atomically. At the end it evaluates
the agent and the passive and LQR baselines on the same fresh seeds and prints a table.

Outputs in --out: model.zip, vecnormalize.pkl, meta.json, checkpoints/, eval/, eval.json,
success_vs_speed.png (and TensorBoard logs in tb/ with --tensorboard).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

import yaml

ENV_ID = "CPABicycle-v0"
CONFIG_DIR = Path(__file__).parent / "agents" / "configs"


def load_hyperparams(algo: str) -> dict:
    with open(CONFIG_DIR / f"{algo}.yaml") as f:
        return dict(yaml.safe_load(f)[ENV_ID])


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", choices=("ppo", "sac", "td3"), default="ppo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timesteps", type=int, help="override n_timesteps of the config")
    ap.add_argument("--n-envs", type=int, help="override n_envs of the config")
    ap.add_argument("--env-kwargs", type=json.loads, default={},
                    help='JSON dict of CPABicycleEnv keywords, e.g. \'{"obs_noise": 0.01}\'')
    ap.add_argument("--out", type=Path, help="output directory (default runs/<algo>-seed<seed>)")
    ap.add_argument("--resume", type=Path,
                    help="checkpoint .zip to continue from, or a run directory (its newest "
                         "complete checkpoint)")
    ap.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs")
    ap.add_argument("--eval-episodes", type=int, default=200,
                    help="episodes of the final evaluation (0 skips it)")
    ap.add_argument("--checkpoint-every", type=int, default=100_000, help="env steps")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    if a.timesteps is not None and a.timesteps < 1:
        ap.error("--timesteps must be positive")
    if a.n_envs is not None and a.n_envs < 1:
        ap.error("--n-envs must be positive")
    if a.resume is not None:
        if not a.resume.exists():
            ap.error(f"--resume: no such checkpoint {a.resume}")
        if a.resume.is_dir():
            from agents.callbacks import latest_checkpoint
            try:
                a.resume = latest_checkpoint(a.resume)
            except FileNotFoundError as e:
                ap.error(f"--resume: {e}")
    if not isinstance(a.env_kwargs, dict):
        ap.error("--env-kwargs must be a JSON object")
    a.out = a.out or Path("runs") / f"{a.algo}-seed{a.seed}"
    return a


def _atomic(path: Path, write) -> None:
    """Write through a temporary file in the same directory, then rename over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _save_model(model, path: Path) -> None:
    with open(path, "wb") as f:  # a file object: SB3 writes it as is, no suffix games
        model.save(f)


def save_run(model, venv, out: Path, meta: dict) -> None:
    _atomic(out / "model.zip", lambda p: _save_model(model, p))
    _atomic(out / "vecnormalize.pkl", lambda p: venv.save(p))
    _atomic(out / "meta.json", lambda p: p.write_text(json.dumps(meta, indent=2)))


def vecnormalize_for(checkpoint: Path) -> Path:
    m = re.fullmatch(r"(.*)_(\d+)_steps\.zip", checkpoint.name)
    if m:
        cand = checkpoint.with_name(f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl")
        if cand.exists():
            return cand
    cand = checkpoint.with_name("vecnormalize.pkl")
    if cand.exists():
        return cand
    raise FileNotFoundError(f"no VecNormalize statistics next to {checkpoint}")


def main(argv=None) -> int:
    args = parse_args(argv)
    import numpy as np
    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.callbacks import AtomicCheckpointCallback
    from cpa_gym.envs.sb3 import make_sb3_vec_env

    torch.set_num_threads(1)  # 2 cores: one for the env batch, one for torch
    hp = load_hyperparams(args.algo)
    n_envs = args.n_envs or int(hp.pop("n_envs", 1))
    hp.pop("n_envs", None)
    total = args.timesteps or int(float(hp.pop("n_timesteps")))
    hp.pop("n_timesteps", None)
    norm = hp.pop("normalize", {"norm_obs": True, "norm_reward": True})
    policy = hp.pop("policy", "MlpPolicy")
    noise_type, noise_std = hp.pop("noise_type", None), float(hp.pop("noise_std", 0.1))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    venv = VecMonitor(make_sb3_vec_env(n_envs, seed=args.seed, **args.env_kwargs))
    eval_venv = VecMonitor(make_sb3_vec_env(4, seed=args.seed + 1_000_000, **args.env_kwargs))
    algo_cls = {"ppo": PPO, "sac": SAC, "td3": TD3}[args.algo]
    if args.resume:
        try:
            venv = VecNormalize.load(str(vecnormalize_for(args.resume)), venv)
            venv.training = True
            model = algo_cls.load(args.resume, env=venv, device="cpu")
        except Exception as e:  # a damaged or foreign checkpoint: say which and why
            raise SystemExit(f"train.py: cannot resume from {args.resume}: {e}") from e
        print(f"resumed from {args.resume} at {model.num_timesteps} steps")
    else:
        venv = VecNormalize(venv, gamma=hp.get("gamma", 0.99), **norm)
        if noise_type == "normal":
            hp["action_noise"] = NormalActionNoise(np.zeros(2), noise_std * np.ones(2))
        model = algo_cls(policy, venv, seed=args.seed, device="cpu", verbose=0,
                         tensorboard_log=str(out / "tb") if args.tensorboard else None, **hp)
    eval_venv = VecNormalize(eval_venv, training=False, norm_reward=False,
                             clip_obs=norm.get("clip_obs", 10.0))
    every = max(args.checkpoint_every // n_envs, 1)
    callbacks = CallbackList([
        AtomicCheckpointCallback(every, out / "checkpoints", name_prefix="ckpt"),
        EvalCallback(eval_venv, n_eval_episodes=8, eval_freq=every,
                     best_model_save_path=str(out / "eval"), log_path=str(out / "eval"),
                     deterministic=True, verbose=0),
    ])
    t0 = time.time()
    remaining = total - (model.num_timesteps if args.resume else 0)
    model.learn(max(remaining, 0), callback=callbacks, progress_bar=not args.no_progress,
                reset_num_timesteps=not args.resume, tb_log_name=args.algo)
    train_time = time.time() - t0
    meta = dict(algo=args.algo, name=args.algo, seed=args.seed, timesteps=int(model.num_timesteps),
                env_kwargs=args.env_kwargs, n_envs=n_envs, train_seconds=round(train_time, 1),
                command="python " + " ".join(sys.argv if argv is None else ["train.py", *argv]))
    save_run(model, venv, out, meta)
    print(f"trained {model.num_timesteps} steps in {train_time:.0f} s -> {out}")

    if args.eval_episodes > 0:
        final_evaluation(out, args)
    return 0


def final_evaluation(out: Path, args) -> None:
    from agents.baselines import make_baseline
    from agents.evaluate import _make_env, _table, evaluate, success_plot, summarize
    from agents.policies import load_policy

    probe = _make_env(args.env_kwargs)
    seed = 2_000_000 + args.seed  # fresh seeds, disjoint from training and EvalCallback
    reports = {args.algo: evaluate(load_policy(out), args.eval_episodes, seed, args.env_kwargs)}
    for name in ("lqr", "passive"):
        reports[name] = evaluate(make_baseline(name, probe), args.eval_episodes, seed,
                                 args.env_kwargs)
    summaries = {k: summarize(v) for k, v in reports.items()}
    print(f"\nEvaluation on {args.eval_episodes} episodes, seeds {seed}..."
          f"{seed + args.eval_episodes - 1}, target speeds from the default range:")
    print(_table(summaries))
    (out / "eval.json").write_text(json.dumps(dict(summaries=summaries, episodes=reports),
                                              indent=1))
    success_plot(reports, out / "success_vs_speed.png", probe.cfg.weave_speed)


if __name__ == "__main__":
    sys.exit(main())
