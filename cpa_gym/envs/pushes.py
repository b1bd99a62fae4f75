"""Pushes: pulses of a horizontal force on the rear frame at its mass centre, perpendicular to
the heading (where a rider's hip or a gust pushes; positive to the left), for every task.

The keywords ``push_force`` (N, the largest magnitude; 0: no pushes), ``push_duration`` (s)
and ``push_interval`` (s, the mean of the exponential gaps between pulses) give random
pulses; the reset option ``{"push": {"time": t, "force": F, "duration": d}}`` adds one
scripted pulse. A pulse's edges lie on the control steps (its force is constant over each
step it acts in, which the integrator's order needs), so its time and duration must be whole
numbers of steps. At reset, after everything else the episode draws, the episode draws the
key of its pulses' stream; each pulse is drawn from it when the last one has ended
(``PushSchedule``), and the compiled step takes each step's force (``cpa_gym.pushing`` puts
it in the equations of motion and the ground forces).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..checks import real
from .streams import draw_key, pulse

__all__ = ["push_settings", "check_push_option", "whole_steps", "PushSchedule", "PUSH_OPTION_KEYS"]

#: The keys of the ``push`` reset option: s, N (positive to the left), s.
PUSH_OPTION_KEYS = ("time", "force", "duration")


def whole_steps(name: str, seconds: float, dt: float, allow_zero: bool = False) -> int:
    """``seconds`` as a whole number of control steps of ``dt`` (ValueError otherwise)."""
    k = seconds / dt
    n = round(k)
    if abs(k - n) > 1e-6 * max(1.0, abs(k)) or (n == 0 and not allow_zero):
        what = "zero or " if allow_zero else ""
        raise ValueError(
            f"{name} must be {what}a positive whole number of control steps (dt = {dt} s): "
            f"a pulse's edges lie on the steps; got {seconds} s ({k:g} steps)"
        )
    return int(n)


def push_settings(force, duration, interval, dt: float) -> dict:
    """The push keywords of a task, validated, and what follows from them: the ``TaskConfig``
    attributes of the same names, ``push_steps`` (the pulse's steps) and ``has_pushes``."""
    force = real("push_force", force, 0.0, 1e4)
    duration = real("push_duration", duration, 0.0, 10.0, lo_open=True)
    interval = real("push_interval", interval, 0.0, 1e4, lo_open=True)
    return {
        "push_force": force,
        "push_duration": duration,
        "push_interval": interval,
        "push_steps": whole_steps("push_duration", duration, dt),
        "has_pushes": force > 0.0,
    }


def check_push_option(value, dt: float, max_steps: int) -> dict:
    """The ``push`` reset option validated: {"start": step, "steps": n, "force": N}."""
    if not isinstance(value, dict):
        raise TypeError(
            "options['push'] must be a dict with keys time (s), force (N) and duration (s), "
            f"got {type(value).__name__}"
        )
    keys = set(value)
    if keys != set(PUSH_OPTION_KEYS):
        missing = sorted(set(PUSH_OPTION_KEYS) - keys)
        extra = sorted(keys - set(PUSH_OPTION_KEYS), key=repr)
        raise ValueError(
            f"options['push'] needs exactly the keys {PUSH_OPTION_KEYS}; "
            f"missing {missing}, unknown {extra}"
        )
    t = real("options['push']['time']", value["time"], 0.0, max_steps * dt, hi_open=True)
    f = real("options['push']['force']", value["force"], -1e4, 1e4)
    d = real("options['push']['duration']", value["duration"], 0.0, 10.0, lo_open=True)
    return {
        "start": whole_steps("options['push']['time']", t, dt, allow_zero=True),
        "steps": whole_steps("options['push']['duration']", d, dt),
        "force": f,
    }


class PushSchedule:
    """The lateral force of each row's episode, step by step (N): its random pulses, drawn
    as the episode reaches them from a stream keyed at reset (``cpa_gym.envs.streams``),
    plus its scripted pulse."""

    def __init__(self, n: int):
        self.keys = np.zeros(n, dtype=np.uint64)
        self.count = np.zeros(n, dtype=np.int64)  # random pulses drawn so far
        self.start = np.zeros(n, dtype=np.int64)  # the last one's steps: start..end-1
        self.end = np.zeros(n, dtype=np.int64)
        self.value = np.zeros(n)  # and its force
        self.scripted = np.zeros((n, 3))  # start step, end step, force (0 0 0: none)
        self._out = np.zeros(n)

    def reset(self, i: int, rng, cfg, scripted: dict | None) -> None:
        """Row i's pulses for a new episode: random ones (``cfg.has_pushes``; one draw from
        ``rng``, the stream's key), then the ``scripted`` one (``check_push_option``'s dict)."""
        if cfg.has_pushes:
            self.keys[i] = draw_key(rng)
        self.count[i] = self.start[i] = self.end[i] = 0
        self.value[i] = 0.0
        s = scripted
        self.scripted[i] = (
            (0, 0, 0.0) if s is None else (s["start"], s["start"] + s["steps"], s["force"])
        )

    def at(self, steps: np.ndarray, cfg) -> np.ndarray:
        """The force of each row's next step (steps taken so far: ``steps``)."""
        pushes_at(
            self.keys,
            self.count,
            self.start,
            self.end,
            self.value,
            cfg.has_pushes,
            self.scripted,
            steps,
            cfg.push_interval / cfg.dt,
            cfg.push_steps,
            cfg.push_force,
            self._out,
        )
        return self._out

    def forces(self, i: int, n_steps: int, cfg) -> np.ndarray:
        """Row i's force over its episode's first ``n_steps`` steps, from its key and
        scripted pulse alone (the schedule's state is left as it is)."""
        one = PushSchedule(1)
        one.keys[0], one.scripted[0] = self.keys[i], self.scripted[i]
        return np.array([one.at(np.array([k]), cfg)[0] for k in range(n_steps)])


@njit(cache=True)
def pushes_at(
    keys, count, start, end, value, random, scripted, steps, interval, length, force, out
):
    """``PushSchedule.at`` compiled: the random pulses (with ``random``, the task's
    ``has_pushes``) advanced to each row's step (``streams.pulse``), the scripted pulse added."""
    for i in range(keys.shape[0]):
        k = steps[i]
        f = 0.0
        if random:
            while k >= end[i]:
                gap, v = pulse(keys[i], count[i], interval, force)
                count[i] += 1
                start[i] = end[i] + gap
                end[i] = start[i] + length
                value[i] = v
            if k >= start[i]:
                f = value[i]
        if scripted[i, 0] <= k < scripted[i, 1]:
            f += scripted[i, 2]
        out[i] = f
