"""The friction limit of the integrator (``cpa_gym.integrate``): the ground forces of a stage
of lanes checked against the tyres' friction coefficient.

A wheel needs a positive normal force (else it leaves the ground: ``Status.LIFT_OFF``) and a
horizontal force of at most mu times it (else it slips: ``Status.SLIP``). The forces are the
derivation's contact forces (``_kernel_lanes.contact_forces_lanes``) at the stage's state,
rates and accelerations, so the check costs one contact kernel per stage, and nothing at all
without a limit.
"""

from __future__ import annotations

import math

from numba import njit
from numba.extending import overload

from .checks import is_real, real
from .model._kernel_lanes import contact_forces_lanes, contact_forces_lanes_shared
from .model.bicycle import Status

__all__ = ["friction_limit"]


def friction_limit(friction) -> float:
    """The friction coefficient the compiled integrator takes: inf for None or inf (no
    limit), else ``friction`` checked to be a positive number (``TypeError`` /
    ``ValueError`` naming it otherwise)."""
    if friction is None or (is_real(friction) and friction == math.inf):
        return math.inf
    return real("friction", friction, 0.0, lo_open=True)


@njit(cache=True, error_model="numpy")
def _grip_check(F, mu, code):
    """Stop each running lane whose ground forces F (LANE_CONTACT rows) the tyres cannot
    supply: ``Status.LIFT_OFF`` where a wheel's normal force is not positive,
    ``Status.SLIP`` where its horizontal force exceeds ``mu`` times the normal force (a
    non-finite force: ``Status.NONFINITE``)."""
    for lane in range(F.shape[1]):
        if code[lane] != Status.OK:
            continue
        frr, ffr = F[2, lane], F[5, lane]
        for k in range(6):
            if not math.isfinite(F[k, lane]):
                code[lane] = Status.NONFINITE
        if code[lane] != Status.OK:
            continue
        if frr <= 0.0 or ffr <= 0.0:  # either wheel: leaving the ground comes first
            code[lane] = Status.LIFT_OFF
        elif math.hypot(F[0, lane], F[1, lane]) > mu * frr:
            code[lane] = Status.SLIP
        elif math.hypot(F[3, lane], F[4, lane]) > mu * ffr:
            code[lane] = Status.SLIP


@njit(cache=True, error_model="numpy")
def _fill_accelerations(X, D):
    """The contact kernels' last inputs, X[9:12], from the stage's accelerations D[0:3]."""
    for lane in range(X.shape[1]):
        X[9, lane], X[10, lane], X[11, lane] = D[0, lane], D[1, lane], D[2, lane]


@njit(cache=True, error_model="numpy")
def _add_push(F, PF):
    """The ground forces F plus a push's own share PF of them (``cpa_gym.pushing``)."""
    for k in range(6):
        for lane in range(F.shape[1]):
            F[k, lane] += PF[k, lane]


def _stage_grip(X, D, P, PB, F, mu, code, PF, pushed):
    """The ground forces at the stage whose inputs are X and accelerations D[0:3] (plus the
    push's share PF where ``pushed``), checked against the friction coefficient ``mu``
    (``_grip_check``). Compiled only (an overload, like ``_stage_derivative``: one contact
    kernel per specialisation)."""
    raise NotImplementedError("compiled code only")


@overload(_stage_grip, jit_options={"error_model": "numpy"})
def _stage_grip_impl(X, D, P, PB, F, mu, code, PF, pushed):
    if P.ndim == 1:

        def shared(X, D, P, PB, F, mu, code, PF, pushed):
            _fill_accelerations(X, D)
            contact_forces_lanes_shared(X, P, F)
            if pushed:
                _add_push(F, PF)
            _grip_check(F, mu, code)

        return shared

    def lanes(X, D, P, PB, F, mu, code, PF, pushed):
        _fill_accelerations(X, D)
        contact_forces_lanes(X, PB, F)
        if pushed:
            _add_push(F, PF)
        _grip_check(F, mu, code)

    return lanes
