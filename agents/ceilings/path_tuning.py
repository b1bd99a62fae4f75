"""Choose the look-ahead of the ``path-lqr`` baseline by measurement, on random courses.

For each look-ahead ``L0 + T v`` of a grid, ``path-lqr`` rides ``--episodes`` random
courses (``course="random"``, seeds from ``--seed``, which no evaluation uses) at each
speed; the score is the mean RMS lateral error over the course, with an unfinished episode
counted as the off-course distance (2 m). Prints the grid, best first.

    python -m cpa_gym_agents path-tuning --episodes 16
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from cpa_gym.envs import PATH_ENV_ID

from ..policies.registry import make_baseline
from ..rollouts.paths import evaluate_path
from ..tasks import make_env

__all__ = ["score", "main"]

#: Seeds of the tuning episodes: apart from every evaluation's (those start at 5,000,000).
TUNING_SEED = 7_000_000
SPEEDS = (0.8, 1.5, 2.5, 3.5)


def score(
    lookahead: float, lookahead_time: float, episodes: int, seed: int, speeds=SPEEDS
) -> tuple[float, float]:
    """(mean score (m), completion) of path-lqr with this look-ahead on random courses."""
    pol = make_baseline("path-lqr", make_env(PATH_ENV_ID))
    pol.lookahead, pol.lookahead_time = lookahead, lookahead_time
    scores, done = [], []
    for k, v in enumerate(speeds):
        r = evaluate_path(pol, "random", v, episodes, seed + 1000 * k)
        fin = np.array([x == "finished" for x in r.reasons])
        scores.append(np.where(fin, r.rms_lateral, 2.0))
        done.append(fin)
    return float(np.mean(scores)), float(np.mean(done))


def main(argv=None) -> int:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents path-tuning",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--episodes", type=int, default=16, help="per speed (default 16)")
    ap.add_argument("--seed", type=int, default=TUNING_SEED)
    ap.add_argument("--lookahead", type=float, nargs="+", default=[0.5, 1.0, 1.5, 2.0, 3.0])
    ap.add_argument(
        "--lookahead-time", type=float, nargs="+", default=[0.0, 0.2, 0.4, 0.8, 1.2, 1.6, 2.0]
    )
    a = ap.parse_args(argv)
    t0 = time.time()
    rows = []
    for L0, T in itertools.product(a.lookahead, a.lookahead_time):
        s, c = score(L0, T, a.episodes, a.seed)
        rows.append((s, c, L0, T))
        print(
            f"L0 {L0:4.2f} m  T {T:4.2f} s: score {s:.3f} m, finished {100 * c:.0f} %", flush=True
        )
    print(
        f"\nbest first ({a.episodes} random courses per speed, speeds "
        f"{', '.join(f'{v:g}' for v in SPEEDS)} m/s, seeds from {a.seed}; "
        f"{time.time() - t0:.0f} s):"
    )
    for s, c, L0, T in sorted(rows):
        print(f"  L0 {L0:4.2f} m  T {T:4.2f} s  score {s:.3f} m  finished {100 * c:.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
