"""Baseline controllers for the CPA bicycle tasks, with the same ``predict`` interface as
the trained policies (a batch of observations in, a batch of actions in [-1, 1] out).

* ``PassivePolicy``: zero torques: the bicycle's own self-stability.
* ``LQRPolicy``: what a control engineer would build: a gain-scheduled LQR on the linearised
  roll/steer dynamics (``cpa_gym.analysis``) acting on the steer torque, and a PI loop on
  the rear-wheel torque holding the target speed. ``lqr`` is designed for the bicycle the
  environment rides; ``lqr-nominal`` for the thesis bicycle whatever the environment rides
  (``nominal_lqr``).
"""

from __future__ import annotations

import numpy as np

from cpa_gym import CPABicycle
from cpa_gym.analysis.control import lqr_gain
from cpa_gym.envs import OBS_NAMES

from .tasks import task_info

__all__ = ["BASELINES", "PassivePolicy", "LQRPolicy", "nominal_lqr", "make_baseline"]

_I = {n: i for i, n in enumerate(OBS_NAMES)}


class PassivePolicy:
    """Zero steer and wheel torque."""

    name = "passive"

    def reset(self, n_envs: int) -> None:
        pass

    def predict(self, obs, episode_start=None):
        obs = np.atleast_2d(obs)
        return np.zeros((obs.shape[0], 2), dtype=np.float32)


class LQRPolicy:
    """Gain-scheduled LQR on steer torque plus a PI speed loop on the rear-wheel torque.

    The steer gain K(chi_dot) (u = -K x, x = roll, steer and their rates) is the LQR of the
    upright linearisation at each rear-wheel rate of a grid, interpolated linearly in the
    measured speed, with the weights of ``cpa_gym.analysis.control.lqr_gain`` (Bryson's
    rule: 5 deg of roll, 10 deg of steer, 1 rad/s and 2 rad/s of their rates cost as much as
    1 N m of steer torque). The speed loop ``T_r = kp e + ki int(e)`` with e the
    speed error (m/s) has kp = 1 N m s/m and ki = 0.5 N m/m: with the bicycle's ~10 kg on
    a 0.06 m rolling radius, a 1 m/s error accelerates it at ~1.7 m/s^2, a time constant of
    about half a second, slow next to the roll loop. Both torques saturate at the
    environment's limits (the integrator does not wind up past saturation)."""

    name = "lqr"

    def __init__(self, bike: CPABicycle, max_steer_torque: float, max_wheel_torque: float,
                 dt: float, kp: float = 1.0, ki: float = 0.5, chi_grid=None):
        self.bike = bike
        self.max_ts, self.max_tr, self.dt = float(max_steer_torque), float(max_wheel_torque), dt
        self.kp, self.ki = kp, ki
        self.rim = bike.params.R + bike.params.r
        self.chi_grid = np.linspace(2.0, 160.0, 160) if chi_grid is None else np.asarray(chi_grid)
        self.gains = np.array([lqr_gain(bike, c).ravel()
                               for c in self.chi_grid])
        self.integral = np.zeros(0)

    @classmethod
    def from_env(cls, env, **kw) -> "LQRPolicy":
        """For the bicycle, torque limits and control period of a (single or vector) env."""
        t = task_info(env)
        return cls(t.bike, t.max_steer_torque, t.max_wheel_torque, t.dt, **kw)

    def reset(self, n_envs: int) -> None:
        self.integral = np.zeros(n_envs)

    def gain(self, chi_dot):
        chi = np.clip(chi_dot, self.chi_grid[0], self.chi_grid[-1])
        return np.stack([np.interp(chi, self.chi_grid, self.gains[:, j]) for j in range(4)],
                        axis=-1)

    def predict(self, obs, episode_start=None):
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        n = obs.shape[0]
        if self.integral.shape != (n,):
            self.reset(n)
        if episode_start is not None:
            self.integral[np.asarray(episode_start, bool)] = 0.0
        x = obs[:, [_I["roll"], _I["steer"], _I["roll_rate"], _I["steer_rate"]]]
        v, target = obs[:, _I["speed"]], obs[:, _I["target_speed"]]
        K = self.gain(v / self.rim)
        ts = -np.sum(K * x, axis=1)
        err = target - v
        tr_unsat = self.kp * err + self.ki * (self.integral + err * self.dt)
        # Conditional integration: freeze the integrator while the torque saturates.
        ok = np.abs(tr_unsat) < self.max_tr
        self.integral[ok] += err[ok] * self.dt
        tr = self.kp * err + self.ki * self.integral
        act = np.stack([ts / self.max_ts, tr / max(self.max_tr, 1e-12)], axis=1)
        return np.clip(act, -1.0, 1.0).astype(np.float32)


def nominal_lqr(env) -> LQRPolicy:
    """``LQRPolicy`` designed for the *nominal* bicycle (the task's default parameters, the
    thesis bicycle) with ``env``'s torque limits and control period, whatever bicycle
    ``env`` rides: the controller an engineer would have built without measuring this
    bicycle (model mismatch), beside ``lqr``, designed for the bicycle ridden (an oracle)."""
    from cpa_gym import BicycleParameters

    t = task_info(env)
    bike = CPABicycle(BicycleParameters.thesis(), t.bike.steer_axis)
    pol = LQRPolicy(bike, t.max_steer_torque, t.max_wheel_torque, t.dt)
    pol.name = "lqr-nominal"
    return pol


_FACTORIES = {PassivePolicy.name: lambda env: PassivePolicy(),
              LQRPolicy.name: LQRPolicy.from_env,
              "lqr-nominal": nominal_lqr}

#: The baseline controllers, by the name the CLIs and reports use.
BASELINES = tuple(_FACTORIES)


def make_baseline(name: str, env):
    """The baseline ``name`` (one of ``BASELINES``) for the task of ``env``."""
    if not isinstance(name, str):
        raise TypeError(f"baseline name must be a string, got {type(name).__name__}")
    if name not in _FACTORIES:
        raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")
    return _FACTORIES[name](env)
