"""Evaluating policies: the ``evaluate`` command, its reports and figures, the atlas of
rates over speed and initial roll, the path tables (``paths``) and videos.

Imports from: the foundation, ``policies``, ``rollouts``, ``ceilings``."""
