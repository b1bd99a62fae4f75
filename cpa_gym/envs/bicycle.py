"""``CPABicycle-v0``: balance the CPA bicycle at a target speed below its self-stable speed.

The configuration (keyword validation, episode draws, observation bounds) and the compiled
step/feature kernels live here and are shared by the single environment, the Gymnasium
vector environment (``vector.py``) and the Stable-Baselines3 VecEnv (``sb3.py``), so that all
three produce bitwise identical episodes from the same seeds.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numba import njit

from ..integrate import DEFAULT_DT, DEFAULT_SUBSTEPS, rk4_step, rk4_step_batch
from ..model import _kernel
from ..model.bicycle import _RR, CAPSIZE, OK, SINGULAR, SINGULAR_EPS, CPABicycle, _r
from ..params import BicycleParameters

__all__ = ["CPABicycleEnv", "OBS_NAMES", "RESET_OPTION_KEYS", "weave_speed"]

#: Observation components, in order.
OBS_NAMES = ("roll", "steer", "roll_rate", "steer_rate", "speed", "target_speed",
             "speed_error", "yaw_rate")
N_OBS = len(OBS_NAMES)

#: Keys ``reset(options=...)`` accepts.
RESET_OPTION_KEYS = ("alpha", "psi", "alpha_dot", "psi_dot", "chi_dot", "target_speed")

#: Fixed observation bounds for the angles and rates (rad, rad/s); the speed bounds depend on
#: the bicycle (see ``_EnvConfig``).
ROLL_BOUND = 0.5 * math.pi          # the model's domain ends at |alpha| = pi/2
STEER_BOUND = 0.5 * math.pi         # margin >= min_margin keeps |psi| below ~pi/2
ROLL_RATE_BOUND = 20.0
STEER_RATE_BOUND = 50.0
YAW_RATE_BOUND = 20.0

# Reward shape (see the class docstring).
SPEED_TOL = 0.1      # relative speed error at which the speed term has lost 1 - 1/e of it
W_SPEED = 0.5
W_ROLL = 0.25
W_EFFORT = 0.05

#: Longest episode (steps) with observation noise, which is drawn for the whole episode at reset.
MAX_NOISE_STEPS = 10**6

REASONS = {CAPSIZE: "capsize", SINGULAR: "singular"}   # anything else non-OK -> "singular"


# --------------------------------------------------------------------------- stability
@functools.lru_cache(maxsize=32)
def _weave_chi_dot(params: BicycleParameters, steer_axis: str) -> float:
    from ..analysis.linear import self_stable_range

    try:
        return float(self_stable_range(CPABicycle(params, steer_axis))[0])
    except ValueError:
        return math.inf


def weave_speed(params: BicycleParameters | str | None = None,
                steer_axis: str = "consistent") -> float:
    """Weave (lowest self-stable) forward speed in m/s, ``(R + r) * chi_dot_weave``;
    ``inf`` if upright running is never self-stable. Cached per parameter set."""
    params = _as_params(params)
    return (params.R + params.r) * _weave_chi_dot(params, steer_axis)


def _as_params(params) -> BicycleParameters:
    if params is None:
        return BicycleParameters.thesis()
    if isinstance(params, str):
        try:
            return BicycleParameters.preset(params)
        except ValueError as e:
            raise ValueError(f"params: {e}") from None
    if isinstance(params, BicycleParameters):
        return params
    raise ValueError(f"params must be a BicycleParameters, a preset name or None, "
                     f"got {type(params).__name__}")


# --------------------------------------------------------------------------- validation
def _real(name, v, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ValueError(f"{name} must be {'<' if hi_open else '<='} {hi}, got {v}")
    return v


class _EnvConfig:
    """Validated keyword arguments plus everything derived from them (bounds, weave speed)."""

    def __init__(self, params=None, steer_axis="consistent", speed_range=None,
                 init_roll=math.radians(3.0), init_steer=math.radians(3.0),
                 init_roll_rate=math.radians(5.0), init_steer_rate=math.radians(5.0),
                 max_steer_torque=1.0, max_wheel_torque=0.5, max_roll=math.radians(45.0),
                 min_margin=0.25, dt=DEFAULT_DT, substeps=DEFAULT_SUBSTEPS, obs_noise=0.0,
                 time_limit=10.0):
        self.params = _as_params(params)
        if steer_axis not in ("consistent", "appendix"):
            raise ValueError(f"steer_axis must be 'consistent' or 'appendix', got {steer_axis!r}")
        self.steer_axis = steer_axis
        self.bike = CPABicycle(self.params, steer_axis)
        self.p = np.ascontiguousarray(self.bike.p, dtype=np.float64)
        self.rim = self.params.R + self.params.r           # upright rolling radius, m

        self.weave_speed = weave_speed(self.params, steer_axis)
        if speed_range is None:
            if not math.isfinite(self.weave_speed):
                raise ValueError("speed_range: these parameters have no self-stable speed, so "
                                 "the default (0.6-0.95 x weave speed) is undefined; pass one")
            if not self.weave_speed > 0:
                raise ValueError("speed_range: these parameters are self-stable from standstill "
                                 "(weave speed 0), so the default (0.6-0.95 x weave speed) is "
                                 "empty; pass one")
            lo, hi = 0.6 * self.weave_speed, 0.95 * self.weave_speed
        else:
            try:
                lo, hi = speed_range
            except (TypeError, ValueError):
                raise ValueError("speed_range must be a pair (low, high) in m/s") from None
            lo = _real("speed_range[0]", lo, 0.0, lo_open=True)
            hi = _real("speed_range[1]", hi, 0.0, lo_open=True)
            if hi < lo:
                raise ValueError(f"speed_range must have low <= high, got ({lo}, {hi})")
        self.speed_range = (lo, hi)
        self.init_roll = _real("init_roll", init_roll, 0.0, math.radians(30.0))
        self.init_steer = _real("init_steer", init_steer, 0.0, math.radians(30.0))
        self.init_roll_rate = _real("init_roll_rate", init_roll_rate, 0.0, ROLL_RATE_BOUND)
        self.init_steer_rate = _real("init_steer_rate", init_steer_rate, 0.0, STEER_RATE_BOUND)
        self.max_steer_torque = _real("max_steer_torque", max_steer_torque, 0.0, lo_open=True)
        self.max_wheel_torque = _real("max_wheel_torque", max_wheel_torque, 0.0)
        self.max_roll = _real("max_roll", max_roll, 0.0, math.radians(80.0), lo_open=True)
        self.min_margin = _real("min_margin", min_margin, SINGULAR_EPS, 0.9)
        self.dt = _real("dt", dt, 0.0, 0.1, lo_open=True)
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)):
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        if not 1 <= substeps <= 1000:
            raise ValueError(f"substeps must lie in [1, 1000], got {substeps}")
        self.substeps = int(substeps)
        if self.dt / self.substeps > 0.02:
            raise ValueError(f"substeps: dt / substeps = {self.dt / self.substeps:.3g} s is "
                             "too coarse for RK4 on this model (needs <= 0.02 s)")
        self.time_limit = _real("time_limit", time_limit, 0.0, lo_open=True)
        n_steps = self.time_limit / self.dt
        if not n_steps < 2.0**62:
            raise ValueError(f"time_limit: time_limit / dt = {n_steps:.3g} steps is too many")
        self.max_steps = max(1, int(math.ceil(n_steps - 1e-9)))
        if self.max_roll <= self.init_roll:
            raise ValueError(f"max_roll ({self.max_roll}) must exceed init_roll ({self.init_roll})")

        # Observation bounds: angles/rates fixed, speeds scaled to the bicycle.
        vmax = 2.0 * max(hi, self.weave_speed if math.isfinite(self.weave_speed) else 0.0)
        self.speed_bound = vmax
        self.obs_high = np.array([ROLL_BOUND, STEER_BOUND, ROLL_RATE_BOUND, STEER_RATE_BOUND,
                                  vmax, vmax, vmax, YAW_RATE_BOUND], dtype=np.float32)
        self.obs_low = -self.obs_high
        self.obs_low[5] = 0.0
        self.obs_high64 = self.obs_high.astype(np.float64)
        self.obs_low64 = self.obs_low.astype(np.float64)

        try:
            noise = np.asarray(obs_noise, dtype=np.float64) if not isinstance(obs_noise, bool) \
                else np.array(np.nan)
        except (TypeError, ValueError):
            noise = np.array(np.nan)        # not numeric: rejected with the message below
        if noise.ndim == 0:
            noise = np.full(N_OBS, float(noise))
        if noise.shape != (N_OBS,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"obs_noise must be a non-negative finite scalar or a sequence of "
                             f"{N_OBS} standard deviations (order {OBS_NAMES}), got {obs_noise!r}")
        self.obs_noise = noise
        self.has_noise = bool(np.any(noise > 0))
        if self.has_noise and self.max_steps > MAX_NOISE_STEPS:
            raise ValueError(f"time_limit: with obs_noise the whole episode's noise is drawn at "
                             f"reset, so time_limit / dt = {self.max_steps} steps must be <= "
                             f"{MAX_NOISE_STEPS}")

    @property
    def weave_speed_info(self):
        """The weave speed as ``info`` reports it: m/s, or None for a bicycle that is never
        self-stable (so no inf reaches ``info``)."""
        return self.weave_speed if math.isfinite(self.weave_speed) else None

    # ------------------------------------------------------------------ spaces
    def observation_space(self) -> spaces.Box:
        return spaces.Box(self.obs_low, self.obs_high, dtype=np.float32)

    @staticmethod
    def action_space() -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    # ------------------------------------------------------------------ episodes
    def check_options(self, options) -> dict:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = sorted(set(options) - set(RESET_OPTION_KEYS), key=repr)   # keys of any type
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; known: {RESET_OPTION_KEYS}")
        out = {}
        lim = {"alpha": (-self.max_roll, self.max_roll), "psi": (-STEER_BOUND, STEER_BOUND),
               "alpha_dot": (-ROLL_RATE_BOUND, ROLL_RATE_BOUND),
               "psi_dot": (-STEER_RATE_BOUND, STEER_RATE_BOUND),
               "chi_dot": (0.0, self.speed_bound / self.rim),
               "target_speed": (0.0, self.speed_bound)}
        for k, v in options.items():
            lo, hi = lim[k]
            out[k] = _real(f"options[{k!r}]", v, lo, hi, lo_open=True, hi_open=True)
        return out

    def draw_episode(self, rng: np.random.Generator, opts: dict):
        """Initial state (10,), target speed and the episode's noise block from ``rng``.

        Everything is always drawn in the same order (target, then perturbations, then noise)
        and options override afterwards, so the stream does not depend on the options."""
        lo, hi = self.speed_range
        target = float(rng.uniform(lo, hi))
        pert = rng.uniform(-1.0, 1.0, size=4) * np.array(
            [self.init_roll, self.init_steer, self.init_roll_rate, self.init_steer_rate])
        noise = None
        if self.has_noise:
            noise = rng.standard_normal((self.max_steps + 1, N_OBS)) * self.obs_noise
        target = opts.get("target_speed", target)
        state = np.zeros(10)
        state[4], state[5], state[7], state[8] = pert
        state[9] = target / self.rim
        for k, i in (("alpha", 4), ("psi", 5), ("alpha_dot", 7), ("psi_dot", 8), ("chi_dot", 9)):
            if k in opts:
                state[i] = opts[k]
        m = self.bike.constraint_margin(state)
        if m < self.min_margin:
            raise ValueError(f"options: initial roll/steer give constraint margin {m:.3g} below "
                             f"min_margin = {self.min_margin}")
        return state, target, noise


# --------------------------------------------------------------------------- compiled kernels
@njit(cache=True)
def _features(s, p, target, max_roll, lo, hi, noise, obs, feat):
    """Observation (clipped, + noise) into ``obs`` (float32) and (energy, reward-free speed
    error) into feat[0:2]. Returns nothing."""
    sa, ca = math.sin(s[4]), math.cos(s[4])
    sp, cp = math.sin(s[5]), math.cos(s[5])
    th_d, chif_d, v_f, v_l = _kernel.dependent(sa, ca, sp, cp, s[7], s[8], s[9], p)
    v = (p[_RR] + p[_r] * ca) * s[9]
    raw = (s[4], s[5], s[7], s[8], v, target, v - target, th_d)
    for i in range(8):
        x = raw[i] + noise[i]
        if not math.isfinite(x):
            x = 0.0
        if x < lo[i]:
            x = lo[i]
        elif x > hi[i]:
            x = hi[i]
        obs[i] = x
    feat[0] = _kernel.energy(sa, ca, sp, cp, s[7], s[8], s[9], p)[0]
    feat[1] = v
    feat[2] = th_d


@njit(cache=True)
def _reward(alpha, v, target, a0, a1, max_roll):
    e = (v - target) / target
    return (1.0 - W_SPEED * (1.0 - math.exp(-(e / SPEED_TOL) ** 2))
            - W_ROLL * (alpha / max_roll) ** 2 - W_EFFORT * 0.5 * (a0 * a0 + a1 * a1))


@njit(cache=True)
def _step_single(state, action, p, max_ts, max_tr, dt, substeps, max_roll, min_margin,
                 target, lo, hi, noise, out, obs, feat):
    """One env step: clip the action, integrate, observe, reward (feat[3]).
    Returns the integrator status, or -1 for a non-finite action (nothing is touched)."""
    a0, a1 = action[0], action[1]
    if not (math.isfinite(a0) and math.isfinite(a1)):
        return -1
    a0 = min(1.0, max(-1.0, a0))
    a1 = min(1.0, max(-1.0, a1))
    st = rk4_step(state, a0 * max_ts, a1 * max_tr, p, dt, substeps, max_roll, min_margin, out)
    _features(out, p, target, max_roll, lo, hi, noise, obs, feat)
    if st == 0:
        feat[3] = _reward(out[4], feat[1], target, a0, a1, max_roll)
    else:
        feat[3] = 0.0
    return st


@njit(cache=True)
def _step_batch(states, actions, P, max_ts, max_tr, dt, substeps, max_roll, min_margin,
                targets, lo, hi, noise, out, status, obs, feat, Ts, Tr):
    """Batched ``_step_single``: clip, one ``rk4_step_batch`` call, features and rewards.
    Returns the index of the first non-finite action row, or -1."""
    n = states.shape[0]
    for k in range(n):
        if not (math.isfinite(actions[k, 0]) and math.isfinite(actions[k, 1])):
            return k
    for k in range(n):
        Ts[k] = min(1.0, max(-1.0, actions[k, 0])) * max_ts
        Tr[k] = min(1.0, max(-1.0, actions[k, 1])) * max_tr
    rk4_step_batch(states, Ts, Tr, P, dt, substeps, max_roll, min_margin, out, status)
    for k in range(n):
        _features(out[k], P[k], targets[k], max_roll, lo, hi, noise[k], obs[k], feat[k])
        if status[k] == 0:
            feat[k, 3] = _reward(out[k, 4], feat[k, 1], targets[k],
                                 min(1.0, max(-1.0, actions[k, 0])),
                                 min(1.0, max(-1.0, actions[k, 1])), max_roll)
        else:
            feat[k, 3] = 0.0
    return -1


def _as_action(action, shape) -> np.ndarray:
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be a numeric array of shape {shape}, "
                         f"got {type(action).__name__}") from None
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    return a


# --------------------------------------------------------------------------- the env
class CPABicycleEnv(gym.Env):
    """
    ## Description

    The Constant Pitch Angle (CPA) bicycle of the thesis: a rear wheel shaped like a ring
    torus and a spherical front wheel, so the rear frame keeps a constant pitch and the
    no-slip constraints are explicit. The model is the validated nonlinear one of
    ``cpa_gym.model`` (three degrees of freedom, roll ``alpha``, steer ``psi`` and rear-wheel
    angle ``chi``, plus the kinematic ``x``, ``y``, heading ``theta`` and front-sphere angle),
    integrated with a compiled fixed-step RK4 (``substeps`` steps per control period).

    Above its *weave speed* the upright bicycle balances itself; below it, it falls over.
    The task is to **balance the bicycle at a target forward speed below the weave speed**,
    using a steer torque and a rear-wheel drive torque. Each episode draws its own target.
    Riding faster than the weave speed (where balancing is free) is not rewarded: the reward
    favours the target speed, and ``info["weave_speed"]`` lets an evaluation check that the
    speed stayed below it.

    ## Action Space

    A `ndarray` with shape `(2,)`, `Box(-1, 1, (2,), float32)`, scaled to torques:

    | Num | Action                                         | Torque at +1 (N m)                  |
    |-----|------------------------------------------------|-------------------------------------|
    | 0   | steer torque (positive turns the bars left)    | `max_steer_torque` (default 1.0)    |
    | 1   | rear-wheel drive torque (positive forward)     | `max_wheel_torque` (default 0.5)    |

    A zero action is zero torque. Values outside [-1, 1] are clipped; a non-finite action, or
    one of the wrong shape, raises `ValueError`.

    Default limits, checked on the thesis bike (weave speed 4.08 m/s) with a steer-torque-only
    LQR on `cpa_gym.analysis.linear.linearize` (Q = diag(10, 1, 1, 0.1) on roll, steer and
    their rates, R = 1 on the torque in N m) plus a proportional speed loop: from the worst
    corner of the default initial perturbations, the peak steer torque is 0.48 N m at the
    slowest default target (0.6 x weave) and 0.44 N m at the fastest, so 1 N m leaves a
    factor of two (and lets the same LQR catch a free fall at 0.6 x weave until about 19
    degrees of lean). A rear-wheel torque of 1 N m accelerates the bicycle by 1.69 m/s^2;
    the model has no rolling resistance, so holding speed costs nearly nothing (the LQR
    run needs 0.01 N m) and 0.5 N m (0.85 m/s^2) crosses the whole default speed range in
    under 2 s.

    ## Observation Space

    A `ndarray` with shape `(8,)`, `float32`, what a real bicycle could sense (IMU, steer
    encoder, wheel encoder):

    | Num | Observation                                   | Unit  | Min             | Max          |
    |-----|-----------------------------------------------|-------|-----------------|--------------|
    | 0   | roll `alpha` (positive leaning left)          | rad   | -pi/2           | pi/2         |
    | 1   | steer `psi` (positive left)                   | rad   | -pi/2           | pi/2         |
    | 2   | roll rate                                     | rad/s | -20             | 20           |
    | 3   | steer rate                                    | rad/s | -50             | 50           |
    | 4   | forward speed `(R + r cos alpha) chi_dot`     | m/s   | -v_max          | v_max        |
    | 5   | target speed                                  | m/s   | 0               | v_max        |
    | 6   | speed error (speed - target)                  | m/s   | -v_max          | v_max        |
    | 7   | yaw (heading) rate `theta_dot`                | rad/s | -20             | 20           |

    `v_max = 2 * max(weave speed, speed_range[1])` (8.16 m/s for the thesis bike).
    Observations are clipped into these bounds, so they always lie in the space. With
    `obs_noise`, independent Gaussian noise (standard deviation per component, or one
    scalar for all) from `self.np_random` is added before clipping; the whole episode's
    noise is drawn at `reset` (so vector and single environments agree).

    ## Rewards

    Per step, with `e = (speed - target) / target`, `a` the clipped action:

        r = 1 - 0.5 * (1 - exp(-(e / 0.1)^2)) - 0.25 * (alpha / max_roll)^2 - 0.025 * |a|^2

    so `r` lies in [0.2, 1]: 1 for balancing upright at the target speed without effort;
    a 10 % speed error costs 0.32 of it and a large error 0.5 (riding at the weave speed
    from a target at 0.6 x weave halves the return), a 10 degree lean about 0.012, full
    torques 0.05. Every surviving step is worth more than falling, and the terminating step
    (capsize or singularity) earns 0. The maximum return is 500 over the default 10 s.

    ## Starting State

    Upright straight running at the target speed (`chi_dot = v / (R + r)`), `x = y = theta
    = 0`, with roll and steer uniform in `[-init_roll, init_roll]` and `[-init_steer,
    init_steer]` (default 3 degrees each) and their rates uniform in `[-init_roll_rate,
    init_roll_rate]`, `[-init_steer_rate, init_steer_rate]` (default 5 degrees/s each). The
    target speed is uniform in `speed_range`, by default `[0.6, 0.95] x` the weave speed of
    the chosen parameters and steering axis (from `cpa_gym.analysis.linear.self_stable_range`,
    converted with `(R + r) chi_dot`: the thesis bike's weave speed is 68.0 rad/s = 4.08 m/s,
    so targets lie in [2.45, 3.88] m/s).

    ## Episode End

    1. Termination (`reason = "capsize"`): `|alpha| > max_roll` (default 45 degrees). In a
       free fall at the slowest default target, the saturated LQR above can no longer
       catch the bicycle once it leans past about 19 degrees (24 with 2 N m), so a bicycle
       falling through 45 degrees is down; 45 degrees is also the largest lean of hard
       cornering, and it stays well inside the model's domain (`|alpha| < 90` degrees;
       constraint margin >= 0.5 at zero steer). (From *rest*, the strong steer authority of
       this small bicycle can right even a 43 degree lean, so 45 degrees never cuts off a
       recoverable start.)
    2. Termination (`reason = "singular"`): the constraint margin
       `min(a_hat / w, cos^2(front camber))` falls below `min_margin` (default 0.25, about
       75 degrees of steer when upright). The no-slip constraints are singular at 0 and the
       yaw and front-sphere rates grow like 1 / margin; no bicycle rides there. (A
       non-finite integration result, not seen on the domain, is reported the same way.)
    3. Truncation (`reason = "time_limit"`): `time_limit` simulated seconds (default 10 s,
       500 steps; `gymnasium.make` also adds `TimeLimit(max_episode_steps=500)`, so pass
       `max_episode_steps` too if you change `time_limit` or `dt`).

    ## Arguments

    ```python
    >>> import gymnasium as gym, cpa_gym
    >>> env = gym.make("CPABicycle-v0", render_mode="rgb_array", obs_noise=0.001)
    >>> obs, info = env.reset(seed=0, options={"alpha": 0.1, "target_speed": 3.0})
    ```

    | Parameter          | Type                     | Default        | Description                                      |
    |--------------------|--------------------------|----------------|--------------------------------------------------|
    | `params`           | BicycleParameters or str | thesis bike    | physical parameters or a preset name             |
    | `steer_axis`       | str                      | "consistent"   | "consistent" or "appendix" steering-axis pivot   |
    | `speed_range`      | (float, float) or None   | None           | target speeds (m/s); None: 0.6-0.95 x weave      |
    | `init_roll`        | float                    | 3 deg (rad)    | half-width of the initial roll draw              |
    | `init_steer`       | float                    | 3 deg (rad)    | half-width of the initial steer draw             |
    | `init_roll_rate`   | float                    | 5 deg/s        | half-width of the initial roll-rate draw (rad/s) |
    | `init_steer_rate`  | float                    | 5 deg/s        | half-width of the initial steer-rate draw        |
    | `max_steer_torque` | float                    | 1.0            | steer torque at action +1 (N m)                  |
    | `max_wheel_torque` | float                    | 0.5            | rear-wheel torque at action +1 (N m)             |
    | `max_roll`         | float                    | 45 deg (rad)   | capsize threshold, in (0, 80 deg]                |
    | `min_margin`       | float                    | 0.25           | constraint-margin threshold                      |
    | `dt`               | float                    | 0.02           | control period (s)                               |
    | `substeps`         | int                      | 4              | RK4 steps per control period                     |
    | `obs_noise`        | float or 8 floats        | 0.0            | observation noise standard deviation(s)          |
    | `time_limit`       | float                    | 10.0           | simulated seconds before truncation              |
    | `render_mode`      | str or None              | None           | "human" or "rgb_array"                           |

    Bad values raise `ValueError` naming the argument. `reset(options=...)` may fix any of
    `alpha`, `psi`, `alpha_dot`, `psi_dot`, `chi_dot` (rad, rad/s) and `target_speed` (m/s);
    the others are drawn as usual.

    ## Info

    `state` (the full float64 10-vector `(x, y, theta, chi_f, alpha, psi, chi, alpha_dot,
    psi_dot, chi_dot)`), `energy` (J), `position` (x, y of the rear contact, m), `heading`
    (rad), `speed`, `target_speed`, `weave_speed` (m/s; None if never self-stable), `time` (s),
    and on the final step `reason` in {"capsize", "singular", "time_limit"}.

    ## Vectorized environment

    `gym.make_vec("CPABicycle-v0", num_envs=N)` gives `CPABicycleVectorEnv`, one compiled
    call per step for all sub-environments; `cpa_gym.envs.sb3.make_sb3_vec_env` gives the
    same as a Stable-Baselines3 `VecEnv`.

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": int(round(1 / DEFAULT_DT))}

    def __init__(self, params=None, steer_axis="consistent", speed_range=None,
                 init_roll=math.radians(3.0), init_steer=math.radians(3.0),
                 init_roll_rate=math.radians(5.0), init_steer_rate=math.radians(5.0),
                 max_steer_torque=1.0, max_wheel_torque=0.5, max_roll=math.radians(45.0),
                 min_margin=0.25, dt=DEFAULT_DT, substeps=DEFAULT_SUBSTEPS, obs_noise=0.0,
                 time_limit=10.0, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.cfg = _EnvConfig(params, steer_axis, speed_range, init_roll, init_steer,
                              init_roll_rate, init_steer_rate, max_steer_torque,
                              max_wheel_torque, max_roll, min_margin, dt, substeps, obs_noise,
                              time_limit)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=1.0 / self.cfg.dt)
        self.observation_space = self.cfg.observation_space()
        self.action_space = self.cfg.action_space()
        self.bike = self.cfg.bike
        self.dt = self.cfg.dt
        self.weave_speed = self.cfg.weave_speed
        self._zero_noise = np.zeros(N_OBS)
        self._state = np.zeros(10)
        self._next = np.zeros(10)
        self._obs = np.zeros(N_OBS, dtype=np.float32)
        self._feat = np.zeros(4)
        self._target = 0.0
        self._noise = None
        self._steps = 0
        self._path: list[tuple[float, float]] = []
        self._renderer = None

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        opts = self.cfg.check_options(options)
        self._state, self._target, self._noise = self.cfg.draw_episode(self.np_random, opts)
        self._next = np.empty(10)
        self._steps = 0
        self._observe()
        self._path = [(float(self._state[0]), float(self._state[1]))]
        if self.render_mode == "human":
            self.render()
        info = self._info()
        del info["_reward"]
        return self._obs.copy(), info

    def step(self, action):
        if type(action) is np.ndarray and action.shape == (2,) and (
                action.dtype == np.float64 or action.dtype == np.float32):
            a = action                      # fast path (float32 or float64, no copy)
        else:
            a = _as_action(action, (2,))
        cfg = self.cfg
        noise = self._zero_noise if self._noise is None else \
            self._noise[min(self._steps + 1, cfg.max_steps)]
        st = _step_single(self._state, a, cfg.p, cfg.max_steer_torque, cfg.max_wheel_torque,
                          cfg.dt, cfg.substeps, cfg.max_roll, cfg.min_margin, self._target,
                          cfg.obs_low64, cfg.obs_high64, noise, self._next, self._obs,
                          self._feat)
        if st == -1:
            raise ValueError(f"action must be finite, got {a}")
        self._state, self._next = self._next, self._state
        self._steps += 1
        info = self._info()
        if st != OK:
            info["reason"] = REASONS.get(st, "singular")
            terminated, truncated = True, False
        elif self._steps >= cfg.max_steps:
            info["reason"] = "time_limit"
            terminated, truncated = False, True
        else:
            terminated = truncated = False
        if self.render_mode is not None:
            self._path.append((info["position"]))
            if self.render_mode == "human":
                self.render()
        return self._obs.copy(), info.pop("_reward"), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode="
                            "'rgb_array' or 'human' to the constructor")
            return None
        if self._renderer is None:
            from .render import BicycleRenderer

            self._renderer = BicycleRenderer(self.render_mode, fps=self.metadata["render_fps"])
        return self._renderer.draw(self._render_data())

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ helpers
    def _observe(self):
        noise = self._zero_noise if self._noise is None else self._noise[0]
        _features(self._state, self.cfg.p, self._target, self.cfg.max_roll, self.cfg.obs_low64,
                  self.cfg.obs_high64, noise, self._obs, self._feat)

    def _info(self) -> dict:
        s = self._state
        x, y, th = s[:3].tolist()
        energy, speed, _, reward = self._feat.tolist()
        return {"state": s.copy(), "energy": energy, "position": (x, y), "heading": th,
                "speed": speed, "target_speed": self._target,
                "weave_speed": self.cfg.weave_speed_info, "time": self._steps * self.cfg.dt,
                "_reward": reward}

    def _render_data(self) -> dict:
        cfg = self.cfg
        return {"state": self._state, "params": cfg.params, "path": self._path,
                "speed": float(self._feat[1]), "target_speed": self._target,
                "weave_speed": self.weave_speed, "speed_bound": cfg.speed_bound,
                "time": self._steps * cfg.dt, "max_roll": cfg.max_roll,
                "front_contact": cfg.bike.front_contact(self._state)}

    @property
    def state(self) -> np.ndarray:
        """Copy of the full state (10,)."""
        return self._state.copy()

    @property
    def target_speed(self) -> float:
        return self._target

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_renderer"] = None       # pygame surfaces do not pickle; recreated on render()
        return d
