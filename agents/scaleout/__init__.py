"""Scaling out: Ray Tune sweeps (``sweep``), RLlib PPO (``rllib``) and the local Ray
cluster they share (``ray_cluster``). Ray is an optional dependency (the ``ray`` extra): it
is imported inside the functions that use it.

Imports from every room below it."""
