"""The -v0 episodes that tests/test_heading.py compares with those recorded before the -v1
tasks were added: single- and vector-env episodes under seeded random actions, as arrays.

Recorded with ``python tests/v0_episodes.py tests/data/v0_episodes_before_v1.npz`` in a checkout of
95c16b7^ (the commit before the -v1 tasks; ``PYTHONPATH`` set to that checkout), on a 2-core Intel
Xeon @ 2.00 GHz (family 6 model 85, AVX-512), numba 0.68.1. Arrays instead of a hash because the
last bits differ between CPUs (glibc picks its libm routines by the CPU's features): the file
records the CPU (``cpu``, ``cpa_gym_agents.provenance.cpu_model``), and the test asks for the same
bits on that CPU and a relative 1e-9 on others."""

import sys

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401

CASES = {
    "CPABicycle-v0": {},
    "CPABicycle-v0 obs_noise": {"obs_noise": 0.01, "time_limit": 1.0},
    "CPABicycleFullRange-v0": {"time_limit": 2.0},
    "CPABicycleFullRange-v0 param_spread": {
        "param_spread": 0.2,
        "observe_params": True,
        "time_limit": 1.0,
    },
}
KEYS = ("reward_speed", "reward_roll", "reward_effort", "reward_upright", "speed")


def episodes(env_id, kw, seed=7, n_steps=200, n_envs=3):
    env = gym.make(env_id, **kw)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows, flags = [], []

    def row(obs, info, r=np.nan):
        rows.append(
            np.concatenate(
                [
                    np.asarray(obs, float),
                    info["state"],
                    [info["energy"], *(info[k] for k in KEYS), r],
                ]
            )
        )

    row(obs, info)
    for _ in range(n_steps):
        obs, r, term, trunc, info = env.step(0.3 * rng.standard_normal(2))
        row(obs, info, r)
        flags.append([term, trunc])
        if term or trunc:
            obs, info = env.reset()
            row(obs, info)
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **kw)
    obs, info = venv.reset(seed=seed)
    vrows, vflags = [obs.copy()], []
    for _ in range(n_steps):
        obs, r, term, trunc, info = venv.step(0.3 * rng.standard_normal((n_envs, 2)))
        vrows.append(np.concatenate([obs, r[:, None], info["state"]], axis=1))
        vflags.append(np.stack([term, trunc], axis=1))
    return dict(
        single=np.array(rows),
        single_flags=np.array(flags),
        vector_first=vrows[0],
        vector=np.array(vrows[1:]),
        vector_flags=np.array(vflags),
    )


def record(path) -> int:
    """Write every case's arrays to ``path`` (npz); returns how many numbers."""
    from cpa_gym_agents.provenance import cpu_model

    out = {"cpu": np.array(cpu_model())}
    for name, kw in CASES.items():
        for k, v in episodes(name.split()[0], kw).items():
            out[f"{name}/{k}"] = v
    np.savez_compressed(path, **out)
    return sum(v.size for k, v in out.items() if k != "cpu")


if __name__ == "__main__":
    print("wrote", sys.argv[1], record(sys.argv[1]), "numbers")
