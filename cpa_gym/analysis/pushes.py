"""The push ceiling, by direct multiple shooting with IPOPT (``analysis pushes``).

From upright straight running at a target speed, a lateral push (``cpa_gym.envs.pushes``: a
horizontal force on the rear frame at its mass centre, perpendicular to the heading) of F
newtons acts for ``duration`` seconds from t = 0. Can some torque history within the task's
limits, during the push and after it, bring the bicycle back into the recovery box of
``recoverable`` (``UPRIGHT_BOX``, the speed within ``SPEED_TOLERANCE``) within the horizon,
without meeting a termination condition on the way? The largest such F is the ceiling that
no controller of the task can beat; by the bicycle's mirror symmetry it is the same to
either side, which the search checks.

The NLP is ``recoverable``'s (the environment's own steps, stage-lifted, the box as
documented), with the push in the equations of motion of the first duration / dt steps and
its force a parameter. A verdict "survivable" is confirmed by riding the optimal torques in
``CPABicycleEnv`` with the reset option of the same pulse; "not survivable" only after
every attempt failed: the last survived push's solution as the guess, then continuation in
the force (``CONTINUATION_STEPS`` equal steps from the last survived force, each solution
the next one's guess), then the guesses "passive" (the pushed bicycle ridden with zero
torque through the pulse, then the line back to upright), "upright", "brake" and "drive"
(``recoverable.GUESSES``). The search is a ladder of ``FORCE_STEP`` up from 0 N until a
verdict fails, then bisection to the tolerance; the mirror decides both ends of the bracket
with the opposite sign, by continuation from upright running.

With ``--action-delay K`` (the task's ``action_delay``) the torques of the first K steps are
zero and the ride commands each torque K steps before it acts: the ceiling of a controller
whose commands arrive late. With ``--actuator-tau`` the NLP's torques are commands through
the task's first-order lag, solved exactly at every stage (``shooting_layout``), and the ride
commands them in an environment with the same lag. A ``--torque-rate-limit`` R is kept from
acting (every step starts within R tau of its command, where the lag's rate is largest), so
a "survivable" verdict is a command history of the actuator as it is, and the force found is
a lower bound on the ceiling with the rate limit (histories that ramp at R are not searched).
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import numpy as np

from ..actuation import actuator_constants, rate_limit_gap
from ..envs.pushes import whole_steps
from ..envs.task import TaskConfig
from ..integrate import step_states
from ..model.bicycle import N_STATE
from .commands import UsageError, write_json
from .figures import push_figure
from .recoverable import (
    _NLP,
    CONTINUATION_STEPS,
    RIDE_STATES,
    Limits,
    _guess,
    initial_state,
    ride_in_env,
    upright_recovery,
)

__all__ = ["FORCE_STEP", "PUSH_GUESSES", "push_nlp", "decide_push", "max_push_force", "cmd_pushes"]

#: The first force step (N) of ``max_push_force``'s ladder.
FORCE_STEP = 5.0
#: The largest push (N) the search tries: a bracket's upper end when every push survives.
MAX_FORCE = 1000.0
#: The guesses tried after the warm start and the continuation, in this order.
PUSH_GUESSES = ("passive", "upright", "brake", "drive")


def push_nlp(cfg, speed: float, horizon: float, duration: float) -> _NLP:
    """The recovery NLP of a task's ``TaskConfig`` at ``speed`` over ``horizon`` with a push
    on the first ``duration`` / dt steps (its force: the NLP's ``push`` attribute, N). With
    the task's ``action_delay`` k the torques of the first k steps are zero (a command made
    at t = 0 acts from step k on; any later applied torque can be commanded k steps before).
    With the task's ``actuator_tau`` the torques are commands through that lag, and a
    ``torque_rate_limit`` R bounds |command - applied torque| by R tau at every step's start
    (module docstring); a rate limit without a lag, and randomised actuators, are refused."""
    if cfg.substeps != 1:
        raise ValueError("the NLP takes one integrator step per control step")
    if cfg.actuator_ranges is not None:
        raise ValueError("the push NLP takes fixed actuators, not the *_range keywords")
    act = actuator_constants(cfg.actuator_tau, cfg.torque_rate_limit)
    tau, rate = act[:2], act[2:]
    if np.any((tau == 0.0) & np.isfinite(rate)):
        raise ValueError(
            "the push NLP takes a torque_rate_limit only beside an actuator_tau of the same "
            "torque (a pure rate limit is not in it)"
        )
    gap = rate_limit_gap(act)  # keeps the rate limit from acting
    actuator = (tau, gap) if np.any(tau > 0.0) else None
    steps = whole_steps("duration", duration, cfg.dt)
    rim = (cfg.params.R, cfg.params.r)
    nlp = _NLP(
        cfg.p,
        Limits.of(cfg),
        cfg.tableau.A,
        cfg.tableau.b,
        speed,
        horizon,
        rim,
        friction=cfg.friction,
        push_steps=steps,
        held_steps=cfg.action_delay,
        actuator=actuator,
    )
    if steps >= nlp.n:
        raise ValueError(f"the push ({duration} s) must end before the horizon ({horizon} s)")
    if cfg.action_delay >= nlp.n:
        raise ValueError(
            f"action_delay ({cfg.action_delay} steps) must be shorter than the horizon "
            f"({nlp.n} steps)"
        )
    return nlp


def _passive_guess(nlp, x0, force: float):
    """(X, U): the bicycle ridden with zero torque through the pulse (the environment's own
    steps), then the straight line to upright at the target speed."""
    s = np.zeros(N_STATE)
    s[list(RIDE_STATES)] = x0
    m = nlp.shooting.push_steps
    X = [x0]
    for _ in range(m):
        s, _ = step_states(nlp.shooting.p, s, 0.0, 0.0, push=force)
        X.append(s[list(RIDE_STATES)])
    Xl, U = _guess("line", X[-1], nlp.n - m)
    return np.vstack([np.array(X[:-1]), Xl]), np.zeros((nlp.n, 2))


def decide_push(nlp, x0, force: float, warm=None, warm_force: float = 0.0) -> dict:
    """Decide one push of ``force`` N with ``nlp`` until an attempt solves (module docstring):
    {"survivable", "torques", "states", "attempts", "ipopt", "seconds"} (the NLP's solution,
    not yet ridden)."""
    t = time.perf_counter()
    attempts, statuses = [], []

    def attempt(name, f, X, U):
        nlp.push = f
        X = np.array(X, dtype=np.float64)
        X[0] = x0
        ok, status, Xs, Us = nlp.solve(x0, X, U)
        attempts.append(name)
        statuses.append(status)
        return ok, Xs, Us

    def done(ok, X=None, U=None):
        nlp.push = force
        return {
            "survivable": ok,
            "torques": U,
            "states": X,
            "attempts": attempts,
            "ipopt": statuses,
            "seconds": time.perf_counter() - t,
        }

    if warm is not None:
        ok, X, U = attempt("warm", force, *warm)
        if ok:
            return done(True, X, U)
        X, U = warm
        for k in range(1, CONTINUATION_STEPS + 1):
            f = warm_force + (force - warm_force) * k / CONTINUATION_STEPS
            ok, X, U = attempt(f"continuation {k}/{CONTINUATION_STEPS}", f, X, U)
            if not ok:
                break
        if ok:
            return done(True, X, U)
    for name in PUSH_GUESSES:
        if name == "passive":
            X, U = _passive_guess(nlp, x0, force)
        else:
            X, U = _guess(name, x0, nlp.n, nlp.limits.max_wheel_torque)
        ok, Xs, Us = attempt(name, force, X, U)
        if ok:
            return done(True, Xs, Us)
    return done(False)


def _verdict(nlp, env_kwargs, speed, duration, force, warm, warm_force, log) -> dict:
    x0 = initial_state(0.0, speed, nlp.shooting.rim)
    r = decide_push(nlp, x0, force, warm, warm_force)
    ride = None
    if r["survivable"]:
        pulse = {"time": 0.0, "force": force, "duration": duration}
        # with a delay of k steps the torque of step j is commanded at step j - k
        k = nlp.held_steps
        commands = np.vstack([r["torques"][k:], np.zeros((k, 2))])
        ride = ride_in_env(env_kwargs, 0.0, speed, commands, push=pulse)
    ok = bool(ride and ride["upright"])
    tried = [f"{a}: {s}" for a, s in zip(r["attempts"], r["ipopt"], strict=True)]
    log(
        f"  v = {speed:g} m/s, push {force:+8.2f} N for {duration:g} s: "
        f"{'survivable (ride confirms)' if ok else 'not survivable'} "
        f"[{'; '.join(tried)}; {r['seconds']:.0f} s]"
    )
    verdict = {
        "force_N": force,
        "survivable": ok,
        "attempts": r["attempts"],
        "ipopt": r["ipopt"],
        "seconds": r["seconds"],
        "ride_ended": ride["ended"] if ride else None,
        "final_speed_error": (ride["speed"] / speed - 1.0) if ride else None,
    }
    return verdict, ((r["states"], r["torques"]) if ok else None)


def max_push_force(
    cfg, speed: float, horizon: float, duration: float, tol: float = 1.0, log=print
) -> dict:
    """The largest push (N) of ``duration`` s from upright straight running at ``speed`` that
    some torque history survives (module docstring): the ladder from 0 N in ``FORCE_STEP``
    steps, then bisection to ``tol`` N; then both ends of the bracket decided again with
    the opposite sign. Returns the force, the bracket, whether the mirror agreed, and every
    verdict. ``cfg``: the task's ``TaskConfig`` (its bicycle, limits, road)."""
    nlp = push_nlp(cfg, speed, horizon, duration)
    env_kwargs = {
        "params": cfg.params,
        "steer_axis": cfg.steer_axis,
        "friction": cfg.friction,
        "action_delay": cfg.action_delay,
        "actuator_tau": cfg.actuator_tau,
        "torque_rate_limit": cfg.torque_rate_limit,
    }
    upright = upright_recovery(nlp)
    lo, hi, warm, verdicts, ladder = 0.0, MAX_FORCE, upright, [], True
    while hi - lo > tol:
        f = lo + FORCE_STEP if ladder and lo + FORCE_STEP < hi else 0.5 * (lo + hi)
        v, sol = _verdict(nlp, env_kwargs, speed, duration, f, warm, lo, log)
        verdicts.append(v)
        if v["survivable"]:
            lo, warm = f, sol
        else:
            hi, ladder = f, False
    mirror = []
    for force, expect in ((-lo, True), (-hi, False)):
        if force == 0.0:
            continue
        v, _ = _verdict(nlp, env_kwargs, speed, duration, force, upright, 0.0, log)
        verdicts.append(v)
        mirror.append(v["survivable"] == expect)
    return {"force": lo, "bracket": (lo, hi), "mirror_agrees": all(mirror), "verdicts": verdicts}


def cmd_pushes(bike, out, args) -> dict:
    """The push ceiling per speed (``pushes``), as JSON (and its figure beside it)."""
    path = Path(args.json) if args.json else Path(out) / "pushes.json"
    try:
        cfg = TaskConfig(
            params=bike.params,
            steer_axis=bike.steer_axis,
            friction=args.friction,
            action_delay=args.action_delay,
            actuator_tau=args.actuator_tau,
            torque_rate_limit=args.torque_rate_limit,
        )
        push_nlp(cfg, args.speeds[0], args.horizon, args.duration)
    except ValueError as e:
        raise UsageError(str(e)) from None
    report = {
        "speeds": [],
        "max_push_force_N": [],
        "duration_s": args.duration,
        "horizon_s": args.horizon,
        "params": bike.params.to_dict(),
        "steer_axis": bike.steer_axis,
        "friction": args.friction,
        "action_delay": args.action_delay,
        "actuator_tau": args.actuator_tau,
        "torque_rate_limit": args.torque_rate_limit,
        "force_tolerance_N": args.force_tol,
        "bracket_N": [],
        "mirror_agrees": [],
        "verdicts": [],
    }
    log = functools.partial(print, flush=True)
    for v in args.speeds:
        res = max_push_force(cfg, v, args.horizon, args.duration, args.force_tol, log)
        report["speeds"].append(v)
        report["max_push_force_N"].append(res["force"])
        report["bracket_N"].append(list(res["bracket"]))
        report["mirror_agrees"].append(res["mirror_agrees"])
        report["verdicts"].append(res["verdicts"])
        lo, hi = res["bracket"]
        print(
            f"v = {v:g} m/s: survives {lo:.2f} N for {args.duration:g} s (not {hi:.2f} N; "
            f"the other side {'agrees' if res['mirror_agrees'] else 'DISAGREES'})",
            flush=True,
        )
        write_json(path, report)  # after every speed: a stopped run keeps what it had
    print(f"figure: {push_figure(report, path.with_suffix('.png'))}")
    return report
