"""What a task observes (keyword ``observation``): its base entries' names and bounds, and
for ``observation="imu"`` the compiled writer of an inertial unit's readings.

``"state"`` (the default) observes the state itself: roll, steer, their rates, speed, target
speed, speed error and yaw rate (``OBS_NAMES``), and the heading error on a heading task.

``"imu"`` observes what the sensors of an instrumented bicycle read instead of the state's
roll: a gyro and an accelerometer fixed to the rear frame at its mass centre
(``cpa_gym.model.imu``, derived with the model: the rear frame's angular velocity and the
specific force a - g, in the rear wheel plane's axes, x forward, y left, z up), then the steer
encoder's angle and rate, the wheel encoder's speed, the target speed, the speed error and on
a heading task the heading error (a compass or satellite heading). No entry is the roll angle
or the roll rate in the ground's axes: a controller must infer the lean from the
accelerometer's direction and the gyro, as a rider's electronics do. The accelerometer reads
the accelerations that the torques acting at the returned state (and the push) cause, as the
contact forces of ``info`` do.

Bounds: the gyro's as the state's rates (``ROLL_RATE_BOUND`` about x, ``YAW_RATE_BOUND`` about
y and z: those two are the yaw rate's components in the tilted frame); the accelerometer's
``ACCEL_BOUND`` per axis, the full-scale range of a MEMS accelerometer set to +-4 g, where
such a sensor saturates (the observation is clipped there, as every entry is at its bound).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..model import _kernel
from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, PSI, PSI_DOT
from ..model.imu import IMU_NAMES
from .spec import (
    OBS_NAMES,
    ROLL_BOUND,
    ROLL_RATE_BOUND,
    STEER_BOUND,
    STEER_RATE_BOUND,
    YAW_RATE_BOUND,
)

__all__ = [
    "OBSERVATIONS",
    "IMU_OBS_NAMES",
    "ACCEL_BOUND",
    "base_names",
    "base_bounds",
    "imu_levels",
    "ImuObservation",
]

#: What keyword ``observation`` accepts.
OBSERVATIONS = ("state", "imu")
#: The base entries of ``observation="imu"`` (a heading task adds ``heading_error``).
IMU_OBS_NAMES = IMU_NAMES + ("steer", "steer_rate", "speed", "target_speed", "speed_error")
#: Full scale of each accelerometer axis (m/s^2): +-4 g (standard gravity).
ACCEL_BOUND = 4.0 * 9.80665


def check_observation(value) -> str:
    """Keyword ``observation``, validated."""
    if not isinstance(value, str):
        raise TypeError(f"observation must be one of {OBSERVATIONS}, got {type(value).__name__}")
    if value not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {OBSERVATIONS}, got {value!r}")
    return value


def base_names(observation: str, heading: bool) -> tuple[str, ...]:
    """The base entries' names (before the bicycle's summary and the memory)."""
    if observation == "imu":
        return IMU_OBS_NAMES + (("heading_error",) if heading else ())
    return OBS_NAMES[: len(OBS_NAMES) - (0 if heading else 1)]


def _kept(heading: bool) -> list[int]:
    """Where the entries that ``observation="imu"`` keeps after its readings sit in the
    state's observation."""
    state = base_names("state", heading)
    return [state.index(n) for n in base_names("imu", heading)[len(IMU_NAMES) :]]


def imu_levels(state_levels, gyro: float, accel: float, heading: bool = True) -> tuple:
    """Per-entry sensor levels (``obs_noise``, ``obs_bias``) in ``observation="imu"``'s order
    from ``state_levels`` in the state's: ``gyro`` on each gyro axis, ``accel`` on each
    accelerometer axis, the kept entries' own."""
    n = len(IMU_NAMES) // 2
    return (gyro,) * n + (accel,) * n + tuple(state_levels[j] for j in _kept(heading))


def state_high(heading: bool, vmax: float) -> list[float]:
    """The upper bounds of the state entries (``OBS_NAMES`` order); the lower ones are their
    negatives but the target speed's, 0."""
    return [
        ROLL_BOUND,
        STEER_BOUND,
        ROLL_RATE_BOUND,
        STEER_RATE_BOUND,
        vmax,
        vmax,
        vmax,
        YAW_RATE_BOUND,
    ] + ([math.pi] if heading else [])


def base_bounds(observation: str, heading: bool, vmax: float) -> tuple[list, list]:
    """(low, high) of the base entries of ``base_names(observation, heading)``."""
    high = state_high(heading, vmax)
    if observation == "imu":
        gyro = [ROLL_RATE_BOUND, YAW_RATE_BOUND, YAW_RATE_BOUND]
        high = gyro + [ACCEL_BOUND] * 3 + [high[j] for j in _kept(heading)]
    low = [-h for h in high]
    low[base_names(observation, heading).index("target_speed")] = 0.0
    return low, high


class ImuObservation:
    """The buffers of ``observation="imu"`` for ``n`` rows: the state entries that the
    compiled step writes (``state``, with their noise and bounds in the state's order), the
    accelerations at the returned state (``acc``), and the map of the noise."""

    def __init__(self, n: int, cfg):
        m = len(base_names("state", cfg.heading_task))
        self.kept = np.array(_kept(cfg.heading_task), np.int64)
        self.state = np.zeros((n, m), dtype=np.float32)
        self.acc = np.zeros((n, 3))
        self._noise = np.zeros((n, m))
        lo, hi = base_bounds("state", cfg.heading_task, cfg.speed_bound)
        self.low, self.high = np.array(lo), np.array(hi)

    @classmethod
    def of(cls, cfg, n: int) -> ImuObservation | None:
        """The buffers of a task configuration, None if it observes the state."""
        return cls(n, cfg) if getattr(cfg, "observation", "state") == "imu" else None

    def state_noise(self, noise: np.ndarray, rows=slice(None)) -> np.ndarray:
        """``noise`` (rows, base entries) in the state's order for the compiled step: the
        kept entries' noise in their places, 0 where the state is not observed."""
        out = self._noise[rows]
        out[:, self.kept] = noise[:, len(IMU_NAMES) :]
        return out

    def write(self, states, P, noise, lo, hi, obs, rows=slice(None)) -> None:
        """The base entries of ``rows`` into ``obs``: the readings at ``states`` with the
        accelerations in ``acc`` (plus ``noise``, clipped into [lo, hi]), then the kept
        state entries."""
        P = P[rows] if P.shape[0] > 1 else P
        s = self.state[rows]
        _write(states[rows], self.acc[rows], P, noise, lo, hi, s, self.kept, obs[rows])


@njit(cache=True)
def _write(states, acc, P, noise, lo, hi, state, kept, obs):
    per_row = P.shape[0] > 1
    n_imu = 6
    for i in range(states.shape[0]):
        s = states[i]
        r = _kernel.imu(
            math.sin(s[ALPHA]),
            math.cos(s[ALPHA]),
            math.sin(s[PSI]),
            math.cos(s[PSI]),
            s[ALPHA_DOT],
            s[PSI_DOT],
            s[CHI_DOT],
            acc[i, 0],
            acc[i, 1],
            acc[i, 2],
            P[i] if per_row else P[0],
        )
        for j in range(n_imu):
            x = r[j] + noise[i, j]
            if not math.isfinite(x):
                x = 0.0
            obs[i, j] = min(hi[j], max(lo[j], x))
        for j in range(kept.shape[0]):
            obs[i, n_imu + j] = state[i, kept[j]]
