"""The keywords of ``CPABicyclePath-v0``: ``PathConfig`` (the path keywords, validated, and
the ``TaskConfig`` of the balance task underneath), the names of the path task's
observations, ``info`` keys and reset options. ``cpa_gym.envs.path`` runs the task.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from ..checks import real
from .courses import COURSE_LENGTH, COURSES
from .keywords import _derived, _doc, keyword_rows
from .spec import BALANCE_OBS_NAMES, N_BALANCE_OBS, episode_steps
from .task import TaskConfig

__all__ = ["PathConfig", "PATH_INFO_KEYS", "PATH_OPTION_KEYS", "CURVATURE_BOUND", "path_obs_names"]

#: More keys of ``info`` in the path task.
PATH_INFO_KEYS = (
    "course",
    "lateral_error",
    "progress",
    "course_heading_error",
    "reward_lateral",
    "reward_course_heading",
    "reward_progress",
)
#: More keys ``reset(options=...)`` accepts in the path task.
PATH_OPTION_KEYS = ("course",)
#: Bound of the curvature observations (1/m): the courses stay below 0.28.
CURVATURE_BOUND = 1.0

#: The balance task's keywords the path task sets differently by default: the full-range
#: targets, drawn log-uniformly.
_BASE_DEFAULTS = {"speed_range": "full", "target_distribution": "log-uniform"}
#: Balance-task keywords that have no meaning here (the course sets heading and time).
_REFUSED = {
    "time_limit": "the path task's time limit is course length / target speed + time_margin",
    "heading_command": "the course commands the heading",
    "heading_interval": "the course commands the heading",
    "heading_range": "the course commands the heading",
    "heading_cost_weight": "use course_heading_cost_weight",
    "observe_params": "not supported by the path task",
    "observe_actions": "not supported by the path task",
    "observe_integrals": "not supported by the path task",
}


def path_obs_names(preview) -> tuple[str, ...]:
    """Observation names of the path task with preview distances ``preview`` (m)."""
    return (
        BALANCE_OBS_NAMES
        + ("course_heading_error", "lateral_error", "curvature")
        + tuple(f"curvature_ahead_{d:g}m" for d in preview)
    )


@dataclasses.dataclass(frozen=True, eq=False)
class PathConfig:
    """The path task: its own keywords (validated like ``TaskConfig``'s) and ``task``, the
    ``TaskConfig`` of the balance task it rides on (every other keyword goes there).
    Attributes it does not define are the balance task's (``cfg.bike``, ``cfg.dt``, ...)."""

    course: str = dataclasses.field(
        default="random",
        metadata=_doc(
            f"course: one of {', '.join(repr(c) for c in COURSES)} (see `cpa_gym.envs.courses`)",
            None,
            "str",
        ),
    )
    preview: Any = dataclasses.field(
        default=(1.0, 2.0, 4.0),
        metadata=_doc(
            "distances ahead of the nearest point at which the curvature is observed (m)",
            "(1, 2, 4)",
            "tuple of float",
        ),
    )
    off_course: float = dataclasses.field(
        default=2.0, metadata=_doc("lateral error that ends the episode (m)")
    )
    time_margin: float = dataclasses.field(
        default=10.0, metadata=_doc("seconds beyond course length / target speed before truncation")
    )
    lateral_cost_weight: float = dataclasses.field(
        default=1.0, metadata=_doc("weight of the lateral-error term of the reward")
    )
    lateral_scale: float = dataclasses.field(
        default=0.25,
        metadata=_doc(
            "width of the narrow well of the lateral term (the wide one is 6 times it) (m)"
        ),
    )
    course_heading_cost_weight: float = dataclasses.field(
        default=0.1,
        metadata=_doc("weight of the heading-error term (heading against the course tangent)"),
    )
    course_heading_scale: float = dataclasses.field(
        default=math.radians(5.0),
        metadata=_doc("width of the narrow well of the heading term (rad)", "5 deg"),
    )
    progress_weight: float = dataclasses.field(
        default=0.25,
        metadata=_doc(
            "weight of the progress term: 0 when the course is covered at the target speed"
        ),
    )
    task: Any = dataclasses.field(
        default=None,
        metadata=_doc(
            "the balance task's keywords (a dict; those of `CPABicycle-v1` not listed here)",
            "full range",
            "dict",
        ),
    )

    obs_names: tuple = _derived()
    n_obs: int = _derived()
    option_keys: tuple = _derived()
    info_keys: tuple = _derived()
    obs_low: np.ndarray = _derived()
    obs_high: np.ndarray = _derived()
    path_obs_high: np.ndarray = _derived()
    path_constants: np.ndarray = _derived()
    previews: np.ndarray = _derived()

    def __post_init__(self):
        """Validate the path keywords and build the balance task and the derived values."""
        self._check_path_keywords()
        self._set_balance_task()
        self._set_observations()

    def _set(self, name, value):
        object.__setattr__(self, name, value)  # frozen dataclass: only while building

    def _check_path_keywords(self):
        if not isinstance(self.course, str):
            raise TypeError(
                f"course must be a string, one of {COURSES}, got {type(self.course).__name__}"
            )
        if self.course not in COURSES:
            raise ValueError(f"course must be one of {COURSES}, got {self.course!r}")
        try:
            preview = tuple(self.preview)
        except TypeError:
            raise TypeError(
                f"preview must be a sequence of distances (m), got {self.preview!r}"
            ) from None
        preview = tuple(real(f"preview[{i}]", d, 0.0, 10.0) for i, d in enumerate(preview))
        self._set("preview", preview)
        self._set("off_course", real("off_course", self.off_course, 0.0, 3.0, lo_open=True))
        self._set("time_margin", real("time_margin", self.time_margin, 0.0))
        for name in ("lateral_cost_weight", "course_heading_cost_weight", "progress_weight"):
            self._set(name, real(name, getattr(self, name), 0.0))
        self._set("lateral_scale", real("lateral_scale", self.lateral_scale, 0.0, lo_open=True))
        self._set(
            "course_heading_scale",
            real("course_heading_scale", self.course_heading_scale, 0.0, lo_open=True),
        )

    def _set_balance_task(self):
        """The balance task underneath, its time limit long enough for the slowest target."""
        base = dict(self.task or {})
        for k, why in _REFUSED.items():
            if k in base:
                raise ValueError(f"{k}: {why}")
        if base.get("observation", "state") != "state":
            raise ValueError(
                f"observation={base['observation']!r}: the path task observes the state "
                "(its course entries build on the roll and heading)"
            )
        base = {**_BASE_DEFAULTS, **base}
        probe = TaskConfig(**base)
        lo = probe.target_speeds[0]
        if probe.randomised:  # drawn bicycles' ranges: within the speed headroom
            lo = lo / 2.0
        self._set("task", TaskConfig(**base, time_limit=COURSE_LENGTH / lo + self.time_margin))

    def _set_observations(self):
        """Observation names, keys and bounds, and the constants of the compiled tracking."""
        preview = self.preview
        self._set("obs_names", path_obs_names(preview))
        self._set("n_obs", len(self.obs_names))
        self._set("option_keys", self.task.option_keys + PATH_OPTION_KEYS)
        self._set("info_keys", self.task.info_keys + PATH_INFO_KEYS)
        hi = np.concatenate(
            [
                self.task.obs_high64,
                [math.pi, 2.0 * self.off_course, CURVATURE_BOUND],
                np.full(len(preview), CURVATURE_BOUND),
            ]
        )
        self._set("path_obs_high", hi[N_BALANCE_OBS:].copy())
        self._set("obs_high", hi.astype(np.float32))
        lo_ = -hi
        lo_[:N_BALANCE_OBS] = self.task.obs_low64
        self._set("obs_low", lo_.astype(np.float32))
        self._set(
            "path_constants",
            np.array(
                [
                    self.lateral_cost_weight,
                    self.lateral_scale,
                    self.course_heading_cost_weight,
                    self.course_heading_scale,
                    self.progress_weight,
                    self.off_course,
                ]
            ),
        )
        self._set("previews", np.array(preview, dtype=np.float64))

    def __getattr__(self, name):
        """The balance task's attribute ``name``."""
        # The balance task's attributes (bike, dt, max_steps, ...): only reached when the
        # normal lookup fails; "task" itself and dunders never delegate (copy, pickle).
        if name == "task" or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.task, name)

    @classmethod
    def from_kwargs(cls, **kwargs) -> PathConfig:
        """A ``PathConfig`` from flat keywords: the path keywords, and every other keyword
        for the balance task."""
        own = {f.name for f in dataclasses.fields(cls)} - {"task"}
        if "task" in kwargs:
            raise TypeError("pass the balance task's keywords flat, not as task=")
        return cls(
            **{k: v for k, v in kwargs.items() if k in own},
            task={k: v for k, v in kwargs.items() if k not in own},
        )

    @classmethod
    def keyword_table(cls) -> str:
        """The markdown table of the path keywords, for the environment docstring."""
        return "\n".join(keyword_rows(cls, skip=("task",)))

    def observation_space(self) -> spaces.Box:
        """The observation space (balance entries, then the course entries)."""
        return spaces.Box(self.obs_low, self.obs_high, dtype=np.float32)

    def check_options(self, options: dict[str, Any] | None) -> dict:
        """Validated ``reset`` options: ``course`` here, the rest by the balance task."""
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        rest = {k: v for k, v in options.items() if k != "course"}
        out = self.task.check_options(rest) if rest else {}
        if "course" in options:
            c = options["course"]
            if not isinstance(c, str):
                raise TypeError(
                    f"options['course'] must be a string, one of {COURSES}, got {type(c).__name__}"
                )
            if c not in COURSES:
                raise ValueError(f"options['course'] must be one of {COURSES}, got {c!r}")
            out["course"] = c
        return out

    def episode_limit(self, target: float) -> int:
        """Control steps of an episode at target speed ``target`` (m/s): course length /
        target + ``time_margin`` seconds, at most the balance task's ``max_steps``."""
        return min(
            self.task.max_steps,
            episode_steps(COURSE_LENGTH / target + self.time_margin, self.task.dt),
        )
