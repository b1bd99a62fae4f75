"""Helpers shared by the command lines (agents.evaluate, train.py, agents.heldout,
agents.video, agents.rllib_ppo): policies named on the command line, the task they were
trained on, JSON keyword arguments, and one-line argparse errors."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["make_policy", "policy_task", "json_object", "one_line", "check_task"]


def make_policy(spec: str, env, trust_pickle: bool = False):
    """``passive`` or ``lqr`` (for the task of ``env``), else the path of a trained policy
    (``trust_pickle``: see ``load_policy``)."""
    from .baselines import BASELINES, make_baseline

    if spec in BASELINES:
        return make_baseline(spec, env)
    from .policies import load_policy

    return load_policy(spec, trust_pickle=trust_pickle)


def policy_task(specs) -> str | None:
    """The task the first trained policy of ``specs`` was trained on (its run's
    ``meta.json`` ``env_id``), None if none says."""
    from .baselines import BASELINES

    for spec in specs:
        if spec in BASELINES:
            continue
        from .rundir import META

        p = Path(spec)
        meta = (p if p.is_dir() else p.parent) / META
        try:
            env_id = json.loads(meta.read_text()).get("env_id")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(env_id, str):
            return env_id
    return None


def json_object(text: str) -> dict:
    """Argparse type of ``--env-kwargs``: a JSON object."""
    try:
        v = json.loads(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object {{...}}, got {text!r}")
    return v


def one_line(e: BaseException) -> str:
    """``e``'s message on one line (whitespace runs collapsed), for argparse errors."""
    return " ".join(str(e).split())


def check_task(ap, env_id, env_kwargs, flag="--env-kwargs"):
    """Build the task once, turning a bad id or keyword into an argparse error."""
    import gymnasium as gym

    from .tasks import check_env_id, make_env

    try:
        check_env_id(env_id)
    except (TypeError, ValueError) as e:
        ap.error(f"--env: {one_line(e)}")
    try:
        return make_env(env_id, env_kwargs)
    except (TypeError, ValueError, gym.error.Error) as e:
        ap.error(f"{flag}: {one_line(e)}")
