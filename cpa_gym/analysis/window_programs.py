"""The programs of the balanced ceiling (``analysis.balance``): one episode's end, from a
push's onset, as a convex program on the environment's step linearised about upright straight
running (``step_map``, ``window_program``), refined on the nonlinear step by sequential
convex programming (``refine``), and its trajectories ridden in the nonlinear model with
tracking feedback (``ride_program``).

The step map is central differences of ``integrate.step_states`` (the environment's own
step, its method and substeps): no derivation of its own, and tests/test_balance.py checks
it against the matrix exponential of ``model.linear``'s complex-step linearisation. The
measures are the tasks' balanced measure (``envs.spec``), as the evaluation takes it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..actuation import actuator_constants, torque_at
from ..envs.spec import BALANCE_MAX_RMS_HEADING_DEG, BALANCE_MAX_RMS_ROLL_DEG, BALANCE_WINDOW
from ..integrate import step_states
from ..model.bicycle import (
    ALPHA,
    ALPHA_DOT,
    CHI_DOT,
    N_STATE,
    PSI,
    PSI_DOT,
    THETA,
    margin_terms_of_trig,
)
from ..params import KERNEL_INDEX

__all__ = [
    "WINDOW",
    "MAX_ROLL_RMS_DEG",
    "MAX_HEADING_RMS_DEG",
    "ACTUATORS",
    "MAP_STATES",
    "StepMap",
    "step_map",
    "window_program",
    "no_solution",
    "trajectory_maps",
    "margin_rows",
    "refine",
    "tracking_gains",
    "ride_program",
    "window_rms_deg",
]

#: s, the end of an episode that the balanced measure judges.
WINDOW = BALANCE_WINDOW
#: degrees, the largest RMS roll over that window.
MAX_ROLL_RMS_DEG = BALANCE_MAX_RMS_ROLL_DEG
#: degrees, the largest RMS heading error over that window.
MAX_HEADING_RMS_DEG = BALANCE_MAX_RMS_HEADING_DEG
#: The actuator models of the program (module docstring).
ACTUATORS = ("instant", "task", "rate-limited")
#: The states of the step map: roll, steer, their rates, heading, rear-wheel rate.
MAP_STATES = (ALPHA, PSI, ALPHA_DOT, PSI_DOT, THETA, CHI_DOT)
_ROLL, _STEER, _HEADING = 0, 1, 4
#: The weight of the whole span's mean squares in the "margin" program (``window_program``).
MARGIN_SPAN_WEIGHT = 0.1
#: The weight of the mean squared commands (N m) in both programs.
EFFORT_WEIGHT = 1e-6
#: Sequential convex programming (``refine``): the commands' first trust region (N m) and
#: its factor per program, at most this many programs, and the largest defect of a
#: trajectory of the nonlinear step (rad, rad/s, N m).
REFINE_TRUST = 0.2
REFINE_SHRINK = 0.7
REFINE_ITERATIONS = 20
REFINE_DEFECT = 1e-6
#: Central-difference step of the linearisation (rad, rad/s, N m, N).
_FD_STEP = 1e-6


@dataclasses.dataclass(frozen=True)
class StepMap:
    """z_{k+1} = Phi z_k + Gu c_k + Gp F_k: one control step of a task linearised about
    upright straight running at ``speed``. z: the deviations of ``MAP_STATES`` and, with a
    lag, the two torques acting at the step's start; c: the commands (N m); F: the push (N)."""

    Phi: np.ndarray
    Gu: np.ndarray
    Gp: np.ndarray
    speed: float
    lag: bool


def _upright(cfg, speed: float) -> np.ndarray:
    s = np.zeros(N_STATE)
    s[CHI_DOT] = speed / cfg.rim
    return s


def step_map(cfg, speed: float, actuators: str = "instant") -> StepMap:
    """The ``StepMap`` of a ``TaskConfig`` at ``speed`` (m/s): central differences of the
    environment's own step (``integrate.step_states``, its method and substeps) about
    upright running; ``actuators`` "task" and "rate-limited" add the task's ``actuator_tau``
    (the torques' state, solved exactly within the step), "instant" torques that act as
    commanded."""
    if actuators not in ACTUATORS:
        raise ValueError(f"actuators must be one of {ACTUATORS}, got {actuators!r}")
    tau = actuator_constants(cfg.actuator_tau, None)[:2]
    lag = actuators != "instant" and bool(np.any(tau > 0.0))
    f = _model(cfg, speed, lag)
    nz = len(MAP_STATES) + 2 * lag
    A, B, _ = _linearise(f, np.zeros((2, nz)), np.zeros((1, 2)), np.zeros(1))
    out = f(np.zeros((2, nz)), np.zeros((2, 2)), np.array([_FD_STEP, -_FD_STEP]))
    Gp = (out[0] - out[1]) / (2.0 * _FD_STEP)
    return StepMap(A[0], B[0], Gp, float(speed), lag)


def window_program(
    smap: StepMap,
    forces,
    cfg,
    window_steps: int,
    held_steps: int = 0,
    objective: str = "heading",
    gap=None,
) -> dict:
    """The convex program of one episode's end (module docstring) on the step map about
    upright running: from upright running, the pushes ``forces`` (N, one per control step up
    to the episode's end), the commands of the first ``held_steps`` steps zero; the smallest
    RMS heading error over the last ``window_steps`` states (those before the first force
    count as upright) with the RMS roll over them at most ``MAX_ROLL_RMS_DEG`` (``objective``
    "heading", the verdict's program); or, ``objective`` "margin", the smallest sum of the
    two mean squares each over its bound's square, and a tenth of the same over the whole
    span (a trajectory with room under both bounds that stays near upright, to ride). With
    ``gap`` (2,) N m, every command within it of the torque acting at its step's start.
    Returns {"heading_rms_deg", "roll_rms_deg", "balanceable", "commands" (n, 2), "states"
    (n + 1, nz), "status"} (a roll bound that no torque history meets: heading inf)."""
    F = np.asarray(forces, np.float64)
    if F.ndim != 1 or F.size == 0:
        raise ValueError("forces must be one number per step, at least one")
    d = np.outer(F, smap.Gp)
    return _solve(smap.Phi, smap.Gu, d, cfg, window_steps, held_steps, objective, gap=gap)


def _command_constraints(opti, Z, U, cfg, held_steps, nominal, trust, gap):
    """The commands' constraints of ``_solve``: the limits, the held first steps, the trust
    region about ``nominal`` and the ``gap`` to the lag's torques."""
    n = U.shape[1]
    for c, limit in enumerate((cfg.max_steer_torque, cfg.max_wheel_torque)):
        opti.subject_to(opti.bounded(-limit, U[c, :], limit))
        if nominal is not None:
            opti.subject_to(opti.bounded(-trust, U[c, :] - nominal[:, c].reshape(1, n), trust))
        if gap is not None and np.isfinite(gap[c]):
            dev = U[c, :] - Z[len(MAP_STATES) + c, :-1]
            opti.subject_to(opti.bounded(-gap[c], dev, gap[c]))
    if held_steps:
        opti.subject_to(U[:, : min(held_steps, n)] == 0)


def _solve(
    A,
    B,
    d,
    cfg,
    window_steps,
    held_steps,
    objective,
    nominal=None,
    trust=None,
    margin=None,
    gap=None,
) -> dict:
    """``window_program`` on z_{k+1} = A_k z_k + B_k u_k + d_k (A, B one matrix or one per
    step; d (n, nz)) from z_0 = 0; with ``nominal`` commands (n, 2) and ``trust`` (N m), the
    commands within ``trust`` of them; with ``margin`` = (m (n, 2), G (n, 2, 2)), both
    constraint-margin terms m_k + G_k (roll, steer)_k of nodes 1..n at least the task's
    ``min_margin``; with ``gap`` (2,), |U_c,k - T_c,k| <= gap_c (T the lag's states)."""
    import casadi

    n, nz = d.shape
    opti = casadi.Opti()
    Z, U = opti.variable(nz, n + 1), opti.variable(2, n)
    opti.subject_to(Z[:, 0] == 0)
    if A.ndim == 2:
        step = casadi.mtimes(casadi.DM(A), Z[:, :-1]) + casadi.mtimes(casadi.DM(B), U)
        opti.subject_to(Z[:, 1:] == step + casadi.DM(d.T))
    else:
        for k in range(n):
            opti.subject_to(
                Z[:, k + 1] == casadi.DM(A[k]) @ Z[:, k] + casadi.DM(B[k]) @ U[:, k] + d[k]
            )
    _command_constraints(opti, Z, U, cfg, held_steps, nominal, trust, gap)
    if margin is not None:
        m, G = margin
        for k in range(n):
            q = Z[[_ROLL, _STEER], k + 1]
            opti.subject_to(casadi.DM(m[k]) + casadi.DM(G[k]) @ q >= cfg.min_margin)
    w0 = max(1, n + 1 - window_steps)
    _objective(opti, Z, U, w0, window_steps, objective)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-10, "max_iter": 3000})
    try:
        sol = opti.solve()
    except RuntimeError:
        status = opti.stats()["return_status"]
        if status == "Infeasible_Problem_Detected":  # no history keeps the roll within bound
            return no_solution(status)
        raise RuntimeError(f"IPOPT did not solve the window program: {status}") from None
    return _result(cfg, sol.value(Z), sol.value(U), held_steps, w0, window_steps)


def no_solution(status: str) -> dict:
    """A window program's result where IPOPT found no torque history (``status``)."""
    return {
        "heading_rms_deg": math.inf,
        "roll_rms_deg": math.inf,
        "balanceable": False,
        "commands": None,
        "states": None,
        "status": status,
    }


def _objective(opti, Z, U, w0, window_steps, objective):
    """The objective (and for "heading" the roll bound) of ``_solve``: the window's mean
    squares of roll and heading over their bounds' squares."""
    import casadi

    n = U.shape[1]
    roll_sq = casadi.sumsqr(Z[_ROLL, w0:]) / (window_steps * math.radians(MAX_ROLL_RMS_DEG) ** 2)
    heading_sq = casadi.sumsqr(Z[_HEADING, w0:]) / (
        window_steps * math.radians(MAX_HEADING_RMS_DEG) ** 2
    )
    # a whisper of effort makes the commands unique (the wheel torque barely moves the
    # heading, and a torque history off the window's optimum is otherwise free)
    effort = EFFORT_WEIGHT * casadi.sumsqr(U) / n
    if objective == "heading":
        opti.subject_to(roll_sq <= 1.0)
        opti.minimize(heading_sq + effort)
    elif objective == "margin":
        span = (
            casadi.sumsqr(Z[_ROLL, 1:]) / math.radians(MAX_ROLL_RMS_DEG) ** 2
            + casadi.sumsqr(Z[_HEADING, 1:]) / math.radians(MAX_HEADING_RMS_DEG) ** 2
        ) / n
        opti.minimize(roll_sq + heading_sq + MARGIN_SPAN_WEIGHT * span + effort)
    else:
        raise ValueError(f"objective must be 'heading' or 'margin', got {objective!r}")


def _result(cfg, Z, U, held_steps, w0, window_steps) -> dict:
    """``_solve``'s solution as ``window_program`` returns it."""
    n = np.asarray(U).size // 2
    Zs = np.asarray(Z).reshape(-1, n + 1)
    # IPOPT's iterates meet bounds to its tolerance (1e-8): the commands as the task takes them
    limit = np.array([[cfg.max_steer_torque], [cfg.max_wheel_torque]])
    Us = np.clip(np.asarray(U).reshape(2, n), -limit, limit)
    Us[:, : min(held_steps, n)] = 0.0

    def rms(row):
        return math.degrees(math.sqrt(float(np.sum(Zs[row, w0:] ** 2)) / window_steps))

    heading, roll = rms(_HEADING), rms(_ROLL)
    return {
        "heading_rms_deg": heading,
        "roll_rms_deg": roll,
        "balanceable": heading <= MAX_HEADING_RMS_DEG,
        "commands": Us.T,
        "states": Zs.T,
        "status": "Solve_Succeeded",
    }


def _model(cfg, speed: float, lag: bool):
    """f(Z (m, nz), C (m, 2), F (m,)) -> (m, nz): the nonlinear step in the map's coordinates
    (deviations from upright running; with a lag, the torques at the step's start), rows
    batched through ``integrate.step_states``."""
    ns = len(MAP_STATES)
    s0 = _upright(cfg, speed)
    idx = list(MAP_STATES)
    tau = actuator_constants(cfg.actuator_tau, None)[:2]
    decay = np.exp(-cfg.dt / np.where(tau > 0.0, tau, np.inf))
    kw = dict(dt=cfg.dt, method=cfg.integrator, substeps=cfg.substeps, max_roll=math.pi)

    def f(Z, C, F):
        S = np.tile(s0, (Z.shape[0], 1))
        S[:, idx] += Z[:, :ns]
        act = {"start_torques": Z[:, ns:], "actuator_tau": tuple(tau)} if lag else {}
        out, _ = step_states(cfg.p, S, C[:, 0], C[:, 1], push=F, **act, **kw)
        Zn = np.empty_like(Z)
        Zn[:, :ns] = out[:, idx] - s0[idx]
        if lag:
            Zn[:, ns:] = C + (Z[:, ns:] - C) * decay
        return Zn

    return f


def trajectory_maps(cfg, smap: StepMap, Z, C, F) -> tuple:
    """(A (n, nz, nz), B (n, nz, 2), f (n, nz)): the nonlinear step linearised at every node
    (Z_k, C_k) of a trajectory (n + 1 states, n commands, the pushes F), by central
    differences in one batch, and its value there."""
    return _linearise(_model(cfg, smap.speed, smap.lag), Z, C, F)


def _linearise(f, Z, C, F) -> tuple:
    """``trajectory_maps`` of the batched step ``f`` (``_model``)."""
    Z, C, F = (np.asarray(a, np.float64) for a in (Z, C, F))
    n, nz = C.shape[0], Z.shape[1]
    m = 1 + 2 * (nz + 2)
    Zr, Cr = np.repeat(Z[:n], m, axis=0), np.repeat(C, m, axis=0)
    for i in range(nz):
        Zr[1 + 2 * i :: m, i] += _FD_STEP
        Zr[2 + 2 * i :: m, i] -= _FD_STEP
    for c in range(2):
        Cr[1 + 2 * (nz + c) :: m, c] += _FD_STEP
        Cr[2 + 2 * (nz + c) :: m, c] -= _FD_STEP
    out = f(Zr, Cr, np.repeat(F, m)).reshape(n, m, nz)
    D = (out[:, 1::2] - out[:, 2::2]) / (2.0 * _FD_STEP)  # (n, nz + 2, nz)
    return D[:, :nz].transpose(0, 2, 1), D[:, nz:].transpose(0, 2, 1), out[:, 0]


def margin_rows(cfg, Z) -> tuple:
    """(m (n, 2), G (n, 2, 2)): the two constraint-margin terms at the nodes 1..n of states Z
    (n + 1, nz) and their derivatives in (roll, steer), by central differences."""
    slam = math.sin(float(cfg.p[KERNEL_INDEX["lam"]]))

    def terms(a, p):
        return np.stack(margin_terms_of_trig(np.sin(a), np.cos(a), np.sin(p), np.cos(p), slam), -1)

    a, p = Z[1:, _ROLL], Z[1:, _STEER]
    h = _FD_STEP
    G = np.stack(
        [
            (terms(a + h, p) - terms(a - h, p)) / (2 * h),
            (terms(a, p + h) - terms(a, p - h)) / (2 * h),
        ],
        axis=-1,
    )
    m = terms(a, p) - np.einsum("kij,kj->ki", G, np.stack([a, p], -1))
    return m, G


def refine(
    cfg, smap, forces, window_steps, held_steps, program, objective="heading", gap=None
) -> dict:
    """Sequential convex programming on the nonlinear step from a window program's solution:
    linearise at every node of the last solution (``trajectory_maps``, and the constraint
    margin, ``margin_rows``, which the task ends an episode at), solve the program again with
    the commands within a trust region of the last ones (shrinking by ``REFINE_SHRINK`` per
    program; with ``gap``, as ``window_program`` takes it), until the solution is a trajectory
    of the nonlinear step (largest defect below ``REFINE_DEFECT``). Returns the last program's
    result with "defect", "iterations" and "converged" (its verdict is the nonlinear model's
    only then)."""
    F = np.asarray(forces, np.float64)
    Z, C = program["states"], program["commands"]
    trust, f = REFINE_TRUST, _model(cfg, smap.speed, smap.lag)
    r = dict(program)
    for it in range(1, REFINE_ITERATIONS + 1):
        A, B, fz = trajectory_maps(cfg, smap, Z, C, F)
        d = fz - np.einsum("kij,kj->ki", A, Z[:-1]) - np.einsum("kij,kj->ki", B, C)
        margin = margin_rows(cfg, Z)
        r = _solve(A, B, d, cfg, window_steps, held_steps, objective, C, trust, margin, gap)
        if r["commands"] is None:
            break
        Z, C = r["states"], r["commands"]
        defect = float(np.max(np.abs(f(Z[:-1], C, F) - Z[1:])))
        r.update(defect=defect, iterations=it)
        if defect < REFINE_DEFECT:
            r["converged"] = True
            return r
        trust *= REFINE_SHRINK
    r["converged"] = False
    return r


def tracking_gains(A, B) -> np.ndarray:
    """Finite-horizon discrete LQR gains (n, 2, nz) along a trajectory's step maps A (n, nz,
    nz), B (n, nz, 2): the feedback with which ``ride_program`` holds the nonlinear model on
    a program's trajectory (any stabilising gains would do; these weigh roll and heading
    most)."""
    n, nz = A.shape[0], A.shape[1]
    Q = np.diag([100.0, 10.0, 1.0, 0.1, 100.0, 1.0] + [0.01] * (nz - len(MAP_STATES)))
    R = 10.0 * np.eye(2)
    P, K = Q.copy(), np.empty((n, 2, nz))
    for k in range(n - 1, -1, -1):
        BP = B[k].T @ P
        K[k] = np.linalg.solve(R + BP @ B[k], BP @ A[k])
        P = Q + A[k].T @ P @ (A[k] - B[k] @ K[k])
    return K


def _ride_step(cfg, s, command, T, tau, rate, push, rate_limit):
    """One step of ``ride_program``: (state, status, torques at its end)."""
    kw = {}
    if tau is not None:
        kw = {"start_torques": T, "actuator_tau": tuple(tau)}
        kw["torque_rate_limit"] = tuple(rate) if rate_limit else None
    s, status = step_states(
        cfg.p,
        s,
        command[0],
        command[1],
        dt=cfg.dt,
        method=cfg.integrator,
        substeps=cfg.substeps,
        max_roll=cfg.max_roll,
        min_margin=cfg.min_margin,
        push=push,
        **kw,
    )
    if tau is not None:
        T = np.array([torque_at(T[c], command[c], cfg.dt, tau[c], rate[c]) for c in range(2)])
    return s, status, T


def ride_program(
    cfg,
    smap: StepMap,
    program: dict,
    forces,
    actuators: str,
    maps=None,
    feedback: bool = True,
    rate_limit: bool = False,
) -> dict:
    """Ride a window program's trajectory in the nonlinear model (the environment's own step,
    ``integrate.step_states``, with the pushes ``forces`` and, with ``actuators`` "task" or
    "rate-limited", the task's delay and lag): each command is the program's plus
    ``tracking_gains`` times the predicted deviation from the program's state at the step it
    acts in, clipped to the limits. A command is decided ``action_delay`` steps before it
    acts, from the state then, as a controller of the task decides it, predicted on the step
    maps ``maps`` = (A, B) of the trajectory, else ``smap``'s. ``feedback`` False: the
    program's commands alone; ``rate_limit``: with the task's ``torque_rate_limit`` too,
    which the programs leave out. Returns the roll and heading (rad) after each step and how
    the ride ended ("" if it did not)."""
    F = np.asarray(forces, np.float64)
    C, Zp = program["commands"], program["states"]
    n, nz, ns = F.size, smap.Phi.shape[0], len(MAP_STATES)
    A, B = maps if maps is not None else (np.tile(smap.Phi, (n, 1, 1)), np.tile(smap.Gu, (n, 1, 1)))
    d = 0 if actuators == "instant" else cfg.action_delay
    act = actuator_constants(cfg.actuator_tau, cfg.torque_rate_limit if rate_limit else None)
    tau, rate = (act[:2], act[2:]) if smap.lag else (None, None)
    K = tracking_gains(A, B) if feedback else np.zeros((n, 2, nz))
    limit = np.array([cfg.max_steer_torque, cfg.max_wheel_torque])
    s0 = _upright(cfg, smap.speed)
    s, z, T = s0.copy(), np.zeros(nz), np.zeros(2)
    acting = np.zeros((n + d, 2))  # the command acting at each step (zero before the first)
    idx = list(MAP_STATES)
    roll, heading, ended = [], [], ""
    for j in range(n):
        if j + d < n:  # decide the command of step j + d from the state now
            dz = z - Zp[j]
            for i in range(j, j + d):
                dz = A[i] @ dz + B[i] @ (acting[i] - C[i])
            acting[j + d] = np.clip(C[j + d] - K[j + d] @ dz, -limit, limit)
        s, status, T = _ride_step(cfg, s, acting[j], T, tau, rate, F[j], rate_limit)
        roll.append(s[ALPHA])
        heading.append(s[THETA])
        if status != 0 or not np.all(np.isfinite(s)):
            ended = getattr(status, "name", str(status)).lower()
            break
        z[:ns] = s[idx] - s0[idx]
        if tau is not None:
            z[ns:] = T
    return {"roll": np.array(roll), "heading": np.array(heading), "ended": ended}


def window_rms_deg(x, window_steps: int) -> float:
    """RMS (deg) of the last ``window_steps`` of ``x`` (rad), steps before it counting as 0."""
    x = np.asarray(x, np.float64)[-window_steps:]
    return math.degrees(math.sqrt(float(np.sum(x**2)) / window_steps))
