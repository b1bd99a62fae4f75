"""Episodes on the path task (``CPABicyclePath-v0``): completion, lateral and heading errors
and time, per course and target speed.

``evaluate_path`` runs a batch of episodes of one course and one speed in the native vector
env (one compiled call per step for the whole batch; episode j is seeded ``seed + j``, so
any policy meets the same starts); ``evaluate_paths`` every course and speed in one batch.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cpa_gym.envs import PATH_ENV_ID
from cpa_gym.envs.path import FINISHED

from ..policies.acting import one_torch_thread
from ..tasks import make_vec_env
from .episodes import policy_env_kwargs
from .metrics import demand_measures

__all__ = ["PathResult", "evaluate_path", "evaluate_paths"]


@dataclasses.dataclass
class PathResult:
    """Episodes of one course at one target speed: per episode the end ``reason``, RMS and
    max lateral error (m) and RMS heading error to the tangent (rad) over the whole
    episode, its duration (s), and (with ``trace``) the rear-contact path."""

    course: str
    speed: float
    reasons: list
    rms_lateral: np.ndarray
    max_lateral: np.ndarray
    rms_heading: np.ndarray
    time: np.ndarray
    traces: list | None = None
    #: (episodes, 2): each wheel's (rear, front) largest and 99th-percentile friction
    #: demand over the episode (``evaluate_paths(demand=True)``; else None).
    max_friction_demand: np.ndarray | None = None
    p99_friction_demand: np.ndarray | None = None

    @property
    def episodes(self) -> int:
        """Number of episodes."""
        return len(self.reasons)

    @property
    def completion(self) -> float:
        """Fraction of episodes that reached the course's end."""
        return float(np.mean([r == FINISHED for r in self.reasons]))

    def summary(self) -> dict:
        """Means over the episodes (max for the max lateral error), as the tables print."""
        done = np.array([r == FINISHED for r in self.reasons])
        return {
            "course": self.course,
            "speed": self.speed,
            "episodes": self.episodes,
            "completion": self.completion,
            "rms_lateral_m": float(np.mean(self.rms_lateral)),
            "max_lateral_m": float(np.max(self.max_lateral)),
            "rms_heading_deg": float(np.degrees(np.mean(self.rms_heading))),
            "time_s": float(np.mean(self.time[done])) if done.any() else math.nan,
            "reasons": {r: self.reasons.count(r) for r in sorted(set(self.reasons))},
        }


def evaluate_path(
    policy,
    course: str,
    speed: float,
    episodes: int,
    seed: int,
    env_kwargs: dict | None = None,
    trace: bool = False,
    options: dict | None = None,
    demand: bool = False,
) -> PathResult:
    """``episodes`` episodes of ``policy`` on ``course`` at target ``speed`` (m/s), episode
    j seeded ``seed + j``; the errors are averaged over each whole episode."""
    return evaluate_paths(
        policy, [course], [speed], episodes, seed, env_kwargs, trace, options, demand
    )[(course, float(speed))]


def evaluate_paths(
    policy,
    courses,
    speeds,
    episodes: int,
    seed: int,
    env_kwargs: dict | None = None,
    trace: bool = False,
    options: dict | None = None,
    demand: bool = False,
) -> dict:
    """``evaluate_path`` for every course and speed, as one batch in one vector env (one
    compiled call and one policy call per step for all of them): {(course, speed):
    PathResult}. Episode j of every cell is seeded ``seed + j``. The environment gets the
    keywords the policy's observation needs (``policy_env_kwargs``: a longer ``preview``).
    ``demand``: also each episode's friction demand (``PathResult.max_friction_demand``)."""
    env_kwargs = policy_env_kwargs(policy, env_kwargs)

    cells = [(c, float(v)) for c in courses for v in speeds]
    n = len(cells) * episodes
    row_course = [c for c, _ in cells for _ in range(episodes)]
    row_speed = np.array([v for _, v in cells for _ in range(episodes)])
    seeds = [seed + j for _ in cells for j in range(episodes)]
    env = make_vec_env(PATH_ENV_ID, n, env_kwargs)
    try:
        with one_torch_thread():
            obs, info = env.reset(
                seed=seeds,
                options={**(options or {}), "target_speed": row_speed, "course": row_course},
            )
            out = _ride_batch(policy, env, obs, n, trace, demand)
    finally:
        env.close()
    reasons, rms_lat, max_lat, rms_head, t_end, paths, dem = out
    results = {}
    for k, (c, v) in enumerate(cells):
        sl = slice(k * episodes, (k + 1) * episodes)
        results[(c, v)] = PathResult(
            c,
            v,
            reasons[sl],
            rms_lat[sl],
            max_lat[sl],
            rms_head[sl],
            t_end[sl],
            paths[sl] if trace else None,
            *((dem[0][sl], dem[1][sl]) if demand else ()),
        )
    return results


def _ride_batch(policy, env, obs, n, trace, demand=False):
    """Step every row until its episode ends; per row the end reason, RMS and max lateral
    error, RMS heading error, end time, (with ``trace``) the path and (with ``demand``) each
    wheel's largest and 99th-percentile friction demand."""
    policy.reset(n)
    live = np.ones(n, bool)
    start = np.ones(n, bool)
    sum_lat2, max_lat = np.zeros(n), np.zeros(n)
    sum_head2, steps = np.zeros(n), np.zeros(n)
    reasons = [""] * n
    t_end = np.zeros(n)
    paths = [[(0.0, 0.0)] for _ in range(n)] if trace else None
    steps_demand: list = []  # (n, 2) per step; row i's first steps[i] are its episode
    while live.any():
        act = policy.act(obs, episode_start=start)
        start[:] = False
        obs, _, term, trunc, info = env.step(act)
        lat, head = info["lateral_error"], info["course_heading_error"]
        idx = np.flatnonzero(live)
        sum_lat2[idx] += lat[idx] ** 2
        sum_head2[idx] += head[idx] ** 2
        max_lat[idx] = np.maximum(max_lat[idx], np.abs(lat[idx]))
        steps[idx] += 1
        if trace:
            for i in idx:
                paths[i].append(tuple(info["position"][i]))
        if demand:
            steps_demand.append(info["friction_demand"].copy())
        ended = live & (term | trunc)
        for i in np.flatnonzero(ended):
            reasons[i] = str(info["reason"][i])
            t_end[i] = float(info["time"][i])
        live &= ~ended
    return (
        reasons,
        np.sqrt(sum_lat2 / steps),
        max_lat,
        np.sqrt(sum_head2 / steps),
        t_end,
        [np.array(p) for p in paths] if trace else None,
        _demand_stats(steps_demand, steps) if demand else None,
    )


def _demand_stats(steps_demand: list, steps) -> tuple:
    """(largest, 99th percentile) per row and wheel (``metrics.demand_measures``) of the
    per-step demands, each row's first ``steps[i]`` of them."""
    d = np.stack(steps_demand, axis=1)  # (n, steps, 2)
    per_row = [demand_measures(d[i, : int(k)], int(k)) for i, k in enumerate(steps)]
    return (
        np.array([m["max_friction_demand"] for m in per_row]),
        np.array([m["p99_friction_demand"] for m in per_row]),
    )
