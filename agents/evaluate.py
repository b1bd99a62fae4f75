"""Evaluate policies on CPABicycle-v0 and compare them.

    python -m agents.evaluate --policy passive|lqr|PATH --episodes N --seed S \
        [--speeds V1 V2 ...] [--max-roll DEG] --json OUT [--plot PNG] [--strip PNG]
    python -m agents.evaluate --compare A.json B.json ... --plot PNG

An episode *succeeds* when it runs to its time limit, the forward speed never exceeds the
weave speed (the bicycle's lowest self-stable speed), and the mean speed is within 5% of the
target. Reported per episode and aggregated: success, time upright, RMS roll, control effort
(RMS steer and wheel torque). ``--speeds`` (m/s) evaluates ``--episodes`` episodes at each
target speed instead of drawing targets from the environment's default range. ``--max-roll``
sets the largest initial roll perturbation (degrees; the initial roll is uniform within
plus/minus it): it is not the capsize threshold, which stays the environment's.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import cpa_gym  # noqa: F401  (registers CPABicycle-v0)

__all__ = ["evaluate", "summarize", "make_policy", "success_plot", "episode_strip"]

SPEED_TOL = 0.05


def make_policy(spec: str, env):
    from .baselines import make_baseline

    if spec in ("passive", "lqr"):
        return make_baseline(spec, env)
    from .policies import load_policy

    return load_policy(spec)


def _make_env(env_kwargs, render_mode=None):
    return gym.make("CPABicycle-v0", render_mode=render_mode, **(env_kwargs or {})).unwrapped


def evaluate(policy, episodes: int, seed: int = 0, env_kwargs: dict | None = None,
             speeds=None, batch: int = 50) -> list[dict]:
    """Run ``episodes`` episodes (per speed when ``speeds`` is given), ``batch`` at a time
    with one batched policy call per step. Episode k uses reset seed ``seed + k``."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    jobs = [(seed + k, None) for k in range(episodes)] if speeds is None else [
        (seed + k + i * episodes, float(v)) for i, v in enumerate(speeds) for k in range(episodes)]
    results = []
    for start in range(0, len(jobs), batch):
        results += _run_batch(policy, jobs[start:start + batch], env_kwargs)
    return results


def _run_batch(policy, jobs, env_kwargs):
    envs = [_make_env(env_kwargs) for _ in jobs]
    obs = np.stack([e.reset(seed=s, options=None if v is None else {"target_speed": v})[0]
                    for e, (s, v) in zip(envs, jobs)])
    n = len(envs)
    weave = envs[0].cfg.weave_speed
    max_ts, max_tr = envs[0].cfg.max_steer_torque, envs[0].cfg.max_wheel_torque
    rec = [dict(seed=s, target_speed=float(e.target_speed), steps=0, roll2=0.0, ts2=0.0,
                tr2=0.0, vsum=0.0, vmax=-math.inf, reason=None) for e, (s, _) in zip(envs, jobs)]
    alive = np.ones(n, bool)
    start = np.ones(n, bool)
    policy.reset(n)
    while alive.any():
        act = policy.predict(obs, episode_start=start)
        start[:] = False
        for i in np.flatnonzero(alive):
            o, _, term, trunc, info = envs[i].step(act[i])
            obs[i] = o
            r = rec[i]
            r["steps"] += 1
            a = np.clip(act[i], -1, 1)
            r["roll2"] += info["state"][4] ** 2
            r["ts2"] += (a[0] * max_ts) ** 2
            r["tr2"] += (a[1] * max_tr) ** 2
            r["vsum"] += info["speed"]
            r["vmax"] = max(r["vmax"], info["speed"])
            if term or trunc:
                r["reason"] = info["reason"]
                alive[i] = False
    out = []
    dt = envs[0].dt
    for e, r in zip(envs, rec):
        k = max(r["steps"], 1)
        mean_v = r["vsum"] / k
        ok = (r["reason"] == "time_limit" and r["vmax"] <= weave
              and abs(mean_v - r["target_speed"]) <= SPEED_TOL * r["target_speed"])
        out.append(dict(seed=r["seed"], target_speed=r["target_speed"], success=bool(ok),
                        reason=r["reason"], time_upright=r["steps"] * dt,
                        rms_roll_deg=math.degrees(math.sqrt(r["roll2"] / k)),
                        rms_steer_torque=math.sqrt(r["ts2"] / k),
                        rms_wheel_torque=math.sqrt(r["tr2"] / k), mean_speed=mean_v,
                        max_speed=r["vmax"], weave_speed=weave))
        e.close()
    return out


def summarize(results: list[dict]) -> dict:
    def agg(rs):
        return dict(episodes=len(rs), success_rate=float(np.mean([r["success"] for r in rs])),
                    time_upright=float(np.mean([r["time_upright"] for r in rs])),
                    rms_roll_deg=float(np.mean([r["rms_roll_deg"] for r in rs])),
                    rms_steer_torque=float(np.mean([r["rms_steer_torque"] for r in rs])),
                    rms_wheel_torque=float(np.mean([r["rms_wheel_torque"] for r in rs])))
    by_speed = {}
    for r in results:
        by_speed.setdefault(round(r["target_speed"], 6), []).append(r)
    return dict(overall=agg(results),
                by_speed={str(k): agg(v) for k, v in sorted(by_speed.items())})


def success_plot(reports: dict, png, weave_speed=None, n_bins: int = 8) -> None:
    """Success rate against target speed, one line per policy. ``reports`` maps a policy
    name to its list of episode results."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    all_v = np.concatenate([[r["target_speed"] for r in rs] for rs in reports.values()])
    distinct = np.unique(np.round(all_v, 6))
    edges = None if distinct.size <= 12 else np.linspace(all_v.min(), all_v.max(), n_bins + 1)
    for name, rs in reports.items():
        v = np.array([r["target_speed"] for r in rs])
        s = np.array([r["success"] for r in rs], float)
        if edges is None:
            xs = np.unique(np.round(v, 6))
            ys = [s[np.isclose(v, x, atol=1e-6)].mean() for x in xs]
        else:
            idx = np.clip(np.digitize(v, edges) - 1, 0, n_bins - 1)
            xs = 0.5 * (edges[1:] + edges[:-1])
            ys = [s[idx == b].mean() if np.any(idx == b) else np.nan for b in range(n_bins)]
        ax.plot(xs, ys, "o-", label=name)
    if weave_speed:
        ax.axvline(weave_speed, color="k", ls="--", lw=1)
        ax.text(weave_speed, 0.5, " weave speed", rotation=90, va="center")
    ax.set_xlabel("target speed (m/s)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("CPABicycle-v0: success rate against target speed")
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def episode_strip(policy, png, seed: int = 0, env_kwargs=None, n_frames: int = 6) -> None:
    """A strip of rendered frames of one episode (rgb_array), evenly spaced in time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = _make_env(env_kwargs, render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)
    policy.reset(1)
    frames, t = [env.render()], [0.0]
    every = max(1, env.cfg.max_steps // (n_frames - 1))
    start = True
    for k in range(1, env.cfg.max_steps + 1):
        obs, _, term, trunc, info = env.step(policy.predict(obs, [start])[0])
        start = False
        if k % every == 0 or term or trunc:
            frames.append(env.render())
            t.append(k * env.dt)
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


def _table(rows: dict) -> str:
    head = f"{'policy':<10} {'episodes':>8} {'success':>8} {'upright s':>9} " \
           f"{'RMS roll':>9} {'RMS Ts':>7} {'RMS Tr':>7}"
    lines = [head, "-" * len(head)]
    for name, s in rows.items():
        o = s["overall"]
        lines.append(f"{name:<10} {o['episodes']:>8d} {o['success_rate']:>8.1%} "
                     f"{o['time_upright']:>9.2f} {o['rms_roll_deg']:>8.2f}d "
                     f"{o['rms_steer_torque']:>7.3f} {o['rms_wheel_torque']:>7.3f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m agents.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", help="passive, lqr, or the path of a trained run")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--speeds", type=float, nargs="+", help="target speeds, m/s")
    ap.add_argument("--max-roll", type=float, help="largest initial roll perturbation, deg")
    ap.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON dict")
    ap.add_argument("--json", type=Path, help="write per-episode results and summary here")
    ap.add_argument("--plot", type=Path, help="PNG of success rate against speed")
    ap.add_argument("--strip", type=Path, help="PNG strip of frames of one episode")
    ap.add_argument("--compare", type=Path, nargs="+", help="JSON files to plot together")
    a = ap.parse_args(argv)
    if a.compare:
        reports = {}
        for f in a.compare:
            if not f.exists():
                ap.error(f"--compare: no such file {f}")
            d = json.loads(f.read_text())
            reports[d["policy"]] = d["episodes"]
        weave = next(iter(reports.values()))[0]["weave_speed"]
        if a.plot:
            success_plot(reports, a.plot, weave)
        print(_table({k: summarize(v) for k, v in reports.items()}))
        return 0
    if not a.policy:
        ap.error("--policy is required (or use --compare)")
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    kw = dict(a.env_kwargs)
    if a.max_roll is not None:
        if not 0 <= a.max_roll <= 30:
            ap.error("--max-roll must lie in [0, 30] degrees")
        kw["init_roll"] = math.radians(a.max_roll)
    probe = _make_env(kw)
    try:
        policy = make_policy(a.policy, probe)
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    name = a.policy if a.policy in ("passive", "lqr") else getattr(policy, "name", "trained")
    results = evaluate(policy, a.episodes, a.seed, kw, a.speeds)
    summ = summarize(results)
    print(_table({name: summ}))
    if a.speeds:
        for v, s in summ["by_speed"].items():
            print(f"  target {float(v):6.3f} m/s: success {s['success_rate']:6.1%}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(dict(policy=name, args=vars(a) | {
            "json": str(a.json), "plot": str(a.plot), "strip": str(a.strip),
            "compare": None}, summary=summ, episodes=results), indent=1, default=str))
    if a.plot:
        success_plot({name: results}, a.plot, probe.cfg.weave_speed)
    if a.strip:
        episode_strip(policy, a.strip, a.seed, kw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
