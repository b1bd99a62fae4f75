"""Trained SB3 policies behind the same ``predict`` interface as the baselines.

A saved run is a directory (or a path prefix) holding ``model.zip`` (the SB3 model) and
``vecnormalize.pkl`` (the observation-normalisation statistics it was trained with). Load it
with::

    from agents import load_policy
    policy = load_policy("agents/pretrained/ppo")      # then policy.predict(obs) -> actions

Security: SB3 model files and VecNormalize statistics are pickles. Loading one can run
arbitrary code: only load files from a source you trust.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["SB3Policy", "load_policy", "ALGOS"]

ALGOS = ("ppo", "sac", "td3")


def _algo_class(name: str):
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[name]


def _resolve(path) -> tuple[Path, Path | None, dict]:
    p = Path(path)
    if p.is_dir():
        model, stats, meta = p / "model.zip", p / "vecnormalize.pkl", p / "meta.json"
    else:
        model = p if p.suffix == ".zip" else p.with_suffix(".zip")
        stats = model.with_name(model.stem + "_vecnormalize.pkl")
        if not stats.exists():
            stats = model.parent / "vecnormalize.pkl"
        meta = model.parent / "meta.json"
    if not model.exists():
        raise FileNotFoundError(f"no SB3 model at {model}")
    info = json.loads(meta.read_text()) if meta.exists() else {}
    return model, (stats if stats.exists() else None), info


class SB3Policy:
    """An SB3 model plus its VecNormalize observation statistics."""

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8,
                 name: str = "sb3"):
        self.model, self.obs_rms, self.clip_obs, self.epsilon = model, obs_rms, clip_obs, epsilon
        self.name = name

    def reset(self, n_envs: int) -> None:
        pass

    def normalize(self, obs):
        if self.obs_rms is None:
            return obs
        return np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                       -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, obs, episode_start=None):
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        act, _ = self.model.predict(self.normalize(obs), deterministic=True)
        return np.clip(np.asarray(act, dtype=np.float32).reshape(obs.shape[0], -1), -1, 1)


def load_policy(path, algo: str | None = None, device: str = "cpu") -> SB3Policy:
    """Load a trained policy (see module docstring). Raises ``ValueError`` with the reason
    when the files are corrupt or do not fit CPABicycle-v0."""
    model_path, stats_path, meta = _resolve(path)
    algo = (algo or meta.get("algo") or "ppo").lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; known: {ALGOS}")
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"{model_path} is not an SB3 model file (not a zip archive)")
    try:
        model = _algo_class(algo).load(model_path, device=device)
    except Exception as e:  # SB3 raises many types for a damaged archive
        raise ValueError(f"could not load {algo.upper()} model from {model_path}: {e}") from e
    from cpa_gym.envs.bicycle import N_OBS

    if model.observation_space.shape != (N_OBS,) or model.action_space.shape != (2,):
        raise ValueError(f"{model_path} was trained on observations {model.observation_space}"
                         f" and actions {model.action_space}, not CPABicycle-v0's "
                         f"({N_OBS},) and (2,)")
    obs_rms, clip = None, 10.0
    if stats_path is not None:
        try:
            with open(stats_path, "rb") as f:
                vn = pickle.load(f)
        except Exception as e:
            raise ValueError(f"could not read VecNormalize statistics {stats_path}: {e}") from e
        obs_rms = getattr(vn, "obs_rms", None)
        clip = getattr(vn, "clip_obs", 10.0)
        if obs_rms is None or np.shape(obs_rms.mean) != (N_OBS,):
            raise ValueError(f"{stats_path} does not hold observation statistics for "
                             f"{N_OBS} observations")
    return SB3Policy(model, obs_rms, clip, name=meta.get("name", algo))
