import math

import numpy as np
import pytest

from cpa_gym import CPABicycle, simulate
from cpa_gym.integrate import (DEFAULT_DT, DEFAULT_SUBSTEPS, rk4_step,
                               rk4_step_batch)
from cpa_gym.model.bicycle import SINGULAR_EPS, Status


def run_rk4(bike, s0, n, Ts=0.0, Tr=0.0, dt=DEFAULT_DT, substeps=DEFAULT_SUBSTEPS):
    s, out, traj = s0.copy(), np.empty(10), [s0.copy()]
    for _ in range(n):
        st = rk4_step(s, Ts, Tr, bike.p, dt, substeps, 1.5, SINGULAR_EPS, out)
        assert st == Status.OK
        s = out.copy()
        traj.append(s)
    return np.array(traj)


@pytest.mark.parametrize("axis", ["consistent", "appendix"])
def test_rk4_tracks_dop853(axis):
    """Default step, 2 s from the chapter-5 state at 70 rad/s: max |d alpha| <= 1e-6 rad."""
    bike = CPABicycle(None, axis)
    s0 = bike.upright_state(70.0, alpha=math.radians(10), psi=math.radians(-5))
    n = int(round(2.0 / DEFAULT_DT))
    t = np.arange(n + 1) * DEFAULT_DT
    ref = simulate(bike, s0, t[-1], t_eval=t, rtol=1e-12, atol=1e-12)
    traj = run_rk4(bike, s0, n)
    assert np.max(np.abs(traj[:, 4] - ref.states[:, 4])) <= 1e-6
    assert np.max(np.abs(traj[:, 5] - ref.states[:, 5])) <= 1e-6


def test_rk4_with_torques_tracks_dop853():
    bike = CPABicycle()
    s0 = bike.upright_state(50.0, alpha=0.05)
    n = 50
    t = np.arange(n + 1) * DEFAULT_DT
    ref = simulate(bike, s0, t[-1], steer_torque=0.05, wheel_torque=0.2, t_eval=t,
                   rtol=1e-12, atol=1e-12)
    traj = run_rk4(bike, s0, n, Ts=0.05, Tr=0.2)
    np.testing.assert_allclose(traj, ref.states, atol=1e-6)


def test_batch_equals_single_steps():
    bike = CPABicycle()
    rng = np.random.default_rng(0)
    S = np.zeros((32, 10))
    S[:, 4:6] = rng.uniform(-0.2, 0.2, (32, 2))
    S[:, 7:9] = rng.uniform(-0.5, 0.5, (32, 2))
    S[:, 9] = rng.uniform(20, 100, 32)
    Ts, Tr = rng.uniform(-0.5, 0.5, 32), rng.uniform(-0.5, 0.5, 32)
    P = np.tile(bike.p, (32, 1))
    out, st = np.empty_like(S), np.zeros(32, np.int64)
    rk4_step_batch(S, Ts, Tr, P, DEFAULT_DT, DEFAULT_SUBSTEPS, 1.5, SINGULAR_EPS, out, st)
    one = np.empty(10)
    for k in range(32):
        assert rk4_step(S[k], Ts[k], Tr[k], bike.p, DEFAULT_DT, DEFAULT_SUBSTEPS, 1.5,
                        SINGULAR_EPS, one) == st[k]
        np.testing.assert_array_equal(one, out[k])


def test_rk4_reports_capsize_and_keeps_last_state():
    bike = CPABicycle()
    s = bike.upright_state(10.0, alpha=0.49, alpha_dot=2.0)
    out = np.empty(10)
    st = rk4_step(s, 0.0, 0.0, bike.p, 0.1, 10, 0.5, SINGULAR_EPS, out)
    assert st == Status.CAPSIZE
    assert 0.5 < abs(out[4]) < 0.8 and np.all(np.isfinite(out))


def test_rk4_reports_nonfinite_input():
    bike = CPABicycle()
    out = np.empty(10)
    s = bike.upright_state(50.0)
    assert rk4_step(s, np.nan, 0.0, bike.p, 0.02, 4, 1.5, SINGULAR_EPS, out) == Status.NONFINITE
    np.testing.assert_array_equal(out, s)


def test_simulate_validates_and_reports_reason():
    bike = CPABicycle()
    with pytest.raises(ValueError, match="t_end"):
        simulate(bike, bike.upright_state(50.0), -1.0)
    with pytest.raises(ValueError, match="roll"):
        simulate(bike, bike.upright_state(50.0, alpha=2.0), 1.0)
    res = simulate(bike, bike.upright_state(30.0, alpha=0.2), 10.0)
    assert res.reason in ("capsize", "singular") and res.t_end < 10.0
