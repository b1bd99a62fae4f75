"""Train a Stable-Baselines3 agent to balance the CPA bicycle below its self-stable speed.

    python train.py                      # PPO on CPABicycleFullRange-v1, configs/ppo.yaml
    python train.py --env CPABicycle-v1  # 2.45-3.88 m/s only
    python train.py --env CPABicycleFullRange-v0 --env-kwargs '{}'   # the -v0 task
    python train.py --algo sac --seed 1 --timesteps 100000 --out runs/sac1
    python train.py --resume runs/ppo-seed0             # its newest complete checkpoint
    python train.py --env CPABicycleFullRange-v0 --hyperparams '{"frame_stack": 4}'
    python train.py --hyperparams '{"policy": "MirrorMlpPolicy"}'   # left-right symmetric
                                         # the policy sees its last 4 observations
    python train.py --export agents/pretrained/mine   # + a pickle-free copy to ship
    cpa-gym-train ...                    # the same, installed (python -m cpa_gym_agents train)

Trains on the task's batched SB3 VecEnv (one compiled call steps every sub-environment), normalises
observations and rewards with VecNormalize (its statistics are saved beside every model file),
evaluates during training (EvalCallback, the best model kept with its statistics) and checkpoints
atomically. On ``CPABicycleFullRange-v1`` it also checks the full-range targets every 100k env steps
(``cpa_gym_agents.training.solved``; ``--solve-every``) and stops at the first check passed. At the
end it evaluates the agent and the baselines on the same fresh seeds and prints a table of both
measures (balanced, survived). ``frame_stack`` k (a config or ``--hyperparams`` key, as in
rl-baselines3-zoo) stacks the last k normalised observations with SB3's ``VecFrameStack``;
``load_policy`` keeps that history itself. ``policy: MirrorMlpPolicy`` (PPO) trains a left-right
symmetric policy (``cpa_gym_agents.policies.mirror``; how ``agents/pretrained/robust`` was trained).

Everything is validated (task id and keywords, by building the task once; algorithm and its
config block; numbers; the output folder) before anything is written. An existing non-empty
``--out`` is refused unless ``--overwrite`` (which removes what an earlier run wrote there)
or ``--resume`` continues the run that lives there. The layout of ``--out`` is
``cpa_gym_agents.rundir``'s; ``meta.json`` records the command, versions, CPU and training time.

The final model is also written in the safe format beside ``model.zip`` (``policy.json``,
``policy.npz``, ``normalize.npz``; ``cpa_gym_agents.policies.export``, checked to act exactly as the
saved model), so ``load_policy`` and ``cpa_gym_agents.evaluation.evaluate`` read the run without
unpickling anything; checkpoints and the best model stay SB3 pickles only (for ``--resume``;
``python -m cpa_gym_agents.policies.export`` converts one). ``--export DIR`` also writes the safe
files and the run's meta.json into DIR: a folder with no pickle in it, e.g. to ship the policy."""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np

from cpa_gym.envs import PATH_ENV_ID
from cpa_gym.warmup import warm_up

from .. import rundir
from ..cli import one_line
from ..policies.algos import ALGOS, MIRROR_POLICY, algo_class
from ..policies.export import export_policy
from ..policies.mirror import MirrorActorCriticPolicy, mirror_normalizer, obs_signs
from ..provenance import cpu_model, utc_now, versions
from ..task_ids import TRAIN_ENV_ID, TRAINING_ENV_KWARGS
from ..tasks import make_env, make_sb3_env, obs_names_of
from .callbacks import AtomicCheckpointCallback, SaveBestWithStatistics, save_model_and_stats
from .plan import (
    EVAL_CALLBACK_SEED,
    EVAL_KEEP_KEYS,
    POLICY_KEEP_KEYS,
    TrainPlan,
    UsageError,
    build_parser,
    parse_args,
)
from .results import final_evaluation, final_path_evaluation, next_steps, report_solve
from .solved import CHECK_SEED, SolveCallback, SolveCheck
from .warmstart import init_from

__all__ = ["TrainPlan", "parse_args", "train", "run"]


# --------------------------------------------------------------------------- training
def _schedules(kw: dict) -> dict:
    """The zoo's ``lin_<x>`` strings of learning_rate / clip_range as SB3's schedules:
    ``x`` at the start of training, falling linearly to 0 at its end."""
    from stable_baselines3.common.utils import LinearSchedule

    out = dict(kw)
    for k in ("learning_rate", "clip_range"):
        v = out.get(k)
        if isinstance(v, str):
            if not v.startswith("lin_"):
                raise UsageError(
                    f"--hyperparams: {k} must be a number or 'lin_<number>', got {v!r}"
                )
            try:
                out[k] = LinearSchedule(float(v[4:]), 0.0, 1.0)
            except ValueError:
                raise UsageError(f"--hyperparams: {k} {v!r}: not 'lin_<number>'") from None
    return out


def _stack(venv, k: int):
    """rl-baselines3-zoo's order: the frames stacked are the normalised observations, so
    the VecNormalize statistics stay those of one observation."""
    from stable_baselines3.common.vec_env import VecFrameStack

    return venv if k == 1 else VecFrameStack(venv, k)


def _build(plan: TrainPlan):
    """The training env and the model (fresh or resumed), in memory only."""
    venv, model = _build_model(plan)
    if not plan.tensorboard:
        quiet_logger(model)
    foreach_optimizers(model)
    return venv, model


def foreach_optimizers(model) -> int:
    """Switch the model's Adam optimizers to torch's multi-tensor ("foreach") step; returns
    how many parameter groups were switched. On the CPU it runs the same kernels in the
    same order as the default single-tensor step, so the weights are the same bit for bit
    (tests/test_agents_repro.py), with less Python overhead per step, which is what an
    optimizer step of the shipped recipe's 64 x 64 networks mostly costs."""
    import torch

    switched = 0
    for opt in (
        getattr(obj, "optimizer", None)
        for obj in (model.policy, getattr(model, "actor", None), getattr(model, "critic", None))
    ):
        if not isinstance(opt, torch.optim.Adam):
            continue
        for group in opt.param_groups:
            if not group.get("foreach"):
                group["foreach"] = True
                switched += 1
    return switched


def quiet_logger(model) -> None:
    """Give ``model`` a logger with no outputs. SB3's default one for ``verbose=0`` makes an
    empty ``SB3-<date>`` directory in the temporary directory at every ``learn`` call."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


def _build_model(plan: TrainPlan):
    """``_build``'s env and model, with SB3's own logger."""
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    cls = algo_class(plan.algo)
    venv = VecMonitor(make_sb3_env(plan.env_id, plan.n_envs, plan.seed, plan.env_kwargs))
    if plan.resume is not None:
        try:
            venv = VecNormalize.load(str(rundir.stats_for(plan.resume)), venv)
            venv.training = True
            venv = _stack(venv, plan.frame_stack)
            model = cls.load(plan.resume, env=venv, device="cpu")
            if model.seed != plan.seed:
                # SB3's load reseeds everything with the checkpoint's own seed; a resume
                # that asks for another one (--seed) gets it.
                model.set_random_seed(plan.seed)
        except Exception as e:  # a damaged or foreign checkpoint: say which and why
            raise UsageError(f"--resume: cannot resume from {plan.resume}: {one_line(e)}") from e
        return venv, model
    venv = VecNormalize(venv, gamma=plan.algo_kwargs.get("gamma", 0.99), **plan.normalize)
    kw = _schedules(plan.algo_kwargs)
    policy = plan.policy
    if policy == MIRROR_POLICY:
        policy = mirrored_policy(plan, venv, kw)
    venv = _stack(venv, plan.frame_stack)
    if plan.noise_type == "normal":
        kw["action_noise"] = NormalActionNoise(np.zeros(2), plan.noise_std * np.ones(2))
    tb = str(plan.out / rundir.TENSORBOARD) if plan.tensorboard else None
    try:
        model = cls(policy, venv, seed=plan.seed, device="cpu", verbose=0, tensorboard_log=tb, **kw)
    except (TypeError, ValueError, AssertionError) as e:
        raise UsageError(
            f"--hyperparams: {ALGOS[plan.algo]} rejects the hyperparameters of "
            f"{plan.env_id}: {one_line(e)}"
        ) from e
    if plan.init_from is not None:
        _warm_start(plan, model, venv)
    return venv, model


def mirrored_policy(plan: TrainPlan, vec_normalize, kw: dict):
    """``policy: MirrorMlpPolicy`` (``cpa_gym_agents.policies.mirror``): the policy class, with the
    task's observation signs added to ``kw``'s policy_kwargs, and mirrored statistics."""
    if plan.algo != "ppo":
        raise UsageError(
            f"--hyperparams: policy {MIRROR_POLICY} is PPO's (an actor-critic "
            f"policy), not {ALGOS[plan.algo]}'s"
        )
    names = obs_names_of(make_env(plan.env_id, plan.env_kwargs).unwrapped.cfg)
    try:
        signs = obs_signs(names)
    except ValueError as e:
        raise UsageError(f"--hyperparams: policy {MIRROR_POLICY}: {one_line(e)}") from e
    pk = dict(kw.get("policy_kwargs") or {})
    if pk.get("share_features_extractor") is False:
        raise UsageError(f"--hyperparams: policy {MIRROR_POLICY} needs a shared features extractor")
    pk["obs_signs"] = signs * plan.frame_stack
    kw["policy_kwargs"] = pk
    mirror_normalizer(vec_normalize, signs)
    return MirrorActorCriticPolicy


def _warm_start(plan: TrainPlan, model, venv) -> None:
    """--init-from: the source policy's weights and statistics
    (``cpa_gym_agents.training.warmstart``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    meta_file = plan.init_from / rundir.META
    meta = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
    src_env = meta.get("env_id")
    if not src_env:
        raise UsageError(f"--init-from: {plan.init_from} has no meta.json naming its task")
    src_kw = {k: v for k, v in (meta.get("env_kwargs") or {}).items() if k in POLICY_KEEP_KEYS}
    src = make_env(src_env, src_kw).unwrapped.cfg
    new = make_env(plan.env_id, plan.env_kwargs).unwrapped.cfg
    norm = venv
    while not isinstance(norm, VecNormalize):
        norm = norm.venv
    try:
        plan.warm_start = init_from(
            model,
            norm,
            plan.init_from,
            obs_names_of(new),
            obs_names_of(src),
            same_task=src_env == plan.env_id,
        )
    except ValueError as e:
        raise UsageError(one_line(e)) from e


def _eval_venv(plan: TrainPlan):
    """The EvalCallback's environments: 4 of the task, seeds apart from training's, their
    observations normalized with the training statistics (not updated)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    return _stack(
        VecNormalize(
            VecMonitor(
                make_sb3_env(plan.env_id, 4, plan.seed + EVAL_CALLBACK_SEED, plan.env_kwargs)
            ),
            training=False,
            norm_reward=False,
            clip_obs=plan.normalize.get("clip_obs", 10.0),
        ),
        plan.frame_stack,
    )


def _callbacks(plan: TrainPlan, eval_venv, callback) -> list:
    """Checkpoints and evaluations every ``plan.checkpoint_every`` env steps, then
    ``callback`` (if any)."""
    from stable_baselines3.common.callbacks import EvalCallback

    out = plan.out
    every = max(plan.checkpoint_every // plan.n_envs, 1)
    callbacks = [
        AtomicCheckpointCallback(every, out),
        EvalCallback(
            eval_venv,
            n_eval_episodes=8,
            eval_freq=every,
            best_model_save_path=None,
            callback_on_new_best=SaveBestWithStatistics(out),
            log_path=str(out / rundir.EVAL_DIR),
            deterministic=True,
            verbose=0,
        ),
    ]
    if callback is not None:
        callbacks.append(callback)
    return callbacks


def train(plan: TrainPlan, callback=None):
    """Run ``plan``: returns (model, training VecNormalize, meta). ``callback``: an extra SB3
    callback, run after the checkpoint and evaluation callbacks at every step."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList

    for w in plan.warnings:
        print(f"train.py: warning: {w}", file=sys.stderr, flush=True)
    # Fixed per run, so a rerun on the same machine is bit-identical (the thread count
    # changes the last bits of a matrix product).
    torch.set_num_threads(plan.torch_threads)
    venv, model = _build(plan)
    if plan.resume is not None:
        print(f"resumed from {plan.resume} at {model.num_timesteps} steps", flush=True)
    eval_venv = _eval_venv(plan)

    out = plan.out
    if plan.overwrite:
        rundir.clear_artifacts(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(
        plan.meta(),
        warm_start=plan.warm_start,
        status="training",
        started=utc_now(),
        versions=versions(),
        cpu=cpu_model(),
        platform=platform.platform(),
        torch_threads=torch.get_num_threads(),
    )
    rundir.write_meta(out, meta)

    callbacks = _callbacks(plan, eval_venv, callback)
    t0 = time.time()
    remaining = plan.total_timesteps - (model.num_timesteps if plan.resume else 0)
    model.learn(
        max(remaining, 0),
        callback=CallbackList(callbacks),
        progress_bar=plan.progress,
        reset_num_timesteps=plan.resume is None,
        tb_log_name=plan.algo,
    )
    train_time = time.time() - t0
    save_model_and_stats(model, out / rundir.MODEL)
    meta.update(
        status="done",
        finished=utc_now(),
        timesteps=int(model.num_timesteps),
        train_seconds=round(train_time, 1),
    )
    rundir.write_meta(out, meta)
    # The safe format beside model.zip (what load_policy reads), checked against it.
    export_policy(out)
    if plan.export is not None and plan.export.resolve() != out.resolve():
        export_policy(out, plan.export)
    return model, venv, meta


#: Episodes per course and speed of the path task's final evaluation, at most.
def solve_callback(plan: TrainPlan):
    """The ``cpa_gym_agents.training.solved.SolveCallback`` of ``plan`` (None without checks): the
    targets on the registered task (the bicycle keywords of the run kept), seeds ``CHECK_SEED``..,
    stopping at the first check passed."""
    if not plan.solve_every:
        return None

    kw = {k: v for k, v in plan.env_kwargs.items() if k in EVAL_KEEP_KEYS}
    check = SolveCheck(plan.env_id, kw, episodes=plan.solve_episodes, seed=CHECK_SEED)
    return SolveCallback(
        check,
        plan.solve_every,
        run_dir=plan.out,
        stop=True,
        frame_stack=plan.frame_stack,
        verbose=1,
    )


def run(argv=None) -> int:
    """The command line (see the module's docstring) after its first line
    (``training.main``); returns the exit status."""
    ap = build_parser()
    ap.parse_args(argv)  # --help and malformed flags before any compilation

    warm_up(
        TRAINING_ENV_KWARGS.get(TRAIN_ENV_ID),
        threaded=True,
        file=sys.stdout,
        prefix="  compiling: ",
    )
    plan = parse_args(argv, ap)
    rollout = (
        plan.n_envs * int(plan.algo_kwargs.get("n_steps", 1)) if plan.algo == "ppo" else plan.n_envs
    )
    steps = -(-plan.total_timesteps // rollout) * rollout
    what = "env steps in all, counting the resumed ones" if plan.resume else "env steps"
    print(
        f"{plan.algo.upper()} on {plan.env_id} {json.dumps(plan.env_kwargs)}: {steps:,d} {what} "
        f"(--timesteps {plan.total_timesteps:,d} rounded up to whole rollouts of "
        f"{rollout:,d} = {plan.n_envs} envs x {rollout // plan.n_envs} steps) -> {plan.out}",
        flush=True,
    )
    cb = solve_callback(plan)
    if cb is not None:
        print(
            f"checking the targets every {plan.solve_every:,d} env steps on "
            f"{plan.solve_episodes} episodes per grid speed and start (training.solved; "
            f"--solve-every 0: none); training stops at the first check passed",
            flush=True,
        )
    try:
        model, _, meta = train(plan, callback=cb)
    except UsageError as e:
        ap.error(str(e))
    print(f"trained {model.num_timesteps} steps in {meta['train_seconds']:.0f} s -> {plan.out}")
    if cb is not None:
        report_solve(plan, cb, meta)
    if plan.export is not None:
        print(f"exported the policy (no pickles) -> {plan.export}")
    if plan.eval_episodes > 0:
        if plan.env_id == PATH_ENV_ID:
            final_path_evaluation(plan)
        else:
            final_evaluation(plan)
    print(next_steps(plan))
    return 0
