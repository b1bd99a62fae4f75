"""Acting: the policies a task can be ridden with. Trained policies in the safe format
(``loading``), the baselines (``baselines``: passive, LQR, path LQR; ``mpc``), the
left-right symmetric network (``mirror``), and the tools that write policy files
(``export``, ``symmetrize``).

Imports from: the package root's foundation (task ids, tasks, run directories)."""

from .loading import PRETRAINED_DIR, PickleRefusedError, load_policy, shipped_policies

__all__ = ["load_policy", "shipped_policies", "PRETRAINED_DIR", "PickleRefusedError"]
