"""The balanced ceiling under pushes (``analysis balance``): which episodes of a pushed task
any controller could end balanced.

An episode is *balanced* when, over its last ``WINDOW`` seconds, the RMS roll is at most
``MAX_ROLL_RMS_DEG`` and the RMS heading error at most ``MAX_HEADING_RMS_DEG`` (and the speed
within 5 % of the target; the measure of ``cpa_gym_agents.rollouts.metrics``). A push that
lands shortly before or inside that window leaves a controller little time to catch the
roll without turning away from its heading.

For each episode of an evaluation (its seeds and target speeds, as ``cpa_gym_agents
evaluate`` runs them) the episode's own pulses are read from its push stream
(``envs.pushes.PushSchedule``: they depend on the seed alone, not on the controller). From
the onset of the first pulse in the episode's last ``span`` seconds, the question "is there
a torque history with the window's RMS roll within bound and RMS heading error within
bound?" is asked of ``window_programs``: a convex program on the step linearised about
upright running; where its trajectory, ridden in the nonlinear model with tracking feedback,
is not balanced, the same program refined on the nonlinear step (sequential convex
programming, with the constraint margin at which the task ends an episode), and ridden
again. Each episode and actuator model gets a verdict:

- "ridden": a trajectory ridden in the nonlinear model ends balanced;
- "not balanceable": the refined program, a trajectory of the nonlinear step, has no torque
  history within both bounds (or none keeps the roll within bound); like ``recoverable``'s
  verdicts, the search's answer from its start, not a proof;
- "undecided": neither (the refinement did not converge, or its ride failed, or IPOPT
  solved neither linear program);
- "no push": no pulse in the span (upright running stays balanced).

``ridden`` of the report is the share of "ridden" and "no push", ``ceiling`` that plus
"undecided". The question is generous to the controller, so that these shares bound what
a controller of the task balances from above:

- at that onset the bicycle runs upright and straight on its heading at its target speed
  (earlier pulses absorbed, the start's transient gone: the state a balanced ride is in,
  and for a push of random sign the best a controller that cannot foresee it holds);
- from that onset on the controller knows every pulse of the episode, its force and length;
- no noise, no bias, no friction limit; the speed criterion is not asked (a lateral push
  does not change the speed to first order).

The actuator models (``ACTUATORS``): "instant", torques that act at once (no actuator is
faster); "task", the task's ``action_delay`` and ``actuator_tau`` with its rate limit left
out; "rate-limited", the same with every step starting within R tau of its command
(``analysis.pushes``'s rule), so that the rate limit never acts and its rides, with the
rate limit on, are the task's actuators as they are: a restriction, whose share bounds the
ceiling of the task's actuators from below, as "task"'s bounds it from above.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..actuation import actuator_constants, rate_limit_gap
from .commands import UsageError, write_json
from .window_programs import (
    ACTUATORS,
    MAX_HEADING_RMS_DEG,
    MAX_ROLL_RMS_DEG,
    WINDOW,
    refine,
    ride_program,
    step_map,
    trajectory_maps,
    window_program,
    window_rms_deg,
)

__all__ = ["episode_pushes", "balance_ceiling", "cmd_balance"]


def episode_pushes(env_id: str, seed: int, speed: float, env_kwargs=None) -> np.ndarray:
    """The push (N) of every control step of the episode of ``seed`` at target ``speed`` of
    task ``env_id``, from its push stream (``PushSchedule.forces``): what the episode's steps
    apply whatever the controller does (tests/test_balance.py checks it against
    ``info["push"]`` of a ride)."""
    env = gym.make(env_id, **(env_kwargs or {}))
    try:
        env.reset(seed=int(seed), options={"target_speed": float(speed)})
        core = env.unwrapped._core
        if core.pushes is None:
            return np.zeros(core.cfg.max_steps)
        return core.pushes.forces(0, core.cfg.max_steps, core.cfg)
    finally:
        env.close()


def _first_onset(forces, start: int):
    """The step where the first pulse acting at or after step ``start`` began (None: none)."""
    hit = np.flatnonzero(forces[start:] != 0.0)
    if hit.size == 0:
        return None
    k = start + int(hit[0])
    while k > 0 and forces[k - 1] != 0.0:
        k -= 1
    return k


def _ridden(cfg, smap, program, forces, name, window_steps, maps=None) -> dict:
    """The ride of a program's trajectory (with the task's rate limit for "rate-limited")
    and its window measures."""
    ride = ride_program(cfg, smap, program, forces, name, maps, rate_limit=name == "rate-limited")
    rms = {k: window_rms_deg(ride[k], window_steps) for k in ("roll", "heading")}
    return {
        "ended": ride["ended"],
        "heading_rms_deg": rms["heading"],
        "roll_rms_deg": rms["roll"],
        "balanced": not ride["ended"]
        and rms["heading"] <= MAX_HEADING_RMS_DEG
        and rms["roll"] <= MAX_ROLL_RMS_DEG,
    }


def _decide_model(cfg, smap, name, f, window_steps, reaction=0) -> dict:
    """One episode's end with one actuator model (module docstring): the program about
    upright running, its "margin" trajectory ridden; where that ride is not balanced, both
    programs refined on the nonlinear step (``refine``) and the refined trajectory ridden.
    ``reaction``: control steps after the onset before any command may answer the push."""
    held = (0 if name == "instant" else cfg.action_delay) + reaction
    act = actuator_constants(cfg.actuator_tau, cfg.torque_rate_limit)
    gap = rate_limit_gap(act) if name == "rate-limited" else None
    lin = window_program(smap, f, cfg, window_steps, held, gap=gap)
    out = {"linear": {k: lin[k] for k in ("balanceable", "heading_rms_deg", "roll_rms_deg")}}
    margin = window_program(smap, f, cfg, window_steps, held, objective="margin", gap=gap)
    if lin["balanceable"]:
        out["linear"]["ride"] = _ridden(cfg, smap, margin, f, name, window_steps)
        if out["linear"]["ride"]["balanced"]:
            out["verdict"] = "ridden"
            return out
    start = lin if lin["commands"] is not None else margin
    if start["commands"] is None:
        # The margin program has no bound to miss: IPOPT failed on both (an unstable step
        # map over a long span), so nothing was decided.
        out["verdict"] = "undecided"
        out["linear"]["status"] = margin["status"]
        return out
    ref = refine(cfg, smap, f, window_steps, held, start, gap=gap)
    out["refined"] = {
        k: ref.get(k) for k in ("balanceable", "heading_rms_deg", "roll_rms_deg", "converged")
    }
    out["refined"]["iterations"] = ref.get("iterations", 0)
    if ref["commands"] is None or (ref["converged"] and not ref["balanceable"]):
        out["verdict"] = "not balanceable"
        return out
    out["verdict"] = "undecided"
    if ref["balanceable"]:
        ride_ref = refine(cfg, smap, f, window_steps, held, margin, "margin", gap)
        if ride_ref["commands"] is not None:
            A, B, _ = trajectory_maps(cfg, smap, ride_ref["states"], ride_ref["commands"], f)
            ride = _ridden(cfg, smap, ride_ref, f, name, window_steps, (A, B))
            out["refined"]["ride"] = ride
            if ride["balanced"]:
                out["verdict"] = "ridden"
    return out


def _decide_episode(cfg, maps, forces, span_steps, window_steps, reaction=0) -> dict:
    n_total = forces.size
    k0 = _first_onset(forces, max(0, n_total - span_steps))
    row = {"onset_s": None, "pulses": 0}
    if k0 is None:  # no push near the end: upright running stays balanced
        row.update({name: {"verdict": "no push"} for name in maps})
        return row
    f = forces[k0:]
    row["onset_s"] = round((n_total - k0) * cfg.dt, 10)  # before the episode's end
    row["pulses"] = int(np.count_nonzero((f != 0.0) & (np.r_[0.0, f[:-1]] == 0.0)))
    for name, smap in maps.items():
        row[name] = _decide_model(cfg, smap, name, f, window_steps, reaction)
    return row


def _report(env_id, env_kwargs, cfg, speeds, episodes, seed, span, reaction) -> dict:
    """The report of ``balance_ceiling`` before its first speed."""
    return {
        "env_id": env_id,
        "env_kwargs": {k: x for k, x in (env_kwargs or {}).items() if k != "params"},
        "params": cfg.params.to_dict(),
        "speeds": [float(v) for v in speeds],
        "episodes": int(episodes),
        "seed": int(seed),
        "span_s": float(span),
        "reaction_steps": int(reaction),
        "window_s": WINDOW,
        "max_roll_rms_deg": MAX_ROLL_RMS_DEG,
        "max_heading_rms_deg": MAX_HEADING_RMS_DEG,
        "actuators": list(ACTUATORS),
        "ceiling": {name: [] for name in ACTUATORS},
        "ridden": {name: [] for name in ACTUATORS},
        "seconds": [],
        "rows": [],
    }


def _summarise(report, rows):
    """Append one speed's shares (``ceiling``, ``ridden``) of its ``rows`` to ``report``."""
    for name in ACTUATORS:
        verdicts = [r[name]["verdict"] for r in rows]
        for key, ok in (
            ("ceiling", ("no push", "ridden", "undecided")),
            ("ridden", ("no push", "ridden")),
        ):
            report[key][name].append(float(np.mean([x in ok for x in verdicts])))


def balance_ceiling(
    env_id: str,
    speeds,
    episodes: int,
    seed: int,
    span: float = 5.0,
    env_kwargs=None,
    log=print,
    checkpoint=None,
    reaction: int = 0,
) -> dict:
    """The balanced ceiling of task ``env_id`` (module docstring) over the episodes that
    ``cpa_gym_agents evaluate --episodes E --seed S --speeds ...`` runs (seed S + k + i E for
    episode k at the i-th speed): per speed and actuator model, the share of balanceable
    episodes, and every episode's verdicts (``checkpoint(report)`` after each speed, if
    given: a stopped run keeps what it had). ``reaction`` (control steps, >= 0): the
    commands of the first ``reaction`` steps from the first pulse's onset (after the
    actuators' own delay) stay those of upright running, as for a controller that needs
    that long to notice the push; 0 (the default) answers it at once."""
    env = gym.make(env_id, **(env_kwargs or {}))
    cfg = env.unwrapped.cfg
    env.close()
    if not cfg.has_pushes:
        raise ValueError(f"{env_id} has no random pushes (push_force 0): every episode balances")
    if cfg.heading_command != "hold":
        raise ValueError(
            f"the program holds the heading; {env_id} commands {cfg.heading_command!r}"
        )
    window_steps = max(1, int(round(WINDOW / cfg.dt)))
    span_steps = int(round(span / cfg.dt))
    if span_steps < window_steps or span_steps > cfg.max_steps:
        raise ValueError(f"span must lie in [{WINDOW}, {cfg.time_limit}] s, got {span}")
    if isinstance(reaction, bool) or not isinstance(reaction, (int, np.integer)) or reaction < 0:
        raise ValueError(f"reaction must be a whole number of control steps >= 0, got {reaction!r}")
    report = _report(env_id, env_kwargs, cfg, speeds, episodes, seed, span, reaction)
    for i, v in enumerate(report["speeds"]):
        t = time.perf_counter()
        maps = {name: step_map(cfg, v, name) for name in ACTUATORS}
        rows = []
        for k in range(episodes):
            s = seed + k + i * episodes
            forces = episode_pushes(env_id, s, v, env_kwargs)
            row = _decide_episode(cfg, maps, forces, span_steps, window_steps, reaction)
            rows.append({"seed": s, **row})
        report["rows"].append(rows)
        _summarise(report, rows)
        report["seconds"].append(time.perf_counter() - t)
        if checkpoint is not None:
            checkpoint(report)
        log(
            f"v = {v:g} m/s: balanceable "
            + ", ".join(
                f"{name} {100 * report['ceiling'][name][-1]:.0f} % "
                f"(ridden {100 * report['ridden'][name][-1]:.0f} %)"
                for name in ACTUATORS
            )
            + f" of {episodes} episodes ({time.perf_counter() - t:.0f} s)"
        )
    return report


def cmd_balance(bike, out, args) -> dict:
    """The balanced ceiling per speed (``balance``), as JSON."""
    path = Path(args.json) if args.json else Path(out) / "balance.json"
    try:
        report = balance_ceiling(
            args.env,
            args.speeds,
            args.episodes,
            args.seed,
            args.span,
            {"params": bike.params, "steer_axis": bike.steer_axis},
            log=functools.partial(print, flush=True),
            checkpoint=functools.partial(write_json, path),
            reaction=args.reaction,
        )
    except ValueError as e:
        raise UsageError(str(e)) from None
    print(f"report: {path}")
    return report
