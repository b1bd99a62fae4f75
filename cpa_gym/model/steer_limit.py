"""The steer-only balancing limit of one bicycle, compiled (``steer_limit``, called by
``cpa_gym.model.speeds.speeds_of``): the peak steer torque of the minimum-energy stabilising
controller (each unstable pole mirrored; single input, so the gain follows from Ackermann's
formula instead of a Riccati solve) recovering a ``roll0`` lean, on the same time grid as
``linear.min_balancing_torque``, and the speed below which it exceeds the bound, scanned
downwards from the weave speed and refined by Brent's method.

It works on the canonical form (K0, K2, C0, C1, b) of the upright linearisation that
``cpa_gym.model.speeds.canonical`` reads off the generated kernel (``speeds`` explains the
form and why the scan can start at the weave speed).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["peak_balancing_torque", "steer_limit", "CHI_MAX", "LIMIT_GRID", "STEER_LIMIT_ROLL0"]

#: Upper end of the speed searches (rad/s), here and in ``cpa_gym.model.speeds``, as in
#: ``cpa_gym.model.linear``; ``LIMIT_GRID`` intervals of the steer-limit scan.
CHI_MAX = 300.0
LIMIT_GRID = 100
_T_SAMPLES = 2000  # time grid of the peak-torque search (linear._peak_response)
_STRIDE = 4  # grid points per stride of the steer-limit scan


@njit(cache=True, error_model="numpy")
def _coefficients(K0, K2, C0, C1, chi):
    """(a3, a2, a1, a0) of det(s^2 I + s C + K) = s^4 + a3 s^3 + a2 s^2 + a1 s + a0 at
    ``chi``, and the entries of K and C."""
    c2 = chi * chi
    k00, k01 = K0[0, 0] + c2 * K2[0, 0], K0[0, 1] + c2 * K2[0, 1]
    k10, k11 = K0[1, 0] + c2 * K2[1, 0], K0[1, 1] + c2 * K2[1, 1]
    c00, c01 = C0[0, 0] + chi * C1[0, 0], C0[0, 1] + chi * C1[0, 1]
    c10, c11 = C0[1, 0] + chi * C1[1, 0], C0[1, 1] + chi * C1[1, 1]
    a3 = c00 + c11
    a2 = k00 + k11 + c00 * c11 - c01 * c10
    a1 = c00 * k11 + c11 * k00 - c01 * k10 - c10 * k01
    a0 = k00 * k11 - k01 * k10
    return a3, a2, a1, a0, k00, k01, k10, k11, c00, c01, c10, c11


@njit(cache=True, error_model="numpy")
def _expm(A):
    """exp(A) of a small matrix: scaling and squaring of a degree-20 Taylor polynomial."""
    n = A.shape[0]
    norm = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += abs(A[i, j])
        norm = max(norm, s)
    if not math.isfinite(norm):
        return np.full((n, n), math.nan)
    k = 0
    while norm > 0.5:
        norm *= 0.5
        k += 1
    B = A / 2.0**k
    E = np.eye(n)
    T = np.eye(n)
    for m in range(1, 21):
        T = T @ B / m
        E = E + T
    for _ in range(k):
        E = E @ E
    return E


@njit(cache=True, error_model="numpy")
def _solve4(M, y):
    """X with M x = y (4 x 4, Gaussian elimination with partial pivoting; M and y are
    overwritten); None-free: a singular M gives inf/nan, which the callers test."""
    n = 4
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[piv, k]):
                piv = i
        if piv != k:
            for j in range(n):
                M[k, j], M[piv, j] = M[piv, j], M[k, j]
            y[k], y[piv] = y[piv], y[k]
        if M[k, k] == 0:  # singular (numba raises on a complex 0 division)
            for i in range(n):
                y[i] = math.nan
            return y
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            y[i] -= f * y[k]
    for k in range(n - 1, -1, -1):
        s = y[k]
        for j in range(k + 1, n):
            s -= M[k, j] * y[j]
        y[k] = s / M[k, k]
    return y


@njit(cache=True, error_model="numpy")
def _norm1(M):
    m = 0.0
    for j in range(M.shape[1]):
        s = 0.0
        for i in range(M.shape[0]):
            s += abs(M[i, j])
        m = max(m, s)
    return m


@njit(cache=True, error_model="numpy")
def _mirrored_poles(a3, a2, a1, a0):
    """(mu, ok): the roots of s^4 + a3 s^3 + a2 s^2 + a1 s + a0 with their real parts made
    negative; ok is False if a root lies on the imaginary axis."""
    comp = np.zeros((4, 4), dtype=np.complex128)  # companion matrix of the quartic
    comp[0, 0], comp[0, 1], comp[0, 2], comp[0, 3] = -a3, -a2, -a1, -a0
    comp[1, 0] = comp[2, 1] = comp[3, 2] = 1.0
    lam = np.linalg.eigvals(comp)
    mu = np.empty(4, dtype=np.complex128)
    for i in range(4):
        if lam[i].real == 0.0:
            return mu, False
        mu[i] = complex(-abs(lam[i].real), lam[i].imag)
    return mu, True


@njit(cache=True, error_model="numpy")
def _placing_gain(mu, a3, a2, a1, a0, k00, k01, k10, k11, c00, c01, c10, c11, b):
    """(g, ok): the gain (g_q, g_qdot) that places the closed-loop poles at ``mu``; ok is
    False if an unstable mode is uncontrollable."""
    d = np.zeros(5, dtype=np.complex128)  # prod (s - mu_i), highest power first
    d[0] = 1.0
    for i in range(4):
        for j in range(4, 0, -1):
            d[j] = d[j] - mu[i] * d[j - 1]
    # w(s) = adj(Q(s)) b, coefficients of s^0, s^1, s^2 per component.
    b0, b1 = b[0], b[1]
    w = np.empty((2, 3))
    w[0, 0], w[0, 1], w[0, 2] = k11 * b0 - k01 * b1, c11 * b0 - c01 * b1, b0
    w[1, 0], w[1, 1], w[1, 2] = -k10 * b0 + k00 * b1, -c10 * b0 + c00 * b1, b1
    M = np.zeros((4, 4))  # rows s^0..s^3; unknowns gq0 gq1 gd0 gd1
    for i in range(2):
        for r in range(3):
            M[r, i] += w[i, r]  # g_q w(s)
            M[r + 1, 2 + i] += w[i, r]  # s g_qdot w(s)
    rhs = np.empty(4)
    rhs[0], rhs[1], rhs[2], rhs[3] = (
        d[4].real - a0,
        d[3].real - a1,
        d[2].real - a2,
        d[1].real - a3,
    )
    scale = _norm1(M)
    g = _solve4(M, rhs)
    for i in range(4):
        if not math.isfinite(g[i]) or abs(M[i, i]) <= 1e-14 * scale:
            return g, False
    return g, True


@njit(cache=True, error_model="numpy")
def _mode_shapes(mu, q00, q01, q10, q11, e00, e01, e10, e11):
    """The closed-loop modes (q, mu q) as columns, q spanning the null space of Q(mu)."""
    V = np.empty((4, 4), dtype=np.complex128)
    for i in range(4):
        m = mu[i]
        Q00, Q01 = m * m + m * e00 + q00, m * e01 + q01
        Q10, Q11 = m * e10 + q10, m * m + m * e11 + q11
        if abs(Q00) + abs(Q01) >= abs(Q10) + abs(Q11):
            x, y = -Q01, Q00
        else:
            x, y = Q11, -Q10
        nrm = math.sqrt(abs(x) ** 2 + abs(y) ** 2)
        if nrm == 0.0:
            nrm = math.nan  # no mode shape: treated as defective below
        V[0, i], V[1, i], V[2, i], V[3, i] = x / nrm, y / nrm, m * x / nrm, m * y / nrm
    return V


@njit(cache=True, error_model="numpy")
def _modal_peak(mu, V, Vinv, g, roll0, dt):
    """Peak |g . x(t)| on the time grid, summing the closed loop's modes."""
    peak = 0.0
    z = np.empty(4, dtype=np.complex128)
    step = np.empty(4, dtype=np.complex128)
    for i in range(4):
        ci = Vinv[i, 0] * roll0  # x0 = (roll0, 0, 0, 0)
        kv = g[0] * V[0, i] + g[1] * V[1, i] + g[2] * V[2, i] + g[3] * V[3, i]
        z[i] = kv * ci
        step[i] = np.exp(mu[i] * dt)
    for _k in range(_T_SAMPLES + 1):
        u = 0.0
        for i in range(4):
            u += z[i].real
            z[i] = z[i] * step[i]
        peak = max(peak, abs(u))
    return peak


@njit(cache=True, error_model="numpy")
def _stepped_peak(q00, q01, q10, q11, e00, e01, e10, e11, g, roll0, dt):
    """Peak |g . x(t)| on the time grid, stepping the exact transition matrix."""
    Acl = np.zeros((4, 4))
    Acl[0, 2] = Acl[1, 3] = 1.0
    Acl[2, 0], Acl[2, 1], Acl[3, 0], Acl[3, 1] = -q00, -q01, -q10, -q11
    Acl[2, 2], Acl[2, 3], Acl[3, 2], Acl[3, 3] = -e00, -e01, -e10, -e11
    E = _expm(Acl * dt)
    x = np.zeros(4)
    x[0] = roll0
    peak = 0.0
    for _k in range(_T_SAMPLES + 1):
        peak = max(peak, abs(g[0] * x[0] + g[1] * x[1] + g[2] * x[2] + g[3] * x[3]))
        x = E @ x
    return peak


@njit(cache=True, error_model="numpy")
def peak_balancing_torque(K0, K2, C0, C1, b, chi, roll0):
    """``linear.min_balancing_torque``: the peak |T_s| (N m) with which the minimum-energy
    stabilising controller recovers a ``roll0`` lean at ``chi`` rad/s in the linear model
    (0 if self-stable, inf if an unstable mode is uncontrollable or on the axis).

    No Riccati solve and no eigenvector routine: the closed-loop poles are the open-loop
    ones with unstable real parts mirrored; the gain g = (g_q, g_qdot) that places them
    solves a 4 x 4 linear system, because det(Q(s) + b (g_q + s g_qdot)^T) = det Q(s) +
    (g_q + s g_qdot)^T adj(Q(s)) b is affine in g (Q(s) = s^2 I + s C + K); and each
    closed-loop mode's shape is (q, mu q) with q spanning the null space of the 2 x 2
    closed-loop Q(mu)."""
    a3, a2, a1, a0, k00, k01, k10, k11, c00, c01, c10, c11 = _coefficients(K0, K2, C0, C1, chi)
    d2 = a3 * a2 - a1
    if min(min(a3, d2), min(d2 * a1 - a3 * a3 * a0, a0)) > 0:
        return 0.0  # self-stable: K = 0
    mu, ok = _mirrored_poles(a3, a2, a1, a0)
    if not ok:
        return math.inf
    g, ok = _placing_gain(mu, a3, a2, a1, a0, k00, k01, k10, k11, c00, c01, c10, c11, b)
    if not ok:
        return math.inf  # an unstable mode is uncontrollable
    # Closed loop: K' = K + b g_q^T, C' = C + b g_qdot^T.
    b0, b1 = b[0], b[1]
    q00, q01, q10, q11 = k00 + b0 * g[0], k01 + b0 * g[1], k10 + b1 * g[0], k11 + b1 * g[1]
    e00, e01, e10, e11 = c00 + b0 * g[2], c01 + b0 * g[3], c10 + b1 * g[2], c11 + b1 * g[3]
    V = _mode_shapes(mu, q00, q01, q10, q11, e00, e01, e10, e11)
    Vinv = np.empty((4, 4), dtype=np.complex128)
    for j in range(4):
        e = np.zeros(4, dtype=np.complex128)
        e[j] = 1.0
        Vinv[:, j] = _solve4(V.copy(), e)
    slow = -math.inf
    for i in range(4):
        slow = max(slow, mu[i].real)
    t_end = min(60.0, max(5.0, 8.0 / max(-slow, 1e-3)))
    dt = t_end / _T_SAMPLES
    cond = _norm1(V) * _norm1(Vinv)
    if cond < 1e6:  # False for nan
        return _modal_peak(mu, V, Vinv, g, roll0, dt)
    # (nearly) defective closed loop: the exact transition matrix, stepped
    return _stepped_peak(q00, q01, q10, q11, e00, e01, e10, e11, g, roll0, dt)


@njit(cache=True, error_model="numpy")
def _excess(K0, K2, C0, C1, b, chi, roll0, bound):
    v = peak_balancing_torque(K0, K2, C0, C1, b, chi, roll0) - bound
    return v if math.isfinite(v) else 1e300


@njit(cache=True, error_model="numpy")
def _brentq(K0, K2, C0, C1, b, roll0, bound, xa, xb, xtol, rtol=8.881784197001252e-16, maxiter=100):
    """scipy.optimize.brentq (scipy's C brentq, transcribed) on ``_excess``."""
    xpre, xcur = xa, xb
    xblk = 0.0
    fpre = _excess(K0, K2, C0, C1, b, xpre, roll0, bound)
    fcur = _excess(K0, K2, C0, C1, b, xcur, roll0, bound)
    fblk = 0.0
    spre = scur = 0.0
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and (fpre < 0) != (fcur < 0):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry
            else:
                spre, scur = sbis, sbis
        else:
            spre, scur = sbis, sbis
        xpre, fpre = xcur, fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = _excess(K0, K2, C0, C1, b, xcur, roll0, bound)
    return xcur


#: The initial roll (rad) of the fall ``steer_limit`` asks the steer torque to catch.
STEER_LIMIT_ROLL0 = math.radians(5.0)


@njit(cache=True, error_model="numpy")
def steer_limit(K0, K2, C0, C1, b, weave, torque_bound=1.0, roll0=STEER_LIMIT_ROLL0, xtol=1e-6):
    """``linear.steer_controllability_limit`` (rad/s) for a bicycle whose weave speed is
    ``weave`` rad/s (finite): the lowest chi_c from which on the minimum-energy torque stays
    within ``torque_bound``; 0 if it holds down to standstill."""
    # The last bad grid point below the weave speed, in strides of _STRIDE points and then
    # point by point inside the stride where the first bad one was found (so a bad island
    # narrower than a stride above the first bad stride point would be missed: the tests
    # compare with linear.steer_controllability_limit, which scans every point).
    top = -1
    for i in range(LIMIT_GRID, -1, -1):
        if CHI_MAX * i / LIMIT_GRID < weave:
            top = i
            break
    j = -1
    i = top
    while i >= 0:
        if not _excess(K0, K2, C0, C1, b, CHI_MAX * i / LIMIT_GRID, roll0, torque_bound) <= 0:
            j = i
            for k in range(min(i + _STRIDE - 1, top), i, -1):
                if (
                    not _excess(K0, K2, C0, C1, b, CHI_MAX * k / LIMIT_GRID, roll0, torque_bound)
                    <= 0
                ):
                    j = k
                    break
            break
        i -= _STRIDE
    if j < 0:
        for k in range(min(i + _STRIDE - 1, top), -1, -1):  # the points below the last stride
            if not _excess(K0, K2, C0, C1, b, CHI_MAX * k / LIMIT_GRID, roll0, torque_bound) <= 0:
                j = k
                break
    if j < 0:
        return 0.0
    return _brentq(
        K0,
        K2,
        C0,
        C1,
        b,
        roll0,
        torque_bound,
        CHI_MAX * j / LIMIT_GRID,
        CHI_MAX * (j + 1) / LIMIT_GRID,
        xtol,
    )
