"""The decision vector of the lifted shooting NLP (``cpa_gym.analysis.shooting``) and its
linear parts: ``Layout`` (where each node, torque, stage state, acceleration, heading and yaw
rate sits in w), the rows of the linear equations (initial state, stage definitions, step
updates) and the assembly of block contributions into CasADi's sparse (CCS) matrices.

With an actuator lag (time constants tau, ``cpa_gym.actuation``) the torques U are the
commands and the torque that acts is a state: w gains the applied torques T_k at the nodes,
V_ks at the stages and the gaps D_k = U_k - T_k, with the lag's exact solution as linear rows

    T_0 = 0,   T_k+1 = e T_k + (1 - e) U_k,   V_ks = d_s T_k + (1 - d_s) U_k,

e = exp(-h / tau) and d_s = exp(-c_s h / tau) at the stage times c_s h (``lag_factors``). The
lag's rate is largest at a step's start, |U_k - T_k| / tau, so bounds |D_k| <= R tau keep a
rate limit R from ever acting: those torque histories are the actuator's exactly.
"""

from __future__ import annotations

import math

import numpy as np

from ..integrate import _stage_times
from .shooting_stages import N_ACC, N_RIDE, N_U

__all__ = ["Layout", "lag_factors", "lag_values", "explicit_stages"]


class Layout:
    """Indices of the decision vector of ``n`` steps of an ``S``-stage method (with the
    heading nodes and stage yaw rates at the end if ``heading``)."""

    def __init__(self, n: int, S: int, heading: bool = False, lag: bool = False):
        self.n, self.S, self.heading, self.lag = n, S, bool(heading), bool(lag)
        self.nX, self.nU = N_RIDE * (n + 1), N_U * n
        self.nZ, self.nA = N_RIDE * n * S, N_ACC * n * S
        self.base = self.nX + self.nU + self.nZ + self.nA
        self.nTh, self.nY = ((n + 1), n * S) if self.heading else (0, 0)
        self.lag0 = self.base + self.nTh + self.nY  # T (n+1, 2), V (n S, 2), D (n, 2)
        self.nLag = N_U * ((n + 1) + n * S + n) if self.lag else 0
        self.size = self.lag0 + self.nLag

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

    def T(self, k, c):
        """Index of applied torque c at node k (with the lag)."""
        return self.lag0 + N_U * np.asarray(k) + c

    def V(self, i, c):
        """Index of applied torque c at stage i (with the lag)."""
        return self.lag0 + N_U * (self.n + 1) + N_U * np.asarray(i) + c

    def D(self, k, c):
        """Index of the gap command - applied torque c at the start of step k (with the lag)."""
        return self.lag0 + N_U * (self.n + 1 + self.n * self.S) + N_U * np.asarray(k) + c

    def stage_torque(self, i, c):
        """Index of the torque that acts at stage i: V with the lag, else the step's U."""
        return self.V(i, c) if self.lag else self.U(np.asarray(i) // self.S, c)

    def K(self, i, c):
        """Index of the c-th entry of the stage derivative K_i: the stage's roll and steer
        rates, then its three accelerations."""
        return self.Z(i, 2 + c) if c < 2 else self.A(i, c - 2)

    def pack(self, X, U, Z, A, Th=(), Y=(), lag=()) -> np.ndarray:
        """The decision vector of nodes, torques, stage states and accelerations (and, with
        the heading, the node headings ``Th`` and stage yaw rates ``Y``; with the lag,
        ``lag`` = (T, V, D))."""
        w = np.concatenate(
            [np.ravel(X), np.ravel(U), np.ravel(Z), np.ravel(A), np.ravel(Th), np.ravel(Y)]
            + [np.ravel(x) for x in lag]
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


def lag_factors(tau, A, h) -> tuple:
    """(e (2,), d (S, 2)): the lag's decay over a step and to each stage time c_s h
    (c_s = sum_j A[s][j]) for time constants ``tau`` (2,) s; 0 where tau is 0."""
    c = _stage_times(np.asarray(A, np.float64))  # the integrator's own stage times
    e, d = np.zeros(N_U), np.zeros((len(c), N_U))
    for j, t in enumerate(np.asarray(tau, np.float64)):
        if t > 0.0:
            e[j], d[:, j] = math.exp(-h / t), np.exp(-c * h / t)
    return e, d


def lag_values(U, tau, A, h) -> tuple:
    """(T (n+1, 2), V (n S, 2), D (n, 2)) of commands ``U`` (n, 2) from zero torque: the
    module docstring's rows solved forward."""
    U = np.asarray(U, np.float64)
    e, d = lag_factors(tau, A, h)
    T = np.zeros((len(U) + 1, 2))
    for k, u in enumerate(U):
        T[k + 1] = e * T[k] + (1.0 - e) * u
    V = (d[None, :, :] * T[:-1, None, :] + (1.0 - d[None, :, :]) * U[:, None, :]).reshape(-1, 2)
    return T, V, U - T[:-1]


def _lag_rows(L: Layout, e, d, eq):
    """The lag's rows (module docstring), through ``eq``."""
    for c in range(N_U):
        eq(int(L.T(0, c)), [])
    for k in range(L.n):
        for c in range(N_U):
            u, t = int(L.U(k, c)), int(L.T(k, c))
            eq(int(L.T(k + 1, c)), [(t, float(e[c])), (u, 1.0 - float(e[c]))])
            for s in range(L.S):
                eq(int(L.V(k * L.S + s, c)), [(t, float(d[s, c])), (u, 1.0 - float(d[s, c]))])
            eq(int(L.D(k, c)), [(u, 1.0), (t, -1.0)])


def _linear_rows(L: Layout, A, b, h, tau=None):
    """(rows, cols, values, n_rows) of the linear equations: X_0 (= x0), the stage
    definitions and the step updates (value -1 on the defined entry's right-hand side);
    with the lag (time constants ``tau``), its rows before the heading's."""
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
    if L.lag:
        _lag_rows(L, *lag_factors(tau, A, h), eq)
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


def explicit_stages(sh, X, U, push=0.0) -> tuple:
    """(Z (n S, 5), a (n S, 3)) of ``LiftedShooting`` ``sh``: the stages of one explicit
    step from each node X_k with U_k (through the lag, if ``sh`` has one; with ``push`` N on
    the first ``sh.push_steps`` steps): the values of an initial guess."""
    from ..model.casadi_model import accelerations

    n, S, h = sh.n, sh.S, sh.h
    X, U = np.asarray(X, np.float64), np.asarray(U, np.float64)
    Z, Acc = np.zeros((n * S, N_RIDE)), np.zeros((n * S, N_ACC))
    Ts = sh.lag_values(U)[1] if sh.tau is not None else np.repeat(U, S, axis=0)
    for k in range(n):
        Ks = []
        for s in range(S):
            z = X[k].copy()
            for j in range(s):
                if sh.A[s][j] != 0.0:
                    z = z + h * float(sh.A[s][j]) * Ks[j]
            sc = (math.sin(z[0]), math.cos(z[0]), math.sin(z[1]), math.cos(z[1]))
            f = float(push) if k < sh.push_steps else 0.0
            a = np.array(accelerations(*sc, *z[2:5], *Ts[k * S + s], sh.p, push=f))
            Z[k * S + s], Acc[k * S + s] = z, a
            Ks.append(np.concatenate([z[2:4], a]))
    return Z, Acc
