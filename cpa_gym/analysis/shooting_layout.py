"""The decision vector of the lifted shooting NLP (``cpa_gym.analysis.shooting``) and its
linear parts: ``Layout`` (where each node, torque, stage state, acceleration, heading and yaw
rate sits in w), the rows of the linear equations (initial state, stage definitions, step
updates) and the assembly of block contributions into CasADi's sparse (CCS) matrices.
"""

from __future__ import annotations

import numpy as np

from .shooting_stages import N_ACC, N_RIDE, N_U

__all__ = ["Layout"]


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
