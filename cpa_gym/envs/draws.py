"""The per-episode random draws of a task: the episode's bicycle (when ``param_spread`` > 0),
its target speed, initial perturbations and the key of its observation noise
(``cpa_gym.envs.streams``), and the commanded headings.

``TaskConfig.draw_bicycle``, ``draw_episode`` and ``draw_headings`` call these (their
docstrings say what is drawn, in which order); ``task`` is the ``TaskConfig``.
"""

from __future__ import annotations

import math

import numpy as np

from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, N_STATE, PSI, PSI_DOT, constraint_margin_of
from ..model.linear import CharacteristicSpeeds
from ..model.speeds import speeds_of
from ..params import BicycleParameters
from .bicycles import EpisodeBicycle
from .spec import _OPTION_INDEX, BICYCLE_ATTEMPTS, SPEED_RANGES
from .streams import draw_key

__all__ = ["draw_bicycle", "draw_episode", "draw_headings"]


def draw_bicycle(task, rng: np.random.Generator) -> EpisodeBicycle:
    """The bicycle of an episode of ``task``: ``TaskConfig.draw_bicycle``."""
    if not task.randomised:
        return task.nominal
    named = isinstance(task.speed_range, str) or task.speed_range is None
    need_limit = task.observe_params or task.speed_range == "full"
    for _ in range(BICYCLE_ATTEMPTS):
        params = BicycleParameters.sample(rng, task.param_spread, base=task.params)
        p = params.numeric_vector(task.steer_axis)
        w, c, lim = speeds_of(p, 1.0, need_limit)  # rad/s
        if not math.isfinite(w):
            continue
        rim = params.R + params.r
        s = CharacteristicSpeeds(rim * w, rim * c, rim * lim, w, c, lim, 1.0)
        weave, limit = s.weave, s.steer_limit
        if named:
            lo, hi = SPEED_RANGES[task.speed_range or "default"](s)
            if not (math.isfinite(lo) and 0.0 < lo < hi):
                continue
        else:
            lo, hi = task.target_speeds
        if 2.0 * max(hi, weave if math.isfinite(weave) else 0.0) > task.speed_bound:
            continue
        return EpisodeBicycle.of(params, p, weave, limit, (lo, hi))
    raise RuntimeError(
        f"param_spread={task.param_spread}: no bicycle the task is defined "
        f"for in {BICYCLE_ATTEMPTS} draws (self-stable, with a non-empty "
        f"speed range {task.speed_range!r} inside the observation bounds)"
    )


def draw_episode(task, rng: np.random.Generator, opts: dict):
    """Bicycle, initial state, target speed and noise key of an episode of ``task``:
    ``TaskConfig.draw_episode``."""
    bike = task.draw_bicycle(rng)
    lo, hi = bike.target_speeds
    # The position in the range, on the scale the distribution is uniform on. At power 1
    # this is bit for bit numpy's uniform(lo, hi), which computes lo + (hi - lo) * random().
    u = float(rng.random()) ** task.target_power
    if task.target_distribution == "uniform":
        target = lo + (hi - lo) * u
    else:
        target = math.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u)
    pert = rng.uniform(-1.0, 1.0, size=4) * np.array(
        [task.init_roll, task.init_steer, task.init_roll_rate, task.init_steer_rate]
    )
    noise_key = draw_key(rng) if task.has_noise else None  # the key of its noise stream
    target = opts.get("target_speed", target)
    state = np.zeros(N_STATE)
    state[[ALPHA, PSI, ALPHA_DOT, PSI_DOT]] = pert
    state[CHI_DOT] = target / (bike.params.R + bike.params.r)
    for k, i in _OPTION_INDEX.items():
        if k in opts:
            state[i] = opts[k]
    m = constraint_margin_of(state, bike.p)
    if m < task.min_margin:
        raise ValueError(
            f"options: initial roll/steer give constraint margin {m:.3g} below "
            f"min_margin = {task.min_margin}"
        )
    return bike, state, target, noise_key


def draw_headings(task, rng: np.random.Generator, opts: dict):
    """The commanded headings of an episode of ``task``: ``TaskConfig.draw_headings``."""
    if not task.heading_task:
        return None, None
    first = float(opts.get("target_heading", 0.0))
    if task.heading_changes == 0:
        return first, None
    steps = rng.uniform(-task.heading_range, task.heading_range, size=task.heading_changes)
    return first, np.concatenate([[0.0], np.cumsum(steps)])
