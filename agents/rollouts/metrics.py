"""What one episode of a policy measures, and their means over episodes.

Three measures per episode, reported side by side:

* *survived*: the episode reached its time limit (no capsize, no constraint singularity);
* *upright*: balanced without the heading criterion (survived, and the roll and speed
  criteria below): the bicycle ends upright at its speed, in whatever direction;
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
late drift (e.g. speeding up towards the self-stable range). There is no ceiling on the speed
(such as "the speed never exceeds the weave speed"): with targets at most 0.95 x the weave
speed, the 5 % window keeps the final mean speed below it anyway, and a ceiling would make any
task with targets above the weave speed unwinnable.
"""

from __future__ import annotations

import math

import numpy as np

from cpa_gym.envs.spec import (
    BALANCE_MAX_RMS_HEADING_DEG,
    BALANCE_MAX_RMS_ROLL_DEG,
    BALANCE_SPEED_TOL,
    BALANCE_WINDOW,
)

from ..tasks import TaskInfo

__all__ = [
    "BALANCE_WINDOW",
    "BALANCE_MAX_RMS_ROLL_DEG",
    "BALANCE_SPEED_TOL",
    "BALANCE_MAX_RMS_HEADING_DEG",
    "episode_result",
    "demand_measures",
    "summarize",
]


def episode_result(
    seed: int,
    target: float,
    roll,
    speed,
    actions,
    reason: str,
    task: TaskInfo,
    heading_error=None,
    friction_demand=None,
) -> dict:
    """The measures of one episode from its per-step roll (rad), speed (m/s), actions
    (steps x 2, as sent) and heading error (rad, wrapped to (-pi, pi]: against the commanded
    heading, or the heading at reset; None: no heading criterion, ``heading_rms_deg`` nan).
    With ``friction_demand`` (steps x 2, ``info["friction_demand"]``) also each wheel's
    ``max_friction_demand`` and ``p99_friction_demand`` ([rear, front]; the step at that
    rank; nan if no step)."""
    roll, speed = np.asarray(roll, np.float64), np.asarray(speed, np.float64)
    n = roll.shape[0]
    w = min(n, max(1, int(round(BALANCE_WINDOW / task.dt))))
    a = np.clip(np.asarray(actions, np.float64).reshape(n, 2), -1.0, 1.0)
    survived = reason == "time_limit"
    final_rms = math.degrees(math.sqrt(float(np.mean(roll[n - w :] ** 2)))) if n else math.nan
    final_v = float(np.mean(speed[n - w :])) if n else math.nan
    heading_rms = _heading_rms(heading_error, n, w)
    heading_ok = heading_error is None or heading_rms <= BALANCE_MAX_RMS_HEADING_DEG
    upright = bool(
        survived
        and final_rms <= BALANCE_MAX_RMS_ROLL_DEG
        and abs(final_v - target) <= BALANCE_SPEED_TOL * target
    )
    balanced = upright and heading_ok

    def rms(x):
        return math.sqrt(float(np.mean(x**2))) if n else math.nan

    out = dict(
        seed=int(seed),
        target_speed=float(target),
        success=balanced,
        upright=upright,
        survived=bool(survived),
        reason=reason,
        time_upright=n * task.dt,
        rms_roll_deg=math.degrees(rms(roll)),
        final_rms_roll_deg=final_rms,
        heading_rms_deg=heading_rms,
        mean_speed=float(np.mean(speed)) if n else math.nan,
        final_mean_speed=final_v,
        max_speed=float(np.max(speed)) if n else math.nan,
        rms_steer_torque=rms(a[:, 0]) * task.max_steer_torque,
        rms_wheel_torque=rms(a[:, 1]) * task.max_wheel_torque,
        weave_speed=task.weave_speed,
    )
    if friction_demand is not None:
        out.update(demand_measures(friction_demand, n))
    return out


def _heading_rms(heading_error, n: int, w: int) -> float:
    """RMS heading error (deg) over the last ``w`` of ``n`` steps (nan without one)."""
    if heading_error is None:
        return math.nan
    he = np.asarray(heading_error, np.float64)
    if he.shape != (n,):
        raise ValueError(f"heading_error must have one value per step ({n}), got shape {he.shape}")
    return math.degrees(math.sqrt(float(np.mean(he[n - w :] ** 2)))) if n else math.nan


def demand_measures(friction_demand, n: int) -> dict:
    """Each wheel's largest and 99th-percentile friction demand over the ``n`` steps."""
    if not n:
        return {"max_friction_demand": [math.nan] * 2, "p99_friction_demand": [math.nan] * 2}
    d = np.asarray(friction_demand, np.float64).reshape(n, 2)
    # "higher": a demand of the steps (inf where a wheel left the ground), not a mean of two
    p99 = np.percentile(d, 99, axis=0, method="higher")
    return {"max_friction_demand": d.max(axis=0).tolist(), "p99_friction_demand": p99.tolist()}


def summarize(results: list[dict]) -> dict:
    """Means over episodes, overall and per target speed: ``success`` (balanced),
    ``upright`` and ``survival`` are fractions in [0, 1]."""

    def agg(rs):
        def m(k):
            return float(np.mean([r[k] for r in rs]))

        return dict(
            episodes=len(rs),
            success=m("success"),
            upright=float(np.mean([r.get("upright", math.nan) for r in rs])),
            survival=m("survived"),
            time_upright=m("time_upright"),
            rms_roll_deg=m("rms_roll_deg"),
            final_rms_roll_deg=float(
                np.mean([r["final_rms_roll_deg"] for r in rs if r["survived"]] or [math.nan])
            ),
            heading_rms_deg=float(
                np.mean(
                    [r.get("heading_rms_deg", math.nan) for r in rs if r["survived"]] or [math.nan]
                )
            ),
            rms_steer_torque=m("rms_steer_torque"),
            rms_wheel_torque=m("rms_wheel_torque"),
        )

    by_speed = {}
    for r in results:
        by_speed.setdefault(round(r["target_speed"], 6), []).append(r)
    return dict(
        overall=agg(results), by_speed={str(k): agg(v) for k, v in sorted(by_speed.items())}
    )
