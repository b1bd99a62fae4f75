"""``python -m cpa_gym_agents dataset``: a teacher's episodes as a Minari dataset, for offline RL
and behaviour cloning with an optimal-control expert.

The teacher (default ``mpc-rt``, the real-time MPC; any baseline name or policy path) rides
``--episodes`` episodes of the task (default ``CPABicycleFullRange-v1`` from +-20 deg, with
``TURNS``: every target speed, commanded turns and either sign of lean), episode i from seed
``--seed`` + i, through Minari's ``DataCollector``; the dataset is written under ``--out``
(Minari's ``MINARI_DATASETS_PATH``) as ``--dataset-id``. Observations, actions, rewards and the
termination flags are the env's own (``record_infos`` off: the info dicts hold arrays of
varying shape). Every episode replays in the env from its seed: the env is deterministic
given the seed and the actions (tests/test_dataset.py replays the shipped one).

    python -m cpa_gym_agents dataset [--teacher mpc-rt] [--env CPABicycleFullRange-v1]
        [--episodes 20] [--seed 9100000] [--max-roll 20] [--dataset-id ID] [--out DIR]

The shipped small dataset (``agents/datasets``, ``DATASET_ID``) is this command's defaults.
Needs the ``offline`` extra (``minari[hdf5]``) and, for the MPC teachers, ``casadi``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from ..cli import prog
from ..policies.registry import make_policy
from ..tasks import make_env

__all__ = ["DATASET_ID", "DATASETS_DIR", "TURNS", "collect", "main"]

#: The task's keywords besides the initial roll: a new commanded heading, within 45 deg of
#: the current one, every 5 s on average (the turns of the full-range evaluation).
TURNS = {"heading_command": "random", "heading_interval": 5.0, "heading_range": math.radians(45.0)}
#: The shipped dataset's id (Minari's namespace/name-version form) and its folder.
DATASET_ID = "cpa-gym/full-range-mpc-rt-v0"
DATASETS_DIR = Path(__file__).resolve().parent.parent / "datasets"


def collect(teacher, env_id, episodes, seed, max_roll_deg, dataset_id, out, log=print):
    """Ride ``episodes`` episodes of ``env_id`` with ``teacher`` (a baseline name or policy
    path) and write them as Minari dataset ``dataset_id`` under ``out``; returns it."""
    import minari  # the optional extra: imported only when a dataset is written

    env = make_env(env_id, {**TURNS, "init_roll": math.radians(max_roll_deg)})
    policy = make_policy(teacher, env)
    collector = minari.DataCollector(env, record_infos=False)
    t0 = time.perf_counter()
    for i in range(episodes):
        obs, _ = collector.reset(seed=seed + i)
        start, steps, term, trunc = True, 0, False, False
        while not (term or trunc):
            action, _ = policy.predict(obs, episode_start=np.array([start]))
            obs, _, term, trunc, info = collector.step(action)
            start, steps = False, steps + 1
        log(
            f"episode {i + 1}/{episodes} (seed {seed + i}): {steps} steps, "
            f"{'terminated: ' + str(info.get('reason')) if term else 'time limit'}"
        )
    log(f"{episodes} episodes in {time.perf_counter() - t0:.0f} s")
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(out).resolve())  # where Minari writes
    try:
        return _create(collector, env, teacher, env_id, episodes, seed, max_roll_deg, dataset_id)
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH")
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _create(collector, env, teacher, env_id, episodes, seed, max_roll_deg, dataset_id):
    """The collected episodes written as Minari dataset ``dataset_id``, with its metadata."""
    return collector.create_dataset(
        dataset_id=dataset_id,
        eval_env=env.spec,
        algorithm_name=f"{teacher} (cpa_gym_agents)",
        author="cpa-gym",
        code_permalink="https://github.com/cpa-gym/cpa-gym",
        description=(
            f"{episodes} episodes of {env_id} (initial roll uniform in +-{max_roll_deg:g} deg, "
            f"a new commanded heading within 45 deg every 5 s on average) "
            f"ridden by {teacher}, episode i from seed {seed} + i; written by "
            f"python -m cpa_gym_agents dataset."
        ),
    )


def main(argv=None) -> int:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(prog=prog("dataset"), description=__doc__.split("\n")[0])
    ap.add_argument("--teacher", default="mpc-rt", help="baseline name or policy path")
    ap.add_argument("--env", default="CPABicycleFullRange-v1")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=9100000)
    ap.add_argument("--max-roll", type=float, default=20.0, metavar="DEG")
    ap.add_argument("--dataset-id", default=DATASET_ID)
    ap.add_argument("--out", default=str(DATASETS_DIR), help="MINARI_DATASETS_PATH to write")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    if not (math.isfinite(a.max_roll) and 0.0 <= a.max_roll < 90.0):
        ap.error(f"--max-roll must be in [0, 90) degrees, got {a.max_roll}")
    try:
        import minari  # noqa: F401
    except ImportError:
        ap.error("needs minari: pip install -e '.[offline]'")
    ds = collect(a.teacher, a.env, a.episodes, a.seed, a.max_roll, a.dataset_id, a.out)
    print(
        f"wrote {a.dataset_id} ({ds.total_episodes} episodes, {ds.total_steps} steps) under {a.out}"
    )
    return 0
