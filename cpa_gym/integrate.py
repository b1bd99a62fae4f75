"""Time integration: a compiled fixed-step explicit Runge-Kutta integrator over blocks of
lanes (what the environments use). The ``solve_ivp`` reference with capsize and singularity
events (``simulate``) is ``cpa_gym.reference``.

The fixed-step method is chosen by measurement (``benchmarks/bench_integrators.py``): over a
0.02 s control step with constant torques, Verner's 8th-order "most efficient" method in one
step (12 derivative evaluations) tracks DOP853 at rtol = atol = 1e-13 to ~1e-11 rad of roll
over 2 s with random torques, where RK4 with 4 substeps (16 evaluations) was ~3e-6.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange
from numba.extending import overload

from .actuation import actuator_torques, any_lag, step_actuators
from .friction import _stage_grip, friction_limit
from .model._kernel_lanes import accel_lanes, dependent_lanes, derivative_lanes_shared
from .model.bicycle import (
    ALPHA,
    ALPHA_DOT,
    CHI,
    CHI_DOT,
    CHI_F,
    N_STATE,
    PSI,
    PSI_DOT,
    SINGULAR_EPS,
    THETA,
    Status,
    margin_from_trig,
)
from .model.bicycle import X as X_
from .model.bicycle import Y as Y_
from .params import KERNEL_INDEX
from .pushing import any_push, push_forces_of, stage_push
from .tableaux import TABLEAUX, Tableau

__all__ = [
    "erk_batch",
    "erk_batch_threaded",
    "step_states",
    "METHODS",
    "DEFAULT_METHOD",
    "DEFAULT_DT",
    "DEFAULT_SUBSTEPS",
    "BLOCK",
    "tableau",
]

#: The fixed-step methods the environments can use (Butcher tableaux, ``cpa_gym.tableaux``).
METHODS = tuple(TABLEAUX)
#: Control period, method and steps per control period used by the environments.
DEFAULT_DT = 0.02
DEFAULT_METHOD = "vern8"
DEFAULT_SUBSTEPS = 1


def tableau(method: str) -> Tableau:
    """The Butcher tableau of a fixed-step method by name (``METHODS``)."""
    if not isinstance(method, str):
        raise TypeError(f"method must be a string, one of {METHODS}, got {type(method).__name__}")
    if method not in TABLEAUX:
        raise ValueError(f"unknown integration method {method!r}; known: {METHODS}")
    return TABLEAUX[method]


# --------------------------------------------------------------------------- block ERK
#: Lanes integrated together: the lane kernel vectorises across them, and a block's scratch
#: arrays (about 30 rows of BLOCK doubles) stay in the L1/L2 cache.
BLOCK = 64

_HALF_PI = 0.5 * math.pi
_LAM = KERNEL_INDEX["lam"]


@njit(cache=True, error_model="numpy")
def _combine(Y, K, coef, ns, h, Z):
    """Z = Y + h sum_{j < ns} coef[j] K[j], lane by lane (terms with coef[j] = 0 skipped)."""
    nb = Y.shape[1]
    for r in range(N_STATE):
        for lane in range(nb):
            Z[r, lane] = 0.0
        for j in range(ns):
            a = coef[j]
            if a != 0.0:
                for lane in range(nb):
                    Z[r, lane] += a * K[j, r, lane]
        for lane in range(nb):
            Z[r, lane] = Y[r, lane] + h * Z[r, lane]


@njit(cache=True, error_model="numpy")
def _stage_inputs(Z, T, i0, slam, min_margin, code, X):
    """The lane-kernel inputs X of stage state Z, lane by lane; a lane that leaves the
    model's domain (as state_derivative_into checks it) is stopped in ``code``."""
    nb = Z.shape[1]
    for lane in range(nb):
        if code[lane] == Status.OK:
            for r in range(N_STATE):
                if not math.isfinite(Z[r, lane]):
                    code[lane] = Status.NONFINITE
            if code[lane] == Status.OK:
                al, ps = Z[ALPHA, lane], Z[PSI, lane]
                if abs(al) >= _HALF_PI:
                    code[lane] = Status.CAPSIZE
                else:
                    sa, ca, sp, cp = math.sin(al), math.cos(al), math.sin(ps), math.cos(ps)
                    if margin_from_trig(sa, ca, sp, cp, slam[lane]) < min_margin:
                        code[lane] = Status.SINGULAR
        if code[lane] == Status.OK:
            X[0, lane], X[1, lane], X[2, lane], X[3, lane] = sa, ca, sp, cp
            X[4, lane], X[5, lane], X[6, lane] = (
                Z[ALPHA_DOT, lane],
                Z[PSI_DOT, lane],
                Z[CHI_DOT, lane],
            )
            X[7, lane], X[8, lane] = T[i0 + lane, 0], T[i0 + lane, 1]
        else:  # a stopped lane rides along at a harmless point
            X[0, lane], X[1, lane], X[2, lane], X[3, lane] = 0.0, 1.0, 0.0, 1.0
            X[4, lane], X[5, lane], X[6, lane], X[7, lane], X[8, lane] = 0.0, 0.0, 0.0, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def _stage_rates(Z, D, K, s, code):
    """K[s] from stage state Z and the lane kernel's outputs D; a lane whose derivative is
    not finite is stopped in ``code``."""
    nb = Z.shape[1]
    for lane in range(nb):
        th = Z[THETA, lane]
        ct, sn = math.cos(th), math.sin(th)
        K[s, X_, lane] = D[5, lane] * ct - D[6, lane] * sn
        K[s, Y_, lane] = D[5, lane] * sn + D[6, lane] * ct
        K[s, THETA, lane] = D[3, lane]
        K[s, CHI_F, lane] = D[4, lane]
        K[s, ALPHA, lane] = Z[ALPHA_DOT, lane]
        K[s, PSI, lane] = Z[PSI_DOT, lane]
        K[s, CHI, lane] = Z[CHI_DOT, lane]
        K[s, ALPHA_DOT, lane] = D[0, lane]
        K[s, PSI_DOT, lane] = D[1, lane]
        K[s, CHI_DOT, lane] = D[2, lane]
        if code[lane] == Status.OK:
            for r in range(N_STATE):
                if not math.isfinite(K[s, r, lane]):
                    code[lane] = Status.NONFINITE


@njit(cache=True, error_model="numpy")
def _stage_derivative_shared(X, Z, p, D, K, s, code):
    """Stage ``s``'s derivatives K[s], every lane riding the bicycle ``p``."""
    derivative_lanes_shared(X, p, D)
    _stage_rates(Z, D, K, s, code)


@njit(cache=True, error_model="numpy")
def _stage_derivative_lanes(X, Z, PB, DA, DB, D, K, s, code):
    """Stage ``s``'s derivatives K[s], lane lane riding the bicycle of column PB[:, lane]."""
    nb = Z.shape[1]
    accel_lanes(X, PB, DA)
    dependent_lanes(X, PB, DB)
    for lane in range(nb):
        D[0, lane], D[1, lane], D[2, lane] = DA[0, lane], DA[1, lane], DA[2, lane]
        D[3, lane], D[4, lane], D[5, lane], D[6, lane] = (
            DB[0, lane],
            DB[1, lane],
            DB[2, lane],
            DB[3, lane],
        )
    _stage_rates(Z, D, K, s, code)


def _stage_derivative(X, Z, P, PB, DA, DB, D, K, s, code):
    """Stage ``s``'s derivatives K[s]: ``_stage_derivative_shared`` when P is one vector
    (N_PARAMS,), ``_stage_derivative_lanes`` when it is (N, N_PARAMS). Compiled only (an
    overload): the choice is made when numba types P, so each specialisation of the block
    compiles one lane kernel, not both (a run-time branch compiles, and LLVM inlines, both)."""
    raise NotImplementedError("compiled code only")


@overload(_stage_derivative, jit_options={"error_model": "numpy"})
def _stage_derivative_impl(X, Z, P, PB, DA, DB, D, K, s, code):
    if P.ndim == 1:
        return lambda X, Z, P, PB, DA, DB, D, K, s, code: _stage_derivative_shared(
            X, Z, P, D, K, s, code
        )
    return lambda X, Z, P, PB, DA, DB, D, K, s, code: _stage_derivative_lanes(
        X, Z, PB, DA, DB, D, K, s, code
    )


def _block_parameters(P, i0, nb):
    """(PB, DA, DB, sin(caster) per lane) of rows i0..i0+nb-1: for one bicycle (P
    (N_PARAMS,)) only the caster, for a bicycle per row (P (N, N_PARAMS)) also this block's
    parameters, one column per lane, and the per-lane kernel outputs. Compiled only."""
    raise NotImplementedError("compiled code only")


@overload(_block_parameters, jit_options={"error_model": "numpy"})
def _block_parameters_impl(P, i0, nb):
    if P.ndim == 1:

        def shared(P, i0, nb):
            slam = np.empty(nb)
            s0 = math.sin(P[_LAM])
            for lane in range(nb):
                slam[lane] = s0
            return np.empty((1, 1)), np.empty((1, 1)), np.empty((1, 1)), slam  # unused

        return shared

    def lanes(P, i0, nb):
        PB = np.empty((P.shape[1], nb))
        slam = np.empty(nb)
        for lane in range(nb):
            for r in range(P.shape[1]):
                PB[r, lane] = P[i0 + lane, r]
            slam[lane] = math.sin(PB[_LAM, lane])
        return PB, np.empty((3, nb)), np.empty((4, nb)), slam

    return lanes


@njit(cache=True, error_model="numpy")
def _accept(Y, Z, slam, max_roll, min_margin, code):
    """Accept the substep's new state Z into Y lane by lane, stopping a lane whose state is
    not finite (Y kept) or is past ``max_roll`` / below ``min_margin`` (Y = Z)."""
    for lane in range(Y.shape[1]):
        if code[lane] != Status.OK:
            continue
        for r in range(N_STATE):
            if not math.isfinite(Z[r, lane]):
                code[lane] = Status.NONFINITE
        if code[lane] != Status.OK:
            continue
        for r in range(N_STATE):
            Y[r, lane] = Z[r, lane]
        al, ps = Y[ALPHA, lane], Y[PSI, lane]
        if abs(al) > max_roll:
            code[lane] = Status.CAPSIZE
        elif (
            margin_from_trig(math.sin(al), math.cos(al), math.sin(ps), math.cos(ps), slam[lane])
            < min_margin
        ):
            code[lane] = Status.SINGULAR


@njit(cache=True, error_model="numpy")
def _load_block(S, T, i0, nb, Y, code):
    for lane in range(nb):
        for r in range(N_STATE):
            Y[r, lane] = S[i0 + lane, r]
        code[lane] = Status.OK
        if not (math.isfinite(T[i0 + lane, 0]) and math.isfinite(T[i0 + lane, 1])):
            code[lane] = Status.NONFINITE


@njit(cache=True, error_model="numpy")
def _store_block(Y, code, i0, nb, out, status):
    for lane in range(nb):
        for r in range(N_STATE):
            out[i0 + lane, r] = Y[r, lane]
        status[i0 + lane] = code[lane]


@njit(cache=True)
def _stage_times(A):
    """The stage times of tableau A, as fractions of the step (the row sums, in order)."""
    cs = np.zeros(A.shape[0])
    for s in range(A.shape[0]):
        for j in range(s):
            cs[s] += A[s, j]
    return cs


@njit(cache=True, error_model="numpy")
def _erk_block(
    S, T, P, A, b, h, substeps, max_roll, min_margin, mu, T0, act, FP, out, status, i0, i1
):
    """Rows i0..i1-1 of ``erk_batch``, as one structure-of-arrays block of lanes. P is one
    vector (N_PARAMS,) for every row or (N, N_PARAMS), row i riding the bicycle P[i]; numba
    compiles the block once for each. With a finite friction coefficient ``mu`` the ground
    forces are checked at every stage and at every accepted state (``_stage_grip``); with
    mu = inf nothing of that runs, so the arithmetic is the frictionless one bit for bit.
    ``act``: the actuators' (tau_steer, tau_wheel, rate_steer, rate_wheel), (1, 4) for every
    row or (N, 4) one row each (``cpa_gym.actuation``): with a lag or a rate limit in the
    block, T is the command and the torque at each stage time is the actuators' exact
    response from T0 (the torques at the step's start); with neither (0, 0, inf, inf), T acts
    as it is and T0 is not read. ``FP`` (N,) or empty: each row's push (``cpa_gym.pushing``)."""
    nb = i1 - i0
    st = A.shape[0]
    grip = mu < math.inf
    lagged = any_lag(act, i0, nb)
    pushed = any_push(FP, i0, nb)
    PF = np.zeros((6, nb))  # a push's own share of the ground forces
    TS = np.empty((nb, 2))  # the stage's torques, with actuators
    cs = _stage_times(A)
    Y = np.empty((N_STATE, nb))  # accepted state, one column per lane
    Z = np.empty((N_STATE, nb))  # stage state
    K = np.empty((st, N_STATE, nb))  # stage derivatives
    X = np.empty((12, nb))  # lane-kernel inputs (LANE_INPUTS, then the accelerations)
    D = np.empty((7, nb))  # lane-kernel outputs (LANE_DERIVATIVE)
    F = np.empty((6, nb))  # ground forces (LANE_CONTACT), with a friction limit only
    code = np.empty(nb, dtype=np.int64)
    PB, DA, DB, slam = _block_parameters(P, i0, nb)
    _load_block(S, T, i0, nb, Y, code)
    for j in range(substeps):
        for s in range(st):
            _combine(Y, K, A[s], s, h, Z)  # stage state
            if lagged:
                actuator_torques(T0, T, i0, nb, (j + cs[s]) * h, act, TS)
                _stage_inputs(Z, TS, 0, slam, min_margin, code, X)
            else:
                _stage_inputs(Z, T, i0, slam, min_margin, code, X)
            _stage_derivative(X, Z, P, PB, DA, DB, D, K, s, code)
            if pushed:
                stage_push(X, P, PB, FP, i0, D, K, s, code, PF)
            if grip:
                _stage_grip(X, D, P, PB, F, mu, code, PF, pushed)
        _combine(Y, K, b, st, h, Z)  # new state, accepted lane by lane below
        _accept(Y, Z, slam, max_roll, min_margin, code)
        if grip:
            # The accepted state with the torques acting there (what the environment's
            # info reports): one more derivative, into K[0], which the next substep
            # overwrites before reading it.
            if lagged:
                actuator_torques(T0, T, i0, nb, (j + 1) * h, act, TS)
                _stage_inputs(Y, TS, 0, slam, min_margin, code, X)
            else:
                _stage_inputs(Y, T, i0, slam, min_margin, code, X)
            _stage_derivative(X, Y, P, PB, DA, DB, D, K, 0, code)
            if pushed:
                stage_push(X, P, PB, FP, i0, D, K, 0, code, PF)
            _stage_grip(X, D, P, PB, F, mu, code, PF, pushed)
    _store_block(Y, code, i0, nb, out, status)


@njit(cache=True)
def _erk(S, T, P, A, b, dt, substeps, max_roll, min_margin, mu, T0, act, FP, out, status):
    n = S.shape[0]
    h = dt / substeps
    for i0 in range(0, n, BLOCK):
        i1 = min(i0 + BLOCK, n)
        _erk_block(
            S, T, P, A, b, h, substeps, max_roll, min_margin, mu, T0, act, FP, out, status, i0, i1
        )


@njit(cache=True, parallel=True)
def _erk_threaded(S, T, P, A, b, dt, substeps, max_roll, min_margin, mu, T0, act, FP, out, status):
    n = S.shape[0]
    h = dt / substeps
    nblocks = (n + BLOCK - 1) // BLOCK
    for k in prange(nblocks):
        i0 = k * BLOCK
        i1 = min(i0 + BLOCK, n)
        _erk_block(
            S, T, P, A, b, h, substeps, max_roll, min_margin, mu, T0, act, FP, out, status, i0, i1
        )


def integrator_parameters(p):
    """``p`` as the compiled integrator takes it: one vector (N_PARAMS,) when it is one
    bicycle for every row ((N_PARAMS,) or (1, N_PARAMS)), else (N, N_PARAMS) unchanged."""
    return p[0] if p.ndim == 2 and p.shape[0] == 1 else p


def erk_batch(
    S,
    T,
    p,
    A,
    b,
    dt,
    substeps,
    max_roll,
    min_margin,
    out,
    status,
    friction=None,
    start_torques=None,
    actuator_tau=None,
    torque_rate_limit=None,
    push=None,
):
    """One control step of ``dt`` for every row: ``substeps`` explicit Runge-Kutta steps of
    the tableau (A, b) with the torques held constant.

    S (N, 10) states, T (N, 2) torques (steer, wheel), p the parameters: one vector
    (N_PARAMS,) shared by all rows, or (1, N_PARAMS) the same, or (N, N_PARAMS), one bicycle
    per row; writes out (N, 10) and status (N,). A row that leaves the model's domain or the
    limits stops where it is: out holds its last accepted state (the start of the failing
    substep, or the first substep state past ``max_roll`` / below ``min_margin``) and status
    says why (``Status``). Rows are independent: any N, any split into blocks, gives each
    row the same bits, and a row with its own parameter vector gets the bits of a one-row
    call with that vector shared.

    ``friction`` (μ, default None: no limit) bounds what the ground can supply: at every
    stage of every substep, and at every accepted state with the same torques, a wheel whose
    normal force is not positive stops its row with ``Status.LIFT_OFF``, one whose horizontal
    force exceeds μ times its normal force with ``Status.SLIP`` (at a stage: out holds the
    start of that substep; at an accepted state: that state).

    ``actuator_tau`` (s) and ``torque_rate_limit`` (N m/s), each None, one number or a
    (steer, wheel) pair, put actuators between T and the bicycle (``cpa_gym.actuation``):
    T is then the command, ``start_torques`` (N, 2; default zeros) the torques acting at the
    step's start, and every stage sees the actuators' exact torque at its time.

    ``push`` (N,) or one number (N; default None: none): a horizontal force on the rear
    frame at its mass centre, perpendicular to the heading, positive to the left, constant
    over the step (``cpa_gym.pushing``); it enters the friction check too."""
    mu = friction_limit(friction)
    T0, act = step_actuators(T, start_torques, actuator_tau, torque_rate_limit)
    P = integrator_parameters(p)
    FP = push_forces_of(push, S.shape[0])
    _erk(S, T, P, A, b, dt, substeps, max_roll, min_margin, mu, T0, act, FP, out, status)


def erk_batch_threaded(
    S,
    T,
    p,
    A,
    b,
    dt,
    substeps,
    max_roll,
    min_margin,
    out,
    status,
    friction=None,
    start_torques=None,
    actuator_tau=None,
    torque_rate_limit=None,
    push=None,
):
    """``erk_batch`` with its blocks spread over numba's threads (``cpa_gym.threads``);
    bitwise the same result."""
    mu = friction_limit(friction)
    T0, act = step_actuators(T, start_torques, actuator_tau, torque_rate_limit)
    P = integrator_parameters(p)
    FP = push_forces_of(push, S.shape[0])
    _erk_threaded(S, T, P, A, b, dt, substeps, max_roll, min_margin, mu, T0, act, FP, out, status)


def step_states(
    p,
    states,
    steer_torque=0.0,
    wheel_torque=0.0,
    dt: float = DEFAULT_DT,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
    max_roll: float = 0.5 * math.pi,
    min_margin: float = SINGULAR_EPS,
    friction: float | None = None,
    start_torques=None,
    actuator_tau=None,
    torque_rate_limit=None,
    push=None,
):
    """One control step of ``erk_batch`` from Python: states (10,) or (N, 10), torques scalars
    or (N,) (the commands, with actuators), ``friction``, ``actuator_tau`` and
    ``torque_rate_limit`` and ``push`` as ``erk_batch`` takes them, ``start_torques``
    (steer, wheel) or (N, 2); returns (new states, ``Status`` codes) of the same leading shape."""
    S = np.ascontiguousarray(states, dtype=np.float64)
    single = S.ndim == 1
    S = np.atleast_2d(S)
    if S.ndim != 2 or S.shape[1] != N_STATE:
        raise ValueError(f"states must have shape (10,) or (N, 10), got {np.shape(states)}")
    n = S.shape[0]
    T = np.empty((n, 2))
    T[:, 0] = np.broadcast_to(np.asarray(steer_torque, dtype=np.float64), (n,))
    T[:, 1] = np.broadcast_to(np.asarray(wheel_torque, dtype=np.float64), (n,))
    tb = tableau(method)
    out = np.empty_like(S)
    status = np.zeros(n, dtype=np.int64)
    erk_batch(
        S,
        T,
        np.ascontiguousarray(p, dtype=np.float64),
        tb.A,
        tb.b,
        float(dt),
        int(substeps),
        float(max_roll),
        float(min_margin),
        out,
        status,
        friction,
        None if start_torques is None else np.broadcast_to(start_torques, (n, 2)),
        actuator_tau,
        torque_rate_limit,
        push,
    )
    if single:
        return out[0], Status(int(status[0]))
    return out, status
