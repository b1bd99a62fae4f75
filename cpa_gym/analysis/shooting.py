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
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..model import _kernel_casadi as _k
from ..model.bicycle import margin_terms_of_trig

__all__ = ["Layout", "StageFunctions", "stage_functions", "LiftedShooting"]

N_RIDE, N_U, N_ACC = 5, 2, 3
N_LOCAL = N_RIDE + N_U + N_ACC  # variables of one stage residual: Z, U, a
_TRIL = [(a, b) for a in range(N_LOCAL) for b in range(a + 1)]
_TRIL_RIDE = [(a, b) for a in range(N_RIDE) for b in range(a + 1)]


def _yaw_rate(z, p, m):
    """theta_dot of ride state z (5): the heading rate the no-slip constraints imply."""
    al, ps, ad, pd, cd = (z[i] for i in range(N_RIDE))
    return _k.dependent(m.sin(al), m.cos(al), m.sin(ps), m.cos(ps), ad, pd, cd, p, m)[0]


def _residual(w, p, m):
    """M(z) a - f(z, u) for w = (z (5 ride states), u (2 torques), a (3 accelerations))."""
    al, ps, ad, pd, cd = (w[i] for i in range(N_RIDE))
    Ts, Tr = w[5], w[6]
    a0, a1, a2 = w[7], w[8], w[9]
    M00, M01, M02, M11, M12, M22, f0, f1, f2 = _k.mass_forcing(
        m.sin(al), m.cos(al), m.sin(ps), m.cos(ps), ad, pd, cd, Ts, Tr, p, m
    )
    return (
        M00 * a0 + M01 * a1 + M02 * a2 - f0,
        M01 * a0 + M11 * a1 + M12 * a2 - f1,
        M02 * a0 + M12 * a1 + M22 * a2 - f2,
    )


class StageFunctions:
    """``res`` (w (10,), p) -> r (3,), ``jac`` -> dr/dw (3, 10) dense, ``hess`` (w, mu (3,),
    p) -> the 55 lower-triangle entries of d2(mu . r)/dw2 in ``_TRIL`` order; ``margin``
    (alpha, psi, sin lam) -> both margin terms, ``margin_jac`` (2, 2), ``margin_hess``
    (alpha, psi, mu (2,), sin lam) -> (aa, pa, pp); ``yaw`` (z (5,), p) -> theta_dot,
    ``yaw_jac`` (1, 5), ``yaw_hess`` (z, mu, p) -> the 15 lower-triangle entries of
    d2(mu theta_dot)/dz2. ``compiled`` says whether C code runs them."""

    def __init__(self, funcs: dict, compiled: bool):
        self.__dict__.update(funcs)
        self.compiled = compiled


def _symbolic_functions():
    import casadi

    w = casadi.SX.sym("w", N_LOCAL)
    p = casadi.SX.sym("p", len(_k.PARAMETERS))
    mu = casadi.SX.sym("mu", 3)
    r = casadi.vertcat(*_residual(w, p, casadi))
    J = casadi.densify(casadi.jacobian(r, w))
    H = casadi.hessian(casadi.dot(mu, r), w)[0]
    h = casadi.vertcat(*[H[a, b] for a, b in _TRIL])
    q = casadi.SX.sym("q", 2)  # alpha, psi
    sl = casadi.SX.sym("sl")
    nu = casadi.SX.sym("nu", 2)
    m = casadi.vertcat(
        *margin_terms_of_trig(
            casadi.sin(q[0]), casadi.cos(q[0]), casadi.sin(q[1]), casadi.cos(q[1]), sl
        )
    )
    Hm = casadi.hessian(casadi.dot(nu, m), q)[0]
    z, mu1 = casadi.SX.sym("z", N_RIDE), casadi.SX.sym("mu1")
    y = _yaw_rate(z, p, casadi)
    Hy = casadi.hessian(mu1 * y, z)[0]
    F = casadi.Function
    return {
        "res": F("cpa_stage_res", [w, p], [r]),
        "jac": F("cpa_stage_jac", [w, p], [J]),
        "hess": F("cpa_stage_hess", [w, mu, p], [h]),
        "margin": F("cpa_margin", [q, sl], [m]),
        "margin_jac": F("cpa_margin_jac", [q, sl], [casadi.densify(casadi.jacobian(m, q))]),
        "margin_hess": F(
            "cpa_margin_hess", [q, nu, sl], [casadi.vertcat(Hm[0, 0], Hm[1, 0], Hm[1, 1])]
        ),
        "yaw": F("cpa_yaw", [z, p], [y]),
        "yaw_jac": F("cpa_yaw_jac", [z, p], [casadi.densify(casadi.jacobian(y, z))]),
        "yaw_hess": F(
            "cpa_yaw_hess", [z, mu1, p], [casadi.vertcat(*[Hy[a, b] for a, b in _TRIL_RIDE])]
        ),
    }


def _cache_dir() -> Path:
    return Path(os.environ.get("CPA_GYM_CACHE") or Path.home() / ".cache" / "cpa_gym")


def _compile(funcs: dict):
    """The shared library of ``funcs`` (generated C), compiled once per distinct code;
    None when no C compiler works here."""
    import casadi

    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return None
    cg = casadi.CodeGenerator("cpa_stage.c", {"with_header": False})
    for f in funcs.values():
        cg.add(f)
    src = cg.dump()
    key = hashlib.sha256(src.encode()).hexdigest()[:16]
    so = _cache_dir() / f"cpa_stage_{key}.so"
    if not so.exists():
        so.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as d:
            c, tmp = Path(d) / "cpa_stage.c", Path(d) / "cpa_stage.so"
            c.write_text(src)
            done = subprocess.run(
                [cc, "-O2", "-fPIC", "-shared", str(c), "-o", str(tmp)],
                capture_output=True,
                text=True,
            )
            if done.returncode != 0:
                return None
            os.replace(tmp, so.with_suffix(f".{os.getpid()}.tmp"))
            os.replace(so.with_suffix(f".{os.getpid()}.tmp"), so)
    return {name: casadi.external(f.name(), str(so)) for name, f in funcs.items()}


_FUNCTIONS: dict = {}


def stage_functions(compile: bool = True) -> StageFunctions:
    """The stage functions, compiled C where ``compile`` and a compiler allow."""
    key = bool(compile)
    if key not in _FUNCTIONS:
        funcs = _symbolic_functions()
        ext = _compile(funcs) if compile else None
        _FUNCTIONS[key] = StageFunctions(ext or funcs, ext is not None)
    return _FUNCTIONS[key]


class Layout:
    """Indices of the decision vector of ``n`` steps of an ``S``-stage method (with the
    heading nodes and stage yaw rates at the end if ``heading``)."""

    def __init__(self, n: int, S: int, heading: bool = False):
        self.n, self.S, self.heading = n, S, bool(heading)
        self.nX, self.nU = N_RIDE * (n + 1), N_U * n
        self.nZ, self.nA = N_RIDE * n * S, N_ACC * n * S
        self.base = self.nX + self.nU + self.nZ + self.nA
        self.nTh, self.nY = ((n + 1), n * S) if self.heading else (0, 0)
        self.size = self.base + self.nTh + self.nY

    def X(self, k, c):
        """Index of entry c of node k."""
        return N_RIDE * np.asarray(k) + c

    def U(self, k, c):
        """Index of torque c of step k."""
        return self.nX + N_U * np.asarray(k) + c

    def Z(self, i, c):
        """Index of entry c of stage state i (= k S + s)."""
        return self.nX + self.nU + N_RIDE * np.asarray(i) + c

    def A(self, i, c):
        """Index of acceleration c of stage i."""
        return self.nX + self.nU + self.nZ + N_ACC * np.asarray(i) + c

    def Th(self, k):
        """Index of the heading of node k."""
        return self.base + np.asarray(k)

    def Y(self, i):
        """Index of the yaw rate of stage i."""
        return self.base + self.nTh + np.asarray(i)

    def K(self, i, c):
        """Index of the c-th entry of the stage derivative K_i: the stage's roll and steer
        rates, then its three accelerations."""
        return self.Z(i, 2 + c) if c < 2 else self.A(i, c - 2)

    def pack(self, X, U, Z, A, Th=(), Y=()) -> np.ndarray:
        """The decision vector of nodes, torques, stage states and accelerations (and, with
        the heading, the node headings ``Th`` and stage yaw rates ``Y``)."""
        w = np.concatenate(
            [np.ravel(X), np.ravel(U), np.ravel(Z), np.ravel(A), np.ravel(Th), np.ravel(Y)]
        )
        if w.size != self.size:
            raise ValueError(f"decision vector of {w.size} numbers, expected {self.size}")
        return w

    def unpack(self, w):
        """(X, U, Z, a) of a decision vector, as arrays of rows."""
        w = np.asarray(w, dtype=np.float64).ravel()
        o1, o2, o3 = self.nX, self.nX + self.nU, self.nX + self.nU + self.nZ
        return (
            w[:o1].reshape(-1, N_RIDE),
            w[o1:o2].reshape(-1, N_U),
            w[o2:o3].reshape(-1, N_RIDE),
            w[o3 : self.base].reshape(-1, N_ACC),
        )

    def unpack_heading(self, w):
        """(node headings (n + 1,), stage yaw rates (n S,)) of a decision vector."""
        w = np.asarray(w, dtype=np.float64).ravel()
        return w[self.base : self.base + self.nTh], w[self.base + self.nTh :]


def _linear_rows(L: Layout, A, b, h):
    """(rows, cols, values, n_rows) of the linear equations: X_0 (= x0), the stage
    definitions and the step updates (value -1 on the defined entry's right-hand side)."""
    rows, cols, vals = [], [], []
    r = 0

    def eq(target, terms):
        nonlocal r
        rows.append(r), cols.append(target), vals.append(1.0)
        for col, v in terms:
            rows.append(r), cols.append(col), vals.append(-v)
        r += 1

    n, S = L.n, L.S
    for c in range(N_RIDE):
        eq(int(L.X(0, c)), [])
    for k in range(n):
        for s in range(S):
            i = k * S + s
            for c in range(N_RIDE):
                eq(
                    int(L.Z(i, c)),
                    [(int(L.X(k, c)), 1.0)]
                    + [
                        (int(L.K(k * S + j, c)), h * float(A[s][j]))
                        for j in range(s)
                        if A[s][j] != 0.0
                    ],
                )
        for c in range(N_RIDE):
            eq(
                int(L.X(k + 1, c)),
                [(int(L.X(k, c)), 1.0)]
                + [(int(L.K(k * S + s, c)), h * float(b[s])) for s in range(S) if b[s] != 0.0],
            )
    if L.heading:  # theta_0 (= theta0), then the heading steps
        eq(int(L.Th(0)), [])
        for k in range(n):
            eq(
                int(L.Th(k + 1)),
                [(int(L.Th(k)), 1.0)]
                + [(int(L.Y(k * S + s)), h * float(b[s])) for s in range(S) if b[s] != 0.0],
            )
    return np.array(rows), np.array(cols), np.array(vals), r


def _assembly(rows, cols, shape, upper=False):
    """(casadi Sparsity, DM P): P @ (contribution values) = the CCS nonzeros of the
    matrix whose contribution j sits at (rows[j], cols[j]); duplicates add up."""
    import casadi
    import scipy.sparse as sps

    rows, cols = np.asarray(rows), np.asarray(cols)
    if upper:  # the upper triangle of a symmetric matrix
        rows, cols = np.minimum(rows, cols), np.maximum(rows, cols)
    m = sps.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=shape).tocsc()
    m.sum_duplicates()
    m.sort_indices()
    sp = casadi.Sparsity(shape[0], shape[1], m.indptr.tolist(), m.indices.tolist())
    # position of each contribution among the CCS nonzeros
    lin = cols.astype(np.int64) * shape[0] + rows
    nz_lin = np.repeat(np.arange(shape[1]), np.diff(m.indptr)) * shape[0] + m.indices
    pos = np.searchsorted(nz_lin, lin)
    P = sps.csc_matrix((np.ones(len(rows)), (pos, np.arange(len(rows)))), shape=(m.nnz, len(rows)))
    return sp, casadi.DM(
        casadi.Sparsity(P.shape[0], P.shape[1], P.indptr.tolist(), P.indices.tolist()), P.data
    )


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
    of nodes 1..n in f."""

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
    ):
        import casadi

        self.p, self.h, self.n, self.S = np.asarray(p, np.float64), float(h), int(n), len(b)
        self.A, self.b, self.rim = A, b, (float(rim[0]), float(rim[1]))
        L = self.layout = Layout(self.n, self.S, heading)
        self.fn = stage_functions(compile)
        nS = self.n * self.S
        self.lin = _linear_rows(L, A, b, self.h)
        self.n_lin = n_lin = self.lin[3]
        i = np.arange(nS)
        # the local variables of every stage residual (nS, 10) and its roll and steer (nS, 2)
        self.loc = np.column_stack(
            [L.Z(i, c) for c in range(N_RIDE)]
            + [L.U(i // self.S, c) for c in range(N_U)]
            + [L.A(i, c) for c in range(N_ACC)]
        )
        self.qloc = np.column_stack([L.Z(i, 0), L.Z(i, 1)])
        self.R0, self.M0 = n_lin, n_lin + 3 * nS
        self.iS = self.M0 + 2 * nS  # the terminal speed's row
        self.Y0 = self.iS + 1  # the first yaw residual's row
        self.n_g = self.Y0 + L.nY
        self.iN = (int(L.X(self.n, 0)), int(L.X(self.n, 4)))
        self.w = casadi.MX.sym("w", L.size)
        # the NLP's parameter: the initial ride state, then the reference of the nodes (then
        # the initial heading and its reference)
        self.P = casadi.MX.sym("p", 2 * N_RIDE + (2 if L.heading else 0))
        self.x0, self.xr = self.P[:N_RIDE], self.P[N_RIDE : 2 * N_RIDE]
        self.g = self._constraints()
        self.f = self._objective(u_weight, x_weight, heading_weight)
        jac, hess, lam_f, lam_g = self._jacobian(), *self._hessian()
        F = casadi.Function
        self.jac_g = F("nlp_jac_g", [self.w, self.P], [self.g, jac], ["x", "p"], ["g", "jac_g_x"])
        self.hess_lag = F(
            "nlp_hess_l",
            [self.w, self.P, lam_f, lam_g],
            [hess],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )
        opts = {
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
        self.solver = casadi.nlpsol(
            "lifted", "ipopt", {"x": self.w, "p": self.P, "f": self.f, "g": self.g}, opts
        )

    def _stage_inputs(self):
        import casadi

        nS, w = self.n * self.S, self.w
        W = casadi.reshape(w[self.loc.ravel().tolist()], N_LOCAL, nS)
        Q = casadi.reshape(w[self.qloc.ravel().tolist()], 2, nS)
        sl = math.sin(float(self.p[_k.PARAMETERS.index("lam")]))
        return W, Q, casadi.DM(self.p), sl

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
        g = [
            casadi.mtimes(Lmat, w) - rhs,
            casadi.vec(self.fn.res.map(nS)(W, pv)),
            casadi.vec(self.fn.margin.map(nS)(Q, sl)),
            (R_t + r_c * casadi.cos(w[ia])) * w[ic],
        ]
        if L.heading:
            g.append(
                w[L.Y(np.arange(nS)).tolist()]
                - casadi.vec(self.fn.yaw.map(nS)(self._ride_inputs(), pv))
            )
        return casadi.vertcat(*g)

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
            MY = casadi.reshape(-lam_g[self.Y0 : self.n_g], 1, nS)
            vals.append(casadi.vec(self.fn.yaw_hess.map(nS)(self._ride_inputs(), MY, pv)))
        sp, P = _assembly(np.concatenate(rows), np.concatenate(cols), (L.size, L.size), upper=True)
        return casadi.MX(sp, casadi.mtimes(P, casadi.vertcat(*vals))), lam_f, lam_g

    def variable_bounds(self, max_roll, steer_limit, max_torques) -> tuple:
        """(lbx, ubx): |roll| <= ``max_roll`` and |steer| <= ``steer_limit`` at every node
        and stage state, |T_c| <= ``max_torques[c]``; every other variable free."""
        L, nodes, stages = self.layout, np.arange(self.n + 1), np.arange(self.n * self.S)
        lbx, ubx = np.full(L.size, -np.inf), np.full(L.size, np.inf)
        for c, bound in ((0, max_roll), (1, steer_limit)):
            for idx in (L.X(nodes, c), L.Z(stages, c)):
                lbx[idx], ubx[idx] = -bound, bound
        for c in range(N_U):
            idx = L.U(np.arange(self.n), c)
            lbx[idx], ubx[idx] = -max_torques[c], max_torques[c]
        return lbx, ubx

    def constraint_bounds(self, min_margin, speed=(-np.inf, np.inf)) -> tuple:
        """(lbg, ubg): the equations hold, both margin terms >= ``min_margin`` at every
        stage, the terminal forward speed within ``speed`` (low, high)."""
        nS, nY = self.n * self.S, self.layout.nY
        return (
            np.r_[np.zeros(self.M0), np.full(2 * nS, min_margin), speed[0], np.zeros(nY)],
            np.r_[np.zeros(self.M0), np.full(2 * nS, np.inf), speed[1], np.zeros(nY)],
        )

    def stage_values(self, X, U):
        """(Z (n S, 5), a (n S, 3)): the stages of one explicit step from each node X_k with
        U_k; with X the explicit steps' own nodes every equation holds."""
        from ..model.casadi_model import accelerations

        n, S, h = self.n, self.S, self.h
        X, U = np.asarray(X, np.float64), np.asarray(U, np.float64)
        Z, Acc = np.zeros((n * S, N_RIDE)), np.zeros((n * S, N_ACC))
        for k in range(n):
            Ks = []
            for s in range(S):
                z = X[k].copy()
                for j in range(s):
                    if self.A[s][j] != 0.0:
                        z = z + h * float(self.A[s][j]) * Ks[j]
                a = np.array(
                    accelerations(
                        math.sin(z[0]),
                        math.cos(z[0]),
                        math.sin(z[1]),
                        math.cos(z[1]),
                        z[2],
                        z[3],
                        z[4],
                        U[k, 0],
                        U[k, 1],
                        self.p,
                    )
                )
                Z[k * S + s], Acc[k * S + s] = z, a
                Ks.append(np.concatenate([z[2:4], a]))
        return Z, Acc

    def heading_values(self, Z, theta0=0.0):
        """(node headings (n + 1,), stage yaw rates (n S,)) of stage states ``Z`` (n S, 5)
        from heading ``theta0``: the explicit steps' heading."""
        Y = np.array([_yaw_rate(z, self.p, math) for z in np.asarray(Z, np.float64)])
        b = np.asarray(self.b, np.float64)
        steps = self.h * (Y.reshape(self.n, self.S) @ b)
        return np.r_[theta0, theta0 + np.cumsum(steps)], Y
