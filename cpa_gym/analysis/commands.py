"""The subcommands of ``python -m cpa_gym.analysis`` (``COMMANDS``): each runs one analysis of
a bicycle, prints its tables and writes CSV, JSON (and PNG) into the output directory.
``cpa_gym.analysis.__main__`` holds the parser and dispatches to them.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

__all__ = [
    "COMMANDS",
    "UsageError",
    "cmd_stability",
    "cmd_turns",
    "cmd_passive",
    "cmd_figures",
    "cmd_population",
    "cmd_recoverable",
]


class UsageError(Exception):
    """A command's arguments cannot work for this bicycle: ``main`` reports it as the
    parser's error (usage and message, exit status 2)."""


REPORT_SPEEDS = (50.0, 65.0, 70.0, 100.0)
PUBLISHED_TURNS = ((65.0, 0.380725, 0.199096), (70.0, 0.2928, 0.1299))


def _write_csv(path: Path, rows: list[dict]):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(type(o))


def write_json(path: Path, data: dict):
    """``data`` as JSON at ``path`` (numpy values by ``_json_default``; inf, nan as strings)."""

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return str(x)
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    path.write_text(
        json.dumps(clean(json.loads(json.dumps(data, default=_json_default))), indent=2)
    )


def _fmt_ev(ev) -> str:
    return "  ".join(f"{z.real:+9.4f}{z.imag:+9.4f}j" for z in ev)


def _band_or_none(bike):
    from .linear import self_stable_range

    try:
        return self_stable_range(bike)
    except ValueError:
        return None


# --------------------------------------------------------------------------- commands
def _eigenvalue_tables(bike, out: Path, args, k) -> dict:
    """eigenvalues.csv over the speed grid, and the eigenvalues at ``REPORT_SPEEDS``
    (printed and returned); ``k`` converts rad/s to m/s."""
    from .linear import eigenvalues

    print(f"\n{'chi_dot':>8} {'v (m/s)':>8}  eigenvalues (1/s)")
    grid = np.linspace(0.0, args.chi_max, int(args.n_speeds))
    rows = []
    for c in grid:
        ev = eigenvalues(bike, c)
        row = {"chi_dot": c, "speed": c * k}
        for i, z in enumerate(ev):
            row[f"re{i}"], row[f"im{i}"] = z.real, z.imag
        rows.append(row)
    _write_csv(out / "eigenvalues.csv", rows)
    report = {}
    for c in REPORT_SPEEDS:
        ev = eigenvalues(bike, c)
        report[str(c)] = [[z.real, z.imag] for z in ev]
        print(f"{c:8.1f} {c * k:8.3f}  {_fmt_ev(ev)}")
    return report


def cmd_stability(bike, out: Path, args) -> dict:
    """Eigenvalues, self-stable range, controllability and LQR: tables and figures in ``out``."""
    from .figures import controllability_figure, eigenvalue_figure

    k = bike.params.R + bike.params.r
    band = _print_self_stable_range(bike, k)
    report = _eigenvalue_tables(bike, out, args, k)
    sw, limit = _controllability_tables(bike, out, args, k)
    gains = _lqr_gain_table(bike)
    data = {
        "steer_axis": bike.steer_axis,
        "params": bike.params.to_dict(),
        "self_stable_range_rad_s": list(band) if band else None,
        "self_stable_range_m_s": [b * k for b in band] if band else None,
        "eigenvalues": report,
        "steer_controllability_limit_rad_s": limit,
        "steer_controllability_limit_m_s": limit * k,
        "torque_bound": args.torque_bound,
        "lqr_gains": gains,
    }
    write_json(out / "stability.json", data)
    eigenvalue_figure(bike, out / "eigenvalues.png", chi_max=min(args.chi_max, 150.0), band=band)
    controllability_figure(
        bike, sw, limit, out / "controllability.png", torque_bound=args.torque_bound, band=band
    )
    return data


def _print_self_stable_range(bike, k):
    """The self-stable range (weave, capsize) in rad/s, printed (also in m/s), or None."""
    from .linear import self_stable_range

    try:
        weave, capsize = self_stable_range(bike)
        band = (weave, capsize)
        print(
            f"self-stable range: {weave:.6f} < chi_dot < {capsize:.6f} rad/s  "
            f"({weave * k:.4f} < v < {capsize * k:.4f} m/s)"
        )
    except ValueError as e:
        band = None
        print(f"self-stable range: none ({e})")
    return band


def _controllability_tables(bike, out: Path, args, k):
    """The steer-only balancing limit (printed) and controllability.csv over the speed grid:
    (the sweep, the limit in rad/s)."""
    from .control import controllability_sweep, steer_controllability_limit

    limit = steer_controllability_limit(bike, torque_bound=args.torque_bound)
    print(
        f"\nsteer-only balancing limit: {limit:.4f} rad/s ({limit * k:.4f} m/s): below it the "
        f"minimum-energy stabilising\n  steer torque to recover a 5 deg lean peaks above "
        f"{args.torque_bound:g} N m (see cpa_gym.analysis.control)"
    )
    sw_speeds = np.linspace(0.0, args.chi_max, 151)
    sw = controllability_sweep(bike, sw_speeds, progress=not args.quiet)
    srows = [
        {
            "chi_dot": c,
            "kalman_rank": r,
            "cond": cd,
            "n_unstable": nu,
            "pbh_min": pb,
            "modal_min": mm,
            "min_torque": mt,
            "min_torque_peak_steer": ms,
        }
        for c, r, cd, nu, pb, mm, mt, ms in zip(
            sw.chi_dot,
            sw.kalman_rank,
            sw.cond,
            sw.n_unstable,
            sw.pbh_min,
            sw.modal_min,
            sw.min_torque,
            sw.min_torque_steer,
            strict=False,
        )
    ]
    _write_csv(out / "controllability.csv", srows)
    print(
        f"Kalman rank 4 at {int(np.sum(sw.kalman_rank == 4))}/{sw.chi_dot.size} sweep speeds;"
        f" min modal controllability of unstable modes {np.nanmin(sw.modal_min):.2e}"
    )
    return sw, limit


def _lqr_gain_table(bike) -> dict:
    """LQR gains at five speeds, printed; speed (str) -> the gain's entries."""
    from .control import lqr_gain

    gains = {}
    print(f"\n{'chi_dot':>8}  LQR gain K (T_s = -K x, x = alpha, psi, alpha_dot, psi_dot)")
    for c in (10.0, 30.0, 50.0, 65.0, 100.0):
        K = lqr_gain(bike, c)
        gains[str(c)] = K.ravel().tolist()
        print(f"{c:8.1f}  " + "  ".join(f"{v:+10.4f}" for v in K.ravel()))
    return gains


def cmd_turns(bike, out: Path, args) -> dict:
    """Steady turns and their stability: tables and figures in ``out``."""
    from .figures import turns_figure
    from .turns import linearize_turn

    branch = _turn_branch(bike, args)
    _write_csv(out / "steady_turns.csv", _turn_rows(bike, branch))
    checks = _published_turns(bike)
    L = linearize_turn(bike, 65.0)
    print(
        f"turn at 65 rad/s: eigenvalues {_fmt_ev(L.eigenvalues)}; neutral "
        f"{abs(L.neutral_eigenvalue):.1e} along the chi_dot family "
        f"(|A d|/|A| = {L.family_residual:.1e}); stable: {L.stable}"
    )
    data = {
        "steer_axis": bike.steer_axis,
        "branch": branch.as_dict(),
        "published": checks,
        "turn65": {
            "eigenvalues": L.eigenvalues,
            "family_direction": L.family_direction,
            "stable": L.stable,
        },
    }
    write_json(out / "steady_turns.json", data)
    turns_figure(
        bike,
        branch,
        out / "steady_turns.png",
        published=PUBLISHED_TURNS if bike.steer_axis == "appendix" else None,
        band=_band_or_none(bike),
    )
    return data


def _turn_branch(bike, args):
    """The steady-turn branch over ``--turn-range``: continued up and down from
    ``--turn-start``, joined in increasing speed (a ``TurnBranch``)."""
    from .turns import TurnBranch, steady_turn, steady_turn_branch

    lo, hi = args.turn_range
    up = np.arange(args.turn_start, hi + 1e-9, args.turn_step)
    down = np.arange(args.turn_start, lo - 1e-9, -args.turn_step)
    g = steady_turn(bike, args.turn_start)
    b_up = steady_turn_branch(bike, up, g, progress=not args.quiet)
    b_dn = steady_turn_branch(bike, down, g, progress=not args.quiet)
    # both continuations start at turn_start; join them in increasing speed
    branch = TurnBranch(
        **{
            f: np.r_[getattr(b_dn, f)[::-1], getattr(b_up, f)[1:]]
            for f in (
                "chi_dot",
                "alpha0",
                "psi0",
                "speed",
                "yaw_rate",
                "radius",
                "converged",
                "trivial",
            )
        }
    )
    return branch


def _turn_rows(bike, branch) -> list[dict]:
    """The rows of steady_turns.csv, with the transverse stability of each converged turn
    (printed every 5 rad/s)."""
    from .turns import linearize_turn

    rows = []
    print(f"{'chi_dot':>8} {'alpha0':>12} {'psi0':>12} {'radius m':>9}  transverse eigenvalues")
    for i, c in enumerate(branch.chi_dot):
        row = {
            "chi_dot": c,
            "alpha0": branch.alpha0[i],
            "psi0": branch.psi0[i],
            "speed": branch.speed[i],
            "yaw_rate": branch.yaw_rate[i],
            "radius": branch.radius[i],
            "trivial": bool(branch.trivial[i]),
        }
        if branch.converged[i] and not branch.trivial[i]:
            L = linearize_turn(bike, c, (branch.alpha0[i], branch.psi0[i]))
            row["max_re_transverse"] = float(np.max(L.transverse_eigenvalues.real))
            row["stable"] = L.stable
            if abs(c - round(c / 5) * 5) < 1e-9:
                print(
                    f"{c:8.2f} {branch.alpha0[i]:12.8f} {branch.psi0[i]:12.8f} "
                    f"{branch.radius[i]:9.3f}  {_fmt_ev(L.transverse_eigenvalues)}"
                )
        else:
            row["max_re_transverse"], row["stable"] = float("nan"), None
        rows.append(row)
    return rows


def _published_turns(bike) -> dict:
    """The turns at the thesis's published speeds, printed beside its values."""
    from .turns import steady_turn

    checks = {}
    for c, a_pub, p_pub in PUBLISHED_TURNS:
        a0, p0 = steady_turn(bike, c)
        checks[str(c)] = {"alpha0": a0, "psi0": p0, "published": [a_pub, p_pub]}
        print(
            f"chi0 = {c:g}: (alpha0, psi0) = ({a0:.8f}, {p0:.8f});  thesis (appendix "
            f"variant): ({a_pub}, {p_pub})"
        )
    return checks


def cmd_passive(bike, out: Path, args) -> dict:
    """Zero-torque Monte Carlo over speed: tables and a figure in ``out``."""
    from .figures import passive_figure
    from .passive import passive_monte_carlo

    lo, hi = args.passive_range
    speeds = np.arange(lo, hi + 1e-9, args.passive_step)
    res = passive_monte_carlo(
        bike,
        speeds,
        n_runs=args.runs,
        roll_amplitude=math.radians(args.roll),
        steer_amplitude=math.radians(args.steer),
        t_end=args.t_end,
        seed=args.seed,
        progress=not args.quiet,
    )
    rows = res.summary_rows()
    _write_csv(out / "passive.csv", rows)
    print(
        f"{'chi_dot':>8} {'maxRe':>8} {'survive':>8} {'decayed':>8} {'t_cap':>7} "
        f"{'final amp':>9} {'growth':>8}"
    )
    for r in rows:
        print(
            f"{r['chi_dot']:8.1f} {r['max_real_part']:8.4f} {r['survival']:8.3f} "
            f"{r['decay_fraction']:8.3f} {r['median_capsize_time']:7.2f} "
            f"{r['median_final_amplitude']:9.4f} {r['median_growth_rate']:8.4f}"
        )
    data = res.as_dict()
    data["steer_axis"] = bike.steer_axis
    write_json(out / "passive.json", data)
    passive_figure(bike, res, out / "passive_survival.png", band=_band_or_none(bike))
    return data


def cmd_figures(bike, out: Path, args) -> dict:
    """Every analysis and the chapter-5 figures."""
    from .figures import chapter5_figures, chapter5_runs

    paths = []
    print("stability ...")
    cmd_stability(bike, out, args)
    paths += [out / "eigenvalues.png", out / "controllability.png"]
    print("\nsteady turns ...")
    cmd_turns(bike, out, args)
    paths.append(out / "steady_turns.png")
    print("\npassive Monte Carlo ...")
    cmd_passive(bike, out, args)
    paths.append(out / "passive_survival.png")
    runs = chapter5_runs(bike)
    rows = []
    for c, r in runs.items():
        amp = (
            float(np.max(np.abs(r.alpha[r.t > r.t[-1] - 3.0])))
            if r.reason == "time_limit"
            else float("nan")
        )
        rows.append(
            {"chi_dot": c, "reason": r.reason, "t_end": r.t_end, "final_roll_amplitude": amp}
        )
        print(
            f"chapter 5 run at {c:g} rad/s: {r.reason} at t = {r.t_end:.3f} s, "
            f"roll amplitude over the last 3 s {amp:.4f} rad"
        )
    _write_csv(out / "chapter5_runs.csv", rows)
    paths += chapter5_figures(bike, out, runs)
    print("\nwrote:\n" + "\n".join(f"  {p}" for p in paths))
    return {"figures": [str(p) for p in paths]}


def cmd_population(bike, out: Path, args) -> dict:
    """Characteristic speeds of a population of drawn bicycles: tables and a figure in ``out``."""
    import time

    from .population import population, population_figure

    if args.seed < 0:
        raise UsageError(f"argument --seed: must be non-negative, got {args.seed}")
    t0 = time.perf_counter()
    try:
        res = population(
            args.n,
            args.spread,
            args.seed,
            base=bike.params,
            fields=args.fields,
            steer_axis=bike.steer_axis,
            torque_bound=args.torque_bound,
            progress=not args.quiet,
        )
    except ValueError as e:  # the spread cannot produce a valid bicycle from this base
        raise UsageError(f"argument --spread: {e}") from None
    elapsed = time.perf_counter() - t0
    summary = res.summary()
    print(
        f"{res.n} bicycles, every field of {', '.join(res.fields)}\n  scaled by "
        f"U[1 - {res.spread:g}, 1 + {res.spread:g}] (seed {res.seed}); "
        f"steer-only limit at {res.torque_bound:g} N m\n"
    )
    print(res.table())
    print(
        f"\nnever self-stable (below 300 rad/s): {summary['never_self_stable_fraction']:.1%}"
        f"; capsize above 300 rad/s: {summary['capsize_above_300_rad_s_fraction']:.1%}; "
        f"steer-only limit undefined: {summary['steer_limit_undefined_fraction']:.1%}"
    )
    mid = summary["stable_at_nominal_mid_band"]
    print(
        f"self-stable at the nominal band's centre ({mid['speed']:.3f} m/s): "
        f"{mid['fraction']:.1%}; weave speed below the steer-only limit: "
        f"{summary['weave_below_steer_limit_fraction']:.1%}"
    )
    print(f"({elapsed:.1f} s)")
    summary["seconds"] = elapsed
    rows = res.rows()
    _write_csv(out / "population.csv", rows)
    write_json(
        out / "population.json",
        {
            **summary,
            "bicycles": [
                {**r, "params": p.to_dict()} for r, p in zip(rows, res.params, strict=False)
            ],
        },
    )
    population_figure(res, out / "population.png")
    return summary


def cmd_recoverable(bike, out: Path, args) -> dict:
    """Largest recoverable initial roll per speed (``recoverable``), as JSON."""
    from .figures import recoverable_figure
    from .recoverable import max_recoverable_roll

    path = Path(args.json) if args.json else out / "recoverable.json"
    report = {
        "speeds": [],
        "horizon_s": args.horizon,
        "params": bike.params.to_dict(),
        "steer_axis": bike.steer_axis,
        "roll_tolerance_deg": args.roll_tol,
        "friction": args.friction,
        "max_initial_roll_deg": [],
        "bracket_deg": [],
        "mirror_agrees": [],
        "verdicts": [],
    }
    for v in args.speeds:
        res = max_recoverable_roll(
            bike.params,
            bike.steer_axis,
            v,
            args.horizon,
            math.radians(args.roll_tol),
            friction=args.friction,
        )
        report["speeds"].append(v)
        report["max_initial_roll_deg"].append(math.degrees(res["alpha_star"]))
        report["bracket_deg"].append([math.degrees(b) for b in res["bracket"]])
        report["mirror_agrees"].append(res["mirror_agrees"])
        report["verdicts"].append(res["verdicts"])
        lo, hi = report["bracket_deg"][-1]
        print(
            f"v = {v:g} m/s: alpha* = {lo:.2f} deg (not recoverable from {hi:.2f}; "
            f"negative roll {'agrees' if res['mirror_agrees'] else 'DISAGREES'})",
            flush=True,
        )
        write_json(path, report)  # after every speed: a stopped run keeps what it had
    print(f"figure: {recoverable_figure([report], path.with_suffix('.png'))}")
    return report


COMMANDS = {
    "stability": cmd_stability,
    "turns": cmd_turns,
    "passive": cmd_passive,
    "figures": cmd_figures,
    "population": cmd_population,
    "recoverable": cmd_recoverable,
}
