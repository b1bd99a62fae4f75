"""Steps per second of CPABicycle-v0 against CartPole-v1, and of the native vector env.

    PYTHONPATH=. python benchmarks/bench_env.py [--seconds 2]

Goals: the single env (through ``gymnasium.make``, random actions) at least half of
CartPole-v1's rate; the vector env at N = 256 at least 4x the single env per env-step.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401  (registers CPABicycle-v0)


def rate_single(env, seconds, sample_in_loop, seed=0):
    """Env steps per second with uniformly random actions (resetting on episode end)."""
    rng = np.random.default_rng(seed)
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        pool = rng.integers(0, space.n, 4096)
    else:
        pool = rng.uniform(space.low, space.high, (4096,) + space.shape).astype(space.dtype)
    env.reset(seed=seed)
    n, t0 = 0, time.perf_counter()
    while True:
        for k in range(1024):
            a = space.sample() if sample_in_loop else pool[k]
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        n += 1024
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n / dt


def rate_vector(venv, seconds, seed=0):
    """Env steps per second (num_envs x vector steps per second); NEXT_STEP autoreset."""
    rng = np.random.default_rng(seed)
    N = venv.num_envs
    pool = rng.uniform(-1, 1, (64, N, 2)).astype(np.float32)
    venv.reset(seed=seed)
    n, t0 = 0, time.perf_counter()
    while True:
        for k in range(64):
            venv.step(pool[k])
        n += 64
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n * N / dt


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="timing per measurement")
    args = ap.parse_args()
    s = args.seconds

    # warm up numba (compiled kernels load from cache or compile here, not in the timing)
    t0 = time.perf_counter()
    warm = gym.make("CPABicycle-v0")
    warm.reset(seed=0)
    warm.step(warm.action_space.sample())
    v = gym.make_vec("CPABicycle-v0", num_envs=2)
    v.reset(seed=0)
    v.step(v.action_space.sample())
    print(f"warm-up (numba load/compile, weave speed): {time.perf_counter() - t0:.2f} s")

    cart = gym.make("CartPole-v1")
    bike = gym.make("CPABicycle-v0")
    print("\nsingle env through gymnasium.make, random actions")
    res = {}
    rounds = 5  # alternate the two envs in short rounds and keep each one's best rate, so a
    #            burst of load from elsewhere on the machine does not land on one side only
    for label, inloop in (("pre-drawn actions", False), ("action_space.sample() per step", True)):
        rc = rb = 0.0
        for _ in range(rounds):
            rc = max(rc, rate_single(cart, s / rounds, inloop))
            rb = max(rb, rate_single(bike, s / rounds, inloop))
        res[inloop] = rb
        print(f"  {label:32s} CartPole-v1 {rc:9.0f} steps/s   CPABicycle-v0 {rb:9.0f} steps/s"
              f"   ratio {rb / rc:.2f}  (goal >= 0.5)")
    for sub in (2,):
        e = gym.make("CPABicycle-v0", substeps=sub)
        rb = rate_single(e, s, False)
        rc = rate_single(cart, s, False)
        print(f"  (for reference, substeps={sub} instead of 4: {rb:9.0f} steps/s, ratio "
              f"{rb / rc:.2f})")
    single = res[False]

    print("\nnative vector env (gymnasium.make_vec), env-steps per second")
    for N in (1, 16, 256):
        venv = gym.make_vec("CPABicycle-v0", num_envs=N)
        r = max(rate_vector(venv, s / 3) for _ in range(3))
        print(f"  N = {N:4d}: {r:10.0f} env-steps/s   {r / single:5.2f} x single env"
              + ("   (goal >= 4)" if N == 256 else ""))
        venv.close()

    try:
        from cpa_gym.envs.sb3 import make_sb3_vec_env
    except ImportError:
        return
    print("\nSB3 VecEnv, env-steps per second")
    for N in (16, 256):
        venv = make_sb3_vec_env(N, seed=0)
        venv.reset()
        rng = np.random.default_rng(0)
        pool = rng.uniform(-1, 1, (64, N, 2)).astype(np.float32)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < s:
            for k in range(64):
                venv.step(pool[k])
            n += 64
        r = n * N / (time.perf_counter() - t0)
        print(f"  N = {N:4d}: {r:10.0f} env-steps/s   {r / single:5.2f} x single env")


if __name__ == "__main__":
    main()
