"""The controllers beside the ceiling: from an initial roll alone (steer and rates zero, at
the target speed), which rolls does each controller bring into the recovery box of
``cpa_gym.analysis.recoverable`` (``in_recovery_box``) at the horizon without the episode
ending, against alpha*(v) of ``python -m cpa_gym.analysis recoverable``.

A controller's recovery is a torque history within the limits, so no controller may
recover a roll the optimiser called unrecoverable: a controller above the ceiling means a
false "not recoverable" verdict (or a bug in one of the two), and the command says so.

``python -m cpa_gym_agents ceiling REPORT.json [--policy lqr agents/pretrained/full-range mpc ...]
[--step 0.25] [--bisect mpc] [--json OUT] [--figure PNG [--also REPORT ...]]`` prints, per speed,
alpha*, each controller's largest recovered roll (on a grid of ``--step`` degrees, or by bisection
for the slow ones) and the gap."""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from cpa_gym.analysis.recoverable import in_recovery_box

from ..policies.registry import make_policy, policy_name
from ..task_ids import CEILING_ENV_ID
from ..tasks import make_vec_env, task_info

__all__ = [
    "recovered_at_horizon",
    "in_box_at_horizon",
    "largest_recovered_roll",
    "bisect_recovered_roll",
    "ceiling_rows",
]


def recovered_at_horizon(
    policy, speed: float, rolls_deg, horizon: float, env_id: str = CEILING_ENV_ID, env_kwargs=None
) -> np.ndarray:
    """For each initial roll (degrees), whether ``policy`` ridden from it (steer and rates
    zero, rear-wheel rate target / (R + r)) is in the recovery box at ``horizon`` seconds
    with no termination before."""
    rolls = np.radians(np.asarray(rolls_deg, dtype=np.float64))
    n = len(rolls)
    kw = dict(getattr(policy, "env_kwargs", None) or {}, **(env_kwargs or {}))
    venv = make_vec_env(env_id, n, kw)
    task = task_info(venv)
    rim = task.rim
    steps = int(round(horizon / task.dt))
    obs, info = venv.reset(
        seed=list(range(n)),
        options={
            "alpha": rolls,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "chi_dot": speed / rim,
            "target_speed": speed,
        },
    )
    ok = in_box_at_horizon(policy, venv, obs, steps, speed)
    venv.close()
    return ok


def in_box_at_horizon(policy, venv, obs, steps: int, target) -> np.ndarray:
    """Ride ``policy`` ``steps`` control steps in the vector env ``venv`` from its
    observations ``obs`` just after reset: per env, whether it is in the recovery box at
    target speed(s) ``target`` at the end with no termination before."""
    n = len(obs)
    policy.reset(n)
    alive = np.ones(n, bool)
    for t in range(steps):
        act = np.asarray(policy.act(obs, episode_start=np.full(n, t == 0)), np.float32)
        obs, _, term, trunc, info = venv.step(act)
        alive &= ~(np.asarray(term) | np.asarray(trunc))
    return alive & in_recovery_box(info["state"], info["speed"], target)


def largest_recovered_roll(policy, speed, horizon, step_deg=0.25, max_deg=45.0, **kw):
    """(largest roll of the grid 0, step, ... < max_deg recovered with every smaller one,
    largest recovered at all), degrees."""
    grid = np.arange(0.0, max_deg, step_deg)
    ok = recovered_at_horizon(policy, speed, grid, horizon, **kw)
    first_fail = np.flatnonzero(~ok)
    below = (
        grid[first_fail[0] - 1]
        if len(first_fail) and first_fail[0] > 0
        else (grid[-1] if not len(first_fail) else float("nan"))
    )
    return float(below), float(grid[ok].max()) if ok.any() else float("nan")


def bisect_recovered_roll(policy, speed, horizon, tol_deg=0.5, max_deg=45.0, **kw):
    """(largest recovered roll, smallest not recovered), degrees, by bisection on
    [0, max_deg]: for controllers too slow for a grid (``mpc``). It assumes the recovered
    rolls form an interval from zero; the grid of ``largest_recovered_roll`` does not."""
    lo, hi = 0.0, float(max_deg)
    while hi - lo > tol_deg:
        mid = 0.5 * (lo + hi)
        if recovered_at_horizon(policy, speed, [mid], horizon, **kw)[0]:
            lo = mid
        else:
            hi = mid
    return lo, hi


def ceiling_rows(report: dict, policies: dict, step_deg=0.25, bisect=()) -> list[dict]:
    """One row per speed of a ``recoverable`` report: alpha*, the first unrecoverable roll,
    and each policy's (largest recovered roll with every smaller one, largest recovered at
    all); for the names in ``bisect`` (bisection to ``step_deg``): (largest recovered,
    smallest not recovered)."""
    rows = []
    for v, (lo, hi) in zip(report["speeds"], report["bracket_deg"], strict=False):
        row = {"speed": v, "alpha_star": lo, "not_recoverable_from": hi}
        for name, pol in policies.items():
            row[name] = (
                bisect_recovered_roll(pol, v, report["horizon_s"], step_deg)
                if name in bisect
                else largest_recovered_roll(pol, v, report["horizon_s"], step_deg)
            )
        rows.append(row)
    return rows


def _table(rows, names) -> str:
    head = "| speed (m/s) | alpha* (deg) | " + " | ".join(f"{n} (deg), gap" for n in names) + " |"
    lines = [head, "|" + "---|" * (2 + len(names))]
    for r in rows:
        cells = [
            f"{r[n][0]:.2f}, {r['alpha_star'] - r[n][0]:+.2f}"
            if np.isfinite(r[n][0])
            else "none (not even 0)"
            for n in names
        ]
        lines.append(f"| {r['speed']:g} | {r['alpha_star']:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents ceiling", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("report", help="JSON of python -m cpa_gym.analysis recoverable")
    p.add_argument(
        "--also",
        nargs="*",
        default=[],
        metavar="REPORT",
        help="more reports (other horizons) to draw in the figure",
    )
    p.add_argument("--policy", nargs="+", default=["lqr", "agents/pretrained/full-range"])
    p.add_argument("--step", type=float, default=0.25, help="roll grid, deg (default 0.25)")
    p.add_argument(
        "--bisect",
        nargs="*",
        default=["mpc"],
        metavar="NAME",
        help="policies measured by bisection instead of the grid (default: mpc)",
    )
    p.add_argument("--json", metavar="OUT", help="write the rows as JSON")
    p.add_argument(
        "--figure",
        metavar="PNG",
        help="the recoverable region with the controllers' largest recovered rolls",
    )
    p.add_argument("--env", default=CEILING_ENV_ID)
    return p


def _write_json(a, report, rows) -> None:
    with open(a.json, "w") as f:
        json.dump(
            {
                "report": a.report,
                "horizon_s": report["horizon_s"],
                "step_deg": a.step,
                "bisect": a.bisect,
                "rows": rows,
            },
            f,
            indent=1,
        )


def _draw_figure(a, report, rows, policies) -> None:
    """The recoverable region of ``report`` (and of ``--also``) with the controllers' rolls."""
    from cpa_gym.analysis.figures import recoverable_figure

    ctl = {n: ([r["speed"] for r in rows], [r[n][0] for r in rows]) for n in policies}
    others = []
    for path in a.also:
        with open(path) as f:
            others.append(json.load(f))
    print(f"figure: {recoverable_figure([report, *others], a.figure, ctl)}")


def _above_the_ceiling(rows, policies, bisected):
    """(speed, policy, roll) wherever a policy recovered a roll the report calls unrecoverable."""

    def top(r, n):  # the largest roll the policy was seen to recover
        return r[n][0] if n in bisected else r[n][1]

    return [
        (r["speed"], n, top(r, n))
        for r in rows
        for n in policies
        if math.isfinite(top(r, n)) and top(r, n) >= r["not_recoverable_from"]
    ]


def main(argv=None) -> int:
    """The command line; exit status 1 if a controller recovered a roll the report calls
    unrecoverable."""
    a = _parser().parse_args(argv)
    with open(a.report) as f:
        report = json.load(f)
    probe = make_vec_env(a.env, 1, {})
    policies = {}
    for spec in a.policy:  # two shipped folders may end alike (full-range, distilled/full-range)
        pol = make_policy(spec, probe)
        policies[policy_name(spec, pol, policies)] = pol
    probe.close()
    rows = ceiling_rows(report, policies, a.step, a.bisect)
    print(
        f"horizon {report['horizon_s']:g} s; largest initial roll recovered with every "
        f"smaller one on a {a.step:g} deg grid (by bisection for {', '.join(a.bisect)}), "
        "and its gap to alpha*"
    )
    print(_table(rows, list(policies)))
    if a.json:
        _write_json(a, report, rows)
    if a.figure:
        _draw_figure(a, report, rows, policies)
    bad = _above_the_ceiling(rows, policies, a.bisect)
    for v, n, roll in bad:
        print(f"ABOVE THE CEILING: {n} recovers {roll:.2f} deg at {v:g} m/s", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
