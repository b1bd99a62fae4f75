"""Keep the best of a training run's late checkpoints, judged on a check set of bicycles.

    python -m cpa_gym_agents checkpoints RUN --trust-pickle [--bicycles FILE] [--episodes 2] \
        [--seed 5000000] [--fractions 0.5 0.6 0.7 0.8 0.9] [--export DEST] [--json OUT]

``RUN`` is a finished ``train.py`` run with checkpoints (``checkpoints/ckpt_<steps>_steps.zip`` and
their VecNormalize statistics). The candidates are the checkpoint nearest each of ``--fractions`` of
the run's steps, and the end of the run. Each rides every bicycle of ``--bicycles`` (a file ``python
-m cpa_gym_agents heldout --draw FILE --draw-seed S`` wrote; by default the check set
``out/heldout/check100.json``, ``--draw-seed 6161``, which shares no bicycle with the validation or
held-out sets) at each bicycle's own grid speeds (``cpa_gym_agents.selection.heldout.grid_speeds``),
``--episodes`` episodes per bicycle and speed from ±3° of roll. The kept candidate has the highest
minimum over grid speeds of the balanced rate (``cpa_gym_agents.evaluation.evaluate``'s measure);
ties go to the higher overall rate, then the later one.

Why: late in a PPO run on the randomised task the weights wander about a good region, and
the lowest speed's balanced rate moves by 5-20 points between checkpoints 200k steps apart
(``docs/selection.md``), so where a run happens to stop decides as
much as the recipe. Keeping the best late checkpoint on bicycles of its own is the usual
remedy; the check set must not be the set the result is reported on.

Checkpoints are SB3 pickles (their statistics too), so loading them runs code: only with
``--trust-pickle``, for your own runs. ``--export DEST`` writes the kept candidate in the
safe format (``cpa_gym_agents.policies.export``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import rundir
from ..cli import one_line
from ..policies.loading import load_policy
from ..training.solved import CHECK_SEED  # the episode seeds the training checks ride too
from .heldout import by_grid, evaluate_heldout, load_heldout

__all__ = ["CHECK_FILE", "CHECK_SEED", "candidates", "rank_key", "check_checkpoints", "main"]

CHECK_FILE = Path("out/heldout/check100.json")
CHECK_DRAW_SEED = 6161
FRACTIONS = (0.5, 0.6, 0.7, 0.8, 0.9)


def run_steps(run) -> int:
    """The env steps the finished run ``run`` trained for (its meta.json)."""
    meta = json.loads((Path(run) / rundir.META).read_text())
    if not isinstance(meta.get("timesteps"), int):
        raise ValueError(f"{run}/{rundir.META} records no step count ('timesteps')")
    return meta["timesteps"]


def candidates(run, fractions=FRACTIONS) -> dict[int, Path]:
    """{steps: model file}: the checkpoint nearest each fraction of the run, and the end."""
    run = Path(run)
    end = run / rundir.MODEL
    if not end.is_file():
        raise FileNotFoundError(f"{run} has no {rundir.MODEL}: is it a finished run?")
    ckpts = {rundir.checkpoint_steps(p): p for p in (run / rundir.CHECKPOINTS).glob("*.zip")}
    ckpts.pop(None, None)
    if not ckpts:
        raise FileNotFoundError(f"{run} has no checkpoints (train.py --checkpoint-every)")
    total = run_steps(run)
    out = {}
    for f in fractions:
        if not 0 < f < 1:
            raise ValueError(f"fractions must lie in (0, 1), got {f}")
        s = min(ckpts, key=lambda k: abs(k - f * total))
        out[s] = ckpts[s]
    out[total] = end
    return dict(sorted(out.items()))


def rank_key(results, steps: int) -> tuple[float, float, int]:
    """What the kept candidate maximises: (min over grid speeds of the balanced rate,
    overall balanced rate, steps)."""
    if not results:
        raise ValueError("no episodes to rank a candidate by")
    grid = by_grid(results)
    return (
        min(s for s, _, _ in grid.values()),
        sum(bool(r["success"]) for r in results) / len(results),
        steps,
    )


def check_checkpoints(
    run,
    bicycles,
    episodes: int = 2,
    seed: int = CHECK_SEED,
    fractions=FRACTIONS,
    progress: bool = False,
) -> dict:
    """{steps: (rank key, per-grid-speed rates)} for every candidate of ``run``, and which
    one is kept: ``{"candidates": ..., "kept": steps, "model": path}``."""
    models = candidates(run, fractions)
    policies = {s: load_policy(m, trust_pickle=True) for s, m in models.items()}
    reports = evaluate_heldout(policies, bicycles, episodes, seed, progress=progress)
    rows = {s: (rank_key(r, s), by_grid(r)) for s, r in reports.items()}
    kept = max(rows, key=lambda s: rows[s][0])
    return {"candidates": rows, "kept": kept, "model": models[kept]}


def format_check(result) -> str:
    """A markdown table of each candidate's balanced rate per grid speed, and which is kept."""
    rows = result["candidates"]
    speeds = sorted({v for _, g in rows.values() for v in g})
    lines = [
        "| steps | " + " | ".join(f"{v:g}" for v in speeds) + " | min | all | |",
        "|" + "---|" * (len(speeds) + 4),
    ]
    for s, ((lo, allr, _), g) in rows.items():
        mark = "kept" if s == result["kept"] else ""
        lines.append(
            f"| {s:,} | "
            + " | ".join(f"{g[v][0]:.1%}" for v in speeds)
            + f" | {lo:.1%} | {allr:.1%} | {mark} |"
        )
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents checkpoints", description=__doc__.split("\n\n")[1]
    )
    ap.add_argument("run", type=Path)
    ap.add_argument(
        "--bicycles",
        type=Path,
        default=CHECK_FILE,
        metavar="FILE",
        help=f"the check set (default {CHECK_FILE}: python -m cpa_gym_agents heldout "
        f"--draw {CHECK_FILE} -n 100 --draw-seed {CHECK_DRAW_SEED})",
    )
    ap.add_argument("--episodes", type=int, default=2, help="episodes per bicycle and speed")
    ap.add_argument("--seed", type=int, default=CHECK_SEED)
    ap.add_argument("--fractions", type=float, nargs="+", default=list(FRACTIONS))
    ap.add_argument(
        "--export",
        type=Path,
        metavar="DEST",
        help="write the kept candidate here in the safe format",
    )
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--trust-pickle",
        action="store_true",
        help="required: checkpoints are SB3 pickles, and loading one runs the code "
        "it holds (only for your own runs)",
    )
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = _parser()
    a = ap.parse_args(argv)
    if not a.trust_pickle:
        ap.error(
            "checkpoints are SB3 pickles and loading one runs the code it holds: "
            "pass --trust-pickle if RUN is your own"
        )
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    if not a.bicycles.is_file():
        ap.error(
            f"--bicycles {a.bicycles}: no such file (python -m cpa_gym_agents heldout --draw "
            f"{CHECK_FILE} -n 100 --draw-seed {CHECK_DRAW_SEED} draws the check set)"
        )
    try:
        bikes = load_heldout(a.bicycles)
        result = check_checkpoints(
            a.run, bikes, a.episodes, a.seed, a.fractions, progress=not a.no_progress
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        ap.error(one_line(e))
    print(
        f"{a.run}: {len(result['candidates'])} candidates on {len(bikes)} bicycles "
        f"({a.bicycles}), {a.episodes} episodes per bicycle and grid speed, balanced rate"
    )
    print(format_check(result))
    print(f"kept: {result['model']}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(
            json.dumps(
                {
                    "run": str(a.run),
                    "bicycles": str(a.bicycles),
                    "episodes": a.episodes,
                    "seed": a.seed,
                    "kept": result["kept"],
                    "model": str(result["model"]),
                    "candidates": {
                        str(s): {
                            "min": k[0],
                            "overall": k[1],
                            "grid": {str(v): list(t) for v, t in g.items()},
                        }
                        for s, (k, g) in result["candidates"].items()
                    },
                },
                indent=1,
            )
        )
    if a.export:
        from ..policies.export import export_policy

        export_policy(result["model"], a.export)
        print(f"exported to {a.export}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
