"""Agents for the CPA bicycle tasks: SB3 training (``train``), baselines, evaluation.

In the repository this package is ``agents``; installed (``pip install .``) it is
``cpa_gym_agents``, so that it never takes the generic top-level name. One-liner to load the
shipped policy::

    from agents import load_policy; policy = load_policy("agents/pretrained/ppo")
    # installed: from cpa_gym_agents import load_policy, PRETRAINED_DIR
    #            policy = load_policy(PRETRAINED_DIR / "ppo")

The shipped policies are in a format that cannot run code (JSON + numpy arrays);
SB3's own .zip/.pkl files are pickles and load only with ``trust_pickle=True``
(``agents.policies``; ``python -m agents.export`` converts them).
"""

from .policies import PRETRAINED_DIR, PickleRefusedError, load_policy, shipped_policies

__all__ = ["load_policy", "shipped_policies", "PRETRAINED_DIR", "PickleRefusedError"]
