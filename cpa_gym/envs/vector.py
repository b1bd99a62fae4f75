"""Native vectorisation of ``CPABicycle-v0``: ``CPABicycleVectorEnv``, a Gymnasium
``VectorEnv`` (next-step autoreset) over a ``BatchCore`` of N rows, one compiled call per
step. Sub-environment i seeded with s + i reproduces, bitwise, the single
``CPABicycleEnv`` seeded with s + i.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike

from ..checks import is_integer
from .bicycle import CPABicycleEnv
from .core import BatchCore
from .task import TaskConfig

__all__ = ["CPABicycleVectorEnv"]


class CPABicycleVectorEnv(VectorEnv):
    """``CPABicycle-v0`` for N sub-environments in one process and one compiled call per step.

    Accepts every keyword of ``CPABicycleEnv`` (except ``render_mode``: only ``None``) plus
    ``num_envs``, ``max_episode_steps`` (an optional step cap; the episode is truncated at
    ``min(time_limit / dt, max_episode_steps)``) and ``num_threads`` (threads of the compiled
    step; None: ``cpa_gym.threads.default_threads``, all cores with numba's tbb layer from
    64 environments per thread; any count gives the same bits).

    Autoreset is ``NEXT_STEP``: after a sub-environment terminates or truncates, the next
    ``step`` ignores its action, resets it and returns the first observation of the new
    episode with reward 0 and both flags False. ``reset(seed=s)`` seeds sub-environment i
    with ``s + i`` (or pass a list of seeds); options are as for the single env, with
    scalars applying to all sub-environments and length-N arrays one per sub-environment.

    ``infos`` holds the single environment's keys (``cpa_gym.envs.INFO_KEYS``) as arrays
    over sub-environments with Gymnasium's ``_key`` masks (``state`` (N, 10), ``position``
    (N, 2), ``params`` a dict of read-only (N,) arrays ((N, k) for the tensors), the others
    (N,)), and ``reason`` ("capsize", "singular", "time_limit"; masked by
    ``_reason``) for sub-environments whose episode ended on this step.
    """

    metadata = {
        "render_modes": [],
        "render_fps": CPABicycleEnv.metadata["render_fps"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        num_threads: int | None = None,
        **task_kwargs,
    ):
        if render_mode is not None:
            raise ValueError(
                f"render_mode: CPABicycleVectorEnv does not render, got "
                f"{render_mode!r}; render a single CPABicycleEnv instead"
            )
        cfg = self._configure(task_kwargs)
        self._core = self._make_core(cfg, num_envs, max_episode_steps, num_threads)
        self.num_envs = self._core.n
        self.render_mode = None
        self.dt = cfg.dt
        self.weave_speed = cfg.weave_speed
        self.metadata = dict(self.metadata, render_fps=1.0 / cfg.dt)
        self.single_observation_space = cfg.observation_space()
        self.single_action_space = cfg.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._true = np.ones(self.num_envs, dtype=bool)

    def _configure(self, task_kwargs):
        """The task's configuration from the keywords (a subclass's task overrides it)."""
        return TaskConfig(**task_kwargs)

    def _make_core(self, cfg, num_envs, max_episode_steps, num_threads):
        return BatchCore(num_envs, cfg, max_episode_steps, num_threads)

    @property
    def cfg(self) -> TaskConfig:
        """The task configuration shared by the sub-environments."""
        return self._core.cfg

    def reset(
        self, *, seed: int | list | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-environment (Gymnasium's ``VectorEnv.reset``)."""
        if is_integer(seed):  # an int or a numpy integer; a list seeds row by row
            super().reset(seed=int(cast(int, seed)))
        self._core.reset_all(seed, options)
        self._prev_done[:] = False
        return self._core.obs.copy(), self._infos(None, None)

    def step(
        self, actions: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every sub-environment one control period (next-step autoreset)."""
        core = self._core
        reward, terminated, truncated = core.step(actions)
        reasons = (
            core.reasons(terminated, truncated) if (terminated.any() or truncated.any()) else None
        )
        done_before = np.flatnonzero(self._prev_done)
        for i in done_before:  # rare: next-step autoreset
            core.reset_env(int(i))
        if done_before.size:
            reward[done_before] = 0.0
            terminated[done_before] = False
            truncated[done_before] = False
            if reasons is not None:
                reasons[done_before] = ""
        self._prev_done = terminated | truncated
        return (
            core.obs.copy(),
            reward,
            terminated,
            truncated,
            self._infos(reasons, self._prev_done),
        )

    def _infos(self, reasons, ended) -> dict:
        info = self._core.info()
        for k in list(info):
            info["_" + k] = self._true.copy()
        if reasons is not None and ended.any():
            info["reason"] = reasons
            info["_reason"] = ended.copy()
        return info

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to close: no rendering, no subprocesses."""

    def __repr__(self):
        """The class and the number of sub-environments."""
        return f"CPABicycleVectorEnv(num_envs={self.num_envs})"
