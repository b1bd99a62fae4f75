"""``python -m cpa_gym_agents COMMAND [ARGS ...]``: one entry point for every command of the
agents package (as rl_zoo3's), with ``--help`` on each command.

The command's module is imported only when it runs: importing every room up front would
load PyTorch, Stable-Baselines3, CasADi and Ray (optional, heavy dependencies) to print a
list of names."""

from __future__ import annotations

import importlib
import sys

__all__ = ["COMMANDS", "main"]

#: Command name -> (module, one-line summary), grouped by room.
COMMANDS = {
    "train": ("training.main", "train a policy with SB3 (the main job: python train.py)"),
    "distill": ("training.distill", "behaviour cloning and DAgger from a teacher (mpc-rt)"),
    "evaluate": ("evaluation.evaluate", "evaluate and compare policies on a task"),
    "path-eval": ("evaluation.paths", "the path task's tables and figure"),
    "video": ("evaluation.video", "record a video of a policy"),
    "dataset": ("rollouts.dataset", "a teacher's episodes as a Minari dataset"),
    "friction": ("evaluation.friction", "what the road must supply, and rates on real roads"),
    "robustness": ("evaluation.robustness", "balanced rates under delay, lag, noise, bias"),
    "single-pushes": ("evaluation.single_pushes", "the largest single push each survives"),
    "export": ("policies.export", "convert an SB3 model into the safe policy format"),
    "symmetrize": ("policies.symmetrize", "a left-right symmetric copy of a safe policy"),
    "ceiling": ("ceilings.roll", "the largest recoverable initial roll against a policy's"),
    "state-ceiling": ("ceilings.states", "the ceiling on an evaluation's own starts"),
    "path-ceiling": ("ceilings.paths", "the optimal-control ceiling on the path courses"),
    "mpc-tuning": ("ceilings.mpc_tuning", "tune the MPC's weights"),
    "path-tuning": ("ceilings.path_tuning", "tune the path LQR's lookahead"),
    "seeds": ("selection.seeds", "train recipes over seeds and report their time to solve"),
    "distill-report": ("selection.distill_report", "distilled policies against the ceiling"),
    "search": ("selection.search", "Optuna search over a recipe's hyperparameters"),
    "heldout": ("selection.heldout", "ride policies on the held-out bicycles"),
    "checkpoints": ("selection.checkpoints", "keep the best of a run's late checkpoints"),
    "weight-average": ("selection.averaging", "average a run's checkpoint weights"),
    "sweep": ("scaleout.sweep", "a Ray Tune sweep of training runs"),
    "rllib-ppo": ("scaleout.rllib", "train PPO with RLlib on the native vector env"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [
        "usage: python -m cpa_gym_agents COMMAND [ARGS ...]   (COMMAND --help for its own)",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {summary}" for name, (_, summary) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run ``COMMAND`` with the rest of ``argv``; returns its exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        close = [c for c in COMMANDS if c.replace("-", "_") == name.replace("-", "_")]
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(
            f"{_usage()}\n\npython -m cpa_gym_agents: error: unknown command {name!r}{hint}",
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(f"{__package__ or 'cpa_gym_agents'}.{COMMANDS[name][0]}")
    return module.main(rest) or 0


if __name__ == "__main__":
    sys.exit(main())
