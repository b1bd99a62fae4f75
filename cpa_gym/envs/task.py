"""The task of the CPA bicycle environments: one validated, documented configuration type.

``TaskConfig`` holds every keyword of ``CPABicycle-v0`` (its field defaults are the single
home of the environment's defaults, and the environment docstring's keyword table is
generated from the same fields), plus everything derived from them: the bicycle, the target
speed range, the observation bounds, the constants the compiled step reads. The single
environment, the Gymnasium vector environment and the Stable-Baselines3 VecEnv all build
their episodes from a ``TaskConfig``, which is how they stay bitwise identical.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from .. import checks
from ..actuation import actuator_settings, draw_actuators
from ..checks import real
from ..friction import friction_limit
from ..integrate import tableau
from ..model.bicycle import SINGULAR_EPS, CPABicycle
from ..model.linear import CharacteristicSpeeds, characteristic_speeds
from ..params import as_parameters
from . import draws
from .bicycles import EpisodeBicycle
from .keywords import TaskKeywords, _derived, keyword_rows
from .memory import memory_bounds, memory_names
from .observation import base_bounds, base_names, check_observation
from .pushes import check_push_option, push_settings
from .spec import (
    HEADING_COMMANDS,
    HEADING_INFO_KEYS,
    HEADING_OPTION_KEYS,
    INFO_KEYS,
    PARAM_OBS_NAMES,
    RESET_OPTION_KEYS,
    ROLL_RATE_BOUND,
    SPREAD_SPEED_HEADROOM,
    STEER_BOUND,
    STEER_RATE_BOUND,
    TARGET_DISTRIBUTIONS,
    TASK_DTYPE,
    episode_steps,
    resolve_speed_range,
)

__all__ = ["TaskConfig"]


@dataclasses.dataclass(frozen=True, eq=False)
class TaskConfig(TaskKeywords):
    """The task of ``CPABicycle-v0``: every keyword the environments accept, validated on
    construction (``TypeError`` for a wrong type, ``ValueError`` for a wrong value, naming
    the keyword), and what follows from them. The keywords, their defaults and documentation
    are the fields of ``TaskKeywords`` (``cpa_gym.envs.keywords``).

    Derived attributes: ``params`` (the resolved ``BicycleParameters``), ``bike``
    (``CPABicycle``), ``p`` (its parameter vector), ``speeds`` (its
    ``CharacteristicSpeeds``), ``weave_speed`` (m/s), ``target_speeds`` (the resolved
    (low, high) target range, m/s), ``rim`` (upright rolling radius R + r), ``max_steps``,
    ``speed_bound``, ``obs_low``/``obs_high``, ``obs_noise`` (8 standard deviations),
    ``constants`` (the ``TASK_DTYPE`` record of the compiled step).
    """

    # Derived in __post_init__ (not keywords: keyword_table skips them).
    bike: CPABicycle = _derived()
    p: np.ndarray = _derived()
    rim: float = _derived()
    speeds: CharacteristicSpeeds = _derived()
    weave_speed: float = _derived()
    target_speeds: tuple = _derived()
    tableau: Any = _derived()
    max_steps: int = _derived()
    randomised: bool = _derived()
    heading_task: bool = _derived()
    heading_steps: int = _derived()
    heading_changes: int = _derived()
    n_base_obs: int = _derived()
    n_obs: int = _derived()
    n_memory_first: int = _derived()
    obs_names: tuple = _derived()
    option_keys: tuple = _derived()
    info_keys: tuple = _derived()
    speed_bound: float = _derived()
    obs_low: np.ndarray = _derived()
    obs_high: np.ndarray = _derived()
    obs_low64: np.ndarray = _derived()
    obs_high64: np.ndarray = _derived()
    has_noise: bool = _derived()
    has_bias: bool = _derived()
    friction_limit: float = _derived()
    has_actuators: bool = _derived()
    actuator_ranges: tuple = _derived()
    actuator_fixed: tuple = _derived()
    max_action_delay: int = _derived()
    push_steps: int = _derived()
    has_pushes: bool = _derived()
    nominal: EpisodeBicycle = _derived()
    constants: np.ndarray = _derived()

    def __post_init__(self):
        """Validate the keywords and compute the derived attributes."""
        self._set_bicycle()
        self._check_limits()
        self._check_integration()
        for name, value in push_settings(
            self.push_force, self.push_duration, self.push_interval, self.dt
        ).items():
            self._set(name, value)
        self._check_reward()
        self._check_randomisation()
        self._set_heading()
        self._set("observation", check_observation(self.observation))
        names = base_names(self.observation, self.heading_task)
        self._set("n_base_obs", len(names))
        self._check_memory()
        names += PARAM_OBS_NAMES if self.observe_params else ()
        self._set("n_memory_first", len(names))
        names += memory_names(self.observe_actions, self.observe_integrals, self.heading_task)
        self._set("obs_names", names)
        self._set("n_obs", len(names))
        self._set(
            "option_keys", RESET_OPTION_KEYS + (HEADING_OPTION_KEYS if self.heading_task else ())
        )
        self._set("info_keys", INFO_KEYS + (HEADING_INFO_KEYS if self.heading_task else ()))
        self._set_observation_bounds()
        self._set_noise()
        self._set(
            "nominal",
            EpisodeBicycle.of(
                self.params, self.p, self.speeds.weave, self.speeds.steer_limit, self.target_speeds
            ),
        )
        c = np.zeros((), dtype=TASK_DTYPE)
        for name in TASK_DTYPE.names:
            c[name] = getattr(self, name)
        self._set("constants", c)

    def _set(self, name, value):
        object.__setattr__(self, name, value)  # frozen dataclass: only while building

    def _set_bicycle(self):
        params = as_parameters(self.params)
        self._set("params", params)
        checks.steer_axis(self.steer_axis)
        bike = CPABicycle(params, self.steer_axis)
        self._set("bike", bike)
        self._set("p", np.ascontiguousarray(bike.p, dtype=np.float64))
        self._set("rim", params.R + params.r)
        speeds = characteristic_speeds(params, self.steer_axis, 1.0)
        self._set("speeds", speeds)
        self._set("weave_speed", speeds.weave)
        self._set("target_speeds", resolve_speed_range(self.speed_range, speeds))

    def _check_limits(self):
        for name, hi in (
            ("init_roll", math.radians(30.0)),
            ("init_steer", math.radians(30.0)),
            ("init_roll_rate", ROLL_RATE_BOUND),
            ("init_steer_rate", STEER_RATE_BOUND),
        ):
            self._set(name, real(name, getattr(self, name), 0.0, hi))
        self._set(
            "max_steer_torque", real("max_steer_torque", self.max_steer_torque, 0.0, lo_open=True)
        )
        self._set("max_wheel_torque", real("max_wheel_torque", self.max_wheel_torque, 0.0))
        self._set(
            "max_roll", real("max_roll", self.max_roll, 0.0, math.radians(80.0), lo_open=True)
        )
        self._set("min_margin", real("min_margin", self.min_margin, SINGULAR_EPS, 0.9))
        self._set("friction_limit", friction_limit(self.friction))
        if self.friction is not None:
            self._set("friction", self.friction_limit)
        self._check_actuators()

    def _check_actuators(self):
        for name, value in actuator_settings(
            self.action_delay,
            self.actuator_tau,
            self.torque_rate_limit,
            self.action_delay_range,
            self.actuator_tau_range,
            self.torque_rate_limit_range,
        ).items():
            self._set(name, value)

    def _check_integration(self):
        self._set("dt", real("dt", self.dt, 0.0, 0.1, lo_open=True))
        sub = self.substeps
        if not checks.is_integer(sub):
            raise TypeError(f"substeps must be a positive integer, got {sub!r}")
        if not 1 <= sub <= 1000:
            raise ValueError(f"substeps must lie in [1, 1000], got {sub}")
        self._set("substeps", int(sub))
        if self.dt / self.substeps > 0.02:
            raise ValueError(
                f"substeps: dt / substeps = {self.dt / self.substeps:.3g} s is "
                "too coarse for the integrator on this model (needs <= 0.02 s)"
            )
        try:
            self._set("tableau", tableau(self.integrator))
        except (TypeError, ValueError) as e:
            raise type(e)(f"integrator: {e}") from None
        self._set("time_limit", real("time_limit", self.time_limit, 0.0, lo_open=True))
        self._set("max_steps", episode_steps(self.time_limit, self.dt))
        if self.max_roll <= self.init_roll:
            raise ValueError(f"max_roll ({self.max_roll}) must exceed init_roll ({self.init_roll})")

    def _check_reward(self):
        for name in (
            "speed_reward_weight",
            "roll_cost_weight",
            "ctrl_cost_weight",
            "upright_cost_weight",
        ):
            self._set(name, real(name, getattr(self, name), 0.0))
        for name in ("speed_tolerance", "upright_scale"):
            self._set(name, real(name, getattr(self, name), 0.0, lo_open=True))
        self._set("upright_speed", real("upright_speed", self.upright_speed, 0.0))
        if not isinstance(self.target_distribution, str):
            raise TypeError(
                f"target_distribution must be a string, got "
                f"{type(self.target_distribution).__name__}"
            )
        if self.target_distribution not in TARGET_DISTRIBUTIONS:
            raise ValueError(
                f"target_distribution must be one of {TARGET_DISTRIBUTIONS}, "
                f"got {self.target_distribution!r}"
            )
        self._set("target_power", real("target_power", self.target_power, 0.0, lo_open=True))

    def _check_randomisation(self):
        spread = self.param_spread
        if not checks.is_real(spread):
            raise TypeError(f"param_spread must be a real number, got {type(spread).__name__}")
        if not 0.0 <= float(spread) < 1.0:
            raise ValueError(f"param_spread must lie in [0, 1), got {spread}")
        self._set("param_spread", float(spread))
        self._set("randomised", self.param_spread > 0.0)
        self._set_flag("observe_params")

    def _check_memory(self):
        self._set_steps("observe_actions")
        self._set_flag("observe_integrals")

    def _set_flag(self, name: str) -> None:
        v = getattr(self, name)
        if not isinstance(v, (bool, np.bool_)):
            raise TypeError(f"{name} must be True or False, got {v!r}")
        self._set(name, bool(v))

    def _set_steps(self, name: str) -> None:
        """Keyword ``name``: a whole number of control steps in [0, 100]."""
        v = getattr(self, name)
        if not checks.is_integer(v) or isinstance(v, bool):
            raise TypeError(f"{name} must be a whole number of steps, got {v!r}")
        if not 0 <= v <= 100:
            raise ValueError(f"{name} must lie in [0, 100] steps, got {v}")
        self._set(name, int(v))

    def _set_heading(self):
        hc = self.heading_command
        if hc is not None and not isinstance(hc, str):
            raise TypeError(
                f"heading_command must be None or one of {HEADING_COMMANDS}, got "
                f"{type(hc).__name__}"
            )
        if hc is not None and hc not in HEADING_COMMANDS:
            raise ValueError(
                f"heading_command must be None or one of {HEADING_COMMANDS}, got {hc!r}"
            )
        self._set("heading_task", hc is not None)
        self._set(
            "heading_interval", real("heading_interval", self.heading_interval, 0.0, lo_open=True)
        )
        self._set("heading_range", real("heading_range", self.heading_range, 0.0, math.pi))
        self._set("heading_cost_weight", real("heading_cost_weight", self.heading_cost_weight, 0.0))
        self._set("heading_scale", real("heading_scale", self.heading_scale, 0.0, lo_open=True))
        if self.heading_cost_weight > 0 and not self.heading_task:
            raise ValueError(
                f"heading_cost_weight = {self.heading_cost_weight} needs a "
                f"commanded heading: set heading_command to one of "
                f"{HEADING_COMMANDS}"
            )
        # Commands change at control steps m, 2m, ... (m >= 1): whole control periods.
        m = max(1, int(round(self.heading_interval / self.dt)))
        self._set("heading_steps", m)
        self._set("heading_changes", self.max_steps // m if hc == "random" else 0)

    def _set_observation_bounds(self):
        hi = self.target_speeds[1]
        vmax = 2.0 * max(hi, self.weave_speed if math.isfinite(self.weave_speed) else 0.0)
        if self.randomised:
            vmax *= SPREAD_SPEED_HEADROOM
        low, high = base_bounds(self.observation, self.heading_task, vmax)
        if self.observe_params:
            # Each summary value of a drawn bicycle lies within a factor (1 + spread)^2 < 4
            # of the nominal's (speeds: the headroom above); 0 from below.
            p = self.params
            high += [vmax, vmax, 4.0 * p.wheelbase, 4.0 * abs(p.trail), 4.0 * p.total_mass]
            low += [0.0, 0.0, 0.0, -4.0 * abs(p.trail), 0.0]
        lo_m, hi_m = memory_bounds(
            self.observe_actions, self.observe_integrals, self.heading_task, vmax, self.time_limit
        )
        high = np.array(high + hi_m, dtype=np.float32)
        low = np.array(low + lo_m, dtype=np.float32)
        self._set("speed_bound", vmax)
        self._set("obs_high", high)
        self._set("obs_low", low)
        self._set("obs_high64", high.astype(np.float64))
        self._set("obs_low64", low.astype(np.float64))

    def _deviations(self, name):
        """Keyword ``name`` as one standard deviation per observed quantity (n_base_obs)."""
        v, n = getattr(self, name), self.n_base_obs
        try:
            sd = np.asarray(v, dtype=np.float64) if not isinstance(v, bool) else np.array(np.nan)
        except (TypeError, ValueError):
            raise TypeError(
                f"{name} must be a non-negative finite scalar or a sequence of "
                f"{n} standard deviations, got {v!r}"
            ) from None
        if sd.ndim == 0:
            sd = np.full(n, float(sd))
        if sd.shape != (n,) or not np.all(np.isfinite(sd)) or np.any(sd < 0):
            hint = ""
            if self.observation == "imu" and sd.shape != (n,):
                hint = (
                    f" (cpa_gym.envs.realistic.IMU_SENSOR_{name[4:].upper()}: the realistic levels)"
                )
            raise ValueError(
                f"{name} must be a non-negative finite scalar or a sequence of "
                f"{n} standard deviations (order {self.obs_names[:n]}), got {v!r}{hint}"
            )
        return sd

    def _set_noise(self):
        noise, bias = self._deviations("obs_noise"), self._deviations("obs_bias")
        self._set("obs_noise", noise)
        self._set("obs_bias", bias)
        self._set("has_noise", bool(np.any(noise > 0)))
        self._set("has_bias", bool(np.any(bias > 0)))
        self._set_steps("obs_delay")

    # ------------------------------------------------------------------ reporting
    @property
    def weave_speed_info(self) -> float | None:
        """The weave speed as ``info`` reports it: m/s, or None for a bicycle that is never
        self-stable (so no inf reaches ``info``)."""
        return self.nominal.weave_speed_info

    @property
    def max_return(self) -> float:
        """The largest possible return of an episode (1 per step)."""
        return float(self.max_steps)

    @classmethod
    def default(cls, name: str) -> Any:
        """The default of keyword ``name`` (without building a configuration)."""
        return cls.__dataclass_fields__[name].default

    @classmethod
    def keyword_table(cls) -> str:
        """The markdown table of keywords for the environment docstring, from the fields."""
        rows = keyword_rows(cls)
        rows.append(
            '| `render_mode` | str or None | None | "human" or "rgb_array" '
            "(single environment only) |"
        )
        return "\n".join(rows)

    # ------------------------------------------------------------------ spaces
    def observation_space(self) -> spaces.Box:
        """The observation space: ``obs_low`` to ``obs_high``, float32."""
        return spaces.Box(self.obs_low, self.obs_high, dtype=np.float32)

    @staticmethod
    def action_space() -> spaces.Box:
        """The action space: two numbers in [-1, 1] (steer, wheel torque)."""
        return spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    # ------------------------------------------------------------------ episodes
    def check_options(self, options: dict[str, Any] | None) -> dict:
        """Validated ``reset`` options (a dict, possibly empty)."""
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = sorted(set(options) - set(self.option_keys), key=repr)  # keys of any type
        if unknown:
            why = ""
            if not self.heading_task and "target_heading" in unknown:
                why = (
                    " (target_heading needs a task with a commanded heading: the -v1 "
                    "tasks, or heading_command='hold' or 'random')"
                )
            raise ValueError(f"unknown reset option(s) {unknown}; known: {self.option_keys}{why}")
        lim = {
            "alpha": (-self.max_roll, self.max_roll),
            "psi": (-STEER_BOUND, STEER_BOUND),
            "alpha_dot": (-ROLL_RATE_BOUND, ROLL_RATE_BOUND),
            "psi_dot": (-STEER_RATE_BOUND, STEER_RATE_BOUND),
            "chi_dot": (0.0, self.speed_bound / self.rim),
            "target_speed": (0.0, self.speed_bound),
        }
        out: dict[str, Any] = {}
        for k, v in options.items():
            if k == "push":  # one scripted pulse (cpa_gym.envs.pushes)
                out[k] = check_push_option(v, self.dt, self.max_steps)
                continue
            if k == "target_heading":  # absolute, in the frame of info["heading"]
                out[k] = real(f"options[{k!r}]", v)
                continue
            lo, hi = lim[k]
            out[k] = real(f"options[{k!r}]", v, lo, hi, lo_open=True, hi_open=True)
        return out

    def param_observation(self, bike: EpisodeBicycle) -> np.ndarray:
        """The ``PARAM_OBS_NAMES`` values of ``bike`` as observed: clipped into the bounds
        (an infinite weave speed, never self-stable, shows as the upper bound; an undefined
        steer-only limit as 0)."""
        span = slice(self.n_base_obs, self.n_memory_first)
        lo, hi = self.obs_low64[span], self.obs_high64[span]
        s = np.where(np.isnan(bike.summary), 0.0, bike.summary)
        return np.clip(s, lo, hi)

    def draw_bicycle(self, rng: np.random.Generator) -> EpisodeBicycle:
        """The bicycle of an episode: ``params`` itself when ``param_spread`` is 0 (nothing
        is drawn), else ``BicycleParameters.sample(rng, param_spread, base=params)``.

        A drawn bicycle is kept only if the task is defined for it; otherwise it is redrawn
        from the same stream, at most ``BICYCLE_ATTEMPTS`` times (then ``RuntimeError``).
        With a named ``speed_range`` ("default", "full") the range is computed from the
        drawn bicycle's own weave speed and steer-only limit (``cpa_gym.model.speeds``,
        the definitions of ``cpa_gym.model.linear``), and it must be non-empty. With a
        (low, high) range in m/s the range is that. Either way a kept bicycle is
        self-stable somewhere below 300 rad/s (the task is "balance below the self-stable
        speed", and ``info`` reports that speed; never-self-stable draws are about half of
        a +-20 % population, ``python -m cpa_gym.analysis population``), and its speeds fit
        the observation bounds (``SPREAD_SPEED_HEADROOM`` x the nominal's)."""
        return draws.draw_bicycle(self, rng)

    def draw_episode(
        self, rng: np.random.Generator, opts: dict
    ) -> tuple[EpisodeBicycle, np.ndarray, float, np.ndarray | None]:
        """Bicycle (``EpisodeBicycle``), initial state (10,), target speed and the episode's
        key of its noise stream (or None without noise) from ``rng``.

        Everything is always drawn in the same order (bicycle, if ``param_spread`` > 0,
        then target, then perturbations, then noise) and options override afterwards, so
        the stream does not depend on the options."""
        return draws.draw_episode(self, rng, opts)

    def draw_bias(self, rng: np.random.Generator) -> np.ndarray:
        """The episode's observation offsets (n_base_obs,), drawn from ``rng`` right after
        ``draw_episode`` (with ``obs_bias``; no draw without)."""
        return rng.standard_normal(self.n_base_obs) * self.obs_bias

    def draw_actuators(self, rng: np.random.Generator) -> tuple:
        """With ``*_range`` keywords: the episode's (action delay, actuator constants (4,)),
        drawn from ``rng`` after everything else of the episode (``cpa_gym.actuation``)."""
        return draw_actuators(rng, self.actuator_ranges, self.actuator_fixed)

    def draw_headings(
        self, rng: np.random.Generator, opts: dict
    ) -> tuple[float | None, np.ndarray | None]:
        """The commanded heading at reset (the ``target_heading`` option, else the heading at
        reset, 0) and, with ``heading_command="random"``, the cumulative changes (rad) that
        take effect at control steps m, 2m, ... (m = ``heading_steps``): each uniform in
        +-``heading_range``, drawn from ``rng`` after everything ``draw_episode`` draws
        (so the rest of the episode does not depend on the commands). None without a
        heading task."""
        return draws.draw_headings(self, rng, opts)
