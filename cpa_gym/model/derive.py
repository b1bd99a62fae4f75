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
import re
import sys
from pathlib import Path

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from ..params import KERNEL_PARAMETERS

KERNEL_PATH = Path(__file__).with_name("_kernel.py")

# Parameter symbols, in the order of the kernel's parameter vector.
# The parameter symbols, in the order of the kernel's parameter vector: defined by
# cpa_gym.params (the bottom layer), which fills the vector.
PARAMETERS = KERNEL_PARAMETERS
P = {n: sp.Symbol(n, real=True) for n in PARAMETERS}

al, ps, chi = sp.symbols("alpha psi chi", real=True)
thd, chifd, ald, psd, chid = sp.symbols("theta_d chi_f_d alpha_d psi_d chi_d", real=True)
Ts, Tr = sp.symbols("Ts Tr", real=True)
U = (ald, psd, chid)


# --------------------------------------------------------------------------- kinematics
# The Lagrangian is invariant under rigid motions of the ground plane, so everything is
# written in the heading frame (theta = 0): the rear contact moves with (v_f, v_l), the
# forward and lateral components of (x_d, y_d), and the yaw rate theta_d rotates the whole
# bicycle about the vertical. This keeps theta out of every expression.
vf, vl = sp.symbols("v_f v_l", real=True)
NU = (vf, vl, thd, chifd, ald, psd, chid)  # body velocities, in the order of Q_COORDS
SHAPE = (al, ps)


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
ACC = sp.symbols("alpha_dd psi_dd chi_dd", real=True)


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
    K, sol = eq["K"], eq["sol"]
    on_c = lambda e: e.xreplace(sol)  # noqa: E731
    _, info = constraints(K)
    A = info["A"]
    # Full residuals with the accelerations: resid = A^T lambda.
    res = [
        eq["resid"][k] + sum(eq["dp_du"][k, j] * ACC[j] for j in range(3)) for k in range(len(NU))
    ]
    lam_f = _cramer2(A[2:, 2:].T, sp.Matrix(res[2:4]))
    A_fr = A[2:, :2]
    b_r = sp.Matrix(res[0:2]) - A_fr.T * sp.Matrix(lam_f)
    lam_r = _cramer2(A[:2, :2].T, b_r)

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
    fz_r = fz_sum - fz_f
    return [lam_r[0], lam_r[1], fz_r, lam_f[0], lam_f[1], fz_f]


# --------------------------------------------------------------------------- code generation
sa, ca, s_p, c_p = sp.symbols("sa ca sp cp", real=True)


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
    }


HEADER = '''"""GENERATED by cpa_gym/model/derive.py -- do not edit by hand.

Regenerate with ``python -m cpa_gym.model.derive`` (sympy {sympy_version});
``python -m cpa_gym.model.derive --check`` verifies this file matches the derivation.

Inputs: sa, ca, sp, cp = sin/cos of roll alpha and steer psi; ad, pd, cd = alpha_dot,
psi_dot, chi_dot; Ts, Tr = steer and rear-wheel torques; p = parameter vector (PARAMETERS).
contact_forces takes the accelerations add, pdd, cdd = alpha_ddot, psi_ddot, chi_ddot
(mass_forcing solved) instead of the torques, which act between the bicycle's own bodies.
The linearisation about upright running (linear_upright) is not generated: it is taken
exactly from ``mass_forcing`` by complex-step differentiation in cpa_gym/analysis/linear.py.
"""
# flake8: noqa
import math

from numba import njit

PARAMETERS = {parameters!r}

'''


def _cse(exprs):
    return sp.cse(exprs, symbols=sp.numbered_symbols("x"))


def _used_parameters(exprs, repl):
    """(index, name) of the parameters the cse'd expressions use, in PARAMETERS order."""
    used = set().union(*(e.free_symbols for e in exprs))
    used |= {s for _, e in repl for s in e.free_symbols}
    return [(i, n) for i, n in enumerate(PARAMETERS) if P[n] in used]


def _emit(name, args, exprs, outputs, cse=None):
    repl, red = cse if cse is not None else _cse(exprs)
    printer = PythonCodePrinter({"standard": "python3"})
    lines = ["@njit(cache=True)", f"def {name}({', '.join(args)}, p):"]
    for i, n in _used_parameters(red, repl):
        lines.append(f"    {n} = p[{i}]")
    for s, e in repl:
        lines.append(f"    {s} = {printer.doprint(e)}")
    for o, e in zip(outputs, red, strict=False):
        lines.append(f"    {o} = {printer.doprint(e)}")
    lines.append(f"    return {', '.join(outputs)}" + ("," if len(outputs) == 1 else ""))
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------- lane-vectorised kernels
# The same cse'd expressions as the scalar kernel, printed as the body of a loop over lanes
# (structure of arrays), so that LLVM vectorises the loop across lanes. Every line prints as
# in the scalar kernel, so each lane does the scalar kernel's floating-point operations in
# the same order (bit-identical results; tests/test_kernel_lanes.py checks it), except:
#  * x**(-n), n >= 2, prints as (1.0/(x*x)) or (1.0/x**n): numba evaluates x**(-n) as
#    1.0/(1.0*x**n), x**n by repeated squaring, so this is the same number, but it keeps a
#    zero check in x**(-n) (a branch that stops vectorisation) even with error_model="numpy";
#  * the functions compile with error_model="numpy" (division by zero gives inf/nan instead
#    of raising, so the loop body has no branches);
#  * each scalar function's cse symbols get their own prefix (x, y, z; renamed in the printed
#    text, because renaming the sympy symbols could reorder the printed terms).
# No fastmath: contracting a*b + c into an FMA changes the last bit.
#
# Each function writes few output rows: LLVM vectorises the loop only after checking at run
# time that the rows written overlap neither each other nor the rows read, and gives up
# beyond 128 such checks (rows written x rows read + pairs of rows written). accel_lanes
# with per-lane parameters writes 3 rows and reads 9 + 30: 3 * 39 + 3 = 120 checks. So the
# accelerations and the dependent velocities are two functions (one loop writing all 7
# rows would need 7 * 39 + 21 = 294 and run scalar; with shared parameters it reads 9 rows,
# 7 * 9 + 21 = 84, and derivative_lanes_shared does both in one loop).
# tests/test_kernel_lanes.py checks that every lane function vectorises.

LANES_PATH = Path(__file__).with_name("_kernel_lanes.py")

#: Rows of the lane kernels' input X: float64 (9, n); the kernels without torques read rows 0-6.
LANE_INPUTS = ("sa", "ca", "sp", "cp", "ad", "pd", "cd", "Ts", "Tr")
#: Rows of the outputs of ``accel_lanes``, ``dependent_lanes`` and ``derivative_lanes_shared``.
LANE_ACCEL = ("alpha_dd", "psi_dd", "chi_dd")
LANE_DEPENDENT = ("theta_d", "chi_f_d", "v_fwd", "v_lat")
LANE_DERIVATIVE = LANE_ACCEL + LANE_DEPENDENT

_MASS = ("M00", "M01", "M02", "M11", "M12", "M22", "f0", "f1", "f2")
#: Outputs of ``contact_forces``: the ground's force on the rear (r) and front (f) wheel at
#: its contact, heading-frame components (x forward along the heading, y left, z up), N.
CONTACT = ("Frx", "Fry", "Frz", "Ffx", "Ffy", "Ffz")
#: Inputs of ``contact_forces`` after the trigonometric ones: the rates and the accelerations.
CONTACT_ARGS = ("ad", "pd", "cd", "add", "pdd", "cdd")
#: Rows of the contact lane kernels' input X: float64 (12, n), LANE_INPUTS then LANE_ACCEL
#: (accel_lanes' output), so one X serves both; the torque rows 7, 8 are not read.
LANE_CONTACT_INPUTS = LANE_INPUTS + ("add", "pdd", "cdd")
LANE_CONTACT = CONTACT

# The symmetric 3x3 cofactor solve of bicycle.state_derivative_into, operation for operation.
_SOLVE = """\
c00 = M11 * M22 - M12 * M12
c01 = M02 * M12 - M01 * M22
c02 = M01 * M12 - M02 * M11
c11 = M00 * M22 - M02 * M02
c12 = M01 * M02 - M00 * M12
c22 = M00 * M11 - M01 * M01
det = M00 * c00 + M01 * c01 + M02 * c02
alpha_dd = (c00 * f0 + c01 * f1 + c02 * f2) / det
psi_dd = (c01 * f0 + c11 * f1 + c12 * f2) / det
chi_dd = (c02 * f0 + c12 * f1 + c22 * f2) / det""".splitlines()


class _LanePrinter(PythonCodePrinter):
    """PythonCodePrinter, with negative integer powers printed without numba's zero check."""

    def _print_Pow(self, expr, rational=False):
        b, e = expr.base, expr.exp
        if e.is_Integer and e < -1 and not rational:
            if e == -2 and b.is_Symbol:
                x = self._print(b)
                return f"(1.0/({x}*{x}))"
            return f"(1.0/{self._print(sp.Pow(b, -e, evaluate=False))})"
        return super()._print_Pow(expr, rational)


class _LaneBlock:
    """One scalar kernel function's cse output, printed for a lane loop.

    ``const``: the assignments that depend on parameters only (computed once, before the
    loop, when the parameters are shared); ``body``: the rest, then the outputs. Entries are
    (name, printed expression, names of the parameters it reads)."""

    def __init__(self, outputs, cse, prefix):
        repl, red = cse
        printer = _LanePrinter({"standard": "python3"})
        pnames = {P[n]: n for n in PARAMETERS}
        rename = lambda text: re.sub(r"\bx(\d+)\b", prefix + r"\1", text)  # noqa: E731
        const = set()
        self.const, self.body = [], []
        for s, e in list(repl) + list(zip(map(sp.Symbol, outputs), red, strict=False)):
            line = (
                rename(str(s)),
                rename(printer.doprint(e)),
                {pnames[q] for q in e.free_symbols if q in pnames},
            )
            if str(s) not in outputs and e.free_symbols <= set(pnames) | const:
                const.add(s)
                self.const.append(line)
            else:
                self.body.append(line)
            assert "**(-" not in line[1], line

    def params(self):
        used = set().union(*(ps for _, _, ps in self.const + self.body))
        return [(i, n) for i, n in enumerate(PARAMETERS) if n in used]


def _lane_function(name, doc, blocks, n_in, outputs, shared):
    """A loop over lanes whose body is ``blocks`` ((block, lines after it) pairs), then the
    stores of ``outputs``. ``shared``: one parameter vector p for all lanes, loaded and its
    parameter-only terms computed before the loop; otherwise P (N_PARAMS, n), one parameter
    vector per lane (column), read inside the loop."""
    params = sorted({q for b, _ in blocks for q in b.params()})
    head = [f"{nm} = p[{i}]" if shared else f"{nm} = P[{i}, i]" for i, nm in params]
    head += [f"{s} = {t}" for b, _ in blocks for s, t, _ in b.const]
    loop = [f"{nm} = X[{k}, i]" for k, nm in enumerate(LANE_INPUTS[:n_in])]
    for b, after in blocks:
        loop += [f"{s} = {t}" for s, t, _ in b.body] + after
    if len(outputs) == 1:
        loop.append(f"out[i] = {outputs[0]}")
    else:
        loop += [f"out[{k}, i] = {nm}" for k, nm in enumerate(outputs)]
    L = [
        '@njit(cache=True, error_model="numpy")',
        f"def {name}{'_shared' if shared else ''}(X, {'p' if shared else 'P'}, out):",
        f'    """{doc}"""',
    ]
    if shared:
        L += ["    " + ln for ln in head]
    else:
        loop = head + loop
    L.append("    for i in range(X.shape[1]):")
    L += ["        " + ln for ln in loop]
    return "\n".join(L) + "\n"


def _contact_lane_functions(cse):
    """contact_forces_lanes (P per lane) and contact_forces_lanes_shared.

    The forces read 10 rows of X (not the torques): with per-lane parameters one loop
    writing all 6 rows would need 6 * (10 + 30) + 15 = 255 run-time overlap checks and would
    run scalar, so that function is two loops over the lanes, rear then front (each 3 * 40 + 3
    = 123 checks), each doing the whole cse'd body (LLVM drops what its 3 outputs do not use);
    with shared parameters one loop needs 6 * 10 + 15 = 75."""
    block = _LaneBlock(CONTACT, cse, "k")
    taken = {"X", "p", "P", "out", "i"} | set(PARAMETERS) | set(LANE_CONTACT_INPUTS)
    for s, _, _ in block.const + block.body:
        assert s not in taken, s
    rows = [(k, nm) for k, nm in enumerate(LANE_CONTACT_INPUTS) if nm not in ("Ts", "Tr")]
    doc = (
        "out (6, n): LANE_CONTACT = Frx, Fry, Frz, Ffx, Ffy, Ffz, the ground's force on "
        "the rear and\n    front wheel at its contact in the heading frame (N; "
        "_kernel.contact_forces); X (12, n):\n    LANE_CONTACT_INPUTS (rows 7, 8, the "
        "torques, are not read)."
    )
    params = block.params()
    fns = []
    for shared in (False, True):
        L = [
            '@njit(cache=True, error_model="numpy")',
            f"def contact_forces_lanes{'_shared' if shared else ''}"
            f"(X, {'p' if shared else 'P'}, out):",
            f'    """{doc}"""',
        ]
        if shared:
            L += [f"    {nm} = p[{i}]" for i, nm in params]
            L += [f"    {s} = {t}" for s, t, _ in block.const]
            groups = [range(6)]
        else:
            groups = [range(3), range(3, 6)]
        for grp in groups:
            loop = (
                []
                if shared
                else (
                    [f"{nm} = P[{i}, i]" for i, nm in params]
                    + [f"{s} = {t}" for s, t, _ in block.const]
                )
            )
            loop += [f"{nm} = X[{k}, i]" for k, nm in rows]
            loop += [f"{s} = {t}" for s, t, _ in block.body]
            loop += [f"out[{k}, i] = {CONTACT[k]}" for k in grp]
            L.append("    for i in range(X.shape[1]):")
            L += ["        " + ln for ln in loop]
        fns.append("\n".join(L) + "\n")
    return fns


LANES_HEADER = '''"""GENERATED by cpa_gym/model/derive.py -- do not edit by hand.

Regenerate with ``python -m cpa_gym.model.derive`` (sympy {sympy_version}), which writes this
file and _kernel.py; ``python -m cpa_gym.model.derive --check`` verifies both match the
derivation.

Lane-vectorised kernels: the cse'd expressions of _kernel.py printed as the body of a loop
over lanes (structure of arrays; error_model="numpy", no fastmath), so that LLVM vectorises
the loop across lanes. Each lane's results are bit-identical to the scalar path
(_kernel.mass_forcing with the cofactor solve of bicycle.state_derivative_into,
_kernel.dependent, _kernel.energy); tests/test_kernel_lanes.py checks it. Nothing is
checked per lane: a singular or non-finite lane gives inf/nan in its own column only.

X: float64 (9, n), rows LANE_INPUTS: sin/cos of roll alpha and steer psi, the rates
alpha_dot, psi_dot, chi_dot and the torques Ts, Tr (dependent_* and energy_* read rows 0-6
only). out: a preallocated float64 array; it must not overlap X or P.
Parameters: the unsuffixed functions take P (N_PARAMS, n), one parameter vector (PARAMETERS
order) per lane, as a column; the *_shared functions take one vector p (N_PARAMS,) for all.
"""
# flake8: noqa
import math

from numba import njit

PARAMETERS = {parameters!r}
N_PARAMS = {n_params}
LANE_INPUTS = {inputs!r}
LANE_ACCEL = {accel!r}
LANE_DEPENDENT = {dependent!r}
LANE_DERIVATIVE = LANE_ACCEL + LANE_DEPENDENT
LANE_CONTACT_INPUTS = {contact_inputs!r}
LANE_CONTACT = {contact!r}

'''


def _lanes_source(mf, dep, en, contact):
    """The source of _kernel_lanes.py from the cse output ``(repl, red)`` of the scalar
    kernel's four functions."""
    bmf = _LaneBlock(_MASS, mf, "x")
    bdep = _LaneBlock(LANE_DEPENDENT, dep, "y")
    ben = _LaneBlock(["E"], en, "z")
    taken = {"X", "p", "P", "out", "i"} | set(PARAMETERS) | set(LANE_INPUTS)
    for b in (bmf, bdep, ben):
        for s, _, _ in b.const + b.body:
            assert s not in taken, s
    fns = []
    for shared in (False, True):
        fns.append(
            _lane_function(
                "accel_lanes",
                "out (3, n): LANE_ACCEL = alpha_dd, psi_dd, chi_dd, the "
                "accelerations\n    (_kernel.mass_forcing and the cofactor solve).",
                [(bmf, _SOLVE)],
                9,
                LANE_ACCEL,
                shared,
            )
        )
        fns.append(
            _lane_function(
                "dependent_lanes",
                "out (4, n): LANE_DEPENDENT = theta_d, chi_f_d, v_fwd, v_lat (_kernel.dependent).",
                [(bdep, [])],
                7,
                LANE_DEPENDENT,
                shared,
            )
        )
        fns.append(
            _lane_function(
                "energy_lanes",
                "out (n,): kinetic plus potential energy (_kernel.energy).",
                [(ben, [])],
                7,
                ["E"],
                shared,
            )
        )
    # Both in one loop, for shared parameters only (with per-lane parameters this loop would
    # need 294 run-time overlap checks and would not vectorise).
    fns.append(
        _lane_function(
            "derivative_lanes",
            "out (7, n): LANE_DERIVATIVE = LANE_ACCEL + LANE_DEPENDENT, "
            "accel_lanes_shared's and\n    dependent_lanes_shared's rows from one loop.",
            [(bmf, _SOLVE), (bdep, [])],
            9,
            LANE_ACCEL + LANE_DEPENDENT,
            True,
        )
    )
    fns += _contact_lane_functions(contact)
    src = LANES_HEADER.format(
        sympy_version=sp.__version__,
        parameters=PARAMETERS,
        n_params=len(PARAMETERS),
        inputs=LANE_INPUTS,
        accel=LANE_ACCEL,
        dependent=LANE_DEPENDENT,
        contact_inputs=LANE_CONTACT_INPUTS,
        contact=LANE_CONTACT,
    )
    return src + "\n" + "\n\n".join(fns)


# ------------------------------------------------------------ CasADi (math-namespace) form
# The scalar kernel's cse'd expressions printed once more, line for line, as plain Python
# whose elementary functions come from a namespace argument ``m`` instead of ``math``: with
# m = casadi and SX/MX arguments the functions build CasADi expressions (for IPOPT), with
# m = math and floats they compute the kernel's numbers. No import of casadi or numba, so
# the module loads anywhere; cpa_gym/model/casadi_model.py is the public wrapper.

CASADI_PATH = Path(__file__).with_name("_kernel_casadi.py")
_CONTACT_DOC = (
    "Frx, Fry, Frz, Ffx, Ffy, Ffz: the ground's force on the rear and front "
    "wheel at its contact,\n    heading-frame components (x forward, y left, z up), "
    "N; add, pdd, cdd = the accelerations."
)
#: The name of the math-namespace argument of the CasADi-form functions.
NAMESPACE_ARG = "m"


class _NamespacePrinter(PythonCodePrinter):
    """PythonCodePrinter with ``math.f`` printed as ``m.f`` (the namespace argument)."""

    def _module_format(self, fqn, register=True):
        mod, _, name = fqn.rpartition(".")
        if mod == "math":
            return f"{NAMESPACE_ARG}.{name}"
        return super()._module_format(fqn, register)


def _emit_namespace(name, args, doc, outputs, cse):
    repl, red = cse
    printer = _NamespacePrinter({"standard": "python3"})
    lines = [f"def {name}({', '.join(args)}, p, {NAMESPACE_ARG}):", f'    """{doc}"""']
    for i, n in _used_parameters(list(red), repl):
        lines.append(f"    {n} = p[{i}]")
    for s, e in repl:
        lines.append(f"    {s} = {printer.doprint(e)}")
    for o, e in zip(outputs, red, strict=False):
        lines.append(f"    {o} = {printer.doprint(e)}")
    lines.append(f"    return {', '.join(outputs)}" + ("," if len(outputs) == 1 else ""))
    return "\n".join(lines) + "\n"


CASADI_HEADER = '''"""GENERATED by cpa_gym/model/derive.py -- do not edit by hand.

Regenerate with ``python -m cpa_gym.model.derive`` (sympy {sympy_version}), which writes this
file, _kernel.py and _kernel_lanes.py; ``python -m cpa_gym.model.derive --check`` verifies
all three match the derivation.

The expressions of _kernel.py (the same cse, line for line) as plain Python functions of a
math namespace ``m``: ``m = casadi`` with SX/MX arguments builds CasADi expressions,
``m = math`` with floats computes the kernel's numbers. Inputs as in _kernel.py: sa, ca, sp,
cp = sin/cos of roll alpha and steer psi; ad, pd, cd = alpha_dot, psi_dot, chi_dot; Ts, Tr =
steer and rear-wheel torques; p = parameter vector (PARAMETERS), anything indexable.
Public wrapper (state derivative, casadi.Function): cpa_gym/model/casadi_model.py.
"""
# flake8: noqa

PARAMETERS = {parameters!r}

'''


def _casadi_source(mf, dep, en, contact):
    """The source of _kernel_casadi.py from the cse output ``(repl, red)`` of the scalar
    kernel's four functions."""
    assert NAMESPACE_ARG not in PARAMETERS
    trig = ["sa", "ca", "sp", "cp"]
    src = CASADI_HEADER.format(sympy_version=sp.__version__, parameters=PARAMETERS)
    src += "\n" + _emit_namespace(
        "mass_forcing",
        trig + ["ad", "pd", "cd", "Ts", "Tr"],
        "M00, M01, M02, M11, M12, M22 (the symmetric mass matrix) and f0, f1, f2: M udot = f.",
        list(_MASS),
        mf,
    )
    src += "\n\n" + _emit_namespace(
        "dependent",
        trig + ["ad", "pd", "cd"],
        "theta_d, chi_f_d, v_fwd, v_lat: the dependent velocities.",
        list(LANE_DEPENDENT),
        dep,
    )
    src += "\n\n" + _emit_namespace(
        "energy", trig + ["ad", "pd", "cd"], "(E,): kinetic plus potential energy.", ["E"], en
    )
    src += "\n\n" + _emit_namespace(
        "contact_forces", trig + list(CONTACT_ARGS), _CONTACT_DOC, list(CONTACT), contact
    )
    return src


def generate_sources(exprs=None) -> dict:
    """{KERNEL_PATH: scalar kernel source, LANES_PATH: lane kernel source, CASADI_PATH: its
    CasADi (math-namespace) form}, from one cse of each function."""
    exprs = exprs or kernel_expressions()
    rename = {ald: sp.Symbol("ad"), psd: sp.Symbol("pd"), chid: sp.Symbol("cd")}
    R = lambda es: [sp.sympify(e).xreplace(rename) for e in es]  # noqa: E731
    rename.update({a: sp.Symbol(n) for a, n in zip(ACC, ("add", "pdd", "cdd"), strict=False)})
    mf = R(exprs["mass"] + exprs["forcing"])
    dep = R(exprs["dependent"])
    en = R(exprs["energy"])
    contact = R(exprs["contact"])
    mf, dep, en, contact = ((e, _cse(e)) for e in (mf, dep, en, contact))
    trig = ["sa", "ca", "sp", "cp"]
    src = HEADER.format(sympy_version=sp.__version__, parameters=PARAMETERS)
    src += "\n" + _emit(
        "mass_forcing", trig + ["ad", "pd", "cd", "Ts", "Tr"], mf[0], list(_MASS), mf[1]
    )
    src += "\n\n" + _emit(
        "dependent", trig + ["ad", "pd", "cd"], dep[0], list(LANE_DEPENDENT), dep[1]
    )
    src += "\n\n" + _emit("energy", trig + ["ad", "pd", "cd"], en[0], ["E"], en[1])
    src += "\n\n" + _emit(
        "contact_forces", trig + list(CONTACT_ARGS), contact[0], list(CONTACT), contact[1]
    )
    return {
        KERNEL_PATH: src,
        LANES_PATH: _lanes_source(mf[1], dep[1], en[1], contact[1]),
        CASADI_PATH: _casadi_source(mf[1], dep[1], en[1], contact[1]),
    }


def generate_source(exprs=None) -> str:
    """The scalar kernel's source (``generate_sources`` gives both files)."""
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
