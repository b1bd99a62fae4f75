"""The CPA bicycle's state derivative as CasADi expressions (for optimal control with IPOPT).

Built on ``_kernel_casadi``, which the derivation writes from the same cse as the numba
kernel (``python -m cpa_gym.model.derive --check`` covers it). The functions here take a
math namespace ``m``: ``casadi`` for symbolic (SX/MX) arguments, ``math`` (the default) for
floats, so the same code is checked against ``bicycle.state_derivative_into`` on numbers
(tests/test_casadi_model.py: equal to 1e-13).

State layout, torques and parameter vector as in ``cpa_gym.model.bicycle``: state (10,) =
x, y, theta, chi_f, alpha, psi, chi, alpha_dot, psi_dot, chi_dot; Ts the steer torque, Tr
the rear-wheel torque (the steer damping nu is inside the generated forcing, as in the
kernel); p the parameter vector (``CPABicycle(...).p``). Unlike ``state_derivative_into``
nothing is checked: the domain (|alpha| < pi/2, constraint margin above the limit) is the
caller's to impose, e.g. as NLP constraints on ``margin_terms``.

>>> import numpy as np
>>> from cpa_gym import CPABicycle
>>> bike = CPABicycle()
>>> s = bike.upright_state(60.0, alpha=0.1, psi=-0.05, alpha_dot=0.3)
>>> xd = state_derivative(s, 0.5, 0.1, bike.p)
>>> bool(np.allclose(xd, bike.state_derivative(s, 0.5, 0.1), rtol=1e-13, atol=1e-13))
True
>>> min(margin_terms(s, bike.p)) == bike.constraint_margin(s)
True
"""

from __future__ import annotations

import math

from ..params import KERNEL_INDEX
from . import _kernel_casadi as _k
from .bicycle import (
    ALPHA,
    ALPHA_DOT,
    CHI_DOT,
    N_STATE,
    PSI,
    PSI_DOT,
    THETA,
    margin_terms_of_trig,
    solve_symmetric3,
)

__all__ = [
    "accelerations",
    "state_derivative",
    "contact_forces",
    "margin_terms",
    "derivative_function",
    "N_TORQUES",
]

#: Torque inputs of ``derivative_function``: (Ts, Tr).
N_TORQUES = 2
_LAM = KERNEL_INDEX["lam"]


def accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p, m=math, push=0.0):
    """(alpha_ddot, psi_ddot, chi_ddot): M udot = f solved by the cofactors of
    ``bicycle.accelerations`` (the same operations in the same order); with a lateral
    ``push`` (N; a number) f + push Q, the equations of ``bicycle.pushed_accelerations``
    (which adds push M^-1 Q to the unpushed solution)."""
    M = _k.mass_forcing(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p, m)
    if isinstance(push, (int, float)) and push == 0.0:
        return solve_symmetric3(*M)
    q = _k.push_forces(sa, ca, sp, cp, p, m)
    return solve_symmetric3(*M[:6], M[6] + push * q[0], M[7] + push * q[1], M[8] + push * q[2])


def state_derivative(state, Ts, Tr, p, m=math) -> list:
    """d(state)/dt as a list of 10 entries (floats, or CasADi expressions with m = casadi),
    as ``bicycle.state_derivative_into`` computes it."""
    al, ps = state[ALPHA], state[PSI]
    sa, ca, sp, cp = m.sin(al), m.cos(al), m.sin(ps), m.cos(ps)
    ad, pd, cd = state[ALPHA_DOT], state[PSI_DOT], state[CHI_DOT]
    add, pdd, cdd = accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p, m)
    th_d, chif_d, v_f, v_l = _k.dependent(sa, ca, sp, cp, ad, pd, cd, p, m)
    st, ct = m.sin(state[THETA]), m.cos(state[THETA])
    return [v_f * ct - v_l * st, v_f * st + v_l * ct, th_d, chif_d, ad, pd, cd, add, pdd, cdd]


def contact_forces(state, Ts, Tr, p, m=math) -> list:
    """The ground's force on the rear and front wheel at its contact, as a list of 6 entries
    (rear x, y, z, front x, y, z; inertial components, N), as ``bicycle.contact_forces_into``
    computes them: the accelerations of the torques, then ``contact_forces`` rotated by the
    heading. An NLP can bound them (e.g. a friction cone)."""
    al, ps = state[ALPHA], state[PSI]
    sa, ca, sp, cp = m.sin(al), m.cos(al), m.sin(ps), m.cos(ps)
    ad, pd, cd = state[ALPHA_DOT], state[PSI_DOT], state[CHI_DOT]
    add, pdd, cdd = accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p, m)
    F = _k.contact_forces(sa, ca, sp, cp, ad, pd, cd, add, pdd, cdd, p, m)
    st, ct = m.sin(state[THETA]), m.cos(state[THETA])
    out = []
    for w in range(2):
        fx, fy, fz = F[3 * w], F[3 * w + 1], F[3 * w + 2]
        out += [fx * ct - fy * st, fx * st + fy * ct, fz]
    return out


def margin_terms(state, p, m=math) -> tuple:
    """(a_hat / w, cos^2 of the front camber): the two terms whose minimum is the constraint
    margin (``bicycle.margin_from_trig``). Smooth, so an NLP can bound each from below."""
    al, ps = state[ALPHA], state[PSI]
    sa, ca, sp, cp = m.sin(al), m.cos(al), m.sin(ps), m.cos(ps)
    return margin_terms_of_trig(sa, ca, sp, cp, m.sin(p[_LAM]))


def derivative_function(name: str = "cpa_state_derivative", symbol: str = "SX"):
    """A ``casadi.Function`` (x (10,), T (2,) = (Ts, Tr), p (N_PARAMS,)) -> xdot (10,).

    ``symbol``: "SX" (scalar expression graph, fastest for these expressions) or "MX"."""
    import casadi

    S = getattr(casadi, symbol)
    x = S.sym("x", N_STATE)
    T = S.sym("T", N_TORQUES)
    p = S.sym("p", len(_k.PARAMETERS))
    xdot = casadi.vertcat(*state_derivative(x, T[0], T[1], p, casadi))
    return casadi.Function(name, [x, T, p], [xdot], ["x", "T", "p"], ["xdot"])
