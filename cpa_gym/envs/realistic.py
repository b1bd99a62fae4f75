"""The levels of ``CPABicycleRealistic-v1``: what a small instrumented bicycle (the thesis
bicycle: 9.5 kg, 1 N m of steer torque) lives with, on top of ``CPABicycleFullRange-v1``.

- ``action_delay`` 1 step: a 50 Hz loop sends the command computed from the sample of tick k
  at tick k + 1 (sensing, estimation and the bus take most of a period);
- ``actuator_tau`` 0.03 s and ``torque_rate_limit`` 20 N m/s: a small DC motor with a
  current-controlled driver reaches its torque in 20-40 ms, the full steer torque in 50 ms;
- ``obs_noise`` ``SENSOR_NOISE`` and ``obs_bias`` ``SENSOR_BIAS`` (rad, rad/s, m/s): a MEMS
  gyro's 0.5 deg/s of noise and 0.5 deg/s of offset, an attitude estimate's 0.3 deg of noise
  and 1 deg of offset, a steer encoder's 0.1 deg and 0.5 deg of zero error, 2 cm/s and 1 % of
  wheel speed;
- pushes: up to 20 N (about a fifth of the bicycle's weight, a firm shove or a gust on a
  bicycle of this size) for 0.1 s, about every 3 s, either side;
- a dry road, ``friction`` 0.8 (an episode ends where a wheel would slip or lift);
- starts within +-3 deg of upright (the -v1 tasks' default): here the disturbances are the
  challenge; catching +-20 deg falls is ``CPABicycleFullRange-v1``'s.

Gains that balance every start without these (the LQR from +-3 deg) lose up to half of the
episodes to the pushes alone at the slow end (docs/robustness.md).
"""

from __future__ import annotations

import math

from .observation import imu_levels

__all__ = ["SENSOR_NOISE", "SENSOR_BIAS", "IMU_SENSOR_NOISE", "IMU_SENSOR_BIAS", "REALISTIC"]

_D = math.radians
#: White-noise standard deviations of the observation (roll, steer, roll rate, steer rate,
#: speed, target speed, speed error, yaw rate, heading error): rad, rad/s, m/s.
SENSOR_NOISE = (_D(0.3), _D(0.1), _D(0.5), _D(1.0), 0.02, 0.0, 0.02, _D(0.5), _D(0.5))
#: Standard deviations of the per-episode offsets, in the same order.
SENSOR_BIAS = (_D(1.0), _D(0.5), _D(0.5), _D(0.5), 0.01, 0.0, 0.01, _D(0.5), _D(1.0))

#: The same sensors for ``observation="imu"`` (``IMU_OBS_NAMES`` and the heading error: gyro
#: x, y, z, accelerometer x, y, z, steer, steer rate, speed, target speed, speed error,
#: heading error): the gyro as above on each axis; an accelerometer's 0.05 m/s^2 of noise
#: (a MEMS part's 150 ug/sqrt(Hz) over the loop's 25 Hz is a seventh of it; the rest is
#: the frame's vibration) and 0.1 m/s^2 of offset (about 10 mg, what is left after a level
#: calibration); the encoders and the heading as above.
IMU_SENSOR_NOISE = imu_levels(SENSOR_NOISE, gyro=_D(0.5), accel=0.05)
#: Standard deviations of the per-episode offsets, in the same order.
IMU_SENSOR_BIAS = imu_levels(SENSOR_BIAS, gyro=_D(0.5), accel=0.1)

#: The task keywords ``CPABicycleRealistic-v1`` adds to ``CPABicycleFullRange-v1``'s.
REALISTIC = {
    "init_roll": _D(3.0),
    "action_delay": 1,
    "actuator_tau": 0.03,
    "torque_rate_limit": 20.0,
    "obs_noise": SENSOR_NOISE,
    "obs_bias": SENSOR_BIAS,
    "push_force": 20.0,
    "push_duration": 0.1,
    "push_interval": 3.0,
    "friction": 0.8,
}
