"""Command line of the analyses: ``python -m cpa_gym.analysis COMMAND``, one of stability,
turns, passive, figures, population, recoverable, pushes, balance.

Prints tables and writes CSV, JSON (and PNG for ``figures``, ``stability``, ``population``,
``recoverable`` and ``pushes``) into ``--out`` (``recoverable``, ``pushes``: beside
``--json`` if given).

This module is the parser and ``main``; the subcommands are ``cpa_gym.analysis.commands``
(``pushes``: ``cpa_gym.analysis.pushes``; ``balance``: ``cpa_gym.analysis.balance``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .commands import COMMANDS as _COMMANDS
from .commands import UsageError


def _pushes(bike, out, args):
    from .pushes import cmd_pushes

    return cmd_pushes(bike, out, args)


def _balance(bike, out, args):
    from .balance import cmd_balance

    return cmd_balance(bike, out, args)


COMMANDS = {**_COMMANDS, "pushes": _pushes, "balance": _balance}


def _range(s):
    try:
        a, b = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI, got {s!r}") from None
    if not (0 <= a < b):
        raise argparse.ArgumentTypeError(f"need 0 <= LO < HI, got {s!r}")
    return a, b


def _positive(typ):
    def f(s):
        try:
            v = typ(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {s!r}")
        return v

    return f


def _non_negative_int(s):
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be zero or positive, got {s!r}")
    return v


def _spread(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {s!r}")
    return v


def _fields(s):
    from ..params import BicycleParameters

    names = tuple(n.strip() for n in s.split(",") if n.strip())
    known = [n for n, _ in BicycleParameters.SAMPLE_LAYOUT]
    unknown = [n for n in names if n not in known]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown field(s) {', '.join(unknown) or s!r}; known: {', '.join(known)}"
        )
    return names


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m cpa_gym.analysis``."""
    p = argparse.ArgumentParser(
        prog="python -m cpa_gym.analysis", description="Stability analysis of the CPA bicycle."
    )
    p.add_argument(
        "command",
        choices=sorted(COMMANDS),
        help="stability: eigenvalues, self-stable range, controllability, LQR; "
        "turns: steady turns over speed; passive: zero-torque Monte Carlo; "
        "figures: all of them plus the chapter-5 runs, as PNG; "
        "population: weave, capsize and steer-only speeds of random "
        "bicycles; recoverable: largest initial roll from which IPOPT "
        "finds a recovery within the env's limits (needs casadi); pushes: largest "
        "lateral push from upright running that some torque history survives; balance: "
        "which episodes of a pushed task any controller could end balanced",
    )
    p.add_argument("--params", metavar="FILE", help="BicycleParameters JSON (default: thesis)")
    p.add_argument("--steer-axis", choices=("consistent", "appendix"), default="consistent")
    p.add_argument("--out", default="out/analysis", help="output directory (default %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _stability_arguments(p)
    _turns_arguments(p)
    _passive_arguments(p)
    _population_arguments(p)
    _recoverable_arguments(p)
    _push_arguments(p)
    _balance_arguments(p)
    return p


def _stability_arguments(p: argparse.ArgumentParser):
    """The stability options of ``build_parser``."""
    g = p.add_argument_group("stability")
    g.add_argument(
        "--chi-max",
        type=_positive(float),
        default=150.0,
        help="top of the eigenvalue sweep, rad/s (default %(default)s)",
    )
    g.add_argument("--n-speeds", type=_positive(int), default=601)
    g.add_argument(
        "--torque-bound",
        type=_positive(float),
        default=1.0,
        help="steer torque bound of the balancing limit, N m (default %(default)s)",
    )


def _turns_arguments(p: argparse.ArgumentParser):
    """The turns options of ``build_parser``."""
    g = p.add_argument_group("turns")
    g.add_argument(
        "--turn-start",
        type=_positive(float),
        default=65.0,
        help="speed where continuation starts from the guess (0.5, 0.5)",
    )
    g.add_argument("--turn-range", type=_range, default=(20.0, 100.0), metavar="LO,HI")
    g.add_argument("--turn-step", type=_positive(float), default=0.5)


def _passive_arguments(p: argparse.ArgumentParser):
    """The passive options of ``build_parser``."""
    g = p.add_argument_group("passive")
    g.add_argument("--passive-range", type=_range, default=(40.0, 120.0), metavar="LO,HI")
    g.add_argument("--passive-step", type=_positive(float), default=2.5)
    g.add_argument("--runs", type=_positive(int), default=200, help="runs per speed")
    g.add_argument(
        "--roll", type=_positive(float), default=2.0, help="max |alpha0| of the perturbations, deg"
    )
    g.add_argument(
        "--steer", type=_positive(float), default=2.0, help="max |psi0| of the perturbations, deg"
    )
    g.add_argument("--t-end", type=_positive(float), default=10.0, help="run length, s")
    g.add_argument("--seed", type=int, default=0, help="random seed (passive, population)")


def _population_arguments(p: argparse.ArgumentParser):
    """The population options of ``build_parser``."""
    g = p.add_argument_group("population")
    g.add_argument(
        "--spread",
        type=_spread,
        default=0.2,
        help="relative spread of every sampled field, in [0, 1) (default "
        "%(default)s); --params gives the base bicycle",
    )
    g.add_argument(
        "-n",
        "--bicycles",
        dest="n",
        type=_positive(int),
        default=200,
        help="number of bicycles (default %(default)s)",
    )
    g.add_argument(
        "--fields",
        type=_fields,
        default=None,
        metavar="F1,F2,...",
        help="fields to sample (default: BicycleParameters.SAMPLE_FIELDS)",
    )


def _recoverable_arguments(p: argparse.ArgumentParser):
    """The recoverable options of ``build_parser``."""
    g = p.add_argument_group("recoverable")
    g.add_argument(
        "--speeds",
        type=_positive(float),
        nargs="+",
        metavar="V",
        default=[0.56, 0.8, 1.2, 1.8, 2.45],
        help="target speeds, m/s",
    )
    g.add_argument(
        "--horizon",
        type=_positive(float),
        default=3.0,
        help="seconds to reach upright straight running (default %(default)s)",
    )
    g.add_argument(
        "--roll-tol",
        type=_positive(float),
        default=0.5,
        help="bisection tolerance on the initial roll, deg (default %(default)s)",
    )
    g.add_argument(
        "--friction",
        type=_positive(float),
        metavar="MU",
        help="the road's friction coefficient: the ground forces of every integrator stage "
        "within both friction cones, normal forces positive (default: infinite)",
    )
    g.add_argument(
        "--json", metavar="OUT", help="JSON report (default OUT/recoverable.json, OUT/pushes.json)"
    )


def _push_arguments(p: argparse.ArgumentParser):
    g = p.add_argument_group("pushes (also --speeds, --horizon, --friction, --json)")
    g.add_argument(
        "--duration",
        type=_positive(float),
        default=0.1,
        help="the push's duration, s, a whole number of control steps (default %(default)s)",
    )
    g.add_argument(
        "--force-tol",
        type=_positive(float),
        default=1.0,
        help="bisection tolerance on the force, N (default %(default)s)",
    )
    g.add_argument(
        "--action-delay",
        type=_non_negative_int,
        default=0,
        metavar="K",
        help="whole control steps between a command and its torque (the task keyword): the "
        "first K steps act with zero torque (default %(default)s)",
    )
    g.add_argument(
        "--actuator-tau",
        type=_positive(float),
        default=None,
        metavar="S",
        help="the torques' first-order lag, s (the task keyword; default none)",
    )
    g.add_argument(
        "--torque-rate-limit",
        type=_positive(float),
        default=None,
        metavar="R",
        help="N m/s, with --actuator-tau: kept from acting, so the force found is a lower "
        "bound on the ceiling with it (default none)",
    )


def _balance_arguments(p: argparse.ArgumentParser):
    g = p.add_argument_group("balance (also --speeds, --seed, --json)")
    g.add_argument(
        "--env",
        default="CPABicycleRealistic-v1",
        metavar="ID",
        help="the pushed task whose episodes are decided (default %(default)s)",
    )
    g.add_argument(
        "--episodes",
        type=_positive(int),
        default=100,
        help="episodes per speed, seeds as cpa_gym_agents evaluate --seed S runs them "
        "(default %(default)s)",
    )
    g.add_argument(
        "--span",
        type=_positive(float),
        default=5.0,
        metavar="S",
        help="the pushes of the last S seconds are decided, earlier ones taken as absorbed "
        "(default %(default)s)",
    )
    g.add_argument(
        "--reaction",
        type=_non_negative_int,
        default=0,
        metavar="K",
        help="control steps after a push's onset before the controller may answer it (a "
        "controller that must notice the push first; default %(default)s: at once)",
    )


def main(argv=None) -> int:
    """The command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from ..model.bicycle import CPABicycle
    from ..params import BicycleParameters

    params = None
    if args.params is not None:
        path = Path(args.params)
        if not path.is_file():
            parser.error(f"--params: no such file: {args.params}")
        try:
            params = BicycleParameters.load_json(path)
        except Exception as e:  # noqa: BLE001 -- report any parse/validation error cleanly
            parser.error(f"--params: cannot load {args.params}: {e}")
    bike = CPABicycle(params, steer_axis=args.steer_axis)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        parser.error(f"--out: cannot create {args.out}: {e}")
    print(f"CPA bicycle, {args.steer_axis} steering axis; output in {out}\n")
    try:
        COMMANDS[args.command](bike, out, args)
    except UsageError as e:
        parser.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
