"""cpa-gym: the Constant Pitch Angle bicycle as a validated model and a Gymnasium benchmark.

``import cpa_gym`` registers ``CPABicycle-v0`` with Gymnasium.
"""

from . import jit_cache  # noqa: F401  (first: numba picks a kernel's cache stamp when it is decorated)
from .model.bicycle import STATE_NAMES, CPABicycle
from .params import BicycleParameters
from .reference import simulate

__all__ = ["BicycleParameters", "CPABicycle", "STATE_NAMES", "simulate"]
__version__ = "0.2.0"

from . import envs  # noqa: E402,F401  (registers CPABicycle-v0)
