"""Native vectorisation of ``CPABicycle-v0`` on the batched compiled RK4.

``_BatchCore`` holds N episodes as (N, ...) arrays and advances them all with one compiled
call (``_step_batch``, which wraps ``rk4_step_batch``); ``CPABicycleVectorEnv`` (Gymnasium,
next-step autoreset) and ``cpa_gym.envs.sb3.CPABicycleSB3VecEnv`` (SB3, same-step autoreset)
are thin front ends over it. Sub-environment i seeded with s + i reproduces, bitwise, the
single ``CPABicycleEnv`` seeded with s + i.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .bicycle import (N_OBS, REASONS, CPABicycleEnv, _as_action, _EnvConfig, _features,
                      _step_batch)

__all__ = ["CPABicycleVectorEnv"]


def _num_envs(num_envs) -> int:
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    return int(num_envs)


class _BatchCore:
    """N independent episodes of the CPA bicycle task, advanced together."""

    def __init__(self, num_envs: int, cfg: _EnvConfig, max_episode_steps: int | None = None):
        self.n = n = _num_envs(num_envs)
        self.cfg = cfg
        self.max_steps = cfg.max_steps
        if max_episode_steps is not None:
            if isinstance(max_episode_steps, bool) or not isinstance(
                    max_episode_steps, (int, np.integer)) or max_episode_steps < 1:
                raise ValueError(f"max_episode_steps must be a positive integer or None, "
                                 f"got {max_episode_steps!r}")
            self.max_steps = min(self.max_steps, int(max_episode_steps))
        self.states = np.zeros((n, 10))
        self.next = np.zeros((n, 10))
        self.status = np.zeros(n, dtype=np.int64)
        self.obs = np.zeros((n, N_OBS), dtype=np.float32)
        self.feat = np.zeros((n, 4))
        self.targets = np.ones(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.P = np.ascontiguousarray(np.tile(cfg.p, (n, 1)))
        self.Ts = np.zeros(n)
        self.Tr = np.zeros(n)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.seeds: list[int | None] = [None] * n
        self._rows = np.arange(n)
        self._zero_noise = np.zeros((n, N_OBS))
        self.noise = np.zeros((n, cfg.max_steps + 1, N_OBS)) if cfg.has_noise else None

    # ------------------------------------------------------------------ episodes
    def reset_env(self, i: int, seed: int | None = None, opts: dict | None = None):
        """Start a new episode in row i (a new generator from ``seed`` if given)."""
        if seed is not None or self.rngs[i] is None:
            self.rngs[i], self.seeds[i] = seeding.np_random(seed)
        state, target, noise = self.cfg.draw_episode(self.rngs[i], opts or {})
        self.states[i] = state
        self.targets[i] = target
        self.steps[i] = 0
        if noise is not None:
            self.noise[i] = noise
        nz = self._zero_noise[i] if noise is None else self.noise[i, 0]
        cfg = self.cfg
        _features(self.states[i], self.P[i], target, cfg.max_roll, cfg.obs_low64,
                  cfg.obs_high64, nz, self.obs[i], self.feat[i])

    def reset_all(self, seed=None, options=None):
        n = self.n
        if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [None if seed is None else int(seed) + i for i in range(n)]
        else:
            try:
                seeds = list(seed)
            except TypeError:
                raise ValueError(f"seed must be an int, None or a sequence of {n} ints/None, "
                                 f"got {type(seed).__name__}") from None
            if len(seeds) != n:
                raise ValueError(f"seed must be an int, None or a sequence of {n} ints/None, "
                                 f"got length {len(seeds)}")
        per_env = self.split_options(options)
        for i in range(n):
            self.reset_env(i, seeds[i], per_env[i])

    def split_options(self, options) -> list[dict]:
        """Options for every row: scalar values apply to all, (N,) arrays one per row."""
        if options is None:
            return [{}] * self.n
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        out = [dict() for _ in range(self.n)]
        for k, v in options.items():
            try:
                arr = np.asarray(v) if not isinstance(v, (int, float)) else None
            except (TypeError, ValueError):
                raise ValueError(f"options[{k!r}] must be a scalar or a sequence of {self.n} "
                                 f"numbers, got {v!r}") from None
            if arr is not None and arr.ndim == 1:
                if arr.shape[0] != self.n:
                    raise ValueError(f"options[{k!r}] must be a scalar or have length "
                                     f"{self.n}, got shape {arr.shape}")
                for i in range(self.n):
                    out[i][k] = arr[i].item()
            else:
                for i in range(self.n):
                    out[i][k] = v
        return [self.cfg.check_options(o) for o in out]

    # ------------------------------------------------------------------ dynamics
    def step(self, actions):
        """Advance every row; returns (reward, terminated, truncated) as fresh arrays and
        leaves the observations in ``self.obs`` (status in ``self.status``)."""
        a = _as_action(actions, (self.n, 2))
        cfg = self.cfg
        if self.noise is None:
            noise = self._zero_noise
        else:
            noise = self.noise[self._rows, np.minimum(self.steps + 1, cfg.max_steps)]
        k = _step_batch(self.states, a, self.P, cfg.max_steer_torque, cfg.max_wheel_torque,
                        cfg.dt, cfg.substeps, cfg.max_roll, cfg.min_margin, self.targets,
                        cfg.obs_low64, cfg.obs_high64, noise, self.next, self.status, self.obs,
                        self.feat, self.Ts, self.Tr)
        if k >= 0:
            raise ValueError(f"actions must be finite, got {a[k]} for sub-environment {k}")
        self.states, self.next = self.next, self.states
        self.steps += 1
        terminated = self.status != 0
        truncated = ~terminated & (self.steps >= self.max_steps)
        return self.feat[:, 3].copy(), terminated, truncated

    def reasons(self, terminated, truncated) -> np.ndarray:
        r = np.full(self.n, "", dtype=object)
        for i in np.flatnonzero(terminated):
            r[i] = REASONS.get(int(self.status[i]), "singular")
        r[truncated] = "time_limit"
        return r

    def info_arrays(self) -> dict[str, np.ndarray]:
        s = self.states
        return {"state": s.copy(), "energy": self.feat[:, 0].copy(),
                "position": s[:, :2].copy(), "heading": s[:, 2].copy(),
                "speed": self.feat[:, 1].copy(), "target_speed": self.targets.copy(),
                "weave_speed": (None if self.cfg.weave_speed_info is None
                                else np.full(self.n, self.cfg.weave_speed)),
                "time": self.steps * self.cfg.dt}


class CPABicycleVectorEnv(VectorEnv):
    """``CPABicycle-v0`` for N sub-environments in one process and one compiled call per step.

    Accepts every keyword of ``CPABicycleEnv`` (except ``render_mode``: only ``None``) plus
    ``num_envs`` and ``max_episode_steps`` (the step cap ``gymnasium.make_vec`` passes from the
    registration; the episode is truncated at ``min(time_limit / dt, max_episode_steps)``).

    Autoreset is ``NEXT_STEP``: after a sub-environment terminates or truncates, the next
    ``step`` ignores its action, resets it and returns the first observation of the new
    episode with reward 0 and both flags False. ``reset(seed=s)`` seeds sub-environment i
    with ``s + i`` (or pass a list of seeds); options are as for the single env, with
    scalars applying to all sub-environments and length-N arrays one per sub-environment.

    ``infos`` holds arrays over sub-environments with Gymnasium's ``_key`` masks: ``state``
    (N, 10), ``energy``, ``position`` (N, 2), ``heading``, ``speed``, ``target_speed``,
    ``weave_speed``, ``time``, and ``reason`` ("capsize", "singular", "time_limit"; masked
    by ``_reason``) for sub-environments whose episode ended on this step.
    """

    metadata = {"render_modes": [], "render_fps": CPABicycleEnv.metadata["render_fps"],
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 render_mode: str | None = None, **env_kwargs):
        if render_mode is not None:
            raise ValueError(f"render_mode: CPABicycleVectorEnv does not render, got "
                             f"{render_mode!r}; render a single CPABicycleEnv instead")
        cfg = _EnvConfig(**env_kwargs)
        self._core = _BatchCore(num_envs, cfg, max_episode_steps)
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

    @property
    def cfg(self) -> _EnvConfig:
        return self._core.cfg

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        self._core.reset_all(seed, options)
        self._prev_done[:] = False
        return self._core.obs.copy(), self._infos(None, None)

    def step(self, actions):
        core = self._core
        reward, terminated, truncated = core.step(actions)
        reasons = core.reasons(terminated, truncated) if (terminated.any() or
                                                          truncated.any()) else None
        done_before = np.flatnonzero(self._prev_done)
        for i in done_before:           # rare: next-step autoreset
            core.reset_env(int(i))
        if done_before.size:
            reward[done_before] = 0.0
            terminated[done_before] = False
            truncated[done_before] = False
            if reasons is not None:
                reasons[done_before] = ""
        self._prev_done = terminated | truncated
        return (core.obs.copy(), reward, terminated, truncated,
                self._infos(reasons, self._prev_done))

    def _infos(self, reasons, ended) -> dict:
        info = self._core.info_arrays()
        for k in list(info):
            info["_" + k] = self._true.copy()
        if reasons is not None and ended.any():
            info["reason"] = reasons
            info["_reason"] = ended.copy()
        return info

    def close_extras(self, **kwargs):
        pass

    def __repr__(self):
        return f"CPABicycleVectorEnv(num_envs={self.num_envs})"
