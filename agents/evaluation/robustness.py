"""The robustness matrix: each controller's balanced rate per grid speed with one real-world
disturbance at a time (actuators and sensors: the task keywords of ``CPABicycleEnv``).

    python -m cpa_gym_agents robustness [--policies SPEC ...] [--episodes N] [--seed S]
        [--speeds V ...] [--starts SET] [--rows NAME ...] [--json OUT] [--markdown OUT]
        [--figure PNG]
    python -m cpa_gym_agents robustness --from-json REPORT [--markdown OUT] [--figure PNG]

Rows (``ROWS``): none, then each disturbance alone at two levels, the first what a small
instrumented bicycle has, the second a poor one:

- ``action_delay`` 1 and 3 steps (20, 60 ms): the command acts one control period later
  when it is sent at the next tick of a 50 Hz loop; three for a slow bus;
- ``actuator_tau`` 0.02 and 0.05 s: a small DC motor with a current-controlled driver
  reaches its torque in tens of milliseconds;
- ``torque_rate_limit`` 20 and 5 N m/s: the full steer torque in 50 and 200 ms;
- ``obs_noise``: ``SENSOR_NOISE`` (rad, rad/s, m/s: a MEMS gyro's 0.5 deg/s and an attitude
  estimate's 0.3 deg, an encoder's 0.1 deg of steer, 2 cm/s of wheel speed) and 5 times it;
- ``obs_bias``: ``SENSOR_BIAS`` (an attitude estimate's 1 deg and a gyro's 0.5 deg/s of
  offset, 0.5 deg of steer zero, 1 % of speed) per episode, and 3 times it;
- ``obs_delay`` 1 and 3 steps;
- pushes (``push_force``) of up to 10 and 20 N for 0.1 s, every 2 s on average (the push
  ceiling, ``python -m cpa_gym.analysis pushes``, says what any controller could survive);
- ``realistic``: every level of ``CPABicycleRealistic-v1`` at once (``cpa_gym.envs.realistic``).

Each controller rides on the task it was trained on (baselines and the ``realistic`` policy,
whose own task is the ``realistic`` row: ``CPABicycleFullRange-v1``)
from the start set ``--starts`` of ``friction.START_SETS`` (default +-3 deg, where the LQR
balances every start without disturbances) at each grid speed its task's range holds;
episode k of a cell is seeded ``seed + k`` plus the speed's offset (``rollouts.episodes``),
so every row rides the same starts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cpa_gym.envs import REALISTIC_ENV_ID
from cpa_gym.envs.realistic import REALISTIC, SENSOR_BIAS, SENSOR_NOISE

from ..ceilings.states import FULL_RANGE_SPEEDS
from ..cli import prog
from ..policies.loading import PRETRAINED_DIR
from ..policies.registry import BASELINES, make_policy, policy_name, policy_task
from ..rollouts.episodes import evaluate
from ..rundir import atomic_write
from ..task_ids import CEILING_ENV_ID
from ..tasks import make_env, task_info
from .friction import START_SETS

__all__ = ["ROWS", "SENSOR_NOISE", "SENSOR_BIAS", "robustness_report", "main"]


def _times(v, k):
    return tuple(k * x for x in v)


#: The matrix's rows: name -> the task keywords of that row.
ROWS = {
    "none": {},
    "action_delay 1": {"action_delay": 1},
    "action_delay 3": {"action_delay": 3},
    "actuator_tau 0.02": {"actuator_tau": 0.02},
    "actuator_tau 0.05": {"actuator_tau": 0.05},
    "torque_rate_limit 20": {"torque_rate_limit": 20.0},
    "torque_rate_limit 5": {"torque_rate_limit": 5.0},
    "obs_noise x1": {"obs_noise": SENSOR_NOISE},
    "obs_noise x5": {"obs_noise": _times(SENSOR_NOISE, 5)},
    "obs_bias x1": {"obs_bias": SENSOR_BIAS},
    "obs_bias x3": {"obs_bias": _times(SENSOR_BIAS, 3)},
    "obs_delay 1": {"obs_delay": 1},
    "obs_delay 3": {"obs_delay": 3},
    "push 10 N": {"push_force": 10.0, "push_duration": 0.1, "push_interval": 2.0},
    "push 20 N": {"push_force": 20.0, "push_duration": 0.1, "push_interval": 2.0},
    # every level of CPABicycleRealistic-v1 at once (its starts are the --starts set's)
    "realistic": {k: v for k, v in REALISTIC.items() if k != "init_roll"},
}
#: The controllers of the default report: passive, the two LQRs and the shipped balance
#: policies.
DEFAULT_POLICIES = ("passive", "lqr", "lqi") + tuple(
    str(PRETRAINED_DIR / n) for n in ("full-range", "robust", "ppo", "realistic")
)


def _fit(kw: dict, n_obs: int) -> dict:
    """Per-quantity keywords cut to a task's observation (8 without a commanded heading)."""
    return {k: (v[:n_obs] if isinstance(v, tuple) else v) for k, v in kw.items()}


def _rates(results, grid, key) -> list:
    """The share of ``results`` with ``key`` true, per grid speed."""
    return [float(np.mean([x[key] for x in results if x["target_speed"] == v])) for v in grid]


def robustness_report(specs, episodes, seed, speeds, starts, rows, log=print) -> dict:
    """The report of ``main``: per controller, row and grid speed, the balanced rate and the
    upright rate (the balanced measure without its heading criterion)."""
    kw0, options = START_SETS[starts]
    if len(options) != 1:
        raise ValueError(f"--starts {starts!r}: the matrix takes a start set of one option")
    out: dict = {
        "seed": seed,
        "episodes": episodes,
        "starts": starts,
        "rows": {
            r: {k: list(v) if isinstance(v, tuple) else v for k, v in ROWS[r].items()} for r in rows
        },
        "policies": {},
    }
    taken: set = set()
    for spec in specs:
        task_id = policy_task([spec]) or CEILING_ENV_ID
        if task_id == REALISTIC_ENV_ID:  # its task is the "realistic" row: the rows on top of
            task_id = CEILING_ENV_ID  # the same task without them, as the baselines ride
        env = make_env(task_id)
        task, policy = task_info(env), make_policy(spec, env)
        name = policy_name(spec, policy, taken)
        taken.add(name)
        lo, hi = task.target_speeds
        grid = [v for v in speeds if lo - 1e-9 <= v <= hi + 1e-9]
        cells, upright = {}, {}
        for r in rows:
            kw = {**kw0, **_fit(ROWS[r], 9 if task.heading_task else 8)}
            # a baseline is designed for the task it rides (``lqi`` for the row's actuators)
            row_policy = make_policy(spec, make_env(task_id, kw)) if spec in BASELINES else policy
            res = evaluate(row_policy, episodes, seed, kw, grid, env_id=task_id, options=options[0])
            cells[r], upright[r] = _rates(res, grid, "success"), _rates(res, grid, "upright")
            log(f"{name:<12} {r:<22} " + " ".join(f"{100 * x:5.1f}" for x in cells[r]))
        out["policies"][name] = {
            "task": task_id,
            "speeds": grid,
            "balanced": cells,
            "upright": upright,
        }
    return out


def markdown_tables(report: dict) -> str:
    """One table per controller: rows the disturbances, columns the grid speeds."""
    lines = []
    for name, pol in report["policies"].items():
        head = " | ".join(f"{v:g} m/s" for v in pol["speeds"])
        lines += [
            f"**{name}** on `{pol['task']}`, {report['starts']} starts "
            f"({report['episodes']} episodes per cell): balanced",
            "",
            f"| disturbance | {head} |",
            "|---|" + "---|" * len(pol["speeds"]),
        ]
        for r, rates in pol["balanced"].items():
            lines.append(f"| {r} | " + " | ".join(f"{100 * x:.0f} %" for x in rates) + " |")
        lines.append("")
    return "\n".join(lines)


def heat_map(report: dict, png: Path) -> Path:
    """The matrix as a heat map: rows the disturbances, one block of grid speeds per
    controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pols = report["policies"]
    rows = list(next(iter(pols.values()))["balanced"])
    blocks = [np.array([pol["balanced"][r] for r in rows]) for pol in pols.values()]
    width = sum(b.shape[1] for b in blocks)
    fig, ax = plt.subplots(figsize=(1.0 + 0.45 * width, 0.9 + 0.32 * len(rows)))
    M = np.hstack(blocks)
    im = ax.imshow(100 * M, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
    labels, x = [], 0
    for (name, pol), b in zip(pols.items(), blocks, strict=True):
        labels += [f"{v:g}" for v in pol["speeds"]]
        ax.text(x + b.shape[1] / 2 - 0.5, -0.9, name, ha="center", fontsize=8)
        x += b.shape[1]
        ax.axvline(x - 0.5, color="white", lw=2)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{100 * M[i, j]:.0f}", ha="center", va="center", fontsize=6)
    ax.set_xticks(range(width), labels, fontsize=7)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_xlabel("target speed (m/s)")
    fig.colorbar(im, ax=ax, label="balanced (%)", fraction=0.03)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog("robustness"), description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=list(DEFAULT_POLICIES), metavar="SPEC")
    ap.add_argument("--episodes", type=int, default=50, help="per cell (default %(default)s)")
    ap.add_argument("--seed", type=int, default=7_000_000)
    ap.add_argument("--speeds", type=float, nargs="+", default=list(FULL_RANGE_SPEEDS))
    ap.add_argument(
        "--starts",
        default="+-3 deg",
        choices=[k for k, (_, o) in START_SETS.items() if len(o) == 1],
    )
    ap.add_argument("--rows", nargs="+", choices=list(ROWS), default=list(ROWS))
    ap.add_argument("--json", metavar="OUT", help="write the report as JSON")
    ap.add_argument("--markdown", metavar="OUT", help="write its tables as Markdown")
    ap.add_argument("--from-json", metavar="REPORT", help="run nothing: an earlier --json")
    ap.add_argument("--figure", metavar="PNG", help="the matrix as a heat map")
    return ap


def main(argv=None) -> int:
    """The command line; returns the exit status."""
    ap = _parser()
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    if a.from_json:
        report = json.loads(Path(a.from_json).read_text())
    else:
        unknown = [s for s in a.policies if s not in BASELINES and not Path(s).exists()]
        if unknown:
            ap.error(f"no such policy: {', '.join(unknown)}")
        report = robustness_report(a.policies, a.episodes, a.seed, a.speeds, a.starts, a.rows)
    if a.json and not a.from_json:
        text = json.dumps(report, indent=1)
        atomic_write(Path(a.json), lambda tmp: tmp.write_text(text))
        print(f"wrote {a.json}")
    md = markdown_tables(report)
    if a.markdown:
        atomic_write(Path(a.markdown), lambda tmp: tmp.write_text(md))
    print(md)
    if a.figure:
        print(f"figure: {heat_map(report, Path(a.figure))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
