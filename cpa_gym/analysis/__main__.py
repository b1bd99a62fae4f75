"""Command line of the analyses: ``python -m cpa_gym.analysis COMMAND``, one of stability,
turns, passive, figures, population, recoverable.

Prints tables and writes CSV, JSON (and PNG for ``figures``, ``stability``, ``population``
and ``recoverable``) into ``--out`` (``recoverable``: beside ``--json`` if given).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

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


def _write_json(path: Path, data: dict):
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
    from .control import controllability_sweep, lqr_gain, steer_controllability_limit
    from .figures import controllability_figure, eigenvalue_figure
    from .linear import self_stable_range

    k = bike.params.R + bike.params.r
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
    report = _eigenvalue_tables(bike, out, args, k)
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
    gains = {}
    print(f"\n{'chi_dot':>8}  LQR gain K (T_s = -K x, x = alpha, psi, alpha_dot, psi_dot)")
    for c in (10.0, 30.0, 50.0, 65.0, 100.0):
        K = lqr_gain(bike, c)
        gains[str(c)] = K.ravel().tolist()
        print(f"{c:8.1f}  " + "  ".join(f"{v:+10.4f}" for v in K.ravel()))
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
    _write_json(out / "stability.json", data)
    eigenvalue_figure(bike, out / "eigenvalues.png", chi_max=min(args.chi_max, 150.0), band=band)
    controllability_figure(
        bike, sw, limit, out / "controllability.png", torque_bound=args.torque_bound, band=band
    )
    return data


def cmd_turns(bike, out: Path, args) -> dict:
    """Steady turns and their stability: tables and figures in ``out``."""
    from .figures import turns_figure
    from .turns import TurnBranch, linearize_turn, steady_turn, steady_turn_branch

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
    _write_csv(out / "steady_turns.csv", rows)
    checks = {}
    for c, a_pub, p_pub in PUBLISHED_TURNS:
        a0, p0 = steady_turn(bike, c)
        checks[str(c)] = {"alpha0": a0, "psi0": p0, "published": [a_pub, p_pub]}
        print(
            f"chi0 = {c:g}: (alpha0, psi0) = ({a0:.8f}, {p0:.8f});  thesis (appendix "
            f"variant): ({a_pub}, {p_pub})"
        )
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
    _write_json(out / "steady_turns.json", data)
    turns_figure(
        bike,
        branch,
        out / "steady_turns.png",
        published=PUBLISHED_TURNS if bike.steer_axis == "appendix" else None,
        band=_band_or_none(bike),
    )
    return data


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
    _write_json(out / "passive.json", data)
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
        build_parser().error(f"argument --seed: must be non-negative, got {args.seed}")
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
        build_parser().error(f"argument --spread: {e}")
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
    _write_json(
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
        "max_initial_roll_deg": [],
        "bracket_deg": [],
        "mirror_agrees": [],
        "verdicts": [],
    }
    for v in args.speeds:
        res = max_recoverable_roll(
            bike.params, bike.steer_axis, v, args.horizon, math.radians(args.roll_tol)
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
        _write_json(path, report)  # after every speed: a stopped run keeps what it had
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


def _range(s):
    try:
        a, b = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI, got {s!r}") from None
    if not (0 <= a < b):
        raise argparse.ArgumentTypeError(f"need 0 <= LO < HI, got {s!r}")
    return a, b


def _positive(typ):
    def f(s):
        try:
            v = typ(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {s!r}")
        return v

    return f


def _spread(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {s!r}")
    return v


def _fields(s):
    from ..params import BicycleParameters

    names = tuple(n.strip() for n in s.split(",") if n.strip())
    known = [n for n, _ in BicycleParameters.SAMPLE_LAYOUT]
    unknown = [n for n in names if n not in known]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown field(s) {', '.join(unknown) or s!r}; known: {', '.join(known)}"
        )
    return names


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m cpa_gym.analysis``."""
    p = argparse.ArgumentParser(
        prog="python -m cpa_gym.analysis", description="Stability analysis of the CPA bicycle."
    )
    p.add_argument(
        "command",
        choices=sorted(COMMANDS),
        help="stability: eigenvalues, self-stable range, controllability, LQR; "
        "turns: steady turns over speed; passive: zero-torque Monte Carlo; "
        "figures: all of them plus the chapter-5 runs, as PNG; "
        "population: weave, capsize and steer-only speeds of random "
        "bicycles; recoverable: largest initial roll from which IPOPT "
        "finds a recovery within the env's limits (needs casadi)",
    )
    p.add_argument("--params", metavar="FILE", help="BicycleParameters JSON (default: thesis)")
    p.add_argument("--steer-axis", choices=("consistent", "appendix"), default="consistent")
    p.add_argument("--out", default="out/analysis", help="output directory (default %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    g = p.add_argument_group("stability")
    g.add_argument(
        "--chi-max",
        type=_positive(float),
        default=150.0,
        help="top of the eigenvalue sweep, rad/s (default %(default)s)",
    )
    g.add_argument("--n-speeds", type=_positive(int), default=601)
    g.add_argument(
        "--torque-bound",
        type=_positive(float),
        default=1.0,
        help="steer torque bound of the balancing limit, N m (default %(default)s)",
    )
    g = p.add_argument_group("turns")
    g.add_argument(
        "--turn-start",
        type=_positive(float),
        default=65.0,
        help="speed where continuation starts from the guess (0.5, 0.5)",
    )
    g.add_argument("--turn-range", type=_range, default=(20.0, 100.0), metavar="LO,HI")
    g.add_argument("--turn-step", type=_positive(float), default=0.5)
    g = p.add_argument_group("passive")
    g.add_argument("--passive-range", type=_range, default=(40.0, 120.0), metavar="LO,HI")
    g.add_argument("--passive-step", type=_positive(float), default=2.5)
    g.add_argument("--runs", type=_positive(int), default=200, help="runs per speed")
    g.add_argument(
        "--roll", type=_positive(float), default=2.0, help="max |alpha0| of the perturbations, deg"
    )
    g.add_argument(
        "--steer", type=_positive(float), default=2.0, help="max |psi0| of the perturbations, deg"
    )
    g.add_argument("--t-end", type=_positive(float), default=10.0, help="run length, s")
    g.add_argument("--seed", type=int, default=0, help="random seed (passive, population)")
    g = p.add_argument_group("population")
    g.add_argument(
        "--spread",
        type=_spread,
        default=0.2,
        help="relative spread of every sampled field, in [0, 1) (default "
        "%(default)s); --params gives the base bicycle",
    )
    g.add_argument(
        "-n",
        "--bicycles",
        dest="n",
        type=_positive(int),
        default=200,
        help="number of bicycles (default %(default)s)",
    )
    g.add_argument(
        "--fields",
        type=_fields,
        default=None,
        metavar="F1,F2,...",
        help="fields to sample (default: BicycleParameters.SAMPLE_FIELDS)",
    )
    g = p.add_argument_group("recoverable")
    g.add_argument(
        "--speeds",
        type=_positive(float),
        nargs="+",
        metavar="V",
        default=[0.56, 0.8, 1.2, 1.8, 2.45],
        help="target speeds, m/s",
    )
    g.add_argument(
        "--horizon",
        type=_positive(float),
        default=3.0,
        help="seconds to reach upright straight running (default %(default)s)",
    )
    g.add_argument(
        "--roll-tol",
        type=_positive(float),
        default=0.5,
        help="bisection tolerance on the initial roll, deg (default %(default)s)",
    )
    g.add_argument("--json", metavar="OUT", help="JSON report (default OUT/recoverable.json)")
    return p


def main(argv=None) -> int:
    """The command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from ..model.bicycle import CPABicycle
    from ..params import BicycleParameters

    params = None
    if args.params is not None:
        path = Path(args.params)
        if not path.is_file():
            parser.error(f"--params: no such file: {args.params}")
        try:
            params = BicycleParameters.load_json(path)
        except Exception as e:  # noqa: BLE001 -- report any parse/validation error cleanly
            parser.error(f"--params: cannot load {args.params}: {e}")
    bike = CPABicycle(params, steer_axis=args.steer_axis)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        parser.error(f"--out: cannot create {args.out}: {e}")
    print(f"CPA bicycle, {args.steer_axis} steering axis; output in {out}\n")
    COMMANDS[args.command](bike, out, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
