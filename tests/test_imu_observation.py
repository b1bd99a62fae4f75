"""The IMU observation (task keyword ``observation="imu"``, ``cpa_gym.envs.observation``): its
readings are the rear-frame unit's (``cpa_gym.model.imu.imu_reading``, checked against the
sympy reference in tests/test_imu.py) at the state each step returns with the torques and
push acting there; its other entries and everything else of an episode are the state task's
bit for bit; noise, offsets, delay and the memory apply to it as to the state; the single and
the native vector env agree; its mirror signs are the model's; bad values are refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from test_memory import _episode as _ride  # one ride: (obs, reward, info) per step

import cpa_gym  # noqa: F401  (registers the tasks)
from cpa_gym import CPABicycle
from cpa_gym.envs.observation import IMU_OBS_NAMES
from cpa_gym.envs.realistic import IMU_SENSOR_BIAS, IMU_SENSOR_NOISE
from cpa_gym.model.imu import IMU_NAMES, imu_reading
from cpa_gym_agents.policies.mirror import obs_signs
from cpa_gym_agents.policies.registry import make_baseline

REAL = "CPABicycleRealistic-v1"
FULL = "CPABicycleFullRange-v1"
CLEAN = {"obs_noise": 0.0, "obs_bias": 0.0}
PUSH = {"push": {"time": 0.3, "force": 15.0, "duration": 0.1}}
KEPT = ("steer", "steer_rate", "speed", "target_speed", "speed_error", "heading_error")


def _actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 2)).astype(np.float32)


def _actions_of(name, seed, env_id=FULL, options=None, **kw):
    """The actions of baseline ``name``'s ride of ``env_id`` from ``seed``: a whole episode,
    the same in every observation (what is observed does not move the bicycle)."""
    env = gym.make(env_id, **kw)
    lqr = make_baseline(name, env)
    obs, _ = env.reset(seed=seed, options=options)
    out = []
    for _ in range(env.unwrapped.cfg.max_steps):
        a = np.asarray(lqr.predict(obs, deterministic=True)[0], np.float32)
        out.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return np.array(out)


def _reading(bike, info):
    return imu_reading(bike, info["state"], *info["torques"], info["push"])


def test_the_readings_are_the_unit_s_at_the_returned_state_and_the_rest_is_the_state_task_s():
    """With the realistic task's delay, lag, rate limit, pushes and road (no noise): every
    observation's readings equal ``imu_reading`` at info's state, torques and push (to the
    float32 observation's precision), its kept entries the state task's observation, and
    the states, rewards and torques the state task's, bit for bit."""
    actions = _actions_of("lqi", 5, REAL, PUSH, **CLEAN)
    imu = gym.make(REAL, observation="imu", **CLEAN)
    plain = gym.make(REAL, **CLEAN)
    bike = imu.unwrapped.cfg.bike
    names = imu.unwrapped.cfg.obs_names
    assert names == IMU_OBS_NAMES + ("heading_error",)
    a, b = _ride(imu, actions, 5, PUSH), _ride(plain, actions, 5, PUSH)
    assert len(a) == len(b) == 501
    pushed = 0
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        assert oa in imu.observation_space
        want = _reading(bike, ia)
        np.testing.assert_allclose(oa[:6], want, rtol=2e-6, atol=2e-6)
        kept = [plain.unwrapped.cfg.obs_names.index(n) for n in KEPT]
        np.testing.assert_array_equal(oa[6:], ob[kept])
        np.testing.assert_array_equal(ia["state"], ib["state"])
        np.testing.assert_array_equal(ia["torques"], ib["torques"])
        assert ra == rb
        pushed += ia["push"] != 0.0
    assert pushed >= 5  # the scripted pulse was read while it acted
    # the push moves the accelerometer: the reading without it differs by more than noise
    i = next(k for k, (_, _, info) in enumerate(a) if info["push"] != 0.0)
    info = a[i][2]
    unpushed = imu_reading(bike, info["state"], *info["torques"], 0.0)
    assert np.max(np.abs(unpushed[3:] - a[i][0][3:6])) > 0.1


def test_noise_and_offsets_are_drawn_per_reading_and_per_episode():
    """Noise: the observation less the clean one has each entry's standard deviation (within
    15 % over an episode's 500 steps), 0 where it is 0; offsets: constant over an episode
    and new in the next."""
    actions = _actions_of("lqr", 2)
    assert len(actions) == 500
    clean = _ride(gym.make(FULL, observation="imu"), actions, 2)
    noisy = _ride(gym.make(FULL, observation="imu", obs_noise=IMU_SENSOR_NOISE), actions, 2)
    assert len(clean) == len(noisy) == 501
    d = np.array([n[0] - c[0] for n, c in zip(noisy, clean, strict=True)], np.float64)
    sd = np.asarray(IMU_SENSOR_NOISE)
    on = sd > 0
    np.testing.assert_allclose(d[:, on].std(axis=0), sd[on], rtol=0.15)
    np.testing.assert_array_equal(d[:, ~on], 0.0)
    offsets = []
    for seed in (2, 3):
        acts = _actions_of("lqr", seed)[:50]
        ref = _ride(gym.make(FULL, observation="imu"), acts, seed)
        biased = _ride(gym.make(FULL, observation="imu", obs_bias=IMU_SENSOR_BIAS), acts, seed)
        e = np.array([b[0] - r[0] for b, r in zip(biased, ref, strict=True)], np.float64)
        np.testing.assert_allclose(e, np.broadcast_to(e[0], e.shape), atol=2e-6)
        offsets.append(e[0])
    on = np.asarray(IMU_SENSOR_BIAS) > 0
    assert np.all(np.abs(offsets[0] - offsets[1])[on] > 0)
    assert np.all(np.abs(offsets[0])[on] < 5 * np.asarray(IMU_SENSOR_BIAS)[on])


def test_the_native_vector_env_rows_are_the_single_env_s():
    """With every sensor and disturbance of the realistic task on, up to the first ending
    (the time limit at the latest)."""
    kw = {"observation": "imu", "obs_noise": IMU_SENSOR_NOISE, "obs_bias": IMU_SENSOR_BIAS}
    n, actions = 3, _actions_of("lqi", 10, REAL)
    vec = gym.make_vec(REAL, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(REAL, **kw) for _ in range(n)]
    ov, _ = vec.reset(seed=10)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(ov[i], env.reset(seed=10 + i)[0])
    for t in range(len(actions)):
        ov, rv, tv, uv, _ = vec.step(np.tile(actions[t], (n, 1)))
        for i, env in enumerate(singles):
            o, r, *_ = env.step(actions[t])
            np.testing.assert_array_equal(ov[i], o)
            assert rv[i] == r
        if np.any(tv | uv):
            return
    pytest.fail("no episode ended")


def test_the_delay_and_the_memory_read_the_imu_layout():
    actions = _actions(60, seed=6)
    now = _ride(gym.make(REAL, observation="imu", **CLEAN), actions, 7)
    late = _ride(gym.make(REAL, observation="imu", obs_delay=2, **CLEAN), actions, 7)
    for t in range(len(late)):
        np.testing.assert_array_equal(late[t][0], now[max(0, t - 2)][0])
    env = gym.make(REAL, observation="imu", observe_integrals=True, **CLEAN)
    names = env.unwrapped.cfg.obs_names
    assert names[-2:] == ("speed_error_integral", "heading_error_integral")
    rows = _ride(env, actions, 7)
    i, j = names.index("speed_error"), names.index("heading_error")
    dt = env.unwrapped.cfg.dt
    total = dt * np.sum([r[0][[i, j]].astype(np.float64) for r in rows[1:]], axis=0)
    np.testing.assert_allclose(rows[-1][0][-2:], total, rtol=1e-6, atol=1e-9)


def test_the_mirror_signs_are_the_model_s():
    """The mirror image (roll, steer, their rates, the torques and push negated) reads each
    entry times its ``obs_signs`` sign: the policy's symmetry is the sensors'."""
    rng = np.random.default_rng(3)
    bike = CPABicycle()
    signs = np.array(obs_signs(IMU_NAMES))
    flip = np.array([1, -1, -1, 1, -1, -1, 1, -1, -1, 1])  # x, y, theta, chi_f, ..., chi_dot
    for _ in range(20):
        s = bike.upright_state(rng.uniform(1, 3), alpha=rng.uniform(-0.5, 0.5))
        s[[5, 7, 8]] = rng.uniform(-0.5, 0.5, 3)
        s[2] = rng.uniform(-3, 3)
        Ts, Tr, f = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-30, 30)
        r = imu_reading(bike, s, Ts, Tr, f)
        m = imu_reading(bike, s * flip, -Ts, Tr, -f)
        np.testing.assert_allclose(m, signs * r, rtol=1e-12, atol=1e-12)
    assert set(signs[[0, 2, 4]]) == {-1.0} and set(signs[[1, 3, 5]]) == {1.0}


@pytest.mark.parametrize(
    "kw, err, text",
    [
        ({"observation": "gps"}, ValueError, "observation must be one of"),
        ({"observation": 1}, TypeError, "observation must be one of"),
        ({"observation": "imu", "obs_noise": (0.01,) * 9}, ValueError, "gyro_x.*IMU_SENSOR_NOISE"),
    ],
)
def test_bad_values_are_refused(kw, err, text):
    with pytest.raises(err, match=text):
        gym.make("CPABicycleFullRange-v1", **kw)


def test_what_reads_the_state_refuses_the_imu_task():
    with pytest.raises(ValueError, match="path task observes the state"):
        gym.make("CPABicyclePath-v0", observation="imu")
    env = gym.make("CPABicycleFullRange-v1", observation="imu")
    for name in ("lqr", "lqi", "mpc-rt"):
        with pytest.raises(ValueError, match="reads the state"):
            make_baseline(name, env)
    make_baseline("passive", env)  # reads nothing


def test_a_run_on_the_imu_observation_checks_evaluates_and_ships_a_policy_that_rides_it(tmp_path):
    """train.py on it: its solve checks and final evaluation ride the LQR on the same
    episodes observing the state, and the exported policy loads with what it observes."""
    import json

    from cpa_gym_agents.policies.loading import load_policy
    from cpa_gym_agents.rollouts.episodes import evaluate
    from cpa_gym_agents.training.main import main as train_main

    out, pol = tmp_path / "run", tmp_path / "policy"
    argv = ["--out", str(out), "--export", str(pol), "--timesteps", "256", "--n-envs", "4"]
    argv += ["--hyperparams", '{"n_steps": 64, "batch_size": 64, "n_epochs": 1}']
    argv += ["--solve-every", "256", "--solve-episodes", "1", "--eval-episodes", "1"]
    argv += ["--no-progress", "--env-kwargs", '{"observation": "imu"}']
    assert train_main(argv) == 0
    report = json.loads((out / "eval.json").read_text())
    assert {"ppo", "lqr"} <= set(report["policies"])
    assert report["env_kwargs"] == {"observation": "imu"}
    policy = load_policy(pol)
    assert policy.env_kwargs == {"observation": "imu"} and policy.obs_size == 12
    res = evaluate(policy, 1, 0, speeds=[1.2], env_id=FULL)
    assert len(res) == 1 and res[0]["target_speed"] == 1.2


def test_a_baseline_beside_an_imu_policy_rides_the_same_task_observing_the_state():
    from cpa_gym_agents.training.solved import state_kwargs

    kw = {"observation": "imu", "obs_noise": IMU_SENSOR_NOISE, "obs_bias": 0.01, "dt": 0.02}
    assert state_kwargs(kw) == {"obs_bias": 0.01, "dt": 0.02}
    assert state_kwargs({"obs_noise": (0.1,) * 9}) == {"obs_noise": (0.1,) * 9}
    make_baseline("lqr", gym.make(FULL, **state_kwargs(kw)))  # builds
