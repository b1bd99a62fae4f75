"""Training recipes judged over seeds by their time to solve.

    python -m cpa_gym_agents seeds agents/configs/recipes/full_range.yaml --seeds 5
    python -m cpa_gym_agents seeds CONFIG --seeds 5 --recipes fast --jobs 2 --out runs/seeds/mine

Each (recipe, seed) is one ``cpa_gym_agents.training.train`` run (the code path of ``python
train.py``, its run directory ``OUT/<recipe>-seed<S>``) with a
``cpa_gym_agents.training.solved.SolveCallback``: every ``check.every`` env steps the policy is
checked against the task's targets on ``check.episodes`` episodes per grid speed, and the run stops
at the first check it passes (its *steps to solve*, and the wall-clock of training until then,
checks excluded), or at the budget ``timesteps`` (not solved). The policy it ends with is then
confirmed on ``confirm.episodes`` episodes per speed on seeds neither training nor the checks used:
the
*final rates* (lowest over grid speeds, from +-3 and +-20 deg; the LQR's beside them).

The report, per recipe: each seed's steps to solve, seconds and final rates, and the interquartile
mean (IQM) over seeds of steps and seconds with a 95 % bootstrap interval (the statistics of Agarwal
et al. 2021, "Deep RL at the edge of the statistical precipice", as ``rliable`` computes them for
one task: the IQM is ``scipy.stats.trim_mean(x, 0.25)``, the interval the percentile bootstrap over
seeds; ``rliable`` 1.2.0 itself needs ``arch < 8``, and arch 7.2.0 fails to import beside the pandas
3.1.2 the ``ray`` extra pins). An unsolved seed counts as the budget: the IQM is then a lower bound,
and the report says how many seeds solved.

The YAML::

    env: CPABicycleFullRange-v1        # the task the targets are checked on (registered)
    train_env_kwargs: {...}            # train.py --env-kwargs (a training variant)
    timesteps: 1000000                 # budget per run
    check: {every: 100000, episodes: 20}   # turn_deg: 45 adds the turning target
    confirm: {episodes: 50}
    recipes:                           # name -> train.py --n-envs and --hyperparams
      today: {n_envs: 16, hyperparams: {n_steps: 256, batch_size: 1024, n_epochs: 10}}
      # init_from: a fine-tuning recipe (train.py --init-from), from a trained policy
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import yaml
from scipy import stats

from ..task_ids import TRAIN_ENV_ID
from ..training.solved import CHECK_SEED, SolveCallback, SolveCheck, judged_turns, live_policy
from ..training.train import parse_args, train

__all__ = ["load_config", "run_one", "iqm_interval", "report", "main"]

RESULT_JSON = "seed_result.json"
CONFIRM_SEED = 7_000_000
_KEYS = {"env", "train_env_kwargs", "timesteps", "check", "confirm", "recipes", "name"}
RECIPE_KEYS = {"n_envs", "hyperparams", "torch_threads", "init_from"}


def load_config(path) -> dict:
    """The recipes YAML file ``path``, checked (see the module's docstring)."""
    d = yaml.safe_load(Path(path).read_text())
    if not isinstance(d, dict) or not isinstance(d.get("recipes"), dict) or not d["recipes"]:
        raise ValueError(f"{path}: needs a mapping 'recipes' of name -> recipe")
    unknown = set(d) - _KEYS
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(_KEYS)}")
    d.setdefault("env", TRAIN_ENV_ID)
    d.setdefault("train_env_kwargs", {})
    d.setdefault("timesteps", 1_000_000)
    d["check"] = {"every": 100_000, "episodes": 20, **(d.get("check") or {})}
    d["confirm"] = {"episodes": 50, **(d.get("confirm") or {})}
    d.setdefault("name", Path(path).stem)
    for name, r in d["recipes"].items():
        if not isinstance(r, dict) or set(r) - RECIPE_KEYS:
            raise ValueError(
                f"{path}: recipe {name!r} must be a mapping with "
                f"{', '.join(sorted(RECIPE_KEYS))} only"
            )
    return d


def _train_argv(cfg: dict, recipe: dict, seed: int, out: Path) -> list[str]:
    argv = [
        "--env",
        cfg["env"],
        "--seed",
        str(seed),
        "--timesteps",
        str(cfg["timesteps"]),
        "--out",
        str(out),
        "--overwrite",
        "--no-progress",
        "--eval-episodes",
        "0",
        "--checkpoint-every",
        str(max(int(cfg["timesteps"]), 1)),
        "--solve-every",
        "0",
    ]  # run_one adds its own check, with the YAML's settings
    if cfg["train_env_kwargs"]:
        argv += ["--env-kwargs", json.dumps(cfg["train_env_kwargs"])]
    if "n_envs" in recipe:
        argv += ["--n-envs", str(recipe["n_envs"])]
    if recipe.get("hyperparams"):
        argv += ["--hyperparams", json.dumps(recipe["hyperparams"])]
    if "torch_threads" in recipe:
        argv += ["--torch-threads", str(recipe["torch_threads"])]
    if "init_from" in recipe:
        argv += ["--init-from", str(recipe["init_from"])]
    return argv


def run_one(cfg: dict, name: str, seed: int, out_root: Path) -> dict:
    """Train one (recipe, seed) until solved or out of budget; confirm; write and return
    its result."""
    warnings.filterwarnings("ignore", message=".*is out of date")

    out = out_root / f"{name}-seed{seed}"
    plan = parse_args(_train_argv(cfg, cfg["recipes"][name], seed, out))
    turn = cfg["check"].get("turn_deg")
    # what the recipe's policies sense (observation="imu"), else the registered task's
    kw = {k: v for k, v in plan.env_kwargs.items() if k == "observation"}
    check = SolveCheck(
        cfg["env"], kw, episodes=int(cfg["check"]["episodes"]), seed=CHECK_SEED, turn_deg=turn
    )
    cb = SolveCallback(
        check, int(cfg["check"]["every"]), run_dir=out, stop=True, frame_stack=plan.frame_stack
    )
    model, _, meta = train(plan, callback=cb)
    confirm = SolveCheck(
        cfg["env"], kw, episodes=int(cfg["confirm"]["episodes"]), seed=CONFIRM_SEED, turn_deg=turn
    )(live_policy(model, plan.frame_stack))
    solved = cb.solved_at
    res = dict(
        recipe=name,
        seed=seed,
        solved=solved is not None,
        steps=int(solved["steps"]) if solved else int(model.num_timesteps),
        seconds=float(solved["train_seconds"])
        if solved
        else float(cb.history[-1]["train_seconds"])
        if cb.history
        else meta["train_seconds"],
        timesteps=int(model.num_timesteps),
        budget=int(cfg["timesteps"]),
        confirm=confirm,
        cpu=meta.get("cpu"),
        torch_threads=meta.get("torch_threads"),
        n_envs=plan.n_envs,
        policy=plan.policy,
        hyperparams=plan.algo_kwargs,
    )
    (out / RESULT_JSON).write_text(json.dumps(res, indent=1, default=str))
    return res


def iqm_interval(x, confidence: float = 0.95, reps: int = 5000, seed: int = 0):
    """(IQM, low, high): the interquartile mean of ``x`` (over seeds) and its percentile
    bootstrap interval."""
    x = np.asarray(x, dtype=float)
    iqm = float(stats.trim_mean(x, 0.25))
    if x.size < 2 or np.all(x == x[0]):
        return iqm, iqm, iqm
    res = stats.bootstrap(
        (x,),
        lambda s, axis=-1: stats.trim_mean(s, 0.25, axis=axis),
        confidence_level=confidence,
        n_resamples=reps,
        method="percentile",
        random_state=np.random.default_rng(seed),
    )
    return iqm, float(res.confidence_interval.low), float(res.confidence_interval.high)


def _min_turn(confirm: dict) -> float:
    """The lowest balanced rate of a check's turning cells that the target judges."""
    return min(r for _, _, r in judged_turns(confirm["turns"], confirm["speeds"]))


def report(results: list[dict]) -> str:
    """The table of ``results`` (``run_one``'s), per recipe."""
    lines = []
    for name in dict.fromkeys(r["recipe"] for r in results):
        rs = sorted((r for r in results if r["recipe"] == name), key=lambda r: r["seed"])
        lines.append(
            f"recipe {name}: {rs[0].get('policy', 'MlpPolicy')}, n_envs "
            f"{rs[0]['n_envs']}, {rs[0]['hyperparams']}"
        )
        lines.append(
            f"  {'seed':>4} {'solved':>6} {'steps':>9} {'train s':>8} "
            f"{'min +-3 deg':>11} {'min +-20 deg':>12} {'LQR +-20 deg':>12}"
            + (f" {'min turn':>8}" if "turns" in rs[0]["confirm"] else "")
        )
        for r in rs:
            c = r["confirm"]
            lines.append(
                f"  {r['seed']:>4} {'yes' if r['solved'] else 'no':>6} "
                f"{r['steps']:>9,d} {r['seconds']:>8.0f} {min(c['small']):>11.0%} "
                f"{min(c['large']):>12.0%} {min(c['lqr_large']):>12.0%}"
                + (f" {_min_turn(c):>8.0%}" if "turns" in c else "")
            )
        n_ok = sum(r["solved"] for r in rs)
        for key, unit in (("steps", "env steps"), ("seconds", "s")):
            m, lo, hi = iqm_interval([r[key] for r in rs])
            bound = (
                "" if n_ok == len(rs) else " (a lower bound: unsolved seeds count as the budget)"
            )
            lines.append(f"  IQM {unit}: {m:,.0f} [{lo:,.0f}, {hi:,.0f}] 95 % CI{bound}")
        confirmed = sum(r["solved"] and not r["confirm"]["why"] for r in rs)
        lines.append(
            f"  solved {n_ok}/{len(rs)} seeds within {rs[0]['budget']:,d} steps; "
            f"{confirmed}/{len(rs)} also meet the targets on the confirmation "
            f"episodes"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents seeds", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("config", type=Path, help="recipes YAML (see the module docstring)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per recipe (0, 1, ...)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--recipes", nargs="+", metavar="NAME", help="only these recipes")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (default 2: the cores)")
    ap.add_argument("--out", type=Path, help="default runs/seeds/<config name>")
    ap.add_argument("--json", type=Path, help="write every run's result here")
    a = ap.parse_args(argv)
    try:
        cfg = load_config(a.config)
    except (OSError, ValueError) as e:
        ap.error(f"{a.config}: {' '.join(str(e).split())}")
    names = a.recipes or list(cfg["recipes"])
    for n in names:
        if n not in cfg["recipes"]:
            ap.error(f"--recipes: {n!r} is not in {a.config} ({', '.join(cfg['recipes'])})")
    if a.seeds < 1 or a.jobs < 1:
        ap.error("--seeds and --jobs must be >= 1")
    out = a.out or Path("runs") / "seeds" / cfg["name"]
    jobs = [(n, s) for n in names for s in range(a.first_seed, a.first_seed + a.seeds)]
    print(
        f"{len(jobs)} runs ({', '.join(names)} x seeds {a.first_seed}.."
        f"{a.first_seed + a.seeds - 1}) on {cfg['env']}, budget {cfg['timesteps']:,d} steps "
        f"each, {a.jobs} at a time -> {out}",
        flush=True,
    )
    results = []
    with ProcessPoolExecutor(max_workers=a.jobs, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(run_one, cfg, n, s, out): (n, s) for n, s in jobs}
        for f in futures:
            r = f.result()
            results.append(r)
            print(
                f"  {r['recipe']} seed {r['seed']}: "
                f"{'solved at ' + format(r['steps'], ',') if r['solved'] else 'not solved'}"
                f" steps, {r['seconds']:.0f} s",
                flush=True,
            )
    print(report(results))
    if a.json:
        a.json.write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
