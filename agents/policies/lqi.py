"""``lqi``: the LQR a control engineer designs for the task's own actuators, with integral
action (MATLAB's ``lqi``): the baseline of the tasks whose torques are delayed, lagged and
rate-limited and whose sensors are biased (``CPABicycleRealistic-v1``).

``lqr`` is designed for torques that act at once; with one step of delay and 30 ms of lag
its gains drive the steer into an oscillation (docs/robustness.md). Here the plant is the
environment's own control step linearised about upright running at each speed of a grid
(``cpa_gym.analysis.window_programs.step_map``: central differences of the compiled step,
its integrator and the lag's exact solution), augmented with

- the ``action_delay`` commands already sent and not yet acting (a shift register), so that
  the gain sees the delay exactly;
- the integrals of the observed heading error and speed error: a constant sensor offset (the
  task's ``obs_bias``) shifts a proportional loop's equilibrium off the heading (at 0.56 m/s a
  lean of 1 deg turns the bicycle at 17 deg/s, so a roll offset must be cancelled by a
  heading offset); with the integrals the equilibrium has the observed heading error at zero,
  and only the heading sensor's own offset is left.

The controller keeps its own copy of the actuators (``cpa_gym.actuation.actuator_torques``,
the environment's closed form, lag and rate limit): the torques acting now are known exactly
from the commands it sent, as a motor driver's current loop would report them. With an
``obs_delay`` the observation is predicted forward over its age on the step map with the
commands that acted since. Gains by the discrete Riccati equation (scipy), interpolated
linearly in the observed speed. Bryson's rule weights (``WEIGHTS``).

It is designed for the task's levels as configured (``action_delay``, ``actuator_tau``,
``torque_rate_limit``, ``obs_delay``); where a task draws them per episode (``*_range``) the
controller cannot know the draw and uses the configured values.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from cpa_gym.actuation import actuator_constants, actuator_torques
from cpa_gym.analysis.window_programs import MAP_STATES, step_map
from cpa_gym.envs import OBS_NAMES

from ..tasks import task_info
from .acting import SB3Predict
from .baselines import YawIntegral

__all__ = ["LQIPolicy", "WEIGHTS", "STEER_TORQUE_SCHEDULE"]

_I = {n: i for i, n in enumerate(OBS_NAMES)}
_D = math.radians
#: Bryson's rule: the deviation of each quantity that costs as much as the torque limit
#: of the wheel (0.5 N m) and as ``steer_torque`` of the steer. The balance states as
#: ``lqr``'s (5 deg of roll, 10 deg of steer, 1 and 2 rad/s of their rates); 5 deg of
#: heading error and 0.1 m/s of speed error (the balanced measure's heading bound, the speed
#: band's scale); the integrals as those errors held for 2 s (the balanced measure's window).
WEIGHTS = {
    "roll": _D(5.0),
    "steer": _D(10.0),
    "roll_rate": 1.0,
    "steer_rate": 2.0,
    "heading": _D(5.0),
    "speed": 0.1,
    "heading_integral": 2.0 * _D(5.0),
    "speed_integral": 2.0 * 0.1,
    "wheel_torque": 0.5,
}
#: (speed m/s, steer torque N m of Bryson's rule): the steer torque's weight by speed,
#: linear in between and constant beyond. A pulse of the task's largest push asks the
#: linear loop of any weight for more than 1 N m below about 1 m/s (and 60 deg of steer at
#: 0.56 m/s), where the saturated loop with its step of delay swings into a growing
#: oscillation; a dearer torque saturates less, at the cost of a slower catch.
#: Each value is the best balanced share of the ladder 0.05, 0.07, 0.1, 0.15, 0.2, 0.3,
#: 0.5, 0.7, 1, 2 N m at its speed on CPABicycleRealistic-v1's selection seeds
#: (100 episodes per speed from seed 7,600,000, which no published table uses).
STEER_TORQUE_SCHEDULE = ((0.56, 0.1), (0.8, 0.3), (1.2, 0.5), (1.8, 0.7))
#: Speeds (m/s) of the gain schedule, spanning every task's target speeds.
SPEED_GRID = np.linspace(0.4, 4.2, 39)
#: What ``forget`` can drop: the torques acting and in flight, the integrals.
FORGETTABLE = ("actuators", "integrals")
_NS = len(MAP_STATES)  # roll, steer, their rates, heading, rear-wheel rate
_HEADING, _CHI = 4, 5


def augmented(Phi, Gu, delay: int, dt: float, rim: float):
    """(A, B) of the step map (``Phi``, ``Gu``) augmented with ``delay`` commands in flight
    (oldest first; the oldest acts in the step) and the integrals of the heading error and of
    the speed error (m/s = rim x the rear-wheel rate's deviation), integrated by the
    rectangle rule over the control period ``dt``."""
    nz = Phi.shape[0]
    n = nz + 2 * delay + 2
    A, B = np.zeros((n, n)), np.zeros((n, 2))
    A[:nz, :nz] = Phi
    if delay == 0:
        B[:nz] = Gu
    else:
        A[:nz, nz : nz + 2] = Gu
        for j in range(delay - 1):  # the register shifts towards the oldest
            A[nz + 2 * j : nz + 2 * j + 2, nz + 2 * j + 2 : nz + 2 * j + 4] = np.eye(2)
        B[nz + 2 * delay - 2 : nz + 2 * delay] = np.eye(2)
    i = nz + 2 * delay
    A[i, i] = A[i + 1, i + 1] = 1.0
    A[i, _HEADING] = dt
    A[i + 1, _CHI] = dt * rim
    return A, B


def steer_torque_weight(speed: float) -> float:
    """The steer torque (N m) of Bryson's rule at ``speed`` (``STEER_TORQUE_SCHEDULE``)."""
    v, s = np.array(STEER_TORQUE_SCHEDULE).T
    return float(np.interp(speed, v, s))


def weight_matrices(nz: int, delay: int, rim: float, speed: float, weights=None) -> tuple:
    """(Q, R) of Bryson's rule (``WEIGHTS``, the steer torque's by ``speed``, ``weights``
    overriding any) for the augmented state of ``augmented``; the torques acting and in
    flight cost nothing themselves (the commands do, through R)."""
    w = {**WEIGHTS, "steer_torque": steer_torque_weight(speed), **(weights or {})}
    q = np.zeros(nz + 2 * delay + 2)
    scale = [w["roll"], w["steer"], w["roll_rate"], w["steer_rate"], w["heading"], w["speed"]]
    q[:_NS] = 1.0 / np.square(scale)
    q[_CHI] *= rim**2  # the state is the rear-wheel rate
    q[-2:] = 1.0 / np.square([w["heading_integral"], w["speed_integral"]])
    return np.diag(q), np.diag(1.0 / np.square([w["steer_torque"], w["wheel_torque"]]))


def check_weights(weights) -> None:
    """``ValueError`` / ``TypeError`` unless ``weights`` is None or a dict of positive
    finite numbers keyed by names of ``WEIGHTS`` or ``steer_torque``."""
    if weights is None:
        return
    if not isinstance(weights, dict):
        raise TypeError(f"weights must be a dict or None, got {type(weights).__name__}")
    known = (*WEIGHTS, "steer_torque")
    for k, v in weights.items():
        if k not in known:
            raise ValueError(f"unknown weight {k!r}; known: {', '.join(known)}")
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v < math.inf:
            raise ValueError(f"weight {k!r} must be a positive finite number, got {v!r}")


def dlqr(A, B, Q, R) -> np.ndarray:
    """The infinite-horizon discrete LQR gain K (u = -K x)."""
    P = solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


class LQIPolicy(SB3Predict):
    """Discrete LQR with integral action on the task's step, delay and lag (module docstring).
    ``forget``: names of ``FORGETTABLE``, whose columns of the gains are dropped (the
    controller without that memory, for comparison).

    ``act`` keeps, per episode: the torques acting (its copy of the actuators), the commands in
    flight, the integrals, and (with an ``obs_delay``) the commands that acted since the
    observed state."""

    name = "lqi"

    def __init__(self, cfg, speeds=None, weights=None, forget=()):
        check_weights(weights)
        forget = tuple(forget)
        unknown = [f for f in forget if f not in FORGETTABLE]
        if unknown:
            raise ValueError(f"forget: unknown {unknown}; known: {', '.join(FORGETTABLE)}")
        self.dt, self.rim = float(cfg.dt), float(cfg.rim)
        self.limit = np.array([cfg.max_steer_torque, cfg.max_wheel_torque], np.float64)
        self.heading_task = bool(cfg.heading_task)
        self.delay, self.obs_delay = int(cfg.action_delay), int(cfg.obs_delay)
        self.act_consts = actuator_constants(cfg.actuator_tau, cfg.torque_rate_limit)
        self.speeds = SPEED_GRID if speeds is None else np.asarray(speeds, np.float64)
        self.lag = bool(np.any(self.act_consts[:2] > 0.0))
        maps = [step_map(cfg, v, "task" if self.lag else "instant") for v in self.speeds]
        self.Phi = np.stack([m.Phi for m in maps])
        self.Gu = np.stack([m.Gu for m in maps])
        nz = self.Phi.shape[1]
        self.gains = np.stack(
            [
                dlqr(
                    *augmented(m.Phi, m.Gu, self.delay, self.dt, self.rim),
                    *weight_matrices(nz, self.delay, self.rim, v, weights),
                )
                for m, v in zip(maps, self.speeds, strict=True)
            ]
        )
        self.nz = nz
        # The same gains without some of the controller's memory (their columns dropped):
        # what the law loses without it.
        if "actuators" in forget:
            self.gains[:, :, _NS : nz + 2 * self.delay] = 0.0
        if "integrals" in forget:
            self.gains[:, :, -2:] = 0.0
        self.yaw_integral = YawIntegral(self.dt)
        self.reset(0)

    @classmethod
    def from_env(cls, env, **kw) -> LQIPolicy:
        """For the configuration of a (single or vector) env of cpa_gym."""
        task_info(env)  # a clear error for an env that is not cpa_gym's
        cfg = env.unwrapped.cfg
        if "course_heading_error" in getattr(cfg, "obs_names", ()):
            raise ValueError("lqi is for the balance tasks; on the path task use 'path-lqr'")
        return cls(cfg, **kw)

    def reset(self, n_envs: int) -> None:
        """Zero every episode's actuators, commands in flight, integrals and history."""
        self.torques = np.zeros((n_envs, 2))
        self.flight = np.zeros((n_envs, self.delay, 2))
        self.integral = np.zeros((n_envs, 2))
        # (state-start torques, acting command) of the last obs_delay steps, oldest first
        self.history = np.zeros((n_envs, self.obs_delay, 2, 2))
        self.yaw_integral.reset(n_envs)

    def gain(self, speed) -> np.ndarray:
        """The gains (n, 2, n_aug) at observed speeds (n,), interpolated in the schedule."""
        s = np.clip(speed, self.speeds[0], self.speeds[-1])
        j = np.clip(np.searchsorted(self.speeds, s) - 1, 0, len(self.speeds) - 2)
        f = ((s - self.speeds[j]) / (self.speeds[j + 1] - self.speeds[j]))[:, None, None]
        return (1.0 - f) * self.gains[j] + f * self.gains[j + 1]

    def observed_state(self, obs, start) -> np.ndarray:
        """The step map's state (n, nz) now: the observation's roll, steer, rates, heading
        error and rear-wheel rate deviation from the target, with the actuators' torques;
        with an ``obs_delay``, predicted forward from the observed state."""
        n = obs.shape[0]
        z = np.zeros((n, self.nz))
        z[:, :4] = obs[:, [_I["roll"], _I["steer"], _I["roll_rate"], _I["steer_rate"]]]
        if self.heading_task:
            z[:, _HEADING] = obs[:, _I["heading_error"]]
        else:
            z[:, _HEADING] = self.yaw_integral(obs, start)
        z[:, _CHI] = (obs[:, _I["speed"]] - obs[:, _I["target_speed"]]) / self.rim
        if self.obs_delay == 0:
            if self.lag:
                z[:, _NS:] = self.torques
            return z
        j = self._grid_index(obs[:, _I["speed"]])
        for k in range(self.obs_delay):
            if self.lag:
                z[:, _NS:] = self.history[:, k, 0]
            z = np.einsum("nij,nj->ni", self.Phi[j], z) + np.einsum(
                "nij,nj->ni", self.Gu[j], self.history[:, k, 1]
            )
        if self.lag:
            z[:, _NS:] = self.torques
        return z

    def _grid_index(self, speed):
        return np.abs(self.speeds[None, :] - np.asarray(speed)[:, None]).argmin(axis=1)

    def act(self, obs, episode_start=None, deterministic=True):
        """Actions in [-1, 1] for a batch of observations (SB3's ``predict`` convention
        without the state); advances each row's actuators by one control step."""
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        n = obs.shape[0]
        if self.torques.shape[0] != n:
            self.reset(n)
        start = np.zeros(n, bool) if episode_start is None else np.asarray(episode_start, bool)
        for a in (self.torques, self.flight, self.integral, self.history):
            a[start] = 0.0
        z = self.observed_state(obs, start)
        xi = np.concatenate([z, self.flight.reshape(n, -1), self.integral], axis=1)
        K = self.gain(obs[:, _I["speed"]])
        unsat = -np.einsum("nij,nj->ni", K, xi)
        action = np.clip(unsat / self.limit, -1.0, 1.0).astype(np.float32)
        # Conditional integration: an integral does not grow while its torque saturates.
        err = np.column_stack([z[:, _HEADING], z[:, _CHI] * self.rim])
        self.integral += np.where(np.abs(unsat) < self.limit, err * self.dt, 0.0)
        self._advance(action.astype(np.float64) * self.limit)  # the torque the env commands
        return action

    def _advance(self, command) -> None:
        """One control step of the actuators: the oldest command in flight (this one without
        a delay) acts, from the torques now, over the period."""
        acting = self.flight[:, 0].copy() if self.delay else command
        if self.delay:
            self.flight[:, :-1] = self.flight[:, 1:]
            self.flight[:, -1] = command
        if self.obs_delay:
            self.history[:, :-1] = self.history[:, 1:]
            self.history[:, -1, 0] = self.torques
            self.history[:, -1, 1] = acting
        n = acting.shape[0]
        out = np.empty((n, 2))
        actuator_torques(self.torques, acting, 0, n, self.dt, self.act_consts[None, :], out)
        self.torques = out
