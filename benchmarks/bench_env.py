"""Step rates of CPABicycle-v0 (single env, native vector env, SB3 VecEnv) against
CartPole-v1's single-env rate, measured side by side in one process; also the single env
of CPABicycle-v1 and CPABicycleFullRange-v1.

    python benchmarks/bench_env.py [--seconds 1] [--rounds 5] [--sizes 1 16 256 1024]

Every rate is env-steps per second with uniformly random actions drawn before the timing
(``Box.sample()`` costs ~17 us, more than a step). Each measurement alternates short rounds
of CartPole and the environment under test and keeps each one's best round, so a burst of
load from elsewhere on the machine does not land on one side only. Ratios are against
``gymnasium.make("CartPole-v1")`` (wrapped, as users step it) in the same run.

Also reported: the non-physics overhead of a vector step per env-step (the step's time minus
the integrator's alone on the same batch), and the effect of ``num_threads``.
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401  (registers CPABicycle-v0)
from cpa_gym.integrate import erk_batch, erk_batch_threaded

#: The single environments timed (each against CartPole-v1 in rounds of its own).
SINGLE_IDS = ("CPABicycle-v0", "CPABicycle-v1", "CPABicycleFullRange-v1")


def rate_single(env, seconds, seed=0):
    """Steps per second of ``env`` with random actions over about ``seconds`` s."""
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
            _, _, term, trunc, _ = env.step(pool[k])
            if term or trunc:
                env.reset()
        n += 1024
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n / dt


def rate_vector(venv, seconds, seed=0):
    """Env-steps per second of a Gymnasium VectorEnv or an SB3 VecEnv (their ``reset``
    differs: SB3's takes no seed, it was seeded at construction)."""
    rng = np.random.default_rng(seed)
    N = venv.num_envs
    pool = rng.uniform(-1, 1, (16, N, 2)).astype(np.float32)
    if hasattr(venv, "step_async"):
        venv.reset()
    else:
        venv.reset(seed=seed)
    n, t0 = 0, time.perf_counter()
    while True:
        for k in range(16):
            venv.step(pool[k])
        n += 16
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n * N / dt


def rate_integrator(core, seconds, threaded):
    """Env-steps per second of the integrator alone on a core's batch (no env work)."""
    cfg = core.cfg
    S = core.states.copy()
    out = np.empty_like(S)
    st = np.zeros(core.n, np.int64)
    T = np.random.default_rng(0).uniform(-0.1, 0.1, (core.n, 2))
    f = erk_batch_threaded if threaded else erk_batch
    args = (
        S,
        T,
        cfg.p,
        cfg.tableau.A,
        cfg.tableau.b,
        cfg.dt,
        cfg.substeps,
        cfg.max_roll,
        cfg.min_margin,
        out,
        st,
    )
    f(*args)
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(16):
            f(*args)
        n += 16
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n * core.n / dt


def best_pair(fn_ref, fn, rounds, seconds):
    """Best result of each over alternating rounds (results: numbers, or tuples compared by
    their first entry first)."""
    a = b = None
    for _ in range(rounds):
        ra = fn_ref(seconds / rounds)
        a = ra if a is None else max(a, ra)
        rb = fn(seconds / rounds)
        b = rb if b is None else max(b, rb)
    return a, b


def print_single_rates(cart, rounds, seconds):
    """Print the rates of ``SINGLE_IDS`` (gymnasium.make's default wrappers included), each
    against ``cart`` in alternating rounds of its own, as the head of the table."""
    singles = []
    for env_id in SINGLE_IDS:
        bike = gym.make(env_id)
        singles.append(
            (
                env_id,
                *best_pair(
                    lambda t: rate_single(cart, t),
                    lambda t, b=bike: rate_single(b, t),
                    rounds,
                    seconds,
                ),
            )
        )
        bike.close()
    print(f"\nCartPole-v1 (gymnasium.make): {max(r[1] for r in singles):9.0f} steps/s (best)")
    print("| what | N | threads | env-steps/s | x CartPole-v1 |\n|---|---|---|---|---|")
    for env_id, rc, rb in singles:
        print(f"| {env_id}, gymnasium.make | 1 | 1 | {rb:.0f} | {rb / rc:.2f} |")


def main():
    """Run the benchmark and print its tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="timing per measurement")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 1024])
    args = ap.parse_args()
    s, rounds = args.seconds, args.rounds
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")

    t0 = time.perf_counter()
    for env_id in SINGLE_IDS:
        warm = gym.make(env_id)
        warm.reset(seed=0)
        warm.step(warm.action_space.sample())
    for nt in (1, 2):
        v = gym.make_vec("CPABicycle-v0", num_envs=256, num_threads=nt)
        v.reset(seed=0)
        v.step(v.action_space.sample())
    print(f"warm-up (numba cache load or compile, weave speed): {time.perf_counter() - t0:.2f} s")

    cart = gym.make("CartPole-v1")
    print_single_rates(cart, rounds, 2 * s)

    try:
        from cpa_gym.envs.sb3 import make_sb3_vec_env
    except ImportError:
        make_sb3_vec_env = None
    overhead = []
    for N in args.sizes:
        for nt in sorted({1, None}, key=lambda x: x or 0):
            venv = gym.make_vec("CPABicycle-v0", num_envs=N, num_threads=nt)
            used = venv.unwrapped._core.num_threads
            if nt is None and used == 1:
                venv.close()
                continue
            rcv, rv = best_pair(
                lambda t: rate_single(cart, t), lambda t: rate_vector(venv, t), rounds, s
            )
            print(f"| native vector env (make_vec) | {N} | {used} | {rv:.0f} | {rv / rcv:.2f} |")
            core = venv.unwrapped._core
            ri = max(rate_integrator(core, s / rounds, used > 1) for _ in range(rounds))
            overhead.append((N, used, 1e6 / rv - 1e6 / ri, 1e6 / ri))
            venv.close()
            if make_sb3_vec_env is not None:
                sb = make_sb3_vec_env(N, seed=0, num_threads=nt)
                rcs, rs = best_pair(
                    lambda t: rate_single(cart, t), lambda t: rate_vector(sb, t), rounds, s
                )
                print(
                    f"| SB3 VecEnv (make_sb3_vec_env) | {N} | {used} | {rs:.0f} | {rs / rcs:.2f} |"
                )
    print("\nper env-step: integrator alone vs everything else in a native vector step")
    print("| N | threads | integrator (us) | non-physics overhead (us) |\n|---|---|---|---|")
    for N, used, ov, phys in overhead:
        print(f"| {N} | {used} | {phys:.3f} | {ov:.3f} |")
    print(f"\nload average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
