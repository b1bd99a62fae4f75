"""Contact forces of the ground on the wheels (derive.contact_force_expressions, the generated
``contact_forces`` kernels and ``CPABicycle.contact_forces``), checked against Newton-Euler of
the whole bicycle, which knows nothing of multipliers: the sum of the contact forces is
M a_G - M g and their moment about the mass centre G is dH_G/dt.

The reference kinematics here are written afresh from the model's description (frames and
points as in the thesis, section 3.1; the sphere's spin about the front frame's y axis relative
to its camber frame, whose x axis stays horizontal) in sympy, and a_G and dH_G/dt are their
time derivatives of (v_G, H_G), written symbolically in (q, qdot), by complex step along
(qdot, qddot), exact to round-off: qdot is the state derivative,
the free accelerations come from it too, and the second derivatives of x, y, theta, chi_f (the
dependent velocities' rates) are directional derivatives of the state derivative along itself,
by an eighth-order central difference (truncation ~ (h |f'|)^8, round-off ~ 1e-16 / h).
"""

import functools
import math

import numpy as np
import pytest

from cpa_gym import BicycleParameters, CPABicycle
from cpa_gym.model import _kernel, _kernel_casadi
from cpa_gym.model import _kernel_lanes as KL
from cpa_gym.params import KERNEL_PARAMETERS

sympy = pytest.importorskip("sympy")
from sympy.physics import mechanics as me  # noqa: E402

AXES = ("consistent", "appendix")


def _bodies(p, q, t, Z):
    """The four bodies of the sympy reference, written afresh from the thesis's frames:
    (rear-plane frame A, rear wheel frame, the sphere's angular velocity, the front frame's
    y axis, the rear hub, the sphere centre, ((mass, centre, frame, inertia, angular
    velocity) per body))."""
    x, y, th, chf, al, ps, ch = q

    def rot(axis, a):
        """Active rotation by a about the unit vector axis (Rodrigues)."""
        k = sympy.Matrix(axis)
        K = sympy.Matrix([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return sympy.eye(3) + sympy.sin(a) * K + (1 - sympy.cos(a)) * K * K

    # Frames as matrices whose columns are the body axes in inertial components.
    Hd = rot((0, 0, 1), th)
    A = rot(Hd[:, 0], -al) * Hd  # roll about the heading, left positive
    B = rot(A[:, 1], -p["phi"]) * A  # rear frame, pitched
    S = rot(A[:, 1], -p["lam"]) * A  # steering frame before steer
    D = rot(S[:, 2], ps) * S  # front frame, steered about S.z
    Wr = rot(A[:, 1], ch) * A  # rear wheel spin

    def omega(Rm):
        W = Rm.diff(t) * Rm.T
        return sympy.Matrix([W[2, 1], W[0, 2], W[1, 0]])

    jD = D[:, 1]
    xs = jD.cross(Z)
    xs = xs / sympy.sqrt(xs.dot(xs))  # camber frame: horizontal x, y = jD
    SF = sympy.Matrix.hstack(xs, jD, xs.cross(jD))
    w_sph = omega(SF) + chf.diff(t) * jD

    Ap = sympy.Matrix([x, y, 0])
    Bh = Ap + p["r"] * Z + p["R"] * A[:, 2]  # rear hub
    G2 = Bh + p["l2"] * B[:, 0]
    H3 = Bh + p["ws"] * S[:, 0] + p["l3"] * D[:, 0] + p["h3"] * D[:, 2]
    E = Ap + p["r"] * Z + p["w"] * A[:, 0]

    def tensor(pre):
        c = [p[pre + k] for k in ("xx", "xy", "xz", "xy", "yy", "yz", "xz", "yz", "zz")]
        return sympy.Matrix(3, 3, c)

    bodies = (
        (p["m1"], Bh, Wr, sympy.diag(p["I1x"], p["I1y"], p["I1x"]), omega(Wr)),
        (p["m2"], G2, B, tensor("I2"), omega(B)),
        (p["m3"], H3, D, tensor("I3"), omega(D)),
        (p["m4"], E, sympy.eye(3), p["I4"] * sympy.eye(3), w_sph),
    )
    return A, Wr, w_sph, jD, Bh, E, bodies


@functools.cache
def _reference():
    """Lambdified functions of (q, qdot, p): G, v_G, H_G, the front contact point, and for
    the rear wheel and the front sphere (angular momentum about its centre, its spin axis,
    its centre) stacked."""
    t = me.dynamicsymbols._t
    names = KERNEL_PARAMETERS  # the kernel parameter vector's order
    p = dict(zip(names, sympy.symbols(names, real=True), strict=False))
    q = me.dynamicsymbols("x y theta chi_f alpha psi chi")
    Z = sympy.Matrix([0, 0, 1])
    A, Wr, w_sph, jD, Bh, E, bodies = _bodies(p, q, t, Z)
    M = sum(b[0] for b in bodies)
    G = sum((b[0] * b[1] for b in bodies), sympy.zeros(3, 1)) / M
    vG = G.diff(t)
    HG = sympy.zeros(3, 1)
    for m, r, Rm, Ib, w in bodies:
        HG += m * (r - G).cross(r.diff(t)) + Rm * Ib * Rm.T * w
    qs = sympy.symbols("q0:7", real=True)
    qd = sympy.symbols("qd0:7", real=True)
    sub = {qi.diff(t): b for qi, b in zip(q, qd, strict=False)}

    def lam(e):
        e = me.msubs(e, sub).xreplace(dict(zip(q, qs, strict=False)))
        return sympy.lambdify((qs, qd, list(p.values())), e, modules="numpy", cse=True)

    Hw = Wr * bodies[0][3] * Wr.T * bodies[0][4]
    G2 = bodies[1][1]  # the rear frame's mass centre, where a push acts
    return (
        lam(G),
        lam(vG),
        lam(HG),
        lam(E - p["r"] * Z),
        lam(sympy.Matrix.vstack(Hw, A[:, 1], Bh)),
        lam(sympy.Matrix.vstack(p["I4"] * w_sph, jD, E)),
        lam(sympy.Matrix.vstack(G2, G2.diff(t))),
        lam(sympy.Matrix.vstack(A[:, 0], A[:, 1], A[:, 2], bodies[1][4])),
    )


def _rate(fn, q, qd, qdd, pv, h=1e-30):
    """d/dt fn(q, qdot) along the motion: complex step along (qdot, qddot), exact to
    round-off (the functions are analytic; no differences are taken)."""
    z = np.asarray(fn(q + 1j * h * qd, qd + 1j * h * qdd, pv), complex).ravel()
    return z.imag / h


def _qddot(bike, s, Ts, Tr, h=2e-3, push=0.0):
    """(qdot, qddot) along the exact motion: the dependent velocities' rates by an eighth-order
    central difference of the state derivative along itself."""
    f = bike.state_derivative(s, Ts, Tr, push)
    c = (4 / 5, -1 / 5, 4 / 105, -1 / 280)
    d = np.zeros(10)
    for k, ck in enumerate(c, start=1):
        d += ck * (
            bike.state_derivative(s + k * h * f, Ts, Tr, push)
            - bike.state_derivative(s - k * h * f, Ts, Tr, push)
        )
    d /= h
    qdd = np.concatenate([d[:4], f[7:10]])
    return f[:7], qdd


def _bicycles():
    out = [(BicycleParameters.thesis(), a) for a in AXES]
    out += [(BicycleParameters.sample(seed, spread=0.25), AXES[seed % 2]) for seed in range(6)]
    return out


def _random_state(rng, bike):
    while True:
        s = np.zeros(10)
        s[0:4] = rng.uniform(-3, 3, 4)
        s[4:6] = rng.uniform(-0.9, 0.9, 2)
        s[6] = rng.uniform(-3, 3)
        s[7:9] = rng.uniform(-4, 4, 2)
        s[9] = rng.uniform(-120, 120)
        if bike.constraint_margin(s) > 0.2:
            return s


def _random_cases(rng, per_bicycle, max_push=0.0):
    """(bicycle, state, Ts, Tr, push): ``per_bicycle`` random states and torques on each of
    ``_bicycles`` with a random steer damping, pushes uniform in +-``max_push`` N."""
    for params, axis in _bicycles():
        bike = CPABicycle(params.replace(steer_damping=float(rng.uniform(0, 0.3))), axis)
        for _ in range(per_bicycle):
            s = _random_state(rng, bike)
            Ts, Tr = rng.uniform(-3, 3, 2)
            yield bike, s, Ts, Tr, float(rng.uniform(-max_push, max_push))


def _newton_euler(bike, s, Ts, Tr, push=0.0):
    """(sum F, M a_G - M g, sum (P_i - G) x F_i, dH_G/dt, force scale, moment scale); the
    external forces F include a lateral ``push`` (N) at the rear frame's mass centre."""
    fG, fvG, fH, fPf = _reference()[:4]
    F = bike.contact_forces(s, Ts, Tr, push)
    qd, qdd = _qddot(bike, s, Ts, Tr, push=push)
    pv = list(bike.p)
    q = s[:7]
    G = np.asarray(fG(q, qd, pv), float).ravel()
    aG = _rate(fvG, q, qd, qdd, pv)
    dH = _rate(fH, q, qd, qdd, pv)
    Pf = np.asarray(fPf(q, qd, pv), float).ravel()
    Pr = np.array([s[0], s[1], 0.0])
    M, g = bike.params.total_mass, bike.params.gravity
    rhs_F = M * aG + M * g * np.array([0.0, 0.0, 1.0])
    mom = np.cross(Pr - G, F[0]) + np.cross(Pf - G, F[1])
    f_scale = M * (np.linalg.norm(aG) + g)
    m_scale = np.linalg.norm(Pr - G) * np.linalg.norm(F[0]) + np.linalg.norm(
        Pf - G
    ) * np.linalg.norm(F[1])
    total = F.sum(axis=0)
    if push != 0.0:  # perpendicular to the heading, to its left, at the rear frame's centre
        Fp = push * np.array([-math.sin(s[2]), math.cos(s[2]), 0.0])
        G2 = np.asarray(_reference()[6](q, qd, pv), float).ravel()[:3]
        total = total + Fp
        mom = mom + np.cross(G2 - G, Fp)
        m_scale += np.linalg.norm(G2 - G) * abs(push)
        f_scale += abs(push)
    return total, rhs_F, mom, dH, f_scale, m_scale


@pytest.mark.slow(minutes=2)
def test_force_and_moment_balance_of_the_whole_bicycle():
    """Sum F = M a_G - M g and sum (P_i - G) x F_i = dH_G/dt on random states and torques, both
    steering axes, drawn bicycles with steer damping, to 1e-9 of the terms' scale."""
    rng = np.random.default_rng(7)
    worst_f = worst_m = 0.0
    for params, axis in _bicycles():
        params = params.replace(steer_damping=float(rng.uniform(0, 0.3)))
        bike = CPABicycle(params, steer_axis=axis)
        for _ in range(4):
            s = _random_state(rng, bike)
            Ts, Tr = rng.uniform(-3, 3, 2)
            sF, rF, mom, dH, fs, ms = _newton_euler(bike, s, Ts, Tr)
            worst_f = max(worst_f, np.max(np.abs(sF - rF)) / fs)
            worst_m = max(worst_m, np.max(np.abs(mom - dH)) / ms)
    print(f"worst relative residual: force {worst_f:.2e}, moment {worst_m:.2e}")
    assert worst_f < 1e-9
    assert worst_m < 1e-9


def test_the_balance_sees_a_wrong_force():
    """The check can fail: a contact force off by 1e-6 of the weight breaks it."""
    bike = CPABicycle()
    s = bike.upright_state(50.0, alpha=0.2, psi=0.1, alpha_dot=0.5)
    sF, rF, mom, dH, fs, ms = _newton_euler(bike, s, 0.3, 0.1)
    M, g = bike.params.total_mass, bike.params.gravity
    assert np.max(np.abs(sF - rF)) / fs < 1e-9
    assert np.max(np.abs(sF + [1e-6 * M * g, 0, 0] - rF)) / fs > 1e-8


def test_wheel_spin_balances():
    """Each wheel on its own: its bearing transmits no moment about its spin axis other than
    the drive torque (rear: Tr about the axle y_A; front sphere: none about y_D), and gravity
    and the bearing force act at its centre, so the moment of the contact force about the
    centre, along the spin axis, is the rate of the wheel's angular momentum along it. With
    the whole-bicycle balance (5 independent equations) this fixes all six components, in
    particular how the longitudinal force is shared between the wheels."""
    fw, fs = _reference()[4:6]
    rng = np.random.default_rng(11)
    worst = 0.0
    for params, axis in _bicycles():
        bike = CPABicycle(params.replace(steer_damping=0.2), steer_axis=axis)
        for _ in range(3):
            s = _random_state(rng, bike)
            Ts, Tr = rng.uniform(-3, 3, 2)
            F = bike.contact_forces(s, Ts, Tr)
            qd, qdd = _qddot(bike, s, Ts, Tr)
            pv, q = list(bike.p), s[:7]
            Pr = np.array([s[0], s[1], 0.0])
            Pf = np.asarray(_reference()[3](q, qd, pv), float).ravel()
            for fn, P, Fi, drive in ((fw, Pr, F[0], Tr), (fs, Pf, F[1], 0.0)):
                dH = _rate(fn, q, qd, qdd, pv)[:3]
                val = np.asarray(fn(q, qd, pv), float).ravel()
                axis_, centre = val[3:6], val[6:9]
                lhs = axis_ @ np.cross(P - centre, Fi) + drive
                scale = np.linalg.norm(P - centre) * np.linalg.norm(Fi) + abs(drive)
                worst = max(worst, abs(lhs - axis_ @ dH) / scale)
    print(f"worst relative residual of the wheels' spin balance {worst:.2e}")
    assert worst < 1e-9


def _static_normals(params):
    """Rear and front normal forces of a bicycle standing upright: statics of a beam on two
    supports, the mass centre x_G ahead of the rear contact from the parameters' geometry
    (rear wheel at the rear contact, front sphere at the front contact)."""
    M, g, w = params.total_mass, params.gravity, params.wheelbase
    xG = (
        params.m_rear_frame * params.x_rear_frame
        + params.m_front_frame * params.x_front_frame
        + params.m_front_wheel * w
    ) / M
    return M * g * (w - xG) / w, M * g * xG / w


@pytest.mark.parametrize("axis", AXES)
def test_standing_upright_at_rest(axis):
    for params in [BicycleParameters.thesis()] + [BicycleParameters.sample(k) for k in range(4)]:
        bike = CPABicycle(params, steer_axis=axis)
        s = np.zeros(10)
        s[0:4] = (1.0, -2.0, 0.7, 0.3)  # position, heading, spins do not matter
        F = bike.contact_forces(s)
        Nr, Nf = _static_normals(params)
        assert F[0, 2] == pytest.approx(Nr, rel=1e-13)
        assert F[1, 2] == pytest.approx(Nf, rel=1e-13)
        assert np.max(np.abs(F[:, :2])) < 1e-13 * params.total_mass * params.gravity


@pytest.mark.parametrize("axis", AXES)
def test_steady_turn_centripetal_force(axis):
    """In a steady turn the bicycle turns rigidly about the vertical through the turn centre
    C: the horizontal resultant points from G to C with magnitude M v_G^2 / rho_G, and the
    vertical resultant carries the weight."""
    from cpa_gym.analysis.turns import steady_turn, steady_turn_state

    bike = CPABicycle(steer_axis=axis)
    fG = _reference()[0]
    for chi_dot in (25.0, 40.0, 60.0):
        a0, p0 = steady_turn(bike, chi_dot)
        s = steady_turn_state(bike, chi_dot, a0, p0)
        s[2] = 0.4  # any heading
        xd, yd, thd, _ = bike.dependent_velocities(s)
        F = bike.contact_forces(s).sum(axis=0)
        qd = bike.state_derivative(s)[:7]
        G = np.asarray(fG(s[:7], qd, list(bike.p)), float).ravel()
        v = np.array([xd, yd, 0.0])
        C = np.array([s[0], s[1], 0.0]) + np.cross([0, 0, 1.0], v) / thd
        to_c = (C - G)[:2]
        rho = np.linalg.norm(to_c)
        M, g = bike.params.total_mass, bike.params.gravity
        vG = abs(thd) * rho
        assert abs(a0) > 1e-3
        assert np.linalg.norm(F[:2]) == pytest.approx(M * vG**2 / rho, rel=1e-9)
        cosang = F[:2] @ to_c / (np.linalg.norm(F[:2]) * rho)
        assert cosang == pytest.approx(1.0, abs=1e-12)
        assert F[2] == pytest.approx(M * g, rel=1e-10)


def _kernel_cases(rng, n=200):
    out = []
    for params, axis in _bicycles():
        p = params.numeric_vector(axis)
        for _ in range(n // 8):
            al, ps = rng.uniform(-1, 1, 2)
            ad, pd, cd = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-150, 150)
            acc = rng.uniform(-50, 50, 3)
            out.append(
                ((math.sin(al), math.cos(al), math.sin(ps), math.cos(ps), ad, pd, cd, *acc), p)
            )
    return out


def test_generated_forms_agree():
    """Scalar kernel, lane kernels (bit for bit, shared and per-lane parameters) and the
    CasADi form on floats (m = math; to 1e-13 of the forces' scale)."""
    rng = np.random.default_rng(3)
    cases = _kernel_cases(rng)
    n = len(cases)
    X = np.zeros((12, n))
    P = np.zeros((KL.N_PARAMS, n))
    ref = np.zeros((6, n))
    for i, (args, p) in enumerate(cases):
        X[[0, 1, 2, 3, 4, 5, 6, 9, 10, 11], i] = args
        X[7:9, i] = rng.uniform(-9, 9, 2)  # torques: not read
        P[:, i] = p
        ref[:, i] = _kernel.contact_forces(*args, p)
        cas = _kernel_casadi.contact_forces(*args, p, math)
        scale = np.max(np.abs(ref[:, i]))
        assert np.max(np.abs(np.array(cas) - ref[:, i])) <= 1e-13 * scale
    out = np.full((6, n), np.nan)
    KL.contact_forces_lanes(X, P, out)
    assert np.array_equal(out.view(np.uint64), ref.view(np.uint64))
    p0 = cases[0][1]
    k = [i for i, (_, p) in enumerate(cases) if np.array_equal(p, p0)]
    out = np.full((6, len(k)), np.nan)
    KL.contact_forces_lanes_shared(np.ascontiguousarray(X[:, k]), p0, out)
    assert np.array_equal(out.view(np.uint64), ref[:, k].view(np.uint64))


@pytest.mark.parametrize("axis", AXES)
def test_casadi_model_contact_forces(axis):
    """casadi_model.contact_forces on floats and on SX symbols equals CPABicycle's."""
    casadi = pytest.importorskip("casadi")
    from cpa_gym.model import casadi_model as cm

    rng = np.random.default_rng(5)
    bike = CPABicycle(BicycleParameters.sample(2), steer_axis=axis)
    x, T = casadi.SX.sym("x", 10), casadi.SX.sym("T", 2)
    fn = casadi.Function(
        "F", [x, T], [casadi.vertcat(*cm.contact_forces(x, T[0], T[1], bike.p, casadi))]
    )
    for _ in range(10):
        s = _random_state(rng, bike)
        Ts, Tr = rng.uniform(-3, 3, 2)
        ref = bike.contact_forces(s, Ts, Tr).ravel()
        tol = 1e-12 * np.max(np.abs(ref))
        assert np.max(np.abs(np.array(cm.contact_forces(s, Ts, Tr, bike.p)) - ref)) <= tol
        assert np.max(np.abs(np.array(fn(s, [Ts, Tr])).ravel() - ref)) <= tol


def test_refuses_states_outside_the_domain():
    bike = CPABicycle()
    s = bike.upright_state(40.0)
    with pytest.raises(ValueError, match="outside"):
        bike.contact_forces(bike.upright_state(40.0, alpha=math.pi / 2))
    s[8] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        bike.contact_forces(s)
    with pytest.raises(ValueError, match="steer_torque"):
        bike.contact_forces(bike.upright_state(40.0), steer_torque=np.inf)
    # the singular configuration: a_hat -> 0 with a large steer
    lam = bike.params.caster
    al = 0.5
    ps = math.atan2(math.cos(al), math.sin(lam) * math.sin(al))
    with pytest.raises(ValueError, match="singularity"):
        bike.contact_forces(bike.upright_state(40.0, alpha=al, psi=ps))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["contact_forces_lanes", "contact_forces_lanes_shared"])
def test_contact_lane_loops_vectorise(name):
    """The compiled loops do packed double-precision arithmetic (as in test_kernel_lanes.py:
    compiled afresh, since numba does not show the machine code of cached functions)."""
    import re

    from numba import njit

    fn = njit(error_model="numpy")(getattr(KL, name).py_func)
    n = 16
    params = (
        np.full(KL.N_PARAMS, 0.5) if name.endswith("_shared") else np.full((KL.N_PARAMS, n), 0.5)
    )
    fn(np.full((12, n), 0.5), params, np.empty((6, n)))
    asm = fn.inspect_asm(fn.signatures[0])
    packed = len(re.findall(r"\bv?(mul|add|sub|div)pd\b", asm))
    assert packed > 0, f"{name}: the lane loop did not vectorise (no packed double arithmetic)"
