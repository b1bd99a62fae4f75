"""``mpc``: nonlinear model-predictive control on the exact CPA model (CasADi + IPOPT).

At every control step, for each bicycle of the batch, IPOPT solves the stage-lifted
multiple-shooting problem of ``cpa_gym.analysis.shooting`` from the observed ride state
(roll, steer, their rates, and the rear-wheel rate from the observed speed, which is
(R + r cos roll) chi_dot): ``HORIZON_STEPS`` steps of the control period with RK4 and
piecewise-constant torques within the env's limits, |roll| <= max_roll and both
constraint-margin terms >= min_margin at every stage, and the cost

    sum_k  x_k' Q x_k + q_h e_k^2 + u_k' R u_k,
    x = (roll, steer, roll rate, steer rate, chi_dot - target),  e = heading error

with Bryson's weights of the ``lqr`` baseline (5 deg, 10 deg, 1 rad/s, 2 rad/s, 1 N m of
steer torque), ``HEADING_SCALE`` (5 deg) of heading error and 0.1 m/s of speed error per
0.5 N m of rear-wheel torque.
The heading is predicted by the exact model too (its nodes and the stage yaw rates from the
no-slip constraints, ``LiftedShooting(heading=True)``), from the observed ``heading_error``
on the tasks with a commanded heading, else from the observed yaw rate integrated since
the episode's start (the heading at reset is held, as ``lqr`` does). The first torque is
applied; the next solve starts from the previous solution shifted by one step. If IPOPT
fails, the first torque of its last iterate is applied (it is within the limits; the count
is in ``failures``). ``heading=False`` drops the heading from the prediction and the cost.
On a task with a ``friction`` coefficient (``from_env`` reads it), every predicted stage's
ground forces also stay inside both wheels' friction cones with positive normal forces
(``LiftedShooting(friction=...)``, the recoverability NLP's constraint).
"""

from __future__ import annotations

import math
import time

import numpy as np

from cpa_gym.analysis.recoverable import steer_limit
from cpa_gym.analysis.shooting import LiftedShooting
from cpa_gym.envs import OBS_NAMES
from cpa_gym.integrate import tableau
from cpa_gym.params import KERNEL_INDEX

from ..tasks import task_info
from .acting import SB3Predict
from .baselines import YawIntegral

__all__ = [
    "MPCPolicy",
    "HORIZON_STEPS",
    "HEADING_SCALE",
    "mpc_arguments",
    "ride_states",
    "batch_inputs",
]

_I = {n: i for i, n in enumerate(OBS_NAMES)}
_LAM = KERNEL_INDEX["lam"]
#: Prediction horizon in control steps (0.02 s each): 1.2 s. ``python -m cpa_gym_agents
#: mpc-tuning --max-roll 20`` at 0.56 m/s (2-core AMD EPYC, 2026-12-17, three other jobs
#: running), from an initial roll alone: 20 steps recover nothing into the box at 3 s, 40 steps
#: 15.94 deg, 60 steps 16.56 deg (the optimum alpha* lies in [16.50, 16.75], docs/analysis.md),
#: at 86 / 182 / 231 ms per solve; measured before the heading was predicted.
HORIZON_STEPS = 60
#: Bryson scales: roll, steer (rad), their rates (rad/s), speed error (m/s); torques (N m).
STATE_SCALE = (math.radians(5.0), math.radians(10.0), 1.0, 2.0, 0.1)
#: Bryson scale of the heading error (rad). ``python -m cpa_gym_agents mpc-tuning --horizons 60
#: --heading-scales 20 10 5 --episode-seed 8000000`` (one episode from +-20 deg at 0.56 m/s,
#: CPABicycleFullRange-v1): 20 / 10 / 5 deg left 6.5 / 1.2 / 0.0 deg RMS heading error over
#: its last 2 s.
HEADING_SCALE = math.radians(5.0)
TORQUE_SCALE = (1.0, 0.5)


def mpc_arguments(env) -> tuple[tuple, bool, float | None]:
    """(the positional arguments of an MPC for a (single or vector) env: its bicycle, torque
    limits, control period, roll limit and constraint margin; whether the task commands a
    heading; its friction coefficient, None for none)."""
    t = task_info(env)
    cfg = getattr(env, "unwrapped", env).cfg
    args = (
        t.bike,
        t.max_steer_torque,
        t.max_wheel_torque,
        t.dt,
        float(cfg.max_roll),
        float(cfg.min_margin),
    )
    return args, t.heading_task, getattr(getattr(cfg, "task", cfg), "friction", None)


def ride_states(obs, rim) -> tuple[np.ndarray, np.ndarray]:
    """(ride states (n, 5): roll, steer, their rates and the rear-wheel rate from the
    observed speed, which is (R + r cos roll) chi_dot; target rear-wheel rates (n,)) of a
    batch of observations, for ``rim`` = (R, r)."""
    R, r = rim
    roll = obs[:, _I["roll"]]
    x = np.column_stack(
        [
            roll,
            obs[:, _I["steer"]],
            obs[:, _I["roll_rate"]],
            obs[:, _I["steer_rate"]],
            obs[:, _I["speed"]] / (R + r * np.array([math.cos(v) for v in roll])),
        ]
    )
    return x, obs[:, _I["target_speed"]] / (R + r)


def batch_inputs(policy, obs, episode_start, rows) -> tuple:
    """(n, episode-start flags (n,), ride states (n, 5), target rear-wheel rates (n,),
    heading errors (n,): zero without the heading) of a batch of observations for an MPC
    ``policy`` (its ``rim``, ``heading``, ``observes_heading``, ``yaw_integral``), which is
    reset when ``rows`` (its per-row memory) is not one per observation."""
    obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    n = obs.shape[0]
    if len(rows) != n:
        policy.reset(n)
    start = np.zeros(n, bool) if episode_start is None else np.asarray(episode_start, bool)
    start = start.reshape(n)
    x, chi_ref = ride_states(obs, policy.rim)
    e_h = np.zeros(n)
    if policy.heading:
        e_h = (
            obs[:, _I["heading_error"]]
            if policy.observes_heading
            else policy.yaw_integral(obs, start)
        )
    return n, start, x, chi_ref, e_h


class MPCPolicy(SB3Predict):
    """Nonlinear MPC (see the module docstring); ``seconds`` and ``solves`` count the time
    spent in IPOPT and the solves made, ``failures`` the solves IPOPT did not finish."""

    name = "mpc"

    def __init__(
        self,
        bike,
        max_steer_torque,
        max_wheel_torque,
        dt,
        max_roll,
        min_margin,
        horizon_steps: int = HORIZON_STEPS,
        method: str = "rk4",
        max_iter: int = 30,
        heading: bool = True,
        observes_heading: bool = False,
        heading_scale: float = HEADING_SCALE,
        friction: float | None = None,
    ):

        self.max_t = np.array([max_steer_torque, max_wheel_torque], dtype=np.float64)
        R, r = bike.params.R, bike.params.r
        self.rim = (R, r)
        tb = tableau(method)
        x_w = [1.0 / s**2 for s in STATE_SCALE]
        x_w[4] = 1.0 / (STATE_SCALE[4] / (R + r)) ** 2  # speed error in chi_dot units
        u_w = [1.0 / s**2 for s in TORQUE_SCALE]
        n = int(horizon_steps)
        self.heading, self.observes_heading = bool(heading), bool(observes_heading)
        self.yaw_integral = YawIntegral(dt)
        self.sh = LiftedShooting(
            bike.p,
            dt,
            tb.A,
            tb.b,
            n,
            u_w,
            x_weight=x_w,
            rim=self.rim,
            ipopt_options={
                "ipopt.max_iter": int(max_iter),
                "ipopt.tol": 1e-6,
                "ipopt.constr_viol_tol": 1e-8,
            },
            heading=self.heading,
            heading_weight=1.0 / heading_scale**2,
            friction=friction,
        )
        steer = steer_limit(math.sin(bike.p[_LAM]), max_roll, min_margin)
        self.lbx, self.ubx = self.sh.variable_bounds(max_roll, steer, self.max_t)
        self.lbg, self.ubg = self.sh.constraint_bounds(min_margin)
        self.warm: list = []
        self.seconds, self.solves, self.failures = 0.0, 0, 0

    @classmethod
    def from_env(cls, env, **kw) -> MPCPolicy:
        """For the bicycle, limits, road and control period of a (single or vector) env."""
        args, heading_task, friction = mpc_arguments(env)
        kw.setdefault("observes_heading", heading_task)
        kw.setdefault("friction", friction)
        return cls(*args, **kw)

    def reset(self, n_envs: int) -> None:
        """Forget the warm starts and heading integrals of ``n_envs`` episodes."""
        self.warm = [None] * n_envs
        self.yaw_integral.reset(n_envs)

    def _shifted(self, w):
        """The previous solution one step on (the last step repeated)."""
        L, S = self.sh.layout, self.sh.S
        X, U, Z, A = L.unpack(w)
        extra = ()
        if L.heading:
            Th, Y = L.unpack_heading(w)
            extra = (np.r_[Th[1:], Th[-1]], np.r_[Y[S:], Y[-S:]])
        return L.pack(
            np.vstack([X[1:], X[-1:]]),
            np.vstack([U[1:], U[-1:]]),
            np.vstack([Z[S:], Z[-S:]]),
            np.vstack([A[S:], A[-S:]]),
            *extra,
        )

    def _cold(self, x, heading_error):
        X = np.repeat(x[None, :], self.sh.n + 1, axis=0)
        U = np.zeros((self.sh.n, 2))
        Z, A = self.sh.stage_values(X, U)
        extra = self.sh.heading_values(Z, heading_error) if self.heading else ()
        return self.sh.layout.pack(X, U, Z, A, *extra)

    def solve(self, x, chi_ref, warm=None, heading_error=0.0):
        """(torques (2,) N m, the solution vector) from ride state ``x`` (5,) and the heading
        error (rad; ignored without the heading)."""
        w0 = self._shifted(warm) if warm is not None else self._cold(x, heading_error)
        p = np.r_[x, 0.0, 0.0, 0.0, 0.0, chi_ref]
        if self.heading:
            p = np.r_[p, heading_error, 0.0]
        t = time.perf_counter()
        sol = self.sh.solver(x0=w0, p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        self.seconds += time.perf_counter() - t
        self.solves += 1
        if not self.sh.solver.stats()["success"]:
            self.failures += 1
        w = np.array(sol["x"]).ravel()
        return np.clip(self.sh.layout.unpack(w)[1][0], -self.max_t, self.max_t), w

    def act(self, obs, episode_start=None, deterministic=True):
        """Actions in [-1, 1] for a batch of observations (one IPOPT solve per row)."""
        n, start, x, chi_ref, e_h = batch_inputs(self, obs, episode_start, self.warm)
        out = np.zeros((n, 2))
        for i in range(n):
            if start[i]:
                self.warm[i] = None
            T, self.warm[i] = self.solve(x[i], chi_ref[i], self.warm[i], float(e_h[i]))
            out[i] = T / self.max_t
        return np.clip(out, -1.0, 1.0).astype(np.float32)
