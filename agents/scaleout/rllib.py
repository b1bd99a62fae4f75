"""RLlib's PPO on a CPA bicycle task, through the task's native vector env, exported as a policy
that ``cpa_gym_agents.evaluation.evaluate`` / ``load_policy`` read like any other run directory.

    python -m cpa_gym_agents rllib-ppo                    # CPABicycle-v0, defaults below
    python -m cpa_gym_agents rllib-ppo --iterations 50 --num-env-runners 1 \
        --out runs/rllib-ppo-seed0
    python -m cpa_gym_agents evaluate --policy runs/rllib-ppo-seed0 --episodes 500 --seed 7000000

Sampling: each EnvRunner builds ``gymnasium.make_vec("cpa_gym:CPABicycle-v0", num_envs=N,
vectorization_mode="vector_entry_point")``, i.e. RLlib's ``gym_env_vectorize_mode=
"vector_entry_point"``: the registered ``vector_entry_point`` (``CPABicycleVectorEnv``, one
compiled call a step for the whole batch), not RLlib's sync wrapper around N single envs.
The ``cpa_gym:`` prefix makes every EnvRunner process import cpa_gym (which registers the
tasks) before it looks the id up, also on the other machines of a cluster.

Observations go through RLlib's ``MeanStdFilter`` (the analogue of train.py's VecNormalize).

Export (``--out``, default ``runs/rllib-ppo-seed<seed>``): the RLModule's deterministic action
computation (actor MLP -> mean of the diagonal Gaussian, clipped to [-1, 1]) is copied into an
SB3 ``PPO`` ``MlpPolicy`` of the same shape, and the filter's running mean / std into a
``VecNormalize``, so the directory is an ordinary run directory (``cpa_gym_agents.rundir``)::

    OUT/model.zip + vecnormalize.pkl   the exported policy as SB3 files (pickles)
    OUT/policy.json + policy.npz + normalize.npz
                                       the same in the safe format (cpa_gym_agents.policies.export),
                                       which load_policy / cpa_gym_agents.evaluation.evaluate read
    OUT/meta.json                      how it was made (algo "ppo", source "rllib")
    OUT/rllib_checkpoint/              RLlib's own checkpoint (Algorithm.from_checkpoint)
    OUT/eval.json, success_vs_speed.png  the final evaluation (as train.py writes them)

``export_check`` compares the exported policy with the RLModule on the same observations.
Only the actor is exported: the SB3 value network is left at its initialisation (it does not
take part in ``predict``). Ray runs locally with ``--num-cpus`` CPUs, or on the cluster at
``RAY_ADDRESS`` when that is set.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .. import rundir
from ..cli import json_object
from ..policies.export import export_policy
from ..policies.loading import load_policy
from ..task_ids import SCALEOUT_ENV_ID
from ..tasks import check_task, make_sb3_env
from ..training.callbacks import save_model_and_stats
from .ray_cluster import init_ray

__all__ = ["build_config", "train", "export", "export_check", "main"]


def _env_runner_settings(
    num_envs: int, num_env_runners: int, rollout_fragment_length: int, obs_filter: bool
) -> dict:
    """PPOConfig.env_runners' keywords: the task's own vector env, and the MeanStdFilter."""
    runners = dict(
        num_env_runners=num_env_runners,
        num_envs_per_env_runner=num_envs,
        gym_env_vectorize_mode="vector_entry_point",
        rollout_fragment_length=rollout_fragment_length,
        num_cpus_per_env_runner=1,
    )
    if obs_filter:
        from ray.rllib.connectors.env_to_module import MeanStdFilter

        runners["env_to_module_connector"] = lambda env, spaces=None, device=None: MeanStdFilter(
            clip_by_value=10.0
        )
    return runners


def build_config(
    env_id: str = SCALEOUT_ENV_ID,
    *,
    seed: int = 0,
    num_envs: int = 16,
    num_env_runners: int = 0,
    rollout_fragment_length: int = 256,
    train_batch: int | None = None,
    minibatch: int = 1024,
    epochs: int = 10,
    lr: float = 3e-4,
    gamma: float = 0.99,
    lam: float = 0.95,
    clip: float = 0.2,
    hidden=(64, 64),
    obs_filter: bool = True,
    env_kwargs: dict | None = None,
):
    """The PPOConfig; the defaults mirror ``agents/configs/ppo.yaml`` (16 envs x 256 steps a
    rollout, minibatch 1024, 10 epochs, 64x64 tanh networks)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    if train_batch is None:
        train_batch = num_envs * rollout_fragment_length * max(num_env_runners, 1)
    return (
        PPOConfig()
        .environment(f"cpa_gym:{env_id}", env_config=dict(env_kwargs or {}))
        .env_runners(
            **_env_runner_settings(num_envs, num_env_runners, rollout_fragment_length, obs_filter)
        )
        .learners(num_learners=0)
        .training(
            train_batch_size_per_learner=train_batch,
            minibatch_size=minibatch,
            num_epochs=epochs,
            lr=lr,
            gamma=gamma,
            lambda_=lam,
            clip_param=clip,
            vf_clip_param=math.inf,
        )
        .rl_module(
            model_config=DefaultModelConfig(
                fcnet_hiddens=list(hidden), fcnet_activation="tanh", vf_share_layers=False
            )
        )
        .framework("torch")
        .debugging(seed=seed, log_level="ERROR")
    )


def train(config, iterations: int | None = None, timesteps: int | None = None, log=print):
    """Build the algorithm and train it for ``iterations`` (or until ``timesteps`` env steps);
    returns (algorithm, list of per-iteration dicts: return, steps, seconds)."""
    import torch

    torch.set_num_threads(1)
    algo = config.build_algo()
    history, t0 = [], time.time()
    it = 0
    while True:
        it += 1
        r = algo.train()
        er = r.get("env_runners", {})
        steps = int(er.get("num_env_steps_sampled_lifetime", 0))
        row = dict(
            iteration=it,
            episode_return_mean=float(er.get("episode_return_mean", math.nan)),
            episode_len_mean=float(er.get("episode_len_mean", math.nan)),
            env_steps=steps,
            seconds=round(time.time() - t0, 2),
        )
        history.append(row)
        log(
            f"iter {it:4d}  env steps {steps:9d}  return {row['episode_return_mean']:9.2f}  "
            f"len {row['episode_len_mean']:7.1f}  {row['seconds']:7.1f} s"
        )
        if iterations is not None and it >= iterations:
            break
        if timesteps is not None and steps >= timesteps:
            break
        if iterations is None and timesteps is None:
            break
    return algo, history


def _obs_filter_stats(algo):
    """(mean, std, clip) of the local EnvRunner's MeanStdFilter, or None without one."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    pipeline = getattr(algo.env_runner, "_env_to_module", None)
    for c in getattr(pipeline, "connectors", []):
        if isinstance(c, MeanStdFilter) and c._filters:
            f = next(iter(c._filters.values()))
            rs = f.running_stats
            return (
                np.asarray(rs.mean, np.float64),
                np.asarray(rs.std, np.float64),
                f.clip if f.clip else math.inf,
            )
    return None


def _normalize_as_the_filter(vn, stats, n_obs: int) -> None:
    """Give VecNormalize ``vn`` the MeanStdFilter's statistics ``stats`` (identity if None)."""
    if stats is None:  # raw observations: identity statistics
        mean, std, clip = np.zeros(n_obs), np.ones(n_obs) - 1e-8, math.inf
    else:
        mean, std, clip = stats
    # MeanStdFilter: (x - mean) / (std + 1e-8); VecNormalize: (x - mean) / sqrt(var + eps)
    vn.obs_rms.mean = mean.astype(np.float64)
    vn.obs_rms.var = np.maximum((std + 1e-8) ** 2 - vn.epsilon, 0.0)
    vn.clip_obs = float(clip)


def _copy_actor(pol, actor, head, n_act: int) -> None:
    """Copy RLlib's actor layers and Gaussian head into the SB3 policy ``pol``."""
    import torch

    sb3_actor = [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for dst, src in zip(sb3_actor, actor, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        (last,) = head
        pol.action_net.weight.copy_(last.weight[:n_act])
        pol.action_net.bias.copy_(last.bias[:n_act])
        # RLlib's log std is an output of the head, SB3's a parameter: its value at zero
        # latent (only the stochastic policy uses it; predict here is deterministic).
        pol.log_std.copy_(last.bias[n_act:])


def export(
    algo,
    out: Path,
    env_id: str,
    seed: int,
    meta: dict | None = None,
    env_kwargs: dict | None = None,
) -> Path:
    """Write the deterministic policy of ``algo`` as an SB3 run directory at ``out``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    module = algo.get_module()
    actor = [m for m in module.encoder.actor_encoder.net.mlp if isinstance(m, torch.nn.Linear)]
    head = [m for m in module.pi.net.mlp if isinstance(m, torch.nn.Linear)]
    hidden = [m.out_features for m in actor]
    venv = make_sb3_env(env_id, 1, seed, env_kwargs)
    n_act, n_obs = venv.action_space.shape[0], venv.observation_space.shape[0]
    vn = VecNormalize(venv, training=False, norm_obs=True, norm_reward=False)
    stats = _obs_filter_stats(algo)
    _normalize_as_the_filter(vn, stats, n_obs)
    model = PPO(
        "MlpPolicy",
        vn,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=hidden, vf=hidden), activation_fn=torch.nn.Tanh),
    )
    _copy_actor(model.policy, actor, head, n_act)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_model_and_stats(model, out / rundir.MODEL)
    m = dict(
        meta or {},
        algo="ppo",
        name="rllib-ppo",
        source="rllib",
        env_id=env_id,
        env_kwargs=dict(env_kwargs or {}),
        seed=seed,
        obs_filter=stats is not None,
        exported="actor MLP + mean of the Gaussian head; MeanStdFilter -> VecNormalize",
    )
    rundir.atomic_write(out / rundir.META, lambda p: p.write_text(json.dumps(m, indent=2)))
    venv.close()

    export_policy(out)  # what load_policy reads: no unpickling
    return out


def export_check(algo, out: Path, obs) -> float:
    """Largest |difference| between the exported policy's actions and the RLModule's
    deterministic actions (its Gaussian mean, filtered observations, clipped) on ``obs``."""
    import torch

    obs = np.atleast_2d(np.asarray(obs, np.float32))
    stats = _obs_filter_stats(algo)
    x = obs.astype(np.float64)
    if stats is not None:
        mean, std, clip = stats
        x = np.clip((x - mean) / (std + 1e-8), -clip, clip)
    module = algo.get_module()
    with torch.no_grad():
        d = module.forward_inference({"obs": torch.as_tensor(x, dtype=torch.float32)})
    n_act = 2
    ref = np.clip(d["action_dist_inputs"].numpy()[:, :n_act], -1, 1)
    got = load_policy(out).act(obs)
    return float(np.max(np.abs(ref - got)))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents rllib-ppo", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--env", default=SCALEOUT_ENV_ID, metavar="ID")
    ap.add_argument("--env-kwargs", default="{}", metavar="JSON")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--iterations", type=int, help="training iterations (default: until --timesteps)"
    )
    ap.add_argument(
        "--timesteps", type=int, default=600_000, help="env steps (ignored with --iterations)"
    )
    ap.add_argument("--num-envs", type=int, default=16, help="sub-envs per EnvRunner")
    ap.add_argument(
        "--num-env-runners", type=int, default=0, help="remote EnvRunners (0: sample in the driver)"
    )
    ap.add_argument("--rollout-fragment-length", type=int, default=256)
    ap.add_argument("--train-batch", type=int, help="default num_envs x fragment x runners")
    ap.add_argument("--minibatch", type=int, default=1024)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--no-obs-filter", action="store_true")
    ap.add_argument("--num-cpus", type=int, default=2, help="CPUs of a local Ray")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--overwrite", action="store_true")
    ap.add_argument(
        "--eval-episodes",
        type=int,
        default=200,
        help="episodes of the final evaluation (0 skips it)",
    )
    ap.add_argument("--no-progress", action="store_true")
    return ap


def _checked_args(ap, a) -> tuple[dict, Path]:
    """(env keywords, output directory) of the command line, checked; --overwrite clears
    the directory."""
    try:
        env_kwargs = json_object(a.env_kwargs)
    except argparse.ArgumentTypeError as e:
        ap.error(f"--env-kwargs: {e}")
    check_task(ap, a.env, env_kwargs).close()
    for flag, v in (
        ("--num-envs", a.num_envs),
        ("--epochs", a.epochs),
        ("--minibatch", a.minibatch),
        ("--timesteps", a.timesteps),
    ):
        if v < 1:
            ap.error(f"{flag} must be >= 1, got {v}")
    out = a.out or Path("runs") / (
        f"rllib-ppo-seed{a.seed}" if a.env == SCALEOUT_ENV_ID else f"{a.env}-rllib-ppo-seed{a.seed}"
    )
    if not rundir.is_empty(out) and not a.overwrite:
        ap.error(f"--out: {out} already holds files; pass --overwrite to replace them")
    if a.overwrite and out.is_dir():
        rundir.clear_artifacts(out)
        shutil.rmtree(out / "rllib_checkpoint", ignore_errors=True)
    return env_kwargs, out


def _run_meta(a, argv, cfg, history, seconds) -> dict:
    """What meta.json records of the run: its command, length and training settings."""
    return dict(
        command=" ".join(["python -m cpa_gym_agents rllib-ppo", *(argv or sys.argv[1:])]),
        iterations=len(history),
        timesteps=history[-1]["env_steps"],
        train_seconds=round(seconds, 1),
        history=history,
        config=dict(
            num_envs=a.num_envs,
            num_env_runners=a.num_env_runners,
            rollout_fragment_length=a.rollout_fragment_length,
            train_batch=cfg.train_batch_size_per_learner,
            minibatch=a.minibatch,
            epochs=a.epochs,
            lr=a.lr,
            obs_filter=not a.no_obs_filter,
        ),
    )


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = _parser()
    a = ap.parse_args(argv)
    env_kwargs, out = _checked_args(ap, a)
    init_ray(a.num_cpus)
    cfg = build_config(
        a.env,
        seed=a.seed,
        num_envs=a.num_envs,
        num_env_runners=a.num_env_runners,
        rollout_fragment_length=a.rollout_fragment_length,
        train_batch=a.train_batch,
        minibatch=a.minibatch,
        epochs=a.epochs,
        lr=a.lr,
        obs_filter=not a.no_obs_filter,
        env_kwargs=env_kwargs,
    )
    t0 = time.time()
    algo, history = train(cfg, a.iterations, None if a.iterations else a.timesteps)
    seconds = time.time() - t0
    meta = _run_meta(a, argv, cfg, history, seconds)
    export(algo, out, a.env, a.seed, meta, env_kwargs)
    algo.save(str((out / "rllib_checkpoint").resolve()))
    probe = np.random.default_rng(a.seed).normal(size=(64, 8)).astype(np.float32)
    print(
        f"trained {history[-1]['env_steps']} env steps in {seconds:.0f} s -> {out} "
        f"(export check: max |action difference| {export_check(algo, out, probe):.2e})"
    )
    algo.stop()
    if a.eval_episodes > 0:
        from types import SimpleNamespace

        from ..training.train import final_evaluation

        final_evaluation(
            SimpleNamespace(
                out=out,
                eval_episodes=a.eval_episodes,
                env_id=a.env,
                env_kwargs=env_kwargs,
                seed=a.seed,
                algo="rllib-ppo",
                progress=not a.no_progress,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
