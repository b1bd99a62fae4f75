"""Evaluate policies on the CPA bicycle tasks and compare them.

    python -m cpa_gym_agents evaluate --policy passive|lqr|lqr-nominal|PATH [...] [--env ID] \
        [--params FILE.json] --episodes N --seed S [--speeds V1 V2 ...] [--max-roll DEG] \
        [--json OUT] [--plot PNG] [--strip PNG]
    python -m cpa_gym_agents evaluate --atlas OUT.png [--policy ...] [--episodes N] [--speeds ...] \
        [--rolls DEG ...]
    python -m cpa_gym_agents evaluate --compare A.json B.json ... [--plot PNG]

Two measures per episode, reported side by side: *survived* (the episode reached its time limit) and
*balanced* (the ``success`` of the reports: it survived, and over its last 2 s its RMS roll, mean
speed and RMS heading error were close to upright, the target speed and the commanded heading);
``cpa_gym_agents.rollouts.metrics`` defines them and says why. ``--max-roll`` sets the largest
*initial* roll (degrees; uniform within plus/minus it), not the capsize threshold.

This module is the command line; the work is done by ``rollouts.episodes`` (running
episodes), ``rollouts.metrics``, ``evaluation.reports``, ``evaluation.figures`` and
``evaluation.atlas``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from cpa_gym.envs import PATH_ENV_ID, REALISTIC_ENV_ID

from ..ceilings.states import print_ceiling
from ..cli import json_object, one_line
from ..policies.registry import make_policy, policy_name, policy_task
from ..rollouts.episodes import episode_jobs, evaluate, policy_env_kwargs
from ..rollouts.metrics import summarize
from ..rundir import atomic_write
from ..task_ids import EVALUATE_ENV_ID
from ..tasks import check_task, env_ids, make_env, task_info
from .atlas import ATLAS_ROLLS_DEG, ATLAS_SPEEDS, atlas, atlas_plot
from .figures import TRAJECTORY_SPEEDS, episode_strip, success_plot, trajectory_plot
from .reports import (
    describe_run,
    format_speed_table,
    format_table,
    make_report,
    read_report,
    write_report,
)

__all__ = ["main"]


def _add_policy_options(ap) -> None:
    """The policies, the task they ride and whether pickled ones may load."""
    ap.add_argument(
        "--policy",
        nargs="+",
        metavar="P",
        help="passive, lqr, or the path of a trained run / model file",
    )
    ap.add_argument(
        "--env",
        metavar="ID",
        help=f"task id ({', '.join(env_ids())}); default: the task the first "
        f"trained policy was trained on (its meta.json), else "
        f"{EVALUATE_ENV_ID}",
    )
    ap.add_argument(
        "--target-heading",
        type=float,
        metavar="DEG",
        help="commanded heading, degrees left of the heading at reset (tasks with "
        "a commanded heading: the -v1 tasks)",
    )
    ap.add_argument(
        "--trust-pickle",
        action="store_true",
        help="load SB3 .zip/.pkl policy files (pickles: loading one runs the code "
        "it holds; only for files from a source you trust)",
    )


def _add_episode_options(ap) -> None:
    """Which episodes: how many, their seeds, speeds and initial rolls."""
    ap.add_argument(
        "--trajectories",
        type=Path,
        metavar="PNG",
        help="top view (x, y) of one episode per policy at each of --speeds "
        f"(default {TRAJECTORY_SPEEDS} m/s)",
    )
    ap.add_argument(
        "--episodes",
        type=int,
        help="episodes (per target speed; per atlas cell); default 100, atlas 40",
    )
    ap.add_argument("--seed", type=int, default=10_000, help="episode k uses seed + k")
    ap.add_argument(
        "--seed-stride",
        type=int,
        metavar="N",
        help="atlas: seeds between the first episodes of consecutive speeds (default "
        "--episodes), e.g. a ceiling report's episodes per speed, so that fewer episodes per "
        "cell ride its first starts",
    )
    ap.add_argument("--speeds", type=float, nargs="+", metavar="V", help="target speeds, m/s")
    ap.add_argument(
        "--max-roll", type=float, metavar="DEG", help="largest initial roll perturbation, degrees"
    )
    ap.add_argument(
        "--rolls",
        type=float,
        nargs="+",
        metavar="DEG",
        help=f"atlas initial rolls, degrees (default {ATLAS_ROLLS_DEG})",
    )


def _add_bicycle_options(ap) -> None:
    """The environment keywords and the bicycle ridden."""
    ap.add_argument(
        "--env-kwargs",
        type=json_object,
        default={},
        metavar="JSON",
        help="JSON object of environment keywords",
    )
    ap.add_argument(
        "--params",
        type=Path,
        metavar="FILE.json",
        help="ride this bicycle (BicycleParameters.save_json's file) instead of "
        "the task's; lqr is designed for it, lqr-nominal is not",
    )


def _add_output_options(ap) -> None:
    """Reports, figures, comparisons and the atlas."""
    ap.add_argument("--json", type=Path, help="write per-episode results and summary here")
    ap.add_argument("--plot", type=Path, help="PNG of balanced/survival rate against speed")
    ap.add_argument("--strip", type=Path, help="PNG strip of frames of one episode")
    ap.add_argument("--compare", type=Path, nargs="+", help="report JSON files to plot together")
    ap.add_argument(
        "--atlas",
        type=Path,
        metavar="PNG",
        help="balanced-rate atlas over target speed x initial roll (+ JSON beside)",
    )
    ap.add_argument(
        "--ceiling",
        type=Path,
        nargs="+",
        metavar="FILE.json",
        help="reports of python -m cpa_gym_agents state-ceiling on these initial states "
        "(the one of this task and --max-roll is used; in the atlas, one per "
        "roll): the fraction recoverable beside each policy's rates (also "
        "with --compare); exit 1 if a policy ends upright where it is not",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents evaluate", description=__doc__.split("\n\n")[0]
    )
    _add_policy_options(ap)
    _add_episode_options(ap)
    _add_bicycle_options(ap)
    _add_output_options(ap)
    return ap


def _compare(ap, a) -> int:
    reports, weave, contexts = {}, None, []
    for f in a.compare:
        try:
            ctx, rs = read_report(f)
        except (OSError, ValueError, KeyError) as e:
            ap.error(f"--compare: {one_line(e)}")
        for name, episodes in rs.items():  # one policy's episodes may span files
            reports.setdefault(name, []).extend(episodes)
        weave = weave or ctx.get("weave_speed")
        contexts.append(dict(ctx, file=str(f)))
    if a.plot:
        success_plot(reports, a.plot, weave)
    print(format_table({k: summarize(v) for k, v in reports.items()}))
    if len({c.get("env_id") for c in contexts}) == 1:
        print(format_speed_table({k: summarize(v) for k, v in reports.items()}))
    if a.json:  # the merged report: the files' contexts under "sources"
        write_report(
            a.json,
            make_report(
                reports,
                env_id=ctx.get("env_id"),
                env_kwargs=ctx.get("env_kwargs"),
                weave_speed=weave,
                sources=contexts,
            ),
        )
    return _ceiling(a, reports, ctx.get("env_id"), ctx.get("env_kwargs") or {})


def _ceiling(a, reports, env_id=None, env_kwargs=None) -> int:
    if not a.ceiling:
        return 0
    kw = env_kwargs or {}
    return print_ceiling(a.ceiling, reports, env_id, kw.get("init_roll"), kw.get("friction"))


def _env_kwargs(ap, a) -> dict:
    """--env-kwargs with the bicycle of --params."""
    kw = dict(a.env_kwargs)
    if a.params is not None:
        if "params" in kw:
            ap.error("--params: the bicycle is also set in --env-kwargs; give it once")
        from cpa_gym import BicycleParameters

        try:
            kw["params"] = BicycleParameters.load_json(a.params)
        except (OSError, ValueError, TypeError, KeyError) as e:
            ap.error(f"--params: {a.params}: {one_line(e)}")
    return kw


def _policy_specs(a, kw) -> list[str]:
    """--policy, or for an atlas without it the shipped policies and the baselines."""
    specs = list(a.policy or [])
    if a.atlas is not None and not specs:
        from ..policies.loading import shipped_policies
        from ..policies.registry import BALANCE_BASELINES

        # lqr-nominal is lqr on the nominal bicycle: listed only for another bicycle. The
        # atlas is of the balance tasks without disturbances: the path and realistic
        # policies are not in it.
        other = (PATH_ENV_ID, REALISTIC_ENV_ID)
        specs = [
            str(p) for p in shipped_policies().values() if policy_task([str(p)]) not in other
        ] + [b for b in BALANCE_BASELINES if b != "lqr-nominal" or "params" in kw]
    return specs


def _heading_options(ap, a, probe) -> dict | None:
    """The reset options of --target-heading (None without it)."""
    if a.target_heading is None:
        return None
    if not math.isfinite(a.target_heading):
        ap.error(f"--target-heading must be a finite number of degrees, got {a.target_heading}")
    if not task_info(probe).heading_task:
        ap.error(
            f"--target-heading: {a.env} has no commanded heading (use a -v1 task, "
            f'or --env-kwargs \'{{"heading_command": "hold"}}\')'
        )
    # The heading at reset is 0 (the env starts every episode at x = y = theta = 0).
    return {"target_heading": math.radians(a.target_heading)}


def _apply_max_roll(ap, a, kw, probe):
    """``kw`` with --max-roll's init_roll, and the task built from it."""
    if a.max_roll is None:
        return probe
    if not math.isfinite(a.max_roll) or a.max_roll < 0:
        ap.error(f"--max-roll must be a non-negative number of degrees, got {a.max_roll}")
    kw["init_roll"] = math.radians(a.max_roll)
    return check_task(
        ap, a.env, kw, f"--max-roll {a.max_roll:g} degrees (init_roll {kw['init_roll']:.4g} rad)"
    )


def _check_speeds_and_rolls(ap, a, kw, probe) -> None:
    lo, hi = task_info(probe).target_speeds
    for v in a.speeds or ():
        try:
            episode_jobs(1, 0, [v])
            probe.reset(seed=0, options={"target_speed": v})
        except (TypeError, ValueError) as e:
            ap.error(f"--speeds: {v:g} m/s: {one_line(e)}")
        if not lo - 5e-3 <= v <= hi + 5e-3:  # the grids round the range's ends to 0.01
            print(
                f"warning: --speeds {v:g} m/s lies outside {a.env}'s target range "
                f"[{lo:.3f}, {hi:.3f}] m/s; evaluated anyway",
                file=sys.stderr,
            )
    for r in a.rolls or ():
        try:
            make_env(a.env, {**kw, "init_roll": math.radians(r)}).close()
        except (TypeError, ValueError, OverflowError) as e:
            ap.error(f"--rolls: {r:g} degrees (init_roll {math.radians(r):.4g} rad): {one_line(e)}")


def _load_policies(ap, a, specs, kw, probe) -> dict:
    policies = {}
    for spec in specs:
        try:
            pol = make_policy(spec, probe, trust_pickle=a.trust_pickle)
        except (OSError, ValueError, TypeError) as e:
            ap.error(f"--policy {spec}: {one_line(e)}")
        try:
            check_task(ap, a.env, policy_env_kwargs(pol, kw)).close()
        except ValueError as e:
            ap.error(f"--policy {spec}: {one_line(e)}")
        policies[policy_name(spec, pol, policies)] = pol
    return policies


def _run_atlas(a, policies, kw, options, progress) -> int:
    ceilings = ()
    if a.ceiling:
        from ..ceilings.states import load_reports

        ceilings = load_reports(a.ceiling)
    data = atlas(
        policies,
        a.episodes or 40,
        a.seed,
        a.speeds or ATLAS_SPEEDS,
        a.rolls or ATLAS_ROLLS_DEG,
        a.env,
        kw,
        progress=progress,
        options=options,
        ceilings=ceilings,
        seed_stride=a.seed_stride,
    )
    a.atlas.parent.mkdir(parents=True, exist_ok=True)
    atlas_plot(data, a.atlas)
    jpath = a.atlas.with_suffix(".json")

    atomic_write(jpath, lambda p: p.write_text(json.dumps(data, indent=1)))

    def fmt(x):
        return "   -" if x is None else f"{x:4.0%}"

    if "ceiling" in data:
        print(f"ceiling: recoverable fraction per target speed {data['speeds']} m/s")
        for roll, row in zip(data["rolls_deg"], data["ceiling"]["recoverable"], strict=False):
            print(f"  ±{roll:g}°: " + " ".join(fmt(x) for x in row))
    for name, rows in data["policies"].items():
        print(f"{name}: balanced (upright) rate per target speed {data['speeds']} m/s")
        for roll, s, u in zip(data["rolls_deg"], rows["success"], rows["upright"], strict=False):
            print(
                f"  ±{roll:g}°: "
                + " ".join(f"{x:4.0%}({y:.0%})" for x, y in zip(s, u, strict=False))
            )
    print(f"wrote {a.atlas} and {jpath}")
    above = data.get("ceiling", {}).get("above", [])
    for name, seed, v, roll in above:
        print(
            f"ABOVE THE CEILING: {name} ends upright from seed {seed} at {v:g} m/s, "
            f"±{roll:g}°, which its report calls unrecoverable",
            file=sys.stderr,
        )
    return 1 if above else 0


def _run_evaluation(a, policies, kw, options, task, progress) -> int:
    episodes = a.episodes or 100
    init_roll = _init_roll(a.env, kw) if a.ceiling else None
    print(describe_run(a.env, kw, task, episodes, a.seed, a.speeds, options))
    reports = {
        name: evaluate(
            pol,
            episodes,
            a.seed,
            kw,
            a.speeds,
            env_id=a.env,
            progress=progress,
            desc=name,
            options=options,
        )
        for name, pol in policies.items()
    }
    summaries = {k: summarize(v) for k, v in reports.items()}
    print(format_table(summaries))
    if a.speeds:
        print(format_speed_table(summaries))
    for name, pol in policies.items():  # controllers that count their solver time
        if getattr(pol, "solves", 0):
            print(
                f"{name}: {pol.solves} solves, {1e3 * pol.seconds / pol.solves:.0f} ms per "
                f"solve (one per control step), {pol.failures} unfinished"
            )
    if a.json:
        if a.params is not None:  # the file's name and its values, not the object
            kw = {**kw, "params": {"file": str(a.params), **kw["params"].to_dict()}}
        write_report(
            a.json,
            make_report(
                reports,
                env_id=a.env,
                env_kwargs=kw,
                seed=a.seed,
                episodes_per_speed=episodes,
                speeds=a.speeds,
                weave_speed=task.weave_speed,
                options=options or {},
            ),
        )
    if a.plot:
        success_plot(reports, a.plot, task.weave_speed, title=a.env)
    if a.strip:
        episode_strip(next(iter(policies.values())), a.strip, a.seed, kw, env_id=a.env)
    return _ceiling(a, reports, a.env, {**kw, "init_roll": init_roll})


def _init_roll(env_id, kw) -> float:
    env = make_env(env_id, kw)
    roll = float(env.unwrapped.cfg.init_roll)
    env.close()
    return roll


def _path_task_requested(args) -> bool:
    """Whether a command line asks for the path task: ``--env CPABicyclePath-v0``, or no
    ``--env`` and a first trained policy that was trained on it."""
    if "--env" in args[:-1]:
        return args[args.index("--env") + 1] == PATH_ENV_ID
    if "--policy" not in args:
        return False
    specs = []
    for x in args[args.index("--policy") + 1 :]:
        if x.startswith("--"):
            break
        specs.append(x)
    return policy_task(specs) == PATH_ENV_ID


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    args = sys.argv[1:] if argv is None else list(argv)
    if _path_task_requested(args):  # its own measures and flags (--course)
        from .paths import main as path_main

        return path_main(args)
    ap = _parser()
    a = ap.parse_args(argv)
    if a.compare:
        return _compare(ap, a)
    if a.episodes is not None and a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.atlas is None and not a.policy:
        ap.error("--policy is required (or use --atlas or --compare)")
    if a.seed_stride is not None and a.atlas is None:
        ap.error("--seed-stride is an option of --atlas")
    if a.seed_stride is not None and a.seed_stride < (a.episodes or 40):
        ap.error(f"--seed-stride must be >= the episodes per cell, got {a.seed_stride}")
    kw = _env_kwargs(ap, a)
    specs = _policy_specs(a, kw)
    if a.env is None:
        a.env = policy_task(specs) or EVALUATE_ENV_ID
    probe = check_task(ap, a.env, kw)
    options = _heading_options(ap, a, probe)
    probe = _apply_max_roll(ap, a, kw, probe)
    _check_speeds_and_rolls(ap, a, kw, probe)
    policies = _load_policies(ap, a, specs, kw, probe)
    task = task_info(probe)
    progress = not a.no_progress
    if a.atlas is not None:
        return _run_atlas(a, policies, kw, options, progress)
    if a.trajectories is not None:
        trajectory_plot(
            policies,
            a.trajectories,
            a.speeds or TRAJECTORY_SPEEDS,
            a.seed,
            env_id=a.env,
            env_kwargs=kw,
            options=options,
        )
        print(f"wrote {a.trajectories}")
        if not (a.json or a.plot or a.strip or a.episodes):
            return 0
    return _run_evaluation(a, policies, kw, options, task, progress)


if __name__ == "__main__":
    sys.exit(main())
