"""Symbolic derivation of the CPA bicycle's equations of motion (development time only).

Run ``python -m cpa_gym.model.derive`` to regenerate ``cpa_gym/model/_kernel.py`` (the
scalar kernel), ``cpa_gym/model/_kernel_lanes.py`` (the same expressions as loops over lanes)
and ``cpa_gym/model/_kernel_casadi.py`` (the same expressions again, as plain Python over a
math namespace, for CasADi); ``python -m cpa_gym.model.derive --check`` exits non-zero if a
committed file differs.

Route (Lagrange-d'Alembert in Maggi's form, from first principles):

1. Rotation matrices of thesis section 3.1.1 (alias convention: rows are the body axes in
   the inertial frame), body positions built along the kinematic chain, velocities by the
   chain rule and angular velocities from ``[w]x = -dR/dt R^T``.
2. The four no-slip conditions: the material point of each wheel at its contact has zero
   velocity (torus: contact ``-R k_A - r Z`` from the hub; sphere: ``-r Z`` from its centre).
   They are linear in the velocities and give ``qdot = S(q) u`` for the free speeds
   ``u = (alpha_dot, psi_dot, chi_dot)``.
3. The unconstrained kinetic energy ``T(q, qdot)`` of the four bodies with full inertia
   tensors, and the potential ``V(q)``. With momenta ``p = dT/dqdot`` evaluated on the
   constraint, ``S^T (dp/dt - dT/dq + dV/dq - Q) = 0`` gives ``M(q) udot = f(q, u)``.
4. The Lagrangian is invariant under the planar motion group and the wheel spins, so
   everything is written in the heading frame: the rear contact's velocity enters as the
   quasi-velocities (v_f, v_l), the yaw rate as theta_d, and the Euler-Lagrange residuals of
   x, y, theta take their SE(2) form (see ``equations``). The result depends on
   (alpha, psi, u) only and is emitted in (sin alpha, cos alpha, sin psi, cos psi, u), common
   subexpressions eliminated. (The torus is axisymmetric, so its spin angle chi is set to 0
   after differentiating.)

The front sphere's spin angle chi_f is the thesis's: the sphere's angular velocity is that
of the camber frame S_F (y axis = the front frame's y axis, x axis horizontal) plus
chi_f_dot about that y axis (thesis: R_Er = R_yE(chi_f) R~2(-alpha~) R~1(theta~)).
"""

from __future__ import annotations

import argparse
import sys

import sympy as sp

from . import codegen
from .codegen import KERNEL_PATH
from .symbols import (
    ACC,
    NU,
    P,
    Tr,
    Ts,
    U,
    al,
    ald,
    c_p,
    ca,
    chi,
    chid,
    chifd,
    ps,
    psd,
    s_p,
    sa,
    thd,
    vf,
    vl,
)

# --------------------------------------------------------------------------- kinematics
# The Lagrangian is invariant under rigid motions of the ground plane, so everything is
# written in the heading frame (theta = 0): the rear contact moves with (v_f, v_l), the
# forward and lateral components of (x_d, y_d), and the yaw rate theta_d rotates the whole
# bicycle about the vertical. This keeps theta out of every expression.


def _rz(a):
    return sp.Matrix([[sp.cos(a), sp.sin(a), 0], [-sp.sin(a), sp.cos(a), 0], [0, 0, 1]])


def _rx_neg(a):  # thesis R2(-alpha): rotation by -alpha about x (alias)
    return sp.Matrix([[1, 0, 0], [0, sp.cos(a), -sp.sin(a)], [0, sp.sin(a), sp.cos(a)]])


def _ry(a):  # alias rotation by +a about y (thesis Ay1)
    return sp.Matrix([[sp.cos(a), 0, -sp.sin(a)], [0, 1, 0], [sp.sin(a), 0, sp.cos(a)]])


def _ry_neg(a):  # thesis R3(-mu), Aym, Aye
    return _ry(-a)


def _axes(Rm):
    """Body axes (i, j, k) in inertial components: the rows of an alias rotation matrix."""
    return [Rm[i, :].T for i in range(3)]


def _shape_rate(expr):
    """Time derivative of an expression in the shape (alpha, psi, chi) along the motion."""
    return sp.diff(expr, al) * ald + sp.diff(expr, ps) * psd + sp.diff(expr, chi) * chid


def _omega_body(Rm):
    """Angular velocity in body components of R = Rm Rz(theta), at theta = 0:
    [w]x = -dR/dt R^T gives w = w(Rm) + theta_d Rm Z."""
    W = -(Rm.applyfunc(_shape_rate) * Rm.T)
    return sp.Matrix([W[2, 1], W[0, 2], W[1, 0]]) + thd * Rm * Zhat


def _point_velocity(rho):
    """Velocity (heading-frame components) of the point A' + rho(alpha, psi, chi)."""
    return sp.Matrix([vf, vl, 0]) + rho.applyfunc(_shape_rate) + (thd * Zhat).cross(rho)


def _tensor(pre):
    g = lambda k: P[pre + k]  # noqa: E731
    return sp.Matrix(
        [[g("xx"), g("xy"), g("xz")], [g("xy"), g("yy"), g("yz")], [g("xz"), g("yz"), g("zz")]]
    )


Zhat = sp.Matrix([0, 0, 1])


def kinematics():
    """Frames, points (relative to the rear contact A') and angular velocities of the four
    bodies, in heading-frame components."""
    lam, phi = P["lam"], P["phi"]
    R_A = _rx_neg(al)  # rear plane (roll; yaw is factored out)
    R_B = _ry_neg(phi) * R_A  # rear frame, pitched by phi
    R_Br = _ry(chi) * R_A  # rear wheel
    R_3 = _ry_neg(lam) * R_A  # steering frame before steer
    R_D = _rz(ps) * R_3  # front frame
    iA, jA, kA = _axes(R_A)
    iB, _, _ = _axes(R_B)
    i3, _, k3 = _axes(R_3)
    iD, jD, kD = _axes(R_D)

    B = P["r"] * Zhat + P["R"] * kA  # rear hub
    G = B + P["l2"] * iB  # rear-frame mass centre
    pivot = B + P["ws"] * i3  # a point of the steering axis
    H = pivot + P["l3"] * iD + P["h3"] * kD  # front-frame mass centre
    E = P["r"] * Zhat + P["w"] * iA  # sphere centre, at height r

    # The torus is axisymmetric about its axle, so its angular velocity (inertial
    # components) and kinetic energy do not depend on chi: evaluate them at chi = 0.
    w_rw = (R_Br.T * _omega_body(R_Br)).subs(chi, 0)  # inertial (heading-frame) components
    R_Br = R_Br.subs(chi, 0)
    w_rf = R_B.T * _omega_body(R_B)
    w_ff = R_D.T * _omega_body(R_D)
    # Sphere: the camber frame S_F shares y = jD and has a horizontal x axis, so
    # w_SF = w_ff + c jD with w_SF . (jD - (jD.Z) Z) = 0; the spin chi_f is about jD.
    jD_h = jD - jD[2] * Zhat
    c = -(w_ff.dot(jD_h)) / (1 - jD[2] ** 2)
    w_sph = w_ff + (c + chifd) * jD
    return dict(
        R_A=R_A,
        R_B=R_B,
        R_Br=R_Br,
        R_D=R_D,
        iA=iA,
        jA=jA,
        kA=kA,
        i3=i3,
        k3=k3,
        iD=iD,
        jD=jD,
        kD=kD,
        B=B,
        G=G,
        pivot=pivot,
        H=H,
        E=E,
        w_rw=w_rw,
        w_rf=w_rf,
        w_ff=w_ff,
        w_sph=w_sph,
    )


def _cramer2(a, b):
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return ((b[0] * a[1, 1] - a[0, 1] * b[1]) / det, (a[0, 0] * b[1] - b[0] * a[1, 0]) / det)


def slip_velocities(K):
    """Velocity of the material point of each wheel at its contact (must vanish)."""
    rear = _point_velocity(K["B"]) + K["w_rw"].cross(-P["R"] * K["kA"] - P["r"] * Zhat)
    front = _point_velocity(K["E"]) + K["w_sph"].cross(-P["r"] * Zhat)
    return rear, front


def constraints(K):
    """Solve the four horizontal no-slip conditions for (v_f, v_l, theta_d, chi_f_d).

    The rear pair involves only (v_f, v_l) (tests/test_derivation.py checks this and that
    the vertical components vanish identically), so the two 2x2 blocks are solved in turn
    by Cramer's rule."""
    rear, front = slip_velocities(K)
    eqs = [rear[0], rear[1], front[0], front[1]]
    dep = (vf, vl, thd, chifd)
    A = sp.Matrix([[sp.diff(e, d) for d in dep] for e in eqs])
    b = -sp.Matrix([e.xreplace({d: 0 for d in dep}) for e in eqs])
    sol = dict(zip((vf, vl), _cramer2(A[:2, :2], b[:2, 0]), strict=False))
    b_front = b[2:, 0] - A[2:, :2] * sp.Matrix([sol[vf], sol[vl]])
    sol.update(zip((thd, chifd), _cramer2(A[2:, 2:], b_front), strict=False))
    return sol, dict(A=A, b=b, rear=rear, front=front)


def energies(K):
    """Unconstrained kinetic energy T(shape, body velocities) and potential V(shape)."""

    def trans(m, pt):
        v = _point_velocity(pt)
        return m * v.dot(v) / 2

    def rot(Rm, w_inertial, Itens):
        wb = Rm * w_inertial
        return (wb.T * Itens * wb)[0, 0] / 2

    I1 = sp.diag(P["I1x"], P["I1y"], P["I1x"])
    T = (
        trans(P["m1"], K["B"])
        + rot(K["R_Br"], K["w_rw"], I1)
        + trans(P["m2"], K["G"])
        + rot(K["R_B"], K["w_rf"], _tensor("I2"))
        + trans(P["m3"], K["H"])
        + rot(K["R_D"], K["w_ff"], _tensor("I3"))
        + trans(P["m4"], K["E"])
        + P["I4"] * K["w_sph"].dot(K["w_sph"]) / 2
    )
    V = P["g"] * (
        P["m1"] * K["B"][2] + P["m2"] * K["G"][2] + P["m3"] * K["H"][2] + P["m4"] * K["E"][2]
    )
    return T, V


def equations():
    """Lagrange-d'Alembert (Maggi) equations M(alpha, psi) udot = f(alpha, psi, u).

    With body momenta p_k = dT/dnu_k evaluated on the constraint, the Euler-Lagrange
    residuals in the heading frame are (translation and yaw of SE(2) as quasi-velocities):
        v_f: dp_f/dt - theta_d p_l          v_l: dp_l/dt + theta_d p_f
        theta: dp_th/dt - (p_f v_l - p_l v_f)
        chi_f: dp_chif/dt   alpha, psi: dp/dt - dT/dq + dV/dq - Q   chi: dp_chi/dt - Q_chi
    and the equations are S^T residual = 0 with nu = S(alpha, psi) u."""
    K = kinematics()
    sol, _ = constraints(K)
    T, V = energies(K)
    on_c = lambda e: e.xreplace(sol)  # noqa: E731
    nu_c = [on_c(v) for v in NU]
    S = sp.Matrix([[sp.diff(v, uk) for uk in U] for v in nu_c])

    p = [on_c(sp.diff(T, v)) for v in NU]
    pf, pl = p[0], p[1]
    vf_c, vl_c, thd_c = nu_c[0], nu_c[1], nu_c[2]
    pdot_free = [_shape_rate(pk) for pk in p]  # dp/dq . qdot (p depends on alpha, psi)
    dp_du = sp.Matrix([[sp.diff(pk, uk) for uk in U] for pk in p])
    dTdq = {al: on_c(sp.diff(T, al)), ps: on_c(sp.diff(T, ps))}
    resid = [
        pdot_free[0] - thd_c * pl,
        pdot_free[1] + thd_c * pf,
        pdot_free[2] - (pf * vl_c - pl * vf_c),
        pdot_free[3],
        pdot_free[4] - dTdq[al] + sp.diff(V, al),
        pdot_free[5] - dTdq[ps] + sp.diff(V, ps) - (Ts - P["nu"] * psd),
        pdot_free[6] - Tr,
    ]
    M = S.T * dp_du
    f = -(S.T * sp.Matrix(resid))
    return dict(
        M=M, f=f, sol=sol, T=on_c(T), T_free=T, V=V, K=K, S=S, resid=resid, dp_du=dp_du, nu_c=nu_c
    )


# --------------------------------------------------------------------------- contact forces
# Accelerations (alpha_dd, psi_dd, chi_dd): inputs of the contact forces, which are linear in
# them (the kernel's mass_forcing and its solve give them).


def _rate_with_acc(e):
    """Time derivative along the motion of an expression in (alpha, psi, u): the shape rates
    and the accelerations ACC."""
    return _shape_rate(e) + sum(sp.diff(e, uk) * a for uk, a in zip(U, ACC, strict=False))


def contact_force_expressions(eq=None):
    """The force of the ground on each wheel at its contact point, in heading-frame components
    (x forward along the heading, y left, z up), as functions of (alpha, psi, u, ACC).

    Tangential components: the multipliers of the four horizontal no-slip conditions. Every
    Euler-Lagrange residual of the seven body velocities (``equations``' residuals with the
    accelerations put in: dp/dt = dp/dq qdot + dp/du udot) equals the generalised constraint
    force A^T lambda, where A is the Jacobian of the contact points' material velocities
    (heading-frame components) in the body velocities, so lambda is the contact force itself.
    The four dependent-velocity rows (v_f, v_l, theta_d, chi_f_d) give lambda through
    A_dep^T, which is block triangular (the rear conditions involve v_f and v_l only).
    The vertical components of the material velocities vanish identically in these seven
    velocities, so the normal forces do no virtual work there (tests/test_derivation.py).

    Normal components: the CPA coordinates have eliminated the height and the pitch of the
    whole bicycle. Put back as two more holonomic coordinates, a vertical lift z of the whole
    bicycle and a rigid rotation beta of it about the heading frame's y axis through the rear
    contact A' (both zero along the motion), their constraints are the vertical velocities of
    the material contact points: z moves both contacts up at zdot, beta moves the front
    contact (w, 0, 0) at (0, 0, -w beta_dot) and the rear contact not at all, and neither
    moves a contact horizontally, so the tangential multipliers do not enter. Internal torques
    (Ts, Tr, steer damping) do no work in a rigid motion of the whole bicycle. The equations
    of z and beta, in Kane's form (generalised inertia force of the bodies' mass-centre
    accelerations a_i and rates of angular momentum dH_i/dt, partial velocities Z and
    Y x rho_i, partial angular velocities 0 and Y), are
        F_rz + F_fz = sum m_i (a_iz + g),
        -w F_fz = Y . sum (rho_i x m_i a_i + dH_i/dt) - g sum m_i rho_ix,
    rho_i being the mass centres relative to A' (a fixed point at this instant)."""
    eq = eq or equations()
    lam_r, lam_f = _tangential_forces(eq)
    fz_r, fz_f = _normal_forces(eq)
    return [lam_r[0], lam_r[1], fz_r, lam_f[0], lam_f[1], fz_f]


def _tangential_forces(eq):
    """(rear, front) horizontal contact forces: the no-slip multipliers (see
    ``contact_force_expressions``)."""
    _, info = constraints(eq["K"])
    A = info["A"]
    # Full residuals with the accelerations: resid = A^T lambda.
    res = [
        eq["resid"][k] + sum(eq["dp_du"][k, j] * ACC[j] for j in range(3)) for k in range(len(NU))
    ]
    lam_f = _cramer2(A[2:, 2:].T, sp.Matrix(res[2:4]))
    A_fr = A[2:, :2]
    b_r = sp.Matrix(res[0:2]) - A_fr.T * sp.Matrix(lam_f)
    return _cramer2(A[:2, :2].T, b_r), lam_f


def _normal_forces(eq):
    """(rear, front) normal contact forces: the Kane equations of the whole bicycle's lift and
    pitch about the rear contact (see ``contact_force_expressions``)."""
    K, sol = eq["K"], eq["sol"]
    on_c = lambda e: e.xreplace(sol)  # noqa: E731
    thd_c = eq["nu_c"][2]
    Yhat = sp.Matrix([0, 1, 0])
    I1 = sp.diag(P["I1x"], P["I1y"], P["I1x"])
    bodies = (
        (P["m1"], K["B"], K["R_Br"], I1, K["w_rw"]),
        (P["m2"], K["G"], K["R_B"], _tensor("I2"), K["w_rf"]),
        (P["m3"], K["H"], K["R_D"], _tensor("I3"), K["w_ff"]),
        (P["m4"], K["E"], sp.eye(3), P["I4"] * sp.eye(3), K["w_sph"]),
    )
    fz_sum, moment_y = 0, 0
    for m, rho, Rm, Ib, w in bodies:
        v = on_c(_point_velocity(rho))
        a = v.applyfunc(_rate_with_acc) + (thd_c * Zhat).cross(v)
        H = on_c(Rm.T * Ib * Rm * w)  # heading-frame components, about rho
        dH = H.applyfunc(_rate_with_acc) + (thd_c * Zhat).cross(H)
        fz_sum += m * (a[2] + P["g"])
        moment_y += Yhat.dot(rho.cross(m * a) + dH) - P["g"] * m * rho[0]
    fz_f = -moment_y / P["w"]
    return fz_sum - fz_f, fz_f


# --------------------------------------------------------------------------- pushes


def push_expressions(eq=None):
    """A horizontal force on the rear frame at its mass centre G, perpendicular to the
    heading (the heading frame's y axis, positive to the left), per newton: its generalised
    force on the three equations of motion and its own share of the contact forces, as
    functions of the shape (alpha, psi) alone.

    Its generalised force on the body velocities nu is Q_nu = d(v_G . Y)/d nu (v_G in the body
    velocities, before the constraints), so the equations M udot = f gain S^T Q_nu (the
    partial velocities of G in the free speeds u: power F Y . v_G). The Euler-Lagrange
    residuals of nu become resid - F Q_nu = A^T lambda, so the tangential multipliers gain
    F times the solution of A^T lambda = -Q_nu (``_tangential_forces``' two triangular 2x2
    solves). The normal forces gain nothing: the push is horizontal, so it does no work in
    the lift z (partial velocity Z) nor in the pitch beta about Y (partial velocity
    Y x rho_G, perpendicular to Y). Returns [Q_alpha, Q_psi, Q_chi, and the contact share
    Frx, Fry, Frz, Ffx, Ffy, Ffz per newton]."""
    eq = eq or equations()
    v_G = _point_velocity(eq["K"]["G"])
    Q_nu = sp.Matrix([sp.diff(v_G[1], v) for v in NU])
    assert all(not (e.free_symbols & set(NU)) for e in Q_nu), "Q_nu depends on velocities"
    Q_u = eq["S"].T * Q_nu
    A = constraints(eq["K"])[1]["A"]
    lam_f = _cramer2(A[2:, 2:].T, -Q_nu[2:4, 0])
    b_r = -Q_nu[0:2, 0] - A[2:, :2].T * sp.Matrix(lam_f)
    lam_r = _cramer2(A[:2, :2].T, b_r)
    zero = sp.Integer(0)
    return [*Q_u, lam_r[0], lam_r[1], zero, lam_f[0], lam_f[1], zero]


# --------------------------------------------------------------------------- sensors


def imu_expressions(eq=None):
    """What an inertial measurement unit fixed to the rear frame at its mass centre G reads,
    in the axes of the rear wheel's plane (x forward, horizontal when upright; y to the left
    along the axle; z up in the plane; a level mounting on the frame, which is that plane
    pitched by the constant phi): the rear frame's angular velocity (gyro, rad/s) and the
    specific force a_G - g, g = (0, 0, -g) (accelerometer, m/s^2), as functions of
    (alpha, psi, u, ACC). a_G is G's acceleration in the heading frame, which turns at
    theta_d: dv/dt of its components plus theta_d Z x v, as ``_normal_forces`` takes it.
    Rows of R_A are the plane's axes in heading-frame components, so R_A w are the gyro's
    components. Returns [wx, wy, wz, fx, fy, fz]."""
    eq = eq or equations()
    K, sol = eq["K"], eq["sol"]
    on_c = lambda e: e.xreplace(sol)  # noqa: E731
    v = on_c(_point_velocity(K["G"]))
    a = v.applyfunc(_rate_with_acc) + (eq["nu_c"][2] * Zhat).cross(v)
    gyro = K["R_A"] * on_c(K["w_rf"])
    accel = K["R_A"] * (a + P["g"] * Zhat)
    return [*gyro, *accel]


# --------------------------------------------------------------------------- code generation


def _trig_to_symbols(e):
    return e.subs({sp.sin(al): sa, sp.cos(al): ca, sp.sin(ps): s_p, sp.cos(ps): c_p})


def kernel_expressions(eq=None):
    """The expressions the kernel evaluates."""
    eq = eq or equations()
    M, f, sol = eq["M"], eq["f"], eq["sol"]
    t = _trig_to_symbols
    return {
        "mass": [t(M[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))],
        "forcing": [t(f[i]) for i in range(3)],
        # Dependent velocities; (v_f, v_l) is the rear contact's velocity in the heading frame.
        "dependent": [t(sol[thd]), t(sol[chifd]), t(sol[vf]), t(sol[vl])],
        "energy": [t(eq["T"] + eq["V"])],
        # Ground force on the rear and front wheel at its contact, heading-frame components.
        "contact": [t(e) for e in contact_force_expressions(eq)],
        # A lateral push on the rear frame at its mass centre, per newton (push_expressions).
        "push": [t(e) for e in push_expressions(eq)],
        # An IMU on the rear frame at its mass centre (imu_expressions).
        "imu": [t(e) for e in imu_expressions(eq)],
    }


def generate_sources(exprs=None) -> dict:
    """``codegen.generate_sources`` of ``exprs`` (default: the derivation's
    ``kernel_expressions``): {path: source} of the three generated kernel files."""
    return codegen.generate_sources(exprs or kernel_expressions())


def generate_source(exprs=None) -> str:
    """The scalar kernel's source (``generate_sources`` gives all three files)."""
    return generate_sources(exprs)[KERNEL_PATH]


def main(argv=None):
    """Write the generated kernels (``--check``: compare instead); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--check",
        action="store_true",
        help="do not write; exit 1 if a committed kernel file differs",
    )
    args = ap.parse_args(argv)
    sources = generate_sources()
    if args.check:
        status = 0
        for path, src in sources.items():
            same = path.exists() and path.read_text() == src
            print(
                f"{path.name} matches the derivation"
                if same
                else f"{path.name} DIFFERS from the derivation"
            )
            status |= not same
        return status
    for path, src in sources.items():
        path.write_text(src)
    # numba's on-disk cache of a function is keyed on its own source file only, so the
    # compiled callers of the kernel (model, integrator, envs) would keep the old code.
    stale = list(KERNEL_PATH.parents[1].rglob("*.nb[ic]"))
    for f in stale:
        f.unlink()
    print(f"wrote {', '.join(str(p) for p in sources)}; removed {len(stale)} numba cache files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
