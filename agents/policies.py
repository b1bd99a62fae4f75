"""Trained SB3 policies behind the same ``predict`` interface as the baselines.

A policy is an SB3 model file plus the VecNormalize statistics it was trained with; every
file train.py writes (the final ``model.zip``, a checkpoint, ``eval/best_model.zip``) has its
statistics beside it (``agents.rundir.stats_for``). Load one with::

    from agents import load_policy
    policy = load_policy("agents/pretrained/ppo")      # then policy.predict(obs) -> actions

``path`` is a run directory, a model file, or a model file without its ``.zip``. Without its
statistics a policy sees observations on the wrong scale (the shipped PPO then capsizes
every episode), so missing statistics are an error; ``normalize=False`` loads the raw
policy on purpose.

The shipped policies are in ``PRETRAINED_DIR`` (``shipped_policies()`` lists them), inside
the package, so they are found in an installed wheel as well as in the repository.

Security: SB3 model files and VecNormalize statistics are pickles. Loading one can run
arbitrary code: only load files from a source you trust.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

from . import rundir
from .algos import algo_class, algo_of_model, check_algo

__all__ = ["SB3Policy", "load_policy", "PRETRAINED_DIR", "shipped_policies"]

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


def shipped_policies() -> dict[str, Path]:
    """The policies shipped in ``PRETRAINED_DIR``, by folder name."""
    return {d.name: d for d in sorted(PRETRAINED_DIR.iterdir())
            if d.is_dir() and (d / rundir.MODEL).is_file()}


class SB3Policy:
    """An SB3 model plus its VecNormalize (``None``: observations go in raw)."""

    def __init__(self, model, vec_normalize=None, name: str = "sb3"):
        self.model, self.vec_normalize, self.name = model, vec_normalize, name

    def reset(self, n_envs: int) -> None:
        pass

    def normalize(self, obs):
        # VecNormalize's own method, so loaded policies act exactly as in training.
        return obs if self.vec_normalize is None else self.vec_normalize.normalize_obs(obs)

    def predict(self, obs, episode_start=None):
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        act, _ = self.model.predict(self.normalize(obs), deterministic=True)
        return np.clip(np.asarray(act, dtype=np.float32).reshape(obs.shape[0], -1), -1, 1)


def _not_found(e: FileNotFoundError, path) -> FileNotFoundError:
    names = ", ".join(shipped_policies()) or "none"
    return FileNotFoundError(f"{e}; the shipped policies ({names}) are in {PRETRAINED_DIR}")


def load_policy(path, algo: str | None = None, device: str = "cpu",
                normalize: bool = True) -> SB3Policy:
    """Load a trained policy (see the module docstring).

    ``algo`` defaults to the run's meta.json, else to what the model file says. Raises
    ``FileNotFoundError`` when there is no model, or no statistics and ``normalize`` is
    true, and ``ValueError`` with the reason when a file is corrupt or does not fit the
    CPA bicycle tasks."""
    if not isinstance(path, (str, Path)):
        raise TypeError(f"path must be a str or Path, got {type(path).__name__}")
    if not isinstance(normalize, bool):
        raise TypeError(f"normalize must be a bool, got {type(normalize).__name__}")
    try:
        model_path = rundir.model_file(path)
    except FileNotFoundError as e:
        raise _not_found(e, path) from None
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"{model_path} is not an SB3 model file (not a zip archive)")
    stats_path = rundir.stats_for(model_path)
    if normalize and not stats_path.is_file():
        raise FileNotFoundError(
            f"{model_path} has no VecNormalize statistics (expected {stats_path}); without "
            f"them the policy sees unnormalised observations. Pass normalize=False to load "
            f"it raw on purpose")
    meta_path = rundir.run_dir_of(model_path) / rundir.META
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except ValueError as e:
        raise ValueError(f"{meta_path} is not valid JSON: {e}") from e
    algo = check_algo(algo or meta.get("algo") or algo_of_model(model_path) or "ppo")
    try:
        model = algo_class(algo).load(model_path, device=device)
    except Exception as e:  # SB3 raises many types for a damaged archive
        raise ValueError(f"could not load {algo.upper()} model from {model_path}: {e}") from e
    from cpa_gym.envs import OBS_NAMES

    n_obs = len(OBS_NAMES)
    if model.observation_space.shape != (n_obs,) or model.action_space.shape != (2,):
        raise ValueError(f"{model_path} was trained on observations {model.observation_space}"
                         f" and actions {model.action_space}, not the CPA bicycle tasks' "
                         f"({n_obs},) and (2,)")
    vn = None
    if normalize:
        try:
            with open(stats_path, "rb") as f:
                vn = pickle.load(f)
        except Exception as e:
            raise ValueError(f"could not read VecNormalize statistics {stats_path}: {e}") from e
        rms = getattr(vn, "obs_rms", None)
        if not hasattr(vn, "normalize_obs") or np.shape(getattr(rms, "mean", None)) != (n_obs,):
            raise ValueError(f"{stats_path} does not hold VecNormalize observation statistics "
                             f"for {n_obs} observations")
    return SB3Policy(model, vn, name=meta.get("name", algo))
