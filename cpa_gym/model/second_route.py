"""Independent second route to the CPA-bicycle equations of motion (Kane's method).

This module exists *only* as a cross-check for the tests.  It re-derives the Constant
Pitch Angle bicycle from the physical description alone, with Kane's method as
implemented in :mod:`sympy.physics.mechanics` (``ReferenceFrame.orient_axis``,
``Point.set_vel`` / ``v2pt_theory``, ``RigidBody``, ``KanesMethod`` with
nonholonomic velocity constraints and ``kanes_equations``).  It deliberately shares no
code with the production derivation (``derive.py`` / ``_kernel.py`` / ``bicycle.py``),
which uses Lagrange-d'Alembert; agreement of the two is therefore meaningful.

Model (all angles in radians, rotations right-handed):

* N inertial (X, Y horizontal, Z up, gravity -g Z).
* Coordinates q = (x, y, theta, beta, alpha, psi, chi); independent speeds
  u_i = (alpha', psi', chi'); dependent speeds u_d = (x', y', theta', beta') fixed by the
  four rolling constraints (X and Y components of the rear and front contact-point
  velocities).  Kinematic differential equations q_i' - u_i = 0.
* A: N about Z by theta, then about its own x by -alpha (alpha > 0 leans left).
  B: A about A.y by -phi (pitch).  Wr: A about A.y by +chi.  S: A about A.y by -lambda.
  D: S about S.z by +psi.  F: D about D.y by +beta.
* A' = x X + y Y; rear hub B0 = A' + r Z + R A.z; G = B0 + l2 B.x;
  pivot P = B0 + ws S.x; H = P + l3 D.x + h3 D.z; sphere centre E = A' + r Z + w A.x.
* Bodies: rear torus (m1, diag(I1x, I1y, I1x) in Wr) at B0, rear frame (m2, tensor in B)
  at G, front frame (m3, tensor in D) at H, front sphere (m4, I4 * 1, frame F) at E.
* Loads: gravity; steer torque +(Ts - nu psi') D.z on D and its reaction on B; rear drive
  torque +Tr A.y on Wr and its reaction on B.

The symbolic model is built once per process (``functools.lru_cache``) with every
parameter as a symbol; the 7x7 mass matrix (3 dynamic rows + 4 differentiated
constraint rows) and the forcing vector are lambdified and solved numerically.

Public functions::

    second_route_udot(params, steer_axis, state, steer_torque=0.0, wheel_torque=0.0)
        -> np.ndarray (alpha'', psi'', chi'')
    second_route_theta_dot(params, steer_axis, state) -> float
    second_route_speeds(params, steer_axis, state) -> np.ndarray (all 7 speeds)
    second_route_energy(params, steer_axis, state) -> float (kinetic + potential)

``state`` is (x, y, theta, chi_f, alpha, psi, chi, alpha', psi', chi') where chi_f is the
front-sphere spin angle beta.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

import numpy as np
import sympy as sp
from sympy.physics import mechanics as me

__all__ = [
    "second_route_udot",
    "second_route_theta_dot",
    "second_route_speeds",
    "second_route_energy",
]

_PARAM_NAMES = (
    "g",
    "w",
    "lam",
    "R",
    "r",
    "m1",
    "I1x",
    "I1y",
    "m2",
    "phi",
    "l2",
    "I2xx",
    "I2yy",
    "I2zz",
    "I2xy",
    "I2xz",
    "I2yz",
    "m3",
    "ws",
    "l3",
    "h3",
    "I3xx",
    "I3yy",
    "I3zz",
    "I3xy",
    "I3xz",
    "I3yz",
    "m4",
    "I4",
    "nu",
)


def _coordinates():
    """The parameter, torque, coordinate and speed symbols and the kinematic equations."""
    t = me.dynamicsymbols._t
    ps = sp.symbols(_PARAM_NAMES, real=True)
    P_ = dict(zip(_PARAM_NAMES, ps, strict=False))
    Ts, Tr = sp.symbols("T_s T_r", real=True)
    x, y, theta, beta, alpha, psi, chi = me.dynamicsymbols("x y theta beta alpha psi chi")
    ua, up, uc, ux, uy, ut, ub = me.dynamicsymbols("u_alpha u_psi u_chi u_x u_y u_theta u_beta")
    q = [x, y, theta, beta, alpha, psi, chi]
    # speed paired with each coordinate (same order as q)
    u_of_q = [ux, uy, ut, ub, ua, up, uc]
    return SimpleNamespace(
        ps=ps,
        P=P_,
        Ts=Ts,
        Tr=Tr,
        q=q,
        u=dict(zip("xytbapc", u_of_q, strict=False)),
        u_ind=[ua, up, uc],
        u_dep=[ux, uy, ut, ub],
        kdes=[qi.diff(t) - ui for qi, ui in zip(q, u_of_q, strict=False)],
        qd_map={qi.diff(t): ui for qi, ui in zip(q, u_of_q, strict=False)},
    )


def _frames(c):
    """The reference frames, their angular velocities written explicitly in the speeds."""
    x, y, theta, beta, alpha, psi, chi = c.q
    u, lam, phi = c.u, c.P["lam"], c.P["phi"]
    N = me.ReferenceFrame("N")
    Hd = me.ReferenceFrame("Hd")  # heading frame (intermediate of A)
    Hd.orient_axis(N, N.z, theta)
    A = me.ReferenceFrame("A")
    A.orient_axis(Hd, Hd.x, -alpha)
    B = me.ReferenceFrame("B")
    B.orient_axis(A, A.y, -phi)
    Wr = me.ReferenceFrame("Wr")
    Wr.orient_axis(A, A.y, chi)
    S = me.ReferenceFrame("S")
    S.orient_axis(A, A.y, -lam)
    D = me.ReferenceFrame("D")
    D.orient_axis(S, S.z, psi)
    F = me.ReferenceFrame("F")
    F.orient_axis(D, D.y, beta)

    # Angular velocities written explicitly in the speeds (same as orient_axis would give
    # with q' -> u, but keeps every expression free of q').
    Hd.set_ang_vel(N, u["t"] * N.z)
    A.set_ang_vel(Hd, -u["a"] * Hd.x)
    B.set_ang_vel(A, 0 * A.y)
    Wr.set_ang_vel(A, u["c"] * A.y)
    S.set_ang_vel(A, 0 * A.y)
    D.set_ang_vel(S, u["p"] * S.z)
    F.set_ang_vel(D, u["b"] * D.y)
    return SimpleNamespace(N=N, A=A, B=B, Wr=Wr, S=S, D=D, F=F)


def _points(c, f):
    """The points (origin, rear contact, hub, mass centres, sphere centre) and the rolling
    constraints' velocity equations."""
    x, y = c.q[0], c.q[1]
    P_, N, A = c.P, f.N, f.A
    R, r = P_["R"], P_["r"]
    origin = me.Point("O")
    origin.set_vel(N, 0)
    Ap = origin.locatenew("Ap", x * N.x + y * N.y)
    Ap.set_vel(N, c.u["x"] * N.x + c.u["y"] * N.y)

    def _vel_from_pos(pt):
        v = pt.pos_from(origin).dt(N)
        v = me.msubs(v, c.qd_map)
        pt.set_vel(N, v)
        return v

    B0 = Ap.locatenew("B0", r * N.z + R * A.z)
    _vel_from_pos(B0)
    G = B0.locatenew("G", P_["l2"] * f.B.x)
    G.v2pt_theory(B0, N, f.B)
    Pp = B0.locatenew("P", P_["ws"] * f.S.x)
    Pp.v2pt_theory(B0, N, f.S)
    Hc = Pp.locatenew("H", P_["l3"] * f.D.x + P_["h3"] * f.D.z)
    Hc.v2pt_theory(Pp, N, f.D)
    E = Ap.locatenew("E", r * N.z + P_["w"] * A.x)
    _vel_from_pos(E)

    v_rear = B0.vel(N) + f.Wr.ang_vel_in(N).cross(-R * A.z - r * N.z)
    v_front = E.vel(N) + f.F.ang_vel_in(N).cross(-r * N.z)
    vel_con = [v_rear.dot(N.x), v_rear.dot(N.y), v_front.dot(N.x), v_front.dot(N.y)]
    vel_con = [sp.expand(me.msubs(v, c.qd_map)) for v in vel_con]
    return SimpleNamespace(origin=origin, B0=B0, G=G, Hc=Hc, E=E, vel_con=vel_con)


def _bodies_and_loads(c, f, pt):
    """The four rigid bodies, and the gravity, steer-torque and wheel-torque loads."""
    P_, N = c.P, f.N
    g, nu = P_["g"], P_["nu"]
    m1, m2, m3, m4 = P_["m1"], P_["m2"], P_["m3"], P_["m4"]
    comps = ("xx", "yy", "zz", "xy", "xz", "yz")
    I2xx, I2yy, I2zz, I2xy, I2xz, I2yz = (P_["I2" + k] for k in comps)
    I3xx, I3yy, I3zz, I3xy, I3xz, I3yz = (P_["I3" + k] for k in comps)
    I1x, I1y, I4 = P_["I1x"], P_["I1y"], P_["I4"]
    rear_wheel = me.RigidBody(
        "rear_wheel", pt.B0, f.Wr, m1, (me.inertia(f.Wr, I1x, I1y, I1x), pt.B0)
    )
    rear_frame = me.RigidBody(
        "rear_frame",
        pt.G,
        f.B,
        m2,
        (me.inertia(f.B, I2xx, I2yy, I2zz, ixy=I2xy, iyz=I2yz, izx=I2xz), pt.G),
    )
    front_frame = me.RigidBody(
        "front_frame",
        pt.Hc,
        f.D,
        m3,
        (me.inertia(f.D, I3xx, I3yy, I3zz, ixy=I3xy, iyz=I3yz, izx=I3xz), pt.Hc),
    )
    front_wheel = me.RigidBody("front_wheel", pt.E, f.F, m4, (me.inertia(f.F, I4, I4, I4), pt.E))
    bodies = [rear_wheel, rear_frame, front_frame, front_wheel]

    Tsteer = (c.Ts - nu * c.u["p"]) * f.D.z
    loads = [
        (pt.B0, -m1 * g * N.z),
        (pt.G, -m2 * g * N.z),
        (pt.Hc, -m3 * g * N.z),
        (pt.E, -m4 * g * N.z),
        (f.D, Tsteer),
        (f.B, -Tsteer),
        (f.Wr, c.Tr * f.A.y),
        (f.B, -c.Tr * f.A.y),
    ]
    return bodies, loads


@functools.cache
def _build():
    """Derive Kane's equations symbolically and lambdify them (once per process)."""
    c = _coordinates()
    f = _frames(c)
    pt = _points(c, f)
    bodies, loads = _bodies_and_loads(c, f, pt)
    P_, N = c.P, f.N

    kane = me.KanesMethod(
        N,
        q_ind=c.q,
        u_ind=c.u_ind,
        kd_eqs=c.kdes,
        u_dependent=c.u_dep,
        velocity_constraints=pt.vel_con,
    )
    kane.kanes_equations(bodies, loads)
    MM = kane.mass_matrix  # 7 x 7: 3 dynamic rows + 4 differentiated constraints
    FF = kane.forcing  # 7 x 1
    u_all = list(kane.u)  # u_ind + u_dep
    if u_all != c.u_ind + c.u_dep:  # pragma: no cover - sanity
        raise RuntimeError("unexpected speed ordering in KanesMethod")

    # Constraint matrix  K u = 0  (the constraints are homogeneous in the speeds).
    K, rhs = sp.linear_eq_to_matrix(pt.vel_con, u_all)
    if any(sp.simplify(e) != 0 for e in rhs):  # tiny expressions
        raise RuntimeError("velocity constraints are not homogeneous")

    # Replace dynamicsymbols by plain symbols for lambdify.
    qs = sp.symbols("q0:7", real=True)
    us = sp.symbols("u0:7", real=True)
    sub = dict(zip(c.q, qs, strict=False))
    sub.update(dict(zip(u_all, us, strict=False)))
    MMs = me.msubs(MM, sub)
    FFs = me.msubs(FF, sub)
    Ks = me.msubs(K, sub)
    ps = c.ps
    args = (qs, us, ps, (c.Ts, c.Tr))
    f_dyn = sp.lambdify(args, [MMs, FFs], modules="numpy", cse=True)
    f_con = sp.lambdify((qs, ps), Ks, modules="numpy", cse=True)

    # Total mechanical energy (kinetic + gravitational), for conservation checks.
    energy = sum(b.kinetic_energy(N) for b in bodies)
    energy += P_["g"] * sum(
        m * p.pos_from(pt.origin).dot(N.z)
        for m, p in ((P_["m1"], pt.B0), (P_["m2"], pt.G), (P_["m3"], pt.Hc), (P_["m4"], pt.E))
    )
    f_energy = sp.lambdify((qs, us, ps), me.msubs(energy, sub), modules="numpy", cse=True)
    return f_dyn, f_con, f_energy


def _param_vector(params, steer_axis):
    l3, h3 = params.front_frame_offsets(steer_axis)
    vals = {
        "g": params.gravity,
        "w": params.wheelbase,
        "lam": params.caster,
        "R": params.R,
        "r": params.r,
        "m1": params.m_rear_wheel,
        "I1x": params.I_rear_wheel[0],
        "I1y": params.I_rear_wheel[1],
        "m2": params.m_rear_frame,
        "phi": params.pitch,
        "l2": params.l2,
        "m3": params.m_front_frame,
        "ws": params.steer_pivot(steer_axis),
        "l3": l3,
        "h3": h3,
        "m4": params.m_front_wheel,
        "I4": params.I_front_wheel,
        "nu": params.steer_damping,
    }
    for pre, tens in (("I2", params.I_rear_frame), ("I3", params.I_front_frame)):
        for k, v in zip(("xx", "yy", "zz", "xy", "xz", "yz"), tens, strict=False):
            vals[pre + k] = float(v)
    return [float(vals[n]) for n in _PARAM_NAMES]


def second_route_speeds(params, steer_axis, state):
    """All seven speeds (alpha', psi', chi', x', y', theta', beta') from the constraints."""
    f_con = _build()[1]
    state = np.asarray(state, dtype=float)
    if state.shape != (10,):
        raise ValueError(f"state must have shape (10,), got {state.shape}")
    q = state[:7]
    u_ind = state[7:10]
    pv = _param_vector(params, steer_axis)
    K = np.asarray(f_con(q, pv), dtype=float)
    u_dep = np.linalg.solve(K[:, 3:], -K[:, :3] @ u_ind)
    return np.concatenate([u_ind, u_dep])


def second_route_udot(params, steer_axis, state, steer_torque=0.0, wheel_torque=0.0) -> np.ndarray:
    """(alpha'', psi'', chi'') from the independent Kane's-method model."""
    f_dyn = _build()[0]
    state = np.asarray(state, dtype=float)
    u = second_route_speeds(params, steer_axis, state)
    pv = _param_vector(params, steer_axis)
    M, f = f_dyn(state[:7], u, pv, (float(steer_torque), float(wheel_torque)))
    M = np.asarray(M, dtype=float)
    f = np.asarray(f, dtype=float).reshape(-1)
    udot = np.linalg.solve(M, f)
    return udot[:3].copy()


def second_route_theta_dot(params, steer_axis, state) -> float:
    """Heading rate theta' implied by the rolling constraints."""
    return float(second_route_speeds(params, steer_axis, state)[5])


def second_route_energy(params, steer_axis, state) -> float:
    """Total mechanical energy (kinetic + gravitational potential, zero at ground level)."""
    f_energy = _build()[2]
    state = np.asarray(state, dtype=float)
    u = second_route_speeds(params, steer_axis, state)
    return float(f_energy(state[:7], u, _param_vector(params, steer_axis)))
