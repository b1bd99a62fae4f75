"""The characteristic speeds of one bicycle, compiled: what an environment that draws a new
bicycle at every reset needs, in ~0.05 ms (never self-stable) to ~0.4 ms (all three speeds;
``cpa_gym.model.linear`` takes ~0.5 s per bicycle, fine for analysis, not for a reset).

Same definitions as ``cpa_gym.model.linear`` (tests compare the two over a population of
drawn bicycles), computed from the canonical form of the upright linearisation. About
upright straight running at rear-wheel rate chi_dot, the roll/steer equations, multiplied
through by the inverse mass matrix, are

    q'' + (C0 + chi_dot C1) q' + (K0 + chi_dot^2 K2) q = b T_s,      q = (alpha, psi),

the form of the Whipple-bicycle benchmark (M q'' + v C1 q' + (g K0 + v^2 K2) q = f): the
damping is affine in the speed (C0 is the optional steer damping), the stiffness affine in
its square and the input does not depend on it. ``canonical`` reads the four matrices and b
off two linearisations (``upright_columns`` at chi_dot = 0 and 100 rad/s; a test checks the
form at other speeds to rounding). Then

* **weave and capsize speeds** (``self_stable_range``): upright running is stable exactly
  when the characteristic polynomial s^4 + a3 s^3 + a2 s^2 + a1 s + a0 = det(s^2 I + s C +
  K) is Hurwitz, i.e. when a3, a3 a2 - a1, (a3 a2 - a1) a1 - a3^2 a0 and a0 are all
  positive (Routh-Hurwitz). The smallest of the four is continuous in chi_dot and has the
  sign of stability, so its roots are the boundaries: the same 600-point grid on
  (0, 300] rad/s as ``linear.self_stable_range``, then bisection (the minimum is only
  piecewise smooth) to its Brent tolerance, on polynomial arithmetic instead of
  eigenvalues.
* **steer-only limit** (``steer_controllability_limit``): the peak steer torque of the
  minimum-energy stabilising controller (each unstable pole mirrored; single input, so
  the gain follows from Ackermann's formula instead of a Riccati solve) recovering a
  ``roll0`` lean, on the same time grid as ``linear.min_balancing_torque``. Scanned on the
  same 101-point grid downwards **from the weave speed** (``linear`` scans the whole grid
  from 300 rad/s): between the weave and capsize speeds no torque is needed, and above the
  capsize speed the slowly diverging capsize mode needs far less than the bound; tests check
  on drawn bicycles that both scans give the same limit.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from . import _kernel

__all__ = [
    "upright_columns",
    "upright_columns_python",
    "columns",
    "canonical",
    "stable_range",
    "peak_balancing_torque",
    "steer_limit",
    "speeds_of",
    "CHI_MAX",
    "STABLE_GRID",
    "LIMIT_GRID",
]

#: Upper end of the speed searches (rad/s) and the grids, as in ``cpa_gym.model.linear``.
CHI_MAX = 300.0
STABLE_GRID = 600
LIMIT_GRID = 100
_H = 1e-30  # complex step
_CHI_REF = 100.0  # second linearisation speed: K2 ~ K0 / chi^2 there, no cancellation
_T_SAMPLES = 2000  # time grid of the peak-torque search (linear._peak_response)
_STRIDE = 4  # grid points per stride of the steer-limit scan


@njit(cache=True, error_model="numpy")
def _mass_matrix(o):
    """The symmetric 3 x 3 mass matrix from the kernel's outputs (M00, M01, M02, M11, M12,
    M22, ...)."""
    M = np.empty((3, 3))
    M[0, 0], M[0, 1], M[0, 2] = o[0], o[1], o[2]
    M[1, 0], M[1, 1], M[1, 2] = o[1], o[3], o[4]
    M[2, 0], M[2, 1], M[2, 2] = o[2], o[4], o[5]
    return M


@njit(cache=True, error_model="numpy")
def upright_columns(p, chi):
    """M0^-1 df/d(alpha, psi, alpha_dot, psi_dot, T_s, T_r) at upright running at ``chi``
    rad/s (3 x 6): the exact first-order part of the generated equations of motion, by
    complex-step differentiation of the generated kernel (plain arithmetic in sin/cos of
    roll and steer, so a complex perturbation gives derivatives to machine precision, with
    no finite-difference cancellation). At upright f = 0, so d(M^-1 f) = M^-1 df; along
    alpha = i h, sin -> i h and cos -> 1 + O(h^2). ``linear.linearize`` is built on it."""
    o = _kernel.mass_forcing(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, chi, 0.0, 0.0, p)
    M = _mass_matrix(o)
    F = np.empty((3, 6))
    for k in range(6):
        z = np.zeros(6, dtype=np.complex128)
        z[k] = 1j * _H
        f = _kernel.mass_forcing(
            z[0], 1.0 + 0j, z[1], 1.0 + 0j, z[2], z[3], chi + 0j, z[4], z[5], p
        )
        F[0, k] = f[6].imag / _H
        F[1, k] = f[7].imag / _H
        F[2, k] = f[8].imag / _H
    return np.linalg.solve(M, F)


def upright_columns_python(p, chi):
    """``upright_columns`` evaluated by the Python source of the generated kernel
    (``mass_forcing.py_func``), with Python complex numbers: the same arithmetic in the same
    order, so the same bits (a test compares the two), without compiling the kernel for
    complex arguments (about two minutes on a 2-core machine, the largest part of a first
    run's compilation). ~20 ms per call instead of ~0.1 ms."""
    mf = _kernel.mass_forcing.py_func
    chi = float(chi)
    o = mf(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, chi, 0.0, 0.0, p)
    M = _mass_matrix(o)
    F = np.empty((3, 6))
    for k in range(6):
        z = [0j] * 6
        z[k] = 1j * _H
        f = mf(z[0], 1.0 + 0j, z[1], 1.0 + 0j, z[2], z[3], chi + 0j, z[4], z[5], p)
        F[0, k] = f[6].imag / _H
        F[1, k] = f[7].imag / _H
        F[2, k] = f[8].imag / _H
    return np.linalg.solve(M, F)


_PROBED = []


def _cached_machine_code() -> bool:
    """True if ``upright_columns`` is compiled in this process or its machine code is in
    numba's cache (then loaded). The probe reads the cache the way numba's dispatcher does
    before compiling; should numba's internals differ, it answers False, which is only
    slower."""
    if upright_columns.signatures:
        return True
    if _PROBED:
        return False
    _PROBED.append(True)
    try:
        from numba import typeof

        sig = (typeof(np.zeros(1)), typeof(0.0))
        if upright_columns._cache.load_overload(sig, upright_columns.targetctx) is None:
            return False
        upright_columns.compile(sig)
    except Exception:  # noqa: BLE001 (a private API: any failure means "not cached")
        return False
    return bool(upright_columns.signatures)


#: Python-route evaluations a process makes before it compiles ``upright_columns`` after all
#: (~40 s of them): a first run of a nominal task (its speed range and LQR schedule, ~1,000)
#: never compiles, an analysis of many bicycles compiles once and then runs ~200x faster.
PYTHON_ROUTE_CALLS = 2000


def columns(p, chi):
    """``upright_columns(p, chi)``, compiled when its machine code is loaded or cached (or
    after ``PYTHON_ROUTE_CALLS`` Python evaluations in this process), else by the Python
    route (the same bits). Randomised tasks compile it anyway (``speeds_of``)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    if _cached_machine_code() or _python_columns.cache_info().misses >= PYTHON_ROUTE_CALLS:
        return upright_columns(p, float(chi))
    return _python_columns(p.tobytes(), float(chi)).copy()


@functools.lru_cache(maxsize=4096)
def _python_columns(p_bytes, chi):
    # Memoised: an LQR schedule and the speed searches ask for the same points again.
    return upright_columns_python(np.frombuffer(p_bytes, dtype=np.float64), chi)


@njit(cache=True, error_model="numpy")
def canonical(p):
    """(K0, K2, C0, C1, b) of the canonical form above (2 x 2 matrices, b (2,))."""
    a0 = upright_columns(p, 0.0)
    a1 = upright_columns(p, _CHI_REF)
    K0 = -a0[:2, 0:2]
    C0 = -a0[:2, 2:4]
    K2 = (-a1[:2, 0:2] - K0) / (_CHI_REF * _CHI_REF)
    C1 = (-a1[:2, 2:4] - C0) / _CHI_REF
    b = a0[:2, 4].copy()
    return K0.copy(), K2.copy(), C0.copy(), C1.copy(), b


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
def _hurwitz(K0, K2, C0, C1, chi):
    """The smallest Routh-Hurwitz quantity of det(s^2 I + s C + K): > 0 iff stable."""
    a3, a2, a1, a0 = _coefficients(K0, K2, C0, C1, chi)[:4]
    d2 = a3 * a2 - a1
    d3 = d2 * a1 - a3 * a3 * a0
    return min(min(a3, d2), min(d3, a0))


@njit(cache=True, error_model="numpy")
def _bisect_hurwitz(K0, K2, C0, C1, a, b, xtol):
    """Root of ``_hurwitz`` in [a, b] (a sign change) by bisection to ``xtol``: the function
    is only piecewise smooth (a min), where bisection's guarantee is what counts."""
    fa = _hurwitz(K0, K2, C0, C1, a)
    while b - a > xtol:
        m = 0.5 * (a + b)
        fm = _hurwitz(K0, K2, C0, C1, m)
        if (fm > 0) == (fa > 0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)


@njit(cache=True, error_model="numpy")
def stable_range(K0, K2, C0, C1, xtol=1e-9):
    """(weave, capsize) rear-wheel rates (rad/s) of the first self-stable interval on
    (0, CHI_MAX] (weave 0: stable from standstill; capsize inf: stable up to CHI_MAX);
    (inf, inf) if upright running is never self-stable there."""
    inf = math.inf
    i0 = -1
    for i in range(STABLE_GRID):
        c = CHI_MAX * (i + 1) / STABLE_GRID
        if _hurwitz(K0, K2, C0, C1, c) > 0:
            i0 = i
            break
    if i0 < 0:
        return inf, inf
    g0 = CHI_MAX / STABLE_GRID
    if i0 == 0:
        weave = (
            0.0
            if _hurwitz(K0, K2, C0, C1, 0.0) > 0
            else _bisect_hurwitz(K0, K2, C0, C1, 0.0, g0, xtol)
        )
    else:
        weave = _bisect_hurwitz(
            K0, K2, C0, C1, CHI_MAX * i0 / STABLE_GRID, CHI_MAX * (i0 + 1) / STABLE_GRID, xtol
        )
    for j in range(i0 + 1, STABLE_GRID):
        c = CHI_MAX * (j + 1) / STABLE_GRID
        if not _hurwitz(K0, K2, C0, C1, c) > 0:
            return weave, _bisect_hurwitz(K0, K2, C0, C1, CHI_MAX * j / STABLE_GRID, c, xtol)
    return weave, inf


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


@njit(cache=True, error_model="numpy")
def speeds_of(p, torque_bound, need_limit):
    """(weave, capsize, steer limit) rear-wheel rates (rad/s) of parameter vector ``p``;
    the limit only if ``need_limit`` and the bicycle is self-stable (else nan)."""
    K0, K2, C0, C1, b = canonical(p)
    weave, capsize = stable_range(K0, K2, C0, C1)
    limit = math.nan
    if need_limit and math.isfinite(weave):
        limit = steer_limit(K0, K2, C0, C1, b, weave, torque_bound)
    return weave, capsize, limit
