"""The path-following optimum: the smallest RMS lateral error that any torque history within
a task's limits achieves on a course, at its target speed, by direct collocation with IPOPT.

This is what a path follower is measured against. The problem, for one course, one target
speed v and one initial state (the first state of a guess, a ride of the course from the
path task's reset, at the course's origin along its start tangent):

    min  mean over nodes k of e_k^2  (+ a regularisation of 1e-6 times the mean squared
                                        torques over their limits, which does not move e)
    s.t. the CPA bicycle's equations between nodes,
         torques piecewise constant per control step, |T_s| <= max_steer_torque,
         |T_r| <= max_wheel_torque,
         |roll| <= max_roll and both constraint-margin terms >= min_margin at every node and
         collocation midpoint (the task's termination limits),
         forward speed (R + r cos alpha) chi_dot within +-``speed_tolerance`` of v at every
         node after the first (the task asks for its target speed, not a slower ride),

over ``ceil(length / v / dt)`` control steps, about the time the course (``length``, default
its whole 40 m) takes at v.
e_k is the signed distance from the rear contact point to the course: closed form for the
line and the circle; for the curves y = g(x) (lane change, slalom) the foot of the
perpendicular is a decision variable xi_k with (P_k - c(xi_k)) . c'(xi_k) = 0.

Discretisation: Hermite-Simpson collocation (fourth order) of the eight states that matter
(x, y, theta, alpha, psi and the three rates; chi_f and chi are cyclic), ``intervals``
collocation intervals per control step (default 1), with the torque of that step held over
them. ``defects`` measures how far the environment's own Verner-8 step from each node lands
from the next node, and ``PathOptimum`` records the largest.

How far the numbers can be trusted:

- IPOPT finds a *local* optimum. A solution is an existence proof: this error is reachable
  within the limits (riding the solution's torques open loop would not reproduce it for
  long, the bicycle being unstable below its weave speed; a controller would have to
  stabilise the trajectory). It is not a proof that nothing does better.
- The optimum knows the whole course in advance; the task's observation shows 4 m of it.
- Its lateral error is recomputed by the environment's own nearest-point search
  (``cpa_gym.envs.courses``) on the solution's positions, independently of the NLP's closed
  forms, and the RMS reported is that one.

Needs the ``casadi`` extra.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..envs.courses import _CIRCLE_RADIUS, _SLALOM_K, COURSE_LENGTH, COURSE_NAMES, named_course
from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, N_STATE, PSI, PSI_DOT, THETA, X, Y

__all__ = [
    "CARRIED",
    "PathOptimum",
    "PathOptimumNLP",
    "defects",
    "lateral_errors",
    "solve_path_optimum",
]

#: The states the NLP carries, in this order (the others are cyclic).
CARRIED = (X, Y, THETA, ALPHA, PSI, ALPHA_DOT, PSI_DOT, CHI_DOT)
_IX, _IY, _ITH, _IA, _IP, _IAD, _IPD, _ICD = range(len(CARRIED))
N_X, N_U = len(CARRIED), 2
#: Relative weight of the torques in the objective (m^2 per (torque / limit)^2).
TORQUE_WEIGHT = 1e-6
_CIRCLE = (0.0, _CIRCLE_RADIUS, _CIRCLE_RADIUS)  # centre x, centre y, radius


def _graph(name, m):
    """(g, g') of the courses given as y = g(x), in the math namespace ``m``."""
    if name == "slalom":
        return (lambda x: 1.0 - m.cos(_SLALOM_K * x), lambda x: _SLALOM_K * m.sin(_SLALOM_K * x))

    def u(x):
        return m.fmin(m.fmax((x - 10.0) / 20.0, 0.0), 1.0)

    # g' = 0 where u is clipped: the quintic's derivative vanishes at u = 0 and u = 1.
    return (
        lambda x: 2.0 * (10 * u(x) ** 3 - 15 * u(x) ** 4 + 6 * u(x) ** 5),
        lambda x: 0.1 * (30 * u(x) ** 2 - 60 * u(x) ** 3 + 30 * u(x) ** 4),
    )


def _full_state(z, m_zero=0.0):
    s = [m_zero] * N_STATE
    for k, i in enumerate(CARRIED):
        s[i] = z[k]
    return s


def _functions(p):
    """CasADi functions of one node for the parameter vector ``p`` (numbers): the carried
    states' derivative, the two margin terms and the forward speed."""
    import casadi

    from ..model.casadi_model import margin_terms, state_derivative
    from ..params import KERNEL_INDEX

    z, u = casadi.SX.sym("z", N_X), casadi.SX.sym("u", N_U)
    pv = casadi.DM(np.asarray(p, dtype=np.float64))
    d = state_derivative(_full_state(z), u[0], u[1], pv, casadi)
    f = casadi.Function("f", [z, u], [casadi.vertcat(*[d[i] for i in CARRIED])])
    g = casadi.Function("margin", [z], [casadi.vertcat(*margin_terms(_full_state(z), pv, casadi))])
    R, r = float(p[KERNEL_INDEX["R"]]), float(p[KERNEL_INDEX["r"]])
    v = casadi.Function("speed", [z], [(R + r * casadi.cos(z[_IA])) * z[_ICD]])
    return f, g, v


@dataclasses.dataclass
class PathOptimum:
    """One solve: the course, target speed (m/s) and initial roll (rad); IPOPT's status and
    the seconds it took; the nodes' states (n + 1, 10; chi_f and chi zero), the torques
    (n, 2) N m, the lateral errors (n + 1,) m by the environment's nearest-point search, their
    RMS and largest magnitude; the largest difference of the environment's step from a
    collocation interval (``defects``) in position (m) and in the angles and rates."""

    course: str
    speed: float
    init_roll: float
    status: str
    success: bool
    seconds: float
    states: np.ndarray
    torques: np.ndarray
    lateral: np.ndarray
    rms_lateral: float
    max_lateral: float
    defect_position: float
    defect_ride: float
    intervals: int = 1

    def summary(self) -> dict:
        """The scalars, as JSON-ready numbers."""
        return {
            "course": self.course,
            "speed": self.speed,
            "init_roll_deg": math.degrees(self.init_roll),
            "status": self.status,
            "success": self.success,
            "seconds": round(self.seconds, 1),
            "steps": int(self.torques.shape[0]),
            "intervals": self.intervals,
            "rms_lateral_m": self.rms_lateral,
            "max_lateral_m": self.max_lateral,
            "max_abs_steer_torque": float(np.abs(self.torques[:, 0]).max()),
            "max_abs_roll_deg": float(np.degrees(np.abs(self.states[:, ALPHA]).max())),
            "defect_position_m": self.defect_position,
            "defect_ride": self.defect_ride,
        }


def _check_arguments(cfg, course, speed, intervals, length):
    """``PathOptimumNLP``'s arguments checked (``ValueError`` names the wrong one)."""
    if course not in COURSE_NAMES:
        raise ValueError(f"course must be one of {COURSE_NAMES}, got {course!r}")
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be a positive number of m/s, got {speed!r}")
    if not (isinstance(intervals, int) and 1 <= intervals <= 8):
        raise ValueError(f"intervals must be an integer in [1, 8], got {intervals!r}")
    if not (isinstance(length, (int, float)) and 0 < length <= COURSE_LENGTH):
        raise ValueError(f"length must be in (0, {COURSE_LENGTH:g}] m, got {length!r}")
    if cfg.param_spread:
        raise ValueError("the NLP is of one bicycle: the task's param_spread must be 0")


class PathOptimumNLP:
    """The collocation NLP of one course and speed for a task's ``TaskConfig`` ``cfg``
    (its bicycle and limits; one bicycle, ``param_spread`` 0)."""

    def __init__(
        self,
        cfg,
        course: str,
        speed: float,
        speed_tolerance: float = 0.05,
        intervals: int = 1,
        length: float = COURSE_LENGTH,
        ipopt_options: dict | None = None,
    ):
        import casadi

        _check_arguments(cfg, course, speed, intervals, length)
        self.cfg, self.course, self.speed = cfg, course, float(speed)
        self.h, self.m = float(cfg.dt), int(intervals)
        self.n = n = int(math.ceil(length / self.speed / self.h - 1e-9))
        N, h = n * self.m, self.h / self.m  # collocation intervals and their length
        self.graph = course in ("lane-change", "slalom")
        f, g, vfun = _functions(cfg.p)

        Xs = casadi.MX.sym("X", N_X, N + 1)
        Xm = casadi.MX.sym("Xm", N_X, N)
        U = casadi.MX.sym("U", N_U, n)
        Ui = casadi.reshape(casadi.repmat(U, self.m, 1), N_U, N)  # each step's torque, m times
        Xc = Xs[:, :: self.m]  # the control steps' nodes
        Xi = casadi.MX.sym("xi", n + 1) if self.graph else None
        fmap = f.map(N)
        f0, f1, fm = fmap(Xs[:, :N], Ui), fmap(Xs[:, 1:], Ui), fmap(Xm, Ui)
        mid = Xm - (0.5 * (Xs[:, :N] + Xs[:, 1:]) + h / 8.0 * (f0 - f1))
        simpson = Xs[:, 1:] - Xs[:, :N] - h / 6.0 * (f0 + 4.0 * fm + f1)
        margins = casadi.horzcat(g.map(N + 1)(Xs), g.map(N)(Xm))
        speeds = vfun.map(n)(Xc[:, 1:])
        e, ortho = self._lateral(Xc, Xi)
        umax = np.array([cfg.max_steer_torque, cfg.max_wheel_torque])
        J = casadi.sumsqr(e) / (n + 1) + TORQUE_WEIGHT * casadi.sumsqr(U / casadi.DM(umax)) / n
        parts = [casadi.vec(mid), casadi.vec(simpson), casadi.vec(margins), casadi.vec(speeds)]
        if ortho is not None:
            parts.append(ortho)
        w = casadi.vertcat(
            casadi.vec(Xs), casadi.vec(Xm), casadi.vec(U), *([Xi] if self.graph else [])
        )
        self.sizes = [N_X * (N + 1), N_X * N, N_U * n] + ([n + 1] if self.graph else [])
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.max_iter": 1000,
            "ipopt.tol": 1e-8,
            "ipopt.mu_strategy": "adaptive",
            **(ipopt_options or {}),
        }
        self.solver = casadi.nlpsol(
            "path", "ipopt", {"x": w, "f": J, "g": casadi.vertcat(*parts)}, opts
        )
        self.lbg, self.ubg = self._constraint_bounds(n, N, speed_tolerance)

    def _constraint_bounds(self, n, N, speed_tolerance):
        """(lbg, ubg): the collocation equations hold, every margin >= the task's
        ``min_margin``, each step's speed within ``speed_tolerance`` of the target and the
        orthogonality residuals (graph courses) vanish."""
        cfg = self.cfg
        n_eq, n_mg = 2 * N_X * N, 2 * (2 * N + 1)
        v = self.speed
        lbg = np.r_[
            np.zeros(n_eq),
            np.full(n_mg, cfg.min_margin),
            np.full(n, v * (1 - speed_tolerance)),
            np.zeros(n + 1 if self.graph else 0),
        ]
        ubg = np.r_[
            np.zeros(n_eq),
            np.full(n_mg, np.inf),
            np.full(n, v * (1 + speed_tolerance)),
            np.zeros(n + 1 if self.graph else 0),
        ]
        return lbg, ubg

    def _lateral(self, Xs, Xi):
        """(lateral errors of the nodes, orthogonality residuals or None) as MX."""
        import casadi

        x, y = Xs[_IX, :].T, Xs[_IY, :].T
        if self.course == "straight":
            return y, None
        if self.course == "circle":
            cx, cy, rad = _CIRCLE
            return rad - casadi.sqrt((x - cx) ** 2 + (y - cy) ** 2), None
        gf, dg = _graph(self.course, casadi)
        gx, d = gf(Xi), dg(Xi)
        ortho = (x - Xi) + (y - gx) * d
        return ((y - gx) - d * (x - Xi)) / casadi.sqrt(1.0 + d * d), ortho

    def _bounds(self, x0):
        cfg, n, N = self.cfg, self.n, self.n * self.m
        inf = np.inf
        lx, ux = np.full((N_X, N + 1), -inf), np.full((N_X, N + 1), inf)
        lm, um = np.full((N_X, N), -inf), np.full((N_X, N), inf)
        for lo, hi in ((lx, ux), (lm, um)):
            lo[_IA], hi[_IA] = -cfg.max_roll, cfg.max_roll
            lo[_IP], hi[_IP] = -0.5 * math.pi, 0.5 * math.pi
        lx[:, 0] = ux[:, 0] = x0
        umax = np.array([cfg.max_steer_torque, cfg.max_wheel_torque])[:, None]
        lu, uu = np.broadcast_to(-umax, (N_U, n)), np.broadcast_to(umax, (N_U, n))
        lb = [lx.ravel("F"), lm.ravel("F"), lu.ravel("F")]
        ub = [ux.ravel("F"), um.ravel("F"), uu.ravel("F")]
        if self.graph:
            lb.append(np.full(n + 1, -inf))
            ub.append(np.full(n + 1, inf))
        return np.concatenate(lb), np.concatenate(ub)

    def solve(self, states, torques) -> tuple:
        """(status, success, carried states of the control steps' nodes (n + 1, 8), torques
        (n, 2), seconds) from a guess: node states (k, 10) and torques (k - 1, 2) of a ride
        of the same course in its frame, padded with its last row or cut to the NLP's n
        steps. The ride's first state is the start, held fixed."""
        n, m = self.n, self.m
        S = np.asarray(states, np.float64)[:, list(CARRIED)]
        T = np.asarray(torques, np.float64)
        S = np.vstack([S, np.repeat(S[-1:], max(0, n + 1 - len(S)), 0)])[: n + 1]
        T = np.vstack([T, np.zeros((max(0, n - len(T)), N_U))])[:n]
        x0 = S[0].copy()
        t = np.arange(n * m + 1) / m  # in control steps
        Sf = np.column_stack([np.interp(t, np.arange(n + 1), S[:, c]) for c in range(N_X)])
        guess = [Sf.T.ravel("F"), (0.5 * (Sf[:-1] + Sf[1:])).T.ravel("F"), T.T.ravel("F")]
        if self.graph:
            guess.append(S[:, _IX])
        lbx, ubx = self._bounds(x0)
        w0 = np.clip(np.concatenate(guess), lbx, ubx)
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        seconds = time.perf_counter() - t0
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        Xs = w[: self.sizes[0]].reshape(n * m + 1, N_X)[::m]
        o = self.sizes[0] + self.sizes[1]
        U = w[o : o + self.sizes[2]].reshape(n, N_U)
        return stats["return_status"], bool(stats["success"]), Xs, U, seconds


def _full(Xc):
    out = np.zeros((Xc.shape[0], N_STATE))
    out[:, list(CARRIED)] = Xc
    return out


def defects(cfg, states, torques) -> tuple[float, float]:
    """(largest |x, y| difference in m, largest |theta, alpha, psi, rates| difference) between
    each node's successor and the environment's own step (``cfg``'s method and dt) from the
    node with that step's torques."""
    from ..integrate import step_states

    S = np.asarray(states, np.float64)
    nxt, status = step_states(
        cfg.p,
        S[:-1],
        torques[:, 0],
        torques[:, 1],
        dt=cfg.dt,
        method=cfg.integrator,
        substeps=cfg.substeps,
    )
    if np.any(status != 0):
        raise ValueError(
            "the environment's step left the model's domain from a node of the solution"
        )
    d = np.abs(nxt - S[1:])
    return float(d[:, [X, Y]].max()), float(
        d[:, [THETA, ALPHA, PSI, ALPHA_DOT, PSI_DOT, CHI_DOT]].max()
    )


def lateral_errors(course: str, states) -> np.ndarray:
    """Signed lateral errors (m) of the rear contact points ``states[:, X], states[:, Y]``
    along a ride, by the environment's windowed nearest-point search from the start."""
    c = named_course(course)
    out, hint = [], 0.0
    for x, y in np.asarray(states, np.float64)[:, [X, Y]]:
        e, hint, _ = c.project(float(x), float(y), hint)
        out.append(e)
    return np.array(out)


def solve_path_optimum(
    cfg, course: str, speed: float, guess_states, guess_torques, **kw
) -> PathOptimum:
    """Build and solve the NLP (``PathOptimumNLP``; ``kw`` go to it) from a guess, a ride of
    the course in its frame (states (m, 10), torques (m - 1, 2)) whose first state is the
    start, and check the solution."""
    start = np.asarray(guess_states, np.float64)[0]
    if abs(start[X]) + abs(start[Y]) + abs(start[THETA]) > 1e-12:
        raise ValueError(
            "the guess must start at the course's origin along its start "
            f"tangent (x, y, theta = 0), got {start[[X, Y, THETA]]}"
        )
    nlp = PathOptimumNLP(cfg, course, speed, **kw)
    status, ok, Xc, U, seconds = nlp.solve(guess_states, guess_torques)
    # IPOPT may pass a bound by its relaxation (1e-8 relative); the environment clips too.
    umax = np.array([cfg.max_steer_torque, cfg.max_wheel_torque])
    U = np.clip(U, -umax, umax)
    init_roll = float(start[ALPHA])
    S = _full(Xc)
    if not np.all(np.isfinite(S)) or not np.all(np.isfinite(U)):
        raise RuntimeError(
            f"IPOPT returned non-finite values ({status}) for {course} at {speed} m/s"
        )
    e = lateral_errors(course, S)
    dp, dr = defects(cfg, S, U) if ok else (math.nan, math.nan)
    return PathOptimum(
        course,
        float(speed),
        float(init_roll),
        status,
        ok,
        seconds,
        S,
        U,
        e,
        float(np.sqrt(np.mean(e**2))),
        float(np.abs(e).max()),
        dp,
        dr,
        nlp.m,
    )
