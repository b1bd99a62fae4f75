"""The dynamics core against independent computations: Kane's method, the thesis's
constraint coefficients, energy conservation, symmetry and the published numbers."""

import cmath
import math

import numpy as np
import pytest
from scipy.optimize import root

from cpa_gym import STATE_NAMES, BicycleParameters, CPABicycle, simulate
from cpa_gym.model.second_route import second_route_theta_dot, second_route_udot

AXES = ["consistent", "appendix"]


def random_states(rng, n, chi_max=150.0):
    s = np.zeros((n, 10))
    s[:, 0:4] = rng.uniform(-5, 5, (n, 4))
    s[:, 6] = rng.uniform(-5, 5, n)
    s[:, 4] = rng.uniform(-1, 1, n)
    s[:, 5] = rng.uniform(-1, 1, n)
    s[:, 7:9] = rng.uniform(-3, 3, (n, 2))
    s[:, 9] = rng.uniform(-chi_max, chi_max, n)
    return s


@pytest.mark.parametrize("axis", AXES)
def test_kane_route_agrees(axis):
    """>= 200 random states with damping and torques: max relative difference <= 1e-9."""
    params = BicycleParameters.thesis(steer_damping=0.25)
    bike = CPABicycle(params, axis)
    rng = np.random.default_rng(1)
    worst, n = 0.0, 0
    for s in random_states(rng, 400):
        if bike.constraint_margin(s) < 0.05:
            continue
        Ts, Tr = rng.uniform(-2, 2, 2)
        ours = bike.state_derivative(s, Ts, Tr)
        kane = second_route_udot(params, axis, s, Ts, Tr)
        worst = max(worst, np.max(np.abs(ours[7:] - kane) / np.maximum(np.abs(kane), 1e-3)))
        th = second_route_theta_dot(params, axis, s)
        worst = max(worst, abs(ours[2] - th) / max(abs(th), 1e-3))
        n += 1
    assert n >= 200
    assert worst <= 1e-9


def thesis_coefficients(p, alpha, psi):
    """Eqs. 3.15-3.16 as printed: m, p, g, h, l hat."""
    lam, w, R, r = p.caster, p.wheelbase, p.R, p.r
    ca, sa, cp, sp = math.cos(alpha), math.sin(alpha), math.cos(psi), math.sin(psi)
    a = w * (ca * cp - math.sin(lam) * sa * sp)
    d = (R + r * ca) * (ca * cp - sa * math.sin(lam) * sp)
    cos2 = 1 - (ca * math.sin(lam) * sp + sa * cp) ** 2
    m_hat = (R + r * ca) * math.cos(lam) * sp / a
    p_hat = r * (ca * math.sin(lam) * cp - sa * sp) / a
    g_hat = (d + w * m_hat * math.cos(lam) * sp) / (r * cos2)
    h_hat = math.cos(lam) * sp / cos2
    l_hat = w / cos2 * (ca * math.sin(lam) * cp - sa * sp) / a * math.cos(lam) * sp
    return m_hat, p_hat, g_hat, h_hat, l_hat


@pytest.mark.parametrize("axis", AXES)
def test_constraint_coefficients_equal_thesis(axis):
    p = BicycleParameters.thesis()
    bike = CPABicycle(p, axis)
    rng = np.random.default_rng(2)
    for _ in range(200):
        al, ps = rng.uniform(-1, 1, 2)
        base = bike.upright_state(0.0, alpha=al, psi=ps, theta=rng.uniform(-3, 3))

        def dep(ad, pd, cd, base=base):
            s = base.copy()
            s[7:] = ad, pd, cd
            return bike.dependent_velocities(s)

        m_hat, p_hat, g_hat, h_hat, l_hat = thesis_coefficients(p, al, ps)
        # theta_dot = chi_dot m + psi_dot p ; chi_f_dot = chi_dot g + alpha_dot h + psi_dot l
        np.testing.assert_allclose(dep(0, 0, 1)[2:], [m_hat, g_hat], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dep(1, 0, 0)[2:], [0.0, h_hat], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dep(0, 1, 0)[2:], [p_hat, l_hat], rtol=1e-12, atol=1e-12)


def test_rear_contact_velocity_eq_3_9():
    bike = CPABicycle()
    p = bike.params
    s = bike.upright_state(50.0, alpha=0.3, psi=0.2, theta=0.7, alpha_dot=0.4)
    xd, yd = bike.dependent_velocities(s)[:2]
    th = s[2]
    assert xd == pytest.approx(
        -p.r * 0.4 * math.sin(th) + (p.R + p.r * math.cos(0.3)) * 50 * math.cos(th)
    )
    assert yd == pytest.approx(
        p.r * 0.4 * math.cos(th) + (p.R + p.r * math.cos(0.3)) * 50 * math.sin(th)
    )


@pytest.mark.parametrize("axis", AXES)
def test_energy_conserved(axis):
    """Nu = 0, no torque, alpha = 10 deg, psi = -5 deg, chi_dot = 70, 10 s of DOP853."""
    bike = CPABicycle(None, axis)
    s0 = bike.upright_state(70.0, alpha=math.radians(10), psi=math.radians(-5))
    res = simulate(bike, s0, 10.0, rtol=1e-12, atol=1e-12, t_eval=np.linspace(0, 10, 201))
    assert res.reason == "time_limit"
    E = np.array([bike.energy(s) for s in res.states])
    assert np.max(np.abs(E - E[0])) / E[0] <= 1e-10


def energy_rate(bike, s, f, h=1e-30):
    """dE/dt = grad E . f by complex-step differentiation of the generated energy
    expression (exact to rounding: no finite-difference cancellation)."""
    from cpa_gym.model import _kernel

    z = s + 1j * h * f
    E = _kernel.energy.py_func(
        cmath.sin(z[4]), cmath.cos(z[4]), cmath.sin(z[5]), cmath.cos(z[5]), z[7], z[8], z[9], bike.p
    )[0]
    return E.imag / h


@pytest.mark.parametrize("axis", AXES)
def test_power_balance(axis):
    """dE/dt along the flow equals T_s psi_dot + T_r chi_dot - nu psi_dot^2."""
    bike = CPABicycle(BicycleParameters.thesis(steer_damping=0.3), axis)
    rng = np.random.default_rng(3)
    n = 0
    for s in random_states(rng, 80, chi_max=100):
        if bike.constraint_margin(s) < 0.05:
            continue
        Ts, Tr = rng.uniform(-2, 2, 2)
        dEdt = energy_rate(bike, s, bike.state_derivative(s, Ts, Tr))
        power = Ts * s[8] + Tr * s[9] - 0.3 * s[8] ** 2
        scale = abs(Ts * s[8]) + abs(Tr * s[9]) + 0.3 * s[8] ** 2
        assert abs(dEdt - power) <= 1e-9 * scale, (dEdt, power)
        n += 1
    assert n > 30
    # Without inputs or damping, energy is a first integral at every state.
    bike0 = CPABicycle(None, axis)
    for s in random_states(rng, 20, chi_max=100):
        if bike0.constraint_margin(s) > 0.05:
            e = bike0.energy(s)
            assert abs(energy_rate(bike0, s, bike0.state_derivative(s))) <= 1e-12 * e


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("chi_dot", [0.0, 1e-3, 10.0, 65.0, 150.0, -40.0])
def test_upright_straight_running_is_an_equilibrium(axis, chi_dot):
    bike = CPABicycle(None, axis)
    d = bike.state_derivative(bike.upright_state(chi_dot, theta=0.4, x=1.0, chi=2.0))
    assert np.all(np.isfinite(d))
    np.testing.assert_array_equal(d[[2, 4, 5]], 0.0)
    assert np.max(np.abs(d[7:])) < 1e-12
    p = bike.params
    assert d[3] == pytest.approx((p.R + p.r) / p.r * chi_dot)  # thesis: chi_f_dot = (R+r)/r chi0


@pytest.mark.parametrize("axis", AXES)
def test_mirror_symmetry(axis):
    bike = CPABicycle(None, axis)
    rng = np.random.default_rng(4)
    for s in random_states(rng, 50):
        if bike.constraint_margin(s) < 0.05:
            continue
        m = s.copy()
        m[[4, 5, 7, 8]] *= -1
        Ts = rng.uniform(-1, 1)
        d, dm = bike.state_derivative(s, Ts, 0.3), bike.state_derivative(m, -Ts, 0.3)
        np.testing.assert_allclose(dm[7:], d[7:] * [-1, -1, 1], rtol=1e-11, atol=1e-11)
        assert dm[2] == pytest.approx(-d[2], rel=1e-12, abs=1e-12)


def steady_turn(bike, chi0, guess=(0.5, 0.5)):
    def F(x):
        return bike.state_derivative(bike.upright_state(chi0, alpha=x[0], psi=x[1]))[7:9]

    sol = root(F, guess, tol=1e-13)
    assert np.max(np.abs(F(sol.x))) < 1e-10, sol.message
    return sol.x


def test_appendix_reproduces_published_steady_turns():
    bike = CPABicycle(None, "appendix")
    a65, p65 = steady_turn(bike, 65.0)
    assert round(a65, 6) == 0.380725 and round(p65, 6) == 0.199096
    a70, p70 = steady_turn(bike, 70.0)
    # The thesis prints 0.2928 and 0.1299 (four decimals, truncated).
    assert abs(a70 - 0.2928) < 1e-4 and abs(p70 - 0.1299) < 1e-4
    # A steady turn keeps chi_dot constant too (eq. 4.7 holds).
    d = bike.state_derivative(bike.upright_state(65.0, alpha=a65, psi=p65))
    assert abs(d[9]) < 1e-10


def test_consistent_variant_turns_differ_from_appendix():
    """The pivot shift of R sin(lambda) changes the dynamics, not just the bookkeeping."""
    a_c, p_c = steady_turn(CPABicycle(None, "consistent"), 65.0)
    assert abs(a_c - 0.380725) > 1e-2


def roll_peaks(res, t0, t1):
    sel = (res.t >= t0) & (res.t <= t1)
    return np.max(np.abs(res.alpha[sel]))


@pytest.fixture(scope="module")
def chapter5():
    bike = CPABicycle(None, "consistent")

    def run(chi_dot, t_end=40.0):
        s0 = bike.upright_state(chi_dot, alpha=math.radians(10), psi=math.radians(-5))
        return simulate(bike, s0, t_end, t_eval=np.linspace(0, t_end, int(t_end * 100) + 1))

    return run


def test_chapter5_stable_at_70(chapter5):
    res = chapter5(70.0)
    assert res.reason == "time_limit"
    assert roll_peaks(res, 30, 40) < 0.5 * roll_peaks(res, 10, 20)
    assert roll_peaks(res, 30, 40) < 0.5 * math.radians(10)


def test_chapter5_limit_cycle_at_65(chapter5):
    res = chapter5(65.0)
    assert res.reason == "time_limit"
    late, later = roll_peaks(res, 20, 30), roll_peaks(res, 30, 40)
    assert later > 0.1  # does not decay towards upright
    assert abs(later / late - 1) < 0.02  # a settled oscillation: neither grows nor decays
    assert later < 0.5


def test_chapter5_capsizes_at_55(chapter5):
    res = chapter5(55.0, t_end=5.0)
    assert res.reason in ("capsize", "singular") and res.t_end < 5.0


def test_geometry_claim_pivot_offset():
    """The appendix pivot B + w cos(lambda) x3 misses the sphere centre E by R sin(lambda);
    the consistent pivot puts E on the steering axis. Checked on the symbolic kinematics."""
    pytest.importorskip("sympy")
    from cpa_gym.model import derive, symbols

    K = derive.kinematics()
    p = BicycleParameters.thesis()
    rng = np.random.default_rng(5)
    for axis, expected in (("consistent", 0.0), ("appendix", p.R * math.sin(p.caster))):
        vals = {
            symbols.P[n]: v
            for n, v in zip(symbols.PARAMETERS, p.numeric_vector(axis), strict=False)
        }
        for _ in range(3):
            vals[symbols.al], vals[symbols.ps] = rng.uniform(-1, 1, 2)
            E = np.array(K["E"].evalf(subs=vals), dtype=float).ravel()
            piv = np.array(K["pivot"].evalf(subs=vals), dtype=float).ravel()
            k = np.array(K["kD"].evalf(subs=vals), dtype=float).ravel()
            dist = np.linalg.norm(np.cross(E - piv, k))
            assert dist == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    "bad,msg",
    [
        ({"alpha": math.pi / 2}, "roll"),
        ({"alpha": -2.0}, "roll"),
        ({"psi": float("nan")}, "psi"),
        ({"chi_dot": float("inf")}, "chi_dot"),
    ],
)
def test_out_of_domain_states_raise(bad, msg):
    bike = CPABicycle()
    s = bike.upright_state(50.0)
    for k, v in bad.items():
        s[STATE_NAMES.index(k)] = v
    with pytest.raises(ValueError, match=msg):
        bike.state_derivative(s)


def test_singular_state_raises():
    bike = CPABicycle()
    lam = bike.params.caster
    # a_hat = 0: cos(alpha) cos(psi) = sin(lambda) sin(alpha) sin(psi)
    alpha = 1.2
    psi = math.atan(math.cos(alpha) / (math.sin(lam) * math.sin(alpha)))
    s = bike.upright_state(30.0, alpha=alpha, psi=psi)
    assert abs(bike.a_hat(s)) < 1e-12
    with pytest.raises(ValueError, match="singular"):
        bike.state_derivative(s)
    with pytest.raises(ValueError, match="singular"):
        bike.energy(s)


def test_bad_shapes_and_torques():
    bike = CPABicycle()
    with pytest.raises(ValueError, match="shape"):
        bike.state_derivative(np.zeros(9))
    with pytest.raises(ValueError, match="steer_torque"):
        bike.state_derivative(np.zeros(10), steer_torque=float("nan"))
    with pytest.raises(TypeError, match="wheel_torque"):
        bike.state_derivative(np.zeros(10), wheel_torque="x")
    with pytest.raises(ValueError, match="steer_axis"):
        CPABicycle(None, "middle")
    with pytest.raises(TypeError, match="params"):
        CPABicycle(params=3)
    with pytest.raises(ValueError, match=r"states\[1\]"):
        bike.state_derivative_batch([np.zeros(10), np.full(10, np.nan)])


def test_batch_equals_single():
    bike = CPABicycle()
    rng = np.random.default_rng(6)
    S = random_states(rng, 64)
    S = S[[bike.constraint_margin(s) > 0.05 for s in S]]
    Ts = rng.uniform(-1, 1, len(S))
    D = bike.state_derivative_batch(S, Ts, 0.2)
    for k in range(len(S)):
        np.testing.assert_array_equal(D[k], bike.state_derivative(S[k], Ts[k], 0.2))


def test_forward_speed_and_front_contact():
    bike = CPABicycle()
    s = bike.upright_state(70.0, theta=0.5)
    assert bike.forward_speed(s) == pytest.approx(0.06 * 70)
    np.testing.assert_allclose(bike.front_contact(s), [0.75 * math.cos(0.5), 0.75 * math.sin(0.5)])
    assert bike.constraint_margin(s) == 1.0
