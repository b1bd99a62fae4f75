"""The names and bounds every CPA bicycle task shares: what is observed (and in which
order), what ``info`` and ``reset``'s options hold, the bounds of the observation space, the
speed ranges of the registered tasks, and the angle and step-count helpers."""

from __future__ import annotations

import math

import numpy as np

from ..checks import real
from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, PSI, PSI_DOT

__all__ = [
    "BALANCE_WINDOW",
    "BALANCE_MAX_RMS_ROLL_DEG",
    "BALANCE_SPEED_TOL",
    "BALANCE_MAX_RMS_HEADING_DEG",
    "OBS_NAMES",
    "N_OBS",
    "BALANCE_OBS_NAMES",
    "N_BALANCE_OBS",
    "HEADING_ERROR",
    "HEADING_COMMANDS",
    "PARAM_OBS_NAMES",
    "BICYCLE_ATTEMPTS",
    "SPREAD_SPEED_HEADROOM",
    "RESET_OPTION_KEYS",
    "HEADING_OPTION_KEYS",
    "FEATURE_NAMES",
    "INFO_KEYS",
    "HEADING_INFO_KEYS",
    "SPEED_RANGES",
    "resolve_speed_range",
    "ROLL_BOUND",
    "STEER_BOUND",
    "ROLL_RATE_BOUND",
    "STEER_RATE_BOUND",
    "YAW_RATE_BOUND",
    "TASK_DTYPE",
    "TARGET_DISTRIBUTIONS",
    "wrap_angle",
    "wrap_float",
    "episode_steps",
]

#: The balanced measure of every task's evaluation (``cpa_gym_agents.rollouts.metrics``) and
#: of the balanced ceiling (``cpa_gym.analysis.balance``): over the last ``BALANCE_WINDOW``
#: seconds of an episode that ran to its end, the RMS roll and the RMS heading error within
#: their bounds and the mean speed within ``BALANCE_SPEED_TOL`` of the target.
BALANCE_WINDOW = 2.0  # s, the end of the episode that is judged
BALANCE_MAX_RMS_ROLL_DEG = 2.0  # degrees, RMS roll over that window
BALANCE_SPEED_TOL = 0.05  # relative error of the mean speed over that window
BALANCE_MAX_RMS_HEADING_DEG = 5.0  # degrees, RMS heading error over that window

#: Observation components, in order. The ``-v0`` tasks observe the first eight
#: (``BALANCE_OBS_NAMES``); tasks with a commanded heading (``heading_command`` set, the
#: ``-v1`` tasks) all nine.
OBS_NAMES = (
    "roll",
    "steer",
    "roll_rate",
    "steer_rate",
    "speed",
    "target_speed",
    "speed_error",
    "yaw_rate",
    "heading_error",
)
N_OBS = len(OBS_NAMES)
BALANCE_OBS_NAMES = OBS_NAMES[:8]
N_BALANCE_OBS = len(BALANCE_OBS_NAMES)
HEADING_ERROR = OBS_NAMES.index("heading_error")

#: What ``heading_command`` accepts besides None (no commanded heading: the -v0 tasks).
HEADING_COMMANDS = ("hold", "random")

#: The parameter summary that ``observe_params=True`` appends to the observation, in order:
#: the episode bicycle's weave speed and steer-only balancing limit (m/s, as
#: ``cpa_gym.model.linear.characteristic_speeds`` defines them), wheelbase (m), trail (m)
#: and total mass (kg). Constant over an episode, noise-free.
PARAM_OBS_NAMES = ("weave_speed", "steer_limit", "wheelbase", "trail", "total_mass")

#: Bicycles a reset with ``param_spread > 0`` draws, at most, to find one the task is
#: defined for (see ``TaskConfig.draw_bicycle``) before it raises.
BICYCLE_ATTEMPTS = 100

#: With ``param_spread > 0`` the speed bounds of the observation are this many times the
#: nominal bicycle's, so that the drawn bicycles' speeds fit (a draw whose speeds would not
#: is redrawn).
SPREAD_SPEED_HEADROOM = 2.0

#: Keys ``reset(options=...)`` accepts.
RESET_OPTION_KEYS = ("alpha", "psi", "alpha_dot", "psi_dot", "chi_dot", "target_speed", "push")
#: More keys ``reset(options=...)`` accepts where the task has a commanded heading.
HEADING_OPTION_KEYS = ("target_heading",)
_OPTION_INDEX = {
    "alpha": ALPHA,
    "psi": PSI,
    "alpha_dot": ALPHA_DOT,
    "psi_dot": PSI_DOT,
    "chi_dot": CHI_DOT,
}

#: Per-environment quantities the compiled step writes next to the observation (one row
#: per sub-environment); ``info`` is built from them.
FEATURE_NAMES = (
    "energy",
    "speed",
    "yaw_rate",
    "reward",
    "reward_speed",
    "reward_roll",
    "reward_effort",
    "reward_upright",
    "reward_heading",
)

#: Keys of ``info`` after ``reset`` and every ``step`` (``reason`` is added on the step an
#: episode ends), the same in the single, vector and SB3 environments.
INFO_KEYS = (
    "state",
    "energy",
    "position",
    "heading",
    "speed",
    "target_speed",
    "weave_speed",
    "time",
    "reward_speed",
    "reward_roll",
    "reward_effort",
    "reward_upright",
    "params",
    "contact_forces",
    "friction_demand",
    "torques",
    "push",
)
#: More keys of ``info`` where the task has a commanded heading.
HEADING_INFO_KEYS = ("target_heading", "heading_error", "reward_heading")

#: Named target-speed ranges ``speed_range`` accepts, as functions of the bicycle's
#: characteristic speeds (m/s): never hard-coded numbers, so they follow the bicycle.
SPEED_RANGES = {
    "default": lambda s: (0.6 * s.weave, 0.95 * s.weave),
    "full": lambda s: (s.steer_limit, 0.95 * s.weave),
}

#: Fixed observation bounds for the angles and rates (rad, rad/s); the speed bounds depend
#: on the bicycle.
ROLL_BOUND = 0.5 * math.pi  # the model's domain ends at |alpha| = pi/2
STEER_BOUND = 0.5 * math.pi  # margin >= min_margin keeps |psi| below ~pi/2
ROLL_RATE_BOUND = 20.0
STEER_RATE_BOUND = 50.0
YAW_RATE_BOUND = 20.0

#: The constants of the compiled step, as one record (a numpy structured scalar: named
#: fields, and cheap to pass to compiled code).
TASK_DTYPE = np.dtype(
    [
        (n, np.float64)
        for n in (
            "max_steer_torque",
            "max_wheel_torque",
            "dt",
            "substeps",
            "max_roll",
            "min_margin",
            "speed_reward_weight",
            "speed_tolerance",
            "roll_cost_weight",
            "ctrl_cost_weight",
            "upright_cost_weight",
            "upright_scale",
            "upright_speed",
            "heading_task",
            "heading_cost_weight",
            "heading_scale",
            "friction_limit",
        )
    ]
)

#: Distributions of the target speed over ``speed_range`` that ``target_distribution``
#: accepts; each consumes exactly one uniform draw, so the episode stream stays aligned.
TARGET_DISTRIBUTIONS = ("uniform", "log-uniform")


def wrap_angle(x):
    """``x`` (rad, scalar or array) wrapped to (-pi, pi].

    >>> float(wrap_angle(3 * math.pi / 2)), float(wrap_angle(math.pi))
    (-1.5707963267948966, 3.141592653589793)
    """
    return x - 2.0 * np.pi * np.ceil((x - np.pi) / (2.0 * np.pi))


def episode_steps(time_limit: float, dt: float) -> int:
    """Control steps in an episode of ``time_limit`` seconds (at least 1).

    >>> episode_steps(10.0, 0.02), episode_steps(0.001, 0.02)
    (500, 1)
    """
    n_steps = time_limit / dt
    if not n_steps < 2.0**62:
        raise ValueError(f"time_limit: time_limit / dt = {n_steps:.3g} steps is too many")
    return max(1, int(math.ceil(n_steps - 1e-9)))


def resolve_speed_range(speed_range, speeds) -> tuple[float, float]:
    """``speed_range`` (a pair in m/s or a name of ``SPEED_RANGES``; None: "default") as the
    (low, high) target speeds of the bicycle whose characteristic speeds are ``speeds``."""
    sr = speed_range
    if sr is None:
        sr = "default"
    if isinstance(sr, str):
        if sr not in SPEED_RANGES:
            raise ValueError(
                f"speed_range must be a pair (low, high) in m/s or one of "
                f"{sorted(SPEED_RANGES)}, got {sr!r}"
            )
        if not math.isfinite(speeds.weave):
            raise ValueError(
                f"speed_range: these parameters have no self-stable speed, "
                f"so {sr!r} (relative to the weave speed) is undefined; pass "
                "(low, high) in m/s"
            )
        lo, hi = SPEED_RANGES[sr](speeds)
        if not (math.isfinite(lo) and 0 < lo <= hi):
            raise ValueError(
                f"speed_range {sr!r} is empty for these parameters (weave "
                f"speed {speeds.weave:.4g} m/s, steer-only limit "
                f"{speeds.steer_limit:.4g} m/s); pass (low, high) in m/s"
            )
        return float(lo), float(hi)
    try:
        lo, hi = sr
    except (TypeError, ValueError):
        raise TypeError(
            f"speed_range must be a pair (low, high) in m/s or one of "
            f"{sorted(SPEED_RANGES)}, got {sr!r}"
        ) from None
    lo = real("speed_range[0]", lo, 0.0, lo_open=True)
    hi = real("speed_range[1]", hi, 0.0, lo_open=True)
    if hi < lo:
        raise ValueError(f"speed_range must have low <= high, got ({lo}, {hi})")
    return lo, hi


def wrap_float(x: float) -> float:
    """``float(wrap_angle(x))`` for a Python float, bit for bit, without numpy's per-call
    cost on scalars: the same operations in the same order on Python floats. math.ceil's
    integer is exact as a float; copysign restores the -0.0 that np.ceil gives in (-1, 0)
    (it decides the sign of a zero result). Non-finite x (math.ceil raises) goes to numpy."""
    if not math.isfinite(x):
        return float(wrap_angle(x))
    q = (x - math.pi) / (2.0 * math.pi)
    return x - 2.0 * math.pi * math.copysign(math.ceil(q), q)
