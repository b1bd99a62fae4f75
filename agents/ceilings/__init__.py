"""What any controller could do: the optimal-control ceilings (IPOPT, cpa_gym.analysis)
on the recoverable roll (``roll``), on an evaluation's own starts (``states``) and on the path
courses (``paths``), and the MPC tuning studies (``mpc_tuning``, ``path_tuning``).

Imports from: the foundation, ``policies``, ``rollouts``."""
