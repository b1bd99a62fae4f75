"""The command line of training: ``python train.py``'s arguments, validated into a
``TrainPlan`` (what to train, on which task, with which hyperparameters, where to write it)
before anything is written or compiled. The options are described in ``training.train``.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import shlex
import sys
import zipfile
from pathlib import Path

from cpa_gym.checks import is_integer

# Nothing that loads numba, torch or the model at import, so that main() prints its first
# line at once (cpa_gym_agents.tasks and cpa_gym are imported where they are used).
from .. import rundir
from ..cli import json_object, one_line, prog
from ..policies.algos import (
    ALGOS,
    MIRROR_CALLBACK_PATH,
    MIRROR_POLICY,
    MIRROR_POLICY_PATH,
    ZOO_KEYS,
    algo_class,
    algo_of_model,
    config_env_ids,
    hyperparams,
    learning_starts,
)
from ..task_ids import SOLVE_ENV_IDS, TRAIN_ENV_ID, TRAINING_ENV_KWARGS
from ..tasks import check_task, env_ids

#: The parser's description: the first paragraph of the training command's docstring.
_DESCRIPTION = (
    "Train a Stable-Baselines3 agent to balance the CPA bicycle below its self-stable speed."
)

__all__ = [
    "TrainPlan",
    "UsageError",
    "build_parser",
    "parse_args",
    "EVAL_CALLBACK_SEED",
    "FINAL_EVAL_SEED",
    "SOLVE_EVERY",
    "EVAL_KEEP_KEYS",
    "POLICY_KEEP_KEYS",
]

# Seed offsets: training uses seed + i, EvalCallback seed + 1e6 + i, the final evaluation
# seed + 2e6 + k, so the final evaluation is on episodes no part of training has seen.
EVAL_CALLBACK_SEED = 1_000_000
FINAL_EVAL_SEED = 2_000_000
#: torch threads of the update (benchmarks/bench_train.py, 2 cores: 2 are 1.4x faster idle
#: and 2.3x slower on a loaded machine; 1 is never much slower).
DEFAULT_TORCH_THREADS = 1
#: Env steps between checks of TRAIN_ENV_ID's targets (training.solved, recipes/full_range.yaml).
SOLVE_EVERY = 100_000
#: Keywords of a run's env_kwargs that say which bicycle it rides and what it senses, kept by
#: the final evaluation; the others shape training (the evaluation is on the registered task).
EVAL_KEEP_KEYS = (
    "params",
    "steer_axis",
    "param_spread",
    "observe_params",
    "observe_actions",
    "observe_integrals",
    "observation",
    "obs_noise",
    "max_steer_torque",
    "max_wheel_torque",
    "dt",
    "integrator",
    "substeps",
    "speed_range",
    "max_roll",
    "min_margin",
)
#: ... and the path task's preview (how many numbers its policy observes): kept wherever ridden.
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
    algo_kwargs: dict  # keywords of the SB3 class
    policy: str
    normalize: dict
    noise_type: str | None
    noise_std: float
    out: Path
    frame_stack: int = 1  # observations the policy sees at once (VecFrameStack)
    export: Path | None = None  # --export: a pickle-free copy of the final policy
    overwrite: bool = False
    resume: Path | None = None
    init_from: Path | None = None  # --init-from: a trained policy to start from
    warm_start: dict | None = None  # what --init-from copied (set when the model is built)
    tensorboard: bool = False
    checkpoint_every: int = 100_000
    eval_episodes: int = 200
    torch_threads: int = 1
    solve_every: int = 0  # env steps between checks of the targets (0: none)
    solve_episodes: int = 20  # episodes per grid speed and start of each check
    progress: bool = True
    command: str = ""
    warnings: list = dataclasses.field(default_factory=list)

    def meta(self) -> dict:
        """The run's meta.json content: what was trained, how, and from which command."""
        return dict(
            algo=self.algo,
            name=self.algo,
            env_id=self.env_id,
            env_kwargs=self.env_kwargs,
            seed=self.seed,
            n_envs=self.n_envs,
            hyperparams=dict(
                self.algo_kwargs,
                policy=self.policy,
                normalize=self.normalize,
                noise_type=self.noise_type,
                noise_std=self.noise_std,
                frame_stack=self.frame_stack,
            ),
            resumed_from=None if self.resume is None else str(self.resume),
            init_from=None if self.init_from is None else str(self.init_from),
            command=self.command,
        )


# --------------------------------------------------------------------------- arguments
def _add_run_dir_options(ap) -> None:
    """Where the run is written, and what it starts from."""
    ap.add_argument(
        "--out",
        type=Path,
        help="run directory (default runs/<algo>-seed<seed>, for other tasks "
        "runs/<env>-<algo>-seed<seed>; a resumed run: its own)",
    )
    ap.add_argument(
        "--export",
        type=Path,
        metavar="DIR",
        help="also write the final policy in the safe format (no pickles: "
        "policy.json, policy.npz, normalize.npz and meta.json) into DIR, "
        "e.g. to ship it; refused if DIR holds files, unless --overwrite",
    )
    ap.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what an earlier run wrote into a non-empty --out",
    )
    ap.add_argument(
        "--resume",
        type=Path,
        metavar="CHECKPOINT_OR_RUN_DIR",
        help="checkpoint .zip to continue from, or a run directory (its newest "
        "complete checkpoint)",
    )
    ap.add_argument(
        "--init-from",
        type=Path,
        metavar="POLICY_DIR",
        help="start from this trained policy (safe format, e.g. "
        "agents/pretrained/full-range), also of another task: weights where "
        "the shapes agree, observations matched by name (cpa_gym_agents.training.warmstart)",
    )


def _add_training_loop_options(ap) -> None:
    """Logs, evaluations, checkpoints and the checks of the targets during training."""
    ap.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs")
    ap.add_argument(
        "--eval-episodes",
        type=int,
        default=200,
        help="episodes of the final evaluation (0 skips it)",
    )
    ap.add_argument(
        "--checkpoint-every",
        type=int,
        default=100_000,
        help="env steps between checkpoints (and EvalCallback evaluations)",
    )
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=DEFAULT_TORCH_THREADS,
        metavar="N",
        help=f"threads of torch's update (default {DEFAULT_TORCH_THREADS}: "
        "benchmarks/bench_train.py measures why)",
    )
    ap.add_argument(
        "--solve-every",
        type=int,
        metavar="STEPS",
        help="check the full-range targets (cpa_gym_agents.training.solved; defined on "
        f"{', '.join(SOLVE_ENV_IDS)}) every STEPS env steps and stop at the "
        "first check passed; 0: no checks, train the whole budget (default "
        f"{SOLVE_EVERY:,d} on {TRAIN_ENV_ID}, else 0)",
    )
    ap.add_argument(
        "--solve-episodes",
        type=int,
        default=20,
        metavar="N",
        help="episodes per grid speed and start of each check (default 20)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python train.py``'s options (``parse_args`` validates them)."""
    ap = argparse.ArgumentParser(prog=prog("python train.py"), description=_DESCRIPTION)
    ap.add_argument(
        "--algo", choices=tuple(ALGOS), help="default ppo (a resumed run: the checkpoint's)"
    )
    ap.add_argument(
        "--env",
        metavar="ID",
        help=f"task id ({', '.join(env_ids())}); default {TRAIN_ENV_ID} (a resumed run: its own)",
    )
    ap.add_argument("--seed", type=int, help="default 0 (a resumed run: its own)")
    ap.add_argument("--timesteps", type=int, help="override n_timesteps of the config")
    ap.add_argument("--n-envs", type=int, help="override n_envs of the config")
    ap.add_argument(
        "--env-kwargs",
        type=json_object,
        metavar="JSON",
        help="JSON object of environment keywords, e.g. '{\"obs_noise\": 0.01}'",
    )
    ap.add_argument(
        "--hyperparams",
        type=json_object,
        default={},
        metavar="JSON",
        help="JSON object overriding keys of the config block",
    )
    _add_run_dir_options(ap)
    _add_training_loop_options(ap)
    return ap


def _resume_source(ap, path: Path):
    """(checkpoint, its algorithm, its run's meta.json contents) for ``--resume``."""
    if not path.exists():
        ap.error(f"--resume: cannot resume from {path}: no such file or directory")
    if path.is_dir():
        try:
            path = rundir.latest_checkpoint(path)
        except FileNotFoundError as e:
            ap.error(f"--resume: cannot resume from {path}: {one_line(e)}")
    if not zipfile.is_zipfile(path):
        ap.error(f"--resume: cannot resume from {path}: not an SB3 model file (not a zip archive)")
    if not rundir.stats_for(path).is_file():
        ap.error(
            f"--resume: cannot resume from {path}: its VecNormalize statistics "
            f"{rundir.stats_for(path)} are missing"
        )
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
    check_task(ap, env_id, env_kwargs).close()  # the task's own validation, once
    return resume, meta, algo, seed, env_id, env_kwargs


def _config_hyperparams(ap, a, algo, env_id) -> dict:
    """The config block of (algo, env_id) updated with --hyperparams, every key checked."""
    try:
        hp = hyperparams(algo, env_id)
    except ValueError as e:
        ap.error(f"--env {env_id}: {one_line(e)} (configured: {', '.join(config_env_ids(algo))})")
    sig = inspect.signature(algo_class(algo).__init__).parameters
    allowed = set(sig) - {
        "self",
        "env",
        "policy",
        "seed",
        "device",
        "verbose",
        "tensorboard_log",
        "_init_setup_model",
    }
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
    for flag, v, lo in (
        ("--timesteps", a.timesteps, 1),
        ("--n-envs", a.n_envs, 1),
        ("--checkpoint-every", a.checkpoint_every, 1),
        ("--eval-episodes", a.eval_episodes, 0),
        ("--torch-threads", a.torch_threads, 1),
        ("--solve-every", a.solve_every, 0),
        ("--solve-episodes", a.solve_episodes, 1),
    ):
        if v is not None and v < lo:
            ap.error(f"{flag} must be >= {lo}, got {v}")
    try:
        total = a.timesteps or int(float(hp.pop("n_timesteps")))
        n_envs = a.n_envs or int(meta.get("n_envs") or hp.pop("n_envs", 1))
    except (KeyError, TypeError, ValueError) as e:
        ap.error(
            f"--algo {algo} --env {env_id}: bad n_timesteps/n_envs in the config: {one_line(e)}"
        )
    hp.pop("n_timesteps", None)
    hp.pop("n_envs", None)
    if total < 1 or n_envs < 1:
        ap.error(f"--timesteps / --n-envs must be >= 1, got {total} / {n_envs}")
    return total, n_envs


def _policy_settings(ap, hp, meta) -> dict:
    """The TrainPlan fields that ``hp`` holds beside the algorithm's keywords (taken out)."""
    normalize = dict(hp.pop("normalize", {"norm_obs": True, "norm_reward": True}))
    policy = hp.pop("policy", "MlpPolicy")
    policy = MIRROR_POLICY if policy == MIRROR_POLICY_PATH else policy
    callback = hp.pop("callback", None)  # the zoo's side of the mirror: train.py's own below
    if callback not in (None, MIRROR_CALLBACK_PATH):
        ap.error(
            f"--hyperparams: train.py takes no rl-zoo callback but {MIRROR_CALLBACK_PATH} "
            f"(the symmetric policy's, which it sets up itself), got {callback!r}"
        )
    if policy not in ("MlpPolicy", MIRROR_POLICY):
        ap.error(
            f"--hyperparams: policy must be MlpPolicy or {MIRROR_POLICY} (PPO's, left-right "
            f"symmetric: cpa_gym_agents.policies.mirror), got {policy!r}"
        )
    noise_type, noise_std = hp.pop("noise_type", None), float(hp.pop("noise_std", 0.1))
    if noise_type not in (None, "normal"):
        ap.error(f"--hyperparams: noise_type must be 'normal' or absent, got {noise_type!r}")
    # A resumed run keeps the history length its checkpoint was trained with.
    frame_stack = hp.pop("frame_stack", (meta.get("hyperparams") or {}).get("frame_stack"))
    frame_stack = 1 if frame_stack is None else frame_stack
    if not is_integer(frame_stack) or frame_stack < 1:
        ap.error(
            f"--hyperparams: frame_stack must be a positive int (1: no history), got "
            f"{frame_stack!r}"
        )
    return dict(
        normalize=normalize,
        policy=policy,
        noise_type=noise_type,
        noise_std=noise_std,
        frame_stack=frame_stack,
    )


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
        ap.error(
            f"--overwrite: it would delete {resume}, which --resume reads; resume into "
            f"its own run directory without --overwrite, or pick another --out"
        )
    if not rundir.is_empty(out) and not (a.overwrite or own_run):
        ap.error(
            f"--out: {out} already holds files; pass --overwrite to replace what an "
            f"earlier run wrote there, or --resume to continue that run"
        )
    return out


def _check_export(ap, export, out, overwrite) -> None:
    if export is not None and export.resolve() != out.resolve():
        if export.exists() and not export.is_dir():
            ap.error(f"--export: {export} exists and is not a directory")
        if not rundir.is_empty(export) and not overwrite:
            ap.error(
                f"--export: {export} already holds files; pass --overwrite to replace "
                f"the policy files there"
            )
        if export.resolve() in out.resolve().parents or out.resolve() in export.resolve().parents:
            ap.error(f"--export: {export} must not contain, or be inside, the run directory {out}")


def _check_init_from(ap, init, resume) -> None:
    if init is None:
        return
    if resume is not None:
        ap.error("--init-from: not with --resume (a resumed run has its own weights)")
    if not (init / "policy.npz").is_file() or not (init / "normalize.npz").is_file():
        ap.error(
            f"--init-from: {init} has no policy.npz and normalize.npz (a policy in "
            f"the safe format: a shipped policy, or a run directory)"
        )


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
            f"the agent will not be updated a single time; train for more than {starts} steps"
        )

    out = _out_dir(ap, a, resume, env_id, algo, seed)
    _check_export(ap, a.export, out, a.overwrite)
    _check_init_from(ap, a.init_from, resume)
    solve_every = a.solve_every
    if solve_every is None:
        solve_every = SOLVE_EVERY if env_id == TRAIN_ENV_ID else 0
    elif solve_every and env_id not in SOLVE_ENV_IDS:
        ap.error(
            f"--solve-every: the targets are defined for {', '.join(SOLVE_ENV_IDS)} "
            f"only, not {env_id}; pass 0 or leave it out"
        )
    cmd = " ".join(
        [prog("python train.py"), shlex.join(sys.argv[1:] if argv is None else list(argv))]
    )
    return TrainPlan(
        algo=algo,
        env_id=env_id,
        env_kwargs=env_kwargs,
        seed=seed,
        total_timesteps=total,
        n_envs=n_envs,
        algo_kwargs=hp,
        **settings,
        out=out,
        export=a.export,
        overwrite=a.overwrite,
        resume=resume,
        init_from=a.init_from,
        tensorboard=a.tensorboard,
        checkpoint_every=a.checkpoint_every,
        eval_episodes=a.eval_episodes,
        progress=not a.no_progress,
        command=cmd.strip(),
        torch_threads=a.torch_threads,
        solve_every=solve_every,
        solve_episodes=a.solve_episodes,
        warnings=plan_warnings,
    )
