"""Stability analysis of the CPA bicycle: linearisation and eigenvalues against speed, the
self-stable range, steady turns, steer-torque controllability and LQR gains, and the passive
(zero-torque) Monte Carlo baseline. ``python -m cpa_gym.analysis --help`` for the CLI.

Figures live in ``cpa_gym.analysis.figures`` (imported on demand: matplotlib is not loaded by
``import cpa_gym.analysis``).
"""

from .control import (
    controllability_sweep,
    lqr_gain,
    min_balancing_torque,
    steer_controllability_limit,
)
from .linear import eigenvalues, linearize, max_real_part, numerical_jacobian, self_stable_range
from .passive import PassiveResult, passive_monte_carlo
from .turns import (
    SteadyTurnError,
    TurnBranch,
    TurnLinearization,
    linearize_turn,
    steady_turn,
    steady_turn_branch,
)

__all__ = [
    "eigenvalues",
    "linearize",
    "max_real_part",
    "numerical_jacobian",
    "self_stable_range",
    "steady_turn",
    "steady_turn_branch",
    "SteadyTurnError",
    "TurnBranch",
    "TurnLinearization",
    "linearize_turn",
    "lqr_gain",
    "steer_controllability_limit",
    "min_balancing_torque",
    "controllability_sweep",
    "passive_monte_carlo",
    "PassiveResult",
]
