"""How close the path followers come to the path-following optimum.

``python -m cpa_gym_agents path-ceiling [--courses ...] [--speeds ...] [--policy ...] [--json OUT]``
solves, for each course and target speed, the smallest RMS lateral error that any torque
history within the path task's limits achieves from its upright start at that speed
(``cpa_gym.analysis.path_optimum``; IPOPT started from the ride of the first policy named,
``path-lqr`` by default), and rides each policy from the same start:

    course  speed  optimum RMS / max   path-lqr RMS   agents/pretrained/path RMS ...

``--from-json IN ...`` prints (and with ``--figure`` draws) earlier results without solving;
with ``--policy`` too it rides those policies again from each row's start and replaces
their entries (``--json OUT`` writes the result): a new policy against optima already
solved.

The optimum is a local one with the whole course known in advance: a reachable error, so a
controller that does worse has room to improve; not a bound nothing can beat.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401  (registers the environments)
from cpa_gym.analysis.path_optimum import solve_path_optimum
from cpa_gym.envs import PATH_ENV_ID
from cpa_gym.envs.courses import COURSE_NAMES, CX, CY, named_course
from cpa_gym.model.bicycle import THETA, X, Y

from ..policies.loading import load_policy
from ..policies.registry import BASELINES, make_baseline
from ..rollouts.episodes import policy_env_kwargs

DEFAULT_SPEEDS = (0.8, 1.5, 2.5, 3.5)
DEFAULT_POLICIES = ("path-lqr", "agents/pretrained/path")


def start_options(speed: float, init_roll: float = 0.0) -> dict:
    """Reset options of the path task for the optimum's start: target ``speed``, roll
    ``init_roll`` (rad), steer and rates zero (the wheel rate that gives the target speed
    upright)."""
    return {
        "target_speed": float(speed),
        "alpha": float(init_roll),
        "psi": 0.0,
        "alpha_dot": 0.0,
        "psi_dot": 0.0,
    }


def ride(
    policy, course: str, speed: float, init_roll: float = 0.0, env_kwargs: dict | None = None
) -> dict:
    """One episode of ``policy`` on ``course`` from ``start_options``: the states (m, 10) in
    the course frame, the torques (m - 1, 2) N m, the lateral errors of the steps (m - 1,),
    the end reason."""
    env = gym.make(PATH_ENV_ID, course=course, **policy_env_kwargs(policy, env_kwargs))
    try:
        obs, info = env.reset(seed=0, options=start_options(speed, init_roll))
        cfg = env.unwrapped.cfg
        umax = np.array([cfg.max_steer_torque, cfg.max_wheel_torque])
        states, torques, lateral = [info["state"].copy()], [], []
        policy.reset(1)
        start = True
        while True:
            a = policy.act(obs[None], episode_start=np.array([start]))
            start = False
            a = np.clip(np.asarray(a, np.float64).reshape(2), -1.0, 1.0)
            obs, _, te, tr, info = env.step(a.astype(np.float32))
            torques.append(a * umax)
            states.append(info["state"].copy())
            lateral.append(info["lateral_error"])
            if te or tr:
                break
    finally:
        env.close()
    S = np.array(states)
    x0, y0, th0 = S[0, X], S[0, Y], S[0, THETA]
    c, s = math.cos(th0), math.sin(th0)
    dx, dy = S[:, X] - x0, S[:, Y] - y0
    S[:, X], S[:, Y], S[:, THETA] = c * dx + s * dy, -s * dx + c * dy, S[:, THETA] - th0
    e = np.array(lateral)
    return {
        "states": S,
        "torques": np.array(torques),
        "lateral": e,
        "reason": info["reason"],
        "rms_lateral": float(np.sqrt(np.mean(e**2))),
        "max_lateral": float(np.abs(e).max()),
    }


def _load(spec, env):

    return make_baseline(spec, env) if spec in BASELINES else load_policy(spec)


def ceiling_rows(courses, speeds, policies, init_roll: float = 0.0, log=print) -> list[dict]:
    """One row per course and speed: the optimum (``PathOptimum.summary``) and each
    policy's ride from the same start (RMS and max lateral error, end reason)."""
    probe = gym.make(PATH_ENV_ID)
    cfg = probe.unwrapped.cfg
    loaded = {spec: _load(spec, probe) for spec in policies}
    rows = []
    for course in courses:
        for v in speeds:
            rides = {spec: ride(pol, course, v, init_roll) for spec, pol in loaded.items()}
            guess = rides[policies[0]]
            opt = solve_path_optimum(cfg, course, v, guess["states"], guess["torques"])
            row = {
                **opt.summary(),
                "policies": {spec: _entry(r) for spec, r in rides.items()},
                "path_xy": _xy(opt.states),
            }
            rows.append(row)
            log(_line(row, policies))
    probe.close()
    return rows


def _xy(states):
    # every 5th node (0.1 s), to the millimetre: enough to draw them
    return np.round(np.asarray(states)[::5][:, [X, Y]], 3).tolist()


def _entry(r) -> dict:
    """A row's record of one ride (``ride``'s result)."""
    return {
        **{k: r[k] for k in ("rms_lateral", "max_lateral", "reason")},
        "path_xy": _xy(r["states"]),
    }


def figure(rows, png, speed: float) -> None:
    """Top view of each course at ``speed``: the course, the optimum and every policy's
    ride (a cross where it ended early)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if abs(r["speed"] - speed) < 1e-9]
    if not sel:
        raise ValueError(f"no row at {speed} m/s to draw")
    fig, axes = plt.subplots(len(sel), 1, figsize=(8, 2.4 * len(sel)), squeeze=False)
    for ax, r in zip(axes[:, 0], sel, strict=False):
        c = named_course(r["course"])
        inside = (c.s >= 0) & (c.s <= c.length)
        ax.plot(c.points[inside, CX], c.points[inside, CY], color="0.75", lw=6, label="course")
        xy = np.array(r["path_xy"])
        ax.plot(xy[:, 0], xy[:, 1], "k-", lw=1.5, label=f"optimum ({r['rms_lateral_m']:.3f} m RMS)")
        for name, pr in r["policies"].items():
            xy = np.array(pr["path_xy"])
            (ln,) = ax.plot(
                xy[:, 0], xy[:, 1], lw=1, label=f"{name.split('/')[-1]} ({pr['rms_lateral']:.3f} m)"
            )
            if pr["reason"] != "finished":
                ax.plot(xy[-1, 0], xy[-1, 1], "x", color=ln.get_color(), ms=9, mew=2)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{r['course']} at {speed:g} m/s", fontsize=10)
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("x (m)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _line(row, policies) -> str:
    opt = (
        f"{row['rms_lateral_m']:.3f} / {row['max_lateral_m']:.2f}"
        if row["success"]
        else f"({row['status']})"
    )
    pol = "  ".join(
        f"{row['policies'][p]['rms_lateral']:6.3f}"
        + ("" if row["policies"][p]["reason"] == "finished" else "*")
        for p in policies
    )
    return (
        f"{row['course']:<12} {row['speed']:5.2f}  {opt:>14}  {pol}   "
        f"[{row['seconds']:.0f} s, defect {row['defect_position_m']:.1e} m]"
    )


def _ride_row(pol, row) -> dict:
    """``pol`` ridden from the start of ``row`` (its course, speed and initial roll)."""
    return _entry(ride(pol, row["course"], row["speed"], math.radians(row["init_roll_deg"])))


def _fill_paths(rows) -> None:
    """Ride the policies of rows written without their paths (deterministic: the same
    start gives the same ride)."""
    probe, loaded = gym.make(PATH_ENV_ID), {}
    for r in rows:
        for spec, pr in r["policies"].items():
            if "path_xy" not in pr:
                pr["path_xy"] = _ride_row(loaded.setdefault(spec, _load(spec, probe)), r)["path_xy"]
    probe.close()


def reride_rows(rows, policies) -> None:
    """Ride each of ``policies`` again from the start of every row and put the ride in the
    row's ``policies``, replacing an entry of the same name; the optimum's entries are left
    as they are."""
    probe = gym.make(PATH_ENV_ID)
    loaded = {spec: _load(spec, probe) for spec in policies}
    probe.close()
    for r in rows:
        for spec, pol in loaded.items():
            r["policies"][spec] = _ride_row(pol, r)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--courses", nargs="+", default=list(COURSE_NAMES), choices=COURSE_NAMES)
    ap.add_argument("--speeds", nargs="+", type=float, default=list(DEFAULT_SPEEDS))
    ap.add_argument(
        "--policy",
        nargs="+",
        default=None,
        help="baselines or policy directories; the first one's ride starts IPOPT "
        f"(default {' '.join(DEFAULT_POLICIES)}); with --from-json: ride "
        "these again",
    )
    ap.add_argument(
        "--init-roll",
        type=float,
        default=0.0,
        help="initial roll (deg) of the cells solved (--from-json rides start from each row's own)",
    )
    ap.add_argument("--json", metavar="OUT", help="write the rows as JSON")
    ap.add_argument("--figure", metavar="PNG", help="top view of the courses at --figure-speed")
    ap.add_argument("--figure-speed", type=float, default=3.5)
    ap.add_argument(
        "--from-json",
        metavar="IN",
        nargs="+",
        help="draw and print the rows of earlier --json files instead of solving",
    )
    return ap


def _redraw_from_json(a, command) -> None:
    """``--from-json``: print (and draw, and write) the rows of earlier runs, ridden again by
    ``--policy`` if given."""
    loaded = [json.load(open(f)) for f in a.from_json]
    rows = [r for d in loaded for r in d["rows"]]
    if a.policy:
        reride_rows(rows, a.policy)
    policies = list(rows[0]["policies"])
    for r in rows:
        print(_line(r, policies))
    if a.figure:
        _fill_paths([r for r in rows if abs(r["speed"] - a.figure_speed) < 1e-9])
        figure(rows, a.figure, a.figure_speed)
    if a.json:
        commands = [c for d in loaded for c in d.get("commands", [d.get("command")]) if c]
        with open(a.json, "w") as fh:
            json.dump({"commands": commands + [command], "rows": rows}, fh)


def main(argv=None) -> int:
    """The command line (module docstring); returns the exit status."""
    a = _parser().parse_args(argv)
    command = "python -m cpa_gym_agents path-ceiling " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    if a.from_json:
        _redraw_from_json(a, command)
        return 0
    a.policy = a.policy or list(DEFAULT_POLICIES)
    print(
        f"{'course':<12} {'speed':>5}  {'optimum RMS/max':>14}  "
        + "  ".join(a.policy)
        + "   (RMS lateral m; * = did not finish)"
    )
    rows = ceiling_rows(a.courses, a.speeds, a.policy, math.radians(a.init_roll))
    if a.figure:
        figure(rows, a.figure, a.figure_speed)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"command": command, "rows": rows}, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
