"""The balanced ceiling under pushes (``analysis balance``): which episodes of a pushed task
any controller could end balanced.

An episode is *balanced* when, over its last ``WINDOW`` seconds, the RMS roll is at most
``MAX_ROLL_RMS_DEG`` and the RMS heading error at most ``MAX_HEADING_RMS_DEG`` (and the speed
within 5 % of the target; the measure of ``cpa_gym_agents.rollouts.metrics``, whose
constants these are). A push that lands shortly before or inside that window leaves a
controller little time: it must catch the roll without turning away from its heading,
and at the slow end it cannot do both.

For each episode of an evaluation (its seeds and target speeds, as ``cpa_gym_agents
evaluate`` runs them) the episode's own pulses are read from its push stream
(``envs.pushes.PushSchedule``: they depend on the seed alone, not on what the controller
does). From the onset of the first pulse in the episode's last ``span`` seconds the
question is a convex program on the environment's step linearised about upright straight
running at the target speed (``step_map``): the smallest RMS heading error over the window
with the RMS roll at most its bound, the torques within the task's limits. The episode is
*balanceable* where that smallest heading error is within its bound. The program is generous
to the controller in every respect but one, so the share of balanceable episodes is an upper
bound on what any controller balances (``ceiling`` of the report):

- at that onset the bicycle runs upright and straight on its heading at its target speed
  (earlier pulses fully absorbed, the start's transient gone; the state a balanced ride
  is in, and for a push of random sign the best a controller that cannot foresee it holds);
- from that onset on the controller knows every pulse of the episode, its force and length;
- no noise, no bias, no friction limit, no rate limit; the speed criterion is not asked
  (a lateral push does not change the speed to first order);
- the actuators: ``"instant"`` torques that act at once (no actuator is faster), and
  ``"task"`` the task's ``action_delay`` and ``actuator_tau`` (the rate limit left out).

The one respect in which it is not generous is the linearisation: a roll of a few degrees
and a heading error of a few degrees, where it is accurate to second order; the commands of
a balanceable verdict are ridden in ``CPABicycleEnv`` with the same pulse (``ride_commands``)
and its measures compared (tests/test_balance.py).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from pathlib import Path

import numpy as np

from ..actuation import actuator_constants, torque_at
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
from .commands import UsageError, write_json

__all__ = [
    "WINDOW",
    "MAX_ROLL_RMS_DEG",
    "MAX_HEADING_RMS_DEG",
    "ACTUATORS",
    "StepMap",
    "step_map",
    "window_program",
    "trajectory_maps",
    "margin_rows",
    "refine",
    "episode_pushes",
    "tracking_gains",
    "ride_program",
    "window_rms_deg",
    "balance_ceiling",
    "cmd_balance",
]

#: s, the end of an episode that the balanced measure judges.
WINDOW = 2.0
#: degrees, the largest RMS roll over that window.
MAX_ROLL_RMS_DEG = 2.0
#: degrees, the largest RMS heading error over that window.
MAX_HEADING_RMS_DEG = 5.0
#: The actuator models of the program (module docstring).
ACTUATORS = ("instant", "task")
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
    upright running; ``actuators`` "task" adds the task's ``actuator_tau`` (the torques'
    state, solved exactly within the step), "instant" torques that act as commanded."""
    if actuators not in ACTUATORS:
        raise ValueError(f"actuators must be one of {ACTUATORS}, got {actuators!r}")
    tau = actuator_constants(cfg.actuator_tau, None)[:2]
    lag = actuators == "task" and bool(np.any(tau > 0.0))
    s0, ns = _upright(cfg, speed), len(MAP_STATES)
    nz = ns + 2 * lag
    decay = np.where(tau > 0.0, np.exp(-cfg.dt / np.where(tau > 0.0, tau, 1.0)), 0.0)
    kw = dict(dt=cfg.dt, method=cfg.integrator, substeps=cfg.substeps, max_roll=math.pi)

    def f(z, c, push):
        s = s0.copy()
        s[list(MAP_STATES)] += z[:ns]
        if lag:
            out, _ = step_states(
                cfg.p, s, c[0], c[1], start_torques=z[ns:], actuator_tau=tuple(tau), push=push, **kw
            )
        else:
            out, _ = step_states(cfg.p, s, c[0], c[1], push=push, **kw)
        zn = np.empty(nz)
        zn[:ns] = out[list(MAP_STATES)] - s0[list(MAP_STATES)]
        if lag:
            zn[ns:] = c + (z[ns:] - c) * decay
        return zn

    def diff(g, n):
        e = np.eye(n) * _FD_STEP
        return np.column_stack([(g(e[i]) - g(-e[i])) / (2.0 * _FD_STEP) for i in range(n)])

    z0, c0 = np.zeros(nz), np.zeros(2)
    Phi = diff(lambda d: f(z0 + d, c0, 0.0), nz)
    Gu = diff(lambda d: f(z0, c0 + d, 0.0), 2)
    Gp = diff(lambda d: f(z0, c0, float(d[0])), 1)[:, 0]
    return StepMap(Phi, Gu, Gp, float(speed), lag)


def window_program(
    smap: StepMap, forces, cfg, window_steps: int, held_steps: int = 0, objective: str = "heading"
) -> dict:
    """The convex program of one episode's end (module docstring) on the step map about
    upright running: from upright running, the pushes ``forces`` (N, one per control step up
    to the episode's end), the commands of the first ``held_steps`` steps zero; the smallest
    RMS heading error over the last ``window_steps`` states (those before the first force
    count as upright) with the RMS roll over them at most ``MAX_ROLL_RMS_DEG`` (``objective``
    "heading", the verdict's program); or, ``objective`` "margin", the smallest sum of the
    two mean squares each over its bound's square, and a tenth of the same over the whole
    span (a trajectory with room under both bounds that stays near upright, to ride).
    Returns {"heading_rms_deg", "roll_rms_deg", "balanceable", "commands" (n, 2), "states"
    (n + 1, nz), "status"} (a roll bound that no torque history meets: heading inf)."""
    F = np.asarray(forces, np.float64)
    if F.ndim != 1 or F.size == 0:
        raise ValueError("forces must be one number per step, at least one")
    d = np.outer(F, smap.Gp)
    return _solve(smap.Phi, smap.Gu, d, cfg, window_steps, held_steps, objective)


def _solve(
    A, B, d, cfg, window_steps, held_steps, objective, nominal=None, trust=None, margin=None
) -> dict:
    """``window_program`` on z_{k+1} = A_k z_k + B_k u_k + d_k (A, B one matrix or one per
    step; d (n, nz)) from z_0 = 0; with ``nominal`` commands (n, 2) and ``trust`` (N m), the
    commands within ``trust`` of them; with ``margin`` = (m (n, 2), G (n, 2, 2)), both
    constraint-margin terms m_k + G_k (roll, steer)_k of nodes 1..n at least the task's
    ``min_margin``."""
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
    for c, limit in enumerate((cfg.max_steer_torque, cfg.max_wheel_torque)):
        opti.subject_to(opti.bounded(-limit, U[c, :], limit))
        if nominal is not None:
            opti.subject_to(opti.bounded(-trust, U[c, :] - nominal[:, c].reshape(1, n), trust))
    if held_steps:
        opti.subject_to(U[:, : min(held_steps, n)] == 0)
    if margin is not None:
        m, G = margin
        for k in range(n):
            q = Z[[_ROLL, _STEER], k + 1]
            opti.subject_to(casadi.DM(m[k]) + casadi.DM(G[k]) @ q >= cfg.min_margin)
    w0 = max(1, n + 1 - window_steps)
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
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-10, "max_iter": 3000})
    try:
        sol = opti.solve()
    except RuntimeError:
        status = opti.stats()["return_status"]
        if status == "Infeasible_Problem_Detected":  # no history keeps the roll within bound
            return {
                "heading_rms_deg": math.inf,
                "roll_rms_deg": math.inf,
                "balanceable": False,
                "commands": None,
                "states": None,
                "status": status,
            }
        raise RuntimeError(f"IPOPT did not solve the window program: {status}") from None
    Zs = np.asarray(sol.value(Z)).reshape(nz, n + 1)
    # IPOPT's iterates meet bounds to its tolerance (1e-8): the commands as the task takes them
    limit = np.array([[cfg.max_steer_torque], [cfg.max_wheel_torque]])
    Us = np.clip(np.asarray(sol.value(U)).reshape(2, n), -limit, limit)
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


def _model(cfg, smap: StepMap):
    """f(Z (m, nz), C (m, 2), F (m,)) -> (m, nz): the nonlinear step in the map's coordinates
    (deviations from upright running; with a lag, the torques at the step's start), rows
    batched through ``integrate.step_states``."""
    ns = len(MAP_STATES)
    s0 = _upright(cfg, smap.speed)
    idx = list(MAP_STATES)
    tau = actuator_constants(cfg.actuator_tau, None)[:2]
    decay = np.exp(-cfg.dt / np.where(tau > 0.0, tau, np.inf))
    kw = dict(dt=cfg.dt, method=cfg.integrator, substeps=cfg.substeps, max_roll=math.pi)

    def f(Z, C, F):
        S = np.tile(s0, (Z.shape[0], 1))
        S[:, idx] += Z[:, :ns]
        lag = {"start_torques": Z[:, ns:], "actuator_tau": tuple(tau)} if smap.lag else {}
        out, _ = step_states(cfg.p, S, C[:, 0], C[:, 1], push=F, **lag, **kw)
        Zn = np.empty_like(Z)
        Zn[:, :ns] = out[:, idx] - s0[idx]
        if smap.lag:
            Zn[:, ns:] = C + (Z[:, ns:] - C) * decay
        return Zn

    return f


def trajectory_maps(cfg, smap: StepMap, Z, C, F) -> tuple:
    """(A (n, nz, nz), B (n, nz, 2), f (n, nz)): the nonlinear step linearised at every node
    (Z_k, C_k) of a trajectory (n + 1 states, n commands, the pushes F), by central
    differences in one batch, and its value there."""
    f = _model(cfg, smap)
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


def refine(cfg, smap, forces, window_steps, held_steps, program, objective="heading") -> dict:
    """Sequential convex programming on the nonlinear step from a window program's solution:
    linearise at every node of the last solution (``trajectory_maps``, and the constraint
    margin, ``margin_rows``, which the task ends an episode at), solve the program again with
    the commands within a trust region of the last ones (shrinking by ``REFINE_SHRINK`` per
    program), until the solution is a trajectory of the nonlinear step
    (largest defect below ``REFINE_DEFECT``). Returns the last program's result with
    "defect", "iterations" and "converged" (its verdict is the nonlinear model's only then)."""
    F = np.asarray(forces, np.float64)
    Z, C = program["states"], program["commands"]
    trust, f = REFINE_TRUST, _model(cfg, smap)
    r = dict(program)
    for it in range(1, REFINE_ITERATIONS + 1):
        A, B, fz = trajectory_maps(cfg, smap, Z, C, F)
        d = fz - np.einsum("kij,kj->ki", A, Z[:-1]) - np.einsum("kij,kj->ki", B, C)
        r = _solve(A, B, d, cfg, window_steps, held_steps, objective, C, trust, margin_rows(cfg, Z))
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


def episode_pushes(env_id: str, seed: int, speed: float, env_kwargs=None) -> np.ndarray:
    """The push (N) of every control step of the episode of ``seed`` at target ``speed`` of
    task ``env_id``, from its push stream (``PushSchedule.forces``): what the episode's steps
    apply whatever the controller does (tests/test_balance.py checks it against
    ``info["push"]`` of a ride)."""
    import gymnasium as gym

    env = gym.make(env_id, **(env_kwargs or {}))
    try:
        env.reset(seed=int(seed), options={"target_speed": float(speed)})
        core = env.unwrapped._core
        if core.pushes is None:
            return np.zeros(core.cfg.max_steps)
        return core.pushes.forces(0, core.cfg.max_steps, core.cfg)
    finally:
        env.close()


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
    ``integrate.step_states``, with the pushes ``forces`` and, with ``actuators`` "task", the
    task's delay and lag): each command is the program's plus ``tracking_gains`` times the
    predicted deviation from the program's state at the step it acts in (a command is
    decided ``action_delay`` steps before it acts, from the state then, as a controller of
    the task decides it; predicted on the step maps ``maps`` = (A, B) of the trajectory,
    else ``smap``'s), clipped to the limits (``feedback`` False: the program's commands
    alone; ``rate_limit``: with the task's ``torque_rate_limit`` too, which the programs
    leave out). Returns the roll and heading (rad) after each
    step and how the ride ended ("" if it did not)."""
    F = np.asarray(forces, np.float64)
    C, Zp = program["commands"], program["states"]
    n, nz, ns = F.size, smap.Phi.shape[0], len(MAP_STATES)
    A, B = maps if maps is not None else (np.tile(smap.Phi, (n, 1, 1)), np.tile(smap.Gu, (n, 1, 1)))
    d = cfg.action_delay if actuators == "task" else 0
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
        kw = {}
        if tau is not None:
            kw = {"start_torques": T, "actuator_tau": tuple(tau)}
            kw["torque_rate_limit"] = tuple(rate) if rate_limit else None
        s, status = step_states(
            cfg.p,
            s,
            acting[j, 0],
            acting[j, 1],
            dt=cfg.dt,
            method=cfg.integrator,
            substeps=cfg.substeps,
            max_roll=cfg.max_roll,
            min_margin=cfg.min_margin,
            push=F[j],
            **kw,
        )
        if tau is not None:
            T = np.array([torque_at(T[c], acting[j, c], cfg.dt, tau[c], rate[c]) for c in range(2)])
        roll.append(s[ALPHA])
        heading.append(s[THETA])
        if status != 0 or not np.all(np.isfinite(s)):
            ended = getattr(status, "name", str(status)).lower()
            break
        z[:ns] = s[idx] - s0[idx]
        if tau is not None:
            z[ns:] = T
    return {"roll": np.array(roll), "heading": np.array(heading), "ended": ended}


def _first_onset(forces, start: int):
    """The step where the first pulse acting at or after step ``start`` began (None: none)."""
    hit = np.flatnonzero(forces[start:] != 0.0)
    if hit.size == 0:
        return None
    k = start + int(hit[0])
    while k > 0 and forces[k - 1] != 0.0:
        k -= 1
    return k


def window_rms_deg(x, window_steps: int) -> float:
    """RMS (deg) of the last ``window_steps`` of ``x`` (rad), steps before it counting as 0."""
    x = np.asarray(x, np.float64)[-window_steps:]
    return math.degrees(math.sqrt(float(np.sum(x**2)) / window_steps))


def _ridden(cfg, smap, program, forces, name, window_steps, maps=None) -> dict:
    """The ride of a program's trajectory and its window measures; with the task's
    actuators also the same ride with its rate limit ("rate_limited")."""

    def measure(ride):
        rms = {k: window_rms_deg(ride[k], window_steps) for k in ("roll", "heading")}
        return {
            "ended": ride["ended"],
            "heading_rms_deg": rms["heading"],
            "roll_rms_deg": rms["roll"],
            "balanced": not ride["ended"]
            and rms["heading"] <= MAX_HEADING_RMS_DEG
            and rms["roll"] <= MAX_ROLL_RMS_DEG,
        }

    out = measure(ride_program(cfg, smap, program, forces, name, maps))
    if smap.lag and cfg.torque_rate_limit is not None:
        ride = ride_program(cfg, smap, program, forces, name, maps, rate_limit=True)
        out["rate_limited"] = measure(ride)
    return out


def _decide_model(cfg, smap, name, f, window_steps) -> dict:
    """One episode's end with one actuator model (module docstring): the program about
    upright running, its "margin" trajectory ridden; where that ride is not balanced, both
    programs refined on the nonlinear step (``refine``) and the refined trajectory ridden."""
    held = cfg.action_delay if name == "task" else 0
    lin = window_program(smap, f, cfg, window_steps, held)
    out = {"linear": {k: lin[k] for k in ("balanceable", "heading_rms_deg", "roll_rms_deg")}}
    margin = window_program(smap, f, cfg, window_steps, held, objective="margin")
    if lin["balanceable"]:
        out["linear"]["ride"] = _ridden(cfg, smap, margin, f, name, window_steps)
        if out["linear"]["ride"]["balanced"]:
            out["verdict"] = "ridden"
            out["rate_limited"] = out["linear"]["ride"].get("rate_limited", {}).get("balanced")
            return out
    start = lin if lin["commands"] is not None else margin
    ref = refine(cfg, smap, f, window_steps, held, start)
    out["refined"] = {
        k: ref.get(k) for k in ("balanceable", "heading_rms_deg", "roll_rms_deg", "converged")
    }
    out["refined"]["iterations"] = ref.get("iterations", 0)
    if ref["commands"] is None or (ref["converged"] and not ref["balanceable"]):
        out["verdict"] = "not balanceable"
        return out
    out["verdict"] = "undecided"
    if ref["balanceable"]:
        ride_ref = refine(cfg, smap, f, window_steps, held, margin, objective="margin")
        if ride_ref["commands"] is not None:
            A, B, _ = trajectory_maps(cfg, smap, ride_ref["states"], ride_ref["commands"], f)
            ride = _ridden(cfg, smap, ride_ref, f, name, window_steps, (A, B))
            out["refined"]["ride"] = ride
            if ride["balanced"]:
                out["verdict"] = "ridden"
                out["rate_limited"] = ride.get("rate_limited", {}).get("balanced")
    return out


def _decide_episode(cfg, maps, forces, span_steps, window_steps) -> dict:
    n_total = forces.size
    k0 = _first_onset(forces, max(0, n_total - span_steps))
    row = {"onset_s": None, "pulses": 0}
    if k0 is None:  # no push near the end: upright running stays balanced
        row.update({name: {"verdict": "no push"} for name in maps})
        return row
    f = forces[k0:]
    row["onset_s"] = round((n_total - k0) * cfg.dt, 10)  # before the episode's end
    row["pulses"] = int(np.count_nonzero((f != 0.0) & (np.r_[0.0, f[:-1]] == 0.0)))
    for name, smap in maps.items():
        row[name] = _decide_model(cfg, smap, name, f, window_steps)
    return row


def balance_ceiling(
    env_id: str,
    speeds,
    episodes: int,
    seed: int,
    span: float = 5.0,
    env_kwargs=None,
    log=print,
    checkpoint=None,
) -> dict:
    """The balanced ceiling of task ``env_id`` (module docstring) over the episodes that
    ``cpa_gym_agents evaluate --episodes E --seed S --speeds ...`` runs (seed S + k + i E for
    episode k at the i-th speed): per speed and actuator model, the share of balanceable
    episodes, and every episode's verdicts."""
    import gymnasium as gym

    env = gym.make(env_id, **(env_kwargs or {}))
    cfg = env.unwrapped.cfg
    env.close()
    if not cfg.has_pushes:
        raise ValueError(f"{env_id} has no random pushes (push_force 0): every episode balances")
    if cfg.heading_command != "hold":
        raise ValueError(
            f"the program holds the heading; {env_id} commands {cfg.heading_command!r}"
        )
    window_steps = max(1, int(round(WINDOW / cfg.dt)))
    span_steps = int(round(span / cfg.dt))
    if span_steps < window_steps or span_steps > cfg.max_steps:
        raise ValueError(f"span must lie in [{WINDOW}, {cfg.time_limit}] s, got {span}")
    report = {
        "env_id": env_id,
        "env_kwargs": {k: x for k, x in (env_kwargs or {}).items() if k != "params"},
        "params": cfg.params.to_dict(),
        "speeds": [float(v) for v in speeds],
        "episodes": int(episodes),
        "seed": int(seed),
        "span_s": float(span),
        "window_s": WINDOW,
        "max_roll_rms_deg": MAX_ROLL_RMS_DEG,
        "max_heading_rms_deg": MAX_HEADING_RMS_DEG,
        "actuators": list(ACTUATORS),
        "ceiling": {name: [] for name in ACTUATORS},
        "ridden": {name: [] for name in ACTUATORS},
        "ridden_rate_limited": [],
        "seconds": [],
        "rows": [],
    }
    for i, v in enumerate(report["speeds"]):
        t = time.perf_counter()
        maps = {name: step_map(cfg, v, name) for name in ACTUATORS}
        rows = []
        for k in range(episodes):
            s = seed + k + i * episodes
            forces = episode_pushes(env_id, s, v, env_kwargs)
            rows.append({"seed": s, **_decide_episode(cfg, maps, forces, span_steps, window_steps)})
        report["rows"].append(rows)
        for name in ACTUATORS:
            verdicts = [r[name]["verdict"] for r in rows]
            for key, ok in (
                ("ceiling", ("no push", "ridden", "undecided")),
                ("ridden", ("no push", "ridden")),
            ):
                report[key][name].append(float(np.mean([x in ok for x in verdicts])))
        if cfg.torque_rate_limit is not None:
            report["ridden_rate_limited"].append(
                float(
                    np.mean(
                        [
                            r["task"].get("rate_limited", r["task"]["verdict"] == "no push")
                            for r in rows
                        ]
                    )
                )
            )
        report["seconds"].append(time.perf_counter() - t)
        if checkpoint is not None:
            checkpoint(report)
        log(
            f"v = {v:g} m/s: balanceable "
            + ", ".join(
                f"{name} {100 * report['ceiling'][name][-1]:.0f} % "
                f"(ridden {100 * report['ridden'][name][-1]:.0f} %)"
                for name in ACTUATORS
            )
            + (
                f", ridden with the rate limit {100 * report['ridden_rate_limited'][-1]:.0f} %"
                if report["ridden_rate_limited"]
                else ""
            )
            + f" of {episodes} episodes ({time.perf_counter() - t:.0f} s)"
        )
    return report


def cmd_balance(bike, out, args) -> dict:
    """The balanced ceiling per speed (``balance``), as JSON."""
    path = Path(args.json) if args.json else Path(out) / "balance.json"
    try:
        report = balance_ceiling(
            args.env,
            args.speeds,
            args.episodes,
            args.seed,
            args.span,
            {"params": bike.params, "steer_axis": bike.steer_axis},
            log=functools.partial(print, flush=True),
            checkpoint=functools.partial(write_json, path),
        )
    except ValueError as e:
        raise UsageError(str(e)) from None
    print(f"report: {path}")
    return report
