"""The Butcher tableaux of cpa_gym.tableaux: structure, every order condition up to the claimed
order (and a violated one just above it), DOP853 equal to scipy's, and the observed
convergence order on a nonlinear problem with an exact solution."""

import math
from functools import cache

import numpy as np
import pytest
from scipy.special import ellipj, ellipk

from cpa_gym.tableaux import TABLEAUX, Tableau

NAMES = sorted(TABLEAUX, key=lambda n: (TABLEAUX[n].stages, n))

# The rounded float64 coefficients satisfy the order conditions only up to rounding, amplified
# by the size of the coefficients (Vern6's reach |a_ij| ~ 200, so ~4e-11 at order 6).
COND_TOL = 1e-10


# --------------------------------------------------------------------------- rooted trees
@cache
def trees(n):
    """All rooted trees with n vertices, each a sorted tuple of (order, subtree) children."""
    if n == 1:
        return ((),)

    def forests(rem, cap):  # multisets of trees of total order rem, keys <= cap
        if rem == 0:
            yield ()
            return
        for k in range(1, rem + 1):
            for t in trees(k):
                key = (k, t)
                if cap is not None and key > cap:
                    continue
                for rest in forests(rem - k, key):
                    yield (key,) + rest

    return tuple(sorted(set(forests(n - 1, None))))


def elementary_weight(t, A):
    """Phi(t) per stage: product over the children u of (A Phi(u)); ones for the leaf."""
    v = np.ones(A.shape[0])
    for _, u in t:
        v = v * (A @ elementary_weight(u, A))
    return v


def density(t, n):
    """gamma(t) = |t| * prod gamma(children)."""
    return n * math.prod(density(u, k) for k, u in t)


def worst_violation(tab: Tableau, n):
    return max(abs(tab.b @ elementary_weight(t, tab.A) - 1.0 / density(t, n)) for t in trees(n))


def test_tree_counts():
    # OEIS A000081: 1, 1, 2, 4, 9, 20, 48, 115 rooted trees of order 1..8.
    assert [len(trees(n)) for n in range(1, 9)] == [1, 1, 2, 4, 9, 20, 48, 115]


# --------------------------------------------------------------------------- structure
def test_registry():
    assert {"rk4", "dop853"} <= set(TABLEAUX)
    for name, tab in TABLEAUX.items():
        assert isinstance(tab, Tableau) and tab.name == name and tab.source


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_explicitness(name):
    tab = TABLEAUX[name]
    s = tab.stages
    assert tab.A.shape == (s, s) and tab.b.shape == (s,) and tab.c.shape == (s,)
    for arr in (tab.A, tab.b, tab.c):
        assert arr.dtype == np.float64 and not arr.flags.writeable
        assert np.all(np.isfinite(arr))
    assert np.all(np.triu(tab.A) == 0.0), "A must be strictly lower triangular (explicit)"
    assert tab.c[0] == 0.0
    assert tab.b[-1] != 0.0, "the last stage must be used: it is evaluated every step"


# --------------------------------------------------------------------------- order conditions
@pytest.mark.parametrize("name", NAMES)
def test_row_sums_and_quadrature(name):
    tab = TABLEAUX[name]
    A, b, c, p = tab.A, tab.b, tab.c, tab.order
    np.testing.assert_allclose(A.sum(axis=1), c, rtol=0, atol=1e-13)
    assert abs(b.sum() - 1.0) < 1e-13
    for k in range(1, p + 1):
        assert abs(b @ c ** (k - 1) - 1.0 / k) < COND_TOL, f"sum b c^{k - 1} != 1/{k}"


@pytest.mark.parametrize("name", NAMES)
def test_named_trees(name):
    tab = TABLEAUX[name]
    A, b, c = tab.A, tab.b, tab.c
    assert abs(b @ c - 1 / 2) < COND_TOL
    assert abs(b @ c**2 - 1 / 3) < COND_TOL and abs(b @ (A @ c) - 1 / 6) < COND_TOL
    assert tab.order >= 4
    assert abs(b @ c**3 - 1 / 4) < COND_TOL
    assert abs(b @ (c * (A @ c)) - 1 / 8) < COND_TOL
    assert abs(b @ (A @ c**2) - 1 / 12) < COND_TOL
    assert abs(b @ (A @ (A @ c)) - 1 / 24) < COND_TOL


@pytest.mark.parametrize("name", NAMES)
def test_all_order_conditions(name):
    """B . Phi(t) = 1/gamma(t) for every rooted tree t up to the claimed order (200 trees at
    order 8), and some tree of order p + 1 is violated: the claimed order is the order."""
    tab = TABLEAUX[name]
    for n in range(1, tab.order + 1):
        assert worst_violation(tab, n) < COND_TOL, f"order-{n} condition violated"
    assert worst_violation(tab, tab.order + 1) > 1e-8


def test_dop853_is_scipys():
    from scipy.integrate._ivp import dop853_coefficients as d

    tab = TABLEAUX["dop853"]
    n = d.N_STAGES
    assert tab.stages == n == 12
    np.testing.assert_array_equal(tab.A, d.A[:n, :n])
    np.testing.assert_array_equal(tab.b, d.B)
    np.testing.assert_array_equal(tab.c, d.C[:n])


def test_rk4_is_classical():
    tab = TABLEAUX["rk4"]
    np.testing.assert_array_equal(tab.b, [1 / 6, 1 / 3, 1 / 3, 1 / 6])
    np.testing.assert_array_equal(tab.c, [0, 0.5, 0.5, 1])
    np.testing.assert_array_equal(np.diag(tab.A, -1), [0.5, 0.5, 1.0])


# --------------------------------------------------------------------------- convergence
# Pendulum theta'' = -sin(theta) released from rest at 1 rad, exact solution by Jacobi elliptic
# functions: theta = 2 asin(k sn(K - t | m)), theta' = -2 k cn(K - t | m), k = sin(1/2), m = k^2.
_K0 = math.sin(0.5)
_M = _K0 * _K0
_KK = float(ellipk(_M))
T_END = 5.0


def pendulum_exact(t):
    sn, cn, _, _ = ellipj(_KK - t, _M)
    return np.array([2.0 * math.asin(_K0 * sn), -2.0 * _K0 * cn])


def pendulum_rhs(y):
    return np.array([y[1], -math.sin(y[0])])


def integrate_fixed(tab: Tableau, f, y0, t_end, n):
    y, h = np.array(y0, dtype=float), t_end / n
    K = np.empty((tab.stages, y.size))
    for _ in range(n):
        for i in range(tab.stages):
            K[i] = f(y + h * (tab.A[i, :i] @ K[:i]))
        y = y + h * (tab.b @ K)
    return y


def test_pendulum_exact_solution():
    """The reference itself: it starts at rest at 1 rad and satisfies the ODE."""
    np.testing.assert_allclose(pendulum_exact(0.0), [1.0, 0.0], atol=1e-15)
    t, eps = 2.3, 1e-5
    d = (pendulum_exact(t + eps) - pendulum_exact(t - eps)) / (2 * eps)
    np.testing.assert_allclose(d, pendulum_rhs(pendulum_exact(t)), atol=1e-9)


# Steps over [0, 5] for the pair (n, 2n): errors well above rounding (~1e-14) and inside the
# asymptotic range. The tuned pairs (Tsit5, Verner) have small principal error coefficients,
# so at usable step sizes their observed order lies between p and p + 1.
STEPS = {
    "rk4": 20,
    "cashkarp": 20,
    "tsit5": 20,
    "vern6": 10,
    "vern7": 20,
    "cooper_verner8": 20,
    "dop853": 10,
    "vern8": 10,
}


@pytest.mark.parametrize("name", NAMES)
def test_observed_order(name):
    tab = TABLEAUX[name]
    n = STEPS[name]
    y0, exact = pendulum_exact(0.0), pendulum_exact(T_END)
    e1 = np.max(np.abs(integrate_fixed(tab, pendulum_rhs, y0, T_END, n) - exact))
    e2 = np.max(np.abs(integrate_fixed(tab, pendulum_rhs, y0, T_END, 2 * n) - exact))
    assert 1e-13 < e2 < e1 < 1e-3
    observed = math.log2(e1 / e2)
    assert tab.order - 0.3 < observed < tab.order + 1.2, f"observed order {observed:.2f}"
