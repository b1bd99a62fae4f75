"""Gymnasium environments of cpa-gym; importing this module registers ``CPABicycle-v0``,
``CPABicycleFullRange-v0`` and their versions with a commanded heading, ``CPABicycle-v1`` and
``CPABicycleFullRange-v1``, and the path-following task ``CPABicyclePath-v0``.

``cpa_gym.envs.sb3`` (the Stable-Baselines3 VecEnv) is not imported here, so ``import cpa_gym``
never imports torch or stable-baselines3.
"""

import math

from gymnasium.envs.registration import register, registry

from .bicycle import CPABicycleEnv
from .bicycles import weave_speed
from .core import BatchCore
from .path import CPABicyclePathEnv, CPABicyclePathVectorEnv
from .path_config import PathConfig
from .realistic import REALISTIC
from .spec import FEATURE_NAMES, INFO_KEYS, N_OBS, OBS_NAMES, RESET_OPTION_KEYS, episode_steps
from .task import TaskConfig
from .vector import CPABicycleVectorEnv

__all__ = [
    "CPABicycleEnv",
    "CPABicycleVectorEnv",
    "TaskConfig",
    "BatchCore",
    "OBS_NAMES",
    "N_OBS",
    "RESET_OPTION_KEYS",
    "INFO_KEYS",
    "FEATURE_NAMES",
    "weave_speed",
    "ENV_ID",
    "FULL_RANGE_ENV_ID",
    "HEADING_ENV_ID",
    "FULL_RANGE_HEADING_ENV_ID",
    "REALISTIC_ENV_ID",
    "ENV_IDS",
    "TASKS",
    "PATH_ENV_ID",
    "CPABicyclePathEnv",
    "CPABicyclePathVectorEnv",
    "PathConfig",
]

ENV_ID = "CPABicycle-v0"
FULL_RANGE_ENV_ID = "CPABicycleFullRange-v0"
HEADING_ENV_ID = "CPABicycle-v1"
FULL_RANGE_HEADING_ENV_ID = "CPABicycleFullRange-v1"
PATH_ENV_ID = "CPABicyclePath-v0"
REALISTIC_ENV_ID = "CPABicycleRealistic-v1"

_FULL_RANGE = {
    "speed_range": "full",
    "init_roll": math.radians(20.0),
    "target_distribution": "log-uniform",
    "upright_cost_weight": 0.3,
}
#: v1: every episode has a commanded heading (the heading at reset unless a reset option or
#: heading_command="random" says otherwise), observed as heading_error and rewarded.
_HEADING = {"heading_command": "hold", "heading_cost_weight": 0.5}

#: Each registered task: its keywords on top of ``TaskConfig``'s defaults.
TASKS = {
    ENV_ID: {},
    FULL_RANGE_ENV_ID: dict(_FULL_RANGE),
    HEADING_ENV_ID: dict(_HEADING),
    FULL_RANGE_HEADING_ENV_ID: {**_FULL_RANGE, **_HEADING},
    # the full range with a real bicycle's actuators, sensors and pushes (envs.realistic)
    REALISTIC_ENV_ID: {**_FULL_RANGE, **_HEADING, **REALISTIC},
}
ENV_IDS = tuple(TASKS) + (PATH_ENV_ID,)

for _id, _kwargs in TASKS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point="cpa_gym.envs.bicycle:CPABicycleEnv",
            vector_entry_point="cpa_gym.envs.vector:CPABicycleVectorEnv",
            kwargs=dict(_kwargs),
            # No max_episode_steps: the environment truncates itself at time_limit, the one
            # home of the episode length. 95 % of the maximum return of one episode:
            # (TaskConfig.max_return without building one: that would analyse the bicycle.)
            reward_threshold=0.95
            * episode_steps(TaskConfig.default("time_limit"), TaskConfig.default("dt")),
        )

if PATH_ENV_ID not in registry:
    # Its defaults live in PathConfig (full-range targets, course "random"); no reward
    # threshold, as the episode length follows the target speed.
    register(
        id=PATH_ENV_ID,
        entry_point="cpa_gym.envs.path:CPABicyclePathEnv",
        vector_entry_point="cpa_gym.envs.path:CPABicyclePathVectorEnv",
        kwargs={},
    )
