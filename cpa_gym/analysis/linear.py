"""Linearisation about upright straight running, eigenvalues against speed, and the
self-stable speed range (weave and capsize speeds).

The linear model is the exact first-order part of the generated equations of motion,
obtained by complex-step differentiation of the generated kernel (its pure-Python form is
plain arithmetic in sin/cos of roll and steer, so a complex perturbation gives derivatives
to machine precision, with no finite-difference cancellation). Tests check it against an
independent central-difference Jacobian of the nonlinear model. State x = (alpha, psi, alpha_dot, psi_dot), inputs (steer torque, wheel
torque); the rear-wheel rate chi_dot is the speed parameter (forward speed (R + r) chi_dot).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from ..model import _kernel
from ..model.bicycle import CPABicycle

__all__ = ["linearize", "eigenvalues", "max_real_part", "self_stable_range",
           "numerical_jacobian"]


_H = 1e-30  # complex step: f(x + ih) = f(x) + ih f'(x) + O(h^2), no cancellation
_mass_forcing = _kernel.mass_forcing.py_func


def _mass_and_forcing(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p):
    out = _mass_forcing(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p)
    M = np.array([[out[0], out[1], out[2]], [out[1], out[3], out[4]],
                  [out[2], out[4], out[5]]])
    return M, np.array(out[6:9])


def linearize(bike: CPABicycle, chi_dot: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) with dx/dt = A x + B (T_s, T_r) about upright running at ``chi_dot`` rad/s."""
    chi_dot = float(chi_dot)
    if not np.isfinite(chi_dot):
        raise ValueError(f"chi_dot must be finite, got {chi_dot}")
    p = bike.p
    M0, f0 = _mass_and_forcing(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, chi_dot, 0.0, 0.0, p)
    # At upright f = 0, so d(M^-1 f) = M^-1 df. Along alpha = i h: sin -> i h, cos -> 1 + O(h^2).
    cols = []
    for k in range(6):  # alpha, psi, alpha_dot, psi_dot, T_s, T_r
        z = [0.0] * 6
        z[k] = 1j * _H
        _, f = _mass_and_forcing(z[0], 1.0, z[1], 1.0, z[2], z[3], chi_dot, z[4], z[5], p)
        cols.append(f.imag / _H)
    acc = np.linalg.solve(M0, np.array(cols).T)
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :] = acc[:2, :4]
    B = np.zeros((4, 2))
    B[2:, :] = acc[:2, 4:]
    return A, B


def eigenvalues(bike: CPABicycle, chi_dot: float) -> np.ndarray:
    """Eigenvalues (1/s) of the roll/steer linearisation, sorted by decreasing real part."""
    ev = np.linalg.eigvals(linearize(bike, chi_dot)[0])
    return ev[np.lexsort((-ev.imag, -ev.real))]


def max_real_part(bike: CPABicycle, chi_dot: float) -> float:
    return float(np.max(eigenvalues(bike, chi_dot).real))


def self_stable_range(bike: CPABicycle, chi_max: float = 300.0, n_grid: int = 600,
                      xtol: float = 1e-9) -> tuple[float, float]:
    """(weave, capsize) rear-wheel rates in rad/s bounding the speeds at which upright running
    is asymptotically stable: all eigenvalues have negative real part for weave < chi_dot <
    capsize. The first stable interval on (0, chi_max] is returned; the bounds are roots of
    the largest real part found with Brent's method to ``xtol``. The weave speed is 0 if
    upright running is stable down to standstill, the capsize speed inf if it stays stable up
    to ``chi_max``. A stable interval narrower than the grid spacing ``chi_max / n_grid`` can
    be missed.

    Raises ``ValueError`` if no self-stable speed exists below ``chi_max``."""
    grid = np.linspace(chi_max / n_grid, chi_max, n_grid)
    f = np.array([max_real_part(bike, c) for c in grid])
    stable = np.flatnonzero(f < 0)
    if stable.size == 0:
        raise ValueError(f"no self-stable speed below chi_dot = {chi_max} rad/s")
    i0 = stable[0]
    fn = lambda c: max_real_part(bike, c)  # noqa: E731
    if i0 == 0:
        # Stable from the lowest grid speed: the band starts at standstill or below grid[0].
        f0 = fn(0.0)
        weave = 0.0 if f0 < 0 else brentq(fn, 0.0, grid[0], xtol=xtol)
    else:
        weave = brentq(fn, grid[i0 - 1], grid[i0], xtol=xtol)
    after = np.flatnonzero(f[i0:] >= 0)
    if after.size == 0:
        return weave, float("inf")
    j = i0 + after[0]
    capsize = brentq(fn, grid[j - 1], grid[j], xtol=xtol)
    return float(weave), float(capsize)


def numerical_jacobian(bike: CPABicycle, chi_dot: float, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of the nonlinear model's (alpha, psi, alpha_dot, psi_dot)
    derivative about upright running: an independent check of ``linearize``."""
    idx = (4, 5, 7, 8)
    s0 = bike.upright_state(chi_dot)
    A = np.zeros((4, 4))
    for j, k in enumerate(idx):
        sp_, sm = s0.copy(), s0.copy()
        sp_[k] += h
        sm[k] -= h
        d = (bike.state_derivative(sp_) - bike.state_derivative(sm)) / (2 * h)
        A[:, j] = d[list(idx)]
    return A
