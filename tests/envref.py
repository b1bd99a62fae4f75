"""Shared test references: what NEXT_STEP autoreset over independent single envs produces,
and what ``info["friction_demand"]`` may hold."""

import numpy as np

from cpa_gym.envs import CPABicycleEnv


def check_friction_demand(demand, forces, path="info['friction_demand']"):
    """|horizontal| / normal force of ``forces`` (..., 2, 3): finite and non-negative where
    the normal force is positive, +inf where it is not (the ground would have to hold the
    wheel down: no friction coefficient does), never nan."""
    demand, forces = np.asarray(demand, np.float64), np.asarray(forces, np.float64)
    normal = forces[..., 2]
    assert np.all(np.isfinite(forces)), path
    assert np.all(np.isfinite(demand[normal > 0])) and np.all(demand >= 0), path
    assert np.all(np.isposinf(demand[normal <= 0])), path


def next_step_reference(kw, seed, row_opts, actions):
    """Single envs, sub-env i reset with seed + i and options row_opts[i], stepped with
    actions[t][i]; a finished env is reset on the next step (reward 0, flags False), as a
    NEXT_STEP vector env does. Returns (the first (obs, info) per env, steps[t][i])."""
    envs = [CPABicycleEnv(**kw) for _ in row_opts]
    first = [
        e.reset(seed=seed + i, options=o)
        for i, (e, o) in enumerate(zip(envs, row_opts, strict=False))
    ]
    done = [False] * len(envs)
    steps = []
    for a in actions:
        row = []
        for i, e in enumerate(envs):
            if done[i]:
                o, info = e.reset()
                row.append((o, 0.0, False, False, info))
            else:
                row.append(e.step(a[i]))
        done = [x[2] or x[3] for x in row]
        steps.append(row)
    return first, steps
