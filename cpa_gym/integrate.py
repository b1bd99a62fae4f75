"""Time integration: a compiled fixed-step RK4 (what the environments use) and a
``solve_ivp`` reference (``simulate``) with capsize and singularity events."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from .model.bicycle import (ALPHA, N_STATE, PSI, SINGULAR_EPS, CPABicycle, Status,
                            constraint_margin_of, state_derivative_into)

__all__ = ["rk4_step", "rk4_step_batch", "simulate", "SimulationResult", "DEFAULT_DT",
           "DEFAULT_SUBSTEPS"]

#: Control period and RK4 substeps used by the environments: a 5 ms RK4 step tracks the
#: DOP853 reference to ~3e-9 rad over 2 s at 70 rad/s (tests/test_integrate.py).
DEFAULT_DT = 0.02
DEFAULT_SUBSTEPS = 4

@njit(cache=True)
def _rk4_core(state, Ts, Tr, p, dt, substeps, max_roll, min_margin, out, k1, k2, k3, k4, tmp):
    """Advance ``state`` by ``substeps`` RK4 steps of ``dt / substeps`` with constant torques.

    On success ``out`` holds the new state and the return value is ``Status.OK``. On a
    fault the integration stops: ``out`` holds the last accepted state (the start of the
    failing substep, or the first substep state past the roll limit) and the status says why.
    """
    h = dt / substeps
    for i in range(N_STATE):
        out[i] = state[i]
    for _ in range(substeps):
        st = state_derivative_into(out, Ts, Tr, p, k1, min_margin)
        if st != 0:
            return st
        for i in range(N_STATE):
            tmp[i] = out[i] + 0.5 * h * k1[i]
        st = state_derivative_into(tmp, Ts, Tr, p, k2, min_margin)
        if st != 0:
            return st
        for i in range(N_STATE):
            tmp[i] = out[i] + 0.5 * h * k2[i]
        st = state_derivative_into(tmp, Ts, Tr, p, k3, min_margin)
        if st != 0:
            return st
        for i in range(N_STATE):
            tmp[i] = out[i] + h * k3[i]
        st = state_derivative_into(tmp, Ts, Tr, p, k4, min_margin)
        if st != 0:
            return st
        for i in range(N_STATE):
            tmp[i] = out[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if not math.isfinite(tmp[i]):
                return Status.NONFINITE
        for i in range(N_STATE):
            out[i] = tmp[i]
        if abs(out[ALPHA]) > max_roll:
            return Status.CAPSIZE
        if constraint_margin_of(out, p) < min_margin:
            return Status.SINGULAR
    return Status.OK


@njit(cache=True)
def rk4_step(state, Ts, Tr, p, dt, substeps, max_roll, min_margin, out):
    """One control step of the compiled RK4; see ``_rk4_core``. Returns a ``Status`` code."""
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    tmp = np.empty(N_STATE)
    return _rk4_core(state, Ts, Tr, p, dt, substeps, max_roll, min_margin, out,
                     k1, k2, k3, k4, tmp)


@njit(cache=True)
def rk4_step_batch(states, Ts, Tr, P, dt, substeps, max_roll, min_margin, out, status):
    """``rk4_step`` for each row: states (N, 10), Ts, Tr (N,), P (N, n_params);
    writes out (N, 10) and status (N,). One compiled call for the whole batch."""
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    tmp = np.empty(N_STATE)
    for n in range(states.shape[0]):
        status[n] = _rk4_core(states[n], Ts[n], Tr[n], P[n], dt, substeps, max_roll,
                              min_margin, out[n], k1, k2, k3, k4, tmp)


# --------------------------------------------------------------------------- reference
@dataclasses.dataclass
class SimulationResult:
    """Output of ``simulate``: times t (n,), ``states`` (n, 10), one row per time, and why
    the run ended (``"time_limit"``, ``"capsize"`` or ``"singular"``) with the time it did.
    ``y`` is the same data in ``solve_ivp``'s layout, (10, n)."""
    t: np.ndarray
    states: np.ndarray
    reason: str
    t_end: float
    solver: object = dataclasses.field(repr=False, default=None)

    @property
    def y(self) -> np.ndarray:
        """States in ``scipy.integrate.solve_ivp``'s layout: (10, n), one column per time."""
        return self.states.T

    @property
    def alpha(self):
        return self.states[:, ALPHA]

    @property
    def psi(self):
        return self.states[:, PSI]


def _torque(v, name):
    if callable(v):
        return v
    v = CPABicycle._as_torque(name, v)
    return lambda t, s: v


def simulate(bike: CPABicycle, state0, t_end: float, steer_torque: float | Callable = 0.0,
             wheel_torque: float | Callable = 0.0, method: str = "DOP853",
             rtol: float = 1e-10, atol: float = 1e-10, t_eval=None,
             capsize_roll: float = math.radians(60.0), min_margin: float = 0.05,
             max_step: float = np.inf) -> SimulationResult:
    """Integrate the nonlinear model with ``scipy.integrate.solve_ivp`` (reference solutions).

    Torques are constants or callables ``f(t, state) -> float``. The run stops at a capsize
    (|alpha| = ``capsize_roll``) or when the constraint margin falls to ``min_margin``.
    """
    if not isinstance(bike, CPABicycle):
        raise TypeError("bike must be a CPABicycle")
    y0 = bike.check_state(state0).copy()
    t_end = float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be positive and finite, got {t_end}")
    if not 0 < capsize_roll < math.pi / 2:
        raise ValueError(f"capsize_roll must lie in (0, pi/2), got {capsize_roll}")
    if not SINGULAR_EPS <= min_margin < 1:
        raise ValueError(f"min_margin must lie in [{SINGULAR_EPS}, 1), got {min_margin}")
    Ts_f, Tr_f = _torque(steer_torque, "steer_torque"), _torque(wheel_torque, "wheel_torque")
    p = bike.p
    buf = np.empty(N_STATE)

    def rhs(t, s):
        st = state_derivative_into(s, float(Ts_f(t, s)), float(Tr_f(t, s)), p, buf,
                                   SINGULAR_EPS)
        if st != Status.OK:
            bike.check_state(s)
            raise FloatingPointError(f"non-finite derivative at t={t}")
        return buf.copy()

    def capsize(t, s):
        return capsize_roll - abs(s[4])
    capsize.terminal = True

    def singular(t, s):
        return bike.constraint_margin(s) - min_margin
    singular.terminal = True

    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval, events=(capsize, singular), max_step=max_step)
    if sol.status == -1:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    reason, t_stop = "time_limit", t_end
    if sol.status == 1:
        if sol.t_events[0].size:
            reason, t_stop = "capsize", float(sol.t_events[0][0])
        else:
            reason, t_stop = "singular", float(sol.t_events[1][0])
    return SimulationResult(t=sol.t, states=sol.y.T.copy(), reason=reason, t_end=t_stop, solver=sol)
