"""The IMU on the rear frame (``derive.imu_expressions``, the generated ``imu`` kernels,
``cpa_gym.model.imu.imu_reading``) against the sympy reference of tests/test_contact_forces.py,
written afresh from the thesis's frames: the gyro is the rear frame's angular velocity
(from dR/dt R^T of its rotation matrix) in the rear plane's axes, the accelerometer the
second time derivative of the rear frame's mass centre, by complex step along the exact
motion, less gravity, in the same axes."""

import math

import numpy as np
import pytest

pytest.importorskip("sympy")

from test_contact_forces import _qddot, _random_cases, _rate, _reference  # noqa: E402

from cpa_gym import BicycleParameters, CPABicycle  # noqa: E402
from cpa_gym.model import _kernel, _kernel_casadi, codegen  # noqa: E402
from cpa_gym.model.imu import IMU_NAMES, imu_reading  # noqa: E402


def _reference_reading(bike, s, Ts, Tr, push=0.0):
    """(gyro, accelerometer) of the reference at state s with those torques and push."""
    q, pv = s[:7], list(bike.p)
    qd, qdd = _qddot(bike, s, Ts, Tr, push=push)
    frame = np.asarray(_reference()[7](q, qd, pv), float).ravel()
    axes, w = frame[:9].reshape(3, 3), frame[9:]  # rows: the plane's x, y, z axes
    a = _rate(_reference()[6], q, qd, qdd, pv)[3:6]
    g = bike.params.gravity
    return axes @ w, axes @ (a + [0.0, 0.0, g])


@pytest.mark.slow(minutes=2)
def test_the_imu_reads_the_frames_rates_and_specific_force():
    """On random states, torques and pushes, both steer axes, drawn bicycles with steer
    damping: gyro and accelerometer equal the reference to 1e-9 of their scale."""
    rng = np.random.default_rng(17)
    worst_w = worst_f = 0.0
    for i, (bike, s, Ts, Tr, push) in enumerate(_random_cases(rng, 3, 80.0)):
        push = push if i % 3 else 0.0  # each bicycle once without a push
        r = imu_reading(bike, s, Ts, Tr, push)
        w, f = _reference_reading(bike, s, Ts, Tr, push)
        worst_w = max(worst_w, np.max(np.abs(r[:3] - w)) / np.linalg.norm(w))
        worst_f = max(worst_f, np.max(np.abs(r[3:] - f)) / np.linalg.norm(f))
    print(f"worst relative error: gyro {worst_w:.2e}, accelerometer {worst_f:.2e}")
    assert worst_w < 1e-9 and worst_f < 1e-9


def test_at_rest_the_gyro_reads_nothing_and_upright_the_accelerometer_reads_g():
    """At rest upright: (0, 0, 0, 0, 0, g). Released at rest at a lean: no rotation yet,
    and the accelerometer reads the reference's specific force of the starting fall."""
    bike = CPABicycle()
    g = bike.params.gravity
    assert np.allclose(imu_reading(bike, np.zeros(10)), [0, 0, 0, 0, 0, g], atol=1e-12)
    s = bike.upright_state(0.0, alpha=0.3)
    r = imu_reading(bike, s)
    _, f = _reference_reading(bike, s, 0.0, 0.0)
    assert np.allclose(r[:3], 0.0, atol=1e-12) and np.allclose(r[3:], f, rtol=1e-9)


def test_a_steady_roll_rate_reads_on_the_gyros_x_axis():
    """Upright, rolling at alpha_dot with nothing else moving: the gyro reads -alpha_dot
    about x (leaning left is a negative rotation about the forward axis) and nothing about
    y and z; the kernels' three forms agree."""
    bike = CPABicycle()
    s = np.zeros(10)
    s[7] = 0.4
    r = imu_reading(bike, s)
    assert np.allclose(r[:3], [-0.4, 0.0, 0.0], atol=1e-12)
    d = bike.state_derivative(s)
    args = (0.0, 1.0, 0.0, 1.0, *s[7:10], *d[7:10])
    assert np.allclose(_kernel_casadi.imu(*args, bike.p, math), _kernel.imu(*args, bike.p))
    assert len(IMU_NAMES) == len(codegen.IMU) == len(_kernel.imu(*args, bike.p))


def test_a_bad_state_is_refused():
    bike = CPABicycle(BicycleParameters.thesis())
    with pytest.raises(ValueError):
        imu_reading(bike, np.full(10, np.nan))
    with pytest.raises(ValueError):
        imu_reading(bike, np.zeros(9))
