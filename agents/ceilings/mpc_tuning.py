"""The MPC's horizon, by measurement: for each horizon, the largest initial roll the ``mpc`` brings
into the recovery box at 3 s (``cpa_gym_agents.ceilings.roll.bisect_recovered_roll``, 0.5 deg on [0,
--max-roll]) and its time per solve.

    python -m cpa_gym_agents mpc-tuning [--speed 0.56] [--horizons 20 40 60] [--max-roll 45]
                                [--heading-scales DEG ...]

``--heading-scales``: the Bryson scale of the heading error, one line per scale (at the first
horizon). ``--episode-seed S``: instead of the bisection, one evaluation episode of
``CPABicycleFullRange-v1`` from +-20 deg (``cpa_gym_agents.evaluation.evaluate``'s seed S) at
``--speed``, and its RMS heading error over the last 2 s."""

from __future__ import annotations

import argparse
import math
import time

from ..policies.mpc import HEADING_SCALE, MPCPolicy
from ..rollouts.episodes import evaluate
from ..task_ids import CEILING_ENV_ID
from ..tasks import make_vec_env
from .roll import bisect_recovered_roll


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents mpc-tuning", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--speed", type=float, default=0.56, help="target speed, m/s")
    p.add_argument(
        "--horizons",
        type=int,
        nargs="+",
        default=[20, 40, 60],
        help="prediction horizons, control steps",
    )
    p.add_argument("--max-roll", type=float, default=45.0, help="bisection's upper end, deg")
    p.add_argument(
        "--heading-scales",
        type=float,
        nargs="*",
        default=[],
        metavar="DEG",
        help="heading-error scales to compare (at the first horizon)",
    )
    p.add_argument(
        "--episode-seed",
        type=int,
        metavar="S",
        help="ride one +-20 deg evaluation episode (seed S) instead of bisecting",
    )
    return p


def _episode_result(mpc, a) -> str:
    """One +-20 deg evaluation episode (seed ``a.episode_seed``) at ``a.speed``, in words."""
    r = evaluate(
        mpc, 1, a.episode_seed, {"init_roll": math.radians(20.0)}, [a.speed], env_id=CEILING_ENV_ID
    )[0]
    return (
        f"seed {a.episode_seed}: {'upright' if r['upright'] else 'not upright'}, "
        f"{r['heading_rms_deg']:.2f} deg RMS heading error over the last 2 s"
    )


def main(argv=None) -> int:
    """Print one line per horizon (or per heading scale)."""
    a = _parser().parse_args(argv)
    venv = make_vec_env(CEILING_ENV_ID, 1, {})
    runs = (
        [(a.horizons[0], h) for h in a.heading_scales]
        if a.heading_scales
        else [(h, math.degrees(HEADING_SCALE)) for h in a.horizons]
    )
    for steps, scale in runs:
        mpc = MPCPolicy.from_env(venv, horizon_steps=steps, heading_scale=math.radians(scale))
        t = time.perf_counter()
        if a.episode_seed is not None:
            what = _episode_result(mpc, a)
        else:
            lo, hi = bisect_recovered_roll(mpc, a.speed, 3.0, 0.5, a.max_roll)
            what = f"recovers {lo:.2f} deg (not {hi:.2f})"
        print(
            f"{a.speed:g} m/s, horizon {steps} steps, heading scale {scale:g} deg: {what}; "
            f"{mpc.seconds / mpc.solves * 1e3:.0f} ms per solve, {mpc.failures} of "
            f"{mpc.solves} solves unfinished; {time.perf_counter() - t:.0f} s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
