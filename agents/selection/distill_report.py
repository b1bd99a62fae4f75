r"""``python -m cpa_gym_agents distill-report``: a distillation recipe judged over its seeds.

    python -m cpa_gym_agents distill-report runs/distill/seed1 runs/distill/seed2 ... \\
        --ceiling STATES.json --recoverable docs/data/recoverable_3s.json [--json OUT]

Each run is a ``distill --out`` directory (or any safe-format policy). Against the
targets of a full-range policy that reaches the ceiling, each is measured on starts that no
training or selection used:

- **+-20 deg**: the balanced rate per speed on the starts of the ``state-ceiling`` report
  ``--ceiling`` (its task, seeds, speeds and initial roll range), beside the share of those
  starts that some torque history recovers; the target is balanced >= share - ``--tolerance``
  points at every speed. The JSON lists the recoverable starts it missed (``missed``: seed
  and how the episode ended);
- **largest recovered roll**: ``python -m cpa_gym_agents ceiling``'s measure (from a lean
  alone, steer and rates zero, every smaller lean on the 0.25 deg grid recovered too, in the
  recovery box at the report's horizon) against alpha*(v) of the ``recoverable`` report
  ``--recoverable``; the target is >= alpha* - ``--roll-margin`` deg at every speed;
- **+-3 deg** and **turns** (the README's 45 deg turns: from +-3 deg with the heading
  commanded 45 deg away at reset, half the episodes either way): the balanced rate per speed,
  ``--episodes`` each from ``--seed`` (the turns from ``--seed`` + 100000 and + 200000); the
  target is balanced in every episode, as ``full-range`` is. Also measured, no target:
  **commands**, a new commanded heading within 45 deg every 5 s on average (from ``--seed``
  + 300000), balanced and upright.

The report gives each seed's cost (labels and seconds of its ``distilled`` record), its
largest gap to the ceiling over the speeds, and which targets it meets; over seeds, how many
meet each, and the interquartile mean of the largest +-20 deg gap with its 95 % bootstrap
interval (``cpa_gym_agents.selection.seeds.iqm_interval``, the statistics of the seeds
report).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .. import rundir
from ..ceilings.roll import ceiling_rows as roll_rows
from ..ceilings.states import ceiling_by_seed, ceiling_rows, load_reports
from ..cli import one_line, prog
from ..policies.loading import load_policy
from ..rollouts.episodes import evaluate
from ..rollouts.metrics import summarize
from .seeds import iqm_interval

__all__ = ["judge_run", "summary", "format_report", "main"]

#: The +-3 deg starts; the turns' commanded heading at reset (either way); the commands: a
#: new commanded heading within 45 deg every 5 s.
SMALL_ROLL_DEG = 3.0
TURN_DEG = 45.0
COMMANDS = {"heading_command": "random", "heading_interval": 5.0, "heading_range": math.radians(45)}


def _rates(policy, env_id, kw, episodes, seed, speeds, turn=False) -> list[dict]:
    """Balanced and upright rates per speed; ``turn``: half the episodes (the larger half)
    with the heading commanded ``TURN_DEG`` to the left at reset, the rest to the right."""
    if turn:
        n = (episodes + 1) // 2
        results = []
        for j, (k, sign) in enumerate([(n, 1.0), (episodes - n, -1.0)]):
            opt = {"target_heading": sign * math.radians(TURN_DEG)}
            if k:
                results += evaluate(
                    policy, k, seed + j * 100_000, kw, speeds, env_id=env_id, options=opt
                )
    else:
        results = evaluate(policy, episodes, seed, kw, speeds, env_id=env_id)
    return [
        {"speed": float(v), "balanced": r["success"], "upright": r["upright"]}
        for v, r in summarize(results)["by_speed"].items()
    ]


def _missed(ceiling: dict, results: list[dict]) -> dict:
    """{speed: [{"seed", "reason"}, ...]}: the starts the ceiling report calls recoverable
    that the policy did not balance, with how each episode ended (the gap, start by start)."""
    verdict = ceiling_by_seed(ceiling)
    out: dict = {}
    for r in results:
        key = (int(r["seed"]), round(float(r["target_speed"]), 6))
        if verdict.get(key) and not r["success"]:
            out.setdefault(key[1], []).append({"seed": key[0], "reason": str(r["reason"])})
    return out


def judge_run(path, ceiling: dict, recoverable: dict, episodes: int, seed: int) -> dict:
    """One run's measures (the module docstring) against the ``state-ceiling`` report
    ``ceiling`` and the ``recoverable`` report ``recoverable``."""
    pol = load_policy(path)
    env_id = ceiling["env_id"]
    speeds = sorted({float(s["target_speed"]) for s in ceiling["states"]})
    kw = dict(ceiling["env_kwargs"])
    res = evaluate(pol, ceiling["episodes_per_speed"], ceiling["seed"], kw, speeds, env_id=env_id)
    rows, above = ceiling_rows(ceiling, {"policy": res})
    missed = _missed(ceiling, res)
    large = [
        {
            "speed": r["speed"],
            "states": r["states"],
            "recoverable": r["ceiling"],
            "balanced": r["policy"]["balanced"],
            "gap": r["ceiling"] - r["policy"]["balanced"],
            "missed": missed.get(r["speed"], []),
        }
        for r in rows
    ]
    rolls = [
        {"speed": r["speed"], "alpha_star": r["alpha_star"], "largest": r["policy"][0]}
        for r in roll_rows(recoverable, {"policy": pol})
    ]
    small_kw = dict(kw, init_roll=math.radians(SMALL_ROLL_DEG))
    record = {}
    meta = Path(path) / rundir.META
    if meta.is_file():
        record = json.loads(meta.read_text()).get("distilled") or {}
    return {
        "run": str(path),
        "labels": sum(r["labels"] for r in record.get("rounds", [])) or None,
        "seconds": record.get("seconds"),
        "large": large,
        "above_the_ceiling": len(above),
        "largest_roll": rolls,
        "small": _rates(pol, env_id, small_kw, episodes, seed, speeds),
        "turns": _rates(pol, env_id, small_kw, episodes, seed + 100_000, speeds, turn=True),
        "commands": _rates(
            pol, env_id, dict(small_kw, **COMMANDS), episodes, seed + 300_000, speeds
        ),
    }


def _verdicts(run: dict, tolerance: float, roll_margin: float) -> dict:
    return {
        "large": all(r["gap"] <= tolerance / 100 + 1e-12 for r in run["large"]),
        "largest_roll": all(
            r["largest"] >= r["alpha_star"] - roll_margin - 1e-9 for r in run["largest_roll"]
        ),
        "small": all(r["balanced"] == 1.0 for r in run["small"]),
        "turns": all(r["balanced"] == 1.0 for r in run["turns"]),
    }


def summary(runs: list[dict], tolerance: float, roll_margin: float) -> dict:
    """Per target, how many runs meet it; the IQM of the runs' largest +-20 deg gap (points)
    with its 95 % bootstrap interval."""
    meets = [_verdicts(r, tolerance, roll_margin) for r in runs]
    worst = [100 * max(x["gap"] for x in r["large"]) for r in runs]
    iqm, lo, hi = iqm_interval(worst)
    return {
        "runs": len(runs),
        "meet": {k: sum(m[k] for m in meets) for k in meets[0]},
        "worst_gap_points_iqm": [iqm, lo, hi],
        "tolerance_points": tolerance,
        "roll_margin_deg": roll_margin,
    }


def format_report(runs: list[dict], tolerance: float, roll_margin: float) -> str:
    """The per-seed table and the summary line."""
    speeds = [r["speed"] for r in runs[0]["large"]]
    head = (
        "| run | labels | s | "
        + " | ".join(f"{v:g} m/s +-20: bal. (gap)" for v in speeds)
        + " | largest roll - alpha* (deg) | +-3 / turns balanced | commands upright |"
    )
    lines = [head, "|" + "---|" * (6 + len(speeds))]
    for r in runs:
        cells = [f"{x['balanced']:.1%} ({100 * x['gap']:+.1f})" for x in r["large"]]
        rolls = ", ".join(f"{x['largest'] - x['alpha_star']:+.2f}" for x in r["largest_roll"])
        small = min(x["balanced"] for x in r["small"])
        turns = min(x["balanced"] for x in r["turns"])
        commands = min(x["upright"] for x in r["commands"])
        lines.append(
            f"| {r['run']} | {r['labels'] or '-'} | {r['seconds'] or '-'} | "
            + " | ".join(cells)
            + f" | {rolls} | {small:.0%} / {turns:.0%} | {commands:.0%} |"
        )
    s = summary(runs, tolerance, roll_margin)
    m = s["meet"]
    iqm, lo, hi = s["worst_gap_points_iqm"]
    lines.append(
        f"\nceiling share at every speed within {tolerance:g} points: {m['large']}/{s['runs']} "
        f"runs; largest roll within {roll_margin:g} deg of alpha*: {m['largest_roll']}/"
        f"{s['runs']}; balanced from +-3 deg: {m['small']}/{s['runs']}, in the turns: "
        f"{m['turns']}/{s['runs']}. Largest gap to the ceiling (points), IQM over runs: "
        f"{iqm:+.1f} [{lo:+.1f}, {hi:+.1f}] 95 % CI"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    """The command line (module docstring); exit status 1 if a run ends upright from a start
    the ceiling report calls unrecoverable."""
    ap = argparse.ArgumentParser(prog=prog("distill-report"), description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="distill --out directories (safe-format policies)")
    ap.add_argument("--ceiling", required=True, help="a state-ceiling report (the +-20 starts)")
    ap.add_argument("--recoverable", required=True, help="a recoverable report (alpha*)")
    ap.add_argument("--episodes", type=int, default=100, help="per speed, +-3 deg and turns")
    ap.add_argument(
        "--seed",
        type=int,
        default=9_700_000,
        help="of the +-3 deg episodes (turns: + 100000 and + 200000, commands: + 300000)",
    )
    ap.add_argument("--tolerance", type=float, default=3.0, help="points below the ceiling")
    ap.add_argument("--roll-margin", type=float, default=2.0, help="deg below alpha*")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    for p in a.runs:
        if not (Path(p) / rundir.POLICY_JSON).is_file():
            ap.error(f"{p} has no {rundir.POLICY_JSON}: give safe-format policies")
    try:
        (ceiling,) = load_reports([a.ceiling])
        recoverable = json.loads(Path(a.recoverable).read_text())
        if not {"speeds", "bracket_deg", "horizon_s"} <= set(recoverable):
            raise ValueError("not a python -m cpa_gym.analysis recoverable report")
    except (OSError, ValueError) as e:
        ap.error(one_line(e))
    runs = []
    for p in a.runs:
        runs.append(judge_run(p, ceiling, recoverable, a.episodes, a.seed))
        print(f"{p}: measured", flush=True)
    print(format_report(runs, a.tolerance, a.roll_margin))
    if a.json:
        args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()}
        out = {
            "arguments": args,
            "runs": runs,
            "summary": summary(runs, a.tolerance, a.roll_margin),
        }
        a.json.write_text(json.dumps(out, indent=1))
    above = [r["run"] for r in runs if r["above_the_ceiling"]]
    for run in above:  # a ride the ceiling report calls impossible: the report is wrong
        print(
            f"ABOVE THE CEILING: {run} ends upright from a start {a.ceiling} calls unrecoverable",
            file=sys.stderr,
        )
    return 1 if above else 0


if __name__ == "__main__":
    sys.exit(main())
