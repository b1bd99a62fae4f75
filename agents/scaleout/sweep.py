"""A Ray Tune sweep of train.py runs: seeds x hyperparameters x tasks from one YAML file.

    python -m cpa_gym_agents sweep agents/configs/sweeps/ppo_seeds.yaml            # local Ray
    RAY_ADDRESS=HEAD:6379 python -m cpa_gym_agents sweep agents/configs/sweeps/ppo_seeds.yaml
    python -m cpa_gym_agents sweep SWEEP.yaml --out runs/sweeps/mine --num-cpus 2 --fresh

Each trial is one ``cpa_gym_agents.training.main.main([...])`` call (the code path of ``python
train.py``) that writes the usual run directory (``cpa_gym_agents.rundir``) to
``OUT/runs/<task>-<algo>-<hp>-seed<S>``, its final evaluation included (``eval.json``). A
``CPABicycleFullRange-v1`` trial stops at its first passing check of the targets, as ``python
train.py`` does (``train_args: [--solve-every, "0"]`` trains every trial to its budget). The sweep
ends with one table, the mean +- sd over seeds of the balanced rate (``success`` of eval.json) and
of the survival rate, per task and hyperparameter combination, and writes it with every trial's
numbers to ``OUT/sweep_results.json``.

Ray: with ``RAY_ADDRESS`` set it joins that cluster (``ray start --head`` on one machine,
``ray start --address=HEAD:6379`` on the others); else it starts a local Ray with
``--num-cpus`` CPUs (default: the CPUs this process may use). A trial takes ``cpus_per_trial``
CPUs (default 1; train.py runs torch on one thread). On a cluster, ``--out`` must be on a
filesystem every node sees (Tune's storage and the run directories live there).

Resuming: Tune's experiment state is in ``OUT/tune/<name>``; running the same command again
restores it (``tune.Tuner.restore(..., resume_errored=True)``): finished trials are not run
again, interrupted or failed ones are. A trial whose run directory already holds a finished
run of the same configuration (``meta.json`` status done, ``eval.json``) reports it without
training, and one with a checkpoint continues from it (``--resume``), so even a trial Tune
lost track of (the driver killed with SIGKILL) is not trained twice. ``--fresh`` starts over.

The YAML (every key but ``name`` optional)::

    name: ppo-seeds                 # Tune experiment name and default OUT (runs/sweeps/NAME)
    algo: ppo                       # ppo | sac | td3
    tasks: [CPABicycle-v0]          # registered task ids
    seeds: [0, 1, 2, 3]
    timesteps: 200000               # train.py --timesteps (default: the config's n_timesteps)
    eval_episodes: 200              # train.py --eval-episodes
    hyperparams: {n_envs: 16}       # fixed overrides of the config block (--hyperparams)
    grid:                           # each key a list; every combination is swept
      learning_rate: [3.0e-4, 1.0e-3]
    train_args: [--checkpoint-every, "50000"]   # any other train.py flags
    cpus_per_trial: 1
    max_concurrent_trials: null     # default: as many as the CPUs allow
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import json
import math
import os
import re
import shlex
import shutil
import sys
import time
from pathlib import Path

import yaml

from ..policies.algos import check_algo
from ..rundir import atomic_write, latest_checkpoint
from ..task_ids import SCALEOUT_ENV_ID
from ..tasks import check_env_id
from .ray_cluster import init_ray

__all__ = [
    "load_sweep",
    "trial_specs",
    "run_trial",
    "run_sweep",
    "summarize_trials",
    "format_results",
    "main",
]

RESULTS_JSON = "sweep_results.json"
SPEC_COPY = "sweep.yaml"
_KEYS = {
    "name",
    "algo",
    "tasks",
    "seeds",
    "timesteps",
    "eval_episodes",
    "hyperparams",
    "grid",
    "train_args",
    "cpus_per_trial",
    "max_concurrent_trials",
    "out",
}


class SweepError(ValueError):
    pass


# --------------------------------------------------------------------------- the YAML
def load_sweep(path) -> dict:
    """The sweep file, validated and with defaults filled in."""
    with open(path) as f:
        spec = yaml.safe_load(f) or {}
    if not isinstance(spec, dict):
        raise SweepError(f"{path}: a sweep file is a mapping, got {type(spec).__name__}")
    unknown = set(spec) - _KEYS
    if unknown:
        raise SweepError(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(_KEYS)}")

    out = dict(
        name=str(spec.get("name") or Path(path).stem),
        algo=check_algo(spec.get("algo", "ppo")),
        tasks=list(spec.get("tasks") or [SCALEOUT_ENV_ID]),
        seeds=[int(s) for s in spec.get("seeds", [0])],
        timesteps=spec.get("timesteps"),
        eval_episodes=int(spec.get("eval_episodes", 200)),
        hyperparams=dict(spec.get("hyperparams") or {}),
        grid=dict(spec.get("grid") or {}),
        train_args=[str(a) for a in spec.get("train_args") or []],
        cpus_per_trial=float(spec.get("cpus_per_trial", 1)),
        max_concurrent_trials=spec.get("max_concurrent_trials"),
        out=spec.get("out"),
    )
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", out["name"]):
        raise SweepError(f"{path}: name {out['name']!r}: use letters, digits, '_', '.', '-'")
    for t in out["tasks"]:
        check_env_id(t)
    if not out["seeds"]:
        raise SweepError(f"{path}: seeds is empty")
    for k, v in out["grid"].items():
        if not isinstance(v, list) or not v:
            raise SweepError(f"{path}: grid.{k} must be a non-empty list, got {v!r}")
    if out["timesteps"] is not None:
        out["timesteps"] = int(float(out["timesteps"]))
    return out


def _tag(hp: dict) -> str:
    if not hp:
        return "default"
    parts = [f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in sorted(hp.items())]
    return re.sub(r"[^A-Za-z0-9_.=,+-]", "", "_".join(parts))[:120]


def trial_specs(spec: dict, out: Path) -> list[dict]:
    """One dict per trial: task x grid combination x seed, with its train.py argv."""
    keys = list(spec["grid"])
    combos = (
        [dict(zip(keys, vals, strict=False)) for vals in itertools.product(*spec["grid"].values())]
        if keys
        else [{}]
    )
    trials = []
    for env_id in spec["tasks"]:
        for combo in combos:
            for seed in spec["seeds"]:
                tag = _tag(combo)
                run = out / "runs" / f"{env_id}-{spec['algo']}-{tag}-seed{seed}"
                hp = dict(spec["hyperparams"], **combo)
                argv = [
                    "--algo",
                    spec["algo"],
                    "--env",
                    env_id,
                    "--seed",
                    str(seed),
                    "--eval-episodes",
                    str(spec["eval_episodes"]),
                    "--no-progress",
                ]
                if spec["timesteps"] is not None:
                    argv += ["--timesteps", str(spec["timesteps"])]
                if hp:
                    argv += ["--hyperparams", json.dumps(hp)]
                argv += spec["train_args"]
                trials.append(
                    dict(
                        env_id=env_id,
                        seed=seed,
                        grid=combo,
                        tag=tag,
                        algo=spec["algo"],
                        run_dir=str(run.resolve()),
                        argv=argv,
                    )
                )
    return trials


# --------------------------------------------------------------------------- one trial
def _finished(run: Path, trial: dict) -> bool:
    """Whether ``run`` holds a finished train.py run of exactly this trial."""
    try:
        meta = json.loads((run / "meta.json").read_text())
        words = shlex.split(meta.get("command", ""))
    except (OSError, ValueError):
        return False
    return (
        meta.get("status") == "done"
        and (run / "eval.json").is_file()
        and _strip_out(words) == trial["argv"]
    )


def _strip_out(words: list[str]) -> list[str]:
    """The train.py arguments of a recorded command, without its program, --out and
    --overwrite / --resume (which the sweep chooses per attempt)."""
    out, skip = [], False
    args = words[2:] if words[:2] == ["python", "train.py"] else words[1:]
    for w in args:
        if skip:
            skip = False
            continue
        if w in ("--out", "--resume"):
            skip = True
            continue
        if w == "--overwrite":
            continue
        out.append(w)
    return out


def _summary(run: Path, algo: str) -> dict:
    rep = json.loads((run / "eval.json").read_text())
    pols = rep["policies"]
    o = pols[algo]["summary"]["overall"]
    row = dict(
        success=o["success"],
        survival=o["survival"],
        time_upright=o["time_upright"],
        rms_roll_deg=o["rms_roll_deg"],
        episodes=o["episodes"],
    )
    for b in ("lqr", "passive"):
        if b in pols:
            row[f"{b}_success"] = pols[b]["summary"]["overall"]["success"]
    return row


def run_trial(config: dict) -> None:
    """The Tune trainable: one train.py run (or the finished one already on disk)."""
    from ray import tune

    trial = config["trial"]
    try:
        train = importlib.import_module(config["train_module"])
    except ImportError:  # a node without the driver's folder: the installed package
        train = importlib.import_module("cpa_gym_agents.training.main")
    run = Path(trial["run_dir"])
    t0, skipped = time.time(), False
    if _finished(run, trial):
        skipped = True
    else:
        argv = list(trial["argv"]) + ["--out", str(run)]
        ckpt = None
        if (run / "checkpoints").is_dir():
            try:
                ckpt = latest_checkpoint(run)
            except FileNotFoundError:
                ckpt = None
        argv += ["--resume", str(ckpt)] if ckpt is not None else ["--overwrite"]
        rc = train.main(argv)
        if rc:
            raise RuntimeError(f"train.py {' '.join(argv)} exited {rc}")
    row = _summary(run, trial["algo"])
    tune.report(
        dict(row, run_dir=str(run), reused=skipped, trial_seconds=round(time.time() - t0, 1))
    )


# --------------------------------------------------------------------------- the sweep
def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _trial_rows(grid) -> tuple[list, list]:
    """(one row of metrics per finished trial, one row per failed trial) of a Tune result
    grid."""
    rows, errors = [], []
    for res in grid:
        trial = res.config["trial"]
        if res.error is not None or not res.metrics or "success" not in res.metrics:
            errors.append(dict(run_dir=trial["run_dir"], error=str(res.error)))
            continue
        m = res.metrics
        rows.append(
            dict(
                env_id=trial["env_id"],
                seed=trial["seed"],
                grid=trial["grid"],
                tag=trial["tag"],
                run_dir=trial["run_dir"],
                **{
                    k: m[k]
                    for k in (
                        "success",
                        "survival",
                        "time_upright",
                        "rms_roll_deg",
                        "episodes",
                        "reused",
                        "trial_seconds",
                    )
                    if k in m
                },
                **{k: m[k] for k in m if k.endswith("_success")},
            )
        )
    return rows, errors


def _prepare_out(spec: dict, out: Path, exp: Path, fresh: bool, can_restore) -> tuple[dict, bool]:
    """(the spec as written to ``out``'s copy, whether the experiment ``exp`` resumes): a sweep
    resumes only the configuration it was started with."""
    copy = out / SPEC_COPY
    frozen = {k: v for k, v in spec.items() if k != "out"}
    if fresh and exp.exists():
        shutil.rmtree(exp)
    resume = exp.exists() and can_restore(str(exp))
    if resume and copy.is_file():
        before = yaml.safe_load(copy.read_text())
        if before != frozen:
            raise SweepError(
                f"{exp} holds a sweep of a different configuration (see {copy}); "
                f"pass --fresh to start over, or another --out"
            )
    out.mkdir(parents=True, exist_ok=True)
    copy.write_text(yaml.safe_dump(frozen, sort_keys=False))
    return frozen, resume


def _tuner(tune, spec: dict, storage: Path, exp: Path, trials, resume: bool, verbose: int):
    """The Tuner of the sweep's trials: restored from ``exp`` if ``resume``, else new."""
    # this module's root package (agents, or cpa_gym_agents when installed): the trial
    # imports the training command by name, so it also works when this file runs as __main__
    package = (
        __spec__.parent.rpartition(".")[0] if __spec__ is not None and __spec__.parent else ""
    ) or "cpa_gym_agents"
    trainable = tune.with_resources(run_trial, {"cpu": spec["cpus_per_trial"]})
    param_space = {"trial": tune.grid_search(trials), "train_module": f"{package}.training.main"}
    if resume:
        print(f"resuming the sweep in {exp}", flush=True)
        return tune.Tuner.restore(str(exp), trainable, resume_errored=True, param_space=param_space)
    return tune.Tuner(
        trainable,
        param_space=param_space,
        # reuse_actors: the next trial runs in a finished trial's worker, whose torch,
        # SB3 and compiled kernels are loaded already (seconds a trial)
        tune_config=tune.TuneConfig(
            max_concurrent_trials=spec["max_concurrent_trials"], reuse_actors=True
        ),
        run_config=tune.RunConfig(
            name=spec["name"],
            storage_path=str(storage),
            verbose=verbose,
            failure_config=tune.FailureConfig(max_failures=0),
        ),
    )


def run_sweep(
    spec: dict, out: Path, *, num_cpus: int | None = None, fresh: bool = False, verbose: int = 1
) -> dict:
    """Run (or resume) the sweep; returns the results dict written to sweep_results.json."""
    from ray import tune

    out = Path(out).resolve()
    storage = out / "tune"
    exp = storage / spec["name"]
    trials = trial_specs(spec, out)
    frozen, resume = _prepare_out(spec, out, exp, fresh, tune.Tuner.can_restore)

    init_ray(num_cpus or _cpus())
    tuner = _tuner(tune, spec, storage, exp, trials, resume, verbose)
    rows, errors = _trial_rows(tuner.fit())
    rows.sort(key=lambda r: (r["env_id"], r["tag"], r["seed"]))
    results = dict(
        name=spec["name"],
        algo=spec["algo"],
        spec=frozen,
        experiment=str(exp),
        trials=rows,
        errors=errors,
        groups=summarize_trials(rows),
        n_trials=len(trials),
    )

    atomic_write(out / RESULTS_JSON, lambda p: p.write_text(json.dumps(results, indent=1)))
    return results


def _mean_sd(xs):
    n = len(xs)
    if n == 0:
        return math.nan, math.nan
    m = sum(xs) / n
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1)) if n > 1 else math.nan
    return m, sd


def summarize_trials(rows: list[dict]) -> list[dict]:
    """Mean and sd over seeds per (task, hyperparameter combination)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["env_id"], r["tag"]), []).append(r)
    out = []
    for (env_id, tag), rs in sorted(groups.items()):
        g = dict(env_id=env_id, tag=tag, grid=rs[0]["grid"], seeds=[r["seed"] for r in rs])
        for k in ("success", "survival"):
            g[f"{k}_mean"], g[f"{k}_sd"] = _mean_sd([float(r[k]) for r in rs])
        out.append(g)
    return out


def format_results(results: dict) -> str:
    """A text table of the sweep's groups: mean +- standard deviation over seeds."""

    def pm(m, sd):
        return f"{m:6.1%} ± {sd:5.1%}" if math.isfinite(sd) else f"{m:6.1%}        "

    head = f"{'task':<24} {'hyperparameters':<40} {'seeds':>5} {'balanced':>15} {'survived':>15}"
    lines = [
        f"sweep {results['name']} ({results['algo']}): mean ± sd over seeds",
        head,
        "-" * len(head),
    ]
    for g in results["groups"]:
        lines.append(
            f"{g['env_id']:<24} {g['tag'][:40]:<40} {len(g['seeds']):>5} "
            f"{pm(g['success_mean'], g['success_sd']):>15} "
            f"{pm(g['survival_mean'], g['survival_sd']):>15}"
        )
    if results["errors"]:
        lines.append(
            f"{len(results['errors'])} trial(s) failed: "
            + ", ".join(Path(e["run_dir"]).name for e in results["errors"])
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents sweep", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("config", type=Path, help="sweep YAML (see agents/configs/sweeps/)")
    ap.add_argument(
        "--out", type=Path, help="output folder (default: the YAML's out, else runs/sweeps/<name>)"
    )
    ap.add_argument(
        "--num-cpus",
        type=int,
        help="CPUs of a local Ray (default: all this process may use; ignored with RAY_ADDRESS)",
    )
    ap.add_argument("--fresh", action="store_true", help="do not resume an earlier sweep")
    ap.add_argument("--verbose", type=int, default=1, help="Tune's verbosity (0-3)")
    a = ap.parse_args(argv)
    try:
        spec = load_sweep(a.config)
    except (OSError, ValueError, TypeError) as e:
        ap.error(f"{a.config}: {e}")
    out = a.out or Path(spec["out"] or Path("runs") / "sweeps" / spec["name"])
    try:
        results = run_sweep(spec, out, num_cpus=a.num_cpus, fresh=a.fresh, verbose=a.verbose)
    except SweepError as e:
        ap.error(str(e))
    print(format_results(results))
    print(f"wrote {Path(out) / RESULTS_JSON}")
    return 1 if results["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
