"""Reading ``python -m cpa_gym_agents state-ceiling`` reports, and merging the runs of one
ceiling: a grid's speeds decided in groups, or a slow speed's starts in runs over other seeds,
read as one report (``cpa_gym_agents.ceilings.states`` writes them)."""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["load_reports", "report_for", "merge_reports"]


def load_reports(paths) -> list[dict]:
    """The ``state_ceiling`` reports at ``paths``, each with its ``path``."""
    out = []
    for path in paths:
        with open(path) as f:
            rep = json.load(f)
        if not isinstance(rep, dict) or "states" not in rep or "by_speed" not in rep:
            raise ValueError(f"{path} is not a python -m cpa_gym_agents state-ceiling report")
        out.append(dict(rep, path=str(path)))
    return out


def report_for(reports, env_id: str, init_roll: float, friction=None):
    """The report of ``reports`` on task ``env_id`` with initial roll range ``init_roll``
    (rad) and road ``friction`` (None: infinite), or None: the same seeds give other states
    under another range, and other verdicts on another road. Reports of other episodes (one
    run per speed group, or per range of seeds of a speed) are merged into one:
    ``ceiling_rows`` matches episodes by seed and speed, so each run's evaluation must use its
    ``--speeds``, ``--episodes`` and ``--seed``."""
    match = [
        rep
        for rep in reports
        if rep["env_id"] == env_id
        and rep["env_kwargs"].get("init_roll") is not None
        and math.isclose(rep["env_kwargs"]["init_roll"], init_roll, rel_tol=1e-12)
        and rep["env_kwargs"].get("friction") == friction
    ]
    return merge_reports(match) if match else None


def merge_reports(reports) -> dict:
    """One report from ``state_ceiling`` reports of the same task, road and horizon on
    disjoint episodes (other speeds, or other seeds of a speed: a long speed split into runs
    of ``--seed S --episodes n`` and ``--seed S+n``), with ``runs``: each report's path,
    speeds, seed and episodes per speed (its episodes' seeds are those of its own run); a
    ValueError says what differs or which state two reports decide."""
    first = reports[0]
    for rep in reports[1:]:
        for key in ("env_id", "horizon_s", "env_kwargs", "options"):
            if rep.get(key) != first.get(key):
                raise ValueError(
                    f"{rep.get('path')} and {first.get('path')} differ in {key} "
                    f"({rep.get(key)!r} against {first.get(key)!r}): not one ceiling"
                )
    seen = set()
    for rep in reports:
        for st in rep["states"]:
            key = (int(st["seed"]), round(float(st["target_speed"]), 6))
            if key in seen:
                raise ValueError(
                    f"two reports decide the state of seed {key[0]} at {key[1]:g} m/s: "
                    "not one ceiling"
                )
            seen.add(key)
    if len(reports) == 1:
        return first
    by_speed = _merged_rows(reports)
    counts = {row["episodes"] for row in by_speed.values()}
    return dict(
        first,
        path=", ".join(str(rep.get("path")) for rep in reports),
        certifiers=list(dict.fromkeys(c for rep in reports for c in rep["certifiers"])),
        by_speed=by_speed,
        episodes_per_speed=counts.pop() if len(counts) == 1 else None,
        states=[st for rep in reports for st in rep["states"]],
        seconds=sum(rep.get("seconds", 0.0) for rep in reports),
        seed=first["seed"] if all(r["seed"] == first["seed"] for r in reports) else None,
        runs=[
            {
                "path": r.get("path"),
                "speeds": [float(v) for v in r["by_speed"]],
                "seed": r["seed"],
                "episodes": r["episodes_per_speed"],
            }
            for r in reports
        ],
    )


def _merged_rows(reports) -> dict:
    """Per speed, the ``by_speed`` row a single run writes, recounted from the states."""
    states = [st for rep in reports for st in rep["states"]]
    rows = {}
    for v in sorted({float(st["target_speed"]) for st in states}):
        at = [st for st in states if float(st["target_speed"]) == v]
        how = [st["decided_by"] for st in at]
        rows[f"{v:g}"] = {
            "episodes": len(at),
            "recoverable": float(np.mean([bool(st["recoverable"]) for st in at])),
            "decided_by": {k: how.count(k) for k in sorted(set(how))},
        }
    return rows
