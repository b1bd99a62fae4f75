"""Determinism: the same seed gives bit-identical episodes (observations, rewards, flags and
info["state"]) in the single env, the native vector env, a fresh interpreter, and Gymnasium's
AsyncVectorEnv (worker processes) of CPABicycle-v0."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401  (registration)
from cpa_gym.envs import CPABicycleVectorEnv

ROOT = Path(__file__).resolve().parents[1]

# Executed here and in a subprocess: a seeded run of several episodes (with autoresets at
# the env's own time limit, and capsizes from the random actions), hashed.
DIGEST_CODE = r"""
import hashlib
import numpy as np
from cpa_gym.envs import CPABicycleEnv

def single_digest(seed, n_steps, **kw):
    env = CPABicycleEnv(**kw)
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed + 12345)
    h.update(obs.tobytes()); h.update(info["state"].tobytes())
    ends = []
    for t in range(n_steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1.0, 1.0, 2))
        h.update(obs.tobytes()); h.update(np.float64(r).tobytes())
        h.update(bytes([term, trunc])); h.update(info["state"].tobytes())
        if term or trunc:
            ends.append(info["reason"])
            h.update(info["reason"].encode())
            obs, info = env.reset()
            h.update(obs.tobytes()); h.update(info["state"].tobytes())
    return h.hexdigest(), ends
"""
KW = {"obs_noise": 0.01, "time_limit": 1.0, "speed_range": (2.0, 3.0)}
SEED, STEPS = 2024, 400

namespace: dict = {}
exec(DIGEST_CODE, namespace)
single_digest = namespace["single_digest"]


def test_same_seed_same_digest_in_process():
    d1, ends = single_digest(SEED, STEPS, **KW)
    d2, _ = single_digest(SEED, STEPS, **KW)
    assert d1 == d2
    assert len(ends) >= 3, ends  # several episodes, through resets
    assert single_digest(SEED + 1, STEPS, **KW)[0] != d1


def test_same_seed_same_digest_in_a_fresh_interpreter():
    here, ends = single_digest(SEED, STEPS, **KW)
    code = DIGEST_CODE + f"\nprint(single_digest({SEED}, {STEPS}, **{KW!r})[0])\n"
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        PYTHONHASHSEED="123",
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=str(ROOT),
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == here


def vector_rollout(venv, seed, actions):
    obs, info = venv.reset(seed=seed)
    traj = [(obs, info["state"])]
    for a in actions:
        obs, r, term, trunc, info = venv.step(a)
        reason = info["reason"].copy() if "reason" in info else None
        traj.append((obs, info["state"], r, term, trunc, reason))
    return traj


def assert_same_traj(a, b):
    assert len(a) == len(b)
    for t, (x, y) in enumerate(zip(a, b, strict=False)):
        for u, v in zip(x[:5], y[:5], strict=False):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v), err_msg=f"step {t}")
        if len(x) > 5:
            rx, ry = x[5], y[5]
            ended = x[3] | x[4]
            if ended.any():
                assert rx is not None and ry is not None, t
                assert list(rx[ended]) == list(ry[ended]), t
            else:
                assert rx is None or not any(rx), t


def test_vector_env_same_seed_same_episodes():
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (150, 16, 2))
    a = vector_rollout(CPABicycleVectorEnv(num_envs=16, **KW), 77, actions)
    b = vector_rollout(CPABicycleVectorEnv(num_envs=16, **KW), 77, actions)
    assert_same_traj(a, b)
    assert sum(int((x[3] | x[4]).sum()) for x in a[1:]) >= 16


def make_env():
    return gym.make("cpa_gym:CPABicycle-v0", max_episode_steps=50, **KW)


def test_async_vector_env_matches_native_vector_env():
    n, seed, T = 3, 500, 120
    rng = np.random.default_rng(4)
    actions = rng.uniform(-1, 1, (T, n, 2)).astype(np.float32)
    native = vector_rollout(CPABicycleVectorEnv(num_envs=n, **KW), seed, actions)
    avec = gym.vector.AsyncVectorEnv([make_env] * n, context="spawn")
    try:
        assert avec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
        remote = vector_rollout(avec, seed, actions)
    finally:
        avec.close()
    assert_same_traj(native, remote)
    ends = [r for x in native[1:] if x[5] is not None for r in x[5] if r]
    assert "time_limit" in ends and len(ends) >= 2 * n, ends
