"""The bicycle of an episode: its parameters with the speeds a task needs of it (weave and
steer-only limit), and the weave speed of any parameter set."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import checks
from ..model.linear import characteristic_speeds
from ..params import BicycleParameters, as_parameters

__all__ = ["EpisodeBicycle", "weave_speed"]


def weave_speed(
    params: BicycleParameters | str | None = None, steer_axis: str = "consistent"
) -> float:
    """Weave (lowest self-stable) forward speed in m/s, ``(R + r) * chi_dot_weave``;
    ``inf`` if upright running is never self-stable. Cached per parameter set."""
    return characteristic_speeds(as_parameters(params), checks.steer_axis(steer_axis)).weave


@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeBicycle:
    """The bicycle of one episode: its ``params``, parameter vector ``p``, characteristic
    speeds (m/s; ``steer_limit`` nan where the task did not need it), target-speed range
    (m/s), ``summary`` (the ``PARAM_OBS_NAMES`` values) and ``info`` (``params.to_dict()``,
    what ``info["params"]`` reports)."""

    params: BicycleParameters
    p: np.ndarray
    weave_speed: float
    steer_limit: float
    target_speeds: tuple
    summary: np.ndarray
    info: dict
    flat: np.ndarray

    @classmethod
    def of(cls, params, p, weave, steer_limit, target_speeds):
        """The ``EpisodeBicycle`` of ``params`` with parameter vector ``p`` and its speeds."""
        summary = np.array([weave, steer_limit, params.wheelbase, params.trail, params.total_mass])
        p = np.ascontiguousarray(p, dtype=np.float64)
        p.setflags(write=False)
        # Tensors as tuples: the dict can be handed out with a shallow copy.
        info = {k: (tuple(v) if isinstance(v, list) else v) for k, v in params.to_dict().items()}
        flat = np.array(
            [x for v in info.values() for x in (v if isinstance(v, tuple) else (v,))],
            dtype=np.float64,
        )
        return cls(
            params,
            p,
            float(weave),
            float(steer_limit),
            (float(target_speeds[0]), float(target_speeds[1])),
            summary,
            info,
            flat,
        )

    @property
    def weave_speed_info(self):
        """The weave speed as ``info`` reports it: m/s, or None if never self-stable."""
        return self.weave_speed if math.isfinite(self.weave_speed) else None


def param_slices(d: dict) -> dict:
    """Key -> (first column, width; 0 for a scalar) of the flattened ``to_dict`` values."""
    out, a = {}, 0
    for k, v in d.items():
        w = len(v) if isinstance(v, tuple) else 0
        out[k] = (a, w)
        a += max(w, 1)
    return out
