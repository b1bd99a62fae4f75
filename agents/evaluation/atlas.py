"""The balanced-rate atlas: each policy's balanced and survival rate over target speed x
initial roll, with the weave speed and the steer-only balancing limit marked.

The atlas (``python -m cpa_gym_agents evaluate --atlas OUT.png``, and ``OUT.json`` beside it) covers
by default the shipped policies, the LQR and passive; its cells at initial roll R are the evaluation
of ``--speeds ... --max-roll R`` with the same seeds."""

from __future__ import annotations

import math

import numpy as np

from ..ceilings.states import ceiling_rows, report_for
from ..rollouts.episodes import StepProgress, evaluate
from ..rollouts.metrics import summarize
from ..task_ids import EVALUATE_ENV_ID
from ..tasks import make_env, steer_only_limit, task_info

__all__ = ["atlas", "atlas_plot", "ATLAS_SPEEDS", "ATLAS_ROLLS_DEG"]

ATLAS_SPEEDS = (0.55, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88)  # m/s
ATLAS_ROLLS_DEG = (3.0, 10.0, 20.0)


def atlas(
    policies: dict,
    episodes: int,
    seed: int,
    speeds=ATLAS_SPEEDS,
    rolls_deg=ATLAS_ROLLS_DEG,
    env_id: str = EVALUATE_ENV_ID,
    env_kwargs=None,
    progress=False,
    options: dict | None = None,
    ceilings=(),
    seed_stride: int | None = None,
) -> dict:
    """Balanced, upright and survival rate of each policy (``{name: policy}``) per initial
    roll (``init_roll``, degrees) and target speed; the same seeds in every cell row.
    ``ceilings``: ``cpa_gym_agents.ceilings.states`` reports; a row whose states one of them decided
    gains the fraction recoverable per speed (``"ceiling"``; None where none did).
    ``seed_stride``: as ``evaluate``'s, e.g. the ceiling reports' episodes per speed, so that a
    cell of fewer episodes rides the first of the reports' starts."""
    speeds = [float(v) for v in speeds]
    rolls_deg = [float(r) for r in rolls_deg]
    kw = dict(env_kwargs or {})
    probe = make_env(env_id, kw)
    task = task_info(probe)
    probe.close()
    total = len(policies) * len(rolls_deg) * len(speeds) * episodes * task.max_steps
    bar = StepProgress(progress, total, "atlas")
    out = dict(
        env_id=env_id,
        env_kwargs=kw,
        options=dict(options or {}),
        seed=seed,
        **({} if seed_stride is None else {"seed_stride": seed_stride}),
        episodes_per_cell=episodes,
        speeds=speeds,
        rolls_deg=rolls_deg,
        weave_speed=task.weave_speed,
        steer_only_limit=steer_only_limit(task),
        policies={},
    )
    results = {}
    try:
        for name, policy in policies.items():
            out["policies"][name], by_roll = _policy_rows(
                policy, (episodes, seed, seed_stride), speeds, rolls_deg, env_id, kw, bar, options
            )
            for roll, res in by_roll.items():
                results.setdefault(roll, {})[name] = res
    finally:
        bar.close()
    if ceilings:
        out["ceiling"] = _ceiling_cells(
            ceilings, env_id, speeds, rolls_deg, results, episodes, kw.get("friction")
        )
    return out


def _policy_rows(policy, seeds, speeds, rolls_deg, env_id, kw, bar, options):
    """One policy's rates per initial roll (rows) and speed (columns), and its evaluation
    results per roll; ``seeds``: (episodes, seed, seed_stride) of each row."""
    episodes, seed, seed_stride = seeds
    rows, by_roll = {"success": [], "upright": [], "survival": []}, {}
    for roll in rolls_deg:
        res = evaluate(
            policy,
            episodes,
            seed,
            {**kw, "init_roll": math.radians(roll)},
            speeds,
            env_id=env_id,
            progress=bar.bar,
            options=options,
            seed_stride=seed_stride,
        )
        by_roll[roll] = res
        by = summarize(res)["by_speed"]
        cells = [by[str(round(v, 6))] for v in speeds]
        for key in rows:
            rows[key].append([c[key] for c in cells])
    return rows, by_roll


def _ceiling_cells(reports, env_id, speeds, rolls_deg, results, episodes, friction=None) -> dict:
    """{"recoverable": per roll row, per speed, the fraction (None unless the report decided
    every state of the cell), "reports":
    the report of each row (None), "above": (policy, seed, speed, roll) upright where not
    recoverable}."""
    out = {"recoverable": [], "reports": [], "above": []}
    for roll in rolls_deg:
        rep = report_for(reports, env_id, math.radians(roll), friction)
        row = [None] * len(speeds)
        if rep is not None:
            cells, bad = ceiling_rows(rep, results[roll])
            full = {round(c["speed"], 6): c for c in cells}
            for i, v in enumerate(speeds):
                c = full.get(round(v, 6))
                if c is not None and c["states"] == episodes:
                    row[i] = c["ceiling"]
            out["above"] += [(n, s, v, roll) for n, s, v in bad]
        out["recoverable"].append(row)
        out["reports"].append(None if rep is None else rep["path"])
    return out


def _maps(data: dict) -> list:
    """(title, rates, bracketed rates or None) of each heat map of ``atlas_plot``."""
    ceiling = data.get("ceiling")
    maps = []
    if ceiling:
        maps.append(
            (
                "ceiling: the cell's initial states recoverable within the horizon",
                np.array(
                    [[math.nan if c is None else c for c in row] for row in ceiling["recoverable"]]
                ),
                None,
            )
        )
    for name, d in data["policies"].items():
        second = "upright" if "upright" in d else "survival"
        maps.append((f"{name}: balanced ({second})", np.array(d["success"]), np.array(d[second])))
    return maps


def _cell_edges(speeds, rolls):
    """Heat-map cell edges: speeds at the midpoints between grid speeds, one row per roll."""
    half = 0.5 * np.diff(speeds) if len(speeds) > 1 else np.array([0.25])
    xe = np.concatenate([[speeds[0] - half[0]], speeds[:-1] + half, [speeds[-1] + half[-1]]])
    ye = np.arange(len(rolls) + 1) - 0.5
    return xe, ye


def _speed_marks(data: dict) -> list:
    """(speed, label) of the steer-only limit and the weave speed, where the atlas has them."""
    return [
        (v, label)
        for v, label in (
            (data.get("steer_only_limit"), "steer-only limit"),
            (data.get("weave_speed"), "weave speed"),
        )
        if v is not None and math.isfinite(v)
    ]


def _draw_rates(ax, xe, ye, speeds, rolls, s, sv):
    """One heat map of rates ``s`` with each cell's percentage (and ``sv``'s in brackets)."""
    mesh = ax.pcolormesh(
        xe,
        ye,
        np.ma.masked_invalid(s),
        cmap="RdYlGn",
        vmin=0,
        vmax=1,
        shading="flat",
        edgecolors="w",
        linewidth=0.5,
    )
    for j in range(len(rolls)):
        for i in range(len(speeds)):
            if not math.isfinite(s[j, i]):
                continue
            label = f"{s[j, i]:.0%}" + ("" if sv is None else f"\n({sv[j, i]:.0%})")
            ax.text(
                speeds[i],
                j,
                label,
                ha="center",
                va="center",
                fontsize=7,
                zorder=4,
                bbox=dict(boxstyle="round,pad=0.15", fc="w", alpha=0.55, lw=0),
            )
    return mesh


def _draw_marks(ax, marks, labelled: bool) -> None:
    """The marked speeds as dashed lines, named above the axes if ``labelled``."""
    from matplotlib.transforms import blended_transform_factory

    for v, label in marks:
        ax.axvline(v, color="k", ls="--", lw=1.2)
        if labelled:
            ax.text(
                v,
                1.02,
                label,
                transform=blended_transform_factory(ax.transData, ax.transAxes),
                ha="center",
                va="bottom",
                fontsize=8,
            )


def atlas_plot(data: dict, png) -> None:
    """One heat map per policy: balanced rate (colour and %, upright in brackets; survival
    for atlases without it) over target speed x initial roll, the weave speed and
    steer-only limit marked; with a ceiling, a first map of the fraction of the cells'
    initial states that is recoverable. The speed axis is numeric (cells span the midpoints
    between grid speeds) so the marks sit where they are."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds, rolls = np.array(data["speeds"]), np.array(data["rolls_deg"])
    xe, ye = _cell_edges(speeds, rolls)
    maps = _maps(data)
    fig, axes = plt.subplots(
        len(maps),
        1,
        figsize=(12, 1.2 + 0.9 * len(rolls) * len(maps)),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    marks = _speed_marks(data)
    lo = min([xe[0]] + [v - 0.1 for v, _ in marks])
    hi = max([xe[-1]] + [v + 0.1 for v, _ in marks])
    for k, (ax, (title, s, sv)) in enumerate(zip(axes[:, 0], maps, strict=False)):
        mesh = _draw_rates(ax, xe, ye, speeds, rolls, s, sv)
        _draw_marks(ax, marks, k == 0)
        ax.set_xlim(lo, hi)
        ax.set_yticks(range(len(rolls)), [f"±{r:g}°" for r in rolls])
        ax.set_ylabel("initial roll")
        ax.set_title(title, fontsize=10, pad=14 if k == 0 and marks else 6)
    axes[-1, 0].set_xlabel("target speed (m/s)")
    axes[-1, 0].set_xticks(speeds, [f"{v:g}" for v in speeds])
    fig.colorbar(mesh, ax=axes[:, 0].tolist(), label="rate", shrink=0.8)
    stride = data.get("seed_stride")
    seeds = f"seeds from {data['seed']}" + (f", {stride} apart per speed" if stride else "")
    fig.suptitle(
        f"{data['env_id']}: rates, {data['episodes_per_cell']} episodes per cell ({seeds})"
    )
    fig.savefig(png, dpi=120)
    plt.close(fig)
