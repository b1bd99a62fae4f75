"""The largest single push each controller survives, beside the push ceiling.

    python -m cpa_gym_agents single-pushes [--policies SPEC ...] [--speeds V ...]
        [--duration S] [--episodes N] [--seed S] [--env-kwargs JSON] [--json OUT]

From upright straight running at a grid speed (roll, steer and rates zero), one scripted
pulse (the reset option ``push``) of ``--duration`` s acts at t = 1 s on
``CPABicycleFullRange-v1`` without any other disturbance, the question
``python -m cpa_gym.analysis pushes`` answers for every controller at once (there at t = 0;
upright running is the same state a second later). A force is survived when every one of
``--episodes`` episodes ends upright (the evaluation's ``upright``: balanced without its
heading criterion); the largest survived force is found by a ladder of 5 N, then bisection
to 1 N, pushing to the left (the policies are mirror-symmetric). ``--env-kwargs`` adds task
keywords to the ride (e.g. ``CPABicycleRealistic-v1``'s actuators and road, beside the push
ceiling of the same ``--action-delay``, ``--actuator-tau``, ``--torque-rate-limit`` and
``--friction``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..ceilings.states import FULL_RANGE_SPEEDS
from ..cli import json_object, one_line, prog
from ..policies.registry import make_policy, policy_name
from ..rollouts.episodes import evaluate
from ..rundir import atomic_write
from ..task_ids import CEILING_ENV_ID
from ..tasks import make_env

__all__ = ["largest_single_push", "single_push_report", "main"]

_UPRIGHT = {"alpha": 0.0, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0}
STEP, TOL, MAX_FORCE = 5.0, 1.0, 400.0


def largest_single_push(
    policy, speed, duration, episodes, seed, env_kwargs=None
) -> tuple[float, float]:
    """(largest survived force, smallest failed force), N, of ``policy`` at ``speed`` (on the
    task with ``env_kwargs``)."""
    kw = dict(env_kwargs or {})

    def survives(force):
        opts = {**_UPRIGHT, "push": {"time": 1.0, "force": force, "duration": duration}}
        res = evaluate(policy, episodes, seed, kw, [speed], env_id=CEILING_ENV_ID, options=opts)
        return all(r["upright"] for r in res)

    lo, hi, ladder = 0.0, MAX_FORCE, True
    while hi - lo > TOL:
        f = lo + STEP if ladder and lo + STEP < hi else 0.5 * (lo + hi)
        if survives(f):
            lo = f
        else:
            hi, ladder = f, False
    return lo, hi


def single_push_report(specs, speeds, duration, episodes, seed, log=print, env_kwargs=None) -> dict:
    """{"duration_s", "episodes", "speeds", "env_kwargs", "policies": {name: {"max_push_N",
    "bracket_N"}}}."""
    kw = dict(env_kwargs or {})
    env = make_env(CEILING_ENV_ID, kw)
    out: dict = {"duration_s": duration, "episodes": episodes, "speeds": list(speeds)}
    out["env_kwargs"] = kw
    out["policies"], taken = {}, set()
    for spec in specs:
        policy = make_policy(spec, env)
        name = policy_name(spec, policy, taken)
        taken.add(name)
        brackets = [largest_single_push(policy, v, duration, episodes, seed, kw) for v in speeds]
        out["policies"][name] = {
            "max_push_N": [b[0] for b in brackets],
            "bracket_N": [list(b) for b in brackets],
        }
        log(f"{name:<14} " + " ".join(f"{b[0]:6.1f}" for b in brackets))
    return out


def main(argv=None) -> int:
    """The command line; returns the exit status."""
    ap = argparse.ArgumentParser(prog=prog("single-pushes"), description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=["lqr"], metavar="SPEC")
    ap.add_argument("--speeds", type=float, nargs="+", default=list(FULL_RANGE_SPEEDS))
    ap.add_argument("--duration", type=float, default=0.1, help="s (default %(default)s)")
    ap.add_argument("--episodes", type=int, default=5, help="per force (default %(default)s)")
    ap.add_argument("--seed", type=int, default=7_200_000)
    ap.add_argument(
        "--env-kwargs", type=json_object, default={}, help="task keywords of the rides (JSON)"
    )
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    try:
        make_env(CEILING_ENV_ID, a.env_kwargs).close()
    except (TypeError, ValueError) as e:
        ap.error(f"--env-kwargs: {one_line(e)}")
    rep = single_push_report(
        a.policies, a.speeds, a.duration, a.episodes, a.seed, env_kwargs=a.env_kwargs
    )
    if a.json:
        text = json.dumps(rep, indent=1)
        atomic_write(Path(a.json), lambda tmp: tmp.write_text(text))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
