"""``python train.py`` (console script ``cpa-gym-train``, ``python -m cpa_gym_agents train``):
says what it is about to do, then trains (``training.train``).

Only the command line's first line is printed from here: ``training.train`` is imported
inside ``main`` because it loads numba, PyTorch and the model, which takes seconds (and the
first run on a machine compiles for minutes); the user sees at once what is happening.
"""

from __future__ import annotations

import sys

from ..cli import prog
from ..task_ids import TRAIN_ENV_ID

__all__ = ["main"]


def _announce(argv) -> None:
    """The first line, before anything slow: what is about to happen."""
    args = sys.argv[1:] if argv is None else list(argv)
    env = next((args[i + 1] for i, x in enumerate(args[:-1]) if x == "--env"), TRAIN_ENV_ID)
    print(
        f"{prog('python train.py')}: training on {env}; checking the command line and loading "
        f"the model (the first run on a machine compiles it: about a minute and a quarter on 2 "
        f"cores, then cached)",
        flush=True,
    )


def main(argv=None) -> int:
    """The command line (``training.train``'s docstring); returns the exit status."""
    _announce(argv)
    from .train import run  # the heavy part: after the first line (module docstring)

    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
