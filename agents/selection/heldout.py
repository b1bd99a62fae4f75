"""Policies on bicycles they have never seen: the held-out set.

    python -m cpa_gym_agents heldout [--policy P ...] [--bicycles FILE] [--episodes K] [--seed S] \
        [--max-roll DEG] [--json OUT]
    python -m cpa_gym_agents heldout --draw FILE [-n 100] [--draw-seed S]   # (re)draw the set

**The set.** ``HELD_OUT_FILE`` holds ``HELD_OUT_N`` = 100 bicycles, bicycle i drawn as the
randomised full-range task draws an episode's bicycle (``TaskConfig.draw_bicycle``,
``param_spread`` 0.2 about the thesis bicycle: self-stable, with a non-empty full speed range)
from ``numpy.random.default_rng([HELD_OUT_SEED, i])``. Training never uses a generator seeded
with a list: its environments draw from ``SeedSequence(seed + i)`` of integer seeds, so no
training episode rides one of these bicycles (except by a chance of ~2^-128 per draw).

**The speeds.** Every bicycle has its own full range [steer-only limit, 0.95 x weave speed]
(m/s). The grid of ``cpa_gym_agents.evaluation.evaluate.ATLAS_SPEEDS`` (0.55 to 3.88 m/s on the
thesis bicycle, whose range is [0.551, 3.876]) is mapped to each bicycle by its *position* in the
range on a log scale (``grid_speeds``): position u of speed v on the nominal range becomes lo (hi /
lo)^u on the bicycle's. So "0.55" means "at the bicycle's own steer-only limit", "3.88" "just below
its own weave speed"; a fixed m/s grid would ask some bicycles to ride below their steer-only limit
and others above their weave speed.

**The policies** (``--policy``, default all four): a trained run or model directory
(``cpa_gym_agents.policies.load_policy``; default the shipped ``robust`` and ``full-range``),
``lqr`` designed for each bicycle (an oracle that knows the parameters) and ``lqr-nominal``,
designed for the thesis bicycle and applied to each (``cpa_gym_agents.policies.baselines``). Each
bicycle is evaluated with ``cpa_gym_agents.evaluation.evaluate.evaluate`` on ``--env`` (default
``CPABicycleFullRange-v1``; ``CPABicycleFullRange-v0`` for the v0 policies) with ``params`` set to
it and ``init_roll`` = ``--max-roll`` (default 3 degrees), ``K`` episodes per grid speed, episode
seeds ``seed + 1000 i + ...`` for bicycle i; "balanced" is ``cpa_gym_agents.evaluation.evaluate``'s
measure."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cpa_gym import BicycleParameters
from cpa_gym.envs import TASKS, TaskConfig

from ..cli import one_line
from ..evaluation.atlas import ATLAS_SPEEDS
from ..policies.loading import load_policy, shipped_policies
from ..policies.registry import BASELINES, make_policy
from ..rollouts.episodes import evaluate
from ..rollouts.metrics import summarize
from ..task_ids import HELDOUT_ENV_ID
from ..tasks import make_env, task_info

__all__ = [
    "HELD_OUT_FILE",
    "HELD_OUT_SEED",
    "HELD_OUT_N",
    "HELD_OUT_SPREAD",
    "ENV_ID",
    "draw_heldout",
    "load_heldout",
    "grid_speeds",
    "evaluate_heldout",
    "format_heldout",
]

HELD_OUT_FILE = Path(__file__).resolve().parents[1] / "heldout" / "bicycles.json"
HELD_OUT_SEED = 20_261_213
HELD_OUT_N = 100
HELD_OUT_SPREAD = 0.2
ENV_ID = "CPABicycleFullRange-v0"  # the task whose draws made the set (bicycles only)
DEFAULT_POLICIES = ("robust", "full-range", "lqr", "lqr-nominal")


def draw_heldout(
    n: int = HELD_OUT_N, seed: int = HELD_OUT_SEED, spread: float = HELD_OUT_SPREAD
) -> list[BicycleParameters]:
    """Bicycle i: ``TaskConfig.draw_bicycle`` of the randomised full-range task on
    ``default_rng([seed, i])``."""
    cfg = TaskConfig(**{**TASKS[ENV_ID], "param_spread": spread})
    return [cfg.draw_bicycle(np.random.default_rng([seed, i])).params for i in range(n)]


def save_heldout(path: Path, bicycles, seed: int = HELD_OUT_SEED) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "seed": seed,
        "spread": HELD_OUT_SPREAD,
        "env_id": ENV_ID,
        "rule": "agents.heldout.draw_heldout",
        "bicycles": [b.to_dict() for b in bicycles],
    }
    path.write_text(json.dumps(data, indent=1) + "\n")


def load_heldout(path: Path = HELD_OUT_FILE) -> list[BicycleParameters]:
    """The bicycles of a held-out file written by ``save_heldout``."""
    data = json.loads(Path(path).read_text())
    return [BicycleParameters.from_dict(d) for d in data["bicycles"]]


def grid_speeds(bicycle_range, nominal_range, speeds=ATLAS_SPEEDS) -> list[float]:
    """``speeds`` (m/s on ``nominal_range``) moved to ``bicycle_range`` by their position
    on a log scale (see the module docstring)."""
    lo_n, hi_n = nominal_range
    lo, hi = bicycle_range
    u = [math.log(v / lo_n) / math.log(hi_n / lo_n) for v in speeds]
    return [lo * (hi / lo) ** x for x in u]


def evaluate_heldout(
    policies: dict,
    bicycles,
    episodes: int = 4,
    seed: int = 9_600_000,
    max_roll_deg: float = 3.0,
    speeds=ATLAS_SPEEDS,
    progress=False,
    env_id: str = HELDOUT_ENV_ID,
) -> dict:
    """{policy name: per-episode results} over ``bicycles`` at the mapped grid ``speeds``.

    ``policies``: name -> a loaded policy, or a baseline name (built per bicycle). Each result
    gets ``bicycle`` (index) and ``grid_speed`` (the nominal speed it maps from)."""
    nominal = task_info(make_env(env_id)).target_speeds
    out = {name: [] for name in policies}
    for i, b in enumerate(bicycles):
        kw = {"params": b, "init_roll": math.radians(max_roll_deg)}
        env = make_env(env_id, kw)
        vs = grid_speeds(task_info(env).target_speeds, nominal, speeds)
        for name, pol in policies.items():
            p = make_policy(pol, env) if isinstance(pol, str) else pol
            own = getattr(p, "env_id", None)  # a trained policy rides its own task's version
            if own is not None and own != env_id and own.split("-")[0] == env_id.split("-")[0]:
                ride = own
            else:
                ride = env_id
            res = evaluate(p, episodes, seed + 1000 * i, kw, vs, env_id=ride)
            for r in res:
                j = min(range(len(vs)), key=lambda k: abs(vs[k] - r["target_speed"]))
                r["bicycle"], r["grid_speed"] = i, float(speeds[j])
            out[name] += res
        env.close()
        if progress:
            print(f"bicycle {i + 1}/{len(bicycles)}", file=sys.stderr, flush=True)
    return out


def by_grid(results) -> dict:
    """Balanced and survival rates per grid speed: {grid speed: (success, survival, n)}."""
    rows = {}
    for r in results:
        rows.setdefault(r["grid_speed"], []).append(r)
    return {
        v: (
            float(np.mean([r["success"] for r in rs])),
            float(np.mean([r["survived"] for r in rs])),
            len(rs),
        )
        for v, rs in sorted(rows.items())
    }


def format_heldout(reports: dict) -> str:
    """A markdown table of balanced (survived) rates per grid speed and policy."""
    names = list(reports)
    grids = {n: by_grid(r) for n, r in reports.items()}
    speeds = sorted({v for g in grids.values() for v in g})
    head = (
        "| grid speed (nominal m/s) | "
        + " | ".join(f"{n}: balanced (survived)" for n in names)
        + " |"
    )
    lines = [head, "|" + "---|" * (len(names) + 1)]
    for v in speeds:
        cells = []
        for n in names:
            s, sv, k = grids[n].get(v, (math.nan, math.nan, 0))
            cells.append(f"{s:.1%} ({sv:.1%}) of {k}")
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    allr = {n: summarize(r)["overall"] for n, r in reports.items()}
    lines.append(
        "| all | "
        + " | ".join(
            f"{allr[n]['success']:.1%} ({allr[n]['survival']:.1%}) of {allr[n]['episodes']}"
            for n in names
        )
        + " |"
    )
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents heldout", description=__doc__.split("\n\n")[1]
    )
    ap.add_argument(
        "--policy",
        nargs="+",
        metavar="P",
        help=f"trained runs/models or lqr, lqr-nominal (default: {' '.join(DEFAULT_POLICIES)})",
    )
    ap.add_argument("--bicycles", type=Path, default=HELD_OUT_FILE, metavar="FILE")
    ap.add_argument("-n", type=int, default=None, help="use the first n bicycles")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per bicycle and speed")
    ap.add_argument("--seed", type=int, default=9_600_000)
    ap.add_argument("--max-roll", type=float, default=3.0, metavar="DEG")
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--draw", type=Path, metavar="FILE", help="draw the held-out set into FILE and exit"
    )
    ap.add_argument(
        "--draw-seed",
        type=int,
        default=HELD_OUT_SEED,
        help="seed of --draw (another seed draws a validation set: choose "
        "between candidate policies on it, never on the held-out set)",
    )
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--env",
        default=HELDOUT_ENV_ID,
        metavar="ID",
        help=f"the task the bicycles are ridden on (default {HELDOUT_ENV_ID}; the v0 "
        f"policies: {ENV_ID})",
    )
    ap.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also load SB3 .zip/.pkl policy files: they are pickles, and loading "
        "one runs the code it holds (only for files you trust; python -m "
        "cpa_gym_agents.policies.export converts one)",
    )
    return ap


def _load_policies(ap, a) -> dict:
    """--policy's policies by name (a baseline stays its name: built per bicycle)."""
    shipped = shipped_policies()
    policies = {}
    for spec in a.policy or DEFAULT_POLICIES:
        if spec in BASELINES:
            policies[spec] = spec
            continue
        path = shipped.get(spec, spec)
        try:
            policies[str(spec)] = load_policy(path, trust_pickle=a.trust_pickle)
        except (OSError, ValueError, TypeError) as e:
            ap.error(f"--policy {spec}: {one_line(e)}")
    return policies


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = _parser()
    a = ap.parse_args(argv)
    if a.n is not None and a.n < 1:
        ap.error(f"-n must be >= 1, got {a.n}")
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    if not (math.isfinite(a.max_roll) and 0 <= a.max_roll < 30):
        ap.error(f"--max-roll must lie in [0, 30) degrees, got {a.max_roll}")
    if a.draw is not None:
        bikes = draw_heldout(a.n or HELD_OUT_N, a.draw_seed)
        save_heldout(a.draw, bikes, a.draw_seed)
        print(f"wrote {len(bikes)} bicycles to {a.draw}")
        return 0
    try:
        bikes = load_heldout(a.bicycles)
    except (OSError, ValueError, KeyError, TypeError) as e:
        ap.error(f"--bicycles: {one_line(e)}")
    bikes = bikes[: a.n] if a.n else bikes
    policies = _load_policies(ap, a)
    reports = evaluate_heldout(
        policies, bikes, a.episodes, a.seed, a.max_roll, progress=not a.no_progress, env_id=a.env
    )
    kind = "held-out bicycles" if a.bicycles.resolve() == HELD_OUT_FILE.resolve() else "bicycles"
    print(
        f"{a.env}: {len(bikes)} {kind} ({a.bicycles}), ±{a.max_roll:g}° initial roll, "
        f"{a.episodes} episodes per bicycle and grid speed"
    )
    print(format_heldout(reports))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(
            json.dumps(
                {
                    "bicycles": str(a.bicycles),
                    "episodes": a.episodes,
                    "seed": a.seed,
                    "max_roll_deg": a.max_roll,
                    "results": reports,
                },
                indent=0,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
