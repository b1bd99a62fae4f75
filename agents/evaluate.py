"""Evaluate policies on the CPA bicycle tasks and compare them.

    python -m agents.evaluate --policy passive|lqr|lqr-nominal|PATH [...] [--env ID] \
        [--params FILE.json] --episodes N --seed S [--speeds V1 V2 ...] [--max-roll DEG] \
        [--json OUT] [--plot PNG] [--strip PNG]
    python -m agents.evaluate --atlas OUT.png [--policy ...] [--episodes N] [--speeds ...] \
        [--rolls DEG ...]
    python -m agents.evaluate --compare A.json B.json ... [--plot PNG]

Two measures per episode, reported side by side:

* *survived*: the episode reached its time limit (no capsize, no constraint singularity);
* *balanced* (the ``success`` of the reports): it survived, its RMS roll over the last
  ``BALANCE_WINDOW`` (2 s) is at most ``BALANCE_MAX_RMS_ROLL_DEG`` (2 degrees), its mean
  speed over the same window is within ``BALANCE_SPEED_TOL`` (5 %) of the target, and its
  RMS heading error over the same window (``heading_rms_deg``) is at most
  ``BALANCE_MAX_RMS_HEADING_DEG`` (5 degrees): against the commanded heading where the task
  has one (``info["target_heading"]``, the -v1 tasks), else against the heading at reset.

The heading criterion is there because a steady turn is an equilibrium too: a policy can stay
upright below the weave speed by riding circles (the -v0 full-range policy does at 0.56 and
0.8 m/s: 0 % balanced there from +-3 degrees, every episode survived), which is not the
straight upright running whose loss of stability defines the weave speed. A steady turn at
1 degree of steer at 0.8 m/s turns at 1 degree/s (the linearised yaw rate
v cos(lambda) psi / w), so it ends 8-10 degrees off in the last 2 s of an episode and fails.

Why these: just below the weave speed the passive bicycle settles onto the stable weave limit
cycle of its Hopf bifurcation (at 0.95 x the weave speed: 12-14 degrees RMS roll, a period of
about 4.2 s), which neither falls nor drifts off the target speed in 10 s, so survival alone
calls it ridden. On 200 default episodes the RMS roll over the last 2 s is ~0 for the LQR,
0.54 degrees on average for the shipped PPO (at most 1.84, near 0.95 x the weave speed, where
it leaves a small weave of its own), and at least 3.9 for every passive episode that survives:
2 degrees separates them, and is a sixth of the limit cycle's weave. The last 2 s judge the state
the episode ends in, not the transient of the initial perturbation, and are about half a
weave period, over which the mean square of a sinusoid is half its squared amplitude whatever
its phase, so a weave cannot pass by being caught near a zero crossing. The speed is judged on
the same window: an episode starts at its target speed, so a whole-episode mean would hide a
late drift (e.g. speeding up towards the self-stable range). The old condition "the speed
never exceeds the weave speed" is gone: with targets at most 0.95 x the weave speed, the 5 %
window keeps the final mean speed below it anyway, and it made any task with targets above
the weave speed unwinnable.

Evaluation runs on the task's native vector env (``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``), ``batch`` episodes at a time with one batched
policy call per step; episode k is reset with seed ``seed + k`` (``seed + k + i * episodes``
for the i-th of ``speeds``), so the results are bitwise those of single envs stepped in a
Python loop with the same batched policy calls. ``--max-roll`` sets the largest *initial*
roll (degrees; uniform within plus/minus it), not the capsize threshold.

The atlas (``--atlas OUT.png``, and ``OUT.json`` beside it) is the balanced rate of each
policy (by default the shipped ones, LQR and passive) over target speed x initial roll, with
the weave speed and the steer-only balancing limit marked; its cells at initial roll R are
the evaluation of ``--speeds ... --max-roll R`` with the same seeds.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from cpa_gym import STATE_NAMES
from cpa_gym.envs.task import wrap_angle

from .tasks import (DEFAULT_ENV_ID, TaskInfo, check_env_id, env_ids, make_env, make_vec_env,
                    steer_only_limit, task_info)

__all__ = ["evaluate", "policy_env_kwargs", "policy_task", "describe_run", "trajectories",
           "trajectory_plot", "TRAJECTORY_SPEEDS", "episode_result", "summarize", "make_policy",
           "format_table", "format_speed_table", "make_report", "write_report", "read_report",
           "success_plot", "episode_strip", "atlas", "atlas_plot", "BALANCE_WINDOW",
           "BALANCE_MAX_RMS_ROLL_DEG", "BALANCE_SPEED_TOL", "BALANCE_MAX_RMS_HEADING_DEG",
           "ATLAS_SPEEDS", "ATLAS_ROLLS_DEG"]

BALANCE_WINDOW = 2.0              # s, the end of the episode that is judged
BALANCE_MAX_RMS_ROLL_DEG = 2.0    # degrees, RMS roll over that window
BALANCE_SPEED_TOL = 0.05          # relative error of the mean speed over that window
BALANCE_MAX_RMS_HEADING_DEG = 5.0  # degrees, RMS heading error over that window

ATLAS_SPEEDS = (0.55, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88)   # m/s
ATLAS_ROLLS_DEG = (3.0, 10.0, 20.0)
TRAJECTORY_SPEEDS = (0.6, 1.2, 2.4)   # m/s

_ROLL = STATE_NAMES.index("alpha")
DEFAULT_BATCH = 500


# --------------------------------------------------------------------------- policies
def make_policy(spec: str, env, trust_pickle: bool = False):
    """``passive`` or ``lqr`` (for the task of ``env``), else the path of a trained policy
    (``trust_pickle``: see ``load_policy``)."""
    from .baselines import BASELINES, make_baseline

    if spec in BASELINES:
        return make_baseline(spec, env)
    from .policies import load_policy

    return load_policy(spec, trust_pickle=trust_pickle)


def policy_task(specs) -> str | None:
    """The task the first trained policy of ``specs`` was trained on (its run's
    ``meta.json`` ``env_id``), None if none says."""
    from .baselines import BASELINES

    for spec in specs:
        if spec in BASELINES:
            continue
        from .rundir import META

        p = Path(spec)
        meta = (p if p.is_dir() else p.parent) / META
        try:
            env_id = json.loads(meta.read_text()).get("env_id")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(env_id, str):
            return env_id
    return None


def policy_env_kwargs(policy, env_kwargs: dict | None) -> dict:
    """``env_kwargs`` plus the keywords ``policy``'s observation needs (its ``env_kwargs``,
    e.g. ``{"observe_params": True}``); ValueError where the two disagree."""
    kw = dict(env_kwargs or {})
    for k, v in (getattr(policy, "env_kwargs", None) or {}).items():
        if k in kw and kw[k] != v:
            raise ValueError(f"policy {getattr(policy, 'name', policy)!r} needs the env "
                             f"keyword {k}={v!r} (what it was trained to observe), but the "
                             f"env keywords say {k}={kw[k]!r}")
        kw[k] = v
    return kw


# --------------------------------------------------------------------------- episodes
def episode_result(seed: int, target: float, roll, speed, actions, reason: str,
                   task: TaskInfo, heading_error=None) -> dict:
    """The measures of one episode from its per-step roll (rad), speed (m/s), actions
    (steps x 2, as sent) and heading error (rad, wrapped to (-pi, pi]: against the commanded
    heading, or the heading at reset), all of the steps the episode ran. Without
    ``heading_error`` (None) the heading criterion is not applied and ``heading_rms_deg`` is
    nan."""
    roll, speed = np.asarray(roll, np.float64), np.asarray(speed, np.float64)
    n = roll.shape[0]
    w = min(n, max(1, int(round(BALANCE_WINDOW / task.dt))))
    a = np.clip(np.asarray(actions, np.float64).reshape(n, 2), -1.0, 1.0)
    survived = reason == "time_limit"
    final_rms = math.degrees(math.sqrt(float(np.mean(roll[n - w:] ** 2)))) if n else math.nan
    final_v = float(np.mean(speed[n - w:])) if n else math.nan
    heading_rms = math.nan
    if heading_error is not None:
        he = np.asarray(heading_error, np.float64)
        if he.shape != (n,):
            raise ValueError(f"heading_error must have one value per step ({n}), got shape "
                             f"{he.shape}")
        heading_rms = math.degrees(math.sqrt(float(np.mean(he[n - w:] ** 2)))) if n \
            else math.nan
    heading_ok = heading_error is None or heading_rms <= BALANCE_MAX_RMS_HEADING_DEG
    balanced = bool(survived and final_rms <= BALANCE_MAX_RMS_ROLL_DEG
                    and abs(final_v - target) <= BALANCE_SPEED_TOL * target and heading_ok)
    rms = (lambda x: math.sqrt(float(np.mean(x ** 2))) if n else math.nan)
    return dict(seed=int(seed), target_speed=float(target), success=balanced,
                survived=bool(survived), reason=reason, time_upright=n * task.dt,
                rms_roll_deg=math.degrees(rms(roll)), final_rms_roll_deg=final_rms,
                heading_rms_deg=heading_rms,
                mean_speed=float(np.mean(speed)) if n else math.nan, final_mean_speed=final_v,
                max_speed=float(np.max(speed)) if n else math.nan,
                rms_steer_torque=rms(a[:, 0]) * task.max_steer_torque,
                rms_wheel_torque=rms(a[:, 1]) * task.max_wheel_torque,
                weave_speed=task.weave_speed)


def _jobs(episodes, seed, speeds):
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)):
        raise TypeError(f"episodes must be an int, got {type(episodes).__name__}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if speeds is None:
        return [(seed + k, None) for k in range(episodes)]
    speeds = [float(v) for v in np.atleast_1d(np.asarray(speeds, dtype=np.float64))]
    for v in speeds:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"speeds must be positive and finite (m/s), got {v}")
    return [(seed + k + i * episodes, v) for i, v in enumerate(speeds) for k in range(episodes)]


class _Progress:
    """A tqdm bar in env steps (shown only when the work lasts more than 2 s)."""

    def __init__(self, progress, total: int, desc: str | None):
        self.own = progress is True
        if progress is True:
            from tqdm.auto import tqdm

            # disable=None: no bar when stderr is not a terminal (logs, CI, captured output)
            self.bar = tqdm(total=total, desc=desc, unit="step", unit_scale=True, delay=2.0,
                            file=sys.stderr, dynamic_ncols=True, leave=False, disable=None)
        else:
            self.bar = progress or None

    def update(self, n):
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        if self.own:
            self.bar.close()


def evaluate(policy, episodes: int, seed: int = 0, env_kwargs: dict | None = None,
             speeds=None, *, env_id: str | None = None, options: dict | None = None,
             batch: int = DEFAULT_BATCH, progress=False, desc: str | None = None) -> list[dict]:
    """Run ``episodes`` episodes (per target speed when ``speeds`` is given) of ``policy`` on
    ``env_id`` with ``env_kwargs``; one result dict per episode (see ``episode_result``).

    ``env_id`` None: the task the policy was trained on (``policy.env_id``), else
    ``DEFAULT_ENV_ID``. ``options``: reset options (scalars) for every episode, e.g.
    ``{"alpha": 0.2}``.
    ``progress``: True for a progress bar, or a tqdm bar to advance (in env steps)."""
    jobs = _jobs(episodes, seed, speeds)
    env_id = env_id or getattr(policy, "env_id", None) or DEFAULT_ENV_ID
    env_kwargs = policy_env_kwargs(policy, env_kwargs)
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    if options and "target_speed" in options and speeds is not None:
        raise ValueError("options['target_speed'] and speeds both set the target speed")
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)):
        raise TypeError(f"batch must be an int, got {type(batch).__name__}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    probe = make_vec_env(env_id, 1, env_kwargs)
    max_steps = task_info(probe).max_steps
    probe.close()
    bar = _Progress(progress, len(jobs) * max_steps, desc)
    results = []
    try:
        with _one_torch_thread():
            for start in range(0, len(jobs), batch):
                results += _run_batch(policy, jobs[start:start + batch], env_id, env_kwargs,
                                      options, bar)
    finally:
        bar.close()
    return results


@contextlib.contextmanager
def _one_torch_thread():
    """A policy network of this size on a few hundred rows is 25x faster on one thread than
    on two busy cores (thread hand-offs dominate), and training uses one thread too, so
    evaluation does not depend on the core count."""
    torch = sys.modules.get("torch")     # only if a policy brought it in
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_batch(policy, jobs, env_id, env_kwargs, options, bar) -> list[dict]:
    n = len(jobs)
    venv = make_vec_env(env_id, n, env_kwargs)
    task = task_info(venv)
    opts = dict(options or {})
    if jobs[0][1] is not None:
        opts["target_speed"] = np.array([v for _, v in jobs])
    obs, info = venv.reset(seed=[s for s, _ in jobs], options=opts or None)
    targets = np.asarray(info["target_speed"], np.float64).copy()
    cap = task.max_steps
    roll, speed, heading = np.zeros((n, cap)), np.zeros((n, cap)), np.zeros((n, cap))
    commanded = "heading_error" in info
    heading0 = np.asarray(info["heading"], np.float64).copy()
    actions = np.zeros((n, cap, 2), np.float32)
    steps = np.zeros(n, dtype=np.int64)
    reasons = [""] * n
    alive = np.ones(n, bool)
    policy.reset(n)
    t = 0
    while alive.any():
        if t >= cap:
            raise RuntimeError(f"{env_id}: episodes ran past their {cap}-step time limit")
        act = np.asarray(policy.act(obs, episode_start=np.full(n, t == 0)), np.float32)
        # NEXT_STEP autoreset: a row whose episode ended is reset by this step; it stays out
        # of the record (alive is False) and its action is ignored.
        obs, _, _, _, info = venv.step(act)
        roll[alive, t] = info["state"][alive, _ROLL]
        speed[alive, t] = info["speed"][alive]
        heading[alive, t] = (info["heading_error"][alive] if commanded else
                             wrap_angle(info["heading"][alive] - heading0[alive]))
        actions[alive, t] = act[alive]
        t += 1
        if "_reason" in info:
            ended = np.asarray(info["_reason"], bool) & alive
            for i in np.flatnonzero(ended):
                reasons[i] = str(info["reason"][i])
                steps[i] = t
            alive &= ~ended
        bar.update(n)
    venv.close()
    bar.update(n * (cap - t))
    return [episode_result(s, targets[i], roll[i, :steps[i]], speed[i, :steps[i]],
                           actions[i, :steps[i]], reasons[i], task, heading[i, :steps[i]])
            for i, (s, _) in enumerate(jobs)]


# --------------------------------------------------------------------------- reports
def summarize(results: list[dict]) -> dict:
    """Means over episodes, overall and per target speed: ``success`` (balanced) and
    ``survival`` are fractions in [0, 1]."""
    def agg(rs):
        m = (lambda k: float(np.mean([r[k] for r in rs])))
        return dict(episodes=len(rs), success=m("success"), survival=m("survived"),
                    time_upright=m("time_upright"), rms_roll_deg=m("rms_roll_deg"),
                    final_rms_roll_deg=float(np.mean([r["final_rms_roll_deg"] for r in rs
                                                      if r["survived"]] or [math.nan])),
                    heading_rms_deg=float(np.mean([r.get("heading_rms_deg", math.nan)
                                                   for r in rs if r["survived"]]
                                                  or [math.nan])),
                    rms_steer_torque=m("rms_steer_torque"),
                    rms_wheel_torque=m("rms_wheel_torque"))
    by_speed = {}
    for r in results:
        by_speed.setdefault(round(r["target_speed"], 6), []).append(r)
    return dict(overall=agg(results),
                by_speed={str(k): agg(v) for k, v in sorted(by_speed.items())})


def format_table(summaries: dict) -> str:
    """One line per policy of ``{name: summarize(...)}``: rates over episodes, mean time
    upright (s), RMS roll over the episode and over its last 2 s (degrees), RMS heading error
    over the last 2 s (degrees) and RMS torques (N m); the last-2-s columns average the
    episodes that survived."""
    head = (f"{'policy':<12} {'episodes':>8} {'balanced':>8} {'survived':>8} "
            f"{'upright s':>9} {'roll deg':>8} {'last 2 s':>8} {'hdg last 2 s':>12} "
            f"{'Ts N m':>7} {'Tr N m':>7}")
    lines = [head, "-" * len(head)]
    fmt = (lambda x, w: f"{'-':>{w}}" if not math.isfinite(x) else f"{x:>{w}.2f}")
    for name, s in summaries.items():
        o = s["overall"]
        lines.append(f"{name:<12} {o['episodes']:>8d} {o['success']:>8.1%} {o['survival']:>8.1%} "
                     f"{o['time_upright']:>9.2f} {o['rms_roll_deg']:>8.2f} "
                     f"{fmt(o['final_rms_roll_deg'], 8)} "
                     f"{fmt(o.get('heading_rms_deg', math.nan), 12)} "
                     f"{o['rms_steer_torque']:>7.3f} {o['rms_wheel_torque']:>7.3f}")
    return "\n".join(lines)


def format_speed_table(summaries: dict) -> str:
    """Balanced / survived per target speed (rows) and policy (columns)."""
    names = list(summaries)
    speeds = sorted({k for s in summaries.values() for k in s["by_speed"]}, key=float)
    head = f"{'target m/s':>10} " + " ".join(f"{n + ' bal/surv':>22}" for n in names)
    lines = [head, "-" * len(head)]
    for v in speeds:
        cells = []
        for n in names:
            s = summaries[n]["by_speed"].get(v)
            cells.append(f"{'':>22}" if s is None else
                         f"{s['success']:>10.1%} / {s['survival']:>7.1%}  ")
        lines.append(f"{float(v):>10.3f} " + " ".join(cells))
    return "\n".join(lines)


def make_report(reports: dict, **context) -> dict:
    """The JSON layout of ``--json`` and train.py's eval.json: ``context`` (env_id, seed,
    ...) and, per policy, its summary and per-episode results."""
    return dict(context, policies={name: dict(summary=summarize(rs), episodes=rs)
                                   for name, rs in reports.items()})


def write_report(path: Path, report: dict) -> None:
    from .rundir import atomic_write

    atomic_write(Path(path), lambda p: p.write_text(json.dumps(report, indent=1, default=str)))


def read_report(path: Path) -> tuple[dict, dict]:
    """(context, {policy: episodes}) of a report written by ``write_report``."""
    d = json.loads(Path(path).read_text())
    if not isinstance(d, dict) or "policies" not in d:
        raise ValueError(f"{path} is not an evaluation report (no 'policies')")
    context = {k: v for k, v in d.items() if k != "policies"}
    return context, {k: v["episodes"] for k, v in d["policies"].items()}


# --------------------------------------------------------------------------- figures
def _mark_speeds(ax, weave_speed=None, steer_only=None, y=0.5):
    for v, label in ((weave_speed, " weave speed"), (steer_only, " steer-only limit")):
        if v is not None and math.isfinite(v):
            ax.axvline(v, color="k", ls="--", lw=1)
            ax.text(v, y, label, rotation=90, va="center", ha="right", fontsize=8)


def success_plot(reports: dict, png, weave_speed=None, n_bins: int = 8, steer_only=None,
                 title: str | None = None) -> None:
    """Balanced (solid) and survival (dotted) rate against target speed, per policy.
    ``reports`` maps a policy name to its list of episode results."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    all_v = np.concatenate([[r["target_speed"] for r in rs] for rs in reports.values()])
    distinct = np.unique(np.round(all_v, 6))
    edges = None if distinct.size <= 12 else np.linspace(all_v.min(), all_v.max(), n_bins + 1)
    def rate(v, s):
        if edges is None:
            xs = np.unique(np.round(v, 6))
            return xs, [s[np.isclose(v, x, atol=1e-6)].mean() for x in xs]
        idx = np.clip(np.digitize(v, edges) - 1, 0, n_bins - 1)
        return (0.5 * (edges[1:] + edges[:-1]),
                [s[idx == b].mean() if np.any(idx == b) else np.nan for b in range(n_bins)])

    for name, rs in reports.items():
        v = np.array([r["target_speed"] for r in rs])
        (line,) = ax.plot(*rate(v, np.array([r["success"] for r in rs], float)), "o-",
                          label=name, ms=4)
        ax.plot(*rate(v, np.array([r["survived"] for r in rs], float)), "o:", ms=3,
                color=line.get_color())
    _mark_speeds(ax, weave_speed, steer_only)
    ax.set_xlabel("target speed (m/s)")
    ax.set_ylabel("rate (solid: balanced, dotted: survived)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or "balanced and survival rate against target speed")
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def episode_strip(policy, png, seed: int = 0, env_kwargs=None, n_frames: int = 6, *,
                  env_id: str = DEFAULT_ENV_ID) -> None:
    """A strip of rendered frames of one episode (rgb_array), evenly spaced in time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = make_env(env_id, policy_env_kwargs(policy, env_kwargs), render_mode="rgb_array")
    task = task_info(env)
    obs, _ = env.reset(seed=seed)
    policy.reset(1)
    frames, t = [env.render()], [0.0]
    every = max(1, task.max_steps // (n_frames - 1))
    for k in range(1, task.max_steps + 1):
        obs, _, term, trunc, info = env.step(policy.act(obs, [k == 1])[0])
        if k % every == 0 or term or trunc:
            frames.append(env.render())
            t.append(k * task.dt)
        if term or trunc:
            break
    env.close()
    frames = frames[:n_frames]
    fig, axes = plt.subplots(1, len(frames), figsize=(3 * len(frames), 3.2))
    for ax, fr, tt in zip(np.atleast_1d(axes), frames, t):
        ax.imshow(fr)
        ax.set_title(f"t = {tt:.1f} s")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------- atlas
def atlas(policies: dict, episodes: int, seed: int, speeds=ATLAS_SPEEDS,
          rolls_deg=ATLAS_ROLLS_DEG, env_id: str = DEFAULT_ENV_ID, env_kwargs=None,
          progress=False, options: dict | None = None) -> dict:
    """Balanced and survival rate of each policy (``{name: policy}``) per initial roll
    (``init_roll``, degrees) and target speed; the same seeds in every cell row."""
    speeds = [float(v) for v in speeds]
    rolls_deg = [float(r) for r in rolls_deg]
    kw = dict(env_kwargs or {})
    probe = make_env(env_id, kw)
    task = task_info(probe)
    probe.close()
    total = len(policies) * len(rolls_deg) * len(speeds) * episodes * task.max_steps
    bar = _Progress(progress, total, "atlas")
    out = dict(env_id=env_id, env_kwargs=kw, options=dict(options or {}), seed=seed,
               episodes_per_cell=episodes,
               speeds=speeds, rolls_deg=rolls_deg, weave_speed=task.weave_speed,
               steer_only_limit=steer_only_limit(task), policies={})
    try:
        for name, policy in policies.items():
            rows = {"success": [], "survival": []}
            for roll in rolls_deg:
                res = evaluate(policy, episodes, seed, {**kw, "init_roll": math.radians(roll)},
                               speeds, env_id=env_id, progress=bar.bar, options=options)
                by = summarize(res)["by_speed"]
                cells = [by[str(round(v, 6))] for v in speeds]
                rows["success"].append([c["success"] for c in cells])
                rows["survival"].append([c["survival"] for c in cells])
            out["policies"][name] = rows
    finally:
        bar.close()
    return out


def atlas_plot(data: dict, png) -> None:
    """One heat map per policy: balanced rate (colour and %, survival in brackets) over
    target speed x initial roll, the weave speed and steer-only limit marked. The speed axis
    is numeric (cells span the midpoints between grid speeds) so the marks sit where they are."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.transforms import blended_transform_factory

    speeds, rolls = np.array(data["speeds"]), np.array(data["rolls_deg"])
    half = 0.5 * np.diff(speeds) if len(speeds) > 1 else np.array([0.25])
    xe = np.concatenate([[speeds[0] - half[0]], speeds[:-1] + half, [speeds[-1] + half[-1]]])
    ye = np.arange(len(rolls) + 1) - 0.5
    names = list(data["policies"])
    fig, axes = plt.subplots(len(names), 1, figsize=(12, 1.2 + 0.9 * len(rolls) * len(names)),
                             sharex=True, squeeze=False, layout="constrained")
    marks = [(v, label) for v, label in ((data.get("steer_only_limit"), "steer-only limit"),
                                         (data.get("weave_speed"), "weave speed"))
             if v is not None and math.isfinite(v)]
    lo = min([xe[0]] + [v - 0.1 for v, _ in marks])
    hi = max([xe[-1]] + [v + 0.1 for v, _ in marks])
    for k, (ax, name) in enumerate(zip(axes[:, 0], names)):
        s = np.array(data["policies"][name]["success"])
        sv = np.array(data["policies"][name]["survival"])
        mesh = ax.pcolormesh(xe, ye, s, cmap="RdYlGn", vmin=0, vmax=1, shading="flat",
                             edgecolors="w", linewidth=0.5)
        for j in range(len(rolls)):
            for i in range(len(speeds)):
                ax.text(speeds[i], j, f"{s[j, i]:.0%}\n({sv[j, i]:.0%})", ha="center",
                        va="center", fontsize=7, zorder=4,
                        bbox=dict(boxstyle="round,pad=0.15", fc="w", alpha=0.55, lw=0))
        for v, label in marks:
            ax.axvline(v, color="k", ls="--", lw=1.2)
            if k == 0:
                ax.text(v, 1.02, label, transform=blended_transform_factory(ax.transData,
                                                                             ax.transAxes),
                        ha="center", va="bottom", fontsize=8)
        ax.set_xlim(lo, hi)
        ax.set_yticks(range(len(rolls)), [f"±{r:g}°" for r in rolls])
        ax.set_ylabel("initial roll")
        ax.set_title(f"{name}: balanced (survived)", fontsize=10)
    axes[-1, 0].set_xlabel("target speed (m/s)")
    axes[-1, 0].set_xticks(speeds, [f"{v:g}" for v in speeds])
    fig.colorbar(mesh, ax=axes[:, 0].tolist(), label="balanced rate", shrink=0.8)
    fig.suptitle(f"{data['env_id']}: balanced rate, {data['episodes_per_cell']} episodes per "
                 f"cell (seeds from {data['seed']})")
    fig.savefig(png, dpi=120)
    plt.close(fig)


def describe_run(env_id, env_kwargs, task: TaskInfo, episodes, seed, speeds, options) -> str:
    """One line saying what an evaluation runs: task, starts, seeds and commanded heading."""
    import gymnasium as gym

    from cpa_gym.envs import TaskConfig

    kw = {**gym.spec(env_id).kwargs, **(env_kwargs or {})}
    roll = kw.get("init_roll", TaskConfig.default("init_roll"))
    n = episodes * (len(speeds) if speeds else 1)
    where = (f"at {', '.join(f'{v:g}' for v in speeds)} m/s" if speeds else
             f"targets in [{task.target_speeds[0]:.3g}, {task.target_speeds[1]:.3g}] m/s")
    head = "heading at reset" if not task.heading_task else "commanded heading 0 deg"
    if options and "target_heading" in options:
        head = f"commanded heading {math.degrees(options['target_heading']):+g} deg"
    return (f"{env_id}: {episodes} episodes {'per speed ' if speeds else ''}{where}, initial "
            f"roll uniform in +-{math.degrees(roll):g} deg, seeds {seed}..{seed + n - 1}; "
            f"balanced = survived {task.max_steps * task.dt:g} s, last {BALANCE_WINDOW:g} s: "
            f"RMS roll <= {BALANCE_MAX_RMS_ROLL_DEG:g} deg, mean speed within "
            f"{BALANCE_SPEED_TOL:.0%}, RMS heading error <= {BALANCE_MAX_RMS_HEADING_DEG:g} "
            f"deg ({head})")


def trajectories(policy, speeds, seed: int = 0, env_id: str = DEFAULT_ENV_ID,
                 env_kwargs=None, options=None) -> list[dict]:
    """One episode of ``policy`` per target speed (seed ``seed + i``): the rear contact's
    (x, y) per step (m), the commanded heading (rad) and how the episode ended."""
    out = []
    kw = policy_env_kwargs(policy, env_kwargs)
    for i, v in enumerate(speeds):
        venv = make_vec_env(env_id, 1, kw)
        obs, info = venv.reset(seed=seed + i, options={**(options or {}),
                                                        "target_speed": float(v)})
        policy.reset(1)
        xy, reason, t = [np.asarray(info["position"][0], float)], "", 0
        head = float(np.asarray(info.get("target_heading", info["heading"]))[0])
        while not reason:
            obs, _, term, trunc, info = venv.step(
                np.asarray(policy.act(obs, episode_start=np.array([t == 0])), np.float32))
            xy.append(np.asarray(info["position"][0], float))
            t += 1
            if term[0] or trunc[0]:
                reason = str(info["reason"][0])
        venv.close()
        out.append(dict(speed=float(v), xy=np.array(xy), reason=reason, heading=head,
                        seed=seed + i))
    return out


def trajectory_plot(policies: dict, png, speeds=TRAJECTORY_SPEEDS, seed: int = 0,
                    env_id: str = DEFAULT_ENV_ID, env_kwargs=None, options=None) -> None:
    """Top view (x, y) of one episode of each policy (``{name: policy}``) per target speed,
    one panel per speed, with the commanded heading's line from the start."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {name: trajectories(p, speeds, seed, env_id, env_kwargs, options)
            for name, p in policies.items()}
    fig, axes = plt.subplots(1, len(speeds), figsize=(4.2 * len(speeds), 4.2), squeeze=False)
    for j, (ax, v) in enumerate(zip(axes[0], speeds)):
        span = 1.0
        for name, rs in runs.items():
            r = rs[j]
            (line,) = ax.plot(r["xy"][:, 0], r["xy"][:, 1], lw=1.5,
                              label=f"{name} ({r['reason']})")
            ax.plot(*r["xy"][-1], "o", color=line.get_color(), ms=4)
            span = max(span, float(np.ptp(r["xy"], axis=0).max()))
        h = next(iter(runs.values()))[j]["heading"]
        ax.plot([0, span * math.cos(h)], [0, span * math.sin(h)], "k--", lw=0.8,
                label="commanded heading")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{v:g} m/s")
        ax.set_xlabel("x (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[0, 0].set_ylabel("y (m)")
    fig.suptitle(f"{env_id}: top view of one episode per policy (seeds from {seed})")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- CLI
def json_object(text: str) -> dict:
    """argparse type of ``--env-kwargs``: a JSON object."""
    try:
        v = json.loads(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object {{...}}, got {text!r}")
    return v


def one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def check_task(ap, env_id, env_kwargs, flag="--env-kwargs"):
    """Build the task once, turning a bad id or keyword into an argparse error."""
    import gymnasium as gym

    try:
        check_env_id(env_id)
    except (TypeError, ValueError) as e:
        ap.error(f"--env: {one_line(e)}")
    try:
        return make_env(env_id, env_kwargs)
    except (TypeError, ValueError, gym.error.Error) as e:
        ap.error(f"{flag}: {one_line(e)}")


def _policy_name(spec, policy, taken) -> str:
    from .baselines import BASELINES

    from .policies import PRETRAINED_DIR

    name = spec if spec in BASELINES else getattr(policy, "name", "trained")
    try:                                  # a shipped policy goes by its folder's name
        rel = Path(spec).resolve().relative_to(PRETRAINED_DIR.resolve())
        name = rel.as_posix()
    except (ValueError, OSError):
        pass
    return name if name not in taken else str(spec)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m agents.evaluate",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", nargs="+", metavar="P",
                    help="passive, lqr, or the path of a trained run / model file")
    ap.add_argument("--env", metavar="ID",
                    help=f"task id ({', '.join(env_ids())}); default: the task the first "
                         f"trained policy was trained on (its meta.json), else "
                         f"{DEFAULT_ENV_ID}")
    ap.add_argument("--target-heading", type=float, metavar="DEG",
                    help="commanded heading, degrees left of the heading at reset (tasks with "
                         "a commanded heading: the -v1 tasks)")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="load SB3 .zip/.pkl policy files (pickles: loading one runs the code "
                         "it holds; only for files from a source you trust)")
    ap.add_argument("--trajectories", type=Path, metavar="PNG",
                    help="top view (x, y) of one episode per policy at each of --speeds "
                         f"(default {TRAJECTORY_SPEEDS} m/s)")
    ap.add_argument("--episodes", type=int,
                    help="episodes (per target speed; per atlas cell); default 100, atlas 40")
    ap.add_argument("--seed", type=int, default=10_000, help="episode k uses seed + k")
    ap.add_argument("--speeds", type=float, nargs="+", metavar="V", help="target speeds, m/s")
    ap.add_argument("--max-roll", type=float, metavar="DEG",
                    help="largest initial roll perturbation, degrees")
    ap.add_argument("--rolls", type=float, nargs="+", metavar="DEG",
                    help=f"atlas initial rolls, degrees (default {ATLAS_ROLLS_DEG})")
    ap.add_argument("--env-kwargs", type=json_object, default={}, metavar="JSON",
                    help="JSON object of environment keywords")
    ap.add_argument("--params", type=Path, metavar="FILE.json",
                    help="ride this bicycle (BicycleParameters.save_json's file) instead of "
                         "the task's; lqr is designed for it, lqr-nominal is not")
    ap.add_argument("--json", type=Path, help="write per-episode results and summary here")
    ap.add_argument("--plot", type=Path, help="PNG of balanced/survival rate against speed")
    ap.add_argument("--strip", type=Path, help="PNG strip of frames of one episode")
    ap.add_argument("--compare", type=Path, nargs="+", help="report JSON files to plot together")
    ap.add_argument("--atlas", type=Path, metavar="PNG",
                    help="balanced-rate atlas over target speed x initial roll (+ JSON beside)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)

    if a.compare:
        reports, weave = {}, None
        for f in a.compare:
            try:
                ctx, rs = read_report(f)
            except (OSError, ValueError, KeyError) as e:
                ap.error(f"--compare: {one_line(e)}")
            reports.update(rs)
            weave = weave or ctx.get("weave_speed")
        if a.plot:
            success_plot(reports, a.plot, weave)
        print(format_table({k: summarize(v) for k, v in reports.items()}))
        return 0
    if a.episodes is not None and a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.atlas is None and not a.policy:
        ap.error("--policy is required (or use --atlas or --compare)")
    kw = dict(a.env_kwargs)
    if a.params is not None:
        if "params" in kw:
            ap.error("--params: the bicycle is also set in --env-kwargs; give it once")
        from cpa_gym import BicycleParameters

        try:
            kw["params"] = BicycleParameters.load_json(a.params)
        except (OSError, ValueError, TypeError, KeyError) as e:
            ap.error(f"--params: {a.params}: {one_line(e)}")
    specs = list(a.policy or [])
    if a.atlas is not None and not specs:
        from .baselines import BASELINES
        from .policies import shipped_policies

        # lqr-nominal is lqr on the nominal bicycle: listed only for another bicycle.
        specs = [str(p) for p in shipped_policies().values()] + [
            b for b in BASELINES if b != "lqr-nominal" or "params" in kw]
    if a.env is None:
        a.env = policy_task(specs) or DEFAULT_ENV_ID
    probe = check_task(ap, a.env, kw)
    options = None
    if a.target_heading is not None:
        if not math.isfinite(a.target_heading):
            ap.error(f"--target-heading must be a finite number of degrees, got "
                     f"{a.target_heading}")
        if not task_info(probe).heading_task:
            ap.error(f"--target-heading: {a.env} has no commanded heading (use a -v1 task, "
                     f"or --env-kwargs '{{\"heading_command\": \"hold\"}}')")
        # The heading at reset is 0 (the env starts every episode at x = y = theta = 0).
        options = {"target_heading": math.radians(a.target_heading)}
    if a.max_roll is not None:
        if not math.isfinite(a.max_roll) or a.max_roll < 0:
            ap.error(f"--max-roll must be a non-negative number of degrees, got {a.max_roll}")
        kw["init_roll"] = math.radians(a.max_roll)
        probe = check_task(ap, a.env, kw, f"--max-roll {a.max_roll:g} degrees "
                                          f"(init_roll {kw['init_roll']:.4g} rad)")
    lo, hi = task_info(probe).target_speeds
    for v in a.speeds or ():
        try:
            _jobs(1, 0, [v])
            probe.reset(seed=0, options={"target_speed": v})
        except (TypeError, ValueError) as e:
            ap.error(f"--speeds: {v:g} m/s: {one_line(e)}")
        if not lo - 5e-3 <= v <= hi + 5e-3:     # the grids round the range's ends to 0.01
            print(f"warning: --speeds {v:g} m/s lies outside {a.env}'s target range "
                  f"[{lo:.3f}, {hi:.3f}] m/s; evaluated anyway", file=sys.stderr)
    for r in a.rolls or ():
        try:
            make_env(a.env, {**kw, "init_roll": math.radians(r)}).close()
        except (TypeError, ValueError, OverflowError) as e:
            ap.error(f"--rolls: {r:g} degrees (init_roll {math.radians(r):.4g} rad): "
                     f"{one_line(e)}")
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
        policies[_policy_name(spec, pol, policies)] = pol
    task = task_info(probe)
    progress = not a.no_progress

    if a.atlas is not None:
        data = atlas(policies, a.episodes or 40, a.seed, a.speeds or ATLAS_SPEEDS,
                     a.rolls or ATLAS_ROLLS_DEG, a.env, kw, progress=progress,
                     options=options)
        a.atlas.parent.mkdir(parents=True, exist_ok=True)
        atlas_plot(data, a.atlas)
        jpath = a.atlas.with_suffix(".json")
        from .rundir import atomic_write

        atomic_write(jpath, lambda p: p.write_text(json.dumps(data, indent=1)))
        for name, rows in data["policies"].items():
            print(f"{name}: balanced rate per target speed {data['speeds']} m/s")
            for roll, s, sv in zip(data["rolls_deg"], rows["success"], rows["survival"]):
                print(f"  ±{roll:g}°: " + " ".join(f"{x:4.0%}({y:.0%})" for x, y in zip(s, sv)))
        print(f"wrote {a.atlas} and {jpath}")
        return 0

    if a.trajectories is not None:
        trajectory_plot(policies, a.trajectories, a.speeds or TRAJECTORY_SPEEDS, a.seed,
                        env_id=a.env, env_kwargs=kw, options=options)
        print(f"wrote {a.trajectories}")
        if not (a.json or a.plot or a.strip or a.episodes):
            return 0
    episodes = a.episodes or 100
    print(describe_run(a.env, kw, task, episodes, a.seed, a.speeds, options))
    reports = {name: evaluate(pol, episodes, a.seed, kw, a.speeds, env_id=a.env,
                              progress=progress, desc=name, options=options)
               for name, pol in policies.items()}
    summaries = {k: summarize(v) for k, v in reports.items()}
    print(format_table(summaries))
    if a.speeds:
        print(format_speed_table(summaries))
    if a.json:
        if a.params is not None:       # the file's name and its values, not the object
            kw = {**kw, "params": {"file": str(a.params), **kw["params"].to_dict()}}
        write_report(a.json, make_report(reports, env_id=a.env, env_kwargs=kw, seed=a.seed,
                                         episodes_per_speed=episodes, speeds=a.speeds,
                                         weave_speed=task.weave_speed,
                                         options=options or {}))
    if a.plot:
        success_plot(reports, a.plot, task.weave_speed, title=a.env)
    if a.strip:
        episode_strip(next(iter(policies.values())), a.strip, a.seed, kw, env_id=a.env)
    return 0


if __name__ == "__main__":
    sys.exit(main())
