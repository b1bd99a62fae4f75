"""Figures of the stability analysis (matplotlib, Agg backend, PNG).

matplotlib is imported inside the functions so that ``import cpa_gym.analysis`` stays light.
Each function takes a ``CPABicycle`` (or precomputed data) and an output path and returns the
path it wrote.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..model.bicycle import ALPHA_DOT, CPABicycle, X, Y

__all__ = [
    "eigenvalue_figure",
    "passive_figure",
    "turns_figure",
    "chapter5_runs",
    "chapter5_figures",
    "controllability_figure",
    "recoverable_figure",
    "CHAPTER5_SPEEDS",
]

CHAPTER5_SPEEDS = (70.0, 65.0, 55.0)
_COLORS = {70.0: "tab:blue", 65.0: "tab:green", 55.0: "tab:red"}


def _save(fig, path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "font.size": 10,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "figure.dpi": 110,
            "savefig.dpi": 130,
        }
    )
    return plt


def _speed_axis(ax, bike: CPABicycle):
    """Secondary top x axis in m/s (upright forward speed (R + r) chi_dot)."""
    k = bike.params.R + bike.params.r
    sec = ax.secondary_xaxis("top", functions=(lambda c: c * k, lambda v: v / k))
    sec.set_xlabel("forward speed (R + r) $\\dot\\chi$ (m/s)")
    return sec


def _band(ax, band, label=True):
    if band is None:
        return
    w, c = band
    if math.isfinite(w):
        ax.axvspan(
            w,
            c if math.isfinite(c) else ax.get_xlim()[1],
            color="tab:green",
            alpha=0.13,
            lw=0,
            label="self-stable" if label else None,
        )


def _title(bike):
    return f"CPA bicycle ({bike.steer_axis} steering axis)"


def eigenvalue_figure(
    bike: CPABicycle, path, chi_max: float = 150.0, n: int = 601, band=None
) -> Path:
    """Real and imaginary parts of the roll/steer eigenvalues against chi_dot, self-stable
    band shaded (weave and capsize speeds marked), in the style of Meijaard et al. (2007)."""
    from .linear import eigenvalues, self_stable_range

    plt = _plt()
    if band is None:
        try:
            band = self_stable_range(bike)
        except ValueError:
            band = None
    c = np.linspace(0.0, chi_max, n)
    ev = np.array([eigenvalues(bike, x) for x in c])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 7.0), sharex=True)
    cc = np.repeat(c, 4)
    re, im = ev.real.ravel(), ev.imag.ravel()
    osc = np.abs(im) > 1e-9
    a1.plot(cc[~osc], re[~osc], ".", ms=2.2, color="k", label="real eigenvalue")
    a1.plot(cc[osc], re[osc], ".", ms=2.2, color="tab:orange", label="Re of complex pair")
    a1.axhline(0, color="k", lw=0.8)
    lo = max(np.percentile(re, 1), -20)
    a1.set_ylim(lo, max(re.max() * 1.1, 1))
    a1.set_ylabel("Re $\\lambda$ (1/s)")
    pos = im > 1e-9
    a2.plot(cc[pos], im[pos], ".", ms=2.2, color="tab:orange", label="Im (oscillation)")
    a2.set_ylabel("Im $\\lambda$ (rad/s), $\\geq 0$")
    a2.set_xlabel("rear-wheel rate $\\dot\\chi$ (rad/s)")
    a2.set_ylim(0, max(1.0, min(im.max() * 1.05, 20)))
    for ax in (a1, a2):
        ax.set_xlim(0, chi_max)
        _band(ax, band, label=ax is a1)
        if band is not None:
            for x, lab in zip(band, ("weave", "capsize"), strict=False):
                if math.isfinite(x):
                    ax.axvline(x, color="tab:green", lw=0.9, ls="--")
                    if ax is a1:
                        ax.annotate(
                            f"{lab}\n{x:.2f} rad/s",
                            (x, a1.get_ylim()[1]),
                            xytext=(3, -4),
                            textcoords="offset points",
                            va="top",
                            fontsize=8,
                            color="darkgreen",
                        )
    a1.legend(loc="lower left", fontsize=8, markerscale=4)
    _speed_axis(a1, bike)
    fig.suptitle(f"Eigenvalues of upright running, {_title(bike)}", fontsize=11)
    return _save(fig, path)


def controllability_figure(
    bike: CPABicycle, sweep, limit: float, path, torque_bound=1.0, band=None
) -> Path:
    """Minimum balancing steer torque and modal controllability against speed."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    c = sweep.chi_dot
    t = np.where(sweep.min_torque > 0, sweep.min_torque, np.nan)
    a1.semilogy(c, t, color="tab:blue", label="min-energy stabilising $|T_s|$ peak, 5° lean")
    a1.axhline(torque_bound, color="tab:red", ls="--", lw=0.9, label=f"bound {torque_bound:g} N m")
    a1.axvline(limit, color="k", ls=":", lw=1.0)
    a1.annotate(
        f"limit {limit:.2f} rad/s",
        (limit, torque_bound),
        xytext=(5, 8),
        textcoords="offset points",
        fontsize=8,
    )
    a1.set_ylabel("steer torque (N m)")
    a1.legend(fontsize=8)
    a2.semilogy(c, sweep.modal_min, color="tab:purple")
    a2.set_ylabel("min modal controllability\n$|w^H b|/(|w||b|)$, unstable modes")
    a2.set_xlabel("rear-wheel rate $\\dot\\chi$ (rad/s)")
    for ax in (a1, a2):
        ax.set_xlim(c[0], c[-1])
        _band(ax, band, label=False)
    _speed_axis(a1, bike)
    fig.suptitle(f"Balancing with steer torque alone, {_title(bike)}", fontsize=11)
    return _save(fig, path)


def passive_figure(bike: CPABicycle, result, path, band=None) -> Path:
    """Passive Monte Carlo: survival and decay fraction, and empirical roll growth rate
    against the largest real eigenvalue part, over speed."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    c = result.chi_dot
    a1.plot(c, 100 * result.survival, "o-", ms=3, label="survived (no capsize)")
    a1.plot(c, 100 * result.decay_fraction, "s--", ms=3, label="roll amplitude decayed")
    a1.set_ylabel("runs (%)")
    a1.set_ylim(-3, 103)
    g = np.where(np.isfinite(result.median_growth_rate), result.median_growth_rate, np.nan)
    a2.plot(c, result.max_real_part, "-", color="k", label="max Re $\\lambda$ (linear)")
    a2.plot(c, g, "o", ms=3, color="tab:red", label="median empirical growth rate (survivors)")
    fell = ~np.isfinite(result.median_growth_rate)
    if fell.any():
        a2.plot(
            c[fell],
            result.max_real_part[fell],
            "x",
            color="tab:red",
            ms=5,
            label="median run capsized",
        )
    a2.axhline(0, color="k", lw=0.8)
    a2.set_ylabel("roll growth rate (1/s)")
    a2.set_xlabel("rear-wheel rate $\\dot\\chi$ (rad/s)")
    for ax in (a1, a2):
        ax.set_xlim(c.min(), c.max())
        _band(ax, band, label=ax is a1)
    a1.legend(fontsize=8, loc="center right")
    a2.legend(fontsize=8, loc="lower right")
    _speed_axis(a1, bike)
    fig.suptitle(
        f"Passive (zero torque) runs: {result.n_runs} per speed, |α0|, |ψ0| ≤ "
        f"{math.degrees(result.roll_amplitude):.0f}°/{math.degrees(result.steer_amplitude):.0f}°,"
        f" {result.t_end:g} s\n{_title(bike)}",
        fontsize=10,
    )
    return _save(fig, path)


def turns_figure(bike: CPABicycle, branch, path, published=None, band=None) -> Path:
    """Steady-turn roll and steer angles (and turn radius) against speed."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    ok = branch.converged & ~branch.trivial
    c = branch.chi_dot
    a1.plot(c[ok], np.degrees(branch.alpha0[ok]), "-", color="tab:purple", label="roll α0")
    a1.plot(c[ok], np.degrees(branch.psi0[ok]), "-", color="tab:red", label="steer ψ0")
    if published:
        for cp, ap, pp in published:
            a1.plot([cp], [math.degrees(ap)], "o", mfc="none", color="tab:purple")
            a1.plot([cp], [math.degrees(pp)], "o", mfc="none", color="tab:red")
        a1.plot([], [], "o", mfc="none", color="gray", label="thesis (appendix variant)")
    a1.set_ylabel("angle (deg)")
    a1.legend(fontsize=8)
    a2.plot(c[ok], branch.radius[ok], color="tab:blue")
    a2.set_ylabel("radius of rear contact path (m)")
    a2.set_xlabel("rear-wheel rate $\\dot\\chi_0$ (rad/s)")
    for ax in (a1, a2):
        ax.set_xlim(c.min(), c.max())
        _band(ax, band, label=False)
    _speed_axis(a1, bike)
    fig.suptitle(f"Steady turns without torque (eqs. 4.8-4.9), {_title(bike)}", fontsize=11)
    return _save(fig, path)


#: The initial roll and steer of the thesis section 5.1 runs (rad).
CHAPTER5_ROLL0, CHAPTER5_STEER0 = math.radians(10.0), math.radians(-5.0)


def chapter5_runs(
    bike: CPABicycle,
    speeds=CHAPTER5_SPEEDS,
    alpha0=CHAPTER5_ROLL0,
    psi0=CHAPTER5_STEER0,
    t_end: float = 20.0,
    n_eval: int = 4001,
) -> dict:
    """The thesis section 5.1 runs: DOP853 from alpha0 = 10 deg, psi0 = -5 deg at each speed."""
    from ..reference import simulate

    runs = {}
    for c in speeds:
        s0 = bike.upright_state(c, alpha=alpha0, psi=psi0)
        runs[float(c)] = simulate(bike, s0, t_end, t_eval=np.linspace(0, t_end, n_eval))
    return runs


def chapter5_figures(bike: CPABicycle, out_dir, runs=None) -> list[Path]:
    """Time histories, rear-contact path and roll phase portrait of the chapter-5 runs
    (thesis figures 5.3-5.5)."""
    plt = _plt()
    out_dir = Path(out_dir)
    if runs is None:
        runs = chapter5_runs(bike)
    paths = []
    # time histories
    fig, axes = plt.subplots(len(runs), 1, figsize=(7.5, 2.3 * len(runs) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, (c, r) in zip(axes, runs.items(), strict=False):
        ax.plot(r.t, np.degrees(r.alpha), color="tab:purple", label="roll α")
        ax.plot(r.t, np.degrees(r.psi), color="tab:red", label="steer ψ")
        end = "" if r.reason == "time_limit" else f" — {r.reason} at t = {r.t_end:.2f} s"
        ax.set_title(f"$\\dot\\chi(0)$ = {c:g} rad/s{end}", fontsize=9)
        ax.set_ylabel("angle (deg)")
        ax.set_xlim(0, max(rr.t[-1] for rr in runs.values()))
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Passive runs from α = 10°, ψ = −5° (thesis §5.1), {_title(bike)}", fontsize=10)
    paths.append(_save(fig, out_dir / "chapter5_time_histories.png"))
    # paths
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for c, r in runs.items():
        ax.plot(
            r.states[:, X],
            r.states[:, Y],
            color=_COLORS.get(c),
            label=f"{c:g} rad/s" + ("" if r.reason == "time_limit" else f" ({r.reason})"),
        )
        ax.plot(r.states[-1, X], r.states[-1, Y], "o", ms=3, color=_COLORS.get(c))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(f"Path of the rear contact point, {_title(bike)}", fontsize=10)
    paths.append(_save(fig, out_dir / "chapter5_paths.png"))
    # phase portraits
    fig, axes = plt.subplots(1, len(runs), figsize=(4.0 * len(runs), 4.0))
    axes = np.atleast_1d(axes)
    for ax, (c, r) in zip(axes, runs.items(), strict=False):
        a, ad = r.alpha, r.states[:, ALPHA_DOT]
        ax.plot(a, ad, lw=0.7, color=_COLORS.get(c))
        ax.plot(a[0], ad[0], "ko", ms=4, label="start")
        if c == 65.0 and r.reason == "time_limit":
            tail = r.t > r.t[-1] - 3.0
            ax.plot(a[tail], ad[tail], lw=2.0, color="k", label="last 3 s (limit cycle)")
        ax.set_title(
            f"{c:g} rad/s" + ("" if r.reason == "time_limit" else f" ({r.reason})"), fontsize=9
        )
        ax.set_xlabel("α (rad)")
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_ylabel("$\\dot\\alpha$ (rad/s)")
    fig.suptitle(f"Roll phase portraits (thesis fig. 5.5), {_title(bike)}", fontsize=10)
    paths.append(_save(fig, out_dir / "chapter5_phase.png"))
    return paths


def recoverable_figure(reports, path, controllers=None) -> Path:
    """The recoverable region over target speed x initial roll: alpha*(v) of each
    ``recoverable`` report (one per horizon), the region below it lightly and the bisection's
    last bracket darker shaded, every verdict marked
    (dot: recoverable and confirmed by the ride; cross: no guess solved). ``controllers``:
    {name: (speeds, largest recovered roll, deg)} drawn as dashed lines (``agents.ceiling``)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.8, 4.2))
    colors = ["tab:blue", "tab:green", "tab:purple", "tab:brown"]
    for rep, c in zip(reports, colors, strict=False):
        v = np.asarray(rep["speeds"], dtype=np.float64)
        lo, hi = np.asarray(rep["bracket_deg"], dtype=np.float64).T
        ax.fill_between(v, 0.0, lo, color=c, alpha=0.08, lw=0)
        ax.fill_between(v, lo, hi, color=c, alpha=0.35, lw=0)
        ax.plot(v, lo, "-", color=c, lw=1.6, label=f"$\\alpha^*$, {rep['horizon_s']:g} s horizon")
        for s, verdicts in zip(v, rep.get("verdicts", []), strict=False):
            for d in verdicts:
                ax.plot(
                    s,
                    abs(d["roll_deg"]),
                    "o" if d["recoverable"] else "x",
                    ms=4,
                    color=c,
                    mfc=c if d["recoverable"] else "none",
                    alpha=0.7,
                )
    for (name, (v, roll)), ls in zip((controllers or {}).items(), ["--", ":", "-."], strict=False):
        ax.plot(v, roll, ls, color="0.3", lw=1.3, label=f"{name} (largest recovered)")
    ax.axhline(45.0, color="tab:red", lw=0.8, ls=":", label="max_roll (episode ends)")
    ax.set_xlabel("target speed (m/s)")
    ax.set_ylabel("initial roll (deg), steer and rates zero")
    ax.set_ylim(0, 47)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("Recoverable within the torque limits (IPOPT, multiple shooting)", fontsize=10)
    return _save(fig, path)


def push_figure(report, path) -> Path:
    """The push ceiling over target speed: the largest survivable push of the ``pushes``
    report (N, for its duration), the bisection's last bracket shaded, every verdict marked
    (dot: survivable and confirmed by the ride; cross: no attempt solved), both sides."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    v = np.asarray(report["speeds"], dtype=np.float64)
    lo, hi = np.asarray(report["bracket_N"], dtype=np.float64).reshape(-1, 2).T
    ax.fill_between(v, 0.0, lo, color="tab:blue", alpha=0.08, lw=0)
    ax.fill_between(v, lo, hi, color="tab:blue", alpha=0.35, lw=0)
    ax.plot(v, lo, "-", color="tab:blue", lw=1.6, label=f"largest push, {report['duration_s']:g} s")
    for s, verdicts in zip(v, report.get("verdicts", []), strict=False):
        for d in verdicts:
            ok = d["survivable"]
            ax.plot(
                s,
                abs(d["force_N"]),
                "o" if ok else "x",
                ms=4,
                color="tab:blue",
                mfc="tab:blue" if ok else "none",
                alpha=0.7,
            )
    ax.set_xlabel("target speed (m/s)")
    ax.set_ylabel("lateral push on the rear frame (N)")
    ax.set_ylim(0, None)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(
        f"Survivable pushes within the torque limits ({report['horizon_s']:g} s to upright)",
        fontsize=10,
    )
    return _save(fig, path)
