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
    cpa-gym-train ...                    # the same, installed (python -m cpa_gym_agents.train)

Trains on the task's batched SB3 VecEnv (one compiled call steps every sub-environment),
normalises observations and rewards with VecNormalize (its statistics are saved beside every
model file), evaluates during training (EvalCallback, the best model kept with its
statistics) and checkpoints atomically. On ``CPABicycleFullRange-v1`` it also checks the
full-range targets every 100k env steps (``agents.solve``; ``--solve-every``) and stops at
the first check passed. At the end it evaluates the agent and the baselines
on the same fresh seeds and prints a table of both measures (balanced, survived).
``frame_stack`` k (a config or ``--hyperparams`` key, as in rl-baselines3-zoo) stacks the last
k normalised observations with SB3's ``VecFrameStack``; ``load_policy`` keeps that history
itself. ``policy: MirrorMlpPolicy`` (PPO) trains a left-right symmetric policy
(``agents.mirror``; how ``agents/pretrained/robust`` was trained).

Everything is validated (task id and keywords, by building the task once; algorithm and its
config block; numbers; the output folder) before anything is written. An existing non-empty
``--out`` is refused unless ``--overwrite`` (which removes what an earlier run wrote there)
or ``--resume`` continues the run that lives there. The layout of ``--out`` is
``agents.rundir``'s; ``meta.json`` records the command, versions, CPU and training time.

The final model is also written in the safe format beside ``model.zip`` (``policy.json``,
``policy.npz``, ``normalize.npz``; ``agents.export``, checked to act exactly as the saved
model), so ``load_policy`` and ``agents.evaluate`` read the run without unpickling anything;
checkpoints and the best model stay SB3 pickles only (for ``--resume``; ``python -m
agents.export`` converts one). ``--export DIR`` also writes the safe files and the run's
meta.json into DIR: a folder with no pickle in it, e.g. to ship the policy.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import inspect
import json
import math
import os
import platform
import shlex
import sys
import time
from pathlib import Path

# Nothing that loads numba, torch or the model at import, so that main() prints its first
# line at once (agents.tasks and cpa_gym are imported where they are used).
from . import rundir
from .algos import (
    ALGOS,
    MIRROR_POLICY,
    ZOO_KEYS,
    algo_class,
    algo_of_model,
    config_env_ids,
    hyperparams,
    learning_starts,
)
from .cli import check_task, json_object, one_line
from .task_ids import SOLVE_ENV_IDS, TRAIN_ENV_ID, TRAINING_ENV_KWARGS

__all__ = ["TrainPlan", "parse_args", "train", "final_evaluation", "main", "versions",
           "cpu_model", "EVAL_CALLBACK_SEED", "FINAL_EVAL_SEED"]

# Seed offsets: training uses seed + i, EvalCallback seed + 1e6 + i, the final evaluation
# seed + 2e6 + k, so the final evaluation is on episodes no part of training has seen.
EVAL_CALLBACK_SEED = 1_000_000
FINAL_EVAL_SEED = 2_000_000
#: torch threads of the update. benchmarks/bench_train.py on 2 cores, shipped recipe: 2
#: threads are 1.4x faster idle and 2.3x slower on a loaded machine; 1 is never much slower.
DEFAULT_TORCH_THREADS = 1
#: Env steps between the checks of the targets on TRAIN_ENV_ID by default (agents.solve):
#: the recipe report's (agents/configs/recipes/full_range.yaml).
SOLVE_EVERY = 100_000
#: Keywords of a run's env_kwargs that say which bicycle it rides and what it senses: the
#: final evaluation keeps them. The others (episode length, starts, heading commands, reward
#: weights) shape training, and the evaluation is on the registered task instead.
EVAL_KEEP_KEYS = ("params", "steer_axis", "param_spread", "observe_params", "obs_noise",
                  "max_steer_torque", "max_wheel_torque", "dt", "integrator", "substeps",
                  "speed_range", "max_roll", "min_margin")
#: ... and the path task's preview, which sets how many numbers a policy observes: kept
#: wherever a run's policy is ridden or read again.
POLICY_KEEP_KEYS = EVAL_KEEP_KEYS + ("preview",)


class UsageError(Exception):
    """A bad command-line value found after parsing; ``main`` reports it as argparse does."""


@dataclasses.dataclass
class TrainPlan:
    """A validated training run: everything ``train`` needs, nothing written yet."""

    algo: str
    env_id: str
    env_kwargs: dict
    seed: int
    total_timesteps: int
    n_envs: int
    algo_kwargs: dict               # keywords of the SB3 class
    policy: str
    normalize: dict
    noise_type: str | None
    noise_std: float
    out: Path
    frame_stack: int = 1            # observations the policy sees at once (VecFrameStack)
    export: Path | None = None      # --export: a pickle-free copy of the final policy
    overwrite: bool = False
    resume: Path | None = None
    init_from: Path | None = None   # --init-from: a trained policy to start from
    warm_start: dict | None = None  # what --init-from copied (set when the model is built)
    tensorboard: bool = False
    checkpoint_every: int = 100_000
    eval_episodes: int = 200
    torch_threads: int = 1
    solve_every: int = 0            # env steps between checks of the targets (0: none)
    solve_episodes: int = 20        # episodes per grid speed and start of each check
    progress: bool = True
    command: str = ""
    warnings: list = dataclasses.field(default_factory=list)

    def meta(self) -> dict:
        """The run's meta.json content: what was trained, how, and from which command."""
        return dict(algo=self.algo, name=self.algo, env_id=self.env_id,
                    env_kwargs=self.env_kwargs, seed=self.seed, n_envs=self.n_envs,
                    hyperparams=dict(self.algo_kwargs, policy=self.policy,
                                     normalize=self.normalize, noise_type=self.noise_type,
                                     noise_std=self.noise_std,
                                     frame_stack=self.frame_stack),
                    resumed_from=None if self.resume is None else str(self.resume),
                    init_from=None if self.init_from is None else str(self.init_from),
                    command=self.command)


# --------------------------------------------------------------------------- provenance
def versions() -> dict:
    """Versions of Python and the packages a run depends on."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for dist in ("numpy", "numba", "torch", "stable-baselines3", "gymnasium", "scipy",
                 "cpa-gym"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def cpu_model() -> str:
    """The CPU's model name, with its family and model numbers and whether it has AVX-512
    (virtual machines often report only "AMD EPYC", which spans Zen 1 to Zen 4)."""
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break                       # the first processor is enough
                k, _, v = line.partition(":")
                fields[k.strip().lower()] = v.strip()
    except OSError:
        return platform.processor() or platform.machine()
    name = fields.get("model name") or platform.processor() or platform.machine()
    extra = []
    if "cpu family" in fields and "model" in fields:
        extra.append(f"family {fields['cpu family']} model {fields['model']}")
    if "flags" in fields:
        extra.append("AVX-512" if "avx512f" in fields["flags"].split() else "no AVX-512")
    return f"{name} ({', '.join(extra)})" if extra else name


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


# --------------------------------------------------------------------------- arguments
def _prog() -> str:
    base = os.path.basename(sys.argv[0] or "")
    return "python train.py" if base in ("train.py", "", "-c") or base.endswith(".py") \
        else base


def build_parser() -> argparse.ArgumentParser:
    from .tasks import env_ids

    ap = argparse.ArgumentParser(prog=_prog(), description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", choices=tuple(ALGOS),
                    help="default ppo (a resumed run: the checkpoint's)")
    ap.add_argument("--env", metavar="ID",
                    help=f"task id ({', '.join(env_ids())}); default {TRAIN_ENV_ID} (a "
                         f"resumed run: its own)")
    ap.add_argument("--seed", type=int, help="default 0 (a resumed run: its own)")
    ap.add_argument("--timesteps", type=int, help="override n_timesteps of the config")
    ap.add_argument("--n-envs", type=int, help="override n_envs of the config")
    ap.add_argument("--env-kwargs", type=json_object, metavar="JSON",
                    help='JSON object of environment keywords, e.g. \'{"obs_noise": 0.01}\'')
    ap.add_argument("--hyperparams", type=json_object, default={}, metavar="JSON",
                    help="JSON object overriding keys of the config block")
    ap.add_argument("--out", type=Path,
                    help="run directory (default runs/<algo>-seed<seed>, for other tasks "
                         "runs/<env>-<algo>-seed<seed>; a resumed run: its own)")
    ap.add_argument("--export", type=Path, metavar="DIR",
                    help="also write the final policy in the safe format (no pickles: "
                         "policy.json, policy.npz, normalize.npz and meta.json) into DIR, "
                         "e.g. to ship it; refused if DIR holds files, unless --overwrite")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace what an earlier run wrote into a non-empty --out")
    ap.add_argument("--resume", type=Path, metavar="CHECKPOINT_OR_RUN_DIR",
                    help="checkpoint .zip to continue from, or a run directory (its newest "
                         "complete checkpoint)")
    ap.add_argument("--init-from", type=Path, metavar="POLICY_DIR",
                    help="start from this trained policy (safe format, e.g. "
                         "agents/pretrained/full-range), also of another task: weights where "
                         "the shapes agree, observations matched by name (agents.warmstart)")
    ap.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs")
    ap.add_argument("--eval-episodes", type=int, default=200,
                    help="episodes of the final evaluation (0 skips it)")
    ap.add_argument("--checkpoint-every", type=int, default=100_000,
                    help="env steps between checkpoints (and EvalCallback evaluations)")
    ap.add_argument("--torch-threads", type=int, default=DEFAULT_TORCH_THREADS, metavar="N",
                    help=f"threads of torch's update (default {DEFAULT_TORCH_THREADS}: "
                         "benchmarks/bench_train.py measures why)")
    ap.add_argument("--solve-every", type=int, metavar="STEPS",
                    help="check the full-range targets (agents.solve; defined on "
                         f"{', '.join(SOLVE_ENV_IDS)}) every STEPS env steps and stop at the "
                         "first check passed; 0: no checks, train the whole budget (default "
                         f"{SOLVE_EVERY:,d} on {TRAIN_ENV_ID}, else 0)")
    ap.add_argument("--solve-episodes", type=int, default=20, metavar="N",
                    help="episodes per grid speed and start of each check (default 20)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    return ap


def _resume_source(ap, path: Path):
    """(checkpoint, its algorithm, its run's meta.json contents) for ``--resume``."""
    import zipfile

    if not path.exists():
        ap.error(f"--resume: cannot resume from {path}: no such file or directory")
    if path.is_dir():
        try:
            path = rundir.latest_checkpoint(path)
        except FileNotFoundError as e:
            ap.error(f"--resume: cannot resume from {path}: {one_line(e)}")
    if not zipfile.is_zipfile(path):
        ap.error(f"--resume: cannot resume from {path}: not an SB3 model file (not a zip "
                 f"archive)")
    if not rundir.stats_for(path).is_file():
        ap.error(f"--resume: cannot resume from {path}: its VecNormalize statistics "
                 f"{rundir.stats_for(path)} are missing")
    meta_path = rundir.run_dir_of(path) / rundir.META
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except ValueError as e:
        ap.error(f"--resume: {meta_path} is not valid JSON: {one_line(e)}")
    return path, algo_of_model(path) or meta.get("algo"), meta


def _run_source(ap, a):
    """(resume, meta, algo, seed, env_id, env_kwargs): the flags, else what --resume's run
    says, else the defaults; the task is built once to validate it."""
    resume, meta = None, {}
    if a.resume is not None:
        resume, algo_saved, meta = _resume_source(ap, a.resume)
        if a.algo and algo_saved and a.algo != algo_saved:
            ap.error(f"--algo {a.algo}: the checkpoint {resume} was written by {algo_saved}")
        algo = a.algo or algo_saved or "ppo"
    else:
        algo = a.algo or "ppo"
    seed = a.seed if a.seed is not None else int(meta.get("seed") or 0)
    env_id = a.env or meta.get("env_id") or TRAIN_ENV_ID
    if a.env_kwargs is not None:
        env_kwargs = a.env_kwargs
    elif resume is not None:
        env_kwargs = dict(meta.get("env_kwargs") or {})
    else:
        env_kwargs = dict(TRAINING_ENV_KWARGS.get(env_id, {}))
    check_task(ap, env_id, env_kwargs).close()   # the task's own validation, once
    return resume, meta, algo, seed, env_id, env_kwargs


def _config_hyperparams(ap, a, algo, env_id) -> dict:
    """The config block of (algo, env_id) updated with --hyperparams, every key checked."""
    try:
        hp = hyperparams(algo, env_id)
    except ValueError as e:
        ap.error(f"--env {env_id}: {one_line(e)} (configured: "
                 f"{', '.join(config_env_ids(algo))})")
    sig = inspect.signature(algo_class(algo).__init__).parameters
    allowed = set(sig) - {"self", "env", "policy", "seed", "device", "verbose",
                          "tensorboard_log", "_init_setup_model"}
    for k in a.hyperparams:
        if k not in allowed and k not in ZOO_KEYS:
            ap.error(f"--hyperparams: {ALGOS[algo]} has no hyperparameter {k!r}")
    hp.update(a.hyperparams)
    for k in hp:
        if k not in allowed and k not in ZOO_KEYS:
            ap.error(f"--algo {algo} --env {env_id}: the config block has an unknown key {k!r}")
    return hp


def _step_counts(ap, a, hp, meta, algo, env_id) -> tuple[int, int]:
    """(total timesteps, n_envs), taking n_timesteps and n_envs out of ``hp``."""
    for flag, v, lo in (("--timesteps", a.timesteps, 1), ("--n-envs", a.n_envs, 1),
                        ("--checkpoint-every", a.checkpoint_every, 1),
                        ("--eval-episodes", a.eval_episodes, 0),
                        ("--torch-threads", a.torch_threads, 1),
                        ("--solve-every", a.solve_every, 0),
                        ("--solve-episodes", a.solve_episodes, 1)):
        if v is not None and v < lo:
            ap.error(f"{flag} must be >= {lo}, got {v}")
    try:
        total = a.timesteps or int(float(hp.pop("n_timesteps")))
        n_envs = a.n_envs or int(meta.get("n_envs") or hp.pop("n_envs", 1))
    except (KeyError, TypeError, ValueError) as e:
        ap.error(f"--algo {algo} --env {env_id}: bad n_timesteps/n_envs in the config: "
                 f"{one_line(e)}")
    hp.pop("n_timesteps", None)
    hp.pop("n_envs", None)
    if total < 1 or n_envs < 1:
        ap.error(f"--timesteps / --n-envs must be >= 1, got {total} / {n_envs}")
    return total, n_envs


def _policy_settings(ap, hp, meta) -> dict:
    """The TrainPlan fields that ``hp`` holds beside the algorithm's keywords (taken out)."""
    from cpa_gym.checks import is_integer

    normalize = dict(hp.pop("normalize", {"norm_obs": True, "norm_reward": True}))
    policy = hp.pop("policy", "MlpPolicy")
    if policy not in ("MlpPolicy", MIRROR_POLICY):
        ap.error(f"--hyperparams: policy must be MlpPolicy or {MIRROR_POLICY} (PPO's, left-right "
                 f"symmetric: agents.mirror), got {policy!r}")
    noise_type, noise_std = hp.pop("noise_type", None), float(hp.pop("noise_std", 0.1))
    if noise_type not in (None, "normal"):
        ap.error(f"--hyperparams: noise_type must be 'normal' or absent, got {noise_type!r}")
    # A resumed run keeps the history length its checkpoint was trained with.
    frame_stack = hp.pop("frame_stack", (meta.get("hyperparams") or {}).get("frame_stack"))
    frame_stack = 1 if frame_stack is None else frame_stack
    if not is_integer(frame_stack) or frame_stack < 1:
        ap.error(f"--hyperparams: frame_stack must be a positive int (1: no history), got "
                 f"{frame_stack!r}")
    return dict(normalize=normalize, policy=policy, noise_type=noise_type,
                noise_std=noise_std, frame_stack=frame_stack)


def _out_dir(ap, a, resume, env_id, algo, seed) -> Path:
    """--out (else the resumed run's directory, else the default), checked to be writable."""
    if a.out is not None:
        out = a.out
    elif resume is not None:
        out = rundir.run_dir_of(resume)
    else:
        out = rundir.default_run_dir(env_id, algo, seed)
    if out.exists() and not out.is_dir():
        ap.error(f"--out: {out} exists and is not a directory")
    own_run = resume is not None and out.resolve() == rundir.run_dir_of(resume).resolve()
    if a.overwrite and resume is not None and out.resolve() in resume.resolve().parents:
        ap.error(f"--overwrite: it would delete {resume}, which --resume reads; resume into "
                 f"its own run directory without --overwrite, or pick another --out")
    if not rundir.is_empty(out) and not (a.overwrite or own_run):
        ap.error(f"--out: {out} already holds files; pass --overwrite to replace what an "
                 f"earlier run wrote there, or --resume to continue that run")
    return out


def _check_export(ap, export, out, overwrite) -> None:
    if export is not None and export.resolve() != out.resolve():
        if export.exists() and not export.is_dir():
            ap.error(f"--export: {export} exists and is not a directory")
        if not rundir.is_empty(export) and not overwrite:
            ap.error(f"--export: {export} already holds files; pass --overwrite to replace "
                     f"the policy files there")
        if export.resolve() in out.resolve().parents or out.resolve() in export.resolve().parents:
            ap.error(f"--export: {export} must not contain, or be inside, the run directory "
                     f"{out}")


def _check_init_from(ap, init, resume) -> None:
    if init is None:
        return
    if resume is not None:
        ap.error("--init-from: not with --resume (a resumed run has its own weights)")
    if not (init / "policy.npz").is_file() or not (init / "normalize.npz").is_file():
        ap.error(f"--init-from: {init} has no policy.npz and normalize.npz (a policy in "
                 f"the safe format: a shipped policy, or a run directory)")


def parse_args(argv=None, ap: argparse.ArgumentParser | None = None) -> TrainPlan:
    """Parse and validate the command line (argparse errors, exit 2, for every bad value)."""
    ap = ap or build_parser()
    a = ap.parse_args(argv)
    resume, meta, algo, seed, env_id, env_kwargs = _run_source(ap, a)
    hp = _config_hyperparams(ap, a, algo, env_id)
    total, n_envs = _step_counts(ap, a, hp, meta, algo, env_id)
    settings = _policy_settings(ap, hp, meta)

    plan_warnings = []
    starts = learning_starts(algo, hp)
    if total <= starts:
        plan_warnings.append(
            f"--timesteps {total} does not exceed {ALGOS[algo]}'s learning_starts ({starts}): "
            f"the agent will not be updated a single time; train for more than {starts} steps")

    out = _out_dir(ap, a, resume, env_id, algo, seed)
    _check_export(ap, a.export, out, a.overwrite)
    _check_init_from(ap, a.init_from, resume)
    solve_every = a.solve_every
    if solve_every is None:
        solve_every = SOLVE_EVERY if env_id == TRAIN_ENV_ID else 0
    elif solve_every and env_id not in SOLVE_ENV_IDS:
        ap.error(f"--solve-every: the targets are defined for {', '.join(SOLVE_ENV_IDS)} "
                 f"only, not {env_id}; pass 0 or leave it out")
    cmd = " ".join([_prog(), shlex.join(sys.argv[1:] if argv is None else list(argv))])
    return TrainPlan(algo=algo, env_id=env_id, env_kwargs=env_kwargs, seed=seed,
                     total_timesteps=total, n_envs=n_envs, algo_kwargs=hp, **settings,
                     out=out, export=a.export,
                     overwrite=a.overwrite, resume=resume, init_from=a.init_from,
                     tensorboard=a.tensorboard,
                     checkpoint_every=a.checkpoint_every, eval_episodes=a.eval_episodes,
                     progress=not a.no_progress, command=cmd.strip(),
                     torch_threads=a.torch_threads, solve_every=solve_every,
                     solve_episodes=a.solve_episodes, warnings=plan_warnings)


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
                raise UsageError(f"--hyperparams: {k} must be a number or 'lin_<number>', "
                                 f"got {v!r}")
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
    for opt in (getattr(obj, "optimizer", None) for obj in
                (model.policy, getattr(model, "actor", None), getattr(model, "critic", None))):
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
    import numpy as np
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from .tasks import make_sb3_env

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
            raise UsageError(f"--resume: cannot resume from {plan.resume}: {one_line(e)}") \
                from e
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
        model = cls(policy, venv, seed=plan.seed, device="cpu", verbose=0,
                    tensorboard_log=tb, **kw)
    except (TypeError, ValueError, AssertionError) as e:
        raise UsageError(f"--hyperparams: {ALGOS[plan.algo]} rejects the hyperparameters of "
                         f"{plan.env_id}: {one_line(e)}") from e
    if plan.init_from is not None:
        _warm_start(plan, model, venv)
    return venv, model


def mirrored_policy(plan: TrainPlan, vec_normalize, kw: dict):
    """``policy: MirrorMlpPolicy`` (``agents.mirror``): the policy class, with the task's
    observation signs added to ``kw``'s policy_kwargs, and mirrored statistics."""
    from .mirror import MirrorActorCriticPolicy, mirror_normalizer, obs_signs
    from .tasks import make_env
    from .warmstart import obs_names_of

    if plan.algo != "ppo":
        raise UsageError(f"--hyperparams: policy {MIRROR_POLICY} is PPO's (an actor-critic "
                         f"policy), not {ALGOS[plan.algo]}'s")
    names = obs_names_of(make_env(plan.env_id, plan.env_kwargs).unwrapped.cfg)
    try:
        signs = obs_signs(names)
    except ValueError as e:
        raise UsageError(f"--hyperparams: policy {MIRROR_POLICY}: {one_line(e)}") from e
    pk = dict(kw.get("policy_kwargs") or {})
    if pk.get("share_features_extractor") is False:
        raise UsageError(f"--hyperparams: policy {MIRROR_POLICY} needs a shared features "
                         f"extractor")
    pk["obs_signs"] = signs * plan.frame_stack
    kw["policy_kwargs"] = pk
    mirror_normalizer(vec_normalize, signs)
    return MirrorActorCriticPolicy


def _warm_start(plan: TrainPlan, model, venv) -> None:
    """--init-from: the source policy's weights and statistics (``agents.warmstart``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    from .tasks import make_env
    from .warmstart import init_from, obs_names_of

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
        plan.warm_start = init_from(model, norm, plan.init_from, obs_names_of(new),
                                    obs_names_of(src), same_task=src_env == plan.env_id)
    except ValueError as e:
        raise UsageError(one_line(e)) from e


def train(plan: TrainPlan, callback=None):
    """Run ``plan``: returns (model, training VecNormalize, meta). ``callback``: an extra SB3
    callback, run after the checkpoint and evaluation callbacks at every step."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from .callbacks import AtomicCheckpointCallback, SaveBestWithStatistics, save_model_and_stats
    from .export import export_policy
    from .tasks import make_sb3_env

    for w in plan.warnings:
        print(f"train.py: warning: {w}", file=sys.stderr, flush=True)
    # Fixed per run, so a rerun on the same machine is bit-identical (the thread count
    # changes the last bits of a matrix product).
    torch.set_num_threads(plan.torch_threads)
    venv, model = _build(plan)
    if plan.resume is not None:
        print(f"resumed from {plan.resume} at {model.num_timesteps} steps", flush=True)
    eval_venv = _stack(VecNormalize(
        VecMonitor(make_sb3_env(plan.env_id, 4, plan.seed + EVAL_CALLBACK_SEED,
                                plan.env_kwargs)),
        training=False, norm_reward=False, clip_obs=plan.normalize.get("clip_obs", 10.0)),
        plan.frame_stack)

    out = plan.out
    if plan.overwrite:
        rundir.clear_artifacts(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(plan.meta(), warm_start=plan.warm_start, status="training", started=_now(),
                versions=versions(),
                cpu=cpu_model(), platform=platform.platform(),
                torch_threads=torch.get_num_threads())
    write_meta(out, meta)

    every = max(plan.checkpoint_every // plan.n_envs, 1)
    callbacks = [AtomicCheckpointCallback(every, out),
                 EvalCallback(eval_venv, n_eval_episodes=8, eval_freq=every,
                              best_model_save_path=None,
                              callback_on_new_best=SaveBestWithStatistics(out),
                              log_path=str(out / rundir.EVAL_DIR), deterministic=True,
                              verbose=0)]
    if callback is not None:
        callbacks.append(callback)
    t0 = time.time()
    remaining = plan.total_timesteps - (model.num_timesteps if plan.resume else 0)
    model.learn(max(remaining, 0), callback=CallbackList(callbacks),
                progress_bar=plan.progress, reset_num_timesteps=plan.resume is None,
                tb_log_name=plan.algo)
    train_time = time.time() - t0
    save_model_and_stats(model, out / rundir.MODEL)
    meta.update(status="done", finished=_now(), timesteps=int(model.num_timesteps),
                train_seconds=round(train_time, 1))
    write_meta(out, meta)
    # The safe format beside model.zip (what load_policy reads), checked against it.
    export_policy(out)
    if plan.export is not None and plan.export.resolve() != out.resolve():
        export_policy(out, plan.export)
    return model, venv, meta


def write_meta(out: Path, meta: dict) -> None:
    rundir.atomic_write(out / rundir.META, lambda p: p.write_text(json.dumps(meta, indent=2)))


#: Episodes per course and speed of the path task's final evaluation, at most.
PATH_EVAL_EPISODES = 10


def final_path_evaluation(plan: TrainPlan) -> dict:
    """The path task's final evaluation: the trained policy and ``path-lqr`` on the named
    courses at ``PATH_SPEEDS`` (``agents.path_eval``), fresh seeds; writes eval.json."""
    from .baselines import make_baseline
    from .path_eval import COURSE_NAMES, PATH_SPEEDS, evaluate_path, path_table
    from .policies import load_policy
    from .reports import write_report
    from .tasks import make_env

    n = min(plan.eval_episodes, PATH_EVAL_EPISODES)
    seed = FINAL_EVAL_SEED + plan.seed
    kw = {k: v for k, v in plan.env_kwargs.items() if k in POLICY_KEEP_KEYS}
    policies = {plan.algo: load_policy(plan.out),
                "path-lqr": make_baseline("path-lqr", make_env(plan.env_id, kw))}
    rows = {name: [evaluate_path(pol, c, v, n, seed, kw).summary()
                   for c in COURSE_NAMES for v in PATH_SPEEDS]
            for name, pol in policies.items()}
    print(f"\n{plan.env_id}: {n} episodes per course and speed, seeds {seed}.."
          f"{seed + n - 1}, +-3 deg starts")
    print(path_table(rows))
    write_report(plan.out / rundir.EVAL_JSON, {"env_id": plan.env_id, "env_kwargs": kw,
                                                "seed": seed, "episodes": n,
                                                "summaries": rows})
    return rows


def final_evaluation(plan: TrainPlan) -> dict:
    """The trained policy (loaded back from disk) and the baselines on the same fresh
    seeds; prints the table, writes eval.json and the plot. Returns the summaries."""
    from cpa_gym import BicycleParameters

    from .baselines import BALANCE_BASELINES, make_baseline
    from .episodes import evaluate
    from .figures import success_plot
    from .metrics import summarize
    from .policies import load_policy
    from .reports import describe_run, format_table, make_report, write_report
    from .tasks import make_env, steer_only_limit, task_info

    out, n = plan.out, plan.eval_episodes
    kw = {k: v for k, v in plan.env_kwargs.items() if k in EVAL_KEEP_KEYS}
    probe = make_env(plan.env_id, kw)
    task = task_info(probe)
    seed = FINAL_EVAL_SEED + plan.seed
    policies = {plan.algo: load_policy(out)}
    # lqr-nominal is lqr unless the bicycle differs from the thesis's; with param_spread the
    # lqr row is the nominal design too (one gain schedule for every drawn bicycle).
    names = [b for b in BALANCE_BASELINES if b != "lqr-nominal"
             or task.bike.params != BicycleParameters.thesis()]
    policies.update({b: make_baseline(b, probe) for b in names})
    reports = {name: evaluate(pol, n, seed, kw, env_id=plan.env_id,
                              progress=plan.progress, desc=f"final evaluation: {name}")
               for name, pol in policies.items()}
    summaries = {k: summarize(v) for k, v in reports.items()}
    dropped = sorted(set(plan.env_kwargs) - set(kw))
    print(f"\n{describe_run(plan.env_id, kw, task, n, seed, None, None)}"
          + (f" (the training keywords {', '.join(dropped)} not applied)" if dropped else ""))
    print(format_table(summaries))
    write_report(out / rundir.EVAL_JSON,
                 make_report(reports, env_id=plan.env_id, env_kwargs=kw, seed=seed,
                             episodes_per_speed=n, weave_speed=task.weave_speed))
    lim = steer_only_limit(task)
    success_plot(reports, out / rundir.EVAL_PLOT, task.weave_speed,
                 steer_only=lim if math.isfinite(lim) else None, title=plan.env_id)
    return summaries


def solve_callback(plan: TrainPlan):
    """The ``agents.solve.SolveCallback`` of ``plan`` (None without checks): the targets on
    the registered task (the bicycle keywords of the run kept), seeds ``CHECK_SEED``..,
    stopping at the first check passed."""
    if not plan.solve_every:
        return None
    from .solve import CHECK_SEED, SolveCallback, SolveCheck

    kw = {k: v for k, v in plan.env_kwargs.items() if k in EVAL_KEEP_KEYS}
    check = SolveCheck(plan.env_id, kw, episodes=plan.solve_episodes, seed=CHECK_SEED)
    return SolveCallback(check, plan.solve_every, run_dir=plan.out, stop=True,
                         frame_stack=plan.frame_stack, verbose=1)


def _report_solve(plan: TrainPlan, cb, meta: dict) -> None:
    """Say whether the run passed a check (and record it in meta.json)."""
    from .solve import BEST_DIR, SOLVE_JSON

    s = cb.solved_at
    meta["solved_at"] = None if s is None else dict(steps=s["steps"],
                                                    train_seconds=round(s["train_seconds"], 1))
    write_meta(plan.out, meta)
    if s is not None:
        print(f"passed the targets' check at {s['steps']:,d} env steps "
              f"({s['train_seconds']:.0f} s of training, checks excluded): stopped there; "
              f"every check is in {plan.out / SOLVE_JSON}", flush=True)
    elif cb.history:
        last, best = cb.history[-1], cb.best
        print(f"train.py: warning: no check passed within {plan.total_timesteps:,d} steps; "
              f"the last ({last['steps']:,d} steps) missed {len(last['why'])} cell(s): "
              f"{'; '.join(last['why'][:3])}. The check that missed fewest "
              f"({best['steps']:,d} steps, {len(best['why'])} cell(s)) kept its model in "
              f"{plan.out / BEST_DIR}; train more (--resume {plan.out} --timesteps N) or "
              f"another --seed", file=sys.stderr, flush=True)
    else:
        print(f"train.py: warning: the run ended before its first check "
              f"({plan.solve_every:,d} steps): the targets were not checked",
              file=sys.stderr, flush=True)


def _announce(argv) -> None:
    """The first line, before anything slow: what is about to happen."""
    args = sys.argv[1:] if argv is None else list(argv)
    env = next((args[i + 1] for i, x in enumerate(args[:-1]) if x == "--env"), TRAIN_ENV_ID)
    print(f"{_prog()}: training on {env}; checking the command line and loading the model "
          f"(the first run on a machine compiles it: about a minute and a quarter on 2 cores, then cached)",
          flush=True)


def next_steps(plan: TrainPlan) -> str:
    """The commands that load, evaluate and record a video of the run ``plan`` wrote."""
    out = shlex.quote(str(plan.out))
    return "\n".join([
        "Next:",
        f"  load it:      python -c \"from cpa_gym_agents import load_policy; "
        f"p = load_policy('{plan.out}'); print(p.predict([0.0] * p.obs_size)[0])\"",
        *(_path_steps(out) if plan.env_id == "CPABicyclePath-v0" else _balance_steps(out))])


def _balance_steps(out: str) -> list[str]:
    return [
        f"  evaluate it:  python -m cpa_gym_agents.evaluate --policy {out} lqr --speeds "
        + " ".join(f"{v:g}" for v in (0.56, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88))
        + " --episodes 50",
        f"  watch it:     python -m cpa_gym_agents.video --policy {out} --speed 0.8 --out videos/",
        f"  top view:     python -m cpa_gym_agents.evaluate --policy {out} lqr --trajectories "
        f"trajectories.png"]


def _path_steps(out: str) -> list[str]:
    return [
        f"  evaluate it:  python -m cpa_gym_agents.evaluate --env CPABicyclePath-v0 --policy "
        f"{out} path-lqr --episodes 50",
        f"  top view:     python -m cpa_gym_agents.evaluate --env CPABicyclePath-v0 --policy "
        f"{out} path-lqr --episodes 1 --figure courses.png"]


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    _announce(argv)
    ap = build_parser()
    ap.parse_args(argv)                  # --help and malformed flags before any compilation
    from cpa_gym.warmup import warm_up

    warm_up(TRAINING_ENV_KWARGS.get(TRAIN_ENV_ID), threaded=True, file=sys.stdout,
            prefix="  compiling: ")
    plan = parse_args(argv, ap)
    rollout = plan.n_envs * int(plan.algo_kwargs.get("n_steps", 1)) if plan.algo == "ppo" \
        else plan.n_envs
    steps = -(-plan.total_timesteps // rollout) * rollout
    what = "env steps in all, counting the resumed ones" if plan.resume else "env steps"
    print(f"{plan.algo.upper()} on {plan.env_id} {json.dumps(plan.env_kwargs)}: {steps:,d} {what} "
          f"(--timesteps {plan.total_timesteps:,d} rounded up to whole rollouts of "
          f"{rollout:,d} = {plan.n_envs} envs x {rollout // plan.n_envs} steps) -> {plan.out}",
          flush=True)
    cb = solve_callback(plan)
    if cb is not None:
        print(f"checking the targets every {plan.solve_every:,d} env steps on "
              f"{plan.solve_episodes} episodes per grid speed and start (agents.solve; "
              f"--solve-every 0: none); training stops at the first check passed", flush=True)
    try:
        model, _, meta = train(plan, callback=cb)
    except UsageError as e:
        ap.error(str(e))
    print(f"trained {model.num_timesteps} steps in {meta['train_seconds']:.0f} s -> {plan.out}")
    if cb is not None:
        _report_solve(plan, cb, meta)
    if plan.export is not None:
        print(f"exported the policy (no pickles) -> {plan.export}")
    if plan.eval_episodes > 0:
        if plan.env_id == "CPABicyclePath-v0":
            final_path_evaluation(plan)
        else:
            final_evaluation(plan)
    print(next_steps(plan))
    return 0


if __name__ == "__main__":
    sys.exit(main())
