"""The keywords of the CPA bicycle tasks: ``TaskKeywords`` holds every keyword of
``CPABicycle-v0`` with its default and documentation (the single home of the environment's
defaults; the keyword table of the environment docstring is generated from these fields by
``keyword_rows``). ``cpa_gym.envs.task.TaskConfig`` validates them and derives the rest;
``cpa_gym.envs.path_config.PathConfig`` documents its own keywords the same way.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..integrate import DEFAULT_DT, DEFAULT_METHOD, DEFAULT_SUBSTEPS, METHODS

__all__ = ["TaskKeywords", "keyword_rows"]


def _doc(text: str, default_doc: str | None = None, type_: str = "float") -> dict:
    return {"doc": text, "default_doc": default_doc, "type": type_}


def keyword_rows(cls, skip=()) -> list[str]:
    """Markdown table rows (header first) of the keyword fields of the configuration
    dataclass ``cls`` (fields with ``_doc`` metadata; derived fields and ``skip`` left out)."""
    rows = ["| Parameter | Type | Default | Description |", "|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip:
            continue
        m = f.metadata
        default = m["default_doc"] or repr(f.default)
        rows.append(f"| `{f.name}` | {m['type']} | {default} | {m['doc']} |")
    return rows


def _derived():
    """A ``TaskConfig`` attribute that ``__post_init__`` computes from the keywords."""
    return dataclasses.field(init=False, repr=False)


@dataclasses.dataclass(frozen=True, eq=False)
class TaskKeywords:
    """The keywords of ``CPABicycle-v0``, as given (``TaskConfig``, which adds the derived
    attributes, validates them)."""

    params: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "physical parameters or a preset name", "thesis bike", "BicycleParameters or str"
        ),
    )
    steer_axis: str = dataclasses.field(
        default="consistent",
        metadata=_doc('"consistent" or "appendix" steering-axis pivot', None, "str"),
    )
    speed_range: Any = dataclasses.field(
        default="default",
        metadata=_doc(
            'target speeds: (low, high) m/s, "default" (0.6-0.95 x weave speed) or "full" '
            "(steer-only limit to 0.95 x weave speed)",
            None,
            "str or (float, float)",
        ),
    )
    init_roll: float = dataclasses.field(
        default=math.radians(3.0),
        metadata=_doc("half-width of the initial roll draw (rad)", "3 deg"),
    )
    init_steer: float = dataclasses.field(
        default=math.radians(3.0),
        metadata=_doc("half-width of the initial steer draw (rad)", "3 deg"),
    )
    init_roll_rate: float = dataclasses.field(
        default=math.radians(5.0),
        metadata=_doc("half-width of the initial roll-rate draw (rad/s)", "5 deg/s"),
    )
    init_steer_rate: float = dataclasses.field(
        default=math.radians(5.0),
        metadata=_doc("half-width of the initial steer-rate draw (rad/s)", "5 deg/s"),
    )
    max_steer_torque: float = dataclasses.field(
        default=1.0, metadata=_doc("steer torque at action +1 (N m)")
    )
    max_wheel_torque: float = dataclasses.field(
        default=0.5, metadata=_doc("rear-wheel torque at action +1 (N m)")
    )
    max_roll: float = dataclasses.field(
        default=math.radians(45.0),
        metadata=_doc("capsize threshold, in (0, 80 deg] (rad)", "45 deg"),
    )
    min_margin: float = dataclasses.field(
        default=0.25, metadata=_doc("constraint-margin threshold")
    )
    dt: float = dataclasses.field(default=DEFAULT_DT, metadata=_doc("control period (s)"))
    integrator: str = dataclasses.field(
        default=DEFAULT_METHOD,
        metadata=_doc(f"fixed-step method, one of {', '.join(METHODS)}", None, "str"),
    )
    substeps: int = dataclasses.field(
        default=DEFAULT_SUBSTEPS, metadata=_doc("integrator steps per control period", None, "int")
    )
    observation: str = dataclasses.field(
        default="state",
        metadata=_doc(
            '"state" (roll, steer, their rates, speed, target speed, speed error, yaw rate) or '
            '"imu" (a gyro and an accelerometer on the rear frame in place of the roll, roll '
            "rate and yaw rate: `cpa_gym.envs.observation`)",
            None,
            "str",
        ),
    )
    obs_noise: Any = dataclasses.field(
        default=0.0,
        metadata=_doc(
            "observation noise standard deviation(s)",
            None,
            "float or 8 floats (9 with a heading_command; 11 or 12 with observation='imu')",
        ),
    )
    obs_bias: Any = dataclasses.field(
        default=0.0,
        metadata=_doc(
            "standard deviation(s) of a constant offset of each observed quantity, drawn per "
            "episode (a sensor's bias)",
            None,
            "float or 8 floats (9 with a heading_command; 11 or 12 with observation='imu')",
        ),
    )
    obs_delay: int = dataclasses.field(
        default=0,
        metadata=_doc(
            "whole control steps by which the observation lags the state (the observation "
            "at reset until then)",
            None,
            "int",
        ),
    )
    time_limit: float = dataclasses.field(
        default=10.0, metadata=_doc("simulated seconds before truncation")
    )
    speed_reward_weight: float = dataclasses.field(
        default=0.5, metadata=_doc("weight of the speed term of the reward")
    )
    speed_tolerance: float = dataclasses.field(
        default=0.1,
        metadata=_doc(
            "relative speed error at which the speed term has lost 1 - 1/e of its weight"
        ),
    )
    roll_cost_weight: float = dataclasses.field(
        default=0.25, metadata=_doc("weight of (roll / max_roll)^2 in the reward")
    )
    ctrl_cost_weight: float = dataclasses.field(
        default=0.025, metadata=_doc("weight of |action|^2 in the reward")
    )
    upright_cost_weight: float = dataclasses.field(
        default=0.0,
        metadata=_doc("weight of 1 - exp(-(roll / upright_scale)^2) in the reward (0: off)"),
    )
    upright_scale: float = dataclasses.field(
        default=math.radians(5.0),
        metadata=_doc(
            "roll at which the upright term has reached 1 - 1/e of its weight (rad)", "5 deg"
        ),
    )
    upright_speed: float = dataclasses.field(
        default=0.0,
        metadata=_doc(
            "target speed above which upright_scale grows in proportion to the target, so that "
            "a turn at a given yaw rate, whose lean grows with the speed, costs the same at every "
            "speed (m/s; 0: off)"
        ),
    )
    target_distribution: str = dataclasses.field(
        default="uniform",
        metadata=_doc(
            'distribution of the target over speed_range: "uniform" or "log-uniform"', None, "str"
        ),
    )
    target_power: float = dataclasses.field(
        default=1.0,
        metadata=_doc(
            "the target's position in speed_range (0 at the low end, 1 at the high end, on the "
            "log scale if log-uniform) is U ** target_power for U uniform in [0, 1): 1 draws "
            "as target_distribution says, 2 gives the low end more episodes (a fifth of the "
            "range, the lowest, gets 45 % instead of 20 %)"
        ),
    )
    param_spread: float = dataclasses.field(
        default=0.0,
        metadata=_doc(
            "ride a new bicycle each episode: `BicycleParameters.sample(rng, param_spread, "
            "params)` from the episode's seed (0: always `params`)"
        ),
    )
    observe_params: bool = dataclasses.field(
        default=False,
        metadata=_doc(
            "append the episode bicycle's summary (`PARAM_OBS_NAMES`) to the observation",
            None,
            "bool",
        ),
    )
    observe_actions: int = dataclasses.field(
        default=0,
        metadata=_doc(
            "append the actions of the last k steps, newest first (`cpa_gym.envs.memory`)",
            None,
            "int",
        ),
    )
    observe_integrals: bool = dataclasses.field(
        default=False,
        metadata=_doc(
            "append the observed speed and heading errors integrated since reset "
            "(`cpa_gym.envs.memory`)",
            None,
            "bool",
        ),
    )
    heading_command: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            'commanded heading: None (none, the -v0 tasks), "hold" (the heading at reset, or '
            'the `target_heading` reset option) or "random" (a new command every '
            "`heading_interval` s)",
            None,
            "str or None",
        ),
    )
    heading_interval: float = dataclasses.field(
        default=3.0, metadata=_doc('seconds between the commands of heading_command="random"')
    )
    heading_range: float = dataclasses.field(
        default=math.radians(45.0),
        metadata=_doc(
            'largest change of a heading_command="random" command, in [0, pi] (rad)', "45 deg"
        ),
    )
    heading_cost_weight: float = dataclasses.field(
        default=0.0,
        metadata=_doc("weight of the heading term of the reward (needs a heading_command)"),
    )
    heading_scale: float = dataclasses.field(
        default=math.radians(5.0),
        metadata=_doc(
            "width of the narrow well of the heading term (the wide one is 6 times it) (rad)",
            "5 deg",
        ),
    )
    friction: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "tyre-road friction coefficient mu of both wheels: None (infinite: the wheels "
            'never slip) or > 0; the episode ends ("slip") where a wheel\'s horizontal '
            'ground force exceeds mu times its normal force, and ("lift_off") where a normal '
            "force is not positive, checked at every integrator stage",
            None,
            "float or None",
        ),
    )
    action_delay: int = dataclasses.field(
        default=0,
        metadata=_doc(
            "whole control steps between a command and its torque acting (zero torque until "
            "the first command arrives)",
            None,
            "int",
        ),
    )
    actuator_tau: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "time constant of each torque's first-order lag toward its command, solved exactly "
            "within the step: None (none), s for both or (steer, wheel)",
            None,
            "float, (float, float) or None",
        ),
    )
    torque_rate_limit: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "largest rate of change of each torque: None (none), N m/s for both or (steer, wheel)",
            None,
            "float, (float, float) or None",
        ),
    )
    action_delay_range: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "draw action_delay per episode, uniformly from the integers of (low, high)",
            None,
            "(int, int) or None",
        ),
    )
    actuator_tau_range: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "draw each torque's actuator_tau per episode, uniformly in (low, high) s",
            None,
            "(float, float) or None",
        ),
    )
    torque_rate_limit_range: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "draw each torque's torque_rate_limit per episode, uniformly in (low, high) N m/s",
            None,
            "(float, float) or None",
        ),
    )
    push_force: float = dataclasses.field(
        default=0.0,
        metadata=_doc(
            "largest magnitude of the random pushes, N (0: none): pulses of a horizontal force "
            "on the rear frame at its mass centre, perpendicular to the heading, each of a "
            "magnitude uniform in (0, push_force) and a random sign; info['push'] the force "
            "acting (positive to the left)"
        ),
    )
    push_duration: float = dataclasses.field(
        default=0.1, metadata=_doc("duration of each push, s (a whole number of control steps)")
    )
    push_interval: float = dataclasses.field(
        default=2.0,
        metadata=_doc(
            "mean of the exponential gaps between pushes (a pulse's end to the next's start), "
            "s, rounded to whole control steps (at least one)"
        ),
    )
