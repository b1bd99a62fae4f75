"""The characteristic speeds over a population of random bicycles .

``population(n, spread, seed)`` draws ``n`` bicycles with ``BicycleParameters.sample`` and
computes each one's weave speed, capsize speed and steer-only balancing limit with
``cpa_gym.model.linear.characteristic_speeds`` (m/s; ``inf`` where undefined), and
``population_figure`` draws their distribution. ``python -m cpa_gym.analysis population``
is the command line.

Bicycle ``i`` of a population with seed ``S`` is ``BicycleParameters.sample(
numpy.random.default_rng([S, i]), spread, base, fields)``: each bicycle has its own seed, so
one bicycle can be reproduced alone and a smaller population is a prefix of a larger one.

Speed: the characteristic speeds come from ``characteristic_speeds`` (the same functions,
grids and tolerances), which runs BLAS on one thread (``single_threaded_blas``, through
threadpoolctl): on 4 x 4 matrices BLAS's threads cost far more than they save.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .. import checks
from ..params import BicycleParameters

__all__ = [
    "PopulationResult",
    "draw_population",
    "population",
    "population_figure",
    "QUANTILES",
    "QUANTITIES",
]

#: Quantiles of the printed table: min, 5 %, 50 %, 95 %, max.
QUANTILES = (0.0, 0.05, 0.5, 0.95, 1.0)
#: The quantities of the table, with their labels.
QUANTITIES = (
    ("weave", "weave speed"),
    ("capsize", "capsize speed"),
    ("steer_limit", "steer-only limit"),
    ("band", "self-stable width"),
)


# --------------------------------------------------------------------------- population
@dataclasses.dataclass(frozen=True)
class PopulationResult:
    """Characteristic speeds (m/s) of ``n`` random bicycles; ``inf`` where undefined
    (weave and capsize both ``inf``: never self-stable; capsize ``inf``: stable up to
    300 rad/s; steer limit ``inf``: the torque bound is exceeded even at 300 rad/s)."""

    spread: float
    seed: int
    steer_axis: str
    torque_bound: float
    fields: tuple
    params: tuple  # BicycleParameters per bicycle
    weave: np.ndarray
    capsize: np.ndarray
    steer_limit: np.ndarray
    weave_chi_dot: np.ndarray
    capsize_chi_dot: np.ndarray
    steer_limit_chi_dot: np.ndarray
    nominal: object  # CharacteristicSpeeds of the base bicycle

    @property
    def n(self) -> int:
        """The number of bicycles."""
        return len(self.params)

    @property
    def self_stable(self) -> np.ndarray:
        """Whether each bicycle has a self-stable speed below 300 rad/s."""
        return np.isfinite(self.weave)

    @property
    def band(self) -> np.ndarray:
        """Width of the self-stable range, capsize - weave (m/s; nan if never stable)."""
        with np.errstate(invalid="ignore"):
            return np.where(self.self_stable, self.capsize - self.weave, np.nan)

    def quantiles(self, name: str, stable_only: bool = False) -> list[float]:
        """``QUANTILES`` of a quantity over the population, or over its self-stable bicycles
        only (``band`` always: it is undefined otherwise). A quantile that falls on or next
        to an ``inf`` is ``inf``."""
        x = getattr(self, name)
        if stable_only:
            x = x[self.self_stable]
        x = x[~np.isnan(x)]
        if x.size == 0:
            return [math.nan] * len(QUANTILES)
        big = 1e300
        q = np.quantile(np.where(np.isinf(x), big, x), QUANTILES)
        return [math.inf if v >= big / 2 else float(v) for v in q]

    def stable_fraction_at(self, speed: float) -> float:
        """Fraction of the bicycles whose (first) self-stable range contains ``speed`` m/s."""
        return float(np.mean((self.weave < speed) & (speed < self.capsize)))

    def table(self) -> str:
        """A text table of the quantiles of the characteristic speeds against the nominal
        bicycle's."""
        nom = {
            "weave": self.nominal.weave,
            "capsize": self.nominal.capsize,
            "steer_limit": self.nominal.steer_limit,
            "band": self.nominal.capsize - self.nominal.weave,
        }
        head = ["min", "5 %", "50 %", "95 %", "max"]
        lines = [f"{'(m/s)':<19}{'nominal':>9}" + "".join(f"{h:>9}" for h in head)]
        for name, label in QUANTITIES:
            lines.append(
                f"{label:<19}{nom[name]:9.3f}" + "".join(f"{v:9.3f}" for v in self.quantiles(name))
            )
        n_stable = int(np.sum(self.self_stable))
        if 0 < n_stable < self.n:
            lines.append(f"among the {n_stable} self-stable bicycles:")
            for name, label in QUANTITIES[:3]:
                lines.append(
                    f"{'  ' + label:<19}{nom[name]:9.3f}"
                    + "".join(f"{v:9.3f}" for v in self.quantiles(name, stable_only=True))
                )
        return "\n".join(lines)

    def rows(self) -> list[dict]:
        """One dict per bicycle: its characteristic speeds and whether it is self-stable."""
        return [
            {
                "index": i,
                "weave": self.weave[i],
                "capsize": self.capsize[i],
                "steer_limit": self.steer_limit[i],
                "weave_chi_dot": self.weave_chi_dot[i],
                "capsize_chi_dot": self.capsize_chi_dot[i],
                "steer_limit_chi_dot": self.steer_limit_chi_dot[i],
                "self_stable": bool(self.self_stable[i]),
            }
            for i in range(self.n)
        ]

    def summary(self) -> dict:
        """The population's settings and quantiles, JSON-ready."""
        nom = self.nominal
        mid = 0.5 * (nom.weave + nom.capsize)
        return {
            "n": self.n,
            "spread": self.spread,
            "seed": self.seed,
            "steer_axis": self.steer_axis,
            "torque_bound": self.torque_bound,
            "fields": list(self.fields),
            "units": "m/s",
            "quantile_levels": list(QUANTILES),
            "quantiles": {name: self.quantiles(name) for name, _ in QUANTITIES},
            "quantiles_self_stable": {
                name: self.quantiles(name, stable_only=True) for name, _ in QUANTITIES[:3]
            },
            "nominal": {"weave": nom.weave, "capsize": nom.capsize, "steer_limit": nom.steer_limit},
            "never_self_stable_fraction": float(np.mean(~self.self_stable)),
            "capsize_above_300_rad_s_fraction": float(
                np.mean(self.self_stable & np.isinf(self.capsize))
            ),
            "steer_limit_undefined_fraction": float(np.mean(np.isinf(self.steer_limit))),
            "stable_at_nominal_mid_band": {"speed": mid, "fraction": self.stable_fraction_at(mid)},
            "weave_below_steer_limit_fraction": float(
                np.mean(self.self_stable & (self.weave < self.steer_limit))
            ),
        }


def draw_population(
    n: int, spread: float = 0.2, seed: int = 0, base: BicycleParameters | None = None, fields=None
) -> list:
    """Bicycle ``i`` is ``BicycleParameters.sample(default_rng([seed, i]), spread, base,
    fields)``."""
    if not checks.is_integer(n) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not checks.is_integer(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return [
        BicycleParameters.sample(np.random.default_rng([int(seed), i]), spread, base, fields)
        for i in range(int(n))
    ]


def population(
    n: int = 200,
    spread: float = 0.2,
    seed: int = 0,
    base: BicycleParameters | None = None,
    fields=None,
    steer_axis: str = "consistent",
    torque_bound: float = 1.0,
    progress: bool = False,
) -> PopulationResult:
    """Draw ``n`` bicycles (``draw_population``) and compute their characteristic speeds
    with ``characteristic_speeds``, one bicycle after the other, OpenBLAS on one thread (a
    process pool over the bicycles did not pay on the shared two-core machine: 40 bicycles
    took 28 s on two workers against 24 s on one)."""
    from ..model.linear import characteristic_speeds

    checks.steer_axis(steer_axis)
    torque_bound = float(torque_bound)
    base = BicycleParameters.thesis() if base is None else base
    bikes = draw_population(n, spread, seed, base, fields)
    it = bikes
    if progress:
        from tqdm import tqdm

        it = tqdm(bikes, desc="population", unit="bicycle")
    speeds = [characteristic_speeds(p, steer_axis, torque_bound) for p in it]
    nominal = characteristic_speeds(base, steer_axis, torque_bound)
    col = lambda name: np.array([getattr(s, name) for s in speeds], dtype=float)  # noqa: E731
    return PopulationResult(
        spread=float(spread),
        seed=int(seed),
        steer_axis=steer_axis,
        torque_bound=torque_bound,
        fields=tuple(
            BicycleParameters.SAMPLE_FIELDS
            if fields is None
            else ((fields,) if isinstance(fields, str) else fields)
        ),
        params=tuple(bikes),
        weave=col("weave"),
        capsize=col("capsize"),
        steer_limit=col("steer_limit"),
        weave_chi_dot=col("weave_chi_dot"),
        capsize_chi_dot=col("capsize_chi_dot"),
        steer_limit_chi_dot=col("steer_limit_chi_dot"),
        nominal=nominal,
    )


# --------------------------------------------------------------------------- figure
def population_figure(result: PopulationResult, path) -> Path:
    """Histograms of the weave speed, capsize speed and steer-only limit over the population
    (nominal bicycle marked) and a weave-capsize scatter coloured by the steer-only limit."""
    from .figures import _plt, _save

    plt = _plt()
    nom = result.nominal
    fig, axes = plt.subplots(2, 2, figsize=(10.0, 7.6))
    specs = (
        ("weave", "weave speed", nom.weave, "tab:blue", "never self-stable"),
        (
            "capsize",
            "capsize speed",
            nom.capsize,
            "tab:red",
            "never self-stable or above 300 rad/s",
        ),
        ("steer_limit", "steer-only balancing limit", nom.steer_limit, "tab:purple", "undefined"),
    )
    for ax, (name, label, nominal, color, undefined) in zip(axes.ravel()[:3], specs, strict=False):
        _speed_histogram(ax, getattr(result, name), label, nominal, color, undefined)
    _range_scatter(fig, axes[1, 1], result)
    fig.suptitle(
        f"CPA bicycle, {result.n} random bicycles, each field x U[1 - {result.spread:g},"
        f" 1 + {result.spread:g}] (seed {result.seed}, {result.steer_axis} axis)"
    )
    return _save(fig, path)


def _speed_histogram(ax, x, label, nominal, color, undefined):
    """One histogram of ``population_figure``: the finite speeds ``x`` (m/s), the nominal's,
    the 5-95 % band and the median; the title counts the ``undefined`` ones."""
    fin = x[np.isfinite(x)]
    n_undef = x.size - fin.size
    if fin.size:
        ax.hist(fin, bins=max(5, min(40, fin.size // 4)), color=color, alpha=0.75)
    if math.isfinite(nominal):
        ax.axvline(nominal, color="k", ls="--", lw=1.2, label=f"nominal {nominal:.2f}")
    if fin.size:
        q5, q50, q95 = np.quantile(fin, (0.05, 0.5, 0.95))
        ax.axvspan(
            q5,
            q95,
            color=color,
            alpha=0.08,
            lw=0,
            label="5-95 %" + (" of the defined" if n_undef else ""),
        )
        ax.axvline(q50, color=color, lw=1.2, label=f"median {q50:.2f}")
    n_inf = int(n_undef)
    ax.set_title(label + (f"  ({n_inf} {undefined})" if n_inf else ""), fontsize=10)
    ax.set_xlabel("forward speed (m/s)")
    ax.set_ylabel("bicycles")
    ax.legend(fontsize=8)


def _range_scatter(fig, ax, result):
    """The weave-capsize scatter of ``population_figure``, coloured by the steer-only limit."""
    nom = result.nominal
    stable = result.self_stable
    ok = stable & np.isfinite(result.capsize)
    if np.any(ok):
        lim = result.steer_limit[ok]
        sc = ax.scatter(
            result.weave[ok],
            result.capsize[ok],
            c=np.where(np.isfinite(lim), lim, np.nan),
            s=14,
            cmap="viridis",
            alpha=0.85,
        )
        fig.colorbar(sc, ax=ax, label="steer-only limit (m/s)")
        lo = float(min(result.weave[ok].min(), nom.weave if math.isfinite(nom.weave) else np.inf))
        hi = float(
            max(result.capsize[ok].max(), nom.capsize if math.isfinite(nom.capsize) else -np.inf)
        )
        ax.plot([lo, hi], [lo, hi], color="0.6", lw=0.8, label="capsize = weave")
    if math.isfinite(nom.weave) and math.isfinite(nom.capsize):
        ax.plot(
            [nom.weave], [nom.capsize], marker="*", ms=14, color="k", ls="none", label="nominal"
        )
    ax.set_xlabel("weave speed (m/s)")
    ax.set_ylabel("capsize speed (m/s)")
    ax.set_title(f"self-stable range: {int(np.sum(~stable))} of {result.n} never stable")
    ax.legend(fontsize=8, loc="upper left")
