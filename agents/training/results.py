"""What a finished training run reports: the final evaluation of the trained policy beside
the baselines on fresh seeds (balance tasks) or the path table (path task), whether it passed
a targets check, and the commands that load, evaluate and watch it."""

from __future__ import annotations

import math
import shlex
import sys

from cpa_gym import BicycleParameters
from cpa_gym.envs import PATH_ENV_ID
from cpa_gym.envs.courses import COURSE_NAMES

from .. import rundir
from ..evaluation.figures import success_plot
from ..evaluation.paths import PATH_SPEEDS, path_table
from ..evaluation.reports import describe_run, format_table, make_report, write_report
from ..policies.loading import load_policy
from ..policies.registry import BALANCE_BASELINES, make_baseline
from ..rollouts.episodes import evaluate
from ..rollouts.metrics import summarize
from ..rollouts.paths import evaluate_path
from ..tasks import make_env, steer_only_limit, task_info
from .plan import EVAL_KEEP_KEYS, FINAL_EVAL_SEED, POLICY_KEEP_KEYS, TrainPlan
from .solved import BEST_DIR, SOLVE_JSON, state_kwargs

__all__ = ["final_evaluation", "final_path_evaluation", "report_solve", "next_steps"]


PATH_EVAL_EPISODES = 10


def final_path_evaluation(plan: TrainPlan) -> dict:
    """The path task's final evaluation: the trained policy and ``path-lqr`` on the named courses at
    ``PATH_SPEEDS`` (``cpa_gym_agents.evaluation.paths``), fresh seeds; writes eval.json."""
    n = min(plan.eval_episodes, PATH_EVAL_EPISODES)
    seed = FINAL_EVAL_SEED + plan.seed
    kw = {k: v for k, v in plan.env_kwargs.items() if k in POLICY_KEEP_KEYS}
    policies = {
        plan.algo: load_policy(plan.out),
        "path-lqr": make_baseline("path-lqr", make_env(plan.env_id, kw)),
    }
    rows = {
        name: [
            evaluate_path(pol, c, v, n, seed, kw).summary()
            for c in COURSE_NAMES
            for v in PATH_SPEEDS
        ]
        for name, pol in policies.items()
    }
    print(
        f"\n{plan.env_id}: {n} episodes per course and speed, seeds {seed}.."
        f"{seed + n - 1}, +-3 deg starts"
    )
    print(path_table(rows))
    write_report(
        plan.out / rundir.EVAL_JSON,
        {"env_id": plan.env_id, "env_kwargs": kw, "seed": seed, "episodes": n, "summaries": rows},
    )
    return rows


def final_evaluation(plan: TrainPlan) -> dict:
    """The trained policy (loaded back from disk) and the baselines on the same fresh
    seeds; prints the table, writes eval.json and the plot. Returns the summaries."""
    out, n = plan.out, plan.eval_episodes
    kw = {k: v for k, v in plan.env_kwargs.items() if k in EVAL_KEEP_KEYS}
    probe = make_env(plan.env_id, kw)
    task = task_info(probe)
    seed = FINAL_EVAL_SEED + plan.seed
    policies = {plan.algo: load_policy(out)}
    # lqr-nominal is lqr unless the bicycle differs from the thesis's; with param_spread the
    # lqr row is the nominal design too (one gain schedule for every drawn bicycle).
    names = [
        b
        for b in BALANCE_BASELINES
        if b != "lqr-nominal" or task.bike.params != BicycleParameters.thesis()
    ]
    state = state_kwargs(kw)  # the baselines read the state
    policies.update({b: make_baseline(b, make_env(plan.env_id, state)) for b in names})
    reports = {
        name: evaluate(
            pol,
            n,
            seed,
            kw if name == plan.algo else state,
            env_id=plan.env_id,
            progress=plan.progress,
            desc=f"final evaluation: {name}",
        )
        for name, pol in policies.items()
    }
    summaries = {k: summarize(v) for k, v in reports.items()}
    dropped = sorted(set(plan.env_kwargs) - set(kw))
    print(
        f"\n{describe_run(plan.env_id, kw, task, n, seed, None, None)}"
        + (f" (the training keywords {', '.join(dropped)} not applied)" if dropped else "")
    )
    print(format_table(summaries))
    write_report(
        out / rundir.EVAL_JSON,
        make_report(
            reports,
            env_id=plan.env_id,
            env_kwargs=kw,
            seed=seed,
            episodes_per_speed=n,
            weave_speed=task.weave_speed,
        ),
    )
    lim = steer_only_limit(task)
    success_plot(
        reports,
        out / rundir.EVAL_PLOT,
        task.weave_speed,
        steer_only=lim if math.isfinite(lim) else None,
        title=plan.env_id,
    )
    return summaries


def report_solve(plan: TrainPlan, cb, meta: dict) -> None:
    """Say whether the run passed a check (and record it in meta.json)."""
    s = cb.solved_at
    meta["solved_at"] = (
        None if s is None else dict(steps=s["steps"], train_seconds=round(s["train_seconds"], 1))
    )
    rundir.write_meta(plan.out, meta)
    if s is not None:
        print(
            f"passed the targets' check at {s['steps']:,d} env steps "
            f"({s['train_seconds']:.0f} s of training, checks excluded): stopped there; "
            f"every check is in {plan.out / SOLVE_JSON}",
            flush=True,
        )
    elif cb.history:
        last, best = cb.history[-1], cb.best
        print(
            f"train.py: warning: no check passed within {plan.total_timesteps:,d} steps; "
            f"the last ({last['steps']:,d} steps) missed {len(last['why'])} cell(s): "
            f"{'; '.join(last['why'][:3])}. The check that missed fewest "
            f"({best['steps']:,d} steps, {len(best['why'])} cell(s)) kept its model in "
            f"{plan.out / BEST_DIR}; train more (--resume {plan.out} --timesteps N) or "
            f"another --seed",
            file=sys.stderr,
            flush=True,
        )
    else:
        print(
            f"train.py: warning: the run ended before its first check "
            f"({plan.solve_every:,d} steps): the targets were not checked",
            file=sys.stderr,
            flush=True,
        )


def next_steps(plan: TrainPlan) -> str:
    """The commands that load, evaluate and record a video of the run ``plan`` wrote."""
    out = shlex.quote(str(plan.out))
    return "\n".join(
        [
            "Next:",
            f'  load it:      python -c "from cpa_gym_agents import load_policy; '
            f"p = load_policy('{plan.out}'); print(p.predict([0.0] * p.obs_size)[0])\"",
            *(_path_steps(out) if plan.env_id == PATH_ENV_ID else _balance_steps(out)),
        ]
    )


def _balance_steps(out: str) -> list[str]:
    return [
        f"  evaluate it:  python -m cpa_gym_agents evaluate --policy {out} lqr --speeds "
        + " ".join(f"{v:g}" for v in (0.56, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88))
        + " --episodes 50",
        f"  watch it:     python -m cpa_gym_agents video --policy {out} --speed 0.8 --out videos/",
        f"  top view:     python -m cpa_gym_agents evaluate --policy {out} lqr --trajectories "
        f"trajectories.png",
    ]


def _path_steps(out: str) -> list[str]:
    return [
        f"  evaluate it:  python -m cpa_gym_agents evaluate --env CPABicyclePath-v0 --policy "
        f"{out} path-lqr --episodes 50",
        f"  top view:     python -m cpa_gym_agents evaluate --env CPABicyclePath-v0 --policy "
        f"{out} path-lqr --episodes 1 --figure courses.png",
    ]
