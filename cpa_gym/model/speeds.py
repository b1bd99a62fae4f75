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
  on drawn bicycles that both scans give the same limit. Its compiled code is
  ``cpa_gym.model.steer_limit``; this module computes the canonical form, the self-stable
  range and ``speeds_of``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from . import _kernel
from .steer_limit import CHI_MAX, _coefficients, steer_limit

__all__ = [
    "upright_columns",
    "upright_columns_python",
    "columns",
    "canonical",
    "stable_range",
    "speeds_of",
    "STABLE_GRID",
]

#: Grid of the self-stable range's search on (0, CHI_MAX] (``CHI_MAX``: ``steer_limit``'s), as
#: in ``cpa_gym.model.linear``.
STABLE_GRID = 600
_H = 1e-30  # complex step
_CHI_REF = 100.0  # second linearisation speed: K2 ~ K0 / chi^2 there, no cancellation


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
def speeds_of(p, torque_bound, need_limit):
    """(weave, capsize, steer limit) rear-wheel rates (rad/s) of parameter vector ``p``;
    the limit only if ``need_limit`` and the bicycle is self-stable (else nan)."""
    K0, K2, C0, C1, b = canonical(p)
    weave, capsize = stable_range(K0, K2, C0, C1)
    limit = math.nan
    if need_limit and math.isfinite(weave):
        limit = steer_limit(K0, K2, C0, C1, b, weave, torque_bound)
    return weave, capsize, limit
