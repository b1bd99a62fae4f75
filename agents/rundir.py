"""The layout of a training run directory: the one definition of every name train.py writes
and ``load_policy`` and ``--resume`` read.

    RUN/
      meta.json                         how the run was made (written first, completed last)
      model.zip + vecnormalize.pkl      the final model and its VecNormalize statistics (pickles)
      policy.json + policy.npz + normalize.npz
                                        the same final policy in the safe format, which loads
                                        without unpickling (``cpa_gym_agents.policies.export``; what
                                        ``load_policy`` reads when it is there)
      checkpoints/ckpt_<N>_steps.zip + checkpoints/ckpt_vecnormalize_<N>_steps.pkl
      eval/best_model.zip + eval/best_model_vecnormalize.pkl, eval/evaluations.npz
      eval.json, success_vs_speed.png   the final evaluation
      tb/                               TensorBoard logs (--tensorboard)

Every model file has its statistics beside it, found by ``stats_for``; the checkpoint names
are SB3's ``CheckpointCallback`` names, so runs written before this module still resume.

The safe format (``SAFE_FILES``; the shipped policies are only these three and a meta.json):
``policy.json`` says how to rebuild the network (algorithm, SB3 policy class and keywords,
observation and action spaces as plain numbers, where it was exported from),
``policy.npz`` holds the network's tensors and ``normalize.npz`` the VecNormalize statistics
(numbers only; both are read with ``numpy.load(..., allow_pickle=False)``). Checkpoints and
``eval/best_model.zip`` stay pickles only: they are for ``--resume`` and for exporting.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

__all__ = [
    "MODEL",
    "STATS",
    "META",
    "POLICY_JSON",
    "POLICY_WEIGHTS",
    "NORMALIZE",
    "SAFE_FILES",
    "EVAL_JSON",
    "EVAL_PLOT",
    "CHECKPOINTS",
    "EVAL_DIR",
    "BEST_MODEL",
    "TENSORBOARD",
    "checkpoint_model",
    "checkpoint_stats",
    "checkpoint_steps",
    "stats_for",
    "run_dir_of",
    "model_file",
    "latest_checkpoint",
    "best_model",
    "default_run_dir",
    "artifacts",
    "clear_artifacts",
    "is_empty",
    "write_meta",
    "atomic_write",
]

MODEL = "model.zip"
STATS = "vecnormalize.pkl"
META = "meta.json"
POLICY_JSON = "policy.json"  # the safe format: how to rebuild the network
POLICY_WEIGHTS = "policy.npz"  # its tensors (numpy arrays only)
NORMALIZE = "normalize.npz"  # its VecNormalize statistics (numpy arrays only)
SAFE_FILES = (POLICY_JSON, POLICY_WEIGHTS, NORMALIZE)
EVAL_JSON = "eval.json"
EVAL_PLOT = "success_vs_speed.png"
CHECKPOINTS = "checkpoints"
EVAL_DIR = "eval"
BEST_MODEL = "best_model.zip"
EVAL_LOG = "evaluations.npz"
TENSORBOARD = "tb"
_PREFIX = "ckpt"
_CKPT = re.compile(rf"{_PREFIX}_(\d+)_steps\.zip")
_CKPT_STATS = re.compile(rf"{_PREFIX}_vecnormalize_(\d+)_steps\.pkl")


def checkpoint_model(run, steps: int) -> Path:
    """The checkpoint model file of ``run`` after ``steps`` env steps."""
    return Path(run) / CHECKPOINTS / f"{_PREFIX}_{int(steps)}_steps.zip"


def checkpoint_stats(run, steps: int) -> Path:
    """The VecNormalize statistics saved with that checkpoint."""
    return Path(run) / CHECKPOINTS / f"{_PREFIX}_vecnormalize_{int(steps)}_steps.pkl"


def checkpoint_steps(path) -> int | None:
    """The step count in a checkpoint file name, or None if ``path`` is not one."""
    m = _CKPT.fullmatch(Path(path).name)
    return int(m.group(1)) if m else None


def best_model(run) -> Path:
    """The best model the evaluation callback kept in ``run``."""
    return Path(run) / EVAL_DIR / BEST_MODEL


def stats_for(model: Path) -> Path:
    """Where the VecNormalize statistics of the model file ``model`` are: ``vecnormalize.pkl``
    for ``model.zip``, the checkpoint's pair for a checkpoint, ``<stem>_vecnormalize.pkl``
    for any other ``<stem>.zip`` (e.g. ``eval/best_model_vecnormalize.pkl``)."""
    model = Path(model)
    if model.name == MODEL:
        return model.with_name(STATS)
    steps = checkpoint_steps(model)
    if steps is not None:
        return model.with_name(checkpoint_stats(".", steps).name)
    return model.with_name(f"{Path(model.name).stem}_vecnormalize.pkl")


def run_dir_of(model: Path) -> Path:
    """The run directory a model file belongs to (the one holding meta.json)."""
    model = Path(model)
    parent = model.parent
    if model.name != MODEL and parent.name in (CHECKPOINTS, EVAL_DIR):
        return parent.parent
    return parent


def model_file(path) -> Path:
    """The model file a policy path names: a run directory's ``model.zip``, the file itself,
    or ``path + ".zip"`` (SB3 saves ``foo`` as ``foo.zip``). FileNotFoundError if none."""
    p = Path(path)
    if p.is_dir():
        m = p / MODEL
        if not m.exists():
            raise FileNotFoundError(f"{p} is a directory without a {MODEL} (not a run directory)")
        return m
    if p.is_file():
        return p
    alt = p.with_name(p.name + ".zip")
    if p.suffix != ".zip" and alt.is_file():
        return alt
    raise FileNotFoundError(
        f"no policy at {p} (expected a policy or run directory, a "
        f"{POLICY_JSON} or an SB3 model .zip)"
    )


def latest_checkpoint(directory) -> Path:
    """The newest checkpoint in a run directory (or its ``checkpoints/``) whose statistics
    are beside it: a run killed between the two writes leaves a lone file, never used."""
    d = Path(directory)
    if (d / CHECKPOINTS).is_dir():
        d = d / CHECKPOINTS
    best = None
    for z in d.glob(f"{_PREFIX}_*_steps.zip"):
        steps = checkpoint_steps(z)
        if steps is None or not stats_for(z).exists():
            continue
        if best is None or steps > best[0]:
            best = (steps, z)
    if best is None:
        raise FileNotFoundError(
            f"no complete checkpoint (model zip + VecNormalize statistics) in {d}"
        )
    return best[1]


def default_run_dir(env_id: str, algo: str, seed: int) -> Path:
    # The default task keeps the historical name so the documented commands stay true.
    """``runs/<task>-<algo>-seed<seed>`` (the default task without its id)."""
    if env_id == "CPABicycle-v0":
        return Path("runs") / f"{algo}-seed{seed}"
    return Path("runs") / f"{env_id}-{algo}-seed{seed}"


def artifacts(run) -> list[Path]:
    """The files and folders of ``run`` that train.py writes (and ``--overwrite`` removes);
    anything else in the folder is the user's and is left alone."""
    run = Path(run)
    found = [run / n for n in (META, MODEL, STATS, *SAFE_FILES, EVAL_JSON, EVAL_PLOT, TENSORBOARD)]
    ck = run / CHECKPOINTS
    if ck.is_dir():
        found += [
            f
            for f in ck.iterdir()
            if checkpoint_steps(f) is not None or _CKPT_STATS.fullmatch(f.name)
        ]
    ev = run / EVAL_DIR
    best = ev / BEST_MODEL
    found += [best, stats_for(best), ev / EVAL_LOG]
    found += [f for d in (run, ck, ev) if d.is_dir() for f in d.glob(".*.tmp*")]
    return [f for f in found if f.exists()]


def clear_artifacts(run) -> None:
    """Remove what an earlier run wrote into ``run``, then the folders it leaves empty."""
    run = Path(run)
    for f in artifacts(run):
        if f.is_dir():
            shutil.rmtree(f)
        else:
            f.unlink()
    for d in (run / CHECKPOINTS, run / EVAL_DIR):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()


def is_empty(run) -> bool:
    """Whether ``run`` is missing or an empty directory."""
    run = Path(run)
    return not run.exists() or (run.is_dir() and not any(run.iterdir()))


def atomic_write(path: Path, write) -> None:
    """``write(tmp)`` to a temporary name in the same folder, then rename it over ``path``:
    a run killed mid-write never leaves a truncated file under the real name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_meta(run, meta: dict) -> None:
    """Write (atomically) the run's ``meta.json``."""
    atomic_write(Path(run) / META, lambda p: p.write_text(json.dumps(meta, indent=2)))
