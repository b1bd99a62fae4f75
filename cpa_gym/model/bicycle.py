"""Numeric CPA bicycle: state derivative, energy and kinematics on the generated kernel.

State vector (thesis units and signs; roll positive leaning left, steer positive to the left)::

    index  0  1  2      3      4      5    6    7          8        9
           x  y  theta  chi_f  alpha  psi  chi  alpha_dot  psi_dot  chi_dot

x, y: rear contact point (m); theta: heading (rad); chi_f, chi: front sphere and rear wheel
angles (rad); alpha, psi: roll and steer (rad); rates in rad/s.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from .. import checks
from ..params import KERNEL_INDEX, BicycleParameters, as_parameters
from . import _kernel

__all__ = [
    "CPABicycle",
    "STATE_NAMES",
    "N_STATE",
    "Status",
    "state_derivative_into",
    "accelerations",
    "constraint_margin_of",
    "margin_from_trig",
    "margin_terms_of_trig",
    "solve_symmetric3",
    "rolling_speed",
    "observables",
    "contact_forces_into",
    "SINGULAR_EPS",
    "X",
    "Y",
    "THETA",
    "CHI_F",
    "ALPHA",
    "PSI",
    "CHI",
    "ALPHA_DOT",
    "PSI_DOT",
    "CHI_DOT",
]

STATE_NAMES = ("x", "y", "theta", "chi_f", "alpha", "psi", "chi", "alpha_dot", "psi_dot", "chi_dot")
N_STATE = len(STATE_NAMES)
#: Named indices into the state vector (plain ints, so compiled code sees constants).
X, Y, THETA, CHI_F, ALPHA, PSI, CHI, ALPHA_DOT, PSI_DOT, CHI_DOT = range(N_STATE)

#: The model refuses states whose constraint margin (see ``constraint_margin``) is below this.
SINGULAR_EPS = 1e-6

# Parameter-vector slots the compiled helpers below need.
_LAM = KERNEL_INDEX["lam"]
_R_TORUS = KERNEL_INDEX["R"]
_R_CROWN = KERNEL_INDEX["r"]


class Status(enum.IntEnum):
    """Outcome codes of every compiled model, integrator and environment step (0: success).
    Compiled code returns and stores these members directly (numba supports IntEnum)."""

    OK = 0
    CAPSIZE = 1  # |alpha| reached the roll limit (at most pi/2, where the model ends)
    SINGULAR = 2  # constraint margin below the limit: theta_dot / chi_f_dot blow up
    NONFINITE = 3  # a non-finite number appeared in the state, torques or result
    BAD_ACTION = 4  # an environment step was given a non-finite action (nothing moved)
    SLIP = 5  # a wheel needed more horizontal force than friction * its normal force
    LIFT_OFF = 6  # a wheel's normal force was not positive (it would leave the ground)


def margin_terms_of_trig(sa, ca, sp, cp, slam):
    """(a_hat / w, cos^2 alpha_tilde), the two terms of the constraint margin. Plain Python
    on purpose: ``casadi_model`` builds them on symbols, the compiled callers use
    ``_margin_terms``."""
    a = ca * cp - slam * sa * sp
    s_tilde = ca * slam * sp + sa * cp
    return a, 1.0 - s_tilde * s_tilde


_margin_terms = njit(cache=True)(margin_terms_of_trig)


@njit(cache=True)
def margin_from_trig(sa, ca, sp, cp, slam):
    """min(a_hat / w, cos^2 alpha_tilde): both vanish where the constraints are singular."""
    a, c2 = _margin_terms(sa, ca, sp, cp, slam)
    return a if a < c2 else c2


@njit(cache=True)
def constraint_margin_of(state, p):
    """``CPABicycle.constraint_margin`` for compiled callers: state (10,), parameter vector p."""
    return margin_from_trig(
        math.sin(state[ALPHA]),
        math.cos(state[ALPHA]),
        math.sin(state[PSI]),
        math.cos(state[PSI]),
        math.sin(p[_LAM]),
    )


@njit(cache=True)
def rolling_speed(state, p):
    """Forward speed of the rear contact, (R + r cos alpha) chi_dot (m/s)."""
    return (p[_R_TORUS] + p[_R_CROWN] * math.cos(state[ALPHA])) * state[CHI_DOT]


@njit(cache=True)
def observables(state, p):
    """(energy J, forward speed m/s, yaw rate rad/s): what the environments report."""
    sa, ca = math.sin(state[ALPHA]), math.cos(state[ALPHA])
    sp, cp = math.sin(state[PSI]), math.cos(state[PSI])
    ad, pd, cd = state[ALPHA_DOT], state[PSI_DOT], state[CHI_DOT]
    th_d = _kernel.dependent(sa, ca, sp, cp, ad, pd, cd, p)[0]
    energy = _kernel.energy(sa, ca, sp, cp, ad, pd, cd, p)[0]
    return energy, (p[_R_TORUS] + p[_R_CROWN] * ca) * cd, th_d


def solve_symmetric3(M00, M01, M02, M11, M12, M22, f0, f1, f2):
    """U with M u = f for the symmetric 3x3 M (upper triangle given), by cofactors. Plain
    Python on purpose: ``casadi_model`` runs it on symbols, compiled code uses ``_solve3``."""
    c00 = M11 * M22 - M12 * M12
    c01 = M02 * M12 - M01 * M22
    c02 = M01 * M12 - M02 * M11
    c11 = M00 * M22 - M02 * M02
    c12 = M01 * M02 - M00 * M12
    c22 = M00 * M11 - M01 * M01
    det = M00 * c00 + M01 * c01 + M02 * c02
    return (
        (c00 * f0 + c01 * f1 + c02 * f2) / det,
        (c01 * f0 + c11 * f1 + c12 * f2) / det,
        (c02 * f0 + c12 * f1 + c22 * f2) / det,
    )


_solve3 = njit(cache=True)(solve_symmetric3)


@njit(cache=True)
def accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p):
    """(alpha_ddot, psi_ddot, chi_ddot): the generated M udot = f (M symmetric positive definite
    on the domain) solved by cofactors, as the lane kernels do (tests/test_kernel_lanes.py)."""
    return _solve3(*_kernel.mass_forcing(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p))


@njit(cache=True)
def push_response(sa, ca, sp, cp, Qa, Qp, Qc, p):
    """M^-1 Q, the accelerations per newton of lateral push (Q: ``_kernel.push_forces``), which
    M udot = f + push Q adds to the unpushed ones; M alone is a quarter of mass_forcing's work."""
    return _solve3(*_kernel.mass_matrix(sa, ca, sp, cp, p), Qa, Qp, Qc)


@njit(cache=True)
def pushed_accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, push, p):
    """(alpha_ddot, psi_ddot, chi_ddot) with a lateral push of ``push`` N on the rear frame's
    mass centre (to the left of the heading): ``accelerations`` + push ``push_response``."""
    a0, a1, a2 = accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p)
    q = _kernel.push_forces(sa, ca, sp, cp, p)
    r0, r1, r2 = push_response(sa, ca, sp, cp, q[0], q[1], q[2], p)
    return a0 + push * r0, a1 + push * r1, a2 + push * r2


@njit(cache=True)
def state_derivative_into(state, Ts, Tr, p, out, min_margin, push=0.0):
    """Write d(state)/dt into ``out`` (with a lateral ``push``, N, if not 0); return a
    ``Status`` code (out is untouched on failure)."""
    for i in range(N_STATE):
        if not math.isfinite(state[i]):
            return Status.NONFINITE
    if not (math.isfinite(Ts) and math.isfinite(Tr)):
        return Status.NONFINITE
    al, ps = state[ALPHA], state[PSI]
    if abs(al) >= 0.5 * math.pi:
        return Status.CAPSIZE
    sa, ca, sp, cp = math.sin(al), math.cos(al), math.sin(ps), math.cos(ps)
    if margin_from_trig(sa, ca, sp, cp, math.sin(p[_LAM])) < min_margin:
        return Status.SINGULAR
    ad, pd, cd = state[ALPHA_DOT], state[PSI_DOT], state[CHI_DOT]
    if push == 0.0:
        add, pdd, cdd = accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p)
    else:
        add, pdd, cdd = pushed_accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, push, p)
    th_d, chif_d, v_f, v_l = _kernel.dependent(sa, ca, sp, cp, ad, pd, cd, p)
    st, ct = math.sin(state[THETA]), math.cos(state[THETA])
    out[X] = v_f * ct - v_l * st
    out[Y] = v_f * st + v_l * ct
    out[THETA] = th_d
    out[CHI_F] = chif_d
    out[ALPHA] = ad
    out[PSI] = pd
    out[CHI] = cd
    out[ALPHA_DOT] = add
    out[PSI_DOT] = pdd
    out[CHI_DOT] = cdd
    for i in range(N_STATE):
        if not math.isfinite(out[i]):
            return Status.NONFINITE
    return Status.OK


@njit(cache=True)
def contact_forces_into(state, Ts, Tr, p, out, min_margin, push=0.0):
    """Write the ground's force on each wheel at its contact into ``out`` (2, 3): rows rear,
    front; columns inertial x, y, z (N), at the state with the torques (and a lateral
    ``push``, N) applied (the forces depend on the accelerations). Return a ``Status`` code
    (out is untouched on failure)."""
    d = np.empty(N_STATE)
    st = state_derivative_into(state, Ts, Tr, p, d, min_margin, push)
    if st != Status.OK:
        return st
    sa, ca = math.sin(state[ALPHA]), math.cos(state[ALPHA])
    sp, cp = math.sin(state[PSI]), math.cos(state[PSI])
    F = _kernel.contact_forces(
        sa,
        ca,
        sp,
        cp,
        state[ALPHA_DOT],
        state[PSI_DOT],
        state[CHI_DOT],
        d[ALPHA_DOT],
        d[PSI_DOT],
        d[CHI_DOT],
        p,
    )
    Fv = np.array(F)
    if push != 0.0:  # the push's own share of the ground forces
        q = _kernel.push_forces(sa, ca, sp, cp, p)
        for k in range(6):
            Fv[k] += push * q[3 + k]
    for k in range(6):
        if not math.isfinite(Fv[k]):
            return Status.NONFINITE
    st_, ct = math.sin(state[THETA]), math.cos(state[THETA])
    for w in range(2):  # heading frame (forward, left, up) to the inertial frame
        fx, fy, fz = Fv[3 * w], Fv[3 * w + 1], Fv[3 * w + 2]
        out[w, 0] = fx * ct - fy * st_
        out[w, 1] = fx * st_ + fy * ct
        out[w, 2] = fz
    return Status.OK


@njit(cache=True)
def _derivative_batch(states, Ts, Tr, P, out, status, min_margin):
    for k in range(states.shape[0]):
        status[k] = state_derivative_into(states[k], Ts[k], Tr[k], P[k], out[k], min_margin)


@njit(cache=True)
def _energy(state, p):
    sa, ca = math.sin(state[ALPHA]), math.cos(state[ALPHA])
    sp, cp = math.sin(state[PSI]), math.cos(state[PSI])
    return _kernel.energy(sa, ca, sp, cp, state[ALPHA_DOT], state[PSI_DOT], state[CHI_DOT], p)[0]


@njit(cache=True)
def _dependent(state, p):
    sa, ca = math.sin(state[ALPHA]), math.cos(state[ALPHA])
    sp, cp = math.sin(state[PSI]), math.cos(state[PSI])
    return _kernel.dependent(sa, ca, sp, cp, state[ALPHA_DOT], state[PSI_DOT], state[CHI_DOT], p)


class CPABicycle:
    """The CPA bicycle of the thesis, as a numeric model.

    Parameters
    ----------
    params : BicycleParameters, str or None
        Physical parameters (default: ``BicycleParameters.thesis()``), or a preset name.
    steer_axis : {"consistent", "appendix"}
        ``"consistent"``: the steering axis passes through the front sphere's centre E, as in
        chapter 3 of the thesis. ``"appendix"``: the pivot of the Appendix A listing
        (``B + w cos(lambda) x_3``), which puts the axis ``R sin(lambda)`` away from E; use it
        to reproduce the published numbers.

    Notes
    -----
    Inputs are a steer torque ``T_s`` (N m, about the steering axis, positive turning the
    handlebar left) and a rear-wheel drive torque ``T_r`` (N m, positive driving forward).
    """

    def __init__(
        self, params: BicycleParameters | str | None = None, steer_axis: str = "consistent"
    ):
        params = as_parameters(params, prefix="")
        checks.steer_axis(steer_axis)
        self.params = params
        self.steer_axis = steer_axis
        self.p = params.numeric_vector(steer_axis)
        self.p.setflags(write=False)

    def __repr__(self):
        """The steering axis and the parameters."""
        return f"CPABicycle(steer_axis={self.steer_axis!r}, params={self.params!r})"

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _as_state(state):
        try:
            s = np.asarray(state, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"state must be 10 real numbers in the order {STATE_NAMES}, "
                f"got {type(state).__name__}"
            ) from None
        if s.shape != (N_STATE,):
            raise ValueError(
                f"state must have shape (10,) in the order {STATE_NAMES}, got shape {s.shape}"
            )
        return s

    @staticmethod
    def _as_torque(name, v):
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be a real number, got {type(v).__name__}") from None
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}")
        return v

    def check_state(self, state: ArrayLike) -> np.ndarray:
        """Return the state as float64, or raise ``ValueError`` saying why it is outside the
        model's domain (non-finite, |alpha| >= pi/2, or singular constraints)."""
        s = self._as_state(state)
        bad = [STATE_NAMES[i] for i in range(N_STATE) if not math.isfinite(s[i])]
        if bad:
            raise ValueError(f"state has non-finite entries: {', '.join(bad)}")
        if abs(s[ALPHA]) >= 0.5 * math.pi:
            raise ValueError(
                f"roll alpha = {s[ALPHA]:.6g} rad is outside (-pi/2, pi/2): "
                "the bicycle lies on the ground"
            )
        m = self.constraint_margin(s)
        if m < SINGULAR_EPS:
            raise ValueError(
                f"state is at the constraint singularity (margin {m:.3g} < "
                f"{SINGULAR_EPS}): a_hat = w (cos alpha cos psi - sin lambda "
                "sin alpha sin psi) or cos(front camber) vanishes"
            )
        return s

    def _raise_status(self, status, state):
        self.check_state(state)  # explains domain errors
        # In the domain but the derivative overflows: rates (or torques) far too large.
        raise ValueError(
            f"state: non-finite derivative at state {state!r} "
            f"({Status(int(status)).name.lower()}): the rates alpha_dot, "
            "psi_dot, chi_dot or the torques are too large"
        )

    # ------------------------------------------------------------------ dynamics
    def state_derivative(
        self,
        state: ArrayLike,
        steer_torque: float = 0.0,
        wheel_torque: float = 0.0,
        push: float = 0.0,
    ) -> np.ndarray:
        """d(state)/dt, shape (10,); ``push`` (N): a horizontal force on the rear frame at its
        mass centre, perpendicular to the heading, positive to the left."""
        s = self.check_state(state)
        Ts = self._as_torque("steer_torque", steer_torque)
        Tr = self._as_torque("wheel_torque", wheel_torque)
        Fp = self._as_torque("push", push)
        out = np.empty(N_STATE)
        st = state_derivative_into(s, Ts, Tr, self.p, out, SINGULAR_EPS, Fp)
        if st != Status.OK:
            self._raise_status(st, s)
        return out

    def state_derivative_batch(
        self, states: ArrayLike, steer_torque: ArrayLike = 0.0, wheel_torque: ArrayLike = 0.0
    ) -> np.ndarray:
        """Batched derivative: states (N, 10), torques scalars or (N,); returns (N, 10)."""
        S = np.ascontiguousarray(states, dtype=np.float64)
        if S.ndim != 2 or S.shape[1] != N_STATE:
            raise ValueError(f"states must have shape (N, 10), got {S.shape}")
        n = S.shape[0]
        Ts = np.ascontiguousarray(np.broadcast_to(np.asarray(steer_torque, float), (n,)))
        Tr = np.ascontiguousarray(np.broadcast_to(np.asarray(wheel_torque, float), (n,)))
        out = np.empty_like(S)
        status = np.zeros(n, dtype=np.int64)
        P = np.ascontiguousarray(np.broadcast_to(self.p, (n, self.p.size)))
        _derivative_batch(S, Ts, Tr, P, out, status, SINGULAR_EPS)
        bad = np.flatnonzero(status)
        if bad.size:
            k = int(bad[0])
            if not (math.isfinite(Ts[k]) and math.isfinite(Tr[k])):
                raise ValueError(f"torques for state {k} are not finite: {Ts[k]}, {Tr[k]}")
            try:
                self.check_state(S[k])
            except ValueError as e:
                raise ValueError(f"states[{k}]: {e}") from None
            raise ValueError(
                f"states[{k}]: non-finite derivative: the rates alpha_dot, "
                "psi_dot, chi_dot or the torques are too large"
            )
        return out

    def contact_forces(
        self,
        state: ArrayLike,
        steer_torque: float = 0.0,
        wheel_torque: float = 0.0,
        push: float = 0.0,
    ) -> np.ndarray:
        """Force of the ground on each wheel at its contact point, shape (2, 3): rows rear,
        front wheel; columns inertial x, y, z (N; z up, so the normal forces are the last
        column, positive pressing the wheel up). Evaluated with the torques applied: the
        forces depend on the accelerations they cause. The tangential components are what
        rolling without slipping demands (the model has no friction limit). ``push`` (N) as
        ``state_derivative`` takes it.

        >>> b = CPABicycle()
        >>> F = b.contact_forces(np.zeros(10))
        >>> bool(np.isclose(F[:, 2].sum(), b.params.total_mass * b.params.gravity))
        True
        """
        s = self.check_state(state)
        Ts = self._as_torque("steer_torque", steer_torque)
        Tr = self._as_torque("wheel_torque", wheel_torque)
        Fp = self._as_torque("push", push)
        out = np.empty((2, 3))
        st = contact_forces_into(s, Ts, Tr, self.p, out, SINGULAR_EPS, Fp)
        if st != Status.OK:
            self._raise_status(st, s)
        return out

    # ------------------------------------------------------------------ kinematics, energy
    def energy(self, state: ArrayLike) -> float:
        """Kinetic plus potential energy (J); potential measured from the ground."""
        return float(_energy(self.check_state(state), self.p))

    def dependent_velocities(self, state: ArrayLike) -> np.ndarray:
        """(x_dot, y_dot, theta_dot, chi_f_dot) from the no-slip constraints."""
        s = self.check_state(state)
        th_d, chif_d, v_f, v_l = _dependent(s, self.p)
        c, si = math.cos(s[THETA]), math.sin(s[THETA])
        return np.array([v_f * c - v_l * si, v_f * si + v_l * c, th_d, chif_d])

    def forward_speed(self, state: ArrayLike) -> float:
        """Speed of the rear contact along the heading, (R + r cos alpha) chi_dot (m/s)."""
        s = self._as_state(state)
        return float((self.params.R + self.params.r * math.cos(s[ALPHA])) * s[CHI_DOT])

    def front_contact(self, state: ArrayLike) -> np.ndarray:
        """(x_f, y_f): the front contact point, always a wheelbase ahead along the heading."""
        s = self._as_state(state)
        w = self.params.wheelbase
        return np.array([s[X] + w * math.cos(s[THETA]), s[Y] + w * math.sin(s[THETA])])

    def a_hat(self, state: ArrayLike) -> float:
        """a_hat = w (cos alpha cos psi - sin lambda sin alpha sin psi) (thesis, section 3.3.1)."""
        s = self._as_state(state)
        lam = self.params.caster
        return float(
            self.params.wheelbase
            * (
                math.cos(s[ALPHA]) * math.cos(s[PSI])
                - math.sin(lam) * math.sin(s[ALPHA]) * math.sin(s[PSI])
            )
        )

    def constraint_margin(self, state: ArrayLike) -> float:
        """Distance to the constraint singularity: min(a_hat / w, cos^2(front camber)).
        1 upright; the dependent velocities diverge as it goes to 0."""
        s = self._as_state(state)
        return float(
            margin_from_trig(
                math.sin(s[ALPHA]),
                math.cos(s[ALPHA]),
                math.sin(s[PSI]),
                math.cos(s[PSI]),
                math.sin(self.params.caster),
            )
        )

    def upright_state(self, chi_dot: float, **overrides) -> np.ndarray:
        """Upright straight running at rear-wheel rate chi_dot, with named entries replaced.

        >>> s = CPABicycle().upright_state(60.0, alpha=0.1)
        >>> float(s[ALPHA]), float(s[CHI_DOT]), round(CPABicycle().forward_speed(s), 3)
        (0.1, 60.0, 3.597)
        """
        s = np.zeros(N_STATE)
        s[CHI_DOT] = chi_dot
        for k, v in overrides.items():
            if k not in STATE_NAMES:
                raise ValueError(f"unknown state entry {k!r}; known: {STATE_NAMES}")
            s[STATE_NAMES.index(k)] = v
        return s
