"""Search PPO recipes for the time to solve a task, with Optuna.

    python -m cpa_gym_agents search agents/configs/recipes/full_range.yaml --trials 12 --jobs 2
    python -m cpa_gym_agents search CONFIG --trials 12 --study runs/search/full_range.db  # resumes
    python -m cpa_gym_agents search CONFIG --enqueue '{"n_envs": 16, "n_steps": 256, ...}'
                                                   # a reference recipe as the first trial

The objective of a trial is its *time to solve* in env steps (machine-independent): one
``cpa_gym_agents.training.train`` run of the sampled recipe, checked against the task's targets
every ``check.every`` steps (``cpa_gym_agents.training.solved``), stopped at the first check it
passes. A trial that does not solve within the budget ``timesteps`` scores the budget plus the
budget times the share of grid cells (speed x start) that missed their target at its last check, so
that unsolved trials are ranked too. Wall-clock seconds (training only) are recorded beside it, as
trial attributes, with the CPU.

Searched (the PPO recipe space of rl-baselines3-zoo's ``sample_ppo_params``, narrowed to what
the 2-core machine can run): n_envs, n_steps (their product is the rollout), batch_size (a
fraction of the rollout), n_epochs, network width (two hidden layers), learning rate and its
schedule (constant, or linear to 0 over the budget), gamma, and torch threads (only with
``--jobs 1``: two trials side by side on two cores with two torch threads each
oversubscribe them, which ``benchmarks/bench_train.py`` measured up to 4.8x slower). Fixed:
the config's ``train_env_kwargs``, GAE 0.95, clip 0.2, log_std_init -1.5, VecNormalize. One
seed per trial: the winner is then judged over seeds with ``python -m cpa_gym_agents seeds`` before
it becomes a recipe.

Two objectives, both minimised: the env steps to solve (machine-independent) and the
training seconds to solve (the wall-clock; comparable between the trials of one search on one
machine). The table lists every trial by steps and marks the Pareto front of the two.

Trials run in ``--jobs`` processes sharing the study's SQLite file (Optuna's RDB storage), so
a search can be stopped and resumed; the TPE sampler is seeded.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from .seeds import load_config, run_one

__all__ = ["sample_recipe", "objective", "format_trials", "main"]


def sample_recipe(trial, threads: tuple = (1, 2)) -> dict:
    """A recipe (``cpa_gym_agents.selection.seeds`` layout) from an Optuna trial; ``threads``: the
    torch thread counts to choose from."""
    n_envs = trial.suggest_categorical("n_envs", [16, 64, 128, 256])
    n_steps = trial.suggest_categorical("n_steps", [16, 32, 64, 128, 256])
    rollout = n_envs * n_steps
    if not 1024 <= rollout <= 32768:  # under 30 or over 1000 updates in a 1M budget
        import optuna

        raise optuna.TrialPruned(f"rollout {rollout} outside [1024, 32768]")
    minibatches = trial.suggest_categorical("minibatches", [1, 2, 4, 8])
    batch = max(64, rollout // minibatches)
    width = trial.suggest_categorical("width", [64, 128, 256])
    lr = trial.suggest_float("learning_rate", 1e-4, 2e-3, log=True)
    if trial.suggest_categorical("lr_schedule", ["constant", "linear"]) == "linear":
        lr = f"lin_{lr:.3e}"
    return dict(
        n_envs=n_envs,
        torch_threads=trial.suggest_categorical("torch_threads", list(threads)),
        hyperparams=dict(
            n_steps=n_steps,
            batch_size=batch,
            n_epochs=trial.suggest_int("n_epochs", 3, 10),
            gamma=trial.suggest_categorical("gamma", [0.99, 0.995]),
            learning_rate=lr,
            policy_kwargs=dict(net_arch=[width, width], log_std_init=-1.5),
        ),
    )


def objective(trial, cfg: dict, out_root: Path, threads: tuple = (1, 2)) -> tuple:
    """One Optuna trial: a sampled recipe trained on the config's search seed; returns its
    scores (steps, seconds)."""
    recipe = sample_recipe(trial, threads)
    name = f"trial{trial.number}"
    cfg = dict(cfg, recipes={name: recipe})
    r = run_one(cfg, name, int(cfg.get("search_seed", 0)), out_root)
    trial.set_user_attr("seconds", r["seconds"])
    trial.set_user_attr("solved", r["solved"])
    trial.set_user_attr("cpu", r["cpu"])
    trial.set_user_attr("recipe", recipe)
    if r["solved"]:
        return float(r["steps"]), float(r["seconds"])
    last = json.loads((out_root / f"{name}-seed{r['seed']}" / "solve.json").read_text())
    why = last["history"][-1]["why"] if last.get("history") else ["all"]
    cells = 2 * len(last.get("speeds") or [1])
    missed = 1.0 + min(len(why), cells) / cells
    return float(r["budget"]) * missed, float(r["seconds"]) * missed


def format_trials(study) -> str:
    """Every finished trial of ``study``, fewest env steps first; ``*`` marks the Pareto front
    of (steps, seconds)."""
    front = {t.number for t in study.best_trials}
    done = sorted((t for t in study.trials if t.values is not None), key=lambda t: t.values)
    lines = [
        f"{'trial':>5} {'steps (objective)':>17} {'train s (objective)':>19} "
        f"{'solved':>6} {'front':>5}  recipe"
    ]
    for t in done:
        lines.append(
            f"{t.number:>5} {t.values[0]:>17,.0f} {t.values[1]:>19,.0f} "
            f"{'yes' if t.user_attrs.get('solved') else 'no':>6} "
            f"{'*' if t.number in front else '':>5}  "
            f"{json.dumps(t.user_attrs.get('recipe'))}"
        )
    return "\n".join(lines)


def _worker(cfg, storage, study_name, n_trials, out_root, sampler_seed, threads):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(
        study_name=study_name,
        storage=storage,
        sampler=optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=6),
    )
    study.optimize(lambda t: objective(t, cfg, out_root, threads), n_trials=n_trials)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents search", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument(
        "config",
        type=Path,
        help="recipes YAML of cpa_gym_agents.selection.seeds (env, "
        "train_env_kwargs, timesteps, check)",
    )
    ap.add_argument("--trials", type=int, default=12, help="trials in all (default 12)")
    ap.add_argument("--jobs", type=int, default=2, help="trials at once (default 2)")
    ap.add_argument("--study", type=Path, help="SQLite file (default runs/search/NAME.db)")
    ap.add_argument("--out", type=Path, help="run directories (default runs/search/NAME)")
    ap.add_argument("--seed", type=int, default=0, help="sampler seed")
    ap.add_argument(
        "--enqueue",
        type=json.loads,
        action="append",
        default=[],
        metavar="JSON",
        help="a trial's parameters (the names of sample_recipe) to run before "
        "the sampled ones, e.g. the shipped recipe as a reference; repeatable",
    )
    return ap


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    import optuna

    ap = _parser()
    a = ap.parse_args(argv)
    try:
        cfg = load_config(a.config)
    except (OSError, ValueError) as e:
        ap.error(f"{a.config}: {' '.join(str(e).split())}")
    out = a.out or Path("runs") / "search" / cfg["name"]
    db = a.study or Path("runs") / "search" / f"{cfg['name']}.db"
    db.parent.mkdir(parents=True, exist_ok=True)
    storage = f"sqlite:///{db}"
    study = optuna.create_study(
        study_name=cfg["name"],
        storage=storage,
        directions=["minimize", "minimize"],
        load_if_exists=True,
    )
    threads = (1, 2) if a.jobs == 1 else (1,)
    before = len(study.trials)
    todo = max(0, a.trials - before)
    for params in a.enqueue:  # run first, as part of the ``todo`` trials
        study.enqueue_trial(params, skip_if_exists=True)
    per = [todo // a.jobs + (1 if i < todo % a.jobs else 0) for i in range(a.jobs)]
    print(
        f"{todo} trials on {cfg['env']} ({before} already in {db}), budget "
        f"{cfg['timesteps']:,d} steps each, {a.jobs} at a time",
        flush=True,
    )
    with ProcessPoolExecutor(max_workers=a.jobs, mp_context=get_context("spawn")) as pool:
        fs = [
            pool.submit(_worker, cfg, storage, cfg["name"], k, out, a.seed + i, threads)
            for i, k in enumerate(per)
            if k
        ]
        for f in fs:
            f.result()
    study = optuna.load_study(study_name=cfg["name"], storage=storage)
    print(format_trials(study))
    return 0


if __name__ == "__main__":
    sys.exit(main())
