"""Stable-Baselines3 ``VecEnv`` of the CPA bicycle tasks on the batched compiled step.

The only module of ``cpa_gym`` that imports stable-baselines3 (and so torch); import it
explicitly: ``from cpa_gym.envs.sb3 import make_sb3_vec_env``.

SB3 semantics: a sub-environment that terminates or truncates is reset in the same step;
its last observation is in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` says whether the end was the time limit. ``seed(s)``
(applied at the next ``reset``) seeds sub-environment i with ``s + i``, exactly as
``CPABicycleEnv`` seeded with ``s + i``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from .core import BatchCore
from .task import TaskConfig

__all__ = ["CPABicycleSB3VecEnv", "CPABicyclePathSB3VecEnv", "make_sb3_vec_env"]


class CPABicycleSB3VecEnv(VecEnv):
    """N sub-environments of ``CPABicycle-v0`` advanced by one compiled call per step.

    Takes ``num_envs``, ``num_threads`` (as ``CPABicycleVectorEnv``) and the keywords of
    ``CPABicycleEnv`` (no rendering).
    ``reset_infos[i]`` holds the single environment's reset ``info``. ``infos[i]`` of a step
    is empty except on the step an episode ends (building N dicts every step would cost more
    than the physics), where it holds the single environment's keys
    (``cpa_gym.envs.INFO_KEYS``) for the episode that ended, plus ``terminal_observation``,
    ``TimeLimit.truncated`` and ``reason``.
    """

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        num_threads: int | None = None,
        **task_kwargs,
    ):
        if render_mode is not None:
            raise ValueError(
                f"render_mode: CPABicycleSB3VecEnv does not render, got {render_mode!r}"
            )
        cfg = self._configure(task_kwargs)
        self._core = self._make_core(cfg, num_envs, num_threads)
        self.render_mode = None
        self.dt = cfg.dt
        self.weave_speed = cfg.weave_speed
        self._actions: np.ndarray | None = None
        super().__init__(self._core.n, cfg.observation_space(), cfg.action_space())

    def _configure(self, task_kwargs):
        return TaskConfig(**task_kwargs)

    def _make_core(self, cfg, num_envs, num_threads):
        return BatchCore(num_envs, cfg, num_threads=num_threads)

    @property
    def cfg(self) -> TaskConfig:
        """The task configuration shared by the sub-environments."""
        return self._core.cfg

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """Reset every sub-environment (SB3's ``VecEnv.reset``)."""
        core = self._core
        opts = [core.cfg.check_options(self._options[i] or None) for i in range(self.num_envs)]
        for i in range(self.num_envs):
            core.reset_env(i, self._seeds[i], opts[i])
        self.reset_infos = [core.info(i) for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return core.obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions of the next ``step_wait``."""
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Advance every sub-environment one control period, resetting the ones that end."""
        core = self._core
        reward, terminated, truncated = core.step(self._actions)
        dones = terminated | truncated
        obs = core.obs.copy()
        # Every step's info holds the contact keys, the torques and the push (views of one
        # copy: cheap); the rest of info, as SB3's own VecEnvs give it, on the step an
        # episode ends.
        forces, demand, torques = core.forces.copy(), core.demand.copy(), core.torques.copy()
        push = core.push.tolist()
        infos: list[dict[str, Any]] = [
            {
                "contact_forces": forces[i],
                "friction_demand": demand[i],
                "torques": torques[i],
                "push": push[i],
            }
            for i in range(self.num_envs)
        ]
        ended = np.flatnonzero(dones)
        if ended.size:
            reasons = core.reasons(terminated, truncated)
            for row in ended:
                i = int(row)
                infos[i] = core.info(i)  # its contact keys are the ones above
                infos[i].update(
                    {
                        "terminal_observation": obs[i].copy(),
                        "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                        "reason": reasons[i],
                    }
                )
                core.reset_env(i)
                obs[i] = core.obs[i]
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        """Nothing to close: no rendering, no subprocesses."""

    def get_images(self) -> Sequence[np.ndarray | None]:
        """No images: the SB3 env does not render."""
        return [None] * self.num_envs

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute ``attr_name`` once per selected sub-environment (they share one)."""
        value = getattr(self, attr_name)  # AttributeError if absent, as SB3 expects
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on the env (all sub-environments share one configuration)."""
        if indices is not None and len(self._indices(indices)) != self.num_envs:
            raise ValueError(
                "set_attr: the sub-environments share one configuration; "
                "set attributes on all of them (indices=None)"
            )
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        """Call ``method_name`` once per selected sub-environment."""
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """False per sub-environment: none is wrapped."""
        return [False for _ in self._indices(indices)]

    def __repr__(self):
        """The class and the number of sub-environments."""
        return f"CPABicycleSB3VecEnv(num_envs={self.num_envs})"


class CPABicyclePathSB3VecEnv(CPABicycleSB3VecEnv):
    """``CPABicyclePath-v0`` as a Stable-Baselines3 ``VecEnv`` (as ``CPABicycleSB3VecEnv``)."""

    def _configure(self, task_kwargs):
        from .path_config import PathConfig

        return PathConfig.from_kwargs(**task_kwargs)

    def _make_core(self, cfg, num_envs, num_threads):
        from .path import PathCore

        return PathCore(num_envs, cfg, num_threads=num_threads)

    def __repr__(self):
        """Name and size."""
        return f"CPABicyclePathSB3VecEnv(num_envs={self.num_envs})"


#: The SB3 VecEnv of each native vector env (a registration's ``vector_entry_point``).
_SB3_CLASSES = {
    "cpa_gym.envs.vector:CPABicycleVectorEnv": CPABicycleSB3VecEnv,
    "cpa_gym.envs.path:CPABicyclePathVectorEnv": CPABicyclePathSB3VecEnv,
}


def make_sb3_vec_env(
    num_envs: int, seed: int | None = None, env_id: str | None = None, **env_kwargs
) -> CPABicycleSB3VecEnv:
    """An SB3 VecEnv with ``num_envs`` sub-environments: of the registered task ``env_id``
    (its registered keywords, then ``env_kwargs``), or without ``env_id`` of
    ``CPABicycleEnv(**env_kwargs)``; with ``seed``, sub-environment i is seeded with
    ``seed + i`` at the first reset. Wrap it in ``VecMonitor`` for episode statistics (and
    ``VecNormalize`` as usual)."""
    cls = CPABicycleSB3VecEnv
    if env_id is not None:
        spec = gym.spec(env_id)
        found = _SB3_CLASSES.get(str(spec.vector_entry_point))
        if found is None:
            raise ValueError(f"env_id {env_id!r} is not a cpa_gym task")
        cls = found
        env_kwargs = {**spec.kwargs, **env_kwargs}
    venv = cls(num_envs, **env_kwargs)
    if seed is not None:
        venv.seed(int(seed))
    return venv
