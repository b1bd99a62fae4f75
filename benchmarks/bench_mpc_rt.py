"""Time per control step of ``mpc-rt`` (one SQP step) beside ``mpc`` (IPOPT to convergence),
on the same episodes of ``CPABicycleFullRange-v1``, measured side by side in one process on
one core (numba and the BLAS limited to one thread).

Every control step's computation is timed inside the policy (``step_times``: observation to
action); the episode's first step of ``mpc-rt`` is its cold start (IPOPT once) and is
counted like any other. Prints median, 99th percentile and largest time per step for each,
and the ratio of the medians.

    python benchmarks/bench_mpc_rt.py [--speed 0.56] [--episodes 2] [--seed 8000000]
        [--steps 500] [--skip-mpc] [--friction MU]

With ``--friction`` both ride a road of that coefficient and keep its friction cones (``mpc``
at every stage, ``mpc-rt`` at its nodes), and ``mpc-rt`` rides the grippy road too, so that the
cost of its friction rows is a ratio taken in the same run.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from cpa_gym_agents.policies.registry import make_baseline  # noqa: E402
from cpa_gym_agents.provenance import cpu_model  # noqa: E402
from cpa_gym_agents.tasks import make_env  # noqa: E402


def ride(name, speed, episodes, seed, steps, friction=None):
    """(per-step times (s), episodes balanced-or-alive at the end) of baseline ``name``."""
    kw = {"init_roll": np.radians(20.0)}
    if friction is not None:
        kw["friction"] = friction
    env = make_env("CPABicycleFullRange-v1", kw)
    pol = make_baseline(name, env)
    alive = 0
    times = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e, options={"target_speed": speed})
        for t in range(steps):
            s = time.perf_counter()
            a, _ = pol.predict(obs, episode_start=np.array([t == 0]))
            times.append(time.perf_counter() - s)
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
        alive += not term
    return np.array(times), alive


def main(argv=None):
    """Time both baselines on the same episodes and print the comparison."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speed", type=float, default=0.56)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=8000000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--skip-mpc", action="store_true", help="time mpc-rt only")
    ap.add_argument("--friction", type=float, help="the road's friction coefficient")
    a = ap.parse_args(argv)
    print(
        f"CPU: {cpu_model()}; one thread; {a.episodes} episodes of <= {a.steps} steps "
        f"at {a.speed} m/s" + ("" if a.friction is None else f", friction {a.friction}")
    )
    med = {}
    runs = [("mpc-rt", a.friction)] + ([] if a.skip_mpc else [("mpc", a.friction)])
    if a.friction is not None:
        runs.append(("mpc-rt", None))
    for name, mu in runs:
        t, alive = ride(name, a.speed, a.episodes, a.seed, a.steps, mu)
        key = name + ("" if mu is None else f" (friction {mu:g})")
        med[key] = np.median(t)
        print(
            f"{key:22s} {len(t):5d} steps: median {1e3 * med[key]:6.1f} ms, 99th percentile "
            f"{1e3 * np.percentile(t, 99):6.1f} ms, largest {1e3 * t.max():6.1f} ms "
            f"({alive}/{a.episodes} episodes not terminated)"
        )
    rt, road = "mpc-rt", f" (friction {a.friction:g})" if a.friction is not None else ""
    if not a.skip_mpc:
        print(f"median time per step, mpc / mpc-rt: {med['mpc' + road] / med[rt + road]:.1f}x")
    if road:
        print(
            f"median time per step, mpc-rt with / without friction rows: "
            f"{med[rt + road] / med[rt]:.2f}x"
        )


if __name__ == "__main__":
    main()
