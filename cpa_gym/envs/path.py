"""``CPABicyclePath-v0``: follow a course (``courses.py``) at a target speed below the
self-stable speed.

``PathConfig`` (``cpa_gym.envs.path_config``) holds the path keywords and a ``TaskConfig`` of
the balance task underneath (the full-range targets, torque limits and dynamics);
``PathCore`` is a ``BatchCore`` that also tracks each row's course with one compiled call per
step. The single environment (``CPABicyclePathEnv``), the Gymnasium vector environment
(``CPABicyclePathVectorEnv``) and the SB3 VecEnv (``cpa_gym.envs.sb3.CPABicyclePathSB3VecEnv``)
are the balance task's front ends on a ``PathCore``, so row i of N reproduces the single
environment bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..model.bicycle import THETA, Status, X, Y
from .bicycle import CPABicycleEnv
from .compiled import F_REWARD, heading_error
from .core import REASONS, TIME_LIMIT, BatchCore
from .courses import BACK, COURSE_LENGTH, DS, N_POINTS, curvature_at, make_course, nearest_point
from .path_config import PathConfig
from .vector import CPABicycleVectorEnv

__all__ = [
    "PathCore",
    "CPABicyclePathEnv",
    "CPABicyclePathVectorEnv",
    "PATH_FEATURE_NAMES",
    "FINISHED",
    "OFF_COURSE",
]

FINISHED = "finished"
OFF_COURSE = "off_course"
#: Per-row path quantities (columns of ``PathCore.track``).
PATH_FEATURE_NAMES = (
    "lateral_error",
    "progress",
    "course_heading_error",
    "curvature",
    "reward_lateral",
    "reward_course_heading",
    "reward_progress",
)
(P_LATERAL, P_PROGRESS, P_HEADING, P_CURVATURE, P_R_LATERAL, P_R_HEADING, P_R_PROGRESS) = range(
    len(PATH_FEATURE_NAMES)
)
#: The wide wells of the lateral and heading terms, in units of their scales.
WIDE = 6.0


@njit(cache=True)
def _wells(e, scale):
    """The two-well cost of the heading term (``compiled._score_heading``), in [0, 1)."""
    a = e / scale
    b = a / WIDE
    return 0.5 * ((1.0 - math.exp(-a * a)) + (1.0 - math.exp(-b * b)))


@njit(cache=True)
def track_batch(
    states, courses, seg, targets, previews, k, dt, first, status, hi, obs, track, reward
):
    """Find each row's nearest course point (around segment ``seg``), write the path
    observations (clipped into +-``hi``) after the balance ones and the ``track`` features;
    unless ``first`` (a reset), add the path terms to ``reward`` of rows still riding and
    zero it for rows past ``off_course``. Returns nothing; rows are independent."""
    w_lat, s_lat, w_head, s_head, w_prog, off = k[0], k[1], k[2], k[3], k[4], k[5]
    scratch = np.empty(3)
    nb = obs.shape[1] - 3 - previews.shape[0]
    for i in range(states.shape[0]):
        pts = courses[i]
        seg[i] = nearest_point(pts, states[i, X], states[i, Y], seg[i], scratch)
        lat, s, tangent = scratch[0], scratch[1], scratch[2]
        he = heading_error(states[i, THETA], tangent)
        kap = curvature_at(pts, s)
        raw0 = (he, lat, kap)
        for j in range(3):
            obs[i, nb + j] = min(hi[j], max(-hi[j], raw0[j]))
        for j in range(previews.shape[0]):
            x = curvature_at(pts, s + previews[j])
            obs[i, nb + 3 + j] = min(hi[3 + j], max(-hi[3 + j], x))
        ds = s - track[i, P_PROGRESS]
        track[i, P_LATERAL] = lat
        track[i, P_PROGRESS] = s
        track[i, P_HEADING] = he
        track[i, P_CURVATURE] = kap
        if first:
            track[i, P_R_LATERAL] = 0.0
            track[i, P_R_HEADING] = 0.0
            track[i, P_R_PROGRESS] = 0.0
            continue
        rate = ds / (targets[i] * dt)
        rate = min(1.0, max(-1.0, rate))
        r_lat = -w_lat * _wells(lat, s_lat)
        r_head = -w_head * _wells(he, s_head)
        r_prog = -w_prog * 0.5 * (1.0 - rate)
        track[i, P_R_LATERAL] = r_lat
        track[i, P_R_HEADING] = r_head
        track[i, P_R_PROGRESS] = r_prog
        if status[i] == Status.OK:
            if abs(lat) > off:
                reward[i] = 0.0  # leaving the course scores as falling does
            else:
                reward[i] += r_lat + r_head + r_prog


class PathCore(BatchCore):
    """``BatchCore`` of the path task: also each row's course (``courses`` (N, N_POINTS, 4),
    ``course_names``), nearest segment ``seg``, path features ``track`` (N,
    len(PATH_FEATURE_NAMES)) and step limit ``limits``."""

    def __init__(
        self,
        num_envs: int,
        cfg: PathConfig,
        max_episode_steps: int | None = None,
        num_threads: int | None = 1,
    ):
        if not isinstance(cfg, PathConfig):
            raise TypeError(f"cfg must be a PathConfig, got {type(cfg).__name__}")
        # PathConfig is not a TaskConfig but has every attribute BatchCore reads (duck-typed).
        super().__init__(num_envs, cfg, max_episode_steps, num_threads)  # type: ignore[arg-type]
        self.cfg: PathConfig = cfg  # type: ignore[assignment]
        n = self.n
        self.courses = np.zeros((n, N_POINTS, 4))
        self.course_names = np.full(n, "", dtype=object)
        self.seg = np.zeros(n, dtype=np.int64)
        self.track = np.zeros((n, len(PATH_FEATURE_NAMES)))
        self.limits = np.full(n, self.max_steps, dtype=np.int64)
        self._first_seg = int(round(BACK / DS))

    def reset_env(self, i: int, seed: int | None = None, opts: dict | None = None):
        """Start a new episode in row i (``BatchCore.reset_env``) and its course: the
        ``course`` option, else the configured one, drawn after everything else."""
        opts = opts or {}
        super().reset_env(i, seed, opts)
        course = make_course(opts.get("course", self.cfg.course), self.rngs[i])
        self.courses[i] = course.points
        self.course_names[i] = course.name
        self.limits[i] = min(self.max_steps, self.cfg.episode_limit(float(self.targets[i])))
        self.seg[i] = self._first_seg
        self._track(slice(i, i + 1), True)
        self._start_queue(i)  # with the course's observation too

    def _track(self, rows, first):
        cfg = self.cfg
        track_batch(
            self.states[rows],
            self.courses[rows],
            self.seg[rows],
            self.targets[rows],
            cfg.previews,
            cfg.path_constants,
            cfg.dt,
            first,
            self.status[rows],
            cfg.path_obs_high,
            self.obs[rows],
            self.track[rows],
            self.feat[rows, F_REWARD],
        )

    def step(self, actions):
        """Advance and track every row; (reward, terminated, truncated)."""
        from .core import as_actions

        self.advance(as_actions(actions, (self.n, 2)))  # which tracks (``_observed``)
        return self.flags()

    def step_one(self, action):
        """``BatchCore.step_one`` of the path task: its own flags and reasons, of row 0."""
        reward, terminated, truncated = self.step(action.reshape(1, 2))
        ended = bool(terminated[0]), bool(truncated[0])
        reason = self.reasons(terminated, truncated)[0] if any(ended) else ""
        return float(reward[0]), *ended, reason

    def advance_tracked(self, a):
        """``advance`` and the course tracking: what the single environment calls."""
        self.advance(a)

    def _observed(self):
        """The course tracking of every row after the step (``BatchCore.advance``)."""
        cfg = self.cfg
        reward = self.feat[:, F_REWARD].copy()
        track_batch(
            self.states,
            self.courses,
            self.seg,
            self.targets,
            cfg.previews,
            cfg.path_constants,
            cfg.dt,
            False,
            self.status,
            cfg.path_obs_high,
            self.obs,
            self.track,
            reward,
        )
        self.feat[:, F_REWARD] = reward

    def flags(self):
        """(reward, terminated, truncated) of the last step, as fresh arrays."""
        failed = self.status != Status.OK.value  # a plain int: comparing with the member is slow
        off = ~failed & (np.abs(self.track[:, P_LATERAL]) > self.cfg.off_course)
        terminated = failed | off
        finished = ~terminated & (self.track[:, P_PROGRESS] >= COURSE_LENGTH)
        truncated = ~terminated & (finished | (self.steps >= self.limits))
        return self.feat[:, F_REWARD].copy(), terminated, truncated

    def reasons(self, terminated, truncated) -> np.ndarray:
        """``info["reason"]`` per row: the balance reasons, "off_course", "finished"."""
        r = np.full(self.n, "", dtype=object)
        for i in np.flatnonzero(terminated):
            status = Status(int(self.status[i]))
            r[i] = REASONS[status] if status != Status.OK else OFF_COURSE
        for i in np.flatnonzero(truncated):
            r[i] = FINISHED if self.track[i, P_PROGRESS] >= COURSE_LENGTH else TIME_LIMIT
        return r

    def info(self, row: int | None = None) -> dict:
        """``BatchCore.info`` plus the ``PATH_INFO_KEYS``."""
        d = super().info(row)
        t = self.track
        if row is not None:
            f = t[row].tolist()
            d.update(
                course=self.course_names[row],
                lateral_error=f[P_LATERAL],
                progress=f[P_PROGRESS],
                course_heading_error=f[P_HEADING],
                reward_lateral=f[P_R_LATERAL],
                reward_course_heading=f[P_R_HEADING],
                reward_progress=f[P_R_PROGRESS],
            )
            return d
        d.update(
            course=self.course_names.copy(),
            lateral_error=t[:, P_LATERAL].copy(),
            progress=t[:, P_PROGRESS].copy(),
            course_heading_error=t[:, P_HEADING].copy(),
            reward_lateral=t[:, P_R_LATERAL].copy(),
            reward_course_heading=t[:, P_R_HEADING].copy(),
            reward_progress=t[:, P_R_PROGRESS].copy(),
        )
        return d


class CPABicyclePathEnv(CPABicycleEnv):
    """# noqa: D400  (Gymnasium's layout: this is the task page, opening with its heading)
    ## Description

    The CPA bicycle of `CPABicycle-v1` (same model, integrator, torque limits and
    full-range target speeds) **following a course**: ride along it at the target speed,
    from the steer-only balancing limit (0.55 m/s for the thesis bike) up to 0.95 x the
    weave speed, where the bicycle does not balance itself. The courses
    (`cpa_gym.envs.courses`) are 40 m of path from the rear contact at reset, x along the
    heading at reset and y to its left: `"straight"`, `"circle"` (6 m radius, to the left),
    `"lane-change"` (2 m over 20 m, continuous in curvature), `"slalom"` (2 m peak to peak,
    12 m wavelength) and, for training, `"random"` (a chain of lines and arcs of at most
    1/4 per m, or one of the named courses; `info["course"]` says which: `"chain"` or the
    name).

    The *lateral error* is the signed distance from the rear contact point to the nearest
    point of the course (positive left of it), *progress* the arc length of that point.

    ## Action Space

    As `CPABicycle-v1`: `Box(-1, 1, (2,), float32)`, steer torque and rear-wheel drive
    torque, scaled by `max_steer_torque` (1 N m) and `max_wheel_torque` (0.5 N m).

    ## Observation Space

    A `ndarray` of shape `(11 + len(preview),)` (14 by default), `float32`: the balance
    observation of `CPABicycle-v0` (Num 0-7: roll, steer, their rates, speed, target speed,
    speed error, yaw rate; see that page), then the course relative to the bicycle:

    | Num | Observation | Unit | Min | Max |
    | --- | --- | --- | --- | --- |
    | 8 | heading error to the course tangent, in (-pi, pi] | rad | -pi | pi |
    | 9 | lateral error (positive: left of the course) | m | -2 off_course | 2 off_course |
    | 10 | course curvature at the nearest point (positive: left) | 1/m | -1 | 1 |
    | 11- | course curvature `preview` m ahead (default 1, 2, 4) | 1/m | -1 | 1 |

    The course entries are noise-free; `obs_noise` applies to the balance entries.

    ## Rewards

    The balance reward of `CPABicycle-v0` (alive bonus 1, speed, roll and effort terms;
    no upright term: a turn needs a lean) plus, with `e` the lateral error, `h` the heading
    error to the tangent and `ds` the progress of the step:

        reward_lateral        = -lateral_cost_weight * W(e / lateral_scale)
        reward_course_heading = -course_heading_cost_weight * W(h / course_heading_scale)
        reward_progress       = -progress_weight * (1 - clip(ds / (target * dt), -1, 1)) / 2
        W(u) = (2 - exp(-u^2) - exp(-(u / 6)^2)) / 2

    `W` is the two-well shape of `CPABicycle-v1`'s heading term: precise near the course and a pull
    back from far off it. The heading weight is small (0.1 against the lateral term's 1.0) because
    getting back onto a course needs a heading error for a while: with the weights 0.25 and 0.5 (and
    gamma 0.99) the same training left the circle at 0.56 and 0.8 m/s in every episode (the two
    recipes: `docs/paths.md`). The progress term is 0 when the course is covered at the target speed
    and costs its full weight when riding back along it. The step that capsizes or leaves the course
    earns 0.

    ## Starting State

    As `CPABicycleFullRange-v1` but with `CPABicycle-v0`'s small perturbations (roll and
    steer within 3 degrees, rates within 5 degrees/s): riding, not falling, at a target
    speed drawn log-uniformly over the full range; the bicycle starts on the course,
    along its tangent.

    ## Episode End

    1. Termination, `reason = "capsize"` or `"singular"` (and, with a `friction`
       coefficient, `"slip"` or `"lift_off"`): as `CPABicycle-v0`.
    2. Termination, `reason = "off_course"`: |lateral error| > `off_course` (2 m).
    3. Truncation, `reason = "finished"`: progress reached the course's end (40 m).
    4. Truncation, `reason = "time_limit"`: 40 m / target speed + `time_margin` (10 s)
       have passed (at most 82.6 s, at the lowest target).

    ## Arguments

    ```python
    >>> import gymnasium as gym, cpa_gym
    >>> env = gym.make("CPABicyclePath-v0", course="slalom")
    >>> obs, info = env.reset(seed=0, options={"target_speed": 0.8, "course": "circle"})
    >>> obs.shape, info["course"], round(float(obs[10]), 4)
    ((14,), 'circle', 0.1667)

    ```

    The path keywords:

    {path_keyword_table}

    and every keyword of `CPABicycle-v1` except `time_limit`, the `heading_*` ones and
    `observe_params` (the course sets heading and time); `speed_range` defaults to
    `"full"` and `target_distribution` to `"log-uniform"`. `reset(options=...)` accepts
    the balance task's options (`alpha`, `psi`, `alpha_dot`, `psi_dot`, `chi_dot`,
    `target_speed`) and `course`.

    ## Info

    The keys of `CPABicycle-v0` plus `course` (its name), `lateral_error` (m),
    `progress` (m), `course_heading_error` (rad) and the terms `reward_lateral`,
    `reward_course_heading`, `reward_progress`; `reason` on the final step in
    {"capsize", "singular", "off_course", "finished", "time_limit"}.

    ## Vectorized environment

    `gym.make_vec("CPABicyclePath-v0", num_envs=N)` gives `CPABicyclePathVectorEnv`;
    `cpa_gym.envs.sb3.make_sb3_vec_env(N, env_id="CPABicyclePath-v0")` the SB3 VecEnv.

    ## Version History

    * v0: Initial version.
    """  # noqa: D400  (Gymnasium's layout: this is the task page, opening with its heading)

    def _configure(self, task_kwargs):
        return PathConfig.from_kwargs(**task_kwargs)

    def _make_core(self, cfg):
        return PathCore(1, cfg)

    def _render_data(self) -> dict:
        d = super()._render_data()
        d["course"] = self._core.courses[0, :, :2]
        return d


CPABicyclePathEnv.__doc__ = (CPABicyclePathEnv.__doc__ or "").replace(
    "{path_keyword_table}", PathConfig.keyword_table().replace("\n", "\n    ")
)


class CPABicyclePathVectorEnv(CPABicycleVectorEnv):
    """``CPABicyclePath-v0`` for N sub-environments, one compiled call per step (as
    ``CPABicycleVectorEnv``: next-step autoreset, sub-environment i seeded with s + i is the
    single environment seeded with s + i, bit for bit)."""

    def _configure(self, task_kwargs):
        return PathConfig.from_kwargs(**task_kwargs)

    def _make_core(self, cfg, num_envs, max_episode_steps, num_threads):
        return PathCore(num_envs, cfg, max_episode_steps, num_threads)

    def __repr__(self):
        """Name and size."""
        return f"CPABicyclePathVectorEnv(num_envs={self.num_envs})"
