"""``mpc-rt``: the ``mpc`` problem solved in real time, one Gauss-Newton SQP step per control step.

The real-time iteration of Diehl, Bock and Schloeder (2005) on multiple shooting. A plan is
``PREDICTION_STEPS`` RK4 steps of ``PREDICTION_DT`` s: nodes X_0..X_N (ride state and heading,
its rate from the no-slip constraints) and torques U_0..U_N-1 held over each step. At every
control step, for each bicycle of the batch:

1. the last plan, shifted by one control step (``shifted``), is linearised: every step's end
   and Jacobian from its own node (``rk4_steps``, on the recovery NLP's compiled stage
   functions), condensed onto the torques from the observed state: the nodes to first order
   in dU, defects included (``linearise``);
2. one quadratic program in dU, dense and small, is solved by qpOASES: the ``mpc`` cost with
   the nodes linearised (the Gauss-Newton Hessian: the cost is a sum of squares), the torque
   limits as bounds, and the roll limit and both constraint-margin terms at every node as
   linear constraints (the margin ``MARGIN_BACKOFF`` above the task's), softened by one
   slack per node with an L1 and a quadratic penalty so that the QP is always feasible;
3. the first torque of U + dU is applied; U + dU and the nodes it predicts are the plan.

Nothing else is iterated. An episode's first plan is ``mpc``'s NLP on the same prediction
solved by IPOPT (at most ``START_ITERATIONS`` iterations: the cold start, one control step
of the episode, timed like any other). A failed QP keeps the shifted plan; ``MAX_FAILED`` in
a row, or a prediction that is not finite, start afresh the same way.

The weights are ``mpc``'s (Bryson scales of ``mpc.STATE_SCALE``, ``TORQUE_SCALE``,
``HEADING_SCALE``). It differs from ``mpc`` in: the coarser prediction (RK4 steps of
``PREDICTION_DT`` with torques held over each), the state constraints at the nodes only
(``mpc`` also bounds the stage states) and softened, one SQP step instead of IPOPT to
convergence. On a road with a ``friction`` coefficient (``from_env`` reads it) the QP also
keeps both wheels' friction cones and normal forces at both ends of every prediction step
with the step's torques, to first order (``grip_rows``), with the coefficient
``friction_backoff`` below the road's: ``mpc``'s friction block, at the nodes instead of
every stage. ``seconds``,
``solves`` and ``step_times`` record the time spent per control step (linearisation,
condensing and QP together); ``failures`` counts failed QPs and cold starts that IPOPT
did not finish.
"""

from __future__ import annotations

import math
import time

import numpy as np

from cpa_gym.analysis.shooting_stages import N_GRIP, grip_constants, grip_functions, stage_functions
from cpa_gym.params import KERNEL_INDEX

from .acting import SB3Predict
from .baselines import YawIntegral
from .mpc import HEADING_SCALE, STATE_SCALE, TORQUE_SCALE, MPCPolicy, batch_inputs, mpc_arguments

__all__ = [
    "RealTimeMPC",
    "rk4_steps",
    "PREDICTION_STEPS",
    "PREDICTION_DT",
    "START_ITERATIONS",
    "MARGIN_BACKOFF",
    "FRICTION_BACKOFF",
    "MIN_NORMAL",
]

_LAM = KERNEL_INDEX["lam"]
#: Prediction steps and their length (s): 1.2 s, ``mpc``'s horizon.
PREDICTION_STEPS = 30
PREDICTION_DT = 0.04
#: IPOPT iterations of the cold start on an episode's first state.
START_ITERATIONS = 50
#: Failed QPs in a row after which the plan is dropped for a cold start.
MAX_FAILED = 3
#: Penalty per unit of violation of a softened constraint (rad of roll, margin units; L1,
#: and as a quadratic weight), in the cost's units: a violation of 0.01 rad costs as much as
#: 50 deg of roll error at one node (roll weight 1 / (5 deg)^2). Not tuned.
SLACK_PENALTY = 1e4
#: Back-off of the QP's constraint-margin rows above the task's ``min_margin``. One
#: Gauss-Newton step leaves a plan that rides the margin exactly (as a recovery at the slow
#: end does) with no room for the next linearisation: two of the ceiling's recoverable
#: 0.56 m/s starts (seeds 8000022 and 8000038) ended "singular" after 0.3 s when a QP
#: that could no longer keep a node at 0.25 took 0.002 of slack. 0.01 is about 0.6 deg of
#: steer at 75 deg; what it costs and buys is measured in docs/optimum.md.
MARGIN_BACKOFF = 0.01
#: How far below the road's friction coefficient the QP keeps the cones. The plan keeps them
#: at its nodes (every ``PREDICTION_DT``) and to first order in the torques; the road holds
#: them at every integrator stage of the actual motion. Not tuned.
FRICTION_BACKOFF = 0.05
#: The smallest normal force per wheel that the QP keeps, as a share of the weight.
MIN_NORMAL = 0.02
_NX, _NU = 6, 2  # roll, steer, roll rate, steer rate, rear-wheel rate, heading; Ts, Tr


def rk4_steps(X, U, p, h, fn=None):
    """(ends (N, 6), Jacobians d end / d(x, u) (N, 6, 8)) of one RK4 step of ``h`` s from
    each node ``X`` (N, 6: roll, steer, their rates, rear-wheel rate, heading) with its
    torques ``U`` (N, 2) held, for the parameter vector ``p``.

    Built on the recovery NLP's compiled stage functions (``shooting_stages``), so nothing
    new is compiled: the residual M(z) a - f(z, u) is linear in the accelerations a, so
    a = -M^-1 r(z, u, 0) with M's columns r(z, u, e_j) - r(z, u, 0), and da/d(z, u) =
    -M^-1 dr/d(z, u) at (z, u, a) (the implicit function theorem); the yaw rate and its
    gradient from ``yaw`` and ``yaw_jac``. The step's Jacobian is the chain rule through
    the four stages."""
    fn = fn or stage_functions()
    X, U = np.asarray(X, np.float64), np.asarray(U, np.float64)
    N = X.shape[0]
    res, jac, yaw, yaw_jac = _mapped(fn, N)
    eye = np.zeros((N, _NX, _NX + _NU))
    eye[:, np.arange(_NX), np.arange(_NX)] = 1.0

    def f(z):
        """(z_dot (N, 6), d z_dot / d(z, u) (N, 6, 8))."""
        acc, dacc = _accelerations(res, jac, z, U, p)
        zd = np.column_stack([z[:, 2], z[:, 3], acc, np.asarray(yaw(z[:, :5].T, p)).ravel()])
        D = np.zeros((N, _NX, _NX + _NU))
        D[:, 0, 2] = D[:, 1, 3] = 1.0
        D[:, 2:5, :5], D[:, 2:5, 6:] = dacc[:, :, :5], dacc[:, :, 5:]
        D[:, 5, :5] = np.asarray(yaw_jac(z[:, :5].T, p)).reshape(N, 5)
        return zd, D

    def chain(D, dz):
        """The derivative of z_dot in (x, u) from its derivative in (z, u) and dz / d(x, u)."""
        out = D[:, :, :_NX] @ dz
        out[:, :, _NX:] += D[:, :, _NX:]
        return out

    k1, D1 = f(X)
    dk1 = chain(D1, eye)
    k2, D2 = f(X + 0.5 * h * k1)
    dk2 = chain(D2, eye + 0.5 * h * dk1)
    k3, D3 = f(X + 0.5 * h * k2)
    dk3 = chain(D3, eye + 0.5 * h * dk2)
    k4, D4 = f(X + h * k3)
    dk4 = chain(D4, eye + h * dk3)
    end = X + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return end, eye + h / 6.0 * (dk1 + 2.0 * dk2 + 2.0 * dk3 + dk4)


def _accelerations(res, jac, z, U, p):
    """(accelerations (N, 3), their derivatives in (ride z, u) (N, 3, 7)) at ride states
    ``z`` (N, >= 5) with torques ``U`` (N, 2), by ``res`` and ``jac`` mapped over 4 N and N
    (the implicit function theorem on the residual, as ``rk4_steps`` says)."""
    N = z.shape[0]
    w = np.column_stack([z[:, :5], U, np.zeros((N, 3))])
    w4 = np.repeat(w[None], 4, axis=0)
    w4[1:, :, 7:] = np.eye(3)[:, None, :]  # a = 0, then the unit accelerations
    r = np.asarray(res(w4.reshape(4 * N, 10).T, p)).T.reshape(4, N, 3)
    M = (r[1:] - r[0]).transpose(1, 2, 0)  # (N, 3, 3): column j is r(e_j) - r(0)
    acc = np.linalg.solve(M, -r[0][:, :, None])[:, :, 0]
    w[:, 7:] = acc  # dr/d(z, u) at the accelerations: M depends on z
    J = np.asarray(jac(w.T, p)).reshape(3, N, 10).transpose(1, 0, 2)
    return acc, -np.linalg.solve(M, J[:, :, :7])


_MAPS: dict = {}


def _mapped(fn, N):
    """(res over 4 N, jac, yaw, yaw_jac over N) of ``fn``: CasADi's maps, built once."""
    key = (id(fn), N)
    if key not in _MAPS:
        _MAPS[key] = (fn.res.map(4 * N), fn.jac.map(N), fn.yaw.map(N), fn.yaw_jac.map(N))
    return _MAPS[key]


def _check_arguments(horizon_steps, prediction_dt, margin_backoff, friction, backoff) -> None:
    """ValueError naming the first of ``RealTimeMPC``'s own arguments out of range."""
    if int(horizon_steps) < 1 or not prediction_dt > 0.0:
        raise ValueError(
            f"horizon_steps must be >= 1 and prediction_dt > 0, got {horizon_steps}, "
            f"{prediction_dt}"
        )
    if not 0.0 <= float(margin_backoff) < 1.0:
        raise ValueError(f"margin_backoff must be in [0, 1), got {margin_backoff!r}")
    if friction is not None and not (
        math.isfinite(float(friction)) and 0.0 <= float(backoff) < float(friction)
    ):
        raise ValueError(
            "friction must be a finite coefficient above friction_backoff >= 0, got "
            f"friction={friction!r}, friction_backoff={backoff!r}"
        )


class RealTimeMPC(SB3Predict):
    """Real-time-iteration MPC (see the module docstring). ``step_times`` holds the seconds of
    every row's computation at every control step (one entry per row and step)."""

    name = "mpc-rt"

    def __init__(
        self,
        bike,
        max_steer_torque,
        max_wheel_torque,
        dt,
        max_roll,
        min_margin,
        horizon_steps: int = PREDICTION_STEPS,
        prediction_dt: float = PREDICTION_DT,
        heading: bool = True,
        observes_heading: bool = False,
        heading_scale: float = HEADING_SCALE,
        start_iterations: int = START_ITERATIONS,
        margin_backoff: float = MARGIN_BACKOFF,
        friction: float | None = None,
        friction_backoff: float = FRICTION_BACKOFF,
    ):
        _check_arguments(horizon_steps, prediction_dt, margin_backoff, friction, friction_backoff)
        self.N, self.h = int(horizon_steps), float(prediction_dt)
        self.margin_backoff = float(margin_backoff)
        self.dt = float(dt)
        self.p = np.asarray(bike.p, np.float64)
        self.rim = (bike.params.R, bike.params.r)
        self.max_t = np.array([max_steer_torque, max_wheel_torque], dtype=np.float64)
        self.max_roll, self.min_margin = float(max_roll), float(min_margin)
        self.sin_lam = math.sin(float(self.p[_LAM]))
        R, r = self.rim
        xw = [1.0 / s**2 for s in STATE_SCALE]
        xw[4] = 1.0 / (STATE_SCALE[4] / (R + r)) ** 2  # speed error in chi_dot units
        self.heading, self.observes_heading = bool(heading), bool(observes_heading)
        xw.append(1.0 / heading_scale**2 if self.heading else 0.0)
        self.q = np.tile(np.asarray(xw), self.N)  # node weights, nodes 1..N stacked
        self.r = np.tile([1.0 / s**2 for s in TORQUE_SCALE], self.N)
        self.start_iterations = int(start_iterations)
        self.starter = MPCPolicy(
            bike,
            max_steer_torque,
            max_wheel_torque,
            self.h,
            max_roll,
            min_margin,
            horizon_steps=self.N,
            max_iter=self.start_iterations,
            heading=self.heading,
            heading_scale=heading_scale,
            friction=friction,
        )
        self.fn = stage_functions()
        self.margin, self.margin_jac = self.fn.margin.map(self.N), self.fn.margin_jac.map(self.N)
        # torques; one slack per node, shared by its roll and both margin rows (a slack per
        # row would make the QP 150 variables instead of 90, and qpOASES 3-4 times slower)
        nv, nc = 2 * self.N, self.N
        self.nv, self.nc = nv, nc
        self._set_friction(friction, friction_backoff)
        self.qp = self._new_qp()
        self.yaw_integral = YawIntegral(dt)
        self.plans: list = []
        self.seconds, self.solves, self.failures = 0.0, 0, 0
        self.step_times: list[float] = []

    def _set_friction(self, friction, backoff) -> None:
        """The QP's rows (4 N: roll twice, both margin terms; with a ``friction``, 2 N_GRIP N
        more: ``grip_rows``) and the friction block's mapped functions and constants."""
        self.friction = None if friction is None else float(friction)
        self.friction_backoff = float(backoff)
        self.n_rows = 4 * self.N
        if self.friction is not None:
            fg = grip_functions()
            self.grip, self.grip_jac = fg.grip.map(self.N), fg.grip_jac.map(self.N)
            self.grip_c = grip_constants(self.p, self.friction - self.friction_backoff)
            self.n_rows += 2 * N_GRIP * self.N

    def _new_qp(self):
        """A qpOASES solver of the dense QP; a new one after a failure: CasADi's interface
        hot-starts every solve from the previous one, and fails every solve after a failed
        one."""
        import casadi

        n = self.nv + self.nc
        return casadi.conic(
            "mpc_rt",
            "qpoases",
            {"h": casadi.Sparsity.dense(n, n), "a": casadi.Sparsity.dense(self.n_rows, n)},
            {"printLevel": "none", "error_on_fail": False},
        )

    @classmethod
    def from_env(cls, env, **kw) -> RealTimeMPC:
        """For the bicycle, limits and control period of a (single or vector) env."""
        args, heading_task, friction = mpc_arguments(env)
        kw.setdefault("observes_heading", heading_task)
        kw.setdefault("friction", friction)
        return cls(*args, **kw)

    def reset(self, n_envs: int) -> None:
        """Forget the plans and heading integrals of ``n_envs`` episodes."""
        self.plans = [None] * n_envs
        self.yaw_integral.reset(n_envs)

    def linearise(self, x0, X, U):
        """(Xc (N, 6), G (6 N, 2 N)): the nodes 1..N that the steps of plan (``X`` (N + 1, 6)
        nodes, ``U`` (N, 2) torques) predict to first order from ``x0`` with the torques
        unchanged, and their derivatives in the torques, condensed from the steps'
        Jacobians: dX_k+1 = A_k dX_k + B_k dU_k + (F_k - X_k+1), dX_0 = x0 - X_0."""
        N = self.N
        try:
            F, J = rk4_steps(X[:-1], U, self.p, self.h, self.fn)
        except np.linalg.LinAlgError:  # a node where the mass matrix is singular
            return np.full((N, _NX), np.nan), np.full((N * _NX, 2 * N), np.nan)
        Xc = np.empty((N, _NX))
        G = np.zeros((N, _NX, 2 * N))
        c = np.asarray(x0, np.float64) - X[0]
        for k in range(N):
            Ak, Bk = J[k, :, :_NX], J[k, :, _NX:]
            c = F[k] + Ak @ c - X[k + 1]
            Xc[k] = X[k + 1] + c
            if k:
                G[k, :, : 2 * k] = Ak @ G[k - 1, :, : 2 * k]
            G[k, :, 2 * k : 2 * k + 2] = Bk
        return Xc, G.reshape(N * _NX, 2 * N)

    def _qp_step(self, x0, X, U, x_ref):
        """One SQP step from plan (X, U): (the new plan's nodes (N + 1, 6), torques (N, 2),
        whether the QP solved)."""
        N, nv, nc = self.N, self.nv, self.nc
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging plan: checked below
            Xc, G = self.linearise(x0, X, U)
        if not (np.all(np.isfinite(Xc)) and np.all(np.isfinite(G))):
            return np.full_like(X, np.nan), U, False
        e = (Xc - x_ref).ravel()
        H = np.zeros((nv + nc, nv + nc))
        H[:nv, :nv] = 2.0 * (G.T @ (self.q[:, None] * G) + np.diag(self.r))
        H[nv:, nv:] = np.eye(nc) * 2.0 * SLACK_PENALTY  # and a quadratic one: H > 0
        g = np.concatenate(
            [2.0 * (G.T @ (self.q * e) + self.r * U.ravel()), np.full(nc, SLACK_PENALTY)]
        )
        # rows: roll_k + s_k >= -max_roll, roll_k - s_k <= max_roll, then each margin term
        # of node k + s_k >= min_margin
        Gr = G.reshape(N, _NX, nv)
        A = np.zeros((self.n_rows, nv + nc))
        lba, uba = np.empty(self.n_rows), np.full(self.n_rows, np.inf)
        eye = np.eye(N)
        A[:N, :nv], A[:N, nv:] = Gr[:, 0], eye
        lba[:N], uba[:N] = -self.max_roll - Xc[:, 0], np.inf
        A[N : 2 * N, :nv], A[N : 2 * N, nv:] = Gr[:, 0], -eye
        lba[N : 2 * N], uba[N : 2 * N] = -np.inf, self.max_roll - Xc[:, 0]
        Q = np.vstack([Xc[:, 0], Xc[:, 1]])
        m = np.asarray(self.margin(Q, self.sin_lam))  # (2, N)
        mj = np.asarray(self.margin_jac(Q, self.sin_lam))  # (2, 2 N)
        for t in range(2):
            rows = slice((2 + t) * N, (3 + t) * N)
            A[rows, :nv] = mj[t, 0::2][:, None] * Gr[:, 0] + mj[t, 1::2][:, None] * Gr[:, 1]
            A[rows, nv:] = eye
            lba[rows], uba[rows] = self.min_margin + self.margin_backoff - m[t], np.inf
        if self.friction is not None:
            try:
                grip, D = self.grip_rows(x0, Xc, Gr, U)
            except np.linalg.LinAlgError:  # a predicted node where the mass matrix is singular
                return np.full_like(X, np.nan), U, False
            for j in range(N_GRIP):  # step k's rows (both ends) share node k + 1's slack
                rows = slice((4 + 2 * j) * N, (6 + 2 * j) * N)
                A[rows, :nv], A[rows, nv:] = D[:, j], np.vstack([eye, eye])
                lba[rows] = (MIN_NORMAL if j >= 2 else 0.0) - grip[j]
        lbx = np.concatenate([(-self.max_t[None] - U).ravel(), np.zeros(nc)])
        ubx = np.concatenate([(self.max_t[None] - U).ravel(), np.full(nc, np.inf)])
        sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        if not self.qp.stats()["success"]:
            self.qp = self._new_qp()
            return X, U, False
        dU = np.asarray(sol["x"]).ravel()[:nv]
        Xn = np.vstack([x0, Xc + (G @ dU).reshape(N, _NX)])
        return Xn, np.clip(U + dU.reshape(N, 2), -self.max_t, self.max_t), True

    def grip_rows(self, x0, Xc, Gr, U):
        """(the friction block ``shooting_stages._grip`` at both ends of every prediction step
        with the step's torques, (x_k, U_k) then (x_k+1, U_k), k = 0..N-1, x_0 = ``x0`` and
        x_k = ``Xc[k - 1]`` (N_GRIP, 2 N: the steps' starts, then their ends), its derivatives
        in the torques (2 N, N_GRIP, 2 N)): each wheel's cone (mu^2 N^2 - H^2) / weight^2 with
        mu the road's coefficient less the back-off, then each normal force / weight; ``Gr``
        (N, 6, 2 N) the nodes' derivatives in the torques, the accelerations' by
        ``_accelerations``. A step holds its torques while its state moves: both ends."""
        N = self.N
        res, jac = _mapped(self.fn, N)[:2]
        starts = np.zeros_like(Gr)
        starts[1:] = Gr[:-1]  # the first step starts at the observed state
        g, D = [], []
        for S, dS in ((np.vstack([x0, Xc[:-1]]), starts), (Xc, Gr)):
            acc, dacc = _accelerations(res, jac, S, U, self.p)
            W = np.column_stack([S[:, :5], U, acc]).T
            g.append(np.asarray(self.grip(W, self.p, self.grip_c)))
            J = np.asarray(self.grip_jac(W, self.p, self.grip_c)).reshape(N_GRIP, N, 10)
            J = J.transpose(1, 0, 2)  # (N, N_GRIP, 10) in (ride z, u, a)
            Dk = (J[:, :, :5] + J[:, :, 7:] @ dacc[:, :, :5]) @ dS[:, :5]
            du = J[:, :, 5:7] + J[:, :, 7:] @ dacc[:, :, 5:]
            for k in range(N):
                Dk[k, :, 2 * k : 2 * k + 2] += du[k]
            D.append(Dk)
        return np.hstack(g), np.concatenate(D)

    def plan(self, x0, x_ref, plan=None, failed=0):
        """(nodes (N + 1, 6), torques (N, 2), failed QPs in a row) after one SQP step from
        ``plan`` for the ride state and heading error ``x0`` (6,). A QP that fails keeps
        ``plan`` (shifted already); ``MAX_FAILED`` failures in a row, a plan whose
        prediction is not finite, or no plan (None) start afresh: ``cold_start``."""
        if plan is not None:
            X, U, ok = self._qp_step(x0, *plan, x_ref)
            if ok:
                return X, U, 0
            self.failures += 1
            if np.all(np.isfinite(X)) and failed + 1 < MAX_FAILED:
                return np.vstack([x0, plan[0][1:]]), plan[1], failed + 1
        return (*self.cold_start(x0, x_ref), 0)

    def cold_start(self, x0, x_ref):
        """The plan of ``mpc``'s NLP on the same prediction steps, solved by IPOPT (at most
        ``start_iterations`` iterations) from every node at ``x0``."""
        before = self.starter.failures
        _, w = self.starter.solve(x0[:5], x_ref[4], None, x0[5])
        self.failures += self.starter.failures - before
        L = self.starter.sh.layout
        X, U = L.unpack(w)[:2]
        Th = L.unpack_heading(w)[0] if L.heading else np.zeros(self.N + 1)
        return np.column_stack([X, Th]), np.clip(U, -self.max_t, self.max_t)

    def shifted(self, plan):
        """``plan`` one control step on: its nodes and torques sampled (linearly between
        steps) at the new prediction times, the last step held."""
        s = min(self.dt / self.h, 1.0)
        X, U = plan
        return (
            (1.0 - s) * X + s * np.vstack([X[1:], X[-1:]]),
            (1.0 - s) * U + s * np.vstack([U[1:], U[-1:]]),
        )

    def act(self, obs, episode_start=None, deterministic=True):
        """Actions in [-1, 1] for a batch of observations (one SQP step per row)."""
        n, start, x, chi_ref, e_h = batch_inputs(self, obs, episode_start, self.plans)
        out = np.zeros((n, 2))
        for i in range(n):
            t0 = time.perf_counter()
            if start[i]:
                self.plans[i] = None
            x0 = np.r_[x[i], e_h[i]]  # e_h is zero without the heading
            x_ref = np.array([0.0, 0.0, 0.0, 0.0, chi_ref[i], 0.0])
            last = self.plans[i]
            if last is None:
                self.plans[i] = self.plan(x0, x_ref)
            else:
                self.plans[i] = self.plan(x0, x_ref, self.shifted(last[:2]), last[2])
            out[i] = self.plans[i][1][0] / self.max_t
            dt = time.perf_counter() - t0
            self.seconds += dt
            self.solves += 1
            self.step_times.append(dt)
        return np.clip(out, -1.0, 1.0).astype(np.float32)
