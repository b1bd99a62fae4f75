import math

import numpy as np
import pytest

from cpa_gym import CPABicycle, simulate
from cpa_gym.integrate import (
    BLOCK,
    DEFAULT_DT,
    DEFAULT_METHOD,
    METHODS,
    erk_batch,
    erk_batch_threaded,
    step_states,
    tableau,
)
from cpa_gym.model.bicycle import SINGULAR_EPS, Status


def run_fixed(bike, s0, n, Ts=0.0, Tr=0.0, dt=DEFAULT_DT, method=DEFAULT_METHOD):
    s, traj = s0.copy(), [s0.copy()]
    for k in range(n):
        ts = Ts[k] if np.ndim(Ts) else Ts
        tr = Tr[k] if np.ndim(Tr) else Tr
        s, st = step_states(bike.p, s, ts, tr, dt, method, max_roll=1.5)
        assert st == Status.OK
        traj.append(s)
    return np.array(traj)


@pytest.mark.parametrize("axis", ["consistent", "appendix"])
def test_default_method_tracks_dop853(axis):
    """Default step, 2 s from the chapter-5 state at 70 rad/s: max |d alpha| <= 1e-6 rad."""
    bike = CPABicycle(None, axis)
    s0 = bike.upright_state(70.0, alpha=math.radians(10), psi=math.radians(-5))
    n = int(round(2.0 / DEFAULT_DT))
    t = np.arange(n + 1) * DEFAULT_DT
    ref = simulate(bike, s0, t[-1], t_eval=t, rtol=1e-12, atol=1e-12)
    traj = run_fixed(bike, s0, n)
    assert np.max(np.abs(traj[:, 4] - ref.states[:, 4])) <= 1e-6
    assert np.max(np.abs(traj[:, 5] - ref.states[:, 5])) <= 1e-6


def test_default_method_with_random_torques_is_within_1e_8_of_dop853():
    """The integrator's target: <= 1e-8 rad of roll over 2 s against DOP853 at
    rtol = atol = 1e-13 restarted at every control step (the torques jump there), with
    random torques |Ts| <= 1 N m, |Tr| <= 0.5 N m redrawn every step, at a low and a middle
    speed, until the reference leaves the env's limits."""
    bike = CPABicycle()
    rng = np.random.default_rng(3)
    worst = 0.0
    for chi in (15.0, 50.0):
        s0 = bike.upright_state(chi, alpha=math.radians(2), psi=math.radians(-2), alpha_dot=0.05)
        n = int(round(2.0 / DEFAULT_DT))
        Ts, Tr = rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n)
        ref, s = [s0], s0
        for k in range(n):
            r = simulate(
                bike, s, DEFAULT_DT, Ts[k], Tr[k], rtol=1e-13, atol=1e-13, capsize_roll=1.5
            )
            if r.reason != "time_limit" or abs(r.states[-1, 4]) > math.radians(45):
                break
            s = r.states[-1]
            ref.append(s)
        ref = np.array(ref)
        assert len(ref) > 20
        traj = run_fixed(bike, s0, len(ref) - 1, Ts, Tr)
        worst = max(worst, np.max(np.abs(traj[:, 4] - ref[:, 4])))
    assert worst <= 1e-8, worst


def test_default_method_with_torques_tracks_dop853():
    bike = CPABicycle()
    s0 = bike.upright_state(50.0, alpha=0.05)
    n = 50
    t = np.arange(n + 1) * DEFAULT_DT
    ref = simulate(
        bike, s0, t[-1], steer_torque=0.05, wheel_torque=0.2, t_eval=t, rtol=1e-12, atol=1e-12
    )
    traj = run_fixed(bike, s0, n, Ts=0.05, Tr=0.2)
    np.testing.assert_allclose(traj, ref.states, atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_rows_are_independent_of_batch_size_blocks_and_threads(method):
    """Row k of a batch is bitwise the same whether it is integrated alone, in a batch that
    spans several blocks (with a partial last block), or threaded."""
    bike = CPABicycle()
    rng = np.random.default_rng(0)
    n = 2 * BLOCK + 5
    S = np.zeros((n, 10))
    S[:, 2] = rng.uniform(-3, 3, n)
    S[:, 4:6] = rng.uniform(-0.4, 0.4, (n, 2))
    S[:, 7:9] = rng.uniform(-1, 1, (n, 2))
    S[:, 9] = rng.uniform(2, 100, n)
    T = np.stack([rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n)], axis=1)
    tb = tableau(method)
    out, st = np.empty_like(S), np.zeros(n, np.int64)
    erk_batch(S, T, bike.p, tb.A, tb.b, DEFAULT_DT, 2, 0.6, 0.25, out, st)
    assert {int(x) for x in st} >= {Status.OK}
    out_t, st_t = np.empty_like(S), np.zeros(n, np.int64)
    erk_batch_threaded(S, T, bike.p, tb.A, tb.b, DEFAULT_DT, 2, 0.6, 0.25, out_t, st_t)
    np.testing.assert_array_equal(out_t, out)
    np.testing.assert_array_equal(st_t, st)
    for k in range(0, n, 9):
        one, s1 = step_states(bike.p, S[k], T[k, 0], T[k, 1], DEFAULT_DT, method, 2, 0.6, 0.25)
        assert s1 == st[k]
        np.testing.assert_array_equal(one, out[k])


def test_fault_in_one_row_leaves_the_others_alone():
    bike = CPABicycle()
    S = np.tile(bike.upright_state(40.0, alpha=0.05), (5, 1))
    S[2, 4] = 0.58  # will pass max_roll = 0.6 within the step
    S[2, 7] = 3.0
    S[3, 5] = 1.4  # constraint margin below 0.25
    T = np.zeros((5, 2))
    T[4, 0] = np.nan
    out, st = step_states(bike.p, S, T[:, 0], T[:, 1], max_roll=0.6, min_margin=0.25)
    assert [Status(int(x)) for x in st] == [
        Status.OK,
        Status.OK,
        Status.CAPSIZE,
        Status.SINGULAR,
        Status.NONFINITE,
    ]
    np.testing.assert_array_equal(out[0], out[1])
    ok_alone, _ = step_states(bike.p, S[0], 0.0, 0.0, max_roll=0.6, min_margin=0.25)
    np.testing.assert_array_equal(out[0], ok_alone)
    np.testing.assert_array_equal(out[3], S[3])  # stopped before its first stage
    np.testing.assert_array_equal(out[4], S[4])


def test_reports_capsize_and_keeps_last_state():
    bike = CPABicycle()
    s = bike.upright_state(10.0, alpha=0.49, alpha_dot=2.0)
    out, st = step_states(bike.p, s, 0.0, 0.0, 0.1, "rk4", 10, 0.5, SINGULAR_EPS)
    assert st == Status.CAPSIZE
    assert 0.5 < abs(out[4]) < 0.8 and np.all(np.isfinite(out))


def test_reports_nonfinite_input():
    bike = CPABicycle()
    s = bike.upright_state(50.0)
    out, st = step_states(bike.p, s, np.nan, 0.0)
    assert st == Status.NONFINITE
    np.testing.assert_array_equal(out, s)


def test_unknown_method_is_named():
    with pytest.raises(ValueError, match="rk5"):
        tableau("rk5")
    with pytest.raises(TypeError, match="method"):
        tableau(4)


def test_simulate_validates_and_reports_reason():
    bike = CPABicycle()
    with pytest.raises(ValueError, match="t_end"):
        simulate(bike, bike.upright_state(50.0), -1.0)
    with pytest.raises(ValueError, match="roll"):
        simulate(bike, bike.upright_state(50.0, alpha=2.0), 1.0)
    res = simulate(bike, bike.upright_state(30.0, alpha=0.2), 10.0)
    assert res.reason in ("capsize", "singular") and res.t_end < 10.0
