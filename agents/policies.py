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

What a policy observes comes with it. A policy trained with ``observe_params=True`` sees 13
numbers a step (``OBS_NAMES`` then ``PARAM_OBS_NAMES``), and its ``env_kwargs`` say so
(``{"observe_params": True}``): ``agents.evaluate`` builds its environments with them. A
policy trained with ``frame_stack`` k > 1 (the rl-baselines3-zoo key, SB3's
``VecFrameStack`` over ``VecNormalize``) sees its last k normalised observations, oldest
first, zeros before the episode's first; ``predict`` keeps that history itself (per row,
cleared where ``episode_start`` is true), exactly as ``VecFrameStack`` did in training.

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
    """An SB3 model plus its VecNormalize (``None``: observations go in raw).

    ``frame_stack``: how many observations the model sees at once (see the module
    docstring); ``env_kwargs``: the environment keywords its observation needs."""

    def __init__(self, model, vec_normalize=None, name: str = "sb3", frame_stack: int = 1,
                 env_kwargs: dict | None = None):
        self.model, self.vec_normalize, self.name = model, vec_normalize, name
        n = int(model.observation_space.shape[0])
        if isinstance(frame_stack, bool) or not isinstance(frame_stack, (int, np.integer)) \
                or frame_stack < 1 or n % frame_stack:
            raise ValueError(f"frame_stack must be a positive divisor of the model's "
                             f"{n} observations, got {frame_stack!r}")
        self.frame_stack, self.obs_size = int(frame_stack), n // int(frame_stack)
        self.env_kwargs = dict(env_kwargs or {})
        self._stack = None

    def reset(self, n_envs: int) -> None:
        self._stack = None

    def normalize(self, obs):
        # VecNormalize's own method, so loaded policies act exactly as in training.
        return obs if self.vec_normalize is None else self.vec_normalize.normalize_obs(obs)

    def stacked(self, obs, episode_start=None):
        """``obs`` (rows x obs_size, normalised) appended to each row's history, as
        ``VecFrameStack`` does: (rows x frame_stack * obs_size)."""
        n, k = obs.shape[0], self.frame_stack
        new = self._stack is None or self._stack.shape[0] != n
        if new:
            self._stack = np.zeros((n, k * self.obs_size), np.float32)
        else:
            self._stack = np.roll(self._stack, -self.obs_size, axis=1)
            if episode_start is not None:
                self._stack[np.asarray(episode_start, bool).reshape(n)] = 0.0
        self._stack[:, -self.obs_size:] = obs
        return self._stack.copy()

    def predict(self, obs, episode_start=None):
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        if obs.ndim != 2 or obs.shape[1] != self.obs_size:
            need = "".join(f", {k}={v!r}" for k, v in self.env_kwargs.items())
            raise ValueError(f"policy {self.name!r} observes {self.obs_size} numbers a step"
                             f"{' (env keywords' + need + ')' if need else ''}; got "
                             f"observations of shape {obs.shape}")
        x = self.normalize(obs)
        if self.frame_stack > 1:
            x = self.stacked(x, episode_start)
        act, _ = self.model.predict(x, deterministic=True)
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
    k, n_obs, env_kwargs = _observation_of(model, model_path, meta)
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
    return SB3Policy(model, vn, name=meta.get("name", algo), frame_stack=k,
                     env_kwargs=env_kwargs)


def _observation_of(model, model_path, meta) -> tuple[int, int, dict]:
    """(frame_stack, observations per frame, env keywords) of a loaded model: the frame
    stack from the run's meta.json (1 without one), the rest from the model's shape."""
    from cpa_gym.envs.task import OBS_NAMES, PARAM_OBS_NAMES

    hp = meta.get("hyperparams") or {}
    k = hp.get("frame_stack") or 1
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"meta.json of {model_path}: frame_stack must be a positive int, "
                         f"got {k!r}")
    shape = model.observation_space.shape
    sizes = {len(OBS_NAMES): False, len(OBS_NAMES) + len(PARAM_OBS_NAMES): True}
    per = shape[0] // k if len(shape) == 1 and shape[0] % k == 0 else None
    if per not in sizes or model.action_space.shape != (2,):
        per_frame = " or ".join(map(str, sizes))
        where = "from its meta.json" if meta else "no meta.json beside it, so 1"
        raise ValueError(
            f"{model_path} was trained on observations {model.observation_space} and actions "
            f"{model.action_space}, not the CPA bicycle tasks' ({k} x {per_frame},) and (2,) "
            f"(frame_stack {k}: {where})")
    observe = sizes[per]
    said = (meta.get("env_kwargs") or {}).get("observe_params", False)
    if meta and bool(said) != observe:   # without a meta.json the shape alone decides
        raise ValueError(f"{model_path} observes {per} numbers a step, but its meta.json says "
                         f"observe_params={said!r}")
    return k, per, ({"observe_params": True} if observe else {})
