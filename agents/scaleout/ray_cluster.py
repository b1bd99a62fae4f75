"""Joining Ray, the one way agents/ does it (``cpa_gym_agents.scaleout.sweep`` and
``cpa_gym_agents.scaleout.rllib``)."""

from __future__ import annotations

import os

__all__ = ["init_ray"]


def init_ray(num_cpus: int | None = 2):
    """Connect to ``RAY_ADDRESS`` if set, else start a local Ray limited to ``num_cpus``."""
    import ray

    if ray.is_initialized():
        return
    env_vars = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if os.environ.get("RAY_ADDRESS"):
        ray.init(
            address=os.environ["RAY_ADDRESS"],
            runtime_env={"env_vars": env_vars},
            log_to_driver=False,
        )
    else:
        ray.init(
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": env_vars},
        )
