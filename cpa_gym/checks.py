"""Argument checks shared by the package and the agents: real numbers, counts, parameter
sets and the steering-axis choice.

A bool is never a number here (``True`` is an ``int`` to Python, but a flag passed where a
count or a length is expected is a mistake). Numpy scalars count as numbers.

>>> real("dt", 0.01, 0.0, 0.1, lo_open=True)
0.01
>>> real("dt", 0.0, 0.0, lo_open=True)
Traceback (most recent call last):
...
ValueError: dt must be > 0.0, got 0.0
>>> count("num_envs", True)
Traceback (most recent call last):
...
TypeError: num_envs must be a positive integer, got True
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["is_integer", "is_real", "real", "count", "steer_axis", "STEER_AXES"]

#: The steering-axis pivots a bicycle can be built with (``BicycleParameters.steer_pivot``).
STEER_AXES = ("consistent", "appendix")


def is_integer(v) -> bool:
    """Whether ``v`` is an integer (Python or numpy), not a bool."""
    return not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, np.integer))


def is_real(v) -> bool:
    """Whether ``v`` is a real number (Python or numpy int or float), not a bool."""
    return not isinstance(v, (bool, np.bool_)) and isinstance(
        v, (int, float, np.integer, np.floating)
    )


def real(name: str, v, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False) -> float:
    """``v`` as a finite float in the given bounds (closed unless ``lo_open`` / ``hi_open``);
    ``TypeError`` for a non-number, ``ValueError`` for a number out of bounds, both naming
    ``name``."""
    if not is_real(v):
        raise TypeError(f"{name} must be a real number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ValueError(f"{name} must be {'<' if hi_open else '<='} {hi}, got {v}")
    return v


def count(name: str, v, lo: int = 1) -> int:
    """``v`` as an int of at least ``lo``; ``TypeError`` for a non-integer, ``ValueError``
    below ``lo``."""
    if not is_integer(v):
        raise TypeError(f"{name} must be a positive integer, got {v!r}")
    if v < lo:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def steer_axis(v) -> str:
    """``v`` if it names a steering-axis pivot (``STEER_AXES``), else ``ValueError``."""
    if v not in STEER_AXES:
        raise ValueError(f"steer_axis must be 'consistent' or 'appendix', got {v!r}")
    return v
