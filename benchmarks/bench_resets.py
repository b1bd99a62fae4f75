"""What riding a new bicycle every episode costs: resets per second and whole-episode step
rates with ``param_spread=0.2`` against the fixed bicycle, measured side by side in one run.

    python benchmarks/bench_resets.py [--seconds 2] [--rounds 4] [--num-envs 256]

* **resets/s** of a single environment (``gymnasium.make``), fixed vs drawn bicycle: a
  drawn bicycle's reset samples the parameters (``BicycleParameters.sample``) and computes
  its characteristic speeds (``cpa_gym.model.speeds``: weave speed always, the steer-only
  limit for the full-range task), redrawing never-self-stable bicycles.
* **env-steps/s over whole episodes** of the native vector env (``num_envs`` rows, default
  threads), resets included, for two action sources: uniformly random actions (the
  bicycle falls within ~1 s, so resets are frequent: the worst case) and a fixed linear
  roll/steer feedback, the nominal bicycle's LQR gain at 0.8 x its weave speed, which
  keeps most episodes up to the time limit (the regime of a policy that has learned
  something). The mean episode length is printed beside each rate.

Each pair alternates rounds of the fixed and the drawn configuration and keeps each one's
best round, so load from elsewhere does not land on one side only.
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
from bench_env import best_pair  # the same alternating-rounds rule (benchmarks/ is on the path)

import cpa_gym  # noqa: F401  (registers the tasks)
from cpa_gym.analysis.control import lqr_gain
from cpa_gym.envs import OBS_NAMES

_X = [OBS_NAMES.index(n) for n in ("roll", "steer", "roll_rate", "steer_rate")]


def resets_per_second(env, seconds):
    """Resets per second of ``env`` over about ``seconds`` s."""
    n, t0 = 0, time.perf_counter()
    env.reset(seed=n)
    while True:
        for _ in range(16):
            env.reset()
        n += 16
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n / dt


def episode_rate(venv, seconds, actions):
    """(env-steps/s, mean episode length in steps) with ``actions(obs)``."""
    obs, _ = venv.reset(seed=1)
    n, ends, t0 = 0, 0, time.perf_counter()
    while True:
        for _ in range(16):
            obs, _, term, trunc, _ = venv.step(actions(obs))
            ends += int(np.count_nonzero(term | trunc))
        n += 16
        dt = time.perf_counter() - t0
        if dt > seconds:
            steps = n * venv.num_envs
            return steps / dt, (steps / ends if ends else float("inf"))


def _reset_table(a):
    """Resets per second of each task, with the task's bicycle and with drawn bicycles."""
    print("\n| task | resets/s fixed | resets/s param_spread=0.2 | us per reset, fixed / drawn |")
    print("|---|---|---|---|")
    for env_id in ("CPABicycle-v0", "CPABicycleFullRange-v0"):
        fixed, drawn = gym.make(env_id), gym.make(env_id, param_spread=0.2)
        (rf,), (rd,) = best_pair(
            lambda t: (resets_per_second(fixed, t),),
            lambda t: (resets_per_second(drawn, t),),
            a.rounds,
            a.seconds,
        )
        print(f"| {env_id} | {rf:.0f} | {rd:.0f} | {1e6 / rf:.0f} / {1e6 / rd:.0f} |")


def _vector_table(a):
    """Env-steps per second of the native vector env over whole episodes (random actions and
    linear feedback), with the task's bicycle and with drawn ones."""
    N = a.num_envs
    print(f"\nnative vector env, N = {N}: env-steps/s over whole episodes (resets included)")
    print("| task | actions | fixed: steps/s (mean episode) | param_spread=0.2 | fixed / drawn |")
    print("|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    pool = rng.uniform(-1, 1, (64, N, 2)).astype(np.float32)
    for env_id in ("CPABicycle-v0", "CPABicycleFullRange-v0"):
        vf = gym.make_vec(env_id, num_envs=N)
        vd = gym.make_vec(env_id, num_envs=N, param_spread=0.2)
        cfg = vf.unwrapped.cfg
        K = lqr_gain(cfg.bike, 0.8 * cfg.weave_speed / cfg.rim).ravel() / cfg.max_steer_torque
        k = [0]

        def random_actions(obs):
            k[0] = (k[0] + 1) % len(pool)
            return pool[k[0]]

        def feedback(obs):
            act = np.zeros((obs.shape[0], 2), np.float32)
            act[:, 0] = np.clip(-(obs[:, _X] @ K), -1, 1)
            return act

        for name, fn in (("random", random_actions), ("linear feedback", feedback)):
            (rf, lf), (rd, ld) = best_pair(
                lambda t: episode_rate(vf, t, fn),
                lambda t: episode_rate(vd, t, fn),
                a.rounds,
                a.seconds,
            )
            el = lambda x: f"{x:.0f} steps" if np.isfinite(x) else "none ended"  # noqa: E731
            print(
                f"| {env_id} | {name} | {rf:.0f} ({el(lf)}) | {rd:.0f} ({el(ld)}) | {rf / rd:.2f} |"
            )
        vf.close()
        vd.close()


def main():
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--num-envs", type=int, default=256)
    a = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")
    t0 = time.perf_counter()
    for env_id in ("CPABicycle-v0", "CPABicycleFullRange-v0"):
        gym.make(env_id, param_spread=0.2).reset(seed=0)
    print(f"warm-up (numba cache load or compile): {time.perf_counter() - t0:.2f} s")

    _reset_table(a)
    _vector_table(a)
    print(f"\nload average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
