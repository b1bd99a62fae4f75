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

__all__ = ["torque_at", "actuator_torques", "actuator_constants", "actuator_keywords"]


@njit(cache=True)
def torque_at(T0, c, t, tau, rate):
    """The torque t seconds after it was T0, driven towards the constant command c through a
    lag of time constant ``tau`` (s, >= 0) and a rate limit ``rate`` (N m/s, > 0, inf for
    none): the closed-form solution of the module docstring's equation."""
    e0 = c - T0
    s = 1.0 if e0 >= 0.0 else -1.0
    a0 = abs(e0)
    if tau == 0.0:  # a pure rate limit: a ramp that stops at the command
        return c if rate * t >= a0 else T0 + s * rate * t
    knee = rate * tau  # the largest |c - T| at which the lag's rate is within the limit
    if a0 <= knee:
        return c - e0 * math.exp(-t / tau)
    t1 = (a0 - knee) / rate  # the ramp's end
    if t <= t1:
        return T0 + s * rate * t
    return c - s * knee * math.exp(-(t - t1) / tau)


@njit(cache=True)
def actuator_torques(T0, C, i0, nb, t, tau, rate, out):
    """out[lane, k] = ``torque_at`` of rows i0 .. i0 + nb - 1 of T0 and C (N, 2) at time t,
    with (steer, wheel) time constants ``tau`` (2,) and rate limits ``rate`` (2,)."""
    for k in range(2):
        # the lag's decay at t, once for the block: the lanes within the rate limit (every
        # lane without one) need nothing else, and get torque_at's bits
        dec = math.exp(-t / tau[k]) if tau[k] > 0.0 else 0.0
        knee = rate[k] * tau[k]
        for lane in range(nb):
            T, c = T0[i0 + lane, k], C[i0 + lane, k]
            if tau[k] > 0.0 and abs(c - T) <= knee:
                out[lane, k] = c - (c - T) * dec
            else:
                out[lane, k] = torque_at(T, c, t, tau[k], rate[k])


def actuator_constants(tau, rate) -> np.ndarray:
    """(tau_steer, tau_wheel, rate_steer, rate_wheel) as the compiled step takes them, from a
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
