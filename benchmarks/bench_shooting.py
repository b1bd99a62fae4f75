"""The recovery NLP's derivatives: CasADi's automatic derivatives of the nested Verner-8 step
against the stage-lifted NLP of ``cpa_gym.analysis.shooting`` (hand-assembled blocks, C
compiled), for the same horizon, measured side by side in one process.

The nested form is the one ``recoverable`` used first: one CasADi expression per control
step (13 stages composed), mapped over the horizon, its Jacobian and Hessian of the
Lagrangian left to CasADi. Both are evaluated at the same kind of point (the "line" guess
of a 20 deg lean at 1.2 m/s); the time is the best of ``--rounds`` calls after a first
(which builds the derivative functions).

    python benchmarks/bench_shooting.py [--horizon 3] [--rounds 3]
"""

from __future__ import annotations

import argparse
import math
import os
import time

import casadi
import numpy as np

from cpa_gym.analysis import recoverable as rc
from cpa_gym.analysis.shooting import LiftedShooting
from cpa_gym.envs.task import TaskConfig
from cpa_gym_agents.provenance import cpu_model


def nested(cfg, n):
    """(w, x0, g) of the nested form: nodes and torques only."""
    F = rc.step_function(cfg.p, cfg.dt, cfg.tableau.A, cfg.tableau.b).map(n)
    X, U, x0 = casadi.MX.sym("X", 5, n + 1), casadi.MX.sym("U", 2, n), casadi.MX.sym("x0", 5)
    x_next, stages = F(X[:, :n], U)
    g = casadi.vertcat(
        casadi.vec(X[:, 0] - x0),
        casadi.vec(X[:, 1:] - x_next),
        casadi.vec(stages[0, :]),
        casadi.vec(stages[1, :]),
    )
    return casadi.vertcat(casadi.vec(X), casadi.vec(U)), x0, g


def cpu() -> str:
    """The CPU as ``cpa_gym_agents.provenance.cpu_model`` names it (model name, family and
    model, AVX-512 or not)."""
    return f"{cpu_model()}, {os.cpu_count()} cores"


def best(f, args, rounds):
    """Best of ``rounds`` calls of f(*args) (s), after one untimed call."""
    f(*args)
    t = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        f(*args)
        t.append(time.perf_counter() - t0)
    return min(t)


def main():
    """Time both forms and print the ratios."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizon", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    cfg = TaskConfig()
    n = int(round(a.horizon / cfg.dt))
    rim = (cfg.params.R, cfg.params.r)
    x0 = rc.initial_state(math.radians(20.0), 1.2, rim)
    X, U = rc._guess("line", x0, np.array([0, 0, 0, 0, x0[4]]), n)

    w, p, g = nested(cfg, n)
    lam = casadi.MX.sym("lam", g.numel())
    jac_n = casadi.Function("jn", [w, p], [casadi.jacobian(g, w)])
    hess_n = casadi.Function(
        "hn", [w, p, lam], [casadi.triu(casadi.hessian(casadi.dot(lam, g), w)[0])]
    )
    wn = np.concatenate([X.ravel(), U.ravel()])  # column-major vec of (5, n + 1), (2, n)
    ln = np.ones(g.numel())

    sh = LiftedShooting(cfg.p, cfg.dt, cfg.tableau.A, cfg.tableau.b, n, [0.0, 0.0], rim=rim)
    Z, A = sh.stage_values(X, U)
    wl = sh.layout.pack(X, U, Z, A)
    ll = np.ones(sh.n_g)

    t_jn, t_hn = best(jac_n, (wn, x0), a.rounds), best(hess_n, (wn, x0, ln), a.rounds)
    pl = np.r_[x0, np.zeros(5)]
    t_jl = best(sh.jac_g, (wl, pl), a.rounds)
    t_hl = best(sh.hess_lag, (wl, pl, 1.0, ll), a.rounds)
    print(
        f"{cpu()}, {n} steps of 0.02 s, Verner 8; lifted stage functions compiled: {sh.fn.compiled}"
    )
    print(f"{'':24s}{'nested (CasADi AD)':>20s}{'lifted':>12s}{'ratio':>8s}")
    print(f"{'Jacobian of g (s)':24s}{t_jn:20.3f}{t_jl:12.4f}{t_jn / t_jl:8.1f}")
    print(f"{'Hessian of Lagrangian (s)':24s}{t_hn:20.3f}{t_hl:12.4f}{t_hn / t_hl:8.1f}")


if __name__ == "__main__":
    main()
