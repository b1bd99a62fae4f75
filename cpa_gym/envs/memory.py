"""The controller's own memory in the observation (task keywords ``observe_actions`` and
``observe_integrals``): what any controller of the task already knows, appended for
policies that have no state of their own.

On a task whose torques are delayed and lagged (``action_delay``, ``actuator_tau``) the
torque acting now depends on the commands of the last few steps, which the state does not
show; on one whose sensors have offsets (``obs_bias``) a memoryless law settles where the
offsets balance its gains, off the commanded heading, and an integral of the observed error
takes them out. A controller keeps both (``cpa_gym_agents``' ``lqi`` does); a feed-forward
network cannot, unless the observation carries them:

- ``observe_actions`` k: the actions of the last k steps, newest first, as the environment
  applied them (clipped to [-1, 1]), zero before the first; names ``action_steer_1``,
  ``action_wheel_1``, ... ``action_wheel_k``;
- ``observe_integrals``: the observed speed error and (on a task with a commanded heading)
  heading error, each summed over the steps since reset and multiplied by the control
  period (m, rad s), zero at reset; names ``speed_error_integral``, ``heading_error_integral``.

Both are computed from the actions and the observations the policy received (after noise,
offsets and ``obs_delay``): they draw nothing and change nothing else, so a task with them
rides its episodes exactly as without (``tests/test_memory.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["memory_names", "memory_bounds", "ObservationMemory"]


def memory_names(actions: int, integrals: bool, heading: bool) -> tuple[str, ...]:
    """The names of the memory's entries, in the observation's order."""
    out: list[str] = []
    for j in range(1, actions + 1):
        out += [f"action_steer_{j}", f"action_wheel_{j}"]
    if integrals:
        out.append("speed_error_integral")
        if heading:
            out.append("heading_error_integral")
    return tuple(out)


def memory_bounds(
    actions: int, integrals: bool, heading: bool, speed_bound: float, span: float
) -> tuple[list, list]:
    """(low, high) of the entries: the actions in [-1, 1]; an integral within its error's
    bound times ``span``, the longest episode (s)."""
    high = [1.0] * (2 * actions)
    if integrals:
        high.append(speed_bound * span)
        if heading:
            high.append(np.pi * span)
    return [-h for h in high], high


class ObservationMemory:
    """The memory entries of ``n`` rows, written into columns ``first`` onwards of the
    observation array."""

    def __init__(self, n: int, first: int, actions: int, integrals: bool, names: tuple, dt):
        self.first, self.k, self.dt = int(first), int(actions), float(dt)
        self.actions = np.zeros((n, 2 * self.k))
        errors = ("speed_error", "heading_error")  # heading_error on a heading task only
        self.errors = [names.index(e) for e in errors if e in names]
        self.integrals = np.zeros((n, len(self.errors) if integrals else 0))

    @classmethod
    def of(cls, cfg, n: int) -> ObservationMemory | None:
        """The memory of ``n`` rows of a task configuration, None if it has none."""
        k, integrals = getattr(cfg, "observe_actions", 0), getattr(cfg, "observe_integrals", False)
        if not (k or integrals):
            return None
        return cls(n, cfg.n_memory_first, k, integrals, cfg.obs_names[: cfg.n_base_obs], cfg.dt)

    def reset(self, i: int, obs: np.ndarray) -> None:
        """Row i starts an episode: everything zero."""
        self.actions[i] = 0.0
        self.integrals[i] = 0.0
        self._write(obs, slice(i, i + 1))

    def after_step(self, obs: np.ndarray, actions: np.ndarray) -> None:
        """Every row took ``actions`` (N, 2) and now observes ``obs`` (the base entries):
        shift in the actions, add the observed errors, write the entries."""
        if self.k:
            self.actions[:, 2:] = self.actions[:, :-2]
            self.actions[:, :2] = np.clip(actions, -1.0, 1.0)
        if self.integrals.shape[1]:
            self.integrals += self.dt * obs[:, self.errors].astype(np.float64)
        self._write(obs, slice(None))

    def _write(self, obs: np.ndarray, rows) -> None:
        a, b = self.first, self.first + self.actions.shape[1]
        obs[rows, a:b] = self.actions[rows]
        obs[rows, b : b + self.integrals.shape[1]] = self.integrals[rows]
