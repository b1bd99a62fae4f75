"""Train a Stable-Baselines3 agent to balance the CPA bicycle: ``python train.py --help``.

The logic lives in ``agents/train.py`` so that it is part of the installed package
(``cpa_gym_agents.train``, console script ``cpa-gym-train``); this file keeps the
repository's ``python train.py`` working.
"""

import sys

from agents.train import main

if __name__ == "__main__":
    sys.exit(main())
