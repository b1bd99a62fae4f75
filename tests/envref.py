"""Shared test reference: what NEXT_STEP autoreset over independent single envs produces."""

from cpa_gym.envs import CPABicycleEnv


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
