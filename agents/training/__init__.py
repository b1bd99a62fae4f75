"""Training: the SB3 training script (``train``), the check that a run has solved its
task (``solved``), warm starts from shipped weights and the training callbacks.

Imports from: the foundation, ``policies``, ``rollouts``, ``ceilings``, ``evaluation``."""
