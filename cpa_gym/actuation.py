"""The actuators between a torque command and the torque that acts.

A first-order lag with time constant tau (s) and a rate limit R (N m/s), per torque (steer,
rear wheel),

    dT/dt = clip((c - T) / tau, -R, R)          (tau = 0: dT/dt = R sign(c - T) until T = c)

with the command c constant over a control step. Its solution is closed-form, so the
integrator evaluates the torque exactly at every stage time (``torque_at``): while the lag
would ask for more than R (|c - T| > R tau) the torque ramps at R, then it decays
exponentially towards c. With tau = 0 and R = inf the torque is the command itself, which
the integrator then uses unchanged (the environments' default, bit for bit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .checks import is_integer

__all__ = [
    "torque_at",
    "actuator_torques",
    "any_lag",
    "actuator_constants",
    "rate_limit_gap",
    "actuator_keywords",
    "actuator_ranges",
    "draw_actuators",
    "actuator_settings",
]


@njit(cache=True)
def torque_at(T0, c, t, tau, rate):
    """The torque t seconds after it was T0, driven towards the constant command c through a
    lag of time constant ``tau`` (s, >= 0) and a rate limit ``rate`` (N m/s, > 0, inf for
    none): the closed-form solution of the module docstring's equation."""
    e0 = c - T0
    s = 1.0 if e0 >= 0.0 else -1.0
    a0 = abs(e0)
    if tau == 0.0:  # a pure rate limit (or none: rate inf, where inf * 0 would be NaN)
        return c if rate == math.inf or rate * t >= a0 else T0 + s * rate * t
    knee = rate * tau  # the largest |c - T| at which the lag's rate is within the limit
    if a0 <= knee:
        return c - e0 * math.exp(-t / tau)
    t1 = (a0 - knee) / rate  # the ramp's end
    if t <= t1:
        return T0 + s * rate * t
    return c - s * knee * math.exp(-(t - t1) / tau)


@njit(cache=True)
def actuator_torques(T0, C, i0, nb, t, act, out):
    """out[lane, k] = ``torque_at`` of rows i0 .. i0 + nb - 1 of T0 and C (N, 2) at time t;
    ``act`` the actuators' (tau_steer, tau_wheel, rate_steer, rate_wheel), (1, 4) for every
    row or (N, 4) one row each."""
    shared = act.shape[0] == 1
    for k in range(2):
        # one bicycle's actuators: the lag's decay at t once for the block (the lanes within
        # the rate limit, every lane without one, need nothing else, and get torque_at's bits)
        dec = math.exp(-t / act[0, k]) if shared and act[0, k] > 0.0 else 0.0
        for lane in range(nb):
            r = 0 if shared else i0 + lane
            tau, rate = act[r, k], act[r, 2 + k]
            T, c = T0[i0 + lane, k], C[i0 + lane, k]
            if tau > 0.0 and abs(c - T) <= rate * tau:
                out[lane, k] = c - (c - T) * (dec if shared else math.exp(-t / tau))
            else:
                out[lane, k] = torque_at(T, c, t, tau, rate)


@njit(cache=True)
def any_lag(act, i0, nb):
    """Whether any of rows i0 .. i0 + nb - 1 has a lag or a rate limit (``act`` as
    ``actuator_torques`` takes it)."""
    for lane in range(nb if act.shape[0] > 1 else 1):
        r = 0 if act.shape[0] == 1 else i0 + lane
        if act[r, 0] > 0.0 or act[r, 1] > 0.0 or act[r, 2] < math.inf or act[r, 3] < math.inf:
            return True
    return False


def actuator_constants(tau, rate) -> np.ndarray:
    """(tau_steer, tau_wheel, rate_steer, rate_wheel) (4,), as the compiled step takes them
    (one row of ``act``), from a
    time constant and a rate limit that are each None (none), a number for both torques or a
    (steer, wheel) pair; ``ValueError`` for a negative time constant or a rate limit that is
    not positive."""
    out = np.empty(4)
    for j, (name, value, none) in enumerate(
        (("actuator_tau", tau, 0.0), ("torque_rate_limit", rate, math.inf))
    ):
        v = np.broadcast_to(np.asarray(none if value is None else value, dtype=np.float64), (2,))
        if name == "actuator_tau" and not np.all(np.isfinite(v) & (v >= 0.0)):
            raise ValueError(f"{name} must be None or finite and >= 0 (s), got {value!r}")
        if name == "torque_rate_limit" and not np.all(v > 0.0):
            raise ValueError(f"{name} must be None or > 0 (N m/s; inf for none), got {value!r}")
        out[2 * j : 2 * j + 2] = v
    return out


def rate_limit_gap(act) -> np.ndarray:
    """R tau of each torque, from ``actuator_constants``' (4,): the largest |command - torque|
    at a step's start at which the rate limit R never acts within the step (under the lag the
    torque's rate |c - T| / tau only falls), inf where a torque has no lag or no limit."""
    tau, rate = np.asarray(act[:2]), np.asarray(act[2:])
    return np.where((tau > 0.0) & np.isfinite(rate), rate * tau, np.inf)


def actuator_keywords(action_delay, actuator_tau, torque_rate_limit) -> tuple:
    """The task keywords of the actuators, validated (``TypeError``/``ValueError`` naming
    the keyword): (delay as an int, tau and the rate limit as None, a float or a pair of
    floats, ``actuator_constants``)."""
    d = action_delay
    if not is_integer(d) or isinstance(d, bool):
        raise TypeError(f"action_delay must be a whole number of steps, got {d!r}")
    if not 0 <= d <= 100:
        raise ValueError(f"action_delay must lie in [0, 100] steps, got {d}")
    out = [int(d)]
    for name, v in (("actuator_tau", actuator_tau), ("torque_rate_limit", torque_rate_limit)):
        msg = f"{name} must be None, a number or a (steer, wheel) pair, got {v!r}"
        if v is not None:
            if isinstance(v, (bool, str, bytes)) or np.shape(v) not in ((), (2,)):
                raise TypeError(msg)
            try:
                a = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                raise TypeError(msg) from None
            v = float(a) if a.ndim == 0 else (float(a[0]), float(a[1]))
        out.append(v)
    return (*out, actuator_constants(out[1], out[2]))


def _range(name, v, lo_ok, integer=False):
    """A validated (low, high) range of keyword ``name`` (None stays None)."""
    if v is None:
        return None
    msg = f"{name} must be None or a (low, high) pair with {lo_ok[1]} <= low <= high, got {v!r}"
    if isinstance(v, (str, bytes)) or np.shape(v) != (2,):
        raise TypeError(msg)
    if integer:
        if not all(is_integer(x) and not isinstance(x, bool) for x in v):
            raise TypeError(msg)
        lo, hi = int(v[0]), int(v[1])
    else:
        try:
            lo, hi = float(v[0]), float(v[1])
        except (TypeError, ValueError):
            raise TypeError(msg) from None
    if not (lo_ok[0](lo) and lo <= hi and math.isfinite(hi)):
        raise ValueError(msg)
    return lo, hi


def actuator_ranges(delay_range, tau_range, rate_range, delay, tau, rate) -> tuple:
    """The per-episode ranges of the actuators, validated: (delay (ints, 0..100), tau (s,
    >= 0), rate limit (N m/s, > 0)), each None or (low, high); a range and its fixed keyword
    both given is a ``ValueError``."""
    out = (
        _range("action_delay_range", delay_range, (lambda x: 0 <= x, "0"), integer=True),
        _range("actuator_tau_range", tau_range, (lambda x: x >= 0.0, "0")),
        _range("torque_rate_limit_range", rate_range, (lambda x: x > 0.0, "0 <")),
    )
    if out[0] is not None and out[0][1] > 100:
        raise ValueError(f"action_delay_range must lie in [0, 100] steps, got {delay_range!r}")
    for name, r, fixed, none in (
        ("action_delay", out[0], delay, 0),
        ("actuator_tau", out[1], tau, None),
        ("torque_rate_limit", out[2], rate, None),
    ):
        if r is not None and fixed != none:
            raise ValueError(f"{name} and {name}_range are both given: give one")
    return out


def draw_actuators(rng, ranges, fixed) -> tuple:
    """One episode's (delay, act row (4,)): each ranged level drawn uniformly from ``rng``
    (the delay an integer of its range, tau and the rate limit per torque), the others
    ``fixed`` = (delay, act row)."""
    delay_r, tau_r, rate_r = ranges
    delay, act = fixed[0], np.array(fixed[1], dtype=np.float64)
    if delay_r is not None:
        delay = int(rng.integers(delay_r[0], delay_r[1] + 1))
    if tau_r is not None:
        act[:2] = rng.uniform(tau_r[0], tau_r[1], 2)
    if rate_r is not None:
        act[2:] = rng.uniform(rate_r[0], rate_r[1], 2)
    return delay, act


def actuator_settings(delay, tau, rate, delay_range, tau_range, rate_range) -> dict:
    """The actuator keywords of a task, validated, and what follows from them: the
    ``TaskConfig`` attributes of the same names."""
    delay, tau, rate, act = actuator_keywords(delay, tau, rate)
    ranges = actuator_ranges(delay_range, tau_range, rate_range, delay, tau, rate)
    ranged = any(r is not None for r in ranges)
    return {
        "action_delay": delay,
        "actuator_tau": tau,
        "torque_rate_limit": rate,
        "has_actuators": bool(act[0] > 0 or act[1] > 0 or np.isfinite(act[2:]).any()),
        "actuator_ranges": ranges if ranged else None,
        "actuator_fixed": (delay, tuple(float(x) for x in act)),
        "max_action_delay": delay if ranges[0] is None else ranges[0][1],
    }


def step_actuators(T, start_torques, actuator_tau, torque_rate_limit):
    """(T0, act) for the compiled block: the actuators' constants and the torques at the
    step's start (zeros if not given; T itself, unread, without actuators)."""
    act = actuator_constants(actuator_tau, torque_rate_limit).reshape(1, 4)
    if start_torques is None:
        return (
            T
            if act[0, 0] == act[0, 1] == 0.0 and np.all(np.isinf(act[0, 2:]))
            else np.zeros_like(T)
        ), act
    T0 = np.ascontiguousarray(start_torques, dtype=np.float64)
    if T0.shape != T.shape or not np.all(np.isfinite(T0)):
        raise ValueError(f"start_torques must be finite of shape {T.shape}, got {T0.shape}")
    return T0, act
