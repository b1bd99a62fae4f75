"""The learning algorithms train.py and ``load_policy`` know, and their hyperparameters.

``agents/configs/<algo>.yaml`` uses the rl-baselines3-zoo layout: one block per environment
id, holding the algorithm's keywords plus the zoo's own keys (``n_envs``, ``n_timesteps``,
``policy``, ``normalize``, ``noise_type``, ``noise_std``, ``frame_stack``).
"""

from __future__ import annotations

import inspect
import json
import zipfile
from pathlib import Path

import yaml

__all__ = [
    "ALGOS",
    "CONFIG_DIR",
    "ZOO_KEYS",
    "MIRROR_POLICY",
    "MIRROR_POLICY_PATH",
    "MIRROR_CALLBACK_PATH",
    "check_algo",
    "algo_class",
    "algo_of_model",
    "hyperparams",
    "config_env_ids",
    "learning_starts",
]

#: Lower-case name -> the stable-baselines3 class name.
ALGOS = {"ppo": "PPO", "sac": "SAC", "td3": "TD3"}
# : The ``policy`` hyperparameter of a left-right symmetric PPO policy
# (``cpa_gym_agents.policies.mirror``).
MIRROR_POLICY = "MirrorMlpPolicy"
#: The same policy by the class path rl-baselines3-zoo imports (``policy:`` in a config
#: block), and the callback that gives it the task's mirror on the zoo's side; train.py reads
#: both as ``MIRROR_POLICY`` (it sets the mirror up itself).
MIRROR_POLICY_PATH = "cpa_gym_agents.policies.mirror.MirrorMlpPolicy"
MIRROR_CALLBACK_PATH = "cpa_gym_agents.policies.mirror.MirrorCallback"

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"

#: Keys of a config block that are the zoo's, not the algorithm's keywords.
ZOO_KEYS = (
    "n_envs",
    "n_timesteps",
    "policy",
    "normalize",
    "noise_type",
    "noise_std",
    "frame_stack",
    "callback",
)


def check_algo(name) -> str:
    """The lower-case algorithm name of ``name`` (``ALGOS``), else TypeError / ValueError."""
    if not isinstance(name, str):
        raise TypeError(f"algo must be a string, got {type(name).__name__}")
    algo = name.lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(ALGOS)}")
    return algo


def algo_class(name: str):
    """The Stable-Baselines3 class of algorithm ``name``."""
    import stable_baselines3 as sb3

    return getattr(sb3, ALGOS[check_algo(name)])


def algo_of_model(path) -> str | None:
    """The algorithm that saved the SB3 model file ``path``, read from the module of its
    policy class (no unpickling), or None if the file does not say."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        module = data["policy_class"]["__module__"]
    except (OSError, KeyError, TypeError, ValueError, zipfile.BadZipFile):
        return None
    # Each algorithm's policies live in their own module (PPO's are the generic actor-critic
    # ones), so the modules of its policy aliases identify it.
    for algo in ALGOS:
        if any(c.__module__ == module for c in algo_class(algo).policy_aliases.values()):
            return algo
    return None


def _config_file(algo: str) -> Path:
    return CONFIG_DIR / f"{check_algo(algo)}.yaml"


def config_env_ids(algo: str) -> list[str]:
    """The task ids that ``algo``'s config file has a block for."""
    with open(_config_file(algo)) as f:
        return list(yaml.safe_load(f) or {})


def hyperparams(algo: str, env_id: str) -> dict:
    """A copy of the ``env_id`` block of ``configs/<algo>.yaml``; ValueError if it has none."""
    path = _config_file(algo)
    with open(path) as f:
        blocks = yaml.safe_load(f) or {}
    if env_id not in blocks:
        raise ValueError(
            f"{path.name} has no hyperparameters for {env_id!r} (blocks: "
            f"{', '.join(blocks)}); add an {env_id}: block"
        )
    return dict(blocks[env_id])


def learning_starts(algo: str, hp: dict) -> int:
    """Environment steps before the first gradient update: off-policy algorithms wait
    ``learning_starts`` (the config's, else SB3's default); PPO updates after its first
    rollout, which ``learn`` always completes, so 0."""
    cls = algo_class(algo)
    params = inspect.signature(cls.__init__).parameters
    if "learning_starts" not in params:
        return 0
    return int(hp.get("learning_starts", params["learning_starts"].default))
