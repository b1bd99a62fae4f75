"""Figures of evaluations: balanced and survival rate against speed, a strip of rendered
frames of one episode, and the top view of one episode per policy and speed."""

from __future__ import annotations

import math

import numpy as np

from ..rollouts.episodes import policy_env_kwargs, trajectories
from ..task_ids import EVALUATE_ENV_ID
from ..tasks import make_env, task_info

__all__ = ["success_plot", "episode_strip", "trajectory_plot", "mark_speeds", "TRAJECTORY_SPEEDS"]

TRAJECTORY_SPEEDS = (0.6, 1.2, 2.4)  # m/s


def mark_speeds(ax, weave_speed=None, steer_only=None, y=0.5):
    """Dashed, labelled vertical lines at the weave speed and the steer-only limit."""
    for v, label in ((weave_speed, " weave speed"), (steer_only, " steer-only limit")):
        if v is not None and math.isfinite(v):
            ax.axvline(v, color="k", ls="--", lw=1)
            ax.text(v, y, label, rotation=90, va="center", ha="right", fontsize=8)


def success_plot(
    reports: dict, png, weave_speed=None, n_bins: int = 8, steer_only=None, title: str | None = None
) -> None:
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
        return (
            0.5 * (edges[1:] + edges[:-1]),
            [s[idx == b].mean() if np.any(idx == b) else np.nan for b in range(n_bins)],
        )

    for name, rs in reports.items():
        v = np.array([r["target_speed"] for r in rs])
        (line,) = ax.plot(
            *rate(v, np.array([r["success"] for r in rs], float)), "o-", label=name, ms=4
        )
        ax.plot(
            *rate(v, np.array([r["survived"] for r in rs], float)),
            "o:",
            ms=3,
            color=line.get_color(),
        )
    mark_speeds(ax, weave_speed, steer_only)
    ax.set_xlabel("target speed (m/s)")
    ax.set_ylabel("rate (solid: balanced, dotted: survived)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or "balanced and survival rate against target speed")
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def episode_strip(
    policy, png, seed: int = 0, env_kwargs=None, n_frames: int = 6, *, env_id: str = EVALUATE_ENV_ID
) -> None:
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
    for ax, fr, tt in zip(np.atleast_1d(axes), frames, t, strict=False):
        ax.imshow(fr)
        ax.set_title(f"t = {tt:.1f} s")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def trajectory_plot(
    policies: dict,
    png,
    speeds=TRAJECTORY_SPEEDS,
    seed: int = 0,
    env_id: str = EVALUATE_ENV_ID,
    env_kwargs=None,
    options=None,
) -> None:
    """Top view (x, y) of one episode of each policy (``{name: policy}``) per target speed,
    one panel per speed, with the commanded heading's line from the start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {
        name: trajectories(p, speeds, seed, env_id, env_kwargs, options)
        for name, p in policies.items()
    }
    fig, axes = plt.subplots(1, len(speeds), figsize=(4.2 * len(speeds), 4.2), squeeze=False)
    for j, (ax, v) in enumerate(zip(axes[0], speeds, strict=False)):
        span = 1.0
        for name, rs in runs.items():
            r = rs[j]
            (line,) = ax.plot(r["xy"][:, 0], r["xy"][:, 1], lw=1.5, label=f"{name} ({r['reason']})")
            ax.plot(*r["xy"][-1], "o", color=line.get_color(), ms=4)
            span = max(span, float(np.ptp(r["xy"], axis=0).max()))
        h = next(iter(runs.values()))[j]["heading"]
        ax.plot(
            [0, span * math.cos(h)],
            [0, span * math.sin(h)],
            "k--",
            lw=0.8,
            label="commanded heading",
        )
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
