"""The policies a command line or a report can name: the baselines by name (``BASELINES``,
``make_baseline``) and, for anything else, the path of a trained policy (``make_policy``).

The baselines are registered here rather than in ``baselines`` because the MPC builds on
the baselines' heading integrator: the registry sits above both."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..rundir import META
from .acting import SB3Predict
from .baselines import LQRPolicy, PassivePolicy, PathLQRPolicy, nominal_lqr
from .loading import PRETRAINED_DIR, load_policy
from .lqi import LQIPolicy
from .mpc import MPCPolicy
from .mpc_rt import RealTimeMPC

__all__ = [
    "BASELINES",
    "BALANCE_BASELINES",
    "make_baseline",
    "make_policy",
    "policy_name",
    "policy_task",
]

#: Baseline name -> its factory of an env.
_FACTORIES: dict[str, Callable[[Any], SB3Predict]] = {
    PassivePolicy.name: lambda env: PassivePolicy(),
    LQRPolicy.name: LQRPolicy.from_env,
    "lqr-nominal": nominal_lqr,
    LQIPolicy.name: LQIPolicy.from_env,
    PathLQRPolicy.name: PathLQRPolicy.from_env,
    "mpc": MPCPolicy.from_env,
    "mpc-rt": RealTimeMPC.from_env,
}

#: The baseline controllers, by the name the CLIs and reports use.
BASELINES = tuple(_FACTORIES)
#: Those for the balance tasks (every task but the path task, which has ``path-lqr``).
BALANCE_BASELINES = (PassivePolicy.name, LQRPolicy.name, "lqr-nominal")


def make_baseline(name: str, env: Any, **kw) -> SB3Predict:
    """The baseline ``name`` (one of ``BASELINES``) for the task of ``env``; ``kw``: keywords
    of its constructor (e.g. ``margin_backoff`` of ``mpc-rt``), for ``mpc``, ``mpc-rt`` and
    ``lqr``."""
    if not isinstance(name, str):
        raise TypeError(f"baseline name must be a string, got {type(name).__name__}")
    if name not in _FACTORIES:
        raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")
    cfg = getattr(getattr(env, "unwrapped", env), "cfg", None)
    observation = getattr(cfg, "observation", "state")
    if name != PassivePolicy.name and observation != "state":
        raise ValueError(
            f"baseline {name!r} reads the state (roll, roll rate, yaw rate), which a task "
            f"with observation={observation!r} does not observe: ride it on the same "
            "task with observation='state'"
        )
    if not kw:
        return _FACTORIES[name](env)
    if name not in ("mpc", "mpc-rt", "lqr", "lqi"):
        raise TypeError(f"baseline {name!r} takes no keywords, got {sorted(kw)}")
    try:
        return _FACTORIES[name](env, **kw)
    except TypeError as e:
        raise TypeError(f"baseline {name!r}: {e}") from None


def make_policy(spec: str, env, trust_pickle: bool = False):
    """``passive`` or ``lqr`` (for the task of ``env``), else the path of a trained policy
    (``trust_pickle``: see ``load_policy``)."""
    if spec in BASELINES:
        return make_baseline(spec, env)

    return load_policy(spec, trust_pickle=trust_pickle)


def policy_task(specs) -> str | None:
    """The task the first trained policy of ``specs`` was trained on (its run's
    ``meta.json`` ``env_id``), None if none says."""
    for spec in specs:
        if spec in BASELINES:
            continue

        p = Path(spec)
        meta = (p if p.is_dir() else p.parent) / META
        try:
            env_id = json.loads(meta.read_text()).get("env_id")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(env_id, str):
            return env_id
    return None


def policy_name(spec, policy, taken) -> str:
    """The name a report gives the policy ``spec``: the baseline's, a shipped policy's folder
    (relative to ``PRETRAINED_DIR``), else the policy's own; ``spec`` itself if ``taken``."""
    name = spec if spec in BASELINES else getattr(policy, "name", "trained")
    try:  # a shipped policy goes by its folder's name
        rel = Path(spec).resolve().relative_to(PRETRAINED_DIR.resolve())
        name = rel.as_posix()
    except (ValueError, OSError):
        pass
    return name if name not in taken else str(spec)
