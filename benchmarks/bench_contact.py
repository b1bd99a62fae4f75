"""Cost of the contact forces against the state derivative, measured side by side.

Median of rounds, ns per evaluation over random states of the thesis bicycle:

* scalar: ``state_derivative_into`` against ``contact_forces_into`` (which computes the
  derivative for the accelerations, then ``_kernel.contact_forces``) and the generated
  ``_kernel.contact_forces`` alone (accelerations given);
* lanes (shared parameters): ``derivative_lanes_shared`` against
  ``contact_forces_lanes_shared``;
* in the environments: the contact forces' share of a step (``compiled.contact_batch``,
  which every step runs for ``info["contact_forces"]``, timed alone on the same rows, against
  the whole ``step``), for the single env and the native vector env.

    python benchmarks/bench_contact.py [--rounds 7] [--n 4096]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from numba import njit

from cpa_gym import CPABicycle
from cpa_gym.model import _kernel
from cpa_gym.model._kernel_lanes import contact_forces_lanes_shared, derivative_lanes_shared
from cpa_gym.model.bicycle import SINGULAR_EPS, contact_forces_into, state_derivative_into


@njit(cache=True)
def _derivatives(S, p, out):
    for k in range(S.shape[0]):
        state_derivative_into(S[k], 0.1, 0.05, p, out[k], SINGULAR_EPS)


@njit(cache=True)
def _forces(S, p, out):
    for k in range(S.shape[0]):
        contact_forces_into(S[k], 0.1, 0.05, p, out[k], SINGULAR_EPS)


@njit(cache=True)
def _kernel_only(X, p, out):
    for k in range(X.shape[1]):
        F = _kernel.contact_forces(
            X[0, k],
            X[1, k],
            X[2, k],
            X[3, k],
            X[4, k],
            X[5, k],
            X[6, k],
            X[9, k],
            X[10, k],
            X[11, k],
            p,
        )
        for j in range(6):
            out[j, k] = F[j]


def _median_ns(fn, args, n, rounds):
    fn(*args)
    ts = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn(*args)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) / n * 1e9


def main(argv=None):
    """Print the timings and their ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--n", type=int, default=4096)
    a = ap.parse_args(argv)
    bike, rng, n = CPABicycle(), np.random.default_rng(0), a.n
    S = np.zeros((n, 10))
    S[:, 4:6] = rng.uniform(-0.5, 0.5, (n, 2))
    S[:, 7:9] = rng.uniform(-2, 2, (n, 2))
    S[:, 9] = rng.uniform(20, 100, n)
    X = np.zeros((12, n))
    X[0], X[1] = np.sin(S[:, 4]), np.cos(S[:, 4])
    X[2], X[3] = np.sin(S[:, 5]), np.cos(S[:, 5])
    X[4:7] = S[:, 7:10].T
    X[7], X[8] = 0.1, 0.05
    X[9:12] = np.array([bike.state_derivative(s, 0.1, 0.05)[7:] for s in S]).T
    p = bike.p.copy()
    d = _median_ns(_derivatives, (S, p, np.empty((n, 10))), n, a.rounds)
    f = _median_ns(_forces, (S, p, np.empty((n, 2, 3))), n, a.rounds)
    k = _median_ns(_kernel_only, (X, p, np.empty((6, n))), n, a.rounds)
    dl = _median_ns(derivative_lanes_shared, (X[:9].copy(), p, np.empty((7, n))), n, a.rounds)
    fl = _median_ns(contact_forces_lanes_shared, (X, p, np.empty((6, n))), n, a.rounds)
    print(f"scalar derivative            {d:8.1f} ns")
    print(f"scalar contact_forces_into   {f:8.1f} ns  ({f / d:.2f} x derivative; includes it)")
    print(f"scalar kernel contact_forces {k:8.1f} ns  ({k / d:.2f} x derivative)")
    print(f"lanes derivative (shared p)  {dl:8.1f} ns")
    print(f"lanes contact forces         {fl:8.1f} ns  ({fl / dl:.2f} x lane derivative)")
    assert math.isfinite(f)
    _env_share(a.rounds)


def _time(fn, reps, rounds):
    ts = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) / reps


def _env_share(rounds):
    """The contact forces' share of a step, measured side by side in this process."""
    import gymnasium as gym

    import cpa_gym  # noqa: F401
    from cpa_gym.envs.compiled import contact_batch

    print("\nenvironment step (CPABicycleFullRange-v1): contact forces against the whole step")
    for n in (1, 256):
        if n == 1:
            env = gym.make("CPABicycleFullRange-v1")
            env.reset(seed=0)
            core = env.unwrapped._core
            a = np.array([0.1, 0.1], np.float32)
            step = lambda: env.step(a)  # noqa: E731
        else:
            env = gym.make_vec("CPABicycleFullRange-v1", n, vectorization_mode="vector_entry_point")
            env.reset(seed=0)
            core = env._core
            a = np.full((n, 2), 0.1, np.float32)
            step = lambda: env.step(a)  # noqa: E731
        args = (core.states, core.torques, core.P, core.cfg.min_margin, core.forces, core.demand)
        args += (np.zeros(0), np.zeros((0, 3)))  # no push; no accelerations out
        reps = 2000 if n == 1 else 50
        t_step = _time(step, reps, rounds)
        t_contact = _time(lambda args=args: contact_batch(*args), reps, rounds)
        print(
            f"N = {n:4d}: step {t_step * 1e6 / n:7.2f} us/env-step, contact forces "
            f"{t_contact * 1e6 / n:6.2f} us ({t_contact / t_step:.1%} of the step)"
        )


if __name__ == "__main__":
    main()
