"""The tasks (registered environment ids) the agents train and are evaluated on, and the one
place where agents/ reads an environment's configuration.

Every environment agents/ builds comes from here: single envs (``make_env``), the native
batched Gymnasium vector env (``make_vec_env``, used by evaluation) and the Stable-Baselines3
VecEnv (``make_sb3_env``, used by training), all from the same id and keywords.
"""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym

from cpa_gym import CPABicycle  # importing cpa_gym registers the tasks

from .cli import one_line
from .task_ids import EVALUATE_ENV_ID

__all__ = [
    "env_ids",
    "obs_names_of",
    "check_task",
    "check_env_id",
    "make_env",
    "make_vec_env",
    "make_sb3_env",
    "TaskInfo",
    "task_info",
    "steer_only_limit",
]


def env_ids() -> list[str]:
    """The registered ids of cpa_gym's tasks (those with cpa_gym's native vector env)."""
    return sorted(
        k for k, s in gym.registry.items() if str(s.vector_entry_point or "").startswith("cpa_gym.")
    )


def check_env_id(env_id) -> str:
    """``env_id`` if it names a registered CPA bicycle task, else TypeError / ValueError listing
    them."""
    if not isinstance(env_id, str):
        raise TypeError(f"env_id must be a string, got {type(env_id).__name__}")
    known = env_ids()
    if env_id not in known:
        raise ValueError(f"unknown task {env_id!r}; known: {', '.join(known)}")
    return env_id


def _kwargs(env_kwargs) -> dict:
    if env_kwargs is None:
        return {}
    if not isinstance(env_kwargs, dict):
        raise TypeError(f"env_kwargs must be a dict, got {type(env_kwargs).__name__}")
    return dict(env_kwargs)


def make_env(
    env_id: str = EVALUATE_ENV_ID, env_kwargs: dict | None = None, render_mode: str | None = None
) -> gym.Env:
    """``gymnasium.make(env_id, **env_kwargs)``; raises the env's TypeError / ValueError for
    bad keywords, so building one is also how the keywords are validated."""
    return gym.make(check_env_id(env_id), render_mode=render_mode, **_kwargs(env_kwargs))


def make_vec_env(env_id: str, num_envs: int, env_kwargs: dict | None = None):
    """The native vector env: one compiled call steps every sub-environment. NEXT_STEP
    autoreset; sub-environment i reproduces the single env seeded with seed + i bitwise."""
    return gym.make_vec(
        check_env_id(env_id),
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        **_kwargs(env_kwargs),
    )


def make_sb3_env(env_id: str, num_envs: int, seed: int | None, env_kwargs: dict | None = None):
    """The SB3 VecEnv of the task: the registration's keywords, then ``env_kwargs``."""
    from cpa_gym.envs.sb3 import make_sb3_vec_env

    return make_sb3_vec_env(num_envs, seed=seed, env_id=check_env_id(env_id), **_kwargs(env_kwargs))


@dataclasses.dataclass(frozen=True)
class TaskInfo:
    """What the baselines and the evaluation need to know about a task."""

    bike: CPABicycle
    dt: float  # control period, s
    max_steps: int  # steps of a full-length episode
    max_steer_torque: float  # N m at action +1
    max_wheel_torque: float  # N m at action +1
    weave_speed: float  # m/s (inf if never self-stable)
    rim: float  # upright rolling radius R + r, m (speed = rim * chi_dot)
    steer_limit: float  # steer-only balancing limit, m/s (inf if none)
    target_speeds: tuple  # the task's target-speed range (low, high), m/s
    heading_task: bool = False  # the task commands a heading (observation heading_error)


def task_info(env) -> TaskInfo:
    """The configuration of a single or vector env of cpa_gym (wrapped or not)."""
    u = getattr(env, "unwrapped", env)
    cfg = getattr(u, "cfg", None)
    if cfg is None:
        raise TypeError(f"{type(u).__name__} is not a cpa_gym environment (no configuration)")
    return TaskInfo(
        bike=cfg.bike,
        dt=float(cfg.dt),
        max_steps=int(cfg.max_steps),
        max_steer_torque=float(cfg.max_steer_torque),
        max_wheel_torque=float(cfg.max_wheel_torque),
        weave_speed=float(cfg.weave_speed),
        rim=float(cfg.rim),
        steer_limit=float(cfg.speeds.steer_limit),
        target_speeds=tuple(cfg.target_speeds),
        heading_task=bool(cfg.heading_task),
    )


def steer_only_limit(info: TaskInfo) -> float:
    """The steer-only balancing limit (m/s) of the task's bicycle: below it no steer torque
    within 1 N m recovers a 5 degree lean (``cpa_gym.model.linear``; nan if none exists)."""
    v = float(info.steer_limit)
    return v if math.isfinite(v) else math.nan


def obs_names_of(cfg) -> tuple[str, ...]:
    """The observation names of a task configuration (``TaskConfig`` or ``PathConfig``)."""
    return tuple(cfg.obs_names)


def check_task(ap, env_id, env_kwargs, flag="--env-kwargs"):
    """Build the task once, turning a bad id or keyword into an argparse error."""
    try:
        check_env_id(env_id)
    except (TypeError, ValueError) as e:
        ap.error(f"--env: {one_line(e)}")
    try:
        return make_env(env_id, env_kwargs)
    except (TypeError, ValueError, gym.error.Error) as e:
        ap.error(f"{flag}: {one_line(e)}")
