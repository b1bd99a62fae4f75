"""Stage-lifted multiple shooting of the CPA bicycle's ride states, for IPOPT through CasADi.

One explicit Runge-Kutta step of the environment (tableau A, b, step h, constant torques)
is written as equations in its stage values instead of as a nested expression: for step k
and stage s the NLP carries the stage state Z_ks (5 ride states) and the stage
accelerations a_ks (3), with

    Z_ks = X_k + h sum_{j<s} A[s][j] K_kj,       K_kj = (Z_kj rates, a_kj)     (linear)
    M(Z_ks) a_ks - f(Z_ks, U_k) = 0                                            (per stage)
    X_k+1 = X_k + h sum_s b_s K_ks                                             (linear)

so its solutions are exactly the explicit steps (the step's accelerations are M^-1 f; the
NLP keeps M a = f, which has no division and no NaN where M is near singular). Every
nonlinear equation then involves 10 variables. That is what makes it fast: CasADi's
automatic derivatives of the nested 13-stage step colour the whole Jacobian and interpret
a graph many times the step's size, while here the Jacobian and the Hessian of the
Lagrangian are assembled from 3x10 and 10x10 blocks of one stage, computed by C code that
CasADi generates and ``cc`` compiles once per machine (cached by the hash of the code, in
``CPA_GYM_CACHE`` or ``~/.cache/cpa_gym``; without a compiler CasADi's virtual machine
evaluates the same functions, slower). ``python benchmarks/bench_shooting.py`` times both.
The stage functions are built in ``shooting_stages``, the decision vector's ``Layout`` and
the linear rows in ``shooting_layout``; this module assembles and solves the NLP.

Decision vector w = (X (n+1, 5), U (n, 2), Z (n S, 5), a (n S, 3)), each row-major, stage
row i = k S + s. Constraints g = (linear rows: X_0 = x0, the stage and step equations;
stage residuals (3 per stage); the two constraint-margin terms of every stage state;
the terminal forward speed). ``variable_bounds`` puts the torque limits and the roll and
steer limits of nodes and stage states into simple bounds, which IPOPT's iterates never
leave, so they stay inside the model's domain.

With ``heading=True`` the heading theta joins the nodes (it is cyclic: nothing depends on
it, so only its nodes are needed) and the yaw rate of every stage is a variable y_ks:

    theta_k+1 = theta_k + h sum_s b_s y_ks,      y_ks - theta_dot(Z_ks) = 0

(theta_dot from the no-slip constraints, ``_kernel_casadi.dependent``; these are the
environment's own heading steps). w gains (Theta (n+1), y (n S)) at its end, g the yaw
residuals at its end, and the NLP parameter (theta_0, theta_ref) after (x0, x_ref).

With a ``friction`` coefficient mu the ground must supply every stage's forces: g gains, at
its very end, each stage's friction block (``shooting_stages._grip``: both wheels' friction
cones mu^2 N^2 - H^2 >= 0 and normal forces N > 0, over the weight), functions of the
stage's own 10 variables like its residual. The stages are where the environment checks its
``friction`` too (its last stage, c = 1, is the step's end to the method's accuracy).
"""

from __future__ import annotations

import math

import numpy as np

from ..model import _kernel_casadi as _k
from .shooting_layout import Layout, _assembly, _linear_rows, explicit_stages, lag_values
from .shooting_stages import (
    _TRIL,
    _TRIL_RIDE,
    N_ACC,
    N_GRIP,
    N_LOCAL,
    N_RIDE,
    N_U,
    _yaw_rate,
    grip_constants,
    grip_functions,
    grip_push_functions,
    push_functions,
    stage_functions,
)

__all__ = ["LiftedShooting"]


class LiftedShooting:
    """The NLP  min f(w)  s.t. the dynamics, margins and terminal speed, of ``n`` steps of
    ``h`` s with tableau (A, b) for the parameter vector ``p``; x0 is the NLP parameter.

    The NLP's parameter is (x0, x_ref), 10 numbers: the initial ride state and the nodes'
    reference. ``u_weight`` (2,) and ``x_weight`` (5,): f = sum_k (u_weight . U_k^2) + sum
    over nodes 1..n of x_weight . (X_k - x_ref)^2.
    ``rim`` = (R, r): the terminal speed is (R + r cos alpha_n) chi_dot_n. ``solver``: the
    ``casadi.nlpsol`` (IPOPT) with ``jac_g`` and ``hess_lag`` given; ``ipopt_options``
    are merged into its options.
    ``heading``: also the heading (module docstring); the parameter is then (x0, x_ref,
    theta_0, theta_ref), 12 numbers, and ``heading_weight`` weighs (Theta_k - theta_ref)^2
    of nodes 1..n in f.
    ``friction``: the friction coefficient of the stages' friction blocks (module
    docstring; None: none). ``actuator_tau`` (2,) s: the torques are commands through a lag
    (``shooting_layout``; None: they act as commanded)."""

    def __init__(
        self,
        p,
        h,
        A,
        b,
        n,
        u_weight,
        x_weight=None,
        rim=(0.0, 0.0),
        ipopt_options=None,
        compile=True,
        heading=False,
        heading_weight=0.0,
        friction=None,
        push_steps=0,
        actuator_tau=None,
    ):
        import casadi

        self.p, self.h, self.n, self.S = np.asarray(p, np.float64), float(h), int(n), len(b)
        self.A, self.b, self.rim = A, b, (float(rim[0]), float(rim[1]))
        self.tau = None if actuator_tau is None else np.asarray(actuator_tau, np.float64)
        L = self.layout = Layout(self.n, self.S, heading, lag=self.tau is not None)
        self.fn = stage_functions(compile)
        nS = self.n * self.S
        self.lin = _linear_rows(L, A, b, self.h, self.tau)
        self.n_lin = n_lin = self.lin[3]
        i = np.arange(nS)
        # the local variables of every stage residual (nS, 10) and its roll and steer (nS, 2)
        self.loc = np.column_stack(
            [L.Z(i, c) for c in range(N_RIDE)]
            + [L.stage_torque(i, c) for c in range(N_U)]
            + [L.A(i, c) for c in range(N_ACC)]
        )
        self.qloc = np.column_stack([L.Z(i, 0), L.Z(i, 1)])
        self.R0, self.M0 = n_lin, n_lin + 3 * nS
        self.iS = self.M0 + 2 * nS  # the terminal speed's row
        self.Y0 = self.iS + 1  # the first yaw residual's row
        self.G0 = self.Y0 + L.nY  # the first friction row
        self.friction = None if friction is None else float(friction)
        self.n_g = self.G0 + (N_GRIP * nS if self.friction is not None else 0)
        self.fg, self.grip_c = None, None
        if self.friction is not None:
            self.fg, self.grip_c = grip_functions(compile), self._grip_constants()
        self.iN = (int(L.X(self.n, 0)), int(L.X(self.n, 4)))
        self.w = casadi.MX.sym("w", L.size)
        self._set_push(push_steps)
        # the NLP's parameter: the initial ride state, then the reference of the nodes (then
        # the initial heading and its reference; then the push)
        self.P = casadi.MX.sym("p", 2 * N_RIDE + 2 * L.heading + (self.push_steps > 0))
        self.x0, self.xr = self.P[:N_RIDE], self.P[N_RIDE : 2 * N_RIDE]
        self.g = self._constraints()
        self.f = self._objective(u_weight, x_weight, heading_weight)
        self.jac_g, self.hess_lag = self._derivative_functions()
        nlp = {"x": self.w, "p": self.P, "f": self.f, "g": self.g}
        self.solver = casadi.nlpsol("lifted", "ipopt", nlp, self._solver_options(ipopt_options))

    def _set_push(self, push_steps):
        """A lateral push on the first ``push_steps`` steps, of the force the parameter's last
        entry gives (N): its stages are the first push_steps S."""
        self.push_steps = int(push_steps)
        if not 0 <= self.push_steps <= self.n:
            raise ValueError(f"push_steps must be in [0, {self.n}], got {push_steps}")
        self.fp = push_functions() if self.push_steps else None
        pushed_grip = self.push_steps and self.friction is not None
        self.fg_push = grip_push_functions() if pushed_grip else None

    def _derivative_functions(self):
        """(jac_g, hess_lag): the constraint Jacobian and the Lagrangian's Hessian as the
        CasADi functions IPOPT is given."""
        import casadi

        jac, hess, lam_f, lam_g = self._jacobian(), *self._hessian()
        F = casadi.Function
        jac_g = F("nlp_jac_g", [self.w, self.P], [self.g, jac], ["x", "p"], ["g", "jac_g_x"])
        hess_lag = F(
            "nlp_hess_l",
            [self.w, self.P, lam_f, lam_g],
            [hess],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )
        return jac_g, hess_lag

    def _solver_options(self, ipopt_options) -> dict:
        """The ``nlpsol`` options: quiet IPOPT, tolerances, the derivative functions, then
        ``ipopt_options``."""
        return {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.max_iter": 100,
            "ipopt.tol": 1e-9,
            "ipopt.constr_viol_tol": 1e-9,
            "jac_g": self.jac_g,
            "hess_lag": self.hess_lag,
            # the compiled stage functions have no derivatives of their own, so CasADi
            # must not differentiate g for the bound and parameter multipliers
            "no_nlp_grad": True,
            "calc_lam_p": False,
            "calc_lam_x": False,
            "calc_f": False,
            "calc_g": False,
            **(ipopt_options or {}),
        }

    def _stage_inputs(self):
        import casadi

        nS, w = self.n * self.S, self.w
        W = casadi.reshape(w[self.loc.ravel().tolist()], N_LOCAL, nS)
        Q = casadi.reshape(w[self.qloc.ravel().tolist()], 2, nS)
        sl = math.sin(float(self.p[_k.PARAMETERS.index("lam")]))
        return W, Q, casadi.DM(self.p), sl

    def _grip_constants(self):
        """(mu^2, 1 / weight) of the friction block (``shooting_stages.grip_constants``)."""
        import casadi

        return casadi.DM(grip_constants(self.p, self.friction))

    def _constraints(self):
        import casadi

        lr, lc, lv, n_lin = self.lin
        Lsp, PL = _assembly(lr, lc, (n_lin, self.layout.size))
        Lmat = casadi.DM(Lsp, np.array(casadi.mtimes(PL, casadi.DM(lv))).ravel())
        L, nS, w = self.layout, self.n * self.S, self.w
        if L.heading:  # the rows of theta_0 and the heading steps come last
            n_ride = n_lin - L.nTh
            rhs = casadi.vertcat(
                self.x0,
                casadi.DM.zeros(n_ride - N_RIDE),
                self.P[2 * N_RIDE],
                casadi.DM.zeros(self.n),
            )
        else:
            rhs = casadi.vertcat(self.x0, casadi.DM.zeros(n_lin - N_RIDE))
        W, Q, pv, sl = self._stage_inputs()
        (ia, ic), (R_t, r_c) = self.iN, self.rim
        res = casadi.vec(self.fn.res.map(nS)(W, pv))
        if self.push_steps:
            res = res - self._push_residual(Q, pv)
        g = [
            casadi.mtimes(Lmat, w) - rhs,
            res,
            casadi.vec(self.fn.margin.map(nS)(Q, sl)),
            (R_t + r_c * casadi.cos(w[ia])) * w[ic],
        ]
        if L.heading:
            g.append(
                w[L.Y(np.arange(nS)).tolist()]
                - casadi.vec(self.fn.yaw.map(nS)(self._ride_inputs(), pv))
            )
        if self.friction is not None:
            g.append(self._grip_map("grip", (W,), pv, self.grip_c))
        return casadi.vertcat(*g)

    def _grip_map(self, name, cols, *rest):
        """The friction block function ``name`` over every stage (per-stage inputs ``cols``),
        the pushed stages' with the push's share of the ground forces, as one column."""
        import casadi

        nS, m = self.n * self.S, self.push_steps * self.S
        parts = []
        if m:
            f = getattr(self.fg_push, name).map(m)
            parts.append(f(*[x[:, :m] for x in cols], self.P[-1], *rest))
        if m < nS:
            parts.append(getattr(self.fg, name).map(nS - m)(*[x[:, m:] for x in cols], *rest))
        return casadi.vertcat(*[casadi.vec(x) for x in parts])

    def _push_residual(self, Q, pv):
        """The push's share F Q(z) of the stage residuals (3 n S)."""
        import casadi

        nS, m = self.n * self.S, self.push_steps * self.S
        Qs = casadi.vec(self.fp.push.map(m)(Q[:, :m], pv))
        return casadi.vertcat(self.P[-1] * Qs, casadi.DM.zeros(3 * (nS - m)))

    def _push_jacobian(self, Q, pv) -> tuple:
        """(rows, cols, values) of -F dQ/d(alpha, psi) in the pushed stages' residuals."""
        import casadi

        m = self.push_steps * self.S
        ip = np.arange(m)
        rows = self.R0 + 3 * np.repeat(ip, 6) + np.tile(np.arange(3), 2 * m)
        cols = np.repeat(self.qloc[ip].ravel(), 3)
        vals = -self.P[-1] * casadi.vec(self.fp.push_jac.map(m)(Q[:, :m], pv))
        return rows, cols, vals

    def _push_hessian(self, Q, MU, pv) -> tuple:
        """(rows, cols, values) of -F d2(mu . Q)/d(alpha, psi)2 of the pushed stages."""
        import casadi

        m, L = self.push_steps * self.S, self.layout
        ip = np.arange(m)
        rows = np.column_stack([L.Z(ip, 0), L.Z(ip, 1), L.Z(ip, 1)]).ravel()
        cols = np.column_stack([L.Z(ip, 0), L.Z(ip, 0), L.Z(ip, 1)]).ravel()
        vals = -self.P[-1] * casadi.vec(self.fp.push_hess.map(m)(Q[:, :m], MU[:, :m], pv))
        return rows, cols, vals

    def _ride_inputs(self):
        """The ride states of every stage, (5, n S)."""
        import casadi

        ride = self.loc[:, :N_RIDE].ravel().tolist()
        return casadi.reshape(self.w[ride], N_RIDE, self.n * self.S)

    def _objective(self, u_weight, x_weight, heading_weight):
        import casadi

        L, n = self.layout, self.n
        diag = np.zeros(L.size)
        for c in range(N_U):
            diag[L.U(np.arange(n), c)] = float(u_weight[c])
        # the reference of node entry (k, c) is ref[c]: w - E ref with E a constant 0/1 matrix
        rows, cols = [], []
        if x_weight is not None:
            for c in range(N_RIDE):
                idx = L.X(np.arange(1, n + 1), c)
                diag[idx] = float(x_weight[c])
                rows += idx.tolist()
                cols += [c] * n
        ref = self.xr
        if L.heading:
            idx = L.Th(np.arange(1, n + 1))
            diag[idx] = float(heading_weight)
            rows += idx.tolist()
            cols += [N_RIDE] * n
            ref = casadi.vertcat(self.xr, self.P[2 * N_RIDE + 1])
        self.diag = diag
        n_ref = ref.shape[0]
        E = (
            casadi.DM(casadi.Sparsity.triplet(L.size, n_ref, rows, cols), 1.0)
            if rows
            else casadi.DM(L.size, n_ref)
        )
        dw = self.w - casadi.mtimes(E, ref)
        return casadi.dot(casadi.DM(diag) * dw, dw)

    def _jacobian(self):
        """dg/dw as an MX: the contributions' (row, col) in the order of their values (the
        vec of each mapped block function's output), summed into CCS by a constant matrix."""
        import casadi

        lr, lc, lv, _ = self.lin
        nS, i, w = self.n * self.S, np.arange(self.n * self.S), self.w
        (ia, ic), (R_t, r_c) = self.iN, self.rim
        rows = [
            lr,
            self.R0 + 3 * np.repeat(i, 3 * N_LOCAL) + np.tile(np.arange(3), N_LOCAL * nS),
            self.M0 + 2 * np.repeat(i, 4) + np.tile([0, 1], 2 * nS),
            [self.iS] * 2,
        ]
        cols = [lc, np.repeat(self.loc.ravel(), 3), np.repeat(self.qloc.ravel(), 2), [ia, ic]]
        W, Q, pv, sl = self._stage_inputs()
        dspeed = casadi.vertcat(-r_c * casadi.sin(w[ia]) * w[ic], R_t + r_c * casadi.cos(w[ia]))
        vals = [
            casadi.DM(lv),
            casadi.vec(self.fn.jac.map(nS)(W, pv)),
            casadi.vec(self.fn.margin_jac.map(nS)(Q, sl)),
            dspeed,
        ]
        if self.layout.heading:  # d(y_i - theta_dot(Z_i)): 1 on y_i, -yaw_jac on Z_i
            rows += [self.Y0 + i, self.Y0 + np.repeat(i, N_RIDE)]
            cols += [self.layout.Y(i), self.loc[:, :N_RIDE].ravel()]
            vals += [
                casadi.DM.ones(nS),
                -casadi.vec(self.fn.yaw_jac.map(nS)(self._ride_inputs(), pv)),
            ]
        if self.friction is not None:  # the friction blocks: dense (4, 10) per stage
            rows.append(
                self.G0
                + N_GRIP * np.repeat(i, N_GRIP * N_LOCAL)
                + np.tile(np.arange(N_GRIP), N_LOCAL * nS)
            )
            cols.append(np.repeat(self.loc.ravel(), N_GRIP))
            vals.append(self._grip_map("grip_jac", (W,), pv, self.grip_c))
        if self.push_steps:
            for part, x in zip((rows, cols, vals), self._push_jacobian(Q, pv), strict=True):
                part.append(x)
        sp, P = _assembly(np.concatenate(rows), np.concatenate(cols), (self.n_g, self.layout.size))
        return casadi.MX(sp, casadi.mtimes(P, casadi.vertcat(*vals)))

    def _hessian(self):
        """(upper triangle of the Hessian of the Lagrangian as an MX, lam_f, lam_g)."""
        import casadi

        nS, i, w = self.n * self.S, np.arange(self.n * self.S), self.w
        L = self.layout
        (ia, ic), r_c = self.iN, self.rim[1]
        lam_f, lam_g = casadi.MX.sym("lam_f"), casadi.MX.sym("lam_g", self.n_g)
        MU = casadi.reshape(lam_g[self.R0 : self.M0], 3, nS)
        NU = casadi.reshape(lam_g[self.M0 : self.M0 + 2 * nS], 2, nS)
        od, tri = np.flatnonzero(self.diag), np.array(_TRIL)
        rows = [
            od,
            self.loc[:, tri[:, 0]].ravel(),
            np.column_stack([L.Z(i, 0), L.Z(i, 1), L.Z(i, 1)]).ravel(),
            [ia, ic],
        ]
        cols = [
            od,
            self.loc[:, tri[:, 1]].ravel(),
            np.column_stack([L.Z(i, 0), L.Z(i, 0), L.Z(i, 1)]).ravel(),
            [ia, ia],
        ]
        W, Q, pv, sl = self._stage_inputs()
        hspeed = lam_g[self.iS] * casadi.vertcat(
            -r_c * casadi.cos(w[ia]) * w[ic], -r_c * casadi.sin(w[ia])
        )
        vals = [
            lam_f * casadi.DM(2.0 * self.diag[od]),
            casadi.vec(self.fn.hess.map(nS)(W, MU, pv)),
            casadi.vec(self.fn.margin_hess.map(nS)(Q, NU, sl)),
            hspeed,
        ]
        if L.heading:  # the yaw residuals y - theta_dot(z): -mu d2 theta_dot / dz2
            tri5 = np.array(_TRIL_RIDE)
            rows.append(self.loc[:, tri5[:, 0]].ravel())
            cols.append(self.loc[:, tri5[:, 1]].ravel())
            MY = casadi.reshape(-lam_g[self.Y0 : self.G0], 1, nS)
            vals.append(casadi.vec(self.fn.yaw_hess.map(nS)(self._ride_inputs(), MY, pv)))
        if self.friction is not None:
            rows.append(self.loc[:, tri[:, 0]].ravel())
            cols.append(self.loc[:, tri[:, 1]].ravel())
            NG = casadi.reshape(lam_g[self.G0 : self.n_g], N_GRIP, nS)
            vals.append(self._grip_map("grip_hess", (W, NG), pv, self.grip_c))
        if self.push_steps:
            for part, x in zip((rows, cols, vals), self._push_hessian(Q, MU, pv), strict=True):
                part.append(x)
        sp, P = _assembly(np.concatenate(rows), np.concatenate(cols), (L.size, L.size), upper=True)
        return casadi.MX(sp, casadi.mtimes(P, casadi.vertcat(*vals))), lam_f, lam_g

    def variable_bounds(self, max_roll, steer_limit, max_torques, max_gap=None) -> tuple:
        """(lbx, ubx): |roll| <= ``max_roll`` and |steer| <= ``steer_limit`` at every node
        and stage state, |T_c| <= ``max_torques[c]``, with the lag |D_c| <= ``max_gap[c]``
        (R tau: a rate limit never acts; None: free); every other variable free."""
        L, nodes, stages = self.layout, np.arange(self.n + 1), np.arange(self.n * self.S)
        lbx, ubx = np.full(L.size, -np.inf), np.full(L.size, np.inf)
        for c, bound in ((0, max_roll), (1, steer_limit)):
            for idx in (L.X(nodes, c), L.Z(stages, c)):
                lbx[idx], ubx[idx] = -bound, bound
        for c in range(N_U):
            idx = L.U(np.arange(self.n), c)
            lbx[idx], ubx[idx] = -max_torques[c], max_torques[c]
            if max_gap is not None and L.lag:
                idx = L.D(np.arange(self.n), c)
                lbx[idx], ubx[idx] = -max_gap[c], max_gap[c]
        return lbx, ubx

    def constraint_bounds(self, min_margin, speed=(-np.inf, np.inf), min_normal=0.0) -> tuple:
        """(lbg, ubg): the equations hold, both margin terms >= ``min_margin`` at every
        stage, the terminal forward speed within ``speed`` (low, high); with a friction
        coefficient, both cones >= 0 and both normal forces >= ``min_normal`` (a fraction
        of the weight) at every stage."""
        nS, nY = self.n * self.S, self.layout.nY
        lo = [np.zeros(self.M0), np.full(2 * nS, min_margin), speed[0], np.zeros(nY)]
        hi = [np.zeros(self.M0), np.full(2 * nS, np.inf), speed[1], np.zeros(nY)]
        if self.friction is not None:
            lo.append(np.tile([0.0, 0.0, min_normal, min_normal], nS))
            hi.append(np.full(N_GRIP * nS, np.inf))
        return np.concatenate([np.atleast_1d(x) for x in lo]), np.concatenate(
            [np.atleast_1d(x) for x in hi]
        )

    def stage_values(self, X, U, push=0.0):
        """(Z (n S, 5), a (n S, 3)): the stages of one explicit step from each node X_k with
        U_k (and ``push`` N on the first ``push_steps`` steps); with X the explicit steps'
        own nodes every equation holds (``shooting_layout.explicit_stages``)."""
        return explicit_stages(self, X, U, push)

    def lag_values(self, U) -> tuple:
        """(T, V, D) of commands ``U`` (``shooting_layout.lag_values``); () without a lag."""
        return () if self.tau is None else lag_values(U, self.tau, self.A, self.h)

    def heading_values(self, Z, theta0=0.0):
        """(node headings (n + 1,), stage yaw rates (n S,)) of stage states ``Z`` (n S, 5)
        from heading ``theta0``: the explicit steps' heading."""
        Y = np.array([_yaw_rate(z, self.p, math) for z in np.asarray(Z, np.float64)])
        b = np.asarray(self.b, np.float64)
        steps = self.h * (Y.reshape(self.n, self.S) @ b)
        return np.r_[theta0, theta0 + np.cumsum(steps)], Y
