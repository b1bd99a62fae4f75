"""Agents for the CPA bicycle tasks: trained policies, baselines, evaluation, training and the
optimal-control ceilings, installed as ``cpa_gym_agents``.

The public face::

    from cpa_gym_agents import load_policy, make_baseline, PRETRAINED_DIR
    policy = load_policy(PRETRAINED_DIR / "full-range")    # a shipped policy (safe format)
    lqr = make_baseline("lqr", env)                        # a baseline for env's task

Every command runs as ``python -m cpa_gym_agents COMMAND`` (``--help`` lists them). The
package is in rooms, each importing only from the rooms below it: ``policies`` (acting),
``rollouts`` (running episodes), ``ceilings`` (optimal control), ``evaluation``,
``training``, ``selection`` (choosing what ships) and ``scaleout`` (Ray); the root's own
modules (task ids, provenance, task helpers, run directories, command-line helpers) are the
foundation.

The shipped policies are in a format that cannot run code (JSON + numpy arrays); SB3's own
.zip/.pkl files are pickles and load only with ``trust_pickle=True``
(``python -m cpa_gym_agents export`` converts them).
"""

import importlib

from .provenance import cpu_model, versions
from .task_ids import CEILING_ENV_ID, EVALUATE_ENV_ID, HELDOUT_ENV_ID, SCALEOUT_ENV_ID, TRAIN_ENV_ID

#: The public names that need the model (numba), loaded on first use: every command imports
#: this package first, and ``python train.py`` says what it is about to do before the
#: seconds of loading numba and the model (PEP 562 module ``__getattr__``).
_LAZY = {
    "load_policy": "policies.loading",
    "shipped_policies": "policies.loading",
    "PRETRAINED_DIR": "policies.loading",
    "PickleRefusedError": "policies.loading",
    "make_baseline": "policies.registry",
    "BASELINES": "policies.registry",
}

__all__ = [
    "load_policy",
    "make_baseline",
    "shipped_policies",
    "PRETRAINED_DIR",
    "PickleRefusedError",
    "BASELINES",
    "cpu_model",
    "versions",
    "EVALUATE_ENV_ID",
    "TRAIN_ENV_ID",
    "CEILING_ENV_ID",
    "HELDOUT_ENV_ID",
    "SCALEOUT_ENV_ID",
]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
