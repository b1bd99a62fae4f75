"""``lqi``: the LQR with integral action designed for the task's actuators
(``cpa_gym_agents.policies.lqi``). Its model against the environment's own delay and lag,
its copy of the actuators against the torques the environment applies, its integrals against
a sensor offset, and its predictor against an observation delay."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cpa_gym  # noqa: F401  (registers the tasks)
from cpa_gym.analysis.window_programs import step_map
from cpa_gym.envs.realistic import SENSOR_BIAS
from cpa_gym.model.bicycle import ALPHA, ALPHA_DOT, PSI, PSI_DOT, THETA
from cpa_gym_agents.policies.lqi import LQIPolicy, augmented, weight_matrices
from cpa_gym_agents.policies.registry import make_baseline

QUIET = {"obs_noise": 0.0, "obs_bias": 0.0, "push_force": 0.0, "friction": None}
_UPRIGHT = ("alpha", "psi", "alpha_dot", "psi_dot")


def _upright_options(env, speed):
    cfg = env.unwrapped.cfg
    return {**dict.fromkeys(_UPRIGHT, 0.0), "chi_dot": speed / cfg.rim, "target_speed": speed}


def _ride(env, policy, seed, speed, steps=None, options=None):
    """Observations, infos and actions of one episode of ``policy``."""
    obs, info = env.reset(seed=seed, options=options or {"target_speed": speed})
    policy.reset(1)
    rows = []
    for k in range(steps or env.unwrapped.cfg.max_steps):
        a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        rows.append((obs, info, a, policy.torques[0].copy()))
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    rows.append((obs, info, None, policy.torques[0].copy()))
    return rows


@pytest.mark.parametrize("delay", [1, 2])
def test_the_augmented_model_is_the_environment_with_its_delay_and_lag(delay):
    """Small commands from upright running: the environment's response (its own delay buffer
    and lag) is the augmented step map's to second order in the commands; the same model
    with one step less of delay is off by the order of the response itself."""
    speed, amp, n = 1.8, 1e-3, 40
    env = gym.make("CPABicycleFullRange-v1", action_delay=delay, actuator_tau=0.03, init_roll=0.0)
    cfg = env.unwrapped.cfg
    sm = step_map(cfg, speed, "task")
    rng = np.random.default_rng(3)
    actions = amp * rng.standard_normal((n, 2))
    env.reset(seed=0, options=_upright_options(env, speed))
    states = []
    for a in actions:
        _, _, term, trunc, info = env.step(a.astype(np.float32))
        assert not (term or trunc)
        states.append(info["state"][[ALPHA, PSI, ALPHA_DOT, PSI_DOT, THETA]])
    states = np.array(states)
    torques = actions.astype(np.float32).astype(np.float64) * [
        cfg.max_steer_torque,
        cfg.max_wheel_torque,
    ]

    def predicted(d):
        A, B = augmented(sm.Phi, sm.Gu, d, cfg.dt, cfg.rim)
        x, out = np.zeros(A.shape[0]), []
        for u in torques:
            x = A @ x + B @ u
            out.append(x[:5])
        return np.array(out)

    scale = np.max(np.abs(states), axis=0)
    assert np.all(scale > 0.0)
    err = np.max(np.abs(predicted(delay) - states), axis=0) / scale
    wrong = np.max(np.abs(predicted(delay - 1) - states), axis=0) / scale
    assert np.all(err < 1e-3), err
    assert np.max(wrong) > 0.1, wrong


def test_its_actuators_are_the_torques_the_environment_applies():
    """On the realistic task (delay, lag, rate limit, pushes, noise), the controller's copy of
    the actuators is, step for step, the torque the environment reports in ``info``."""
    env = gym.make("CPABicycleRealistic-v1")
    rows = _ride(env, make_baseline("lqi", env), seed=7, speed=0.8)
    assert len(rows) > 100
    mine = np.array([r[3] for r in rows[:-1]])  # after each command: the step's end
    applied = np.array([r[1]["torques"] for r in rows[1:]])
    np.testing.assert_allclose(mine, applied, rtol=0.0, atol=1e-12)
    # the rate limit (20 N m/s) acted, and the copy followed it
    assert np.any(np.abs(np.diff(applied[:, 0])) >= 20.0 * 0.02 - 1e-9)


def test_the_integrals_take_out_the_sensor_offsets():
    """With biased sensors and nothing else, the loop settles with the observed heading error
    at zero (the true one is then the heading sensor's own offset). The same gains without
    their integral columns settle where the proportional law's equilibrium is: upright and
    straight, zero torque, so K (x + b) = 0 with the offsets b, which fixes the observed
    heading and speed errors."""
    speed = 1.8
    bias = 2.0 * np.array(SENSOR_BIAS)
    env = gym.make("CPABicycleRealistic-v1", **{**QUIET, "obs_bias": bias})
    window = int(round(2.0 / env.unwrapped.cfg.dt))

    def ride(integrals):
        policy = LQIPolicy(env.unwrapped.cfg, forget=() if integrals else ("integrals",))
        rows = _ride(env, policy, seed=11, speed=speed)
        assert rows[-1][1]["time"] == pytest.approx(10.0)
        return policy, rows[-window:]

    _, rows = ride(True)
    assert abs(math.degrees(np.mean([o[8] for o, *_ in rows]))) < 0.2
    policy, rows = ride(False)
    obs, info = rows[-1][0], rows[-1][1]
    s = info["state"]
    offsets = obs[:4] - s[[ALPHA, PSI, ALPHA_DOT, PSI_DOT]]
    assert np.all(np.abs(offsets) > 0.0)  # the sensors are biased
    K = policy.gain(np.array([obs[4]]))[0]
    # K[:, :4] offsets + K[:, 4] e + K[:, 5] c = 0 for the observed heading error e and
    # rear-wheel rate deviation c (torque states, commands in flight and integrals zero)
    e, c = np.linalg.solve(K[:, 4:6], -K[:, :4] @ offsets)
    observed = np.mean([o[8] for o, *_ in rows])
    assert abs(math.degrees(observed)) > 1.0
    assert observed == pytest.approx(e, rel=0.02)


@pytest.mark.parametrize("env_id", ["CPABicycleRealistic-v1", "CPABicycleFullRange-v1"])
def test_its_loop_is_stable_at_every_speed_of_its_schedule(env_id):
    """The designed loop (augmented model, its gain) has every eigenvalue inside the unit
    circle at every speed of the gain schedule, with and without the actuators."""
    env = gym.make(env_id)
    policy = make_baseline("lqi", env)
    cfg = env.unwrapped.cfg
    for v, Phi, Gu, K in zip(policy.speeds, policy.Phi, policy.Gu, policy.gains, strict=True):
        A, B = augmented(Phi, Gu, policy.delay, cfg.dt, cfg.rim)
        assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0 - 1e-6, v
    # and the gain is the infinite-horizon optimum: the limit of the finite-horizon Riccati
    # recursion (dynamic programming, no algebraic Riccati solver)
    A, B = augmented(policy.Phi[10], policy.Gu[10], policy.delay, cfg.dt, cfg.rim)
    Q, R = weight_matrices(policy.Phi.shape[1], policy.delay, cfg.rim, policy.speeds[10])
    P = Q.copy()
    for _ in range(5000):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
    np.testing.assert_allclose(policy.gains[10], K, rtol=1e-6, atol=1e-9 * np.abs(K).max())


def test_with_an_observation_delay_it_predicts_the_state_now():
    """With ``obs_delay`` 3 and no noise the observation is the state of three steps ago;
    the state the controller acts on (that observation predicted over its age with the
    torques that acted since) is the true state now, to within a small share of how far the
    state moved over those steps."""
    env = gym.make("CPABicycleRealistic-v1", **QUIET, obs_delay=3)
    policy = make_baseline("lqi", env)
    seen, observed_state = [], policy.observed_state

    def recording(obs, start):
        z = observed_state(obs, start)
        seen.append(z[0, :4].copy())
        return z

    policy.observed_state = recording
    rows = _ride(env, policy, seed=5, speed=2.45, steps=80)
    assert len(rows) == 81
    idx = [ALPHA, PSI, ALPHA_DOT, PSI_DOT]
    err, move = [], []
    for k in range(10, 80):
        truth = rows[k][1]["state"][idx]
        older = rows[k - 3][1]["state"][idx]
        np.testing.assert_allclose(rows[k][0][:4], older, atol=1e-6)  # what it sees
        err.append(np.abs(seen[k] - truth))
        move.append(np.abs(truth - older))
    err, move = np.max(err, axis=0), np.max(move, axis=0)
    assert np.all(err < 0.05 * move), (err, move)


def test_bad_weights_are_refused():
    env = gym.make("CPABicycleRealistic-v1")
    with pytest.raises(ValueError, match="unknown weight 'rol'"):
        make_baseline("lqi", env, weights={"rol": 1.0})
    with pytest.raises(ValueError, match="positive finite"):
        make_baseline("lqi", env, weights={"roll": -1.0})
    with pytest.raises(ValueError, match="positive finite"):
        make_baseline("lqi", env, weights={"roll": math.nan})
    with pytest.raises(TypeError, match="weights must be a dict"):
        make_baseline("lqi", env, weights=[1.0])
    with pytest.raises(ValueError, match="forget: unknown"):
        make_baseline("lqi", env, forget=("memory",))
    with pytest.raises(ValueError, match="on the path task use 'path-lqr'"):
        make_baseline("lqi", gym.make("CPABicyclePath-v0"))
    with pytest.raises(TypeError, match="not a cpa_gym environment"):
        LQIPolicy.from_env(gym.make("CartPole-v1"))
