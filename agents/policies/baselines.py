"""Baseline controllers for the CPA bicycle tasks, with the same interface as the trained
policies: ``act`` (a batch of observations in, a batch of actions in [-1, 1] out) and SB3's
``predict`` (``cpa_gym_agents.policies.acting``).

* ``PassivePolicy``: zero torques: the bicycle's own self-stability.
* ``LQRPolicy``: what a control engineer would build: a gain-scheduled LQR on the linearised
  roll/steer dynamics augmented with the heading error (``cpa_gym.analysis``) acting on the
  steer torque, and a PI loop on the rear-wheel torque holding the target speed. It holds the
  commanded heading on the tasks that have one (observation ``heading_error``) and the
  heading at reset on the others (integrating the observed yaw rate). ``lqr`` is designed
  for the bicycle the environment rides; ``lqr-nominal`` for the thesis bicycle whatever the
  environment rides (``nominal_lqr``).
* ``PathLQRPolicy`` (``path-lqr``, the path task): pure pursuit on the observed course,
  commanding the heading of ``lqr``.
"""

from __future__ import annotations

import numpy as np

from cpa_gym import BicycleParameters, CPABicycle
from cpa_gym.analysis.control import heading_lqr_gain, lqr_gain
from cpa_gym.envs import OBS_NAMES

from ..tasks import task_info
from .acting import SB3Predict

__all__ = ["PassivePolicy", "LQRPolicy", "PathLQRPolicy", "nominal_lqr", "YawIntegral"]

_I = {n: i for i, n in enumerate(OBS_NAMES)}


class YawIntegral:
    """The heading change since each episode's start, from the observed yaw rate
    (trapezoidal rule, control period ``dt``): the heading error of a controller that holds
    the heading at reset on a task without a commanded heading. The first observation of an
    episode is at the reset heading."""

    def __init__(self, dt: float):
        self.dt = float(dt)
        self.reset(0)

    def reset(self, n_envs: int) -> None:
        """Zero the integrals of ``n_envs`` episodes."""
        self.yaw = np.zeros(n_envs)
        self.last_rate = np.full(n_envs, np.nan)

    def __call__(self, obs, start) -> np.ndarray:
        """The integrals after observations ``obs`` (rows), ``start`` marking the rows whose
        episode has just begun."""
        rate = obs[:, _I["yaw_rate"]]
        if self.yaw.shape != rate.shape:
            self.reset(rate.shape[0])
        self.yaw[start] = 0.0
        self.last_rate[start] = np.nan
        prev = np.where(np.isnan(self.last_rate), rate, self.last_rate)
        step = ~start & ~np.isnan(self.last_rate)
        self.yaw[step] += 0.5 * (prev[step] + rate[step]) * self.dt
        self.last_rate = rate.copy()
        return self.yaw


class PassivePolicy(SB3Predict):
    """Zero steer and wheel torque."""

    name = "passive"

    def reset(self, n_envs: int) -> None:
        """Nothing to reset: the passive policy has no state."""

    def act(self, obs, episode_start=None, deterministic=True):
        """Zero torques, one row per observation row."""
        obs = np.atleast_2d(obs)
        return np.zeros((obs.shape[0], 2), dtype=np.float32)


class LQRPolicy(SB3Predict):
    """Gain-scheduled LQR on steer torque, with the heading error as a fifth state, plus a PI
    speed loop on the rear-wheel torque.

    The steer gain K(chi_dot) (u = -K x, x = roll, steer, their rates and the heading error theta -
    theta_command) is, at each rear-wheel rate of a grid and interpolated linearly in the measured
    speed: for the balance states the LQR of the upright linearisation
    (``cpa_gym.analysis.control.lqr_gain``), for the heading error the heading column of the LQR of
    that linearisation augmented with the linearised yaw rate (``heading_lqr_gain``). Bryson's rule
    weights: 5 deg of roll, 10 deg of steer, 1 rad/s and 2 rad/s of their rates and 20 deg of
    heading cost as much as 1 N m of steer torque. Measured with
    ``cpa_gym_agents.evaluation.evaluate`` on CPABicycleFullRange-v1 (24 episodes per cell, seeds
    from 50000): the augmented LQR's own balance gains, retuned for the heading, caught 21 / 62 % of
    +-20 deg starts at 0.56 / 0.8 m/s, the 4-state balance gains with its heading column 25 / 83 %,
    both settling a 45 deg turn in every episode at 0.56, 0.8 and 1.2 m/s; with a heading tolerance
    of 45 deg instead of 20 the turn settled in 0 / 46 / 100 % of them. The closed loop of the mix
    is stable at every speed of the grid (tests/test_heading.py). On a task with a commanded heading
    the error is the observation ``heading_error``; on one without (the -v0 tasks) it is the
    observed yaw rate integrated from the episode's start (trapezoidal rule), i.e. the heading at
    reset is held. ``heading=False`` drops the heading loop (the 4-state LQR of the same weights).

    The speed loop ``T_r = kp e + ki int(e)`` with e the speed error (m/s) has kp = 1 N m s/m
    and ki = 0.5 N m/m: with the bicycle's ~10 kg on a 0.06 m rolling radius, a 1 m/s error
    accelerates it at ~1.7 m/s^2, a time constant of about half a second, slow next to the
    roll loop. Both torques saturate at the environment's limits (the integrator does not
    wind up past saturation)."""

    name = "lqr"

    def __init__(
        self,
        bike: CPABicycle,
        max_steer_torque: float,
        max_wheel_torque: float,
        dt: float,
        kp: float = 1.0,
        ki: float = 0.5,
        chi_grid=None,
        heading: bool = True,
        observes_heading: bool = False,
    ):
        self.bike = bike
        self.max_ts, self.max_tr, self.dt = float(max_steer_torque), float(max_wheel_torque), dt
        self.kp, self.ki = kp, ki
        self.rim = bike.params.R + bike.params.r
        self.chi_grid = np.linspace(2.0, 160.0, 160) if chi_grid is None else np.asarray(chi_grid)
        self.heading = bool(heading)
        self.observes_heading = bool(observes_heading)
        # Balance gains of the 4-state LQR, heading gain of the heading-augmented one.
        heading_gain = [
            heading_lqr_gain(bike, c)[0, 4] if self.heading else 0.0 for c in self.chi_grid
        ]
        self.gains = np.array(
            [
                np.r_[lqr_gain(bike, c).ravel(), k]
                for c, k in zip(self.chi_grid, heading_gain, strict=False)
            ]
        )
        self.integral = np.zeros(0)
        self.yaw_integral = YawIntegral(dt)

    @classmethod
    def from_env(cls, env, **kw) -> LQRPolicy:
        """For the bicycle, torque limits and control period of a (single or vector) env;
        the heading error is observed where the task has a commanded heading."""
        t = task_info(env)
        kw.setdefault("observes_heading", t.heading_task)
        return cls(t.bike, t.max_steer_torque, t.max_wheel_torque, t.dt, **kw)

    def reset(self, n_envs: int) -> None:
        """Clear the heading integrators and yaw-rate memories for ``n_envs`` episodes."""
        self.integral = np.zeros(n_envs)
        self.yaw_integral.reset(n_envs)

    def gain(self, chi_dot):
        """The gain row(s) at rear-wheel rate(s) ``chi_dot``, interpolated in the schedule (clamped
        to its ends)."""
        chi = np.clip(chi_dot, self.chi_grid[0], self.chi_grid[-1])
        return np.stack(
            [np.interp(chi, self.chi_grid, self.gains[:, j]) for j in range(5)], axis=-1
        )

    def _heading_error(self, obs, start):
        if self.observes_heading:
            return obs[:, _I["heading_error"]]
        return self.yaw_integral(obs, start)

    def act(self, obs, episode_start=None, deterministic=True):
        """Actions in [-1, 1] for a batch of observations (SB3's ``predict`` convention without the
        state)."""
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        n = obs.shape[0]
        if self.integral.shape != (n,):
            self.reset(n)
        start = (
            np.zeros(n, bool)
            if episode_start is None
            else np.asarray(episode_start, bool).reshape(n)
        )
        self.integral[start] = 0.0
        e_h = self._heading_error(obs, start) if self.heading else np.zeros(n)
        x = np.column_stack(
            [obs[:, [_I["roll"], _I["steer"], _I["roll_rate"], _I["steer_rate"]]], e_h]
        )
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
    t = task_info(env)
    bike = CPABicycle(BicycleParameters.thesis(), t.bike.steer_axis)
    pol = LQRPolicy(
        bike, t.max_steer_torque, t.max_wheel_torque, t.dt, observes_heading=t.heading_task
    )
    pol.name = "lqr-nominal"
    return pol


class PathLQRPolicy(LQRPolicy):
    """Pure pursuit commanding the heading-holding ``LQRPolicy`` (the path task).

    Each step the commanded heading is the bearing, from the rear contact, of the course
    point ``lookahead(v) = lookahead + lookahead_time * v`` metres of arc ahead of the
    nearest point; the LQR's heading error is the heading minus that bearing. Pure pursuit
    rather than Stanley because its output is a heading, which is what the inner loop
    takes: Stanley's law is a front-wheel steer angle, and here the steer angle belongs to
    the balance loop (a bicycle steers into the fall to turn; it cannot be set directly).

    The course ahead comes from the observation alone: the curvature at the nearest point
    and at the ``preview`` distances, linear in between and constant beyond, integrated to
    the look-ahead point in the tangent frame of the nearest point, where the bicycle is at
    (0, lateral error) with heading ``course_heading_error``. Look-ahead 2 m + 1.6 s x
    speed: the best of a 5 x 7 grid (0.5-3 m, 0-2 s) on 16 random courses per speed at
    0.8, 1.5, 2.5 and 3.5 m/s (``python -m cpa_gym_agents path-tuning``, seeds from 7,000,000, which
    no evaluation uses): mean RMS lateral error 0.28 m, all finished; 1.5 m + 0.4 s, a
    first guess, scored 0.60 m with 83 % finished."""

    name = "path-lqr"

    def __init__(
        self,
        bike,
        max_steer_torque,
        max_wheel_torque,
        dt,
        preview,
        lookahead: float = 2.0,
        lookahead_time: float = 1.6,
        **kw,
    ):
        super().__init__(bike, max_steer_torque, max_wheel_torque, dt, observes_heading=True, **kw)
        self.preview = np.r_[0.0, np.asarray(preview, dtype=np.float64)]
        self.lookahead, self.lookahead_time = float(lookahead), float(lookahead_time)
        n_base = _I["heading_error"]
        self._i_head, self._i_lat = n_base, n_base + 1
        self._i_kappa = np.arange(n_base + 2, n_base + 3 + len(preview))

    @classmethod
    def from_env(cls, env, **kw) -> PathLQRPolicy:
        """For the bicycle, torque limits, control period and preview of a path env."""
        t = task_info(env)
        cfg = getattr(env, "unwrapped", env).cfg
        if not hasattr(cfg, "preview"):
            raise ValueError("path-lqr needs the path task (CPABicyclePath-v0)")
        return cls(t.bike, t.max_steer_torque, t.max_wheel_torque, t.dt, cfg.preview, **kw)

    def lookahead_point(self, obs):
        """(X, Y): the look-ahead point in the tangent frame of the nearest point, per row."""
        v = np.maximum(obs[:, _I["speed"]], 0.0)
        L = self.lookahead + self.lookahead_time * v
        kap = obs[:, self._i_kappa]
        s = np.linspace(0.0, 1.0, 41)[None, :] * L[:, None]  # (n, 41)
        # Curvature linear between the preview distances, constant beyond the last.
        grid = self.preview
        j = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, len(grid) - 2)
        f = np.clip((s - grid[j]) / (grid[j + 1] - grid[j]), 0.0, 1.0)
        rows = np.arange(len(L))[:, None]
        k_s = kap[rows, j] + f * (kap[rows, j + 1] - kap[rows, j])
        ds = np.diff(s, axis=1)
        phi = np.concatenate(
            [np.zeros((len(L), 1)), np.cumsum(0.5 * (k_s[:, 1:] + k_s[:, :-1]) * ds, axis=1)],
            axis=1,
        )
        X = np.sum(0.5 * (np.cos(phi[:, 1:]) + np.cos(phi[:, :-1])) * ds, axis=1)
        Y = np.sum(0.5 * (np.sin(phi[:, 1:]) + np.sin(phi[:, :-1])) * ds, axis=1)
        return X, Y

    def _heading_error(self, obs, start):
        X, Y = self.lookahead_point(obs)
        bearing = np.arctan2(Y - obs[:, self._i_lat], X)
        e = obs[:, self._i_head] - bearing
        return e - 2.0 * np.pi * np.ceil((e - np.pi) / (2.0 * np.pi))
