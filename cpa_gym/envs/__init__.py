"""Gymnasium environments of cpa-gym; importing this module registers ``CPABicycle-v0``.

``cpa_gym.envs.sb3`` (the Stable-Baselines3 VecEnv) is not imported here, so ``import cpa_gym``
never imports torch or stable-baselines3.
"""

from gymnasium.envs.registration import register, registry

from .bicycle import OBS_NAMES, RESET_OPTION_KEYS, CPABicycleEnv, weave_speed
from .vector import CPABicycleVectorEnv

__all__ = ["CPABicycleEnv", "CPABicycleVectorEnv", "OBS_NAMES", "RESET_OPTION_KEYS",
           "weave_speed", "ENV_ID"]

ENV_ID = "CPABicycle-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="cpa_gym.envs.bicycle:CPABicycleEnv",
        vector_entry_point="cpa_gym.envs.vector:CPABicycleVectorEnv",
        max_episode_steps=500,      # 10 s at the default control period of 0.02 s
        reward_threshold=475.0,     # 95 % of the maximum return of 500
    )
