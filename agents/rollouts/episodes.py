"""Running policies for whole episodes: batched evaluation and single trajectories.

Evaluation runs on the task's native vector env (``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``), ``batch`` episodes at a time with one batched
policy call per step; episode k is reset with seed ``seed + k`` (``seed + k + i * stride``
for the i-th of ``speeds``, the stride ``episodes`` unless given), so the results are bitwise
those of single envs stepped in a Python loop with the same batched policy calls. The
measures of each episode are those of ``cpa_gym_agents.rollouts.metrics``.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from cpa_gym.checks import is_integer
from cpa_gym.envs.spec import wrap_angle
from cpa_gym.model.bicycle import ALPHA

from ..policies.acting import one_torch_thread
from ..task_ids import EVALUATE_ENV_ID
from ..tasks import make_vec_env, task_info
from .metrics import episode_result

__all__ = [
    "evaluate",
    "policy_env_kwargs",
    "episode_jobs",
    "trajectories",
    "StepProgress",
    "DEFAULT_BATCH",
]

DEFAULT_BATCH = 500


def policy_env_kwargs(policy, env_kwargs: dict | None) -> dict:
    """``env_kwargs`` plus the keywords ``policy``'s observation needs (its ``env_kwargs``,
    e.g. ``{"observe_params": True}``); ValueError where the two disagree."""
    kw = dict(env_kwargs or {})
    for k, v in (getattr(policy, "env_kwargs", None) or {}).items():
        if k in kw and kw[k] != v:
            raise ValueError(
                f"policy {getattr(policy, 'name', policy)!r} needs the env "
                f"keyword {k}={v!r} (what it was trained to observe), but the "
                f"env keywords say {k}={kw[k]!r}"
            )
        kw[k] = v
    return kw


def episode_jobs(episodes, seed, speeds, seed_stride=None) -> list[tuple[int, float | None]]:
    """(seed, target speed or None) of every episode of an evaluation, checked. The i-th
    speed's episodes start at ``seed + i * seed_stride`` (``seed_stride`` None: ``episodes``),
    so that fewer episodes per speed can ride the first starts of a larger evaluation."""
    if not is_integer(episodes):
        raise TypeError(f"episodes must be an int, got {type(episodes).__name__}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not is_integer(seed):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if speeds is None:
        if seed_stride is not None:
            raise ValueError("seed_stride spaces the speeds' seeds: it needs speeds")
        return [(seed + k, None) for k in range(episodes)]
    speeds = [float(v) for v in np.atleast_1d(np.asarray(speeds, dtype=np.float64))]
    for v in speeds:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"speeds must be positive and finite (m/s), got {v}")
    stride = episodes if seed_stride is None else seed_stride
    if not is_integer(stride):
        raise TypeError(f"seed_stride must be an int or None, got {type(stride).__name__}")
    if stride < episodes:
        # a smaller stride would ride some starts at two speeds
        raise ValueError(f"seed_stride must be >= episodes ({episodes}), got {stride}")
    return [(seed + k + i * stride, v) for i, v in enumerate(speeds) for k in range(episodes)]


class StepProgress:
    """A tqdm bar in env steps (shown only when the work lasts more than 2 s)."""

    def __init__(self, progress, total: int, desc: str | None):
        self.own = progress is True
        if progress is True:
            from tqdm.auto import tqdm

            # disable=None: no bar when stderr is not a terminal (logs, CI, captured output)
            self.bar = tqdm(
                total=total,
                desc=desc,
                unit="step",
                unit_scale=True,
                delay=2.0,
                file=sys.stderr,
                dynamic_ncols=True,
                leave=False,
                disable=None,
            )
        else:
            self.bar = progress or None

    def update(self, n):
        """Advance the bar by ``n`` env steps."""
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        """Close the bar if this object made it."""
        if self.own:
            self.bar.close()


def evaluate(
    policy,
    episodes: int,
    seed: int = 0,
    env_kwargs: dict | None = None,
    speeds=None,
    *,
    env_id: str | None = None,
    options: dict | None = None,
    batch: int = DEFAULT_BATCH,
    progress=False,
    desc: str | None = None,
    seed_stride: int | None = None,
) -> list[dict]:
    """Run ``episodes`` episodes (per target speed when ``speeds`` is given) of ``policy`` on
    ``env_id`` with ``env_kwargs``; one result dict per episode (see ``episode_result``).

    ``env_id`` None: the task the policy was trained on (``policy.env_id``), else
    ``EVALUATE_ENV_ID``. ``options``: reset options (scalars) for every episode, e.g.
    ``{"alpha": 0.2}``.
    ``progress``: True for a progress bar, or a tqdm bar to advance (in env steps).
    ``seed_stride``: seeds between the first episodes of consecutive speeds (``episode_jobs``)."""
    jobs = episode_jobs(episodes, seed, speeds, seed_stride)
    env_id = env_id or getattr(policy, "env_id", None) or EVALUATE_ENV_ID
    env_kwargs = policy_env_kwargs(policy, env_kwargs)
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    if options and "target_speed" in options and speeds is not None:
        raise ValueError("options['target_speed'] and speeds both set the target speed")
    if not is_integer(batch):
        raise TypeError(f"batch must be an int, got {type(batch).__name__}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    probe = make_vec_env(env_id, 1, env_kwargs)
    max_steps = task_info(probe).max_steps
    probe.close()
    bar = StepProgress(progress, len(jobs) * max_steps, desc)
    results = []
    try:
        with one_torch_thread():
            for start in range(0, len(jobs), batch):
                results += _run_batch(
                    policy, jobs[start : start + batch], env_id, env_kwargs, options, bar
                )
    finally:
        bar.close()
    return results


def _run_batch(policy, jobs, env_id, env_kwargs, options, bar) -> list[dict]:
    n = len(jobs)
    venv = make_vec_env(env_id, n, env_kwargs)
    task = task_info(venv)
    opts = dict(options or {})
    if jobs[0][1] is not None:
        opts["target_speed"] = np.array([v for _, v in jobs])
    obs, info = venv.reset(seed=[s for s, _ in jobs], options=opts or None)
    targets = np.asarray(info["target_speed"], np.float64).copy()
    cap = task.max_steps
    roll, speed, heading = np.zeros((n, cap)), np.zeros((n, cap)), np.zeros((n, cap))
    commanded = "heading_error" in info
    heading0 = np.asarray(info["heading"], np.float64).copy()
    actions = np.zeros((n, cap, 2), np.float32)
    demand = np.zeros((n, cap, 2))
    steps = np.zeros(n, dtype=np.int64)
    reasons = [""] * n
    alive = np.ones(n, bool)
    policy.reset(n)
    t = 0
    while alive.any():
        if t >= cap:
            raise RuntimeError(f"{env_id}: episodes ran past their {cap}-step time limit")
        act = np.asarray(policy.act(obs, episode_start=np.full(n, t == 0)), np.float32)
        # NEXT_STEP autoreset: a row whose episode ended is reset by this step; it stays out
        # of the record (alive is False) and its action is ignored.
        obs, _, _, _, info = venv.step(act)
        roll[alive, t] = info["state"][alive, ALPHA]
        speed[alive, t] = info["speed"][alive]
        heading[alive, t] = (
            info["heading_error"][alive]
            if commanded
            else wrap_angle(info["heading"][alive] - heading0[alive])
        )
        actions[alive, t] = act[alive]
        demand[alive, t] = info["friction_demand"][alive]
        t += 1
        if "_reason" in info:
            ended = np.asarray(info["_reason"], bool) & alive
            for i in np.flatnonzero(ended):
                reasons[i] = str(info["reason"][i])
                steps[i] = t
            alive &= ~ended
        bar.update(n)
    venv.close()
    bar.update(n * (cap - t))
    return [
        episode_result(
            s,
            targets[i],
            roll[i, : steps[i]],
            speed[i, : steps[i]],
            actions[i, : steps[i]],
            reasons[i],
            task,
            heading[i, : steps[i]],
            demand[i, : steps[i]],
        )
        for i, (s, _) in enumerate(jobs)
    ]


def trajectories(
    policy, speeds, seed: int = 0, env_id: str = EVALUATE_ENV_ID, env_kwargs=None, options=None
) -> list[dict]:
    """One episode of ``policy`` per target speed (seed ``seed + i``): the rear contact's
    (x, y) per step (m), the commanded heading (rad) and how the episode ended."""
    out = []
    kw = policy_env_kwargs(policy, env_kwargs)
    for i, v in enumerate(speeds):
        venv = make_vec_env(env_id, 1, kw)
        obs, info = venv.reset(seed=seed + i, options={**(options or {}), "target_speed": float(v)})
        policy.reset(1)
        xy, reason, t = [np.asarray(info["position"][0], float)], "", 0
        head = float(np.asarray(info.get("target_heading", info["heading"]))[0])
        while not reason:
            obs, _, term, trunc, info = venv.step(
                np.asarray(policy.act(obs, episode_start=np.array([t == 0])), np.float32)
            )
            xy.append(np.asarray(info["position"][0], float))
            t += 1
            if term[0] or trunc[0]:
                reason = str(info["reason"][0])
        venv.close()
        out.append(
            dict(speed=float(v), xy=np.array(xy), reason=reason, heading=head, seed=seed + i)
        )
    return out
