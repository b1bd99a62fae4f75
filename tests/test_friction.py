"""The friction limit (task keyword ``friction``; ``erk_batch(..., friction=)``): a wheel that
needs more horizontal force than mu times its normal force ends the run with "slip", one whose
normal force is not positive with "lift_off", checked at every integrator stage.

The independent reference is ``cpa_gym.reference.simulate(friction=)``: DOP853 at 1e-10 with
solve_ivp's event search on the scalar kernel's contact forces, where the environments use
Verner-8 steps and the lane kernels. Without a limit (None, the default) nothing changes."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cpa_gym  # noqa: F401
from cpa_gym import CPABicycle
from cpa_gym.integrate import DEFAULT_DT, step_states
from cpa_gym.model.bicycle import CHI_DOT, Status
from cpa_gym.reference import simulate

DT = DEFAULT_DT


def _rolling(bike, v):
    """Upright and straight, the rear wheel rolling at speed v (as the tasks start)."""
    s = np.zeros(10)
    s[CHI_DOT] = v / (bike.params.R + bike.params.r)
    return s


def _first_violation_step(bike, s0, torques, mu):
    """(step index k >= 1 of the step that stops, its status) of step_states with the
    per-step torques ``torques`` (K, 2) and friction ``mu``."""
    s = s0.copy()
    for k, (ts, tr) in enumerate(torques, start=1):
        s_new, st = step_states(bike.p, s, ts, tr, friction=mu)
        if st != Status.OK:
            return k, st
        s = s_new
    return None, Status.OK


def _reference_violation(bike, s0, torques, mu):
    """(step index k >= 1 in which the reference run stops, its reason, the event's time
    within that step as a fraction of DT), riding each step's constant torques with
    ``simulate`` from the state the previous step ended in."""
    s = s0.copy()
    for k, (ts, tr) in enumerate(torques, start=1):
        ref = simulate(bike, s, DT, ts, tr, capsize_roll=1.5, min_margin=0.05, friction=mu)
        if ref.reason != "time_limit":
            return k, ref.reason, ref.t_end / DT
        s = ref.states[-1]
    return None, "time_limit", None


@pytest.mark.parametrize(
    "case",
    [
        # Steering hard at speed: the turn needs more lateral force than a wet road gives.
        dict(v=3.0, ramp=(0.0, 0.0), const=(0.6, 0.0), mu=0.3, reason="slip"),
        # An ever stronger rear-wheel torque (a wheelie): the front wheel unloads, and as
        # its normal force goes to zero the force that spins it up slips first...
        dict(v=2.0, ramp=(0.0, 2.0), const=(0.0, 0.0), mu=5.0, reason="slip"),
        # ... unless the normal force changes sign at once, where a torque jumps: a
        # wheelie torque applied in full lifts the front wheel, a hard brake the rear one.
        dict(v=2.0, ramp=(0.0, 0.0), const=(0.0, 10.0), mu=0.8, reason="lift_off"),
        dict(v=2.0, ramp=(0.0, 0.0), const=(0.0, -6.0), mu=0.8, reason="lift_off"),
    ],
    ids=["slip_in_a_turn", "slip_of_the_unloading_front", "front_lift_off", "rear_lift_off"],
)
def test_the_run_stops_in_the_step_where_the_reference_finds_the_limit(case):
    bike = CPABicycle()
    s0 = _rolling(bike, case["v"])
    n = 300
    k = np.arange(n)[:, None]
    torques = np.asarray(case["const"]) + np.asarray(case["ramp"]) * (k * DT)
    k_ref, reason, frac = _reference_violation(bike, s0, torques, case["mu"])
    assert reason == case["reason"], (k_ref, reason)
    if reason == "slip" and case["ramp"] == (0.0, 0.0):  # crossed inside a step
        assert 0.0 < frac < 1.0
    k_env, status = _first_violation_step(bike, s0, torques, case["mu"])
    assert k_env == k_ref
    assert status == {"slip": Status.SLIP, "lift_off": Status.LIFT_OFF}[case["reason"]]


def test_an_unreachable_limit_changes_no_bit():
    """A limit that is never reached runs every check and leaves every state as without one."""
    rng = np.random.default_rng(5)
    env_free = gym.make("CPABicycleFullRange-v1")
    env_grip = gym.make("CPABicycleFullRange-v1", friction=1e6)
    o1, _ = env_free.reset(seed=11)
    o2, _ = env_grip.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    for _ in range(150):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        r1 = env_free.step(a)
        r2 = env_grip.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1:4] == r2[1:4]
        np.testing.assert_array_equal(r1[4]["state"], r2[4]["state"])
        if r1[2] or r1[3]:
            break


def test_an_episode_that_goes_on_is_within_the_limit_and_one_that_slips_says_so():
    mu = 0.3
    env = gym.make("CPABicycle-v0", friction=mu)
    rng = np.random.default_rng(0)
    reasons = []
    for ep in range(6):
        _, info = env.reset(seed=100 + ep)
        for _ in range(500):
            a = rng.uniform(-1, 1, 2).astype(np.float32)
            _, reward, term, trunc, info = env.step(a)
            if not term:
                assert np.all(info["friction_demand"] <= mu)
                assert np.all(info["contact_forces"][:, 2] > 0)
            if term or trunc:
                reasons.append(info["reason"])
                if term:
                    assert reward == 0.0
                break
    assert "slip" in reasons


@pytest.mark.parametrize("bad", [0.0, -0.5, math.nan, "dry", True, [0.8]])
def test_a_bad_friction_is_refused_naming_the_keyword(bad):
    with pytest.raises((TypeError, ValueError), match="friction"):
        gym.make("CPABicycle-v0", friction=bad)
    with pytest.raises((TypeError, ValueError), match="friction"):
        step_states(CPABicycle().p, np.zeros(10), friction=bad)


def test_infinite_friction_is_no_limit():
    env = gym.make("CPABicycle-v0", friction=math.inf)
    assert env.unwrapped.cfg.friction_limit == math.inf


def test_every_task_takes_the_limit_and_the_vector_envs_end_rows_as_the_single_env():
    pytest.importorskip("stable_baselines3")
    from cpa_gym.envs.sb3 import make_sb3_vec_env

    env_id, n, mu = "CPABicycleFullRange-v1", 3, 0.25
    kw = dict(friction=mu)
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    sb3 = make_sb3_vec_env(n, seed=20, env_id=env_id, **kw)
    singles = [gym.make(env_id, **kw) for _ in range(n)]
    vec.reset(seed=[20 + i for i in range(n)])
    sb3.reset()
    for i, e in enumerate(singles):
        e.reset(seed=20 + i)
    rng = np.random.default_rng(1)
    ended = [None] * n
    for _ in range(200):
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        _, _, vterm, _, vinfo = vec.step(a)
        _, _, sdone, sinfos = sb3.step(a)
        for i, e in enumerate(singles):
            if ended[i] is not None:
                continue
            _, _, term, trunc, info = e.step(a[i])
            assert vterm[i] == term and sdone[i] == (term or trunc)
            if term:
                assert vinfo["reason"][i] == info["reason"] == sinfos[i]["reason"]
                ended[i] = info["reason"]
        if all(r is not None for r in ended):
            break
    assert "slip" in ended
    path = gym.make("CPABicyclePath-v0", friction=mu)
    assert path.unwrapped.cfg.task.friction_limit == mu


def test_the_threaded_step_ends_the_same_rows_with_the_same_bits():
    kw = dict(friction=0.3, vectorization_mode="vector_entry_point")
    one = gym.make_vec("CPABicycleFullRange-v1", num_envs=128, num_threads=1, **kw)
    two = gym.make_vec("CPABicycleFullRange-v1", num_envs=128, num_threads=2, **kw)
    one.reset(seed=40)
    two.reset(seed=40)
    rng, slips = np.random.default_rng(2), 0
    for _ in range(60):
        a = rng.uniform(-1, 1, (128, 2)).astype(np.float32)
        o1, r1, t1, _, i1 = one.step(a)
        o2, r2, t2, _, i2 = two.step(a)
        np.testing.assert_array_equal(i1["state"], i2["state"])
        np.testing.assert_array_equal(t1, t2)
        slips += int(np.sum(t1 & (i1["reason"] == "slip")))
    assert slips > 0
