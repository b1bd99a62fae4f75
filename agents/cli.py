"""Helpers shared by the command lines (cpa_gym_agents.evaluation.evaluate, train.py,
cpa_gym_agents.selection.heldout, cpa_gym_agents.evaluation.video, cpa_gym_agents.scaleout.rllib):
policies named on the command line, the task they were trained on, JSON keyword arguments, and
one-line argparse errors."""

from __future__ import annotations

import argparse
import json
import os
import sys

__all__ = ["json_object", "one_line", "prog"]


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


def prog(script: str) -> str:
    """The name for a command's usage line and its recorded command: the console script's
    name when run by one (``cpa-gym-train``), else ``script`` (e.g. ``python train.py``, also
    for ``python -m ...`` and ``python -c``)."""
    base = os.path.basename(sys.argv[0] or "")
    return script if base in ("", "-c") or base.endswith(".py") else base
