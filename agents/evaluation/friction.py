"""What the road must supply: each controller's friction demand, and its rates on real roads.

    python -m cpa_gym_agents friction [--policies SPEC ...] [--episodes N] [--seed S]
        [--speeds V ...] [--frictions MU ...] [--starts SET ...] [--json OUT]
        [--markdown OUT] [--figure PNG]
    python -m cpa_gym_agents friction --from-json REPORT [--markdown OUT]

For every policy (a shipped policy's folder or a baseline name: ``lqr``, ``mpc``, ...), on
the task it was trained on (baselines: ``CPABicycleFullRange-v1``), from each start set of
the evaluation (``START_SETS``: +-3 deg, +-20 deg, and 45 deg turns either way) at each grid
speed its task's range holds: the friction demand (``info["friction_demand"]``, each wheel's
|horizontal force| / normal force) on the infinitely grippy road, per episode its largest
value and its 99th percentile over the steps (worse wheel), summarised over the episodes;
and the balanced rate on that road and on each road of ``--frictions`` (the task keyword
``friction``), on the same starts (episode k of a cell is seeded ``seed + k`` plus the
speed's offset, as ``rollouts.episodes`` does it). The path policy (``--path``) gives its
demand per course and speed on ``CPABicyclePath-v0``, and its finished share per road.

``--figure`` draws the demand over time of one recovery at 0.56 m/s (the first policy, from
+20 deg) and one slalom at 3.5 m/s (the path policy).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from cpa_gym.envs import PATH_ENV_ID

from ..ceilings.states import FULL_RANGE_SPEEDS
from ..cli import prog
from ..policies.loading import PRETRAINED_DIR
from ..policies.registry import BASELINES, make_policy, policy_name, policy_task
from ..rollouts.episodes import evaluate, policy_env_kwargs
from ..rollouts.paths import evaluate_paths
from ..rundir import atomic_write
from ..task_ids import CEILING_ENV_ID
from ..tasks import make_env, task_info

__all__ = ["START_SETS", "friction_report", "main"]

#: The evaluation's starts: (env keywords, reset options) of each set; a turn is the
#: -v1 task's commanded heading 45 degrees either way from a +-3 degree start.
START_SETS = {
    "+-3 deg": ({"init_roll": math.radians(3.0)}, [None]),
    "+-20 deg": ({"init_roll": math.radians(20.0)}, [None]),
    "45 deg turns": (
        {"init_roll": math.radians(3.0)},
        [{"target_heading": math.radians(45.0)}, {"target_heading": math.radians(-45.0)}],
    ),
}
#: The policies of the default report: the shipped balance policies and the baselines.
DEFAULT_POLICIES = tuple(str(PRETRAINED_DIR / n) for n in ("full-range", "robust", "ppo")) + (
    "lqr",
)
PATH_COURSES = ("straight", "circle", "lane-change", "slalom")
PATH_SPEEDS = (0.56, 1.2, 2.45, 3.5)
#: The roads besides the infinitely grippy one: dry asphalt, wet asphalt.
DEFAULT_FRICTIONS = (0.8, 0.5)


def _demand_summary(results: list[dict]) -> dict:
    """The demand of a cell's episodes: the median and the largest over the episodes of each
    episode's largest demand (worse wheel), and the median of its 99th percentile."""
    peak = np.array([max(r["max_friction_demand"]) for r in results])
    p99 = np.array([max(r["p99_friction_demand"]) for r in results])
    return {
        "max_median": float(np.median(peak)),
        "max_max": float(np.max(peak)),
        "p99_median": float(np.median(p99)),
    }


def _road_policies(spec, task_id, policy, frictions) -> dict:
    """{mu: the controller that rides the road of coefficient mu (None: the grippy one)}: a
    baseline built for each road's task (``mpc`` and ``mpc-rt`` keep its friction cones), a
    trained policy as it is."""
    if spec not in BASELINES:
        return dict.fromkeys((None, *frictions), policy)
    out = {None: policy}
    for mu in frictions:
        out[mu] = make_policy(spec, make_env(task_id, {"friction": mu}))
    return out


def _cell(policies, task_id, kw, options, speed, episodes, seed, frictions) -> dict:
    """One (policy per road, start set, speed): demand on the grippy road, balanced rate per
    road."""
    row: dict = {"speed": speed, "episodes": 0, "balanced": {}, "reasons": {}}
    for mu in (None, *frictions):
        policy = policies[mu]
        results = []
        for j, opt in enumerate(options):
            n = episodes // len(options) + (1 if j < episodes % len(options) else 0)
            results += evaluate(
                policy,
                n,
                seed + j * 100_000,
                {**kw, "friction": mu},
                [speed],
                env_id=task_id,
                options=opt,
            )
        key = "inf" if mu is None else f"{mu:g}"
        row["balanced"][key] = float(np.mean([r["success"] for r in results]))
        row["reasons"][key] = dict(Counter(r["reason"] for r in results))
        if mu is None:
            row["episodes"] = len(results)
            row["demand"] = _demand_summary(results)
    return row


def friction_report(specs, episodes, seed, speeds, frictions, starts=None, log=print) -> dict:
    """The report of ``main`` for the balance policies ``specs`` (on the ``START_SETS``
    named in ``starts``, default all)."""
    out: dict = {"seed": seed, "episodes": episodes, "frictions": list(frictions), "policies": {}}
    taken: set = set()
    for spec in specs:
        task_id = policy_task([spec]) or CEILING_ENV_ID
        env = make_env(task_id)
        task, policy = task_info(env), make_policy(spec, env)
        road_policies = _road_policies(spec, task_id, policy, frictions)
        name = policy_name(spec, policy, taken)
        if spec not in BASELINES and name == getattr(policy, "name", None):
            name = str(spec)  # a run of one's own: by its folder, not its algorithm
        taken.add(name)
        lo, hi = task.target_speeds
        grid = [v for v in speeds if lo - 1e-9 <= v <= hi + 1e-9]
        rows: dict = {}
        for start, (kw, options) in START_SETS.items():
            if starts is not None and start not in starts:
                continue
            if "target_heading" in (options[0] or {}) and not task.heading_task:
                continue
            rows[start] = []
            for v in grid:
                c = _cell(road_policies, task_id, kw, options, v, episodes, seed, frictions)
                rows[start].append(c)
                d = c["demand"]
                log(
                    f"{name:<12} {start:<13} {v:5.2f} m/s: demand max {d['max_median']:.3f} "
                    f"(worst {d['max_max']:.3f}), p99 {d['p99_median']:.3f}; balanced "
                    + " / ".join(f"{k} {100 * b:.0f} %" for k, b in c["balanced"].items())
                )
        out["policies"][name] = {"task": task_id, "starts": rows}
    return out


def path_report(spec, episodes, seed, frictions, log=print) -> dict:
    """Demand and finished share of the path policy ``spec`` per course and speed."""
    policy = make_policy(spec, make_env(PATH_ENV_ID))
    cells: dict = {}
    for mu in (None, *frictions):
        key = "inf" if mu is None else f"{mu:g}"
        res = evaluate_paths(
            policy, PATH_COURSES, PATH_SPEEDS, episodes, seed, {"friction": mu}, demand=True
        )
        for (course, v), r in res.items():
            c = cells.setdefault(f"{course} {v:g}", {"course": course, "speed": v, "finished": {}})
            c["finished"][key] = r.completion
            if mu is None:
                peak = np.max(r.max_friction_demand, axis=1)
                p99 = np.max(r.p99_friction_demand, axis=1)
                c["demand"] = {
                    "max_median": float(np.median(peak)),
                    "max_max": float(np.max(peak)),
                    "p99_median": float(np.median(p99)),
                }
    for c in cells.values():
        d = c["demand"]
        log(
            f"path {c['course']:<12} {c['speed']:4.2f} m/s: demand max {d['max_median']:.3f} "
            f"(worst {d['max_max']:.3f}), p99 {d['p99_median']:.3f}; finished "
            + " / ".join(f"{k} {100 * f:.0f} %" for k, f in c["finished"].items())
        )
    return {"policy": spec, "episodes": episodes, "cells": list(cells.values())}


def _fmt(x: float) -> str:
    return "∞" if x == math.inf else f"{x:.2f}"


def _row(label, speed, d, rates, roads) -> str:
    """One table row: the demand, then the rate on each road."""
    r = " / ".join(f"{100 * rates[k]:.0f} %" for k in roads)
    return (
        f"| {label} | {speed:g} | {_fmt(d['max_median'])} ({_fmt(d['max_max'])}) | "
        f"{_fmt(d['p99_median'])} | {r} |"
    )


def _shipped_name(spec: str) -> str:
    """A shipped policy by its folder under ``pretrained`` (``path``, ``road/path``), on any
    checkout; any other spec as given."""
    parts = Path(spec).parts
    if PRETRAINED_DIR.name in parts:
        return "/".join(parts[len(parts) - parts[::-1].index(PRETRAINED_DIR.name) :])
    return spec


def markdown_tables(report: dict) -> str:
    """The report as Markdown: one table per policy (start set x speed: the demand and the
    balanced rate per road), then the path policy's (course x speed)."""
    roads = ["inf", *(f"{mu:g}" for mu in report["frictions"])]
    head = " / ".join("∞" if r == "inf" else f"μ = {r}" for r in roads)
    lines = []
    for name, pol in report["policies"].items():
        lines += [
            f"**{name}** on `{pol['task']}` ({report['episodes']} episodes per cell):",
            "",
            f"| starts | speed (m/s) | demand: max, median (worst) | p99, median | "
            f"balanced {head} |",
            "|---|---|---|---|---|",
        ]
        for start, rows in pol["starts"].items():
            lines += [_row(start, r["speed"], r["demand"], r["balanced"], roads) for r in rows]
        lines.append("")
    path = report.get("path")
    if path:
        name = _shipped_name(path["policy"])
        lines += [
            f"**{name}** on `{PATH_ENV_ID}` ({path['episodes']} episodes per cell):",
            "",
            f"| course | speed (m/s) | demand: max, median (worst) | p99, median | "
            f"finished {head} |",
            "|---|---|---|---|---|",
        ]
        lines += [
            _row(c["course"], c["speed"], c["demand"], c["finished"], roads) for c in path["cells"]
        ]
        lines.append("")
    return "\n".join(lines)


def _ride(policy, env, options, seed) -> tuple:
    """One episode of ``policy`` in the single env ``env``: (times (s), demand (steps, 2),
    initial roll (deg), reason, balanced-looking: it ran to its end upright)."""
    obs, info = env.reset(seed=seed, options=options)
    roll0 = math.degrees(info["state"][4])
    policy.reset(1)
    t, dem = [], []
    start = True
    while True:
        act = policy.act(obs[None, :], episode_start=np.array([start]))[0]
        start = False
        obs, _, term, trunc, info = env.step(act)
        t.append(info["time"])
        dem.append(info["friction_demand"])
        if term or trunc:
            return np.array(t), np.array(dem), roll0, info.get("reason", ""), info


def demand_figure(balance_spec, path_spec, png: Path, seed: int) -> Path:
    """The friction demand over time of both wheels: one recovery of ``balance_spec`` at
    0.56 m/s (the first of the +-20 deg episodes from ``seed`` on that starts beyond 10 deg
    and ends upright) and one slalom of ``path_spec`` at 3.5 m/s, on a log scale; dashed:
    mu = 0.8, 0.5."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task_id = policy_task([balance_spec]) or CEILING_ENV_ID
    policy = make_policy(balance_spec, make_env(task_id))
    env = make_env(task_id, policy_env_kwargs(policy, {"init_roll": math.radians(20.0)}))
    for k in range(200):
        t, d, roll0, reason, info = _ride(policy, env, {"target_speed": 0.56}, seed + k)
        if abs(roll0) > 10.0 and reason == "time_limit" and abs(info["state"][4]) < 0.02:
            break
    ppol = make_policy(path_spec, make_env(PATH_ENV_ID))
    penv = make_env(PATH_ENV_ID, policy_env_kwargs(ppol, {}))
    tp, dp, _, preason, _ = _ride(ppol, penv, {"course": "slalom", "target_speed": 3.5}, seed)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    panels = (
        (
            axes[0],
            t,
            d,
            f"{balance_spec.rstrip('/').split('/')[-1]}: recovery from "
            f"{roll0:+.1f} deg at 0.56 m/s (seed {seed + k})",
        ),
        (axes[1], tp, dp, f"{path_spec.rstrip('/').split('/')[-1]}: slalom at 3.5 m/s ({preason})"),
    )
    for ax, tt, dd, title in panels:
        ax.plot(tt, dd[:, 0], label="rear wheel")
        ax.plot(tt, dd[:, 1], label="front wheel")
        for mu in DEFAULT_FRICTIONS:
            ax.axhline(mu, ls="--", lw=0.8, color="grey")
        ax.set_yscale("log")
        ax.set_ylim(1e-3, max(1.0, 2.0 * float(np.nanmax(np.where(np.isfinite(dd), dd, 0)))))
        ax.set_xlabel("time (s)")
        ax.set_ylabel("friction demand |H| / N")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog("friction"), description=__doc__.splitlines()[0])
    ap.add_argument(
        "--policies",
        nargs="*",
        default=list(DEFAULT_POLICIES),
        metavar="SPEC",
        help="balance policies (none: the path policy alone)",
    )
    ap.add_argument("--path", default=str(PRETRAINED_DIR / "path"), metavar="SPEC")
    ap.add_argument("--no-path", action="store_true", help="leave the path policy out")
    ap.add_argument("--episodes", type=int, default=50, help="per cell (default %(default)s)")
    ap.add_argument("--path-episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=7_000_000)
    ap.add_argument("--speeds", type=float, nargs="+", default=list(FULL_RANGE_SPEEDS))
    ap.add_argument("--frictions", type=float, nargs="*", default=list(DEFAULT_FRICTIONS))
    ap.add_argument(
        "--starts", nargs="+", choices=list(START_SETS), help="start sets (default: all)"
    )
    ap.add_argument("--json", metavar="OUT", help="write the report as JSON")
    ap.add_argument("--markdown", metavar="OUT", help="write its tables as Markdown")
    ap.add_argument(
        "--from-json", metavar="REPORT", help="run nothing: the tables of an earlier --json"
    )
    ap.add_argument("--figure", metavar="PNG", help="the demand over time of two rides")
    return ap


def main(argv=None) -> int:
    """The command line; returns the exit status."""
    ap = _parser()
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.path_episodes < 1:
        ap.error("--episodes and --path-episodes must be >= 1")
    for mu in a.frictions:
        if not (math.isfinite(mu) and mu > 0):
            ap.error(f"--frictions must be positive numbers, got {mu}")
    if a.from_json:
        report = json.loads(Path(a.from_json).read_text())
        text = markdown_tables(report)
        if a.markdown:
            atomic_write(Path(a.markdown), lambda tmp: tmp.write_text(text))
        print(text)
        return 0
    if a.figure and not a.policies:
        ap.error("--figure draws a recovery of the first of --policies: give one")
    if not a.policies and a.no_path:
        ap.error("nothing to ride: no --policies and --no-path")
    unknown = [s for s in a.policies if s not in BASELINES and not Path(s).exists()]
    if unknown:
        ap.error(f"no such policy: {', '.join(unknown)}")
    report = friction_report(a.policies, a.episodes, a.seed, a.speeds, a.frictions, a.starts)
    if not a.no_path:
        report["path"] = path_report(a.path, a.path_episodes, a.seed, a.frictions)
    if a.markdown:
        md = markdown_tables(report)
        atomic_write(Path(a.markdown), lambda tmp: tmp.write_text(md))
    if a.json:
        text = json.dumps(report, indent=1)
        atomic_write(Path(a.json), lambda tmp: tmp.write_text(text))
        print(f"wrote {a.json}")
    if a.figure:
        print(f"figure: {demand_figure(a.policies[0], a.path, Path(a.figure), a.seed)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
