"""Reference solutions of the nonlinear model: ``simulate`` integrates it with
``scipy.integrate.solve_ivp`` (adaptive, tight tolerances) until a time limit, a capsize,
the constraint singularity or (given a friction coefficient) a wheel slipping or lifting
off, and returns a ``SimulationResult``. The environments' fixed-step
integrator is ``cpa_gym.integrate``; tests compare the two.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from .friction import friction_limit
from .model.bicycle import (
    ALPHA,
    N_STATE,
    PSI,
    SINGULAR_EPS,
    CPABicycle,
    Status,
    state_derivative_into,
)

__all__ = ["simulate", "SimulationResult"]

#: ``SimulationResult.reason`` of each terminal event, in the order ``simulate`` passes them.
_EVENT_REASONS = ("capsize", "singular", "slip", "lift_off")


@dataclasses.dataclass
class SimulationResult:
    """Output of ``simulate``: times t (n,), ``states`` (n, 10), one row per time, and why
    the run ended (``"time_limit"``, ``"capsize"``, ``"singular"``, ``"slip"`` or
    ``"lift_off"``) with the time it did.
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
        """Roll angle per sample (rad)."""
        return self.states[:, ALPHA]

    @property
    def psi(self):
        """Steer angle per sample (rad)."""
        return self.states[:, PSI]


def _torque(v, name):
    if callable(v):
        return v
    v = CPABicycle._as_torque(name, v)
    return lambda t, s: v


def _checked_run(bike, state0, t_end, capsize_roll, min_margin):
    """``simulate``'s arguments checked: (initial state, end time)."""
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
    return y0, t_end


def _stop_events(bike, capsize_roll: float, min_margin: float):
    """The terminal events of ``simulate``: (capsize, singular)."""

    def capsize(t, s):
        return capsize_roll - abs(s[ALPHA])

    capsize.terminal = True

    def singular(t, s):
        return bike.constraint_margin(s) - min_margin

    singular.terminal = True
    return capsize, singular


def _grip_events(bike, Ts_f, Tr_f, mu: float):
    """The terminal events of a friction limit ``mu``, from the scalar kernel's contact
    forces (``CPABicycle.contact_forces``): (slip: min over the wheels of mu * normal -
    |horizontal|; lift-off: the smaller normal force)."""

    def forces(t, s):
        return bike.contact_forces(s, float(Ts_f(t, s)), float(Tr_f(t, s)))

    def slip(t, s):
        F = forces(t, s)
        return float(np.min(mu * F[:, 2] - np.hypot(F[:, 0], F[:, 1])))

    def lift_off(t, s):
        return float(np.min(forces(t, s)[:, 2]))

    slip.terminal = lift_off.terminal = True
    return slip, lift_off


def _exceeded_at_start(grip, y0) -> str | None:
    """The reason of a grip limit already exceeded at the start (lift-off first, as the
    integrator checks), else None: solve_ivp finds sign changes only, so a limit the
    torques exceed as soon as they act must be caught before it."""
    slip, lift_off = grip
    if not lift_off(0.0, y0) > 0.0:
        return "lift_off"
    if not slip(0.0, y0) > 0.0:
        return "slip"
    return None


def simulate(
    bike: CPABicycle,
    state0: ArrayLike,
    t_end: float,
    steer_torque: float | Callable = 0.0,
    wheel_torque: float | Callable = 0.0,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    t_eval: ArrayLike | None = None,
    capsize_roll: float = math.radians(60.0),
    min_margin: float = 0.05,
    max_step: float = np.inf,
    friction: float | None = None,
) -> SimulationResult:
    """Integrate the nonlinear model with ``scipy.integrate.solve_ivp`` (reference solutions).

    Torques are constants or callables ``f(t, state) -> float``. The run stops at a capsize
    (|alpha| = ``capsize_roll``), where the constraint margin falls to ``min_margin``, and
    with a ``friction`` coefficient where a wheel's horizontal ground force reaches
    ``friction`` times its normal force ("slip") or a normal force reaches 0 ("lift_off").
    """
    y0, t_end = _checked_run(bike, state0, t_end, capsize_roll, min_margin)
    mu = friction_limit(friction)
    Ts_f, Tr_f = _torque(steer_torque, "steer_torque"), _torque(wheel_torque, "wheel_torque")
    p = bike.p
    buf = np.empty(N_STATE)

    def rhs(t, s):
        st = state_derivative_into(s, float(Ts_f(t, s)), float(Tr_f(t, s)), p, buf, SINGULAR_EPS)
        if st != Status.OK:
            bike.check_state(s)
            raise FloatingPointError(f"non-finite derivative at t={t}")
        return buf.copy()

    events = _stop_events(bike, capsize_roll, min_margin)
    if mu < math.inf:
        grip = _grip_events(bike, Ts_f, Tr_f, mu)
        at_once = _exceeded_at_start(grip, y0)
        if at_once is not None:
            return SimulationResult(np.zeros(1), y0[None, :].copy(), at_once, 0.0)
        events += grip
    opts = dict(rtol=rtol, atol=atol, t_eval=t_eval, events=events, max_step=max_step)
    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, **opts)
    if sol.status == -1:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    reason, t_stop = "time_limit", t_end
    if sol.status == 1:
        for name, te in zip(_EVENT_REASONS, sol.t_events, strict=False):
            if te.size:
                reason, t_stop = name, float(te[0])
                break
    return SimulationResult(t=sol.t, states=sol.y.T.copy(), reason=reason, t_end=t_stop, solver=sol)
