"""The linear model of the CPA bicycle about upright straight running, and the speeds that
characterise it: the self-stable range (weave and capsize speeds) and the steer-only balancing
limit.

These live next to the model, not in ``cpa_gym.analysis``, because the environments define
their tasks by them (target speeds between the steer-only limit and the weave speed), and the
environments may only use the faces of the rooms below them. ``cpa_gym.analysis.linear`` and
``cpa_gym.analysis.control`` re-export them and build the rest of the analysis on top.

The linearisation is the exact first-order part of the generated equations of motion,
obtained by complex-step differentiation of the generated kernel (its pure-Python form is
plain arithmetic in sin/cos of roll and steer, so a complex perturbation gives derivatives
to machine precision, with no finite-difference cancellation); tests check it against an
independent central-difference Jacobian of the nonlinear model. State x = (alpha, psi,
alpha_dot, psi_dot), inputs (steer torque, wheel torque); the rear-wheel rate chi_dot is the
speed parameter (forward speed (R + r) chi_dot). The steer-only limit's definition (a
minimum-energy controller's peak torque, not a rank test) is explained in
``cpa_gym.analysis.control``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import scipy.linalg as sla
import threadpoolctl
from scipy.optimize import brentq

from ..params import BicycleParameters
from .bicycle import CPABicycle
from .speeds import columns

__all__ = [
    "linearize",
    "eigenvalues",
    "max_real_part",
    "self_stable_range",
    "steer_system",
    "yaw_rate_row",
    "heading_system",
    "min_energy_gain",
    "min_balancing_torque",
    "steer_controllability_limit",
    "CharacteristicSpeeds",
    "characteristic_speeds",
    "stable_range_of",
    "steer_limit_of",
    "single_threaded_blas",
]


def linearize(bike: CPABicycle, chi_dot: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) with dx/dt = A x + B (T_s, T_r) about upright running at ``chi_dot`` rad/s
    (``speeds.upright_columns``: complex-step derivatives of the generated kernel, compiled
    or not, ``speeds.columns``)."""
    chi_dot = float(chi_dot)
    if not np.isfinite(chi_dot):
        raise ValueError(f"chi_dot must be finite, got {chi_dot}")
    acc = columns(bike.p, chi_dot)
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
    """The largest real part of the linearised eigenvalues at ``chi_dot`` rad/s."""
    return float(np.max(eigenvalues(bike, chi_dot).real))


def self_stable_range(
    bike: CPABicycle, chi_max: float = 300.0, n_grid: int = 600, xtol: float = 1e-9
) -> tuple[float, float]:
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


def steer_system(bike: CPABicycle, chi_dot: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of the upright linearisation with the steer torque as the only input (b: 4x1)."""
    A, B = linearize(bike, chi_dot)
    return A, B[:, :1].copy()


def yaw_rate_row(bike: CPABicycle, chi_dot: float) -> np.ndarray:
    """Row c (4,) of the linearised yaw rate about upright running at ``chi_dot`` rad/s,
    theta_dot = c . (alpha, psi, alpha_dot, psi_dot): complex-step derivatives of the
    generated dependent-velocity kernel (the same as ``linearize``). Kinematics says
    c = (0, v cos(lambda) / w, 0, trail cos(lambda) / w) with v = (R + r) chi_dot
    (tests/test_heading.py checks it)."""
    from . import _kernel

    chi = complex(float(chi_dot))
    dep = _kernel.dependent.py_func  # plain arithmetic: complex inputs pass through
    row = np.zeros(4)
    for k in range(4):
        z = [0j, 0j, 0j, 0j]
        z[k] = 1j * _COMPLEX_STEP
        th = dep(z[0], 1.0 + 0j, z[1], 1.0 + 0j, z[2], z[3], chi, bike.p)[0]
        row[k] = th.imag / _COMPLEX_STEP
    return row


_COMPLEX_STEP = 1e-30


def heading_system(bike: CPABicycle, chi_dot: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of the upright linearisation augmented with the heading error (5 states:
    alpha, psi, alpha_dot, psi_dot, theta - theta_command), steer torque the only input."""
    A4, b4 = steer_system(bike, chi_dot)
    A = np.zeros((5, 5))
    A[:4, :4] = A4
    A[4, :4] = yaw_rate_row(bike, chi_dot)
    b = np.zeros((5, 1))
    b[:4] = b4
    return A, b


def min_energy_gain(A, b) -> np.ndarray:
    """Gain K (1x4) of the minimum-energy stabilising controller u = -K x (LQR, Q = 0, R = 1):
    it moves each unstable pole to its mirror image and leaves stable poles alone (K = 0 when
    A is stable). Raises ``np.linalg.LinAlgError`` if (A, b) is not stabilisable or A has an
    eigenvalue on the imaginary axis."""
    if np.all(np.linalg.eigvals(A).real < 0):
        return np.zeros((1, A.shape[0]))
    P = sla.solve_continuous_are(A, b, np.zeros_like(A), np.eye(1))
    return b.T @ P


def _peak_response(A, b, K, x0, t_end=None, n=2000):
    Acl = A - b @ K
    slow = np.max(np.linalg.eigvals(Acl).real)
    if t_end is None:
        t_end = min(60.0, max(5.0, 8.0 / max(-slow, 1e-3)))
    t = np.linspace(0.0, t_end, n + 1)
    lam, V = np.linalg.eig(Acl)
    if np.linalg.cond(V) < 1e6:  # diagonalisable: x(t) = V exp(lam t) V^-1 x0, vectorised
        c = np.linalg.solve(V, x0)
        xs = (np.exp(np.outer(t, lam)) * c) @ V.T
        xs = xs.real
    else:  # (nearly) defective closed loop: step with the exact transition matrix
        E = sla.expm(Acl * (t_end / n))
        xs = np.empty((n + 1, A.shape[0]))
        xs[0] = x0
        for k in range(n):
            xs[k + 1] = E @ xs[k]
    return float(np.max(np.abs(xs @ K[0]))), float(np.max(np.abs(xs[:, 1])))


def min_balancing_torque(
    bike: CPABicycle, chi_dot: float, roll0: float = math.radians(5.0), return_steer: bool = False
):
    """Peak |T_s| (N m) of the minimum-energy stabilising controller recovering a roll
    perturbation ``roll0`` (rad) in the linear model at ``chi_dot`` (0 when self-stable;
    inf where an unstable mode is uncontrollable). With ``return_steer`` also the peak
    |psi| (rad) of that recovery."""
    A, b = steer_system(bike, chi_dot)
    try:
        K = min_energy_gain(A, b)
    except (np.linalg.LinAlgError, ValueError):
        return (math.inf, math.inf) if return_steer else math.inf
    pu, pp = _peak_response(A, b, K, np.array([roll0, 0.0, 0.0, 0.0]))
    return (pu, pp) if return_steer else pu


def steer_controllability_limit(
    bike: CPABicycle,
    torque_bound: float = 1.0,
    roll0: float = math.radians(5.0),
    chi_max: float = 300.0,
    n_grid: int = 100,
    xtol: float = 1e-6,
) -> float:
    """Lowest rear-wheel rate chi_c (rad/s) such that for every chi_dot in [chi_c, chi_max]
    the minimum-energy stabilising steer torque recovering a ``roll0`` lean peaks at no more
    than ``torque_bound`` N m (see the module docstring for why this and not a rank test).

    Returns 0.0 if the bound holds down to standstill; raises ``ValueError`` if it fails even
    at ``chi_max``."""
    if not (torque_bound > 0 and math.isfinite(torque_bound)):
        raise ValueError(f"torque_bound must be positive and finite, got {torque_bound}")
    grid = np.linspace(0.0, chi_max, n_grid + 1)
    f = np.array([min_balancing_torque(bike, c, roll0) - torque_bound for c in grid])
    bad = np.flatnonzero(~(f <= 0))  # NaN counts as bad
    if bad.size == 0:
        return 0.0
    j = bad[-1]
    if j == grid.size - 1:
        raise ValueError(
            f"the minimum balancing torque exceeds {torque_bound} N m at chi_dot = {chi_max} rad/s"
        )

    def fn(c):
        v = min_balancing_torque(bike, c, roll0) - torque_bound
        return v if math.isfinite(v) else 1e300

    return float(brentq(fn, grid[j], grid[j + 1], xtol=xtol))


@dataclasses.dataclass(frozen=True)
class CharacteristicSpeeds:
    """Forward speeds (m/s) that characterise a bicycle (rear-wheel rates in rad/s beside).

    ``weave``: lowest self-stable speed (``inf`` if upright running is never self-stable);
    ``capsize``: where self-stability ends (``inf``: not below 300 rad/s);
    ``steer_limit``: steer-only balancing limit at ``torque_bound`` N m (``inf`` if the bound
    is exceeded even at 300 rad/s)."""

    weave: float
    capsize: float
    steer_limit: float
    weave_chi_dot: float
    capsize_chi_dot: float
    steer_limit_chi_dot: float
    torque_bound: float


def single_threaded_blas():
    """BLAS on one thread for the block: the 4x4 solves of this module are far too small to
    share, and on a busy machine each waits ~15 ms for BLAS's other threads (the steer-only
    limit took 3.7 s, 0.3 s on one thread; the results are the same bits)."""
    return threadpoolctl.threadpool_limits(1, user_api="blas")


@functools.lru_cache(maxsize=256)
def stable_range_of(params: BicycleParameters, steer_axis: str = "consistent"):
    """``self_stable_range`` (rad/s) of a parameter set, cached; (inf, inf) if never
    self-stable."""
    try:
        with single_threaded_blas():
            return self_stable_range(CPABicycle(params, steer_axis))
    except ValueError:
        return math.inf, math.inf


@functools.lru_cache(maxsize=256)
def steer_limit_of(
    params: BicycleParameters, steer_axis: str = "consistent", torque_bound: float = 1.0
) -> float:
    """``steer_controllability_limit`` (rad/s) of a parameter set, cached; inf if the bound
    is exceeded even at the top of the search range."""
    try:
        with single_threaded_blas():
            return steer_controllability_limit(CPABicycle(params, steer_axis), torque_bound)
    except ValueError:
        return math.inf


def _characteristic(params: BicycleParameters, steer_axis: str, torque_bound: float):
    weave, capsize = stable_range_of(params, steer_axis)
    limit = steer_limit_of(params, steer_axis, torque_bound)
    rim = params.R + params.r
    return CharacteristicSpeeds(
        rim * weave, rim * capsize, rim * limit, weave, capsize, limit, torque_bound
    )


def characteristic_speeds(
    params: BicycleParameters | None = None,
    steer_axis: str = "consistent",
    torque_bound: float = 1.0,
) -> CharacteristicSpeeds:
    """Weave, capsize and steer-only-limit speeds of a bicycle, cached per parameter set.
    Speeds convert with the upright rolling radius: v = (R + r) chi_dot."""
    if params is None:
        params = BicycleParameters.thesis()
    if not isinstance(params, BicycleParameters):
        raise TypeError(f"params must be a BicycleParameters or None, got {type(params).__name__}")
    return _characteristic(params, steer_axis, float(torque_bound))
