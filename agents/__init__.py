"""Agents for CPABicycle-v0: SB3 training (train.py), baselines and evaluation.

One-liner to load the shipped policy::

    from agents import load_policy; policy = load_policy("agents/pretrained/ppo")
"""

from .policies import load_policy

__all__ = ["load_policy"]
