"""Record a video of a policy riding the bicycle, with Gymnasium's ``RecordVideo``.

    python -m cpa_gym_agents video --policy agents/pretrained/full-range --out videos/ [--speed 0.8]
        [--seed 0] [--episodes 1] [--target-heading DEG] [--env ID] [--trust-pickle]

Writes one MP4 per episode into ``--out`` (``RecordVideo``'s names, prefix the policy's
name) and prints their paths. Needs moviepy: ``pip install -e '.[video]'`` (the ``dev``
install has it). The frames are the environment's ``rgb_array`` rendering: rear view, top
view with the path ridden, speed against target.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..cli import one_line
from ..policies.registry import make_policy, policy_task
from ..rollouts.episodes import policy_env_kwargs
from ..task_ids import EVALUATE_ENV_ID
from ..tasks import make_env, task_info

__all__ = ["record", "main"]


def record(
    policy,
    out,
    env_id: str,
    episodes: int = 1,
    seed: int = 0,
    options=None,
    name_prefix: str = "policy",
    env_kwargs=None,
) -> list[Path]:
    """Ride ``episodes`` episodes of ``policy`` (``predict`` on one observation) and write
    them as MP4 files into ``out``; returns the files written."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise ImportError(
            "recording a video needs moviepy: pip install -e '.[video]' (or the 'dev' extra)"
        ) from None
    out = Path(out)
    before = set(out.glob("*.mp4")) if out.is_dir() else set()
    env = make_env(env_id, policy_env_kwargs(policy, env_kwargs), render_mode="rgb_array")

    with warnings.catch_warnings():  # "overwriting existing videos": only ours, by prefix
        warnings.simplefilter("ignore")
        env = gym.wrappers.RecordVideo(
            env,
            str(out),
            episode_trigger=lambda k: True,
            name_prefix=name_prefix,
            disable_logger=True,
        )
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k, options=options)
        policy.reset(1)
        done, first = False, True
        while not done:
            act = np.asarray(policy.act(obs[None], np.array([first]))[0], np.float32)
            obs, _, term, trunc, _ = env.step(act)
            done, first = term or trunc, False
    env.close()
    return sorted(set(out.glob("*.mp4")) - before)


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents video", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--policy", required=True, help="passive, lqr, or a trained policy's path")
    ap.add_argument("--out", type=Path, default=Path("videos"), help="folder (default videos/)")
    ap.add_argument("--env", help="task id (default: the policy's own task)")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed", type=float, help="target speed, m/s (default: drawn)")
    ap.add_argument(
        "--target-heading",
        type=float,
        metavar="DEG",
        help="commanded heading, degrees left of the heading at reset",
    )
    ap.add_argument(
        "--trust-pickle",
        action="store_true",
        help="load SB3 .zip/.pkl files (pickles: only from a source you trust)",
    )
    a = ap.parse_args(argv)
    env_id = a.env or policy_task([a.policy]) or EVALUATE_ENV_ID
    try:
        probe = make_env(env_id)
        policy = make_policy(a.policy, probe, trust_pickle=a.trust_pickle)
    except (OSError, TypeError, ValueError) as e:
        ap.error(one_line(e))
    opts = {}
    if a.speed is not None:
        opts["target_speed"] = a.speed
    if a.target_heading is not None:
        if not task_info(probe).heading_task:
            ap.error(f"--target-heading: {env_id} has no commanded heading (use a -v1 task)")
        opts["target_heading"] = math.radians(a.target_heading)
    try:
        files = record(
            policy,
            a.out,
            env_id,
            a.episodes,
            a.seed,
            opts or None,
            name_prefix=Path(a.policy).name or "policy",
        )
    except (ImportError, ValueError) as e:
        ap.error(one_line(e))
    for f in files:
        print(f"wrote {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
