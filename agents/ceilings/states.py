"""The ceiling on an evaluation's own initial states: which of them any torque history within
the limits brings into the recovery box (``cpa_gym.analysis.recoverable``) within the
horizon, beside the balanced and upright rates of the controllers ridden from them.

The states are those ``cpa_gym_agents.evaluation.evaluate`` draws (the same task, seeds, speeds and
reset options: the state at reset of episode seed + k). Each is decided in two ways, in order:

1. **a certificate**: a controller (``--certify``, by default ``lqr`` and the shipped
   ``full-range``) ridden from it in the environment is in the box at the horizon with no
   termination before. That ride is a torque history within the limits that recovers the
   state, so it is recoverable; no optimisation is needed;
2. **the optimiser**: ``solve_recovery`` (IPOPT on the stage-lifted shooting NLP:
   continuation from upright running, then the guesses of ``recoverable.GUESSES``); a
   "recoverable" verdict counts only when its torques, ridden in the environment from the
   same state, end in the box.

The fraction recoverable is then an upper bound on every controller's rate of reaching the box
within the horizon from these states. The balanced and upright rates judge the end of a 10 s episode
instead, which a controller could in principle reach after a slower recovery;
``cpa_gym_agents.evaluation.evaluate --ceiling FILE`` prints both side by side, and every state a
controller ends upright from but the ceiling calls unrecoverable is listed (a test checks that there
is none for the shipped policies and baselines).

``python -m cpa_gym_agents state-ceiling [--env ID] [--episodes N] [--seed S] [--speeds V ...]
[--max-roll DEG] [--horizon S] [--certify P ...] --json OUT`` writes, per speed, the states,
their verdicts (and which certificate or optimiser decided each), and the fraction.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from cpa_gym.analysis.recoverable import (
    RIDE_STATES,
    in_recovery_box,
    nlp_for_config,
    solve_recovery,
    upright_recovery,
)

from ..cli import json_object
from ..policies.registry import make_policy, policy_name
from ..rollouts.episodes import episode_jobs, policy_env_kwargs
from ..task_ids import CEILING_ENV_ID
from ..tasks import make_vec_env, task_info
from .roll import in_box_at_horizon
from .state_reports import load_reports, merge_reports, report_for

__all__ = [
    "initial_states",
    "certifiers",
    "certified",
    "state_ceiling",
    "ride_torques",
    "ceiling_by_seed",
    "ceiling_rows",
    "format_ceiling_table",
    "load_reports",
    "report_for",
    "merge_reports",
    "print_ceiling",
]

FULL_RANGE_SPEEDS = (0.56, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88)


def _reset(env_id, jobs, env_kwargs, options):
    venv = make_vec_env(env_id, len(jobs), env_kwargs)
    opts = dict(options or {})
    if jobs[0][1] is not None:
        opts["target_speed"] = np.array([v for _, v in jobs])
    obs, info = venv.reset(seed=[s for s, _ in jobs], options=opts or None)
    return venv, obs, info


def initial_states(env_id, episodes, seed, speeds, env_kwargs=None, options=None):
    """(seeds (N,), target speeds (N,), full states at reset (N, 10)) of the episodes
    ``cpa_gym_agents.evaluation.evaluate`` runs with the same arguments."""
    jobs = episode_jobs(episodes, seed, speeds)
    venv, _, info = _reset(env_id, jobs, env_kwargs, options)
    out = (
        np.array([s for s, _ in jobs]),
        np.asarray(info["target_speed"], np.float64).copy(),
        np.asarray(info["state"], np.float64).copy(),
    )
    venv.close()
    return out


def certified(
    policy, env_id, episodes, seed, speeds, horizon, env_kwargs=None, options=None, todo=None
) -> np.ndarray:
    """For each of those episodes, whether ``policy`` ridden from its reset is in the
    recovery box at ``horizon`` s with no termination before; ``todo`` (bool per episode):
    ride only those (the others False; the rows of a vector env are independent)."""
    jobs = episode_jobs(episodes, seed, speeds)
    idx = np.arange(len(jobs)) if todo is None else np.flatnonzero(todo)
    ok = np.zeros(len(jobs), dtype=bool)
    if not len(idx):
        return ok
    venv, obs, info = _reset(
        env_id, [jobs[i] for i in idx], policy_env_kwargs(policy, env_kwargs), options
    )
    target = np.asarray(info["target_speed"], np.float64).copy()
    steps = int(round(horizon / task_info(venv).dt))
    ok[idx] = in_box_at_horizon(policy, venv, obs, steps, target)
    venv.close()
    return ok


def ride_torques(env_id, seed, target, torques, env_kwargs=None, options=None) -> bool:
    """Whether ``torques`` (N, 2) N m ridden from the reset of episode ``seed`` at
    ``target`` m/s end in the recovery box with no termination before."""
    venv, _, info = _reset(env_id, [(int(seed), float(target))], env_kwargs, options)
    task = task_info(venv)
    scale = np.array([task.max_steer_torque, task.max_wheel_torque])
    for T in np.asarray(torques, np.float64):
        _, _, term, trunc, info = venv.step(np.clip(T / scale, -1.0, 1.0)[None, :])
        if term[0] or trunc[0]:
            venv.close()
            return False
    ok = bool(in_recovery_box(info["state"][0], info["speed"][0], target))
    venv.close()
    return ok


def certifiers(specs, env) -> dict:
    """``{name: policy}`` for the ``--certify`` specs, named as the evaluation's reports name
    them (``road/full-range`` beside ``full-range``)."""
    pols = {}
    for spec in specs:
        pol = make_policy(spec, env)
        pols[policy_name(spec, pol, pols)] = pol
    return pols


def _nlp_for(env_id, env_kwargs, speed, horizon):
    venv = make_vec_env(env_id, 1, env_kwargs)
    cfg = getattr(venv, "unwrapped", venv).cfg
    venv.close()
    return nlp_for_config(cfg, speed, horizon)


def state_ceiling(
    env_id=CEILING_ENV_ID,
    episodes=50,
    seed=8_000_000,
    speeds=FULL_RANGE_SPEEDS,
    horizon=3.0,
    certifiers=None,
    env_kwargs=None,
    options=None,
    log=print,
) -> dict:
    """The verdict on every initial state of the evaluation (module docstring);
    ``certifiers``: ``{name: policy}`` ridden first."""
    seeds, targets, states = initial_states(env_id, episodes, seed, speeds, env_kwargs, options)
    how = np.full(len(seeds), "", dtype=object)
    for name, pol in (certifiers or {}).items():  # each rides the states still undecided
        left = how == ""
        ok = certified(pol, env_id, episodes, seed, speeds, horizon, env_kwargs, options, left)
        how[ok] = name
        log(f"{name}: certifies {int(ok.sum())} of the {int(left.sum())} states left")
    seconds = np.zeros(len(seeds))
    statuses = [[] for _ in seeds]
    for v in sorted(set(targets.tolist())):
        todo = np.flatnonzero((targets == v) & (how == ""))
        if not len(todo):
            continue
        nlp = _nlp_for(env_id, env_kwargs, v, horizon)
        upright = upright_recovery(nlp)
        for i in todo:
            x0 = states[i, list(RIDE_STATES)]
            r = solve_recovery(nlp, x0, upright)
            seconds[i], statuses[i] = r.seconds, r.statuses
            ridden = r.recoverable and ride_torques(
                env_id, seeds[i], v, r.torques, env_kwargs, options
            )
            how[i] = "optimiser" if ridden else "not recoverable"
            log(
                f"  v = {v:g} m/s, seed {seeds[i]}, roll {math.degrees(x0[0]):+7.2f} deg: "
                f"{how[i]} [{', '.join(r.statuses)}; {r.seconds:.0f} s]"
            )
    return _report(
        env_id,
        episodes,
        seed,
        horizon,
        env_kwargs,
        options,
        seeds,
        targets,
        states,
        how,
        seconds,
        statuses,
        list(certifiers or {}),
    )


def _report(
    env_id,
    episodes,
    seed,
    horizon,
    env_kwargs,
    options,
    seeds,
    targets,
    states,
    how,
    seconds,
    statuses,
    certifiers,
) -> dict:
    by_speed = {}
    for v in sorted(set(targets.tolist())):
        idx = np.flatnonzero(targets == v)
        rec = [bool(how[i] != "not recoverable") for i in idx]
        by_speed[f"{v:g}"] = {
            "episodes": len(idx),
            "recoverable": float(np.mean(rec)),
            "decided_by": {k: int(np.sum(how[idx] == k)) for k in sorted(set(how[idx].tolist()))},
        }
    ride = list(RIDE_STATES)
    return {
        "env_id": env_id,
        "episodes_per_speed": episodes,
        "seed": seed,
        "horizon_s": horizon,
        "env_kwargs": dict(env_kwargs or {}),
        "options": {
            k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in (options or {}).items()
        },
        "certifiers": certifiers,
        "by_speed": by_speed,
        "states": [
            {
                "seed": int(s),
                "target_speed": float(v),
                "ride_state": [float(x) for x in st[ride]],
                "recoverable": bool(h != "not recoverable"),
                "decided_by": str(h),
                "ipopt_statuses": list(stt),
                "seconds": float(sec),
            }
            for s, v, st, h, stt, sec in zip(
                seeds, targets, states, how, statuses, seconds, strict=False
            )
        ],
    }


def ceiling_by_seed(report: dict) -> dict:
    """{(seed, target speed): recoverable} of a ``state_ceiling`` report."""
    return {
        (int(s["seed"]), round(float(s["target_speed"]), 6)): bool(s["recoverable"])
        for s in report["states"]
    }


def ceiling_rows(report: dict, results: dict) -> tuple[list[dict], list[tuple]]:
    """(one row per speed, violations) for ``{policy: episode results}`` (of
    ``cpa_gym_agents.evaluation.evaluate``) against a ``state_ceiling`` report: over the episodes
    the report decided (matched by seed and target speed), the fraction recoverable and each
    policy's balanced and upright rates. A violation (policy, seed, speed) is an episode a policy
    ends upright from a state the report calls unrecoverable."""
    verdict = ceiling_by_seed(report)
    rows, bad = {}, []
    for name, rs in results.items():
        for r in rs:
            key = (int(r["seed"]), round(float(r["target_speed"]), 6))
            if key not in verdict:
                continue
            if "upright" not in r:
                raise ValueError(
                    f"{name}: its episodes have no 'upright' measure (a report "
                    "from before it existed): run cpa_gym_agents.evaluation.evaluate again"
                )
            row = rows.setdefault(key[1], {"speed": key[1], "seeds": set(), "ceiling": []})
            if key[0] not in row["seeds"]:
                row["seeds"].add(key[0])
                row["ceiling"].append(verdict[key])
            row.setdefault(name, []).append((bool(r["success"]), bool(r["upright"])))
            if r["upright"] and not verdict[key]:
                bad.append((name, key[0], key[1]))
    out = []
    for v in sorted(rows):
        row = rows[v]
        o = {"speed": v, "states": len(row["seeds"]), "ceiling": float(np.mean(row["ceiling"]))}
        for name in results:
            if name in row:
                b, u = np.array(row[name]).T
                o[name] = {
                    "episodes": len(b),
                    "balanced": float(b.mean()),
                    "upright": float(u.mean()),
                }
        out.append(o)
    return out, bad


def format_ceiling_table(rows: list[dict], names, horizon) -> str:
    """Markdown: per speed the states, the fraction recoverable within ``horizon`` s, and
    each policy's balanced / upright rate with the gap ceiling - upright (points)."""
    lines = [
        f"| speed (m/s) | states | recoverable in {horizon:g} s | "
        + " | ".join(f"{n}: balanced / upright (gap)" for n in names)
        + " |",
        "|" + "---|" * (3 + len(names)),
    ]
    for r in rows:
        cells = []
        for n in names:
            c = r.get(n)
            cells.append(
                "-"
                if c is None
                else f"{c['balanced']:.0%} / {c['upright']:.0%} "
                f"({100 * (r['ceiling'] - c['upright']):+.0f})"
                + ("" if c["episodes"] == r["states"] else f" [{c['episodes']}]")
            )
        lines.append(
            f"| {r['speed']:g} | {r['states']} | {r['ceiling']:.0%} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def print_ceiling(paths, results: dict, env_id: str, init_roll: float, friction=None) -> int:
    """Print the table of ``results`` against the report of ``paths`` for this task, initial
    roll range and road; 1 if there is none, or a policy ends upright from a state the report
    calls unrecoverable."""
    try:
        report = report_for(load_reports(paths), env_id, init_roll, friction)
    except ValueError as e:
        print(f"ceiling: {e}", file=sys.stderr)
        return 1
    if report is None:
        road = "infinite friction" if friction is None else f"friction {friction:g}"
        print(
            f"ceiling: no report among {', '.join(map(str, paths))} is of {env_id} with "
            f"initial roll +-{math.degrees(init_roll):g} deg and {road}",
            file=sys.stderr,
        )
        return 1
    path = report["path"]
    rows, bad = ceiling_rows(report, results)
    if not rows:
        print(
            f"ceiling: no episode here has a verdict in {path} (other seeds or speeds?)",
            file=sys.stderr,
        )
        return 1
    print(
        f"ceiling ({path}: {report['env_id']}, states recoverable within "
        f"{report['horizon_s']:g} s); [n]: episodes of that policy where fewer"
    )
    print(format_ceiling_table(rows, list(results), report["horizon_s"]))
    for name, seed, v in bad:
        print(
            f"ABOVE THE CEILING: {name} ends upright from seed {seed} at {v:g} m/s, which "
            "the report calls unrecoverable",
            file=sys.stderr,
        )
    return 1 if bad else 0


def main(argv=None) -> int:
    """The command line."""
    p = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents state-ceiling", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--env", default=CEILING_ENV_ID)
    p.add_argument("--episodes", type=int, default=50, help="per speed (default 50)")
    p.add_argument("--seed", type=int, default=8_000_000, help="episode k uses seed + k")
    p.add_argument("--speeds", type=float, nargs="+", default=list(FULL_RANGE_SPEEDS))
    p.add_argument(
        "--max-roll",
        type=float,
        default=20.0,
        metavar="DEG",
        help="largest initial roll, degrees (the env's init_roll; default 20)",
    )
    p.add_argument("--horizon", type=float, default=3.0, help="seconds (default 3)")
    p.add_argument(
        "--certify",
        nargs="*",
        default=["lqr", "agents/pretrained/full-range"],
        metavar="P",
        help="controllers whose rides certify states first",
    )
    p.add_argument("--env-kwargs", type=json_object, default={})
    p.add_argument("--json", required=True, metavar="OUT")
    a = p.parse_args(argv)
    kw = dict(a.env_kwargs, init_roll=math.radians(a.max_roll))
    probe = make_vec_env(a.env, 1, kw)
    pols = certifiers(a.certify, probe)
    probe.close()
    t = time.perf_counter()
    rep = state_ceiling(a.env, a.episodes, a.seed, a.speeds, a.horizon, pols, kw)
    rep["seconds"] = time.perf_counter() - t
    with open(a.json, "w") as f:
        json.dump(rep, f, indent=1)
    print(f"| speed (m/s) | states | recoverable within {a.horizon:g} s | decided by |")
    print("|---|---|---|---|")
    for v, s in rep["by_speed"].items():
        print(
            f"| {v} | {s['episodes']} | {s['recoverable']:.1%} | "
            + ", ".join(f"{k} {n}" for k, n in s["decided_by"].items())
            + " |"
        )
    print(f"{rep['seconds']:.0f} s; wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
