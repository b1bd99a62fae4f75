"""Step rates of CPABicycleFullRange-v1 with the actuator and sensor keywords on against the
same task without them, measured side by side in one process (single env and the native
vector env).

    python benchmarks/bench_disturbances.py [--seconds 1] [--rounds 5] [--num-envs 256] [--each]
        [--imu]

The disturbances: ``action_delay=1``, ``actuator_tau=0.03``, ``torque_rate_limit=30``,
``obs_noise=0.01``, ``obs_bias=0.01``, ``obs_delay=1``, ``push_force=20`` (0.1 s pulses every
2 s on average: about 5 % of the steps pushed). Rounds alternate between the two
configurations and each keeps its best round, so a burst of load from elsewhere does not
land on one side only; the ratio (with / without) is what to compare across machines.
``--each``: also every disturbance alone against none (native vector env). ``--imu``: also
``observation="imu"`` against the state's observation (single and native vector env).
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401

ENV_ID = "CPABicycleFullRange-v1"
DISTURBANCES = {
    "action_delay": 1,
    "actuator_tau": 0.03,
    "torque_rate_limit": 30.0,
    "obs_noise": 0.01,
    "obs_bias": 0.01,
    "obs_delay": 1,
    "push_force": 20.0,
}


def _rate(env, actions, seconds, vector):
    env.reset(seed=0)
    n, t0, k = 0, time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        for _ in range(256):
            _, _, term, trunc, _ = env.step(actions[k % len(actions)])
            k += 1
            if not vector and (term or trunc):
                env.reset()
        n += 256
    return n * (actions.shape[1] if vector else 1) / (time.perf_counter() - t0)


def main(argv=None):
    """Print the rates with and without the disturbances, and their ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--each", action="store_true", help="also each disturbance alone")
    ap.add_argument("--imu", action="store_true", help='also observation="imu" against none')
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"{platform.processor() or platform.machine()}; {ENV_ID}; best of {a.rounds} rounds")
    _compare(a, rng, {}, DISTURBANCES)
    if a.each:
        each(a, rng)
    if a.imu:
        _compare(a, rng, {}, {"observation": "imu"}, ("state", "imu"))


def _compare(a, rng, without, with_, names=("without", "with")):
    """Single and native vector env: the rates of ``without`` and ``with_`` side by side."""
    for vector in (False, True):
        if vector:
            make = lambda **kw: gym.make_vec(  # noqa: E731
                ENV_ID, num_envs=a.num_envs, vectorization_mode="vector_entry_point", **kw
            )
            actions = rng.uniform(-1, 1, (64, a.num_envs, 2))
        else:
            make = lambda **kw: gym.make(ENV_ID, **kw)  # noqa: E731
            actions = rng.uniform(-1, 1, (4096, 2))
        envs = {names[0]: make(**without), names[1]: make(**with_)}
        best = dict.fromkeys(envs, 0.0)
        for env in envs.values():  # compile and warm up
            _rate(env, actions, 0.2, vector)
        for _ in range(a.rounds):
            for name, env in envs.items():
                best[name] = max(best[name], _rate(env, actions, a.seconds, vector))
        kind = f"vector env, {a.num_envs} envs" if vector else "single env"
        b0, b1 = best[names[0]], best[names[1]]
        print(f"{kind}: {b0:,.0f} steps/s {names[0]}, {b1:,.0f} {names[1]}: ratio {b1 / b0:.2f}")


def each(a, rng):
    """Every disturbance alone against none, native vector env, alternating rounds."""
    actions = rng.uniform(-1, 1, (64, a.num_envs, 2))
    cfgs = {"none": {}, **{k: {k: v} for k, v in DISTURBANCES.items()}}
    envs = {
        k: gym.make_vec(ENV_ID, num_envs=a.num_envs, vectorization_mode="vector_entry_point", **kw)
        for k, kw in cfgs.items()
    }
    for env in envs.values():
        _rate(env, actions, 0.2, True)
    best = dict.fromkeys(envs, 0.0)
    for _ in range(a.rounds):
        for k, env in envs.items():
            best[k] = max(best[k], _rate(env, actions, a.seconds, True))
    for k, r in best.items():
        print(f"  {k:<18} {r:12,.0f} steps/s  {r / best['none']:.2f} x none")


if __name__ == "__main__":
    main()
