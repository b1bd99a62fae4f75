"""Agents for the CPA bicycle tasks: SB3 training (``train``), baselines, evaluation.

In the repository this package is ``agents``; installed (``pip install .``) it is
``cpa_gym_agents``, so that it never takes the generic top-level name. One-liner to load the
shipped policy::

    from agents import load_policy; policy = load_policy("agents/pretrained/ppo")
    # installed: from cpa_gym_agents import load_policy, PRETRAINED_DIR
    #            policy = load_policy(PRETRAINED_DIR / "ppo")
"""

from .policies import PRETRAINED_DIR, load_policy, shipped_policies

__all__ = ["load_policy", "shipped_policies", "PRETRAINED_DIR"]
