"""Evaluation on the path task (``CPABicyclePath-v0``): completion, lateral and heading
errors and time, per course and target speed, and the top-view figure of the courses.

The episodes are run by ``rollouts.paths``; ``python -m cpa_gym_agents evaluate --env
CPABicyclePath-v0 --course NAME`` prints ``path_table``; ``path_figure`` draws the four named
courses with traces.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from cpa_gym.envs import PATH_ENV_ID
from cpa_gym.envs.courses import COURSE_NAMES, named_course

from ..cli import json_object, one_line
from ..policies.loading import PRETRAINED_DIR
from ..policies.registry import make_policy, policy_name
from ..provenance import cpu_model
from ..rollouts.paths import evaluate_paths
from ..tasks import make_env

__all__ = ["path_table", "path_figure", "PATH_SPEEDS", "path_targets_met", "targets_report"]

#: The speeds of the path targets (m/s), and the lowest of the full range reported beside.
PATH_SPEEDS = (0.56, 0.8, 1.5, 2.5, 3.5)
#: The targets: completion per course and speed, RMS lateral error over the course (m).
TARGET_COMPLETION = 0.95
TARGET_RMS_LATERAL = {"straight": 0.15}
TARGET_RMS_LATERAL_OTHER = 0.25


def path_targets_met(summary: dict, baseline: dict | None = None) -> bool:
    """Whether one (course, speed) summary meets the path targets (and is no worse than
    the baseline's summary on RMS lateral error, if given)."""
    lim = TARGET_RMS_LATERAL.get(summary["course"], TARGET_RMS_LATERAL_OTHER)
    ok = summary["completion"] >= TARGET_COMPLETION and summary["rms_lateral_m"] <= lim
    if baseline is not None:
        ok = ok and summary["rms_lateral_m"] <= baseline["rms_lateral_m"]
    return ok


def path_table(rows: dict[str, list[dict]]) -> str:
    """Markdown table: one row per policy, course and speed."""
    out = [
        "| policy | course | speed (m/s) | episodes | finished | RMS lateral (m) | "
        "max lateral (m) | RMS heading (deg) | time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, summaries in rows.items():
        for s in summaries:
            out.append(
                f"| {name} | {s['course']} | {s['speed']:g} | {s['episodes']} | "
                f"{100 * s['completion']:.0f} % | {s['rms_lateral_m']:.3f} | "
                f"{s['max_lateral_m']:.2f} | {s['rms_heading_deg']:.1f} | "
                f"{s['time_s']:.1f} |"
            )
    return "\n".join(out)


def path_figure(traces: dict, out, speeds=(0.8, 2.5)) -> None:
    """Top view of the four named courses with the traces ``traces[(name, course, speed)]``
    (arrays (k, 2) of rear-contact positions), one panel per course."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    styles = {}
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    for ax, course in zip(axes.ravel(), COURSE_NAMES, strict=False):
        c = named_course(course)
        inside = (c.s >= 0) & (c.s <= c.length)
        ax.plot(
            c.points[inside, 0], c.points[inside, 1], color="0.6", lw=6, alpha=0.5, label="course"
        )
        for (name, crs, v), xy in traces.items():
            if crs != course:
                continue
            key = (name, v)
            if key not in styles:
                styles[key] = colours[len(styles) % len(colours)]
            ax.plot(
                xy[:, 0],
                xy[:, 1],
                color=styles[key],
                lw=1.2,
                ls="-" if v == speeds[0] else "--",
                label=f"{name}, {v:g} m/s",
            )
        ax.set_title(course)
        if course == "circle":
            ax.set_aspect("equal", adjustable="datalim")
        else:  # flat courses: y stretched so the errors show
            ax.set_ylim(-1.5, 3.5)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5))
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(out, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- CLI
#: First seed of the path evaluation's episodes (training and tuning never use these).
EVAL_SEED = 8_000_000


def _parser():

    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents evaluate --env CPABicyclePath-v0",
        description="Path following: completion, lateral and heading "
        "errors and time per course and speed.",
    )
    ap.add_argument("--env", default=PATH_ENV_ID, choices=[PATH_ENV_ID])
    ap.add_argument(
        "--policy",
        nargs="+",
        metavar="P",
        default=[str(PRETRAINED_DIR / "path"), "path-lqr"],
        help="policy or run directories, or baselines (default: the shipped path "
        "policy and path-lqr)",
    )
    ap.add_argument("--course", nargs="+", choices=COURSE_NAMES, default=list(COURSE_NAMES))
    ap.add_argument("--speeds", type=float, nargs="+", metavar="V", default=list(PATH_SPEEDS))
    ap.add_argument("--episodes", type=int, default=50, help="per course and speed")
    ap.add_argument("--seed", type=int, default=EVAL_SEED, help="episode j uses seed + j")
    ap.add_argument(
        "--figure",
        type=Path,
        metavar="PNG",
        help="top view of the courses with the first episode's trace of each "
        "policy at 0.8 and 2.5 m/s",
    )
    ap.add_argument(
        "--env-kwargs",
        type=json_object,
        default={},
        metavar="JSON",
        help="task keywords, e.g. '{\"friction\": 0.8}' (a dry road)",
    )
    ap.add_argument("--json", type=Path, help="write the summaries here")
    ap.add_argument(
        "--trust-pickle", action="store_true", help="allow loading pickled (.zip/.pkl) policies"
    )
    return ap


def _policies(ap, a) -> dict:
    """The policies of ``--policy`` by report name, after checking the speeds."""
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    try:
        probe = make_env(PATH_ENV_ID, a.env_kwargs)
    except (TypeError, ValueError) as e:
        ap.error(f"--env-kwargs: {one_line(e)}")
    lo, hi = probe.unwrapped.cfg.target_speeds
    for v in a.speeds:
        if not 0.0 < v:
            ap.error(f"--speeds must be positive, got {v:g}")
        if not lo - 1e-9 <= v <= hi + 1e-9:
            print(
                f"warning: {v:g} m/s lies outside the task's target range [{lo:.3g}, {hi:.3g}] m/s",
                flush=True,
            )
    policies = {}
    for spec in a.policy:
        pol = make_policy(spec, probe, trust_pickle=a.trust_pickle)
        policies[policy_name(spec, pol, list(policies))] = pol
    return policies


def targets_report(rows: dict) -> list[str]:
    """One line per policy other than path-lqr: where it misses the absolute targets, and
    where its RMS lateral error exceeds path-lqr's (0.56 m/s is reported, not judged)."""
    base = {(s["course"], s["speed"]): s for s in rows.get("path-lqr", [])}
    lines = []
    for name, summaries in rows.items():
        if name == "path-lqr":
            continue
        judged = [s for s in summaries if s["speed"] != 0.56]
        miss = [f"{s['course']} {s['speed']:g}" for s in judged if not path_targets_met(s)]
        worse = [
            f"{s['course']} {s['speed']:g}"
            for s in judged
            if (s["course"], s["speed"]) in base
            and s["rms_lateral_m"] > base[(s["course"], s["speed"])]["rms_lateral_m"]
        ]
        lines.append(
            f"{name}: finished >= 95 % and RMS lateral <= 0.15 m (straight) / 0.25 m "
            f"(others): {'met' if not miss else 'missed at ' + ', '.join(miss)}"
        )
        if base:
            lines.append(
                f"{name}: RMS lateral <= path-lqr's: "
                f"{'met' if not worse else 'missed at ' + ', '.join(worse)}"
            )
    return lines


def main(argv=None) -> int:
    """``python -m cpa_gym_agents evaluate --env CPABicyclePath-v0 ...`` (or ``-m
    cpa_gym_agents.evaluation.paths``)."""
    ap = _parser()
    a = ap.parse_args(argv)
    policies = _policies(ap, a)
    print(
        f"task {PATH_ENV_ID}; courses {', '.join(a.course)}; {a.episodes} episodes per "
        f"course and speed from +-3 deg starts, seeds {a.seed}..{a.seed + a.episodes - 1}; "
        f"errors averaged over each whole episode; finished = reached 40 m; "
        + (f"task keywords {json.dumps(a.env_kwargs)}; " if a.env_kwargs else "")
        + cpu_model(),
        flush=True,
    )
    t0 = time.time()
    rows = {n: [] for n in policies}
    traces = {}
    for name, pol in policies.items():
        res = evaluate_paths(
            pol, a.course, a.speeds, a.episodes, a.seed, a.env_kwargs, trace=a.figure is not None
        )
        for (course, v), r in res.items():
            rows[name].append(r.summary())
            if r.traces and v in (0.8, 2.5):
                traces[(name, course, v)] = r.traces[0]
    print(path_table(rows))
    print("\n".join(targets_report(rows)))
    print(f"({time.time() - t0:.0f} s)")
    if a.figure is not None:
        path_figure(traces, a.figure)
        print(f"figure: {a.figure}")
    if a.json is not None:
        a.json.write_text(
            json.dumps(
                {
                    "env_id": PATH_ENV_ID,
                    "env_kwargs": a.env_kwargs,
                    "seed": a.seed,
                    "episodes": a.episodes,
                    "summaries": rows,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
