"""Recoverable initial states, by direct multiple shooting with IPOPT (``analysis recoverable``).

Can any torque history within the environment's limits bring the bicycle from an initial
state back to upright straight running at the target speed, without meeting a termination
condition on the way?

The decision problem is the environment's own: piecewise-constant torques per control step
(``dt``, within ``max_steer_torque`` and ``max_wheel_torque``), and one step of the
environment's fixed-step method (its Butcher tableau, Verner 8 by default) per control
step, in the stage-lifted form of ``cpa_gym.analysis.shooting`` (whose equations the
environment's own steps satisfy to round-off, tests/test_shooting.py; ``step_function``
is the same step as one CasADi expression, equal to ``cpa_gym.integrate.step_states`` to
1e-8, tests/test_recoverable.py). Every integrator
stage state and every accepted state keeps |roll| <= ``max_roll`` and both constraint-margin
terms >= ``min_margin`` (the environment checks |roll| < pi/2 only at the stages, so this is
on the safe side), and, on a road with a friction coefficient (``friction``), every stage's
ground forces inside both wheels' friction cones with positive normal forces, as the
environment's ``friction`` checks them. At the horizon the state must lie in
``UPRIGHT_BOX`` and the forward speed within ``SPEED_TOLERANCE`` of the target.

Only roll, steer, their rates and the rear-wheel rate enter the dynamics of those five (the
position, heading and wheel angles are cyclic), so the NLP carries those five.

A verdict "recoverable" is confirmed by riding the optimal torques in ``CPABicycleEnv``;
"not recoverable" only after every attempt failed: the previous recovery as it is, then by
continuation (the initial state reached in ``CONTINUATION_STEPS`` equal steps from that
recovery's, each solution starting the next), then every initial guess of ``GUESSES``. Each
verdict lists the attempts it made and IPOPT's status of each.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, N_STATE, PSI, PSI_DOT, margin_terms_of_trig
from ..params import KERNEL_INDEX

__all__ = [
    "RIDE_STATES",
    "UPRIGHT_BOX",
    "SPEED_TOLERANCE",
    "Limits",
    "step_function",
    "nlp_for_config",
    "Recovery",
    "solve_recovery",
    "upright_recovery",
    "GUESSES",
    "CONTINUATION_STEPS",
    "LADDER_STEP",
    "ride_in_env",
    "in_recovery_box",
    "steer_limit",
    "max_recoverable_roll",
]

#: The states the NLP carries (the others are cyclic), in this order.
RIDE_STATES = (ALPHA, PSI, ALPHA_DOT, PSI_DOT, CHI_DOT)
#: Upright straight running: largest |roll|, |steer| (rad) and their rates (rad/s).
UPRIGHT_BOX = (math.radians(1.0), math.radians(5.0), math.radians(2.0), math.radians(10.0))
#: Largest relative error of the forward speed at the horizon.
SPEED_TOLERANCE = 0.05
_LAM = KERNEL_INDEX["lam"]
# The NLP's box is this fraction of UPRIGHT_BOX / SPEED_TOLERANCE (the documented box to
# five digits) and its path limits are backed off by PATH_BACKOFF, so that IPOPT's 1e-9
# constraint tolerance and the round-off difference of the two integrators cannot make a
# confirmed ride miss the real limits. (A ride that ends within that margin of the box's edge
# still has to end inside the box itself to count.)
BOX_FRACTION = 1.0 - 1e-5
PATH_BACKOFF = 1e-6
# With a friction limit the NLP's coefficient is this fraction lower and its normal forces
# at least this fraction of the weight: the environment also checks the step's end, which
# the NLP's last stage (c = 1) matches to the method's accuracy, not to round-off.
GRIP_BACKOFF = 1e-4


def steer_limit(sin_lam: float, max_roll: float, min_margin: float) -> float:
    """Steer bound (rad) for the NLP's nodes and stage states, so that IPOPT's iterates stay
    near the admissible states: the largest |psi| at which both margin terms reach
    ``min_margin`` for some |roll| <= ``max_roll`` (a grid of 0.5 deg x 0.0005 rad, plus two
    grid steps), and at least pi/2. It cuts no admissible state: with max_roll 45 deg and
    min_margin 0.25 the largest admissible |psi| is 1.559 rad on the thesis bicycle (caster
    0.349 rad), so the bound is pi/2 there; a caster of 0.45 rad needs 1.65 rad."""
    a = np.radians(np.arange(-90, 91)) * (max_roll / (0.5 * np.pi))
    psi = np.arange(0.0, np.pi, 0.0005)
    m = np.minimum(
        *margin_terms_of_trig(
            np.sin(a)[:, None],
            np.cos(a)[:, None],
            np.sin(psi)[None, :],
            np.cos(psi)[None, :],
            sin_lam,
        )
    )
    ok = (m >= min_margin).any(axis=0)
    return max(0.5 * math.pi, float(psi[ok].max()) + 0.001) if ok.any() else 0.5 * math.pi


@dataclasses.dataclass(frozen=True)
class Limits:
    """The environment's limits (``TaskConfig``'s fields of the same names)."""

    dt: float
    max_steer_torque: float
    max_wheel_torque: float
    max_roll: float
    min_margin: float

    @classmethod
    def of(cls, cfg) -> Limits:
        """The limits of a ``TaskConfig`` (or anything with those attributes)."""
        return cls(
            float(cfg.dt),
            float(cfg.max_steer_torque),
            float(cfg.max_wheel_torque),
            float(cfg.max_roll),
            float(cfg.min_margin),
        )


def _stage_sum(x, h, coef, K):
    """The stage state x + h sum_j coef[j] K[j], over the non-zero coefficients."""
    acc = 0
    for a, k in zip(coef, K, strict=False):
        if a != 0.0:
            acc = acc + float(a) * k
    return x + h * acc


def step_function(p, dt: float, A, b, full: bool = False):
    """One explicit Runge-Kutta step (tableau A, b) of ``dt`` with constant torques, as a
    ``casadi.Function`` (x, T) -> (x_next, stages) for the parameter vector ``p`` (numbers).

    ``full``: x is the 10-entry state; else the five ``RIDE_STATES``. ``stages`` (5, s):
    the ride states of the s stage states, one column per stage (the NLP bounds their roll
    and constraint margins)."""
    import casadi

    from ..model.casadi_model import state_derivative

    n = N_STATE if full else len(RIDE_STATES)
    x, T = casadi.SX.sym("x", n), casadi.SX.sym("T", 2)
    pv = casadi.DM(np.asarray(p, dtype=np.float64))

    def f(z):
        if full:
            return casadi.vertcat(*state_derivative(z, T[0], T[1], pv, casadi))
        s = [0.0] * N_STATE
        for k, i in enumerate(RIDE_STATES):
            s[i] = z[k]
        d = state_derivative(s, T[0], T[1], pv, casadi)
        return casadi.vertcat(*[d[i] for i in RIDE_STATES])

    K, stages = [], []
    for s in range(len(b)):
        z = _stage_sum(x, dt, A[s][:s], K) if s else x
        stages.append(z if not full else casadi.vertcat(*[z[i] for i in RIDE_STATES]))
        K.append(f(z))
    x_next = _stage_sum(x, dt, b, K)
    return casadi.Function(
        "erk_step", [x, T], [x_next, casadi.horzcat(*stages)], ["x", "T"], ["x_next", "stages"]
    )


@dataclasses.dataclass
class Recovery:
    """One decision: ``recoverable`` (IPOPT found a feasible torque history), the torques
    (N, 2) N m and ride states (N + 1, 5) it found (None if not), the attempts made (names,
    in order: "warm", "continuation k/n", or a guess of ``GUESSES``), IPOPT's return status
    of each, and the seconds spent."""

    recoverable: bool
    torques: np.ndarray | None
    states: np.ndarray | None
    statuses: list
    seconds: float
    attempts: list = dataclasses.field(default_factory=list)


#: The initial guesses tried before "not recoverable", in this order: "line" (nodes on the
#: straight line from the initial to the upright target state), "hold" (every node at the
#: initial state), "upright" (every node upright at the target speed), "fast" (the line
#: within the first third of the horizon, then upright) and "late" (the initial state held
#: for the first third, then the line), each with zero torques; "brake" and "drive" (the
#: line to upright at 0.9 of the speed band below or above the target, with the rear
#: torque at its limit), for recoveries that end near an edge of the band.
GUESSES = ("line", "hold", "upright", "fast", "late", "brake", "drive")
#: Equal steps of the continuation from a previous recovery to the state being decided.
CONTINUATION_STEPS = 4
#: The first roll step (rad) of ``max_recoverable_roll``'s ladder.
LADDER_STEP = math.radians(2.0)


def _guess(kind, x0, n, max_wheel_torque=0.0):
    """(X, U) of guess ``kind`` (``GUESSES``) from ride state x0 over n steps."""
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    w = {
        "line": t,
        "hold": np.zeros_like(t),
        "upright": np.ones_like(t),
        "fast": np.minimum(3.0 * t, 1.0),
        "late": np.clip(1.5 * t - 0.5, 0.0, 1.0),
        "brake": t,
        "drive": t,
    }[kind]
    sign = {"brake": -1.0, "drive": 1.0}.get(kind, 0.0)
    goal = np.array([0.0, 0.0, 0.0, 0.0, x0[4] * (1.0 + sign * 0.9 * SPEED_TOLERANCE)])
    X = (1 - w) * x0[None, :] + w * goal[None, :]
    X[0] = x0
    U = np.zeros((n, 2))
    U[:, 1] = sign * max_wheel_torque
    return X, U


def upright_recovery(nlp) -> tuple:
    """(X, U): upright straight running at the NLP's speed with zero torques, the exact
    recovery of the upright initial state (a start for continuation)."""
    x = initial_state(0.0, nlp.speed, nlp.shooting.rim)
    return np.repeat(x[None, :], nlp.n + 1, axis=0), np.zeros((nlp.n, 2))


class _NLP:
    """The recovery NLP of one bicycle, speed and horizon (``shooting.LiftedShooting``);
    ``x0`` is a parameter, so the same NLP decides every initial state at that speed.

    It is a feasibility problem: no objective, so IPOPT stops at the first point that meets
    every constraint. (With the mean squared torques as objective it reached a feasible
    point as soon, then spent hundreds of iterations lowering the effort.)"""

    def __init__(
        self,
        p,
        limits: Limits,
        A,
        b,
        speed: float,
        horizon: float,
        rim,
        ipopt_options=None,
        compile=True,
        friction=None,
        push_steps=0,
        held_steps=0,
        actuator=None,
    ):
        from .shooting import LiftedShooting

        self.n = n = int(round(horizon / limits.dt))
        self.limits, self.speed, self.friction = limits, speed, friction
        self.shooting = LiftedShooting(
            p,
            limits.dt,
            A,
            b,
            n,
            (0.0, 0.0),
            rim=rim,
            ipopt_options=ipopt_options,
            compile=compile,
            friction=None if friction is None else friction * (1.0 - GRIP_BACKOFF),
            push_steps=push_steps,
            actuator_tau=None if actuator is None else actuator[0],
        )
        self.max_gap = None if actuator is None else actuator[1]  # R tau (analysis.pushes)
        self.push = 0.0  # N, on the first push_steps steps (analysis.pushes)
        # torques held at zero on the first steps: a command's action_delay (analysis.pushes)
        self.held_steps = int(held_steps)
        self.solver = self.shooting.solver
        self._bounds()

    def _bounds(self):
        sh, lim = self.shooting, self.limits
        steer = steer_limit(math.sin(float(sh.p[_LAM])), lim.max_roll, lim.min_margin)
        self.lbx, self.ubx = sh.variable_bounds(
            lim.max_roll - PATH_BACKOFF,
            steer,
            (lim.max_steer_torque, lim.max_wheel_torque),
            self.max_gap,
        )
        for c in range(2):
            idx = sh.layout.U(np.arange(self.held_steps), c)
            self.lbx[idx], self.ubx[idx] = 0.0, 0.0
        box = np.array(UPRIGHT_BOX) * BOX_FRACTION
        for c in range(4):
            idx = sh.layout.X(self.n, c)
            self.lbx[idx], self.ubx[idx] = -box[c], box[c]
        tol = SPEED_TOLERANCE * BOX_FRACTION
        self.lbg, self.ubg = sh.constraint_bounds(
            lim.min_margin + PATH_BACKOFF,
            (self.speed * (1 - tol), self.speed * (1 + tol)),
            min_normal=GRIP_BACKOFF,
        )

    def solve(self, x0, X, U):
        """(success, IPOPT status, ride states (n + 1, 5), torques (n, 2)) from guess X, U
        (the stage values of the guess are those of one explicit step from each node)."""
        sh = self.shooting
        Z, Acc = sh.stage_values(X, U, self.push)
        z0 = sh.layout.pack(X, U, Z, Acc, lag=sh.lag_values(U))
        par = np.r_[x0, np.zeros(5), [self.push] if sh.push_steps else []]
        sol = self.solver(x0=z0, p=par, lbg=self.lbg, ubg=self.ubg, lbx=self.lbx, ubx=self.ubx)
        status = self.solver.stats()["return_status"]
        Xs, Us, _, _ = sh.layout.unpack(np.array(sol["x"]).ravel())
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return ok, status, Xs, Us


def in_recovery_box(states, speed, target) -> np.ndarray:
    """Whether full states (..., 10) at forward speed(s) ``speed`` lie in ``UPRIGHT_BOX``
    with the speed within ``SPEED_TOLERANCE`` of ``target``."""
    s = np.asarray(states, dtype=np.float64)
    box = np.all(np.abs(s[..., [ALPHA, PSI, ALPHA_DOT, PSI_DOT]]) <= np.array(UPRIGHT_BOX), axis=-1)
    return box & (np.abs(np.asarray(speed) - target) <= SPEED_TOLERANCE * target)


def initial_state(roll: float, speed: float, rim) -> np.ndarray:
    """Ride state (RIDE_STATES) of the environment's reset with roll ``roll`` (rad), steer
    and rates zero and rear-wheel rate target / (R + r)."""
    return np.array([roll, 0.0, 0.0, 0.0, speed / (rim[0] + rim[1])])


def _continuation(nlp, x0, warm, steps, log_attempt):
    """Reach x0 from the recovery ``warm`` = (X, U) of another initial state X[0] in
    ``steps`` equal steps, each solution the next one's guess: (X, U) at x0 or None."""
    X, U = (np.array(a, dtype=np.float64) for a in warm)
    start = X[0].copy()
    for k in range(1, steps + 1):
        xk = start + (x0 - start) * (k / steps)
        X[0] = xk
        ok, status, X, U = nlp.solve(xk, X, U)
        log_attempt(f"continuation {k}/{steps}", status)
        if not ok:
            return None
    return X, U


def solve_recovery(nlp: _NLP, x0, warm=None, steps=CONTINUATION_STEPS) -> Recovery:
    """Decide one initial ride state with ``nlp``, until an attempt solves: with ``warm`` =
    (X, U), a recovery of another initial state X[0], first that recovery as the guess
    ("warm"), then continuation from it in ``steps`` steps (if ``steps`` > 1); then the
    guesses of ``GUESSES``."""
    import time

    t = time.perf_counter()
    x0 = np.asarray(x0, dtype=np.float64)
    attempts, statuses = [], []

    def log_attempt(name, status):
        attempts.append(name)
        statuses.append(status)

    def done(sol):
        X, U = sol
        return Recovery(True, U, X, statuses, time.perf_counter() - t, attempts)

    tries = [("warm", warm)] if warm is not None else []
    tries += [(k, _guess(k, x0, nlp.n, nlp.limits.max_wheel_torque)) for k in GUESSES]
    for i, (name, (X, U)) in enumerate(tries):
        X = np.array(X, dtype=np.float64)
        X[0] = x0
        ok, status, Xs, Us = nlp.solve(x0, X, U)
        log_attempt(name, status)
        if ok:
            return done((Xs, Us))
        if i == 0 and warm is not None and steps > 1:
            sol = _continuation(nlp, x0, warm, steps, log_attempt)
            if sol is not None:
                return done(sol)
    return Recovery(False, None, None, statuses, time.perf_counter() - t, attempts)


def ride_in_env(env_kwargs: dict, roll: float, speed: float, torques, push=None) -> dict:
    """Ride ``torques`` (N, 2) N m from the reset state of ``initial_state`` in
    ``CPABicycleEnv(**env_kwargs)`` (with ``push``, the reset option of one pulse): whether it
    ended early, and the final ride state and whether it lies in the upright box at the
    target speed."""
    from ..envs.bicycle import CPABicycleEnv

    env = CPABicycleEnv(**env_kwargs)
    rim = env.cfg.rim
    env.reset(
        seed=0,
        options={
            "alpha": roll,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "chi_dot": speed / rim,
            "target_speed": speed,
            **({"push": push} if push is not None else {}),
        },
    )
    scale = np.array([env.cfg.max_steer_torque, env.cfg.max_wheel_torque])
    info, ended = None, ""
    for T in np.asarray(torques, dtype=np.float64):
        _, _, term, trunc, info = env.step(np.clip(T / scale, -1.0, 1.0))
        if term or trunc:
            ended = info.get("reason", "ended")
            break
    s = info["state"]
    return {
        "ended": ended,
        "final": s[list(RIDE_STATES)],
        "speed": info["speed"],
        "upright": bool(in_recovery_box(s, info["speed"], speed) and not ended),
    }


def build_nlp(params, steer_axis: str, speed: float, horizon: float, friction=None) -> tuple:
    """(NLP, env keywords, (R, r)) for the default task (``TaskConfig``'s limits and integrator) on
    ``params``, at ``speed`` (m/s) over ``horizon`` (s), on a road of ``friction`` (None:
    infinite)."""
    from ..envs.task import TaskConfig

    env_kwargs = {"params": params, "steer_axis": steer_axis, "friction": friction}
    cfg = TaskConfig(**env_kwargs)
    return nlp_for_config(cfg, speed, horizon), env_kwargs, (cfg.params.R, cfg.params.r)


def nlp_for_config(cfg, speed: float, horizon: float) -> _NLP:
    """The recovery NLP of a task's ``TaskConfig`` (its bicycle, limits and integrator) at
    ``speed`` (m/s) over ``horizon`` (s)."""
    if cfg.substeps != 1:
        raise ValueError("the NLP takes one integrator step per control step")
    if cfg.param_spread:
        raise ValueError("the NLP is of one bicycle: the task's param_spread must be 0")
    rim = (cfg.params.R, cfg.params.r)
    A, b = cfg.tableau.A, cfg.tableau.b
    return _NLP(cfg.p, Limits.of(cfg), A, b, speed, horizon, rim, friction=cfg.friction)


def _verdict(nlp, env_kwargs, rim, speed, roll, warm, log) -> tuple[dict, Recovery]:
    r = solve_recovery(nlp, initial_state(roll, speed, rim), warm)
    ride = ride_in_env(env_kwargs, roll, speed, r.torques) if r.recoverable else None
    ok = bool(ride and ride["upright"])
    tried = [f"{a}: {s}" for a, s in zip(r.attempts, r.statuses, strict=True)]
    log(
        f"  v = {speed:g} m/s, roll {math.degrees(roll):+7.3f} deg: "
        f"{'recoverable (ride confirms)' if ok else 'not recoverable'} "
        f"[{'; '.join(tried)}; {r.seconds:.0f} s]"
    )
    return {
        "roll_deg": math.degrees(roll),
        "recoverable": ok,
        "attempts": r.attempts,
        "ipopt": r.statuses,
        "seconds": r.seconds,
        "ride_ended": ride["ended"] if ride else None,
        "final_speed_error": (ride["speed"] / speed - 1.0) if ride else None,
    }, r


def max_recoverable_roll(
    params,
    steer_axis: str,
    speed: float,
    horizon: float,
    tol: float = math.radians(0.5),
    log=print,
    friction=None,
) -> dict:
    """The largest initial roll alpha* (rad; steer and rates zero) from which
    ``solve_recovery`` finds a recovery that the env ride confirms, for positive roll: a
    ladder up from upright in steps of ``LADDER_STEP`` until a verdict fails (or max_roll),
    then bisection of the last step to ``tol``, each verdict starting from the last recovery
    found (continuation; the first from upright running). Then both ends of the final bracket
    are decided again with negative roll by continuation from upright running (the mirror
    image by another path; a symmetric bicycle must give the same verdicts). Returns alpha*,
    the bracket, whether the mirror agreed, and every verdict.
    ``friction``: the road's friction coefficient (None: infinite), in the NLP and the ride."""
    nlp, env_kwargs, rim = build_nlp(params, steer_axis, speed, horizon, friction)
    upright = upright_recovery(nlp)
    lo, hi, warm, verdicts = 0.0, nlp.limits.max_roll, upright, []
    ladder = True
    while hi - lo > tol:
        mid = lo + LADDER_STEP if ladder and lo + LADDER_STEP < hi else 0.5 * (lo + hi)
        v, r = _verdict(nlp, env_kwargs, rim, speed, mid, warm, log)
        verdicts.append(v)
        if v["recoverable"]:
            lo, warm = mid, (r.states, r.torques)
        else:
            hi, ladder = mid, False
    mirror = []
    for roll, expect in ((-lo, True), (-hi, False)):
        if roll == 0.0 or abs(roll) >= nlp.limits.max_roll:
            continue  # upright is recoverable and max_roll ends the episode: no solve
        v, _ = _verdict(nlp, env_kwargs, rim, speed, roll, upright, log)
        verdicts.append(v)
        mirror.append(v["recoverable"] == expect)
    return {
        "alpha_star": lo,
        "bracket": (lo, hi),
        "mirror_agrees": all(mirror),
        "verdicts": verdicts,
    }
