"""Train a Stable-Baselines3 agent to balance the CPA bicycle: ``python train.py --help``.

The logic lives in the installed package (``cpa_gym_agents.training``: console script
``cpa-gym-train``, ``python -m cpa_gym_agents train``); this file is the repository's
``python train.py``.
"""

import sys

from cpa_gym_agents.training.main import main

if __name__ == "__main__":
    sys.exit(main())
