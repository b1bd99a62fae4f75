"""``mpc-rt``, the real-time-iteration MPC: its prediction against the numba model, its
condensed sensitivities against finite differences, the NLP optimum as its fixed point, its
rides, and its refusals. Its time per step is a benchmark (benchmarks/bench_mpc_rt.py), not
a test."""

import math

import numpy as np
import pytest

pytest.importorskip("casadi")

from cpa_gym import CPABicycle  # noqa: E402
from cpa_gym_agents.policies.mpc_rt import MARGIN_BACKOFF, RealTimeMPC, rk4_steps  # noqa: E402
from cpa_gym_agents.policies.registry import BASELINES, make_baseline  # noqa: E402
from cpa_gym_agents.tasks import make_env  # noqa: E402

BIKE = CPABicycle()


def _policy(**kw):
    return RealTimeMPC(BIKE, 1.0, 0.5, 0.02, math.radians(45.0), 0.25, **kw)


def _ride(x):
    """The full state (10,) of ride state x (6: roll, steer, rates, chi_dot, heading)."""
    s = BIKE.upright_state(x[4], alpha=x[0], psi=x[1], alpha_dot=x[2])
    s[8], s[2] = x[3], x[5]
    return s


def _rk4_numba(x, u, h):
    """One RK4 step of the ride state and heading with the numba model's state derivative."""

    def f(z):
        d = BIKE.state_derivative(_ride(z), u[0], u[1])
        return np.array([d[4], d[5], d[7], d[8], d[9], d[2]])

    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_prediction_steps_are_rk4_steps_of_the_numba_model():
    """The compiled CasADi step (accelerations and yaw rate of the generated kernels) equals
    an RK4 step built on ``CPABicycle.state_derivative``, heading included."""
    rng = np.random.default_rng(0)
    N, h = 5, 0.04
    X = np.column_stack(
        [
            rng.uniform(-0.4, 0.4, N),
            rng.uniform(-0.5, 0.5, N),
            rng.uniform(-1, 1, N),
            rng.uniform(-2, 2, N),
            rng.uniform(8, 60, N),
            rng.uniform(-1, 1, N),
        ]
    )
    U = np.column_stack([rng.uniform(-1, 1, N), rng.uniform(-0.5, 0.5, N)])
    F, _ = rk4_steps(X, U, BIKE.p, h)
    for k in range(N):
        ref = _rk4_numba(X[k], U[k], h)
        assert np.allclose(F[k], ref, rtol=1e-11, atol=1e-11), (k, F[k] - ref)


def test_condensed_sensitivities_are_the_derivatives_of_the_prediction():
    """Nodes on a simulated trajectory have no defects: the linearised prediction is the
    trajectory itself, and G is its derivative in the torques (central differences)."""
    pol = _policy(horizon_steps=8)
    R, r = pol.rim
    x0 = np.array([0.15, 0.05, 0.2, -0.1, 1.2 / (R + r), 0.1])
    U = np.random.default_rng(1).uniform(-0.2, 0.2, (8, 2))

    def simulate(U):
        X = [x0]
        for k in range(8):
            X.append(_rk4_numba(X[-1], U[k], pol.h))
        return np.array(X)

    X = simulate(U)
    Xc, G = pol.linearise(x0, X, U)
    assert np.allclose(Xc, X[1:], rtol=1e-11, atol=1e-11)
    eps = 1e-6
    fd = np.zeros_like(G)
    for j in range(16):
        d = np.zeros(16)
        d[j] = eps
        up, dn = simulate(U + d.reshape(8, 2)), simulate(U - d.reshape(8, 2))
        fd[:, j] = ((up[1:] - dn[1:]) / (2 * eps)).ravel()
    assert np.abs(G - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())
    assert np.abs(G).max() > 1e-2  # the torques do move the nodes


def test_the_nlp_optimum_is_a_fixed_point_of_the_sqp_step():
    """From IPOPT's solution of the same prediction (no constraint active), one more SQP
    step changes the plan by less than IPOPT's tolerance allows: the QP's stationarity at
    dU = 0 is the NLP's."""
    pol = _policy(start_iterations=200)
    R, r = pol.rim
    x0 = np.array([math.radians(3.0), 0.0, 0.0, 0.0, 1.2 / (R + r), 0.02])
    x_ref = np.array([0.0, 0.0, 0.0, 0.0, 1.2 / (R + r), 0.0])
    X, U = pol.cold_start(x0, x_ref)
    assert pol.failures == 0
    X2, U2, ok = pol._qp_step(x0, X, U, x_ref)
    assert ok
    assert np.abs(U2 - U).max() < 1e-4, np.abs(U2 - U).max()
    # and a plan near the optimum moves towards it (Gauss-Newton: linearly)
    X3, U3, ok = pol._qp_step(x0, X, U + 0.01, x_ref)
    assert ok and np.abs(U3 - U).max() < 0.5 * 0.01


@pytest.mark.slow
def test_mpc_rt_catches_a_lean_and_turns_to_its_heading():
    """From 12 deg at 0.8 m/s with the heading commanded 20 deg away, on the registered
    full-range task: upright, at speed and on the heading over the last 2 s of 10 s."""
    env = make_env("CPABicycleFullRange-v1", {})
    pol = make_baseline("mpc-rt", env)
    opts = {"alpha": math.radians(12.0), "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0}
    opts["target_speed"] = 0.8
    _, info = env.reset(seed=5, options=opts)
    obs, info = env.reset(
        seed=5, options={**opts, "target_heading": info["heading"] + math.radians(20.0)}
    )
    rolls, errors = [], []
    for t in range(500):
        a, _ = pol.predict(obs, episode_start=np.array([t == 0]))
        obs, _, term, trunc, info = env.step(a)
        assert not term, info.get("reason")
        rolls.append(info["state"][4])
        errors.append(info["heading_error"])
    assert math.degrees(np.sqrt(np.mean(np.square(rolls[-100:])))) < 2.0
    assert math.degrees(np.sqrt(np.mean(np.square(errors[-100:])))) < 5.0
    assert pol.solves == 500 and len(pol.step_times) == 500 and pol.failures == 0


def test_friction_rows_are_the_numba_contact_forces_and_their_derivatives():
    """On a simulated trajectory (no defects) the QP's friction block at both ends of step k
    with its torques k is each wheel's cone (mu^2 N^2 - H^2) / W^2 and normal force N / W of
    ``CPABicycle.contact_forces`` at nodes k and k + 1 (the numba kernel, not CasADi's), mu
    the road's less the back-off; its derivatives in the torques are those of the same
    numbers along the simulated trajectory (central differences)."""
    pol = _policy(horizon_steps=6, friction=0.8)
    R, r = pol.rim
    x0 = np.array([0.25, 0.1, -0.4, 0.3, 0.8 / (R + r), 0.1])
    U = np.random.default_rng(2).uniform(-0.6, 0.6, (6, 2))
    W = BIKE.params.total_mass * BIKE.params.gravity
    mu = 0.8 - pol.friction_backoff

    def simulate(U):
        X = [x0]
        for k in range(6):
            X.append(_rk4_numba(X[-1], U[k], pol.h))
        return np.array(X)

    def block(U):
        X = simulate(U)
        out = np.empty((4, 12))
        for k in range(12):  # the steps' starts, then their ends
            F = BIKE.contact_forces(_ride(X[k % 6 + k // 6]), U[k % 6, 0], U[k % 6, 1])
            out[:2, k] = (mu**2 * F[:, 2] ** 2 - F[:, 0] ** 2 - F[:, 1] ** 2) / W**2
            out[2:, k] = F[:, 2] / W
        return out

    X = simulate(U)
    Xc, G = pol.linearise(x0, X, U)
    g, D = pol.grip_rows(x0, Xc, G.reshape(6, 6, 12), U)
    ref = block(U)
    assert np.allclose(g, ref, rtol=1e-9, atol=1e-11), g - ref
    eps = 1e-6
    for j in range(12):
        d = np.zeros(12)
        d[j] = eps
        fd = (block(U + d.reshape(6, 2)) - block(U - d.reshape(6, 2))) / (2 * eps)
        assert np.abs(D[:, :, j].T - fd).max() < 1e-6 * max(1.0, np.abs(fd).max()), j
    assert np.abs(D).max() > 1e-2  # the torques do move the forces


@pytest.mark.slow
def test_mpc_rt_keeps_to_the_road_where_it_slips_without_its_friction_rows():
    """A +-20 deg start at 1.2 m/s on the dry road (mu = 0.8): with the friction block the
    ride ends upright, every step's demand within the road's coefficient; the same QP
    without it slips."""
    env = make_env("CPABicycleFullRange-v1", {"init_roll": math.radians(20.0), "friction": 0.8})
    ends = {}
    for friction in (None, 0.8):
        pol = make_baseline("mpc-rt", env, friction=friction)
        obs, _ = env.reset(seed=8000103, options={"target_speed": 1.2})
        demand = 0.0
        for t in range(500):
            a, _ = pol.predict(obs, episode_start=np.array([t == 0]))
            obs, _, term, trunc, info = env.step(a)
            demand = max(demand, float(np.max(info["friction_demand"])))
            if term or trunc:
                break
        ends[friction] = (info.get("reason"), abs(info["state"][4]), demand)
    assert ends[None][0] == "slip", ends
    reason, roll, demand = ends[0.8]
    assert reason == "time_limit" and roll < math.radians(1.0) and demand < 0.8, ends


def test_mpc_rt_is_a_baseline_and_refuses_what_it_cannot_model():
    assert "mpc-rt" in BASELINES
    dry = make_baseline("mpc-rt", make_env("CPABicycleFullRange-v1", {"friction": 0.8}))
    assert dry.friction == 0.8 and dry.starter.sh.friction == 0.8  # its cold start too
    assert make_baseline("mpc-rt", make_env("CPABicycleFullRange-v1", {})).friction is None
    for bad in ({"friction": float("inf")}, {"friction": 0.04}, {"friction_backoff": -0.1}):
        with pytest.raises(ValueError, match="friction"):
            _policy(**{"friction": 0.8, **bad})
    with pytest.raises(ValueError, match="horizon_steps"):
        _policy(horizon_steps=0)
    with pytest.raises(ValueError, match="prediction_dt"):
        _policy(prediction_dt=-0.1)
    for bad in (-0.01, 1.0, float("nan")):
        with pytest.raises(ValueError, match="margin_backoff"):
            _policy(margin_backoff=bad)
    env = make_env("CPABicycleFullRange-v1", {})
    assert make_baseline("mpc-rt", env, margin_backoff=0.03).margin_backoff == 0.03
    with pytest.raises(TypeError, match="takes no keywords"):
        make_baseline("passive", env, margin_backoff=0.03)
    with pytest.raises(TypeError, match="mpc-rt"):
        make_baseline("mpc-rt", env, nope=1)


@pytest.mark.slow
def test_mpc_rt_keeps_clear_of_the_margin_where_the_ceiling_recovers():
    """A start of the ceiling report that its optimiser recovers (0.56 m/s, 16.8 deg of
    lean): without the margin back-off the plan rides the constraint margin and the ride
    ends "singular" within 0.4 s; with it the bicycle is upright at the end."""
    env = make_env("CPABicycleFullRange-v1", {"init_roll": math.radians(20.0)})
    ends = {}
    for backoff in (0.0, MARGIN_BACKOFF):
        pol = make_baseline("mpc-rt", env, margin_backoff=backoff)
        obs, _ = env.reset(seed=8000022, options={"target_speed": 0.56})
        for t in range(500):
            a, _ = pol.predict(obs, episode_start=np.array([t == 0]))
            obs, _, term, trunc, info = env.step(a)
            if term or trunc:
                break
        ends[backoff] = (info.get("reason"), t, abs(info["state"][4]))
    assert ends[0.0][0] == "singular" and ends[0.0][1] < 20, ends
    reason, t, roll = ends[MARGIN_BACKOFF]
    assert reason == "time_limit" and roll < math.radians(1.0), ends
