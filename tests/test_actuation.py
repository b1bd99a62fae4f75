"""The actuators (task keywords ``action_delay``, ``actuator_tau``, ``torque_rate_limit``;
``cpa_gym.actuation``): a delay of k steps is the undelayed task fed the actions k steps
late; the lag's and the rate limit's closed form is the solution of their ODE; a lagged
step is the model integrated by ``solve_ivp`` with that torque history; ``info["torques"]``
is the torque that acts; every front end gives the same bits; bad values fail loudly."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cpa_gym  # noqa: F401
from cpa_gym import CPABicycle
from cpa_gym.actuation import torque_at
from cpa_gym.envs.task import TaskConfig
from cpa_gym.integrate import DEFAULT_DT, step_states
from cpa_gym.model.bicycle import CHI_DOT
from cpa_gym.reference import simulate

DT = DEFAULT_DT


def _episode(kwargs, actions, seed=3):
    """(states (K, 10), info torques (K, 2), rewards) of the steps of ``actions``."""
    env = gym.make("CPABicycle-v0", **kwargs).unwrapped
    env.reset(seed=seed)
    S, T, R = [], [], []
    for a in actions:
        _, r, term, trunc, info = env.step(a)
        S.append(info["state"])
        T.append(info["torques"])
        R.append(r)
        assert not (term or trunc)
    return np.array(S), np.array(T), np.array(R)


def _actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-0.6, 0.6, (n, 2))


@pytest.mark.parametrize("k", [1, 3])
def test_a_delay_of_k_steps_is_the_undelayed_task_fed_the_actions_k_steps_late(k):
    a = _actions(40)
    late = np.vstack([np.zeros((k, 2)), a[:-k]])
    S, T, _ = _episode({"action_delay": k}, a)
    S0, T0, _ = _episode({}, late)
    assert np.array_equal(S, S0) and np.array_equal(T, T0)
    assert not T[:k].any()  # nothing acts before the first command arrives


def _clip_ode(T0, c, tau, rate, t):
    """dT/dt = clip((c - T) / tau, -rate, rate) by solve_ivp (the reference of torque_at)."""

    def f(_, y):
        return [np.clip((c - y[0]) / tau, -rate, rate)]

    return solve_ivp(f, (0.0, t), [T0], method="DOP853", rtol=1e-12, atol=1e-13).y[0, -1]


@pytest.mark.parametrize("seed", range(6))
def test_the_closed_form_is_the_solution_of_the_actuator_ode(seed):
    rng = np.random.default_rng(seed)
    T0, c = rng.uniform(-1, 1, 2)
    tau, rate = rng.uniform(0.005, 0.05), rng.uniform(2.0, 60.0)
    for t in (0.003, 0.01, 0.02, 0.05):
        assert abs(torque_at(T0, c, t, tau, rate) - _clip_ode(T0, c, tau, rate, t)) <= 1e-9
        assert abs(torque_at(T0, c, t, tau, math.inf) - _clip_ode(T0, c, tau, 1e12, t)) <= 1e-9
    # tau = 0: a ramp at the rate limit that stops at the command
    assert torque_at(0.0, 0.5, 0.01, 0.0, 20.0) == pytest.approx(0.2, abs=1e-15)
    assert torque_at(0.0, 0.5, 0.05, 0.0, 20.0) == 0.5


def test_a_lagged_step_is_the_model_integrated_with_the_lagged_torque():
    """Ten steps with a 30 ms lag (a smooth torque history): Verner 8 against DOP853 at
    1e-12 with the closed-form torque of each step, to 1e-9."""
    bike = CPABicycle()
    s = np.zeros(10)
    s[[4, 7, CHI_DOT]] = 0.05, 0.1, 1.0 / (bike.params.R + bike.params.r)
    T0, tau = np.zeros(2), (0.03, 0.05)
    for c in _actions(10, 1) * [1.0, 0.5]:
        got, _ = step_states(bike.p, s, c[0], c[1], start_torques=T0, actuator_tau=tau)
        ref = simulate(
            bike,
            s,
            DT,
            lambda t, _, k=0, c=c, T0=T0: torque_at(T0[k], c[k], t, tau[k], math.inf),
            lambda t, _, k=1, c=c, T0=T0: torque_at(T0[k], c[k], t, tau[k], math.inf),
            rtol=1e-12,
            atol=1e-12,
        ).states[-1]
        assert np.all(np.abs(got - ref) <= 1e-9 * np.maximum(1.0, np.abs(ref)))
        s, T0 = got, np.array([torque_at(T0[k], c[k], DT, tau[k], math.inf) for k in range(2)])


def test_info_torques_follow_the_lag_and_the_rate_limit():
    a = np.tile([0.5, -0.4], (6, 1))  # 0.5 N m steer, -0.2 N m rear
    _, T, _ = _episode({"actuator_tau": 0.03}, a)
    t = DT * np.arange(1, 7)
    assert np.allclose(T[:, 0], 0.5 * (1 - np.exp(-t / 0.03)), rtol=0, atol=1e-15)
    _, T, _ = _episode({"torque_rate_limit": (10.0, 4.0)}, a)
    assert np.allclose(T[:, 0], np.minimum(10.0 * t, 0.5), atol=1e-15)
    assert np.allclose(T[:, 1], np.maximum(-4.0 * t, -0.2), atol=1e-15)
    _, T, _ = _episode({}, a)
    assert np.all(T == [0.5, -0.2])


def test_a_lag_on_one_torque_alone_leaves_the_other_as_commanded():
    """actuator_tau = (tau, 0) without a rate limit: the steer torque lags, the rear torque
    is the command from the step's first stage (t = 0) on."""
    assert torque_at(0.0, 0.7, 0.0, 0.0, math.inf) == 0.7
    a = np.tile([0.5, -0.4], (6, 1))
    S, T, _ = _episode({"actuator_tau": (0.03, 0.0)}, a)
    t = DT * np.arange(1, 7)
    assert np.allclose(T[:, 0], 0.5 * (1 - np.exp(-t / 0.03)), rtol=0, atol=1e-15)
    assert np.all(T[:, 1] == -0.2) and np.all(np.isfinite(S))


def test_the_vector_envs_and_threads_give_the_single_env_bits_with_actuators():
    kw = {"action_delay": 2, "actuator_tau": (0.02, 0.04), "torque_rate_limit": 15.0}
    a = _actions(30, 2)
    n = 3
    single = [_episode(kw, a, seed=10 + i)[0] for i in range(n)]
    for threads in (1, 2):
        venv = gym.make_vec(
            "CPABicycle-v0",
            num_envs=n,
            vectorization_mode="vector_entry_point",
            **kw,
            num_threads=threads,
        )
        venv.reset(seed=10)
        for k in range(30):
            _, _, _, _, info = venv.step(np.tile(a[k], (n, 1)))
            for i in range(n):
                assert np.array_equal(info["state"][i], single[i][k]), (threads, k, i)
        venv.close()


def test_defaults_are_no_actuators():
    cfg = TaskConfig()
    assert cfg.action_delay == 0 and not cfg.has_actuators
    assert TaskConfig(actuator_tau=0.0, torque_rate_limit=math.inf).has_actuators is False


@pytest.mark.parametrize(
    "kw, err",
    [
        ({"action_delay": -1}, ValueError),
        ({"action_delay": 1.5}, TypeError),
        ({"action_delay": True}, TypeError),
        ({"action_delay": "2"}, TypeError),
        ({"action_delay": 101}, ValueError),
        ({"actuator_tau": -0.01}, ValueError),
        ({"actuator_tau": math.nan}, ValueError),
        ({"actuator_tau": math.inf}, ValueError),
        ({"actuator_tau": (0.01, 0.02, 0.03)}, TypeError),
        ({"actuator_tau": "fast"}, TypeError),
        ({"torque_rate_limit": 0.0}, ValueError),
        ({"torque_rate_limit": -5.0}, ValueError),
        ({"torque_rate_limit": math.nan}, ValueError),
        ({"torque_rate_limit": (1.0,)}, TypeError),
    ],
)
def test_bad_actuator_keywords_fail_naming_the_keyword(kw, err):
    with pytest.raises(err, match=next(iter(kw))):
        gym.make("CPABicycle-v0", **kw)


def _observations(env_id, kwargs, actions, seed=5):
    env = gym.make(env_id, **kwargs).unwrapped
    obs = [env.reset(seed=seed)[0]]
    for a in actions:
        obs.append(env.step(a)[0])
    return np.array(obs)


@pytest.mark.parametrize("env_id", ["CPABicycle-v1", "CPABicyclePath-v0"])
@pytest.mark.parametrize("d", [1, 4])
def test_an_observation_delay_of_d_steps_shows_the_observation_of_d_steps_ago(env_id, d):
    a = _actions(30, 3) * 0.3
    late = _observations(env_id, {"obs_delay": d}, a)
    now = _observations(env_id, {}, a)
    assert np.array_equal(late[d:], now[:-d])
    assert np.all(late[:d] == now[0])  # the observation at reset until the first arrives


def test_a_bias_is_one_offset_per_episode_of_the_given_spread():
    sd = np.array([0.01, 0.02, 0.03, 0.04, 0.0, 0.0, 0.05, 0.06])
    env = gym.make("CPABicycle-v0", obs_bias=sd).unwrapped
    clean = gym.make("CPABicycle-v0").unwrapped
    a = _actions(5, 4) * 0.2
    offsets = []
    for ep in range(400):
        o, o0 = [env.reset(seed=ep)[0]], [clean.reset(seed=ep)[0]]
        for x in a:
            o.append(env.step(x)[0])
            o0.append(clean.step(x)[0])
        off = np.array(o, dtype=np.float64) - np.array(o0, dtype=np.float64)
        assert np.allclose(off, off[0], atol=1e-6)  # the same offset all episode (float32)
        offsets.append(off[0])
    spread = np.std(offsets, axis=0)
    on = sd > 0
    # the sample standard deviation of 400 normal draws: within 4 standard errors
    assert np.all(np.abs(spread[on] / sd[on] - 1.0) < 4.0 / math.sqrt(2 * 400))
    assert np.all(spread[~on] == 0.0)
    # the bias leaves the dynamics alone
    s1 = env.reset(seed=1)[1]["state"]
    assert np.array_equal(s1, clean.reset(seed=1)[1]["state"])


@pytest.mark.parametrize(
    "kw, err",
    [
        ({"obs_bias": -0.1}, ValueError),
        ({"obs_bias": [0.1, 0.2]}, ValueError),
        ({"obs_bias": "x"}, TypeError),
        ({"obs_delay": -1}, ValueError),
        ({"obs_delay": 0.5}, TypeError),
    ],
)
def test_bad_sensor_keywords_fail_naming_the_keyword(kw, err):
    with pytest.raises(err, match=next(iter(kw))):
        gym.make("CPABicycle-v0", **kw)


def test_the_block_s_torques_are_torque_at_s_bits():
    from cpa_gym.actuation import actuator_torques

    rng = np.random.default_rng(7)
    T0, C = rng.uniform(-1, 1, (50, 2)), rng.uniform(-1, 1, (50, 2))
    per_row = np.column_stack([rng.uniform(0, 0.05, (50, 2)), rng.uniform(1, 40, (50, 2))])
    for act in (np.array([[0.03, 0.0, np.inf, 8.0]]), np.array([[0.02, 0.05, 20.0, 3.0]]), per_row):
        out = np.empty((50, 2))
        actuator_torques(T0, C, 0, 50, 0.013, act, out)
        r = (lambda i: 0) if act.shape[0] == 1 else (lambda i: i)
        want = [
            [torque_at(T0[i, k], C[i, k], 0.013, act[r(i), k], act[r(i), 2 + k]) for k in range(2)]
            for i in range(50)
        ]
        assert np.array_equal(out, want)


RANGES = {
    "action_delay_range": (0, 3),
    "actuator_tau_range": (0.01, 0.05),
    "torque_rate_limit_range": (5.0, 40.0),
}


def test_ranged_levels_are_drawn_per_episode_within_their_ranges():
    env = gym.make("CPABicycleFullRange-v1", **RANGES).unwrapped
    seen = []
    for ep in range(40):
        env.reset(seed=ep)
        core = env._core
        seen.append((int(core.delays[0]), *core.act[0]))
    seen = np.array(seen)
    assert set(seen[:, 0]) == {0, 1, 2, 3}
    assert np.all((0.01 <= seen[:, 1:3]) & (seen[:, 1:3] <= 0.05))
    assert np.all((5.0 <= seen[:, 3:]) & (seen[:, 3:] <= 40.0))
    assert len(set(seen[:, 1])) == 40  # a new draw each episode
    # an episode with a drawn level is the fixed-level task with that level, bit for bit
    env.reset(seed=11)
    d, act = int(env._core.delays[0]), env._core.act[0].copy()
    fixed = {"action_delay": d, "actuator_tau": tuple(act[:2]), "torque_rate_limit": tuple(act[2:])}
    a = _actions(25, 5)
    S, T = [], []
    for x in a:
        _, _, _, _, info = env.step(x)
        S.append(info["state"])
        T.append(info["torques"])
    ref = gym.make("CPABicycleFullRange-v1", **fixed).unwrapped
    ref.reset(seed=11)
    for k, x in enumerate(a):
        _, _, _, _, info = ref.step(x)
        assert np.array_equal(info["state"], S[k]) and np.array_equal(info["torques"], T[k])


def test_the_vector_env_draws_each_row_s_levels_as_the_single_env():
    n, a = 4, _actions(20, 6)
    venv = gym.make_vec(
        "CPABicycleFullRange-v1", num_envs=n, vectorization_mode="vector_entry_point", **RANGES
    )
    venv.reset(seed=20)
    states = []
    for k in range(20):
        states.append(venv.step(np.tile(a[k], (n, 1)))[4]["state"])
    for i in range(n):
        env = gym.make("CPABicycleFullRange-v1", **RANGES).unwrapped
        env.reset(seed=20 + i)
        for k in range(20):
            info = env.step(a[k])[4]
            assert np.array_equal(info["state"], states[k][i]), (i, k)


@pytest.mark.parametrize(
    "kw, err",
    [
        ({"action_delay_range": (2, 1)}, ValueError),
        ({"action_delay_range": (-1, 2)}, ValueError),
        ({"action_delay_range": (0.5, 2)}, TypeError),
        ({"action_delay_range": (0, 101)}, ValueError),
        ({"actuator_tau_range": (0.05, 0.01)}, ValueError),
        ({"actuator_tau_range": (-0.01, 0.01)}, ValueError),
        ({"actuator_tau_range": 0.02}, TypeError),
        ({"torque_rate_limit_range": (0.0, 5.0)}, ValueError),
        ({"torque_rate_limit_range": (1.0, math.inf)}, ValueError),
        ({"action_delay_range": (0, 2), "action_delay": 1}, ValueError),
        ({"actuator_tau_range": (0.01, 0.02), "actuator_tau": 0.01}, ValueError),
    ],
)
def test_bad_ranges_fail_naming_the_keyword(kw, err):
    with pytest.raises(err, match="_range"):
        gym.make("CPABicycle-v0", **kw)


def test_one_step_of_observation_delay_is_one_step_of_action_delay_for_a_memoryless_policy():
    """pi(obs of a step ago) acting now is pi(obs) arriving a step late: with zero torque at
    the first step of both (the delayed command has not arrived; the delayed observer is
    fed 0), the two tasks ride the same states, bit for bit."""
    K = np.array([[8.0, -1.0, 1.5, -0.2, 0, 0, 0, 0, 0], [0, 0, 0, 0, -2.0, 0, -2.0, 0, 0]])

    def pi(obs):
        return np.clip(K[:, : obs.shape[0]] @ obs.astype(np.float64), -1, 1)

    runs = []
    for kw in ({"action_delay": 1}, {"obs_delay": 1}):
        env = gym.make("CPABicycle-v1", **kw).unwrapped
        obs, info = env.reset(seed=4)
        states = []
        for k in range(60):
            a = pi(obs) if (k > 0 or "action_delay" in kw) else np.zeros(2)
            obs, _, term, trunc, info = env.step(a)
            states.append(info["state"])
            assert not (term or trunc)
        runs.append(np.array(states))
    assert np.array_equal(runs[0], runs[1])
