"""Compile the model's kernels up front, saying what is happening.

numba compiles each kernel on its first call and caches the machine code beside the source
(``cache=True``), so the first run on a machine spends about a minute in compilation (69 s for a
nominal full-range task's analysis, reset and step on an idle 2-core Intel Xeon; the analysis runs
the model's Python source instead of compiling it for complex numbers,
``cpa_gym.model.speeds.columns``) and later runs load the cache in about a second. ``warm_up`` makes
those first calls on purpose, stage by stage, so that a command line tool can report progress
instead of sitting silent."""

from __future__ import annotations

import sys
import time

__all__ = ["warm_up", "STAGES"]

#: What is compiled, in the order a task needs it.
STAGES = (
    "the task's analysis (characteristic speeds, steer-only limit)",
    "the episode reset",
    "the control step (Verner-8 over a batch of bicycles)",
    "the multi-threaded control step",
)


def _stages(env_kwargs, threaded):
    import numpy as np

    from .envs.core import BatchCore
    from .envs.task import TaskConfig
    from .threads import MIN_ENVS_PER_THREAD, tbb_available

    state = {}

    def task():
        state["cfg"] = TaskConfig(**env_kwargs)

    def reset():
        state["core"] = BatchCore(2, state["cfg"], num_threads=1)
        state["core"].reset_all(seed=0)

    def step():
        state["core"].step(np.zeros((2, 2)))

    def step_threaded():
        n = 2 * MIN_ENVS_PER_THREAD
        core = BatchCore(n, state["cfg"], num_threads=2)
        core.reset_all(seed=0)
        core.step(np.zeros((n, 2)))

    out = [task, reset, step]
    if threaded and tbb_available():
        out.append(step_threaded)
    return out


def warm_up(
    env_kwargs: dict | None = None, threaded: bool = False, file=sys.stderr, prefix: str = ""
) -> float:
    """Compile (or load from the cache) every kernel a task of ``env_kwargs`` uses, printing
    one line per stage to ``file`` (None: silent); returns the seconds it took."""
    t0 = time.perf_counter()
    stages = _stages(dict(env_kwargs or {}), threaded)
    for k, fn in enumerate(stages):
        t = time.perf_counter()
        if file is not None:
            print(f"{prefix}[{k + 1}/{len(stages)}] {STAGES[k]} ...", end="", file=file, flush=True)
        fn()
        if file is not None:
            print(f" {time.perf_counter() - t:.1f} s", file=file, flush=True)
    return time.perf_counter() - t0
