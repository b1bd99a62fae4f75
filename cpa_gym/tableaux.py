"""Butcher tableaux of the explicit Runge-Kutta methods benchmarked as fixed-step integrators
of the CPA bicycle (``benchmarks/bench_integrators.py``).

Each ``Tableau`` holds float64 arrays ``A`` (s, s) strictly lower triangular, ``b`` (s,) and
``c`` (s,), the classical order and where the coefficients come from. One step of size h from
y with constant inputs is::

    k_i = f(y + h * sum_{j<i} A[i, j] k_j),  i = 0..s-1;     y_new = y + h * sum_i b[i] k_i

Only the stages the high-order solution needs are kept: the stages an embedded pair uses only
for its error estimate or its dense output (DOP853's 13th-16th, Verner's last, the FSAL stage
of Tsit5 and Vern6) are dropped, because a fixed-step integrator never evaluates them. So
``stages`` is the number of derivative evaluations per step.

The coefficients are written as the exact rationals or the long decimals of their sources and
rounded once to the nearest float64 (``fractions.Fraction`` -> ``float``). ``tests/
test_tableaux.py`` checks every order condition (all rooted trees) up to the claimed order and
the observed convergence order on a nonlinear problem.
"""

from __future__ import annotations

import dataclasses
from decimal import Decimal
from fractions import Fraction

import numpy as np

from . import tableaux_others as others
from . import tableaux_verner as verner

__all__ = ["Tableau", "TABLEAUX"]


@dataclasses.dataclass(frozen=True, eq=False)
class Tableau:
    """An explicit Runge-Kutta method: ``A`` (s, s), ``b`` (s,), ``c`` (s,) read-only float64."""

    name: str
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    order: int
    source: str = ""

    @property
    def stages(self) -> int:
        """Derivative evaluations per step."""
        return int(self.b.size)

    def __repr__(self):
        """Name, order and stage count."""
        return f"Tableau({self.name!r}, order={self.order}, stages={self.stages})"


def _num(x) -> float:
    """An exact rational ``"p/q"``, a decimal string or a number -> the nearest float64."""
    if isinstance(x, Decimal):
        return float(x)
    return float(Fraction(x))


def _make(name, order, source, c, rows, b) -> Tableau:
    """``rows[i-1]`` holds A[i, 0..i-1] for i = 1..s-1 (row 0 of A is zero)."""
    s = len(b)
    if len(c) != s or len(rows) != s - 1:
        raise ValueError(f"{name}: inconsistent sizes")
    A = np.zeros((s, s))
    for i, row in enumerate(rows, start=1):
        if len(row) != i:
            raise ValueError(f"{name}: row {i} has {len(row)} entries, expected {i}")
        A[i, :i] = [_num(v) for v in row]
    cc = np.array([_num(v) for v in c])
    bb = np.array([_num(v) for v in b])
    for arr in (A, bb, cc):
        arr.setflags(write=False)
    return Tableau(name, A, bb, cc, order, source)


# The methods, by source: the transcribed coefficients are in tableaux_others (RK4, Cash-Karp,
# Tsit5, Cooper-Verner, DOP853) and tableaux_verner (Verner's pairs).
RK4 = _make(**others.RK4)
CASH_KARP = _make(**others.CASH_KARP)
TSIT5 = _make(**others.TSIT5)
VERN6 = _make(**verner.VERN6)
VERN7 = _make(**verner.VERN7)
COOPER_VERNER8 = _make(**others.COOPER_VERNER8)
DOP853 = _make(**others.DOP853)
VERN8 = _make(**verner.VERN8)


#: The benchmarked tableaux by name (ordered by evaluations per step).
TABLEAUX = {t.name: t for t in (RK4, CASH_KARP, TSIT5, VERN6, VERN7, COOPER_VERNER8, DOP853, VERN8)}
