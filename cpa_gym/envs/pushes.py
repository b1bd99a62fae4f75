"""Pushes: pulses of a horizontal force on the rear frame at its mass centre, perpendicular to
the heading (where a rider's hip or a gust pushes; positive to the left), for every task.

The keywords ``push_force`` (N, the largest magnitude; 0: no pushes), ``push_duration`` (s)
and ``push_interval`` (s, the mean of the exponential gaps between pulses) give random
pulses; the reset option ``{"push": {"time": t, "force": F, "duration": d}}`` adds one
scripted pulse. A pulse's edges lie on the control steps (its force is constant over each
step it acts in, which the integrator's order needs), so its time and duration must be whole
numbers of steps. The whole episode's pulses are drawn at reset, after everything else the
episode draws, into a table of the force of each step; the compiled step takes a table's
column (``cpa_gym.pushing`` puts it in the equations of motion and the ground forces).
"""

from __future__ import annotations

import numpy as np

from ..checks import real

__all__ = ["push_settings", "check_push_option", "whole_steps", "PushTable", "PUSH_OPTION_KEYS"]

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


class PushTable:
    """The lateral force of every step of each row's episode (N), (n, max_steps)."""

    def __init__(self, n: int, max_steps: int):
        self.table = np.zeros((n, max_steps))
        self._rows = np.arange(n)
        self._last = max_steps - 1

    def reset(self, i: int, rng, cfg, scripted: dict | None) -> None:
        """Row i's pulses for a new episode: random ones (``cfg.has_pushes``), drawn from
        ``rng``, then the ``scripted`` one (``check_push_option``'s dict) added."""
        row = self.table[i]
        row[:] = 0.0
        n = row.shape[0]
        if cfg.has_pushes:
            k = 0
            while True:
                gap = max(1, round(rng.exponential(cfg.push_interval) / cfg.dt))
                start = k + gap
                if start >= n:
                    break
                magnitude = cfg.push_force * (1.0 - rng.random())  # in (0, push_force]
                sign = 1.0 if rng.random() < 0.5 else -1.0
                row[start : start + cfg.push_steps] = sign * magnitude
                k = start + cfg.push_steps
        if scripted is not None:
            a = scripted["start"]
            row[a : a + scripted["steps"]] += scripted["force"]

    def at(self, steps: np.ndarray) -> np.ndarray:
        """The force of each row's next step (steps taken so far: ``steps``)."""
        return self.table[self._rows, np.minimum(steps, self._last)]
