"""Benchmark of the dynamics core: compiled derivative, one RK4 control step, and one RK4
control step against a CartPole-v1 step, all measured side by side in this process.

    python benchmarks/bench_core.py
"""

import time

import gymnasium as gym
import numpy as np

from cpa_gym import CPABicycle
from cpa_gym.integrate import DEFAULT_DT, DEFAULT_SUBSTEPS, rk4_step, rk4_step_batch
from cpa_gym.model.bicycle import SINGULAR_EPS, state_derivative_into


def per_call(fn, n, repeat=5):
    fn()  # compile / warm up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def main():
    bike = CPABicycle()
    s = bike.upright_state(60.0, alpha=0.1, psi=-0.05, alpha_dot=0.2)
    out = np.empty(10)
    p = bike.p
    t_deriv = per_call(lambda: state_derivative_into(s, 0.1, 0.0, p, out, SINGULAR_EPS), 20000)
    t_rk4 = per_call(lambda: rk4_step(s, 0.1, 0.0, p, DEFAULT_DT, DEFAULT_SUBSTEPS, 1.5,
                                      SINGULAR_EPS, out), 20000)
    n = 256
    S = np.tile(s, (n, 1))
    P = np.tile(p, (n, 1))
    Ts, Tr = np.zeros(n), np.zeros(n)
    O, st = np.empty_like(S), np.zeros(n, np.int64)
    t_batch = per_call(lambda: rk4_step_batch(S, Ts, Tr, P, DEFAULT_DT, DEFAULT_SUBSTEPS, 1.5,
                                              SINGULAR_EPS, O, st), 500)
    cart = gym.make("CartPole-v1").unwrapped
    cart.reset(seed=0)

    def cart_step():
        _, _, term, _, _ = cart.step(1)
        if term:
            cart.reset()
    t_cart = per_call(cart_step, 20000)
    print(f"compiled state derivative        {t_deriv * 1e6:8.3f} us/call")
    print(f"RK4 control step ({DEFAULT_SUBSTEPS} substeps)     {t_rk4 * 1e6:8.3f} us/step"
          f"  ({t_rk4 / t_deriv:.1f} derivative calls)")
    print(f"RK4 batch of {n}, per env          {t_batch / n * 1e6:8.3f} us/step")
    print(f"CartPole-v1 step (unwrapped)      {t_cart * 1e6:8.3f} us/step")
    print(f"ratio RK4 control step / CartPole step = {t_rk4 / t_cart:.2f}")


if __name__ == "__main__":
    main()
