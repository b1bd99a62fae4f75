"""Evaluation on the path task (``CPABicyclePath-v0``): completion, lateral and heading
errors and time, per course and target speed, and the top-view figure of the courses.

``evaluate_path`` runs a batch of episodes of one course and one speed in the native vector
env (one compiled call per step for the whole batch; episode j is seeded ``seed + j``, so
any policy meets the same starts). ``agents.evaluate --env CPABicyclePath-v0 --course NAME``
prints ``path_table``; ``path_figure`` draws the four named courses with traces.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cpa_gym.envs.courses import COURSE_NAMES, named_course
from cpa_gym.envs.path import FINISHED

from .tasks import make_vec_env

__all__ = ["PATH_ENV_ID", "PathResult", "evaluate_path", "evaluate_paths", "path_table", "path_figure",
           "PATH_SPEEDS", "path_targets_met", "targets_report"]

PATH_ENV_ID = "CPABicyclePath-v0"
#: The speeds of the path targets (m/s), and the lowest of the full range reported beside.
PATH_SPEEDS = (0.56, 0.8, 1.5, 2.5, 3.5)
#: The targets: completion per course and speed, RMS lateral error over the course (m).
TARGET_COMPLETION = 0.95
TARGET_RMS_LATERAL = {"straight": 0.15}
TARGET_RMS_LATERAL_OTHER = 0.25


@dataclasses.dataclass
class PathResult:
    """Episodes of one course at one target speed: per episode the end ``reason``, RMS and
    max lateral error (m) and RMS heading error to the tangent (rad) over the whole
    episode, its duration (s), and (with ``trace``) the rear-contact path."""

    course: str
    speed: float
    reasons: list
    rms_lateral: np.ndarray
    max_lateral: np.ndarray
    rms_heading: np.ndarray
    time: np.ndarray
    traces: list | None = None

    @property
    def episodes(self) -> int:
        """Number of episodes."""
        return len(self.reasons)

    @property
    def completion(self) -> float:
        """Fraction of episodes that reached the course's end."""
        return float(np.mean([r == FINISHED for r in self.reasons]))

    def summary(self) -> dict:
        """Means over the episodes (max for the max lateral error), as the tables print."""
        done = np.array([r == FINISHED for r in self.reasons])
        return {"course": self.course, "speed": self.speed, "episodes": self.episodes,
                "completion": self.completion,
                "rms_lateral_m": float(np.mean(self.rms_lateral)),
                "max_lateral_m": float(np.max(self.max_lateral)),
                "rms_heading_deg": float(np.degrees(np.mean(self.rms_heading))),
                "time_s": float(np.mean(self.time[done])) if done.any() else math.nan,
                "reasons": {r: self.reasons.count(r) for r in sorted(set(self.reasons))}}


def evaluate_path(policy, course: str, speed: float, episodes: int, seed: int,
                  env_kwargs: dict | None = None, trace: bool = False,
                  options: dict | None = None) -> PathResult:
    """``episodes`` episodes of ``policy`` on ``course`` at target ``speed`` (m/s), episode
    j seeded ``seed + j``; the errors are averaged over each whole episode."""
    return evaluate_paths(policy, [course], [speed], episodes, seed, env_kwargs, trace,
                          options)[(course, float(speed))]


def evaluate_paths(policy, courses, speeds, episodes: int, seed: int,
                   env_kwargs: dict | None = None, trace: bool = False,
                   options: dict | None = None) -> dict:
    """``evaluate_path`` for every course and speed, as one batch in one vector env (one
    compiled call and one policy call per step for all of them): {(course, speed):
    PathResult}. Episode j of every cell is seeded ``seed + j``. The environment gets the
    keywords the policy's observation needs (``policy_env_kwargs``: a longer ``preview``)."""
    from .episodes import _one_torch_thread, policy_env_kwargs

    env_kwargs = policy_env_kwargs(policy, env_kwargs)

    cells = [(c, float(v)) for c in courses for v in speeds]
    n = len(cells) * episodes
    row_course = [c for c, _ in cells for _ in range(episodes)]
    row_speed = np.array([v for _, v in cells for _ in range(episodes)])
    seeds = [seed + j for _ in cells for j in range(episodes)]
    env = make_vec_env(PATH_ENV_ID, n, env_kwargs)
    try:
        with _one_torch_thread():
            obs, info = env.reset(seed=seeds, options={**(options or {}),
                                                       "target_speed": row_speed,
                                                       "course": row_course})
            out = _ride_batch(policy, env, obs, n, trace)
    finally:
        env.close()
    reasons, rms_lat, max_lat, rms_head, t_end, paths = out
    results = {}
    for k, (c, v) in enumerate(cells):
        sl = slice(k * episodes, (k + 1) * episodes)
        results[(c, v)] = PathResult(c, v, reasons[sl], rms_lat[sl], max_lat[sl],
                                     rms_head[sl], t_end[sl],
                                     paths[sl] if trace else None)
    return results


def _ride_batch(policy, env, obs, n, trace):
    """Step every row until its episode ends; per row the end reason, RMS and max lateral
    error, RMS heading error, end time and (with ``trace``) the path."""
    policy.reset(n)
    live = np.ones(n, bool)
    start = np.ones(n, bool)
    sum_lat2, max_lat = np.zeros(n), np.zeros(n)
    sum_head2, steps = np.zeros(n), np.zeros(n)
    reasons = [""] * n
    t_end = np.zeros(n)
    paths = [[(0.0, 0.0)] for _ in range(n)] if trace else None
    while live.any():
        act = policy.act(obs, episode_start=start)
        start[:] = False
        obs, _, term, trunc, info = env.step(act)
        lat, head = info["lateral_error"], info["course_heading_error"]
        idx = np.flatnonzero(live)
        sum_lat2[idx] += lat[idx] ** 2
        sum_head2[idx] += head[idx] ** 2
        max_lat[idx] = np.maximum(max_lat[idx], np.abs(lat[idx]))
        steps[idx] += 1
        if trace:
            for i in idx:
                paths[i].append(tuple(info["position"][i]))
        ended = live & (term | trunc)
        for i in np.flatnonzero(ended):
            reasons[i] = str(info["reason"][i])
            t_end[i] = float(info["time"][i])
        live &= ~ended
    return (reasons, np.sqrt(sum_lat2 / steps), max_lat, np.sqrt(sum_head2 / steps), t_end,
            [np.array(p) for p in paths] if trace else None)


def path_targets_met(summary: dict, baseline: dict | None = None) -> bool:
    """Whether one (course, speed) summary meets the path targets (and is no worse than
    the baseline's summary on RMS lateral error, if given)."""
    lim = TARGET_RMS_LATERAL.get(summary["course"], TARGET_RMS_LATERAL_OTHER)
    ok = summary["completion"] >= TARGET_COMPLETION and summary["rms_lateral_m"] <= lim
    if baseline is not None:
        ok = ok and summary["rms_lateral_m"] <= baseline["rms_lateral_m"]
    return ok


def path_table(rows: dict[str, list[dict]]) -> str:
    """Markdown table: one row per policy, course and speed."""
    out = ["| policy | course | speed (m/s) | episodes | finished | RMS lateral (m) | "
           "max lateral (m) | RMS heading (deg) | time (s) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for name, summaries in rows.items():
        for s in summaries:
            out.append(f"| {name} | {s['course']} | {s['speed']:g} | {s['episodes']} | "
                       f"{100 * s['completion']:.0f} % | {s['rms_lateral_m']:.3f} | "
                       f"{s['max_lateral_m']:.2f} | {s['rms_heading_deg']:.1f} | "
                       f"{s['time_s']:.1f} |")
    return "\n".join(out)


def path_figure(traces: dict, out, speeds=(0.8, 2.5)) -> None:
    """Top view of the four named courses with the traces ``traces[(name, course, speed)]``
    (arrays (k, 2) of rear-contact positions), one panel per course."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    styles = {}
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    for ax, course in zip(axes.ravel(), COURSE_NAMES):
        c = named_course(course)
        inside = (c.s >= 0) & (c.s <= c.length)
        ax.plot(c.points[inside, 0], c.points[inside, 1], color="0.6", lw=6, alpha=0.5,
                label="course")
        for (name, crs, v), xy in traces.items():
            if crs != course:
                continue
            key = (name, v)
            if key not in styles:
                styles[key] = (colours[len(styles) % len(colours)])
            ax.plot(xy[:, 0], xy[:, 1], color=styles[key], lw=1.2,
                    ls="-" if v == speeds[0] else "--", label=f"{name}, {v:g} m/s")
        ax.set_title(course)
        if course == "circle":
            ax.set_aspect("equal", adjustable="datalim")
        else:                         # flat courses: y stretched so the errors show
            ax.set_ylim(-1.5, 3.5)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5))
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(out, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- CLI
#: First seed of the path evaluation's episodes (training and tuning never use these).
EVAL_SEED = 8_000_000


def _parser():
    import argparse
    from pathlib import Path

    from .policies import PRETRAINED_DIR

    ap = argparse.ArgumentParser(prog="python -m agents.evaluate --env CPABicyclePath-v0",
                                 description="Path following: completion, lateral and heading "
                                             "errors and time per course and speed.")
    ap.add_argument("--env", default=PATH_ENV_ID, choices=[PATH_ENV_ID])
    ap.add_argument("--policy", nargs="+", metavar="P",
                    default=[str(PRETRAINED_DIR / "path"), "path-lqr"],
                    help="policy or run directories, or baselines (default: the shipped path "
                         "policy and path-lqr)")
    ap.add_argument("--course", nargs="+", choices=COURSE_NAMES, default=list(COURSE_NAMES))
    ap.add_argument("--speeds", type=float, nargs="+", metavar="V", default=list(PATH_SPEEDS))
    ap.add_argument("--episodes", type=int, default=50, help="per course and speed")
    ap.add_argument("--seed", type=int, default=EVAL_SEED, help="episode j uses seed + j")
    ap.add_argument("--figure", type=Path, metavar="PNG",
                    help="top view of the courses with the first episode's trace of each "
                         "policy at 0.8 and 2.5 m/s")
    ap.add_argument("--json", type=Path, help="write the summaries here")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="allow loading pickled (.zip/.pkl) policies")
    return ap


def _policies(ap, a) -> dict:
    """The policies of ``--policy`` by report name, after checking the speeds."""
    from .evaluate import _policy_name, make_policy
    from .tasks import make_env

    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    probe = make_env(PATH_ENV_ID)
    lo, hi = probe.unwrapped.cfg.target_speeds
    for v in a.speeds:
        if not 0.0 < v:
            ap.error(f"--speeds must be positive, got {v:g}")
        if not lo - 1e-9 <= v <= hi + 1e-9:
            print(f"warning: {v:g} m/s lies outside the task's target range "
                  f"[{lo:.3g}, {hi:.3g}] m/s", flush=True)
    policies = {}
    for spec in a.policy:
        pol = make_policy(spec, probe, trust_pickle=a.trust_pickle)
        policies[_policy_name(spec, pol, list(policies))] = pol
    return policies


def targets_report(rows: dict) -> list[str]:
    """One line per policy other than path-lqr: where it misses the absolute targets, and
    where its RMS lateral error exceeds path-lqr's (0.56 m/s is reported, not judged)."""
    base = {(s["course"], s["speed"]): s for s in rows.get("path-lqr", [])}
    lines = []
    for name, summaries in rows.items():
        if name == "path-lqr":
            continue
        judged = [s for s in summaries if s["speed"] != 0.56]
        miss = [f"{s['course']} {s['speed']:g}" for s in judged if not path_targets_met(s)]
        worse = [f"{s['course']} {s['speed']:g}" for s in judged
                 if (s["course"], s["speed"]) in base
                 and s["rms_lateral_m"] > base[(s["course"], s["speed"])]["rms_lateral_m"]]
        lines.append(f"{name}: finished >= 95 % and RMS lateral <= 0.15 m (straight) / 0.25 m "
                     f"(others): {'met' if not miss else 'missed at ' + ', '.join(miss)}")
        if base:
            lines.append(f"{name}: RMS lateral <= path-lqr's: "
                         f"{'met' if not worse else 'missed at ' + ', '.join(worse)}")
    return lines


def main(argv=None) -> int:
    """``python -m agents.evaluate --env CPABicyclePath-v0 ...`` (or ``-m agents.path_eval``)."""
    import json
    import time

    from .train import cpu_model

    ap = _parser()
    a = ap.parse_args(argv)
    policies = _policies(ap, a)
    print(f"task {PATH_ENV_ID}; courses {', '.join(a.course)}; {a.episodes} episodes per "
          f"course and speed from +-3 deg starts, seeds {a.seed}..{a.seed + a.episodes - 1}; "
          f"errors averaged over each whole episode; finished = reached 40 m; "
          f"{cpu_model()}", flush=True)
    t0 = time.time()
    rows = {n: [] for n in policies}
    traces = {}
    for name, pol in policies.items():
        res = evaluate_paths(pol, a.course, a.speeds, a.episodes, a.seed,
                             trace=a.figure is not None)
        for (course, v), r in res.items():
            rows[name].append(r.summary())
            if r.traces and v in (0.8, 2.5):
                traces[(name, course, v)] = r.traces[0]
    print(path_table(rows))
    print("\n".join(targets_report(rows)))
    print(f"({time.time() - t0:.0f} s)")
    if a.figure is not None:
        path_figure(traces, a.figure)
        print(f"figure: {a.figure}")
    if a.json is not None:
        a.json.write_text(json.dumps({"env_id": PATH_ENV_ID, "seed": a.seed,
                                      "episodes": a.episodes, "summaries": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
