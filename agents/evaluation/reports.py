"""Evaluation reports: the printed tables, the one-line description of a run, and the JSON
report files (``--json``, train.py's eval.json) with their reader."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym

from cpa_gym.envs import TaskConfig

from ..rollouts.metrics import (
    BALANCE_MAX_RMS_HEADING_DEG,
    BALANCE_MAX_RMS_ROLL_DEG,
    BALANCE_SPEED_TOL,
    BALANCE_WINDOW,
    summarize,
)
from ..rundir import atomic_write
from ..tasks import TaskInfo

__all__ = [
    "format_table",
    "format_speed_table",
    "describe_run",
    "make_report",
    "write_report",
    "read_report",
]


def format_table(summaries: dict) -> str:
    """One line per policy of ``{name: summarize(...)}``: rates over episodes (balanced,
    upright, survived), mean time before the episode ended (s), RMS roll over the episode
    and over its last 2 s (degrees), RMS heading error over the last 2 s (degrees) and RMS
    torques (N m); the last-2-s columns average the episodes that survived."""
    head = (
        f"{'policy':<12} {'episodes':>8} {'balanced':>8} {'upright':>8} {'survived':>8} "
        f"{'time s':>9} {'roll deg':>8} {'last 2 s':>8} {'hdg last 2 s':>12} "
        f"{'Ts N m':>7} {'Tr N m':>7}"
    )
    lines = [head, "-" * len(head)]

    def fmt(x, w):
        return f"{'-':>{w}}" if not math.isfinite(x) else f"{x:>{w}.2f}"

    for name, s in summaries.items():
        o = s["overall"]
        lines.append(
            f"{name:<12} {o['episodes']:>8d} {o['success']:>8.1%} "
            f"{o.get('upright', math.nan):>8.1%} {o['survival']:>8.1%} "
            f"{o['time_upright']:>9.2f} {o['rms_roll_deg']:>8.2f} "
            f"{fmt(o['final_rms_roll_deg'], 8)} "
            f"{fmt(o.get('heading_rms_deg', math.nan), 12)} "
            f"{o['rms_steer_torque']:>7.3f} {o['rms_wheel_torque']:>7.3f}"
        )
    return "\n".join(lines)


def format_speed_table(summaries: dict) -> str:
    """Balanced / upright / survived per target speed (rows) and policy (columns)."""
    names = list(summaries)
    speeds = sorted({k for s in summaries.values() for k in s["by_speed"]}, key=float)
    head = f"{'target m/s':>10} " + " ".join(f"{n + ' bal/upr/surv':>30}" for n in names)
    lines = [head, "-" * len(head)]
    for v in speeds:
        cells = []
        for n in names:
            s = summaries[n]["by_speed"].get(v)
            cells.append(
                f"{'':>30}"
                if s is None
                else f"{s['success']:>10.1%} / {s.get('upright', math.nan):>7.1%} / "
                f"{s['survival']:>7.1%}"
            )
        lines.append(f"{float(v):>10.3f} " + " ".join(cells))
    return "\n".join(lines)


def describe_run(env_id, env_kwargs, task: TaskInfo, episodes, seed, speeds, options) -> str:
    """One line saying what an evaluation runs: task, starts, seeds and commanded heading."""
    kw = {**gym.spec(env_id).kwargs, **(env_kwargs or {})}
    roll = kw.get("init_roll", TaskConfig.default("init_roll"))
    n = episodes * (len(speeds) if speeds else 1)
    where = (
        f"at {', '.join(f'{v:g}' for v in speeds)} m/s"
        if speeds
        else f"targets in [{task.target_speeds[0]:.3g}, {task.target_speeds[1]:.3g}] m/s"
    )
    head = "heading at reset" if not task.heading_task else "commanded heading 0 deg"
    if options and "target_heading" in options:
        head = f"commanded heading {math.degrees(options['target_heading']):+g} deg"
    return (
        f"{env_id}: {episodes} episodes {'per speed ' if speeds else ''}{where}, initial "
        f"roll uniform in +-{math.degrees(roll):g} deg, seeds {seed}..{seed + n - 1}; "
        f"balanced = survived {task.max_steps * task.dt:g} s, last {BALANCE_WINDOW:g} s: "
        f"RMS roll <= {BALANCE_MAX_RMS_ROLL_DEG:g} deg, mean speed within "
        f"{BALANCE_SPEED_TOL:.0%}, RMS heading error <= {BALANCE_MAX_RMS_HEADING_DEG:g} "
        f"deg ({head})"
    )


def make_report(reports: dict, **context) -> dict:
    """The JSON layout of ``--json`` and train.py's eval.json: ``context`` (env_id, seed,
    ...) and, per policy, its summary and per-episode results."""
    return dict(
        context,
        policies={name: dict(summary=summarize(rs), episodes=rs) for name, rs in reports.items()},
    )


def write_report(path: Path, report: dict) -> None:
    """Write ``report`` (``make_report``'s layout) to ``path`` as JSON, atomically."""
    atomic_write(Path(path), lambda p: p.write_text(json.dumps(report, indent=1, default=str)))


def read_report(path: Path) -> tuple[dict, dict]:
    """(context, {policy: episodes}) of a report written by ``write_report``."""
    d = json.loads(Path(path).read_text())
    if not isinstance(d, dict) or "policies" not in d:
        raise ValueError(f"{path} is not an evaluation report (no 'policies')")
    context = {k: v for k, v in d.items() if k != "policies"}
    return context, {k: v["episodes"] for k, v in d["policies"].items()}
