"""What an inertial measurement unit fixed to the rear frame reads: the generated ``imu``
kernel (``derive.imu_expressions``) at a state, with the accelerations that the torques
(and a lateral push) cause.

The unit sits at the rear frame's mass centre, mounted level on the frame: its axes are
those of the rear wheel's plane, x forward (horizontal when upright), y to the left along
the axle, z up in the plane. The gyro reads the rear frame's angular velocity (rad/s), the
accelerometer the specific force a - g (m/s^2, g pointing down): (0, 0, g) standing
upright. Neither reads the roll angle itself, which a rider's controller must then infer.

>>> import numpy as np
>>> from cpa_gym import CPABicycle
>>> b = CPABicycle()
>>> r = imu_reading(b, np.zeros(10))
>>> bool(np.allclose(r, [0, 0, 0, 0, 0, b.params.gravity]))
True
"""

from __future__ import annotations

import math

import numpy as np

from . import _kernel

__all__ = ["IMU_NAMES", "imu_reading"]

#: The six readings, in order (the generated kernel's ``codegen.IMU``): gyro about x, y, z
#: (rad/s), then accelerometer along x, y, z (m/s^2), in the rear wheel plane's axes.
IMU_NAMES = tuple(f"gyro_{c}" for c in "xyz") + tuple(f"accel_{c}" for c in "xyz")


def imu_reading(bike, state, steer_torque=0.0, wheel_torque=0.0, push=0.0) -> np.ndarray:
    """The readings (6,) of ``IMU_NAMES`` of ``bike`` (a ``CPABicycle``) at ``state`` (10,)
    with the torques (N m) and lateral push (N, as ``CPABicycle.state_derivative``) acting:
    the accelerometer depends on the accelerations they cause. Refuses what
    ``state_derivative`` refuses."""
    s = bike.check_state(state)
    d = bike.state_derivative(s, steer_torque, wheel_torque, push)
    al, ps = s[4], s[5]
    out = _kernel.imu(
        math.sin(al), math.cos(al), math.sin(ps), math.cos(ps), *s[7:10], *d[7:10], bike.p
    )
    return np.array(out)
