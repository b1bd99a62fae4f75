"""The compiled environment step shared by every front end (single, vector, SB3).

One call advances N sub-environments: it checks and clips the actions, integrates, observes
and scores every row. Rows are independent, so row i of an N-row call is bitwise the same
as a 1-row call on row i alone; that is what makes the front ends agree.

The actuators between the clipped actions and the bicycle (``cpa_gym.actuation``): delays
(1,) or (N,) int64, the steps a command takes; pending (N, largest delay, 2), the commands
still on their way (oldest first); applied (N, 2), the actuators' torques at the step's start;
act (1, 4) or (N, 4), the lags and rate limits (pending and applied are updated). And push
(N,) or empty: the lateral push on each row over the step (``cpa_gym.pushing``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..actuation import any_lag, torque_at
from ..integrate import _erk, _erk_threaded, _stage_inputs, integrator_parameters
from ..model import _kernel
from ..model._kernel_lanes import (
    accel_lanes,
    accel_lanes_shared,
    contact_forces_lanes,
    contact_forces_lanes_shared,
)
from ..model.bicycle import (
    ALPHA,
    ALPHA_DOT,
    PSI,
    PSI_DOT,
    THETA,
    Status,
    observables,
    pushed_accelerations,
)
from ..params import KERNEL_INDEX
from .spec import FEATURE_NAMES, HEADING_ERROR, N_BALANCE_OBS

__all__ = [
    "observe",
    "observe_heading",
    "heading_error",
    "step_batch",
    "step_batch_threaded",
    "contact_batch",
    "F_ENERGY",
    "F_SPEED",
    "F_YAW_RATE",
    "F_REWARD",
    "F_REWARD_SPEED",
    "F_REWARD_ROLL",
    "F_REWARD_EFFORT",
    "F_REWARD_UPRIGHT",
    "F_REWARD_HEADING",
]

# Feature slots (columns of ``feat``), named after FEATURE_NAMES.
(
    F_ENERGY,
    F_SPEED,
    F_YAW_RATE,
    F_REWARD,
    F_REWARD_SPEED,
    F_REWARD_ROLL,
    F_REWARD_EFFORT,
    F_REWARD_UPRIGHT,
    F_REWARD_HEADING,
) = range(len(FEATURE_NAMES))
_N_OBS = N_BALANCE_OBS
_TWO_PI = 2.0 * math.pi
_LAM = KERNEL_INDEX["lam"]


@njit(cache=True)
def observe(state, p, target, noise, lo, hi, obs, feat):
    """Write the balance observation of ``state`` (plus ``noise``, clipped into [lo, hi])
    into ``obs`` (float32, BALANCE_OBS_NAMES order) and energy, speed and yaw rate into
    ``feat``."""
    energy, v, yaw_rate = observables(state, p)
    raw = (
        state[ALPHA],
        state[PSI],
        state[ALPHA_DOT],
        state[PSI_DOT],
        v,
        target,
        v - target,
        yaw_rate,
    )
    for i in range(_N_OBS):
        x = raw[i] + noise[i]
        if not math.isfinite(x):
            x = 0.0
        if x < lo[i]:
            x = lo[i]
        elif x > hi[i]:
            x = hi[i]
        obs[i] = x
    feat[F_ENERGY] = energy
    feat[F_SPEED] = v
    feat[F_YAW_RATE] = yaw_rate


@njit(cache=True)
def heading_error(theta, command):
    """``theta - command`` wrapped to (-pi, pi] (rad)."""
    d = theta - command
    return d - _TWO_PI * math.ceil((d - math.pi) / _TWO_PI)


@njit(cache=True)
def observe_heading(state, command, noise, lo, hi, obs):
    """Write the heading error of ``state`` against ``command`` (plus ``noise``, clipped
    into [lo, hi]) into ``obs[HEADING_ERROR]``."""
    x = heading_error(state[THETA], command) + noise
    if not math.isfinite(x):
        x = 0.0
    obs[HEADING_ERROR] = min(hi, max(lo, x))


@njit(cache=True)
def _score(alpha, v, target, a0, a1, k, feat):
    """The reward and its terms into ``feat`` (see the environment docstring)."""
    e = (v - target) / target
    r_speed = -k.speed_reward_weight * (1.0 - math.exp(-((e / k.speed_tolerance) ** 2)))
    r_roll = -k.roll_cost_weight * (alpha / k.max_roll) ** 2
    r_effort = -k.ctrl_cost_weight * (a0 * a0 + a1 * a1)
    scale = k.upright_scale
    if k.upright_speed > 0.0 and target > k.upright_speed:
        scale *= target / k.upright_speed
    r_upright = -k.upright_cost_weight * (1.0 - math.exp(-((alpha / scale) ** 2)))
    feat[F_REWARD_SPEED] = r_speed
    feat[F_REWARD_ROLL] = r_roll
    feat[F_REWARD_EFFORT] = r_effort
    feat[F_REWARD_UPRIGHT] = r_upright
    feat[F_REWARD] = 1.0 + r_speed + r_roll + r_effort + r_upright


#: The wide well of the heading term, in units of ``heading_scale``.
HEADING_WIDE = 6.0


@njit(cache=True)
def _score_heading(theta, command, k, feat):
    """The heading term added to the reward in ``feat``: the mean of a narrow Gaussian well
    of width ``heading_scale`` (precision near the command) and a wide one six times as wide
    (a pull back from tens of degrees off), 0 at the command and nearly 1 at half a turn,
    times the weight."""
    e = heading_error(theta, command) / k.heading_scale
    w = e / HEADING_WIDE
    r = -k.heading_cost_weight * 0.5 * ((1.0 - math.exp(-e * e)) + (1.0 - math.exp(-w * w)))
    feat[F_REWARD_HEADING] = r
    feat[F_REWARD] += r


@njit(cache=True)
def _prepare(actions, task, status, torques):
    """Check the actions (``Status.BAD_ACTION`` on non-finite rows) and clip and scale them
    to torques; False if any row is bad (then nothing else is touched)."""
    k = task[0]
    ok = True
    for i in range(actions.shape[0]):
        if math.isfinite(actions[i, 0]) and math.isfinite(actions[i, 1]):
            status[i] = Status.OK
        else:
            status[i] = Status.BAD_ACTION
            ok = False
    if ok:
        for i in range(actions.shape[0]):
            torques[i, 0] = min(1.0, max(-1.0, actions[i, 0])) * k.max_steer_torque
            torques[i, 1] = min(1.0, max(-1.0, actions[i, 1])) * k.max_wheel_torque
    return ok


@njit(cache=True)
def _delay(torques, pending, delays):
    """The commands that act this step: each row's command of ``delays`` (1,) or (N,) steps
    ago (zero until the first arrives), the queue ``pending`` (N, max delay, 2, oldest
    first) taking this step's."""
    D = pending.shape[1]
    if D == 0:
        return
    shared = delays.shape[0] == 1
    for i in range(torques.shape[0]):
        d = delays[0] if shared else delays[i]
        for c in range(2):
            now = pending[i, D - d, c] if d > 0 else torques[i, c]
            for j in range(D - 1):
                pending[i, j, c] = pending[i, j + 1, c]
            pending[i, D - 1, c] = torques[i, c]
            torques[i, c] = now


@njit(cache=True)
def _actuate(torques, applied, act, dt):
    """After the step: each row's actuator torques at its end (``applied``, the next step's
    start), which ``torques`` then holds too (what acts at the returned state); ``act``
    (1, 4) or (N, 4) as ``cpa_gym.actuation.actuator_torques`` takes it."""
    if not any_lag(act, 0, torques.shape[0]):
        return
    shared = act.shape[0] == 1
    for i in range(torques.shape[0]):
        r = 0 if shared else i
        for c in range(2):
            applied[i, c] = torque_at(applied[i, c], torques[i, c], dt, act[r, c], act[r, 2 + c])
            torques[i, c] = applied[i, c]


@njit(cache=True)
def _finish(out, actions, p, task, targets, headings, noise, lo, hi, status, steps, obs, feat):
    """Observe and score every row after the integration, and count its step."""
    k = task[0]
    P = np.atleast_2d(p)
    per_row = P.shape[0] > 1
    for i in range(out.shape[0]):
        observe(out[i], P[i] if per_row else P[0], targets[i], noise[i], lo, hi, obs[i], feat[i])
        _score(
            out[i, ALPHA],
            feat[i, F_SPEED],
            targets[i],
            min(1.0, max(-1.0, actions[i, 0])),
            min(1.0, max(-1.0, actions[i, 1])),
            k,
            feat[i],
        )
        if k.heading_task != 0.0:
            observe_heading(
                out[i],
                headings[i],
                noise[i, HEADING_ERROR],
                lo[HEADING_ERROR],
                hi[HEADING_ERROR],
                obs[i],
            )
            _score_heading(out[i, THETA], headings[i], k, feat[i])
        if status[i] != Status.OK:
            # The failing step scores 0 (falling is never worth more than riding); its terms
            # still describe the last accepted state.
            feat[i, F_REWARD] = 0.0
        steps[i] += 1


@njit(cache=True)
def _step(
    states,
    actions,
    p,
    q,
    A,
    b,
    task,
    targets,
    headings,
    noise,
    lo,
    hi,
    out,
    status,
    steps,
    obs,
    feat,
    torques,
    applied,
    pending,
    delays,
    act,
    push,
):
    if not _prepare(actions, task, status, torques):
        return False
    k = task[0]
    _delay(torques, pending, delays)
    _erk(
        states,
        torques,
        q,
        A,
        b,
        k.dt,
        int(k.substeps),
        k.max_roll,
        k.min_margin,
        k.friction_limit,
        applied,
        act,
        push,
        out,
        status,
    )
    _actuate(torques, applied, act, k.dt)
    _finish(out, actions, p, task, targets, headings, noise, lo, hi, status, steps, obs, feat)
    return True


def step_batch(states, actions, p, *rest):
    """Advance every row by one control step: one compiled call, for one bicycle or for one
    per row (the integrator is compiled separately for each, ``cpa_gym.integrate``). ``rest``:
    A, b, task, targets, headings, noise, lo, hi, out, status, steps, obs, feat, torques,
    applied, pending, delays, act, push.

    states (N, 10) -> out (N, 10); actions (N, 2) in [-1, 1] (clipped); p the parameters,
    (N_PARAMS,) or (1, N_PARAMS) for one bicycle, (N, N_PARAMS) for one per row; (A, b) the
    integrator's Butcher tableau; task: a ``TASK_DTYPE`` record array of shape (1,); targets (N,);
    headings (N,) the commanded headings (read only by a heading task); noise (N, 8 or 9); lo, hi:
    observation bounds; obs (N, n_obs) float32; feat (N, n_features); torques (N, 2): ends holding
    the torques that act at the returned state; status (N,) gets a ``Status`` per row; steps (N,)
    int64, each one more (counted here: an in-place numpy add costs a single environment's step
    more than its observation and reward); the actuators and push as the module docstring says.
    Returns False, with ``Status.BAD_ACTION`` on the offending rows and nothing else touched, if any
    action is not finite."""
    return _step(states, actions, p, integrator_parameters(p), *rest)


def step_batch_threaded(
    states,
    actions,
    p,
    A,
    b,
    task,
    targets,
    headings,
    noise,
    lo,
    hi,
    out,
    status,
    steps,
    obs,
    feat,
    torques,
    applied,
    pending,
    delays,
    act,
    push,
):
    """``step_batch`` with the integration spread over numba's threads: the same bits.
    The parallel integrator is entered through its own dispatcher, never from compiled
    code: numba launches its threading layer there (a parallel loop compiled into a cached
    caller crashes a fresh process that has not launched it)."""
    if not _prepare(actions, task, status, torques):
        return False
    k = task[0]
    _delay(torques, pending, delays)
    _erk_threaded(
        states,
        torques,
        integrator_parameters(p),
        A,
        b,
        float(k["dt"]),
        int(k["substeps"]),
        float(k["max_roll"]),
        float(k["min_margin"]),
        float(k["friction_limit"]),  # inf: no limit
        applied,
        act,
        push,
        out,
        status,
    )
    _actuate(torques, applied, act, float(k["dt"]))
    _finish(out, actions, p, task, targets, headings, noise, lo, hi, status, steps, obs, feat)
    return True


@njit(cache=True)
def _push_contact(X, P, per_row, push, code, acc, F):
    """The accelerations and ground forces of the pushed rows of ``contact_batch``."""
    for i in range(X.shape[1]):
        f = push[i]
        if f == 0.0 or code[i] != Status.OK:
            continue
        p = P[i] if per_row else P[0]
        x = X[:, i]
        a = pushed_accelerations(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], f, p)
        acc[0, i], acc[1, i], acc[2, i] = a
        c = _kernel.contact_forces(x[0], x[1], x[2], x[3], x[4], x[5], x[6], a[0], a[1], a[2], p)
        _, _, _, frx, fry, frz, ffx, ffy, ffz = _kernel.push_forces(x[0], x[1], x[2], x[3], p)
        F[0, i], F[1, i], F[2, i] = c[0] + f * frx, c[1] + f * fry, c[2] + f * frz
        F[3, i], F[4, i], F[5, i] = c[3] + f * ffx, c[4] + f * ffy, c[5] + f * ffz


@njit(cache=True)
def contact_batch(states, torques, p, min_margin, forces, demand, push, acc_out):
    """The ground's force on each wheel of every row (``forces`` (N, 2, 3): rows rear, front;
    columns inertial x, y, z; N) at its state with its torques (the forces depend on the
    accelerations the torques cause), and each wheel's friction demand, |horizontal force| /
    normal force (``demand`` (N, 2); inf where the normal force is not positive). A row whose
    state the model refuses (``state_derivative_into``'s checks) gets nan in both.

    Through the lane kernels (accelerations, then forces, vectorised across rows): the same
    bits as ``bicycle.contact_forces_into`` row by row, at a fraction of its cost. ``push``
    (N,) or empty: the lateral push acting on each row (those rows again lane by lane with
    ``cpa_gym.pushing``, as the integrator does). ``acc_out`` (N, 3) or (0, 3): gets each
    row's accelerations (roll, steer, wheel; nan where the forces are), which the IMU
    observation reads."""
    n = states.shape[0]
    P = np.atleast_2d(p)
    per_row = P.shape[0] > 1
    Z = np.ascontiguousarray(states.T)  # the integrator's layout: one column per row
    slam = np.empty(n)
    code = np.zeros(n, np.int64)  # Status.OK
    for i in range(n):
        slam[i] = math.sin(P[i, _LAM] if per_row else P[0, _LAM])
    X = np.empty((12, n))
    _stage_inputs(Z, torques, 0, slam, min_margin, code, X)  # the integrator's own checks
    acc = np.empty((3, n))
    F = np.empty((6, n))
    if per_row:
        PT = np.ascontiguousarray(P.T)
        accel_lanes(X, PT, acc)
        X[9:12] = acc
        contact_forces_lanes(X, PT, F)
    else:
        accel_lanes_shared(X, P[0], acc)
        X[9:12] = acc
        contact_forces_lanes_shared(X, P[0], F)
    if push.shape[0] > 0:
        _push_contact(X, P, per_row, push, code, acc, F)
    for i in range(n):
        good = code[i] == Status.OK
        for k in range(6):
            good = good and math.isfinite(F[k, i])
        for k in range(3):
            good = good and math.isfinite(acc[k, i])
        if acc_out.shape[0] > 0:
            for k in range(3):
                acc_out[i, k] = acc[k, i] if good else np.nan
        st, ct = math.sin(states[i, THETA]), math.cos(states[i, THETA])
        for w in range(2):
            if not good:
                forces[i, w, :] = np.nan
                demand[i, w] = np.nan
                continue
            fx, fy, fz = F[3 * w, i], F[3 * w + 1, i], F[3 * w + 2, i]
            forces[i, w, 0] = fx * ct - fy * st
            forces[i, w, 1] = fx * st + fy * ct
            forces[i, w, 2] = fz
            h = math.hypot(forces[i, w, 0], forces[i, w, 1])
            demand[i, w] = h / fz if fz > 0.0 else np.inf
