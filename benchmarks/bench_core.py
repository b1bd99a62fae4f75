"""Benchmark of the dynamics core, measured side by side in this process: the scalar
derivative, the lane kernel per evaluation, one control step of the default integrator
(alone and per env in a batch), against an unwrapped CartPole-v1 step; then the kernel's
floating-point operations per evaluation and the GFLOP/s it achieves against the core's peak.

    python benchmarks/bench_core.py [--rounds 7]

The flop count and the peak come from ``benchmarks/bench_kernel_lanes.py`` (its docstring
says how: the generated loop body is parsed and counted, the packed instructions of the
compiled loop are counted, the peak is 2 add + 2 multiply pipes of the CPU's vector width at
the clock measured with a dependent-add chain, and a synthetic multiply/add loop gives a
reachable ceiling).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from numba import njit

from cpa_gym import CPABicycle
from cpa_gym.integrate import DEFAULT_DT, DEFAULT_METHOD, DEFAULT_SUBSTEPS, erk_batch, tableau
from cpa_gym.model._kernel_lanes import derivative_lanes_shared
from cpa_gym.model.bicycle import (
    ALPHA,
    ALPHA_DOT,
    CHI_DOT,
    PSI,
    PSI_DOT,
    SINGULAR_EPS,
    state_derivative_into,
)

sys.path.insert(0, str(Path(__file__).parent))
import bench_kernel_lanes as lanes  # noqa: E402


def per_call(fn, n, rounds):
    """Best over ``rounds`` of the mean time (s) of ``n`` calls of ``fn``."""
    fn()
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


@njit(cache=True)
def _lane_evals(X, p, D, reps):
    for _ in range(reps):
        derivative_lanes_shared(X, p, D)


def _print_flops(t_lane):
    """The kernel's flops per evaluation and the GFLOP/s they achieve in ``t_lane`` s,
    against the core's peak and a synthetic multiply/add loop."""
    flops = sum(lanes.source_flops(derivative_lanes_shared, shared=True).values())
    clock = lanes.measured_clock() * 1e9
    width = 8 if "avx512f" in open("/proc/cpuinfo").read() else 4
    peak = 2 * 2 * width * clock
    synth = lanes.synthetic_gflops("mix")
    achieved = flops / t_lane / 1e9
    print(f"\nflops per kernel evaluation (generated source, counted): {flops}")
    print(
        f"achieved: {achieved:.1f} GFLOP/s on one core; peak without FMA "
        f"(2 add + 2 mul pipes x {width} doubles x {clock / 1e9:.2f} GHz measured): "
        f"{peak / 1e9:.1f} GFLOP/s -> {achieved / (peak / 1e9):.0%}; synthetic mul/add "
        f"loop {synth:.1f} GFLOP/s -> {achieved / synth:.0%}"
    )


def _lane_inputs(s, n):
    """``n`` copies of state ``s`` with rolls spread by +-0.05 rad, zero torques, and the
    lane kernel's input array of them."""
    rng = np.random.default_rng(0)
    S = np.tile(s, (n, 1))
    S[:, ALPHA] += rng.uniform(-0.05, 0.05, n)
    T = np.zeros((n, 2))
    X = np.empty((9, n))
    X[0], X[1] = np.sin(S[:, ALPHA]), np.cos(S[:, ALPHA])
    X[2], X[3] = np.sin(S[:, PSI]), np.cos(S[:, PSI])
    X[4], X[5], X[6], X[7], X[8] = S[:, ALPHA_DOT], S[:, PSI_DOT], S[:, CHI_DOT], 0.1, 0.0
    return S, T, X


def _step_times(S, T, p, rounds):
    """(time of one control step of one env, per env of a control step of all of ``S``)."""
    n = len(S)
    tb = tableau(DEFAULT_METHOD)
    o1, st1 = np.empty((1, 10)), np.zeros(1, np.int64)
    S1, T1 = S[:1].copy(), T[:1].copy()
    t_step1 = per_call(
        lambda: erk_batch(
            S1, T1, p, tb.A, tb.b, DEFAULT_DT, DEFAULT_SUBSTEPS, 1.5, SINGULAR_EPS, o1, st1
        ),
        3000,
        rounds,
    )
    on, stn = np.empty_like(S), np.zeros(n, np.int64)
    t_stepn = (
        per_call(
            lambda: erk_batch(
                S, T, p, tb.A, tb.b, DEFAULT_DT, DEFAULT_SUBSTEPS, 1.5, SINGULAR_EPS, on, stn
            ),
            100,
            rounds,
        )
        / n
    )
    return t_step1, t_stepn


def _cartpole_step_time(rounds):
    """Time of one step of an unwrapped CartPole-v1 (reset when it ends)."""
    cart = gym.make("CartPole-v1").unwrapped
    cart.reset(seed=0)

    def cart_step():
        if cart.step(0)[2]:
            cart.reset()

    return per_call(cart_step, 20000, rounds)


def _print_times(n, t_der, t_lane, t_step1, t_stepn, t_cart):
    """The table of times, and the control steps against CartPole's."""
    evals = tableau(DEFAULT_METHOD).stages * DEFAULT_SUBSTEPS
    print(
        f"\ndefault integrator: {DEFAULT_METHOD} x {DEFAULT_SUBSTEPS} "
        f"({evals} evaluations per {DEFAULT_DT} s control step)"
    )
    print("| what | time |\n|---|---|")
    print(
        f"| scalar derivative `state_derivative_into` (called from Python) | {t_der * 1e6:.3f} us |"
    )
    print(
        f"| lane kernel `derivative_lanes_shared`, per lane and evaluation (n = {n}) | "
        f"{t_lane * 1e9:.0f} ns |"
    )
    print(f"| control step, 1 env (`erk_batch`, N = 1) | {t_step1 * 1e6:.2f} us |")
    print(f"| control step per env in a batch of {n} | {t_stepn * 1e6:.2f} us |")
    print(f"| unwrapped CartPole-v1 step | {t_cart * 1e6:.2f} us |")
    print(
        f"\none-env control step / CartPole step: {t_step1 / t_cart:.2f}; "
        f"per env in a batch of {n}: {t_stepn / t_cart:.2f}"
    )


def main():
    """Run the benchmark and print its tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}; {lanes._cpu()}")
    bike = CPABicycle()
    p = bike.p
    s = bike.upright_state(60.0, alpha=0.1, psi=-0.05, alpha_dot=0.2)
    out = np.empty(10)
    t_der = per_call(
        lambda: state_derivative_into(s, 0.1, 0.0, p, out, SINGULAR_EPS), 20000, a.rounds
    )

    n = 256
    S, T, X = _lane_inputs(s, n)
    D = np.empty((7, n))
    t_lane = per_call(lambda: _lane_evals(X, p, D, 20), 50, a.rounds) / (20 * n)
    t_step1, t_stepn = _step_times(S, T, p, a.rounds)
    t_cart = _cartpole_step_time(a.rounds)
    _print_times(n, t_der, t_lane, t_step1, t_stepn, t_cart)

    _print_flops(t_lane)


if __name__ == "__main__":
    main()
