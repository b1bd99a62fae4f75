"""Recoverable initial states, by direct multiple shooting with IPOPT (``analysis recoverable``).

Can any torque history within the environment's limits bring the bicycle from an initial
state back to upright straight running at the target speed, without meeting a termination
condition on the way?

The decision problem is the environment's own: piecewise-constant torques per control step
(``dt``, within ``max_steer_torque`` and ``max_wheel_torque``), and one step of the
environment's fixed-step method (its Butcher tableau, Verner 8 by default) per control
step, written in CasADi on ``cpa_gym.model.casadi_model`` (``step_function``; equal to
``cpa_gym.integrate.step_states`` to 1e-8, tests/test_recoverable.py). Every integrator
stage state and every accepted state keeps |roll| <= ``max_roll`` and both constraint-margin
terms >= ``min_margin`` (the environment checks |roll| < pi/2 only at the stages, so this is
on the safe side). At the horizon the state must lie in ``UPRIGHT_BOX`` and the forward
speed within ``SPEED_TOLERANCE`` of the target.

Only roll, steer, their rates and the rear-wheel rate enter the dynamics of those five (the
position, heading and wheel angles are cyclic), so the NLP carries those five.

A verdict "recoverable" is confirmed by riding the optimal torques in ``CPABicycleEnv``;
"not recoverable" is given only after every initial guess of ``GUESSES`` failed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, N_STATE, PSI, PSI_DOT

__all__ = ["RIDE_STATES", "UPRIGHT_BOX", "SPEED_TOLERANCE", "Limits", "step_function",
           "Recovery", "solve_recovery", "ride_in_env"]

#: The states the NLP carries (the others are cyclic), in this order.
RIDE_STATES = (ALPHA, PSI, ALPHA_DOT, PSI_DOT, CHI_DOT)
#: Upright straight running: largest |roll|, |steer| (rad) and their rates (rad/s).
UPRIGHT_BOX = (math.radians(1.0), math.radians(5.0), math.radians(2.0), math.radians(10.0))
#: Largest relative error of the forward speed at the horizon.
SPEED_TOLERANCE = 0.05
# The NLP's box is this fraction of UPRIGHT_BOX / SPEED_TOLERANCE and its path limits are
# backed off by PATH_BACKOFF, so that IPOPT's 1e-8 constraint tolerance and the 1e-8
# difference of integrators cannot make a confirmed ride miss the real limits.
BOX_FRACTION = 0.98
PATH_BACKOFF = 1e-6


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
        return cls(float(cfg.dt), float(cfg.max_steer_torque), float(cfg.max_wheel_torque),
                   float(cfg.max_roll), float(cfg.min_margin))


def _stage_sum(x, h, coef, K):
    """The stage state x + h sum_j coef[j] K[j], over the non-zero coefficients."""
    acc = 0
    for a, k in zip(coef, K):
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
    return casadi.Function("erk_step", [x, T], [x_next, casadi.horzcat(*stages)],
                           ["x", "T"], ["x_next", "stages"])


@dataclasses.dataclass
class Recovery:
    """One decision: ``recoverable`` (IPOPT found a feasible torque history), the torques
    (N, 2) N m and ride states (N + 1, 5) it found (None if not), IPOPT's return status of
    every guess tried, and the seconds spent."""

    recoverable: bool
    torques: np.ndarray | None
    states: np.ndarray | None
    statuses: list
    seconds: float


#: The initial guesses tried before "not recoverable", in this order: "line" (states on the
#: straight line from the initial to the upright target state, zero torques), "hold" (every
#: node at the initial state) and "upright" (every node upright at the target speed).
GUESSES = ("line", "hold", "upright")


def _guess(kind, x0, x_goal, n):
    w = np.linspace(0.0, 1.0, n + 1)[:, None] if kind == "line" else (
        np.zeros((n + 1, 1)) if kind == "hold" else np.ones((n + 1, 1)))
    X = (1 - w) * x0[None, :] + w * x_goal[None, :]
    X[0] = x0
    return X, np.zeros((n, 2))


class _NLP:
    """The multiple-shooting NLP of one bicycle, speed and horizon; ``x0`` is a parameter,
    so the same NLP decides every initial state at that speed."""

    def __init__(self, p, limits: Limits, A, b, speed: float, horizon: float, rim,
                 ipopt_options=None):
        import casadi

        self.n = n = int(round(horizon / limits.dt))
        self.limits, self.speed = limits, speed
        R_torus, r_crown = rim
        F = step_function(p, limits.dt, A, b).map(n)
        X = casadi.MX.sym("X", 5, n + 1)
        U = casadi.MX.sym("U", 2, n)
        x0 = casadi.MX.sym("x0", 5)
        x_next, stages = F(X[:, :n], U)
        lam = float(p[2])
        sl = math.sin(lam)
        al, ps = stages[0, :], stages[1, :]
        sa, ca, sp, cp = casadi.sin(al), casadi.cos(al), casadi.sin(ps), casadi.cos(ps)
        s_tilde = ca * sl * sp + sa * cp
        margins = casadi.vertcat(casadi.vec(ca * cp - sl * sa * sp),
                                 casadi.vec(1.0 - s_tilde * s_tilde))
        xN = X[:, n]
        speed_N = (R_torus + r_crown * casadi.cos(xN[0])) * xN[4]
        g = [casadi.vec(X[:, 0] - x0), casadi.vec(X[:, 1:] - x_next), margins,
             casadi.vec(casadi.horzcat(X[0, 1:], al)), xN[:4], speed_N]
        self.n_margin, self.n_roll = int(margins.numel()), n + int(al.numel())
        dec = casadi.vertcat(casadi.vec(X), casadi.vec(U))
        effort = casadi.sumsqr(U[0, :] / limits.max_steer_torque) + casadi.sumsqr(
            U[1, :] / limits.max_wheel_torque)
        nlp = {"x": dec, "p": x0, "f": effort / n, "g": casadi.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": 300,
                "ipopt.tol": 1e-9, "ipopt.constr_viol_tol": 1e-9, **(ipopt_options or {})}
        self.solver = casadi.nlpsol("recover", "ipopt", nlp, opts)
        self._bounds()

    def _bounds(self):
        n, lim = self.n, self.limits
        box = np.array(UPRIGHT_BOX) * BOX_FRACTION
        tol = SPEED_TOLERANCE * BOX_FRACTION
        roll = lim.max_roll - PATH_BACKOFF
        eq = np.zeros(5 * (n + 1))
        self.lbg = np.concatenate([eq, np.full(self.n_margin, lim.min_margin + PATH_BACKOFF),
                                   np.full(self.n_roll, -roll), -box,
                                   [self.speed * (1 - tol)]])
        self.ubg = np.concatenate([eq, np.full(self.n_margin, np.inf),
                                   np.full(self.n_roll, roll), box, [self.speed * (1 + tol)]])
        u_max = np.tile([lim.max_steer_torque, lim.max_wheel_torque], n)
        self.lbx = np.concatenate([np.full(5 * (n + 1), -np.inf), -u_max])
        self.ubx = np.concatenate([np.full(5 * (n + 1), np.inf), u_max])

    def solve(self, x0, X, U):
        """(success, IPOPT status, ride states (n + 1, 5), torques (n, 2)) from guess X, U."""
        n = self.n
        z0 = np.concatenate([X.reshape(-1), U.reshape(-1)])   # column-major vec of (5, n+1)
        sol = self.solver(x0=z0, p=x0, lbg=self.lbg, ubg=self.ubg, lbx=self.lbx, ubx=self.ubx)
        status = self.solver.stats()["return_status"]
        z = np.array(sol["x"]).ravel()
        Xs = z[:5 * (n + 1)].reshape(n + 1, 5)
        Us = z[5 * (n + 1):].reshape(n, 2)
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return ok, status, Xs, Us


def initial_state(roll: float, speed: float, rim) -> np.ndarray:
    """Ride state (RIDE_STATES) of the environment's reset with roll ``roll`` (rad), steer
    and rates zero and rear-wheel rate target / (R + r)."""
    return np.array([roll, 0.0, 0.0, 0.0, speed / (rim[0] + rim[1])])


def solve_recovery(nlp: _NLP, x0, warm=None) -> Recovery:
    """Decide one initial ride state with ``nlp``: the guesses of ``GUESSES`` (after
    ``warm`` = (X, U), a previous solution, if given) until one solves."""
    import time

    t = time.perf_counter()
    goal = np.array([0.0, 0.0, 0.0, 0.0, x0[4]])
    guesses = ([warm] if warm is not None else []) + [_guess(k, x0, goal, nlp.n)
                                                    for k in GUESSES]
    statuses = []
    for X, U in guesses:
        X = np.array(X, dtype=np.float64)
        X[0] = x0
        ok, status, Xs, Us = nlp.solve(x0, X, U)
        statuses.append(status)
        if ok:
            return Recovery(True, Us, Xs, statuses, time.perf_counter() - t)
    return Recovery(False, None, None, statuses, time.perf_counter() - t)


def ride_in_env(env_kwargs: dict, roll: float, speed: float, torques) -> dict:
    """Ride ``torques`` (N, 2) N m from the reset state of ``initial_state`` in
    ``CPABicycleEnv(**env_kwargs)``: whether it ended early, and the final ride state and
    whether it lies in the upright box at the target speed."""
    from ..envs.bicycle import CPABicycleEnv

    env = CPABicycleEnv(**env_kwargs)
    rim = env.cfg.rim
    env.reset(seed=0, options={"alpha": roll, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0,
                               "chi_dot": speed / rim, "target_speed": speed})
    scale = np.array([env.cfg.max_steer_torque, env.cfg.max_wheel_torque])
    info, ended = None, ""
    for T in np.asarray(torques, dtype=np.float64):
        _, _, term, trunc, info = env.step(np.clip(T / scale, -1.0, 1.0))
        if term or trunc:
            ended = info.get("reason", "ended")
            break
    s = info["state"]
    final = s[list(RIDE_STATES)]
    box = np.abs(final[:4]) <= np.array(UPRIGHT_BOX)
    speed_ok = abs(info["speed"] - speed) <= SPEED_TOLERANCE * speed
    return {"ended": ended, "final": final, "speed": info["speed"],
            "upright": bool(box.all() and speed_ok and not ended)}


def build_nlp(params, steer_axis: str, speed: float, horizon: float) -> tuple:
    """(NLP, env keywords, (R, r)) for the default task (``TaskConfig``'s limits and integrator) on
    ``params``, at ``speed`` (m/s) over ``horizon`` (s)."""
    from ..envs.task import TaskConfig

    env_kwargs = {"params": params, "steer_axis": steer_axis}
    cfg = TaskConfig(**env_kwargs)
    if cfg.substeps != 1:
        raise ValueError("the NLP takes one integrator step per control step")
    rim = (cfg.params.R, cfg.params.r)
    nlp = _NLP(cfg.p, Limits.of(cfg), cfg.tableau.A, cfg.tableau.b, speed, horizon, rim)
    return nlp, env_kwargs, rim


def max_recoverable_roll(params, steer_axis: str, speed: float, horizon: float, sign: int,
                         tol: float = math.radians(0.5), log=print) -> dict:
    """The largest initial roll sign * alpha* (rad; steer and rates zero) from which
    ``solve_recovery`` finds a recovery that the env ride confirms, by bisection on
    [0, max_roll] to ``tol``. Returns alpha* (rad, magnitude) and every verdict."""
    nlp, env_kwargs, rim = build_nlp(params, steer_axis, speed, horizon)
    lo, hi, warm, verdicts = 0.0, nlp.limits.max_roll, None, []
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        r = solve_recovery(nlp, initial_state(sign * mid, speed, rim), warm)
        ride = ride_in_env(env_kwargs, sign * mid, speed, r.torques) if r.recoverable else None
        ok = bool(ride and ride["upright"])
        verdicts.append({"roll_deg": math.degrees(sign * mid), "ipopt": r.statuses,
                         "confirmed": ok, "seconds": r.seconds,
                         "ride_ended": ride["ended"] if ride else None})
        log(f"  v = {speed:g} m/s, roll {math.degrees(sign * mid):+7.3f} deg: "
            f"{'recoverable (ride confirms)' if ok else 'not recoverable'} "
            f"[{', '.join(r.statuses)}; {r.seconds:.0f} s]")
        if ok:
            lo, warm = mid, (r.states, r.torques)
        else:
            hi = mid
    return {"alpha_star": lo, "verdicts": verdicts}
