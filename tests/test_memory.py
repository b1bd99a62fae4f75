"""The controller's memory in the observation (``observe_actions``, ``observe_integrals``:
``cpa_gym.envs.memory``): its entries are the actions applied and the observed errors
integrated, computed here from the episode itself; the rest of every episode is the task's
without them, bit for bit, in the single and the native vector env; bad values are refused;
a policy trained with them loads and is evaluated with them."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import cpa_gym  # noqa: F401  (registers the tasks)
from cpa_gym.envs import OBS_NAMES
from cpa_gym_agents.policies.mirror import obs_signs

MEMORY = {"observe_actions": 3, "observe_integrals": True}
REAL = "CPABicycleRealistic-v1"


def _actions(n, seed=0):
    # beyond [-1, 1] too: the memory holds what the environment applied (clipped)
    return np.random.default_rng(seed).uniform(-1.3, 1.3, (n, 2)).astype(np.float32)


def _episode(env, actions, seed, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [(obs, 0.0, info)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, info))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("kw", [{}, {"obs_delay": 2}])
def test_the_memory_is_the_actions_applied_and_the_observed_errors_integrated(kw):
    env = gym.make(REAL, **MEMORY, **kw)
    cfg = env.unwrapped.cfg
    names = cfg.obs_names
    assert names[: len(OBS_NAMES)] == OBS_NAMES
    assert names[len(OBS_NAMES) :] == (
        "action_steer_1",
        "action_wheel_1",
        "action_steer_2",
        "action_wheel_2",
        "action_steer_3",
        "action_wheel_3",
        "speed_error_integral",
        "heading_error_integral",
    )
    assert env.observation_space.shape == (len(names),)
    actions = _actions(60)
    rows = _episode(env, actions, seed=3)
    assert len(rows) > 20
    applied = np.clip(actions, -1.0, 1.0)
    i_speed, i_head = OBS_NAMES.index("speed_error"), OBS_NAMES.index("heading_error")
    base = len(OBS_NAMES)
    sums = np.zeros(2)
    for t, (obs, _, _) in enumerate(rows):
        assert obs in env.observation_space
        for j in range(3):  # the action of step t - 1 - j, zero before the first
            want = applied[t - 1 - j] if t - 1 - j >= 0 else np.zeros(2)
            np.testing.assert_array_equal(obs[base + 2 * j : base + 2 * j + 2], want)
        if t > 0:
            sums += cfg.dt * obs[[i_speed, i_head]].astype(np.float64)
        np.testing.assert_allclose(obs[base + 6 :], sums, rtol=1e-6, atol=1e-9)


def test_the_episodes_are_the_task_s_without_the_memory_bit_for_bit():
    """Observations (their first entries), rewards and info of the single env; and of the
    native vector env through its autoresets."""
    actions = _actions(500, seed=1)
    plain, mem = gym.make(REAL), gym.make(REAL, **MEMORY)
    a, b = _episode(plain, actions, seed=9), _episode(mem, actions, seed=9)
    assert len(a) == len(b) > 10
    n = len(OBS_NAMES)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob[:n])
        assert ra == rb
        np.testing.assert_array_equal(ia["state"], ib["state"])
        np.testing.assert_array_equal(ia["torques"], ib["torques"])
        assert ia["push"] == ib["push"]
    kw = {"vectorization_mode": "vector_entry_point", "num_envs": 3}
    vp, vm = gym.make_vec(REAL, **kw), gym.make_vec(REAL, **kw, **MEMORY)
    op, _ = vp.reset(seed=4)
    om, _ = vm.reset(seed=4)
    ended = 0
    for t in range(300):
        act = np.tile(actions[t], (3, 1))
        op, rp, tp, up, ip = vp.step(act)
        om, rm, tm, um, im = vm.step(act)
        np.testing.assert_array_equal(op, om[:, :n])
        np.testing.assert_array_equal(rp, rm)
        np.testing.assert_array_equal(tp | up, tm | um)
        ended += int(np.sum(tp | up))
    assert ended > 0  # the random actions end episodes, so the autoreset was ridden


def test_an_autoreset_row_starts_its_memory_at_zero():
    env = gym.make_vec(REAL, vectorization_mode="vector_entry_point", num_envs=2, **MEMORY)
    env.reset(seed=0)
    n, done, actions = len(OBS_NAMES), np.zeros(2, bool), _actions(400, seed=2)
    for t in range(400):
        obs, _, term, trunc, _ = env.step(np.tile(actions[t], (2, 1)))
        if done.any():  # the step after an ending is the next episode's first observation
            np.testing.assert_array_equal(obs[done][:, n:], 0.0)
            return
        done = term | trunc
    pytest.fail("no episode ended")


def test_a_task_without_a_commanded_heading_integrates_the_speed_error_alone():
    env = gym.make("CPABicycleFullRange-v0", observe_integrals=True)
    assert env.unwrapped.cfg.obs_names[-1] == "speed_error_integral"
    assert env.observation_space.shape == (8 + 1,)  # the 8 balance numbers and the integral


@pytest.mark.parametrize(
    "kw, err, msg",
    [
        ({"observe_actions": -1}, ValueError, r"observe_actions must lie in \[0, 100\]"),
        ({"observe_actions": 1.5}, TypeError, "observe_actions must be a whole number"),
        ({"observe_actions": True}, TypeError, "observe_actions must be a whole number"),
        ({"observe_integrals": "yes"}, TypeError, "observe_integrals must be True or False"),
    ],
)
def test_bad_values_are_refused(kw, err, msg):
    with pytest.raises(err, match=msg):
        gym.make(REAL, **kw)


@pytest.mark.parametrize("key", ["observe_actions", "observe_integrals"])
def test_the_path_task_refuses_them(key):
    with pytest.raises((TypeError, ValueError), match=key):
        gym.make("CPABicyclePath-v0", **{key: 1 if key == "observe_actions" else True})


def test_the_mirror_knows_their_signs():
    names = gym.make(REAL, **MEMORY).unwrapped.cfg.obs_names[len(OBS_NAMES) :]
    assert obs_signs(names) == [-1.0, 1.0] * 3 + [1.0, -1.0]


def test_a_policy_trained_with_the_memory_loads_and_rides_with_it(tmp_path):
    """train.py on a memory task (a tiny run), then load_policy: its env keywords name the
    memory, and the evaluation builds its environments with them."""
    pytest.importorskip("stable_baselines3")
    from cpa_gym_agents.policies.loading import load_policy
    from cpa_gym_agents.rollouts.episodes import evaluate
    from cpa_gym_agents.training.main import main as train_main

    kw = {"time_limit": 0.6, **MEMORY}
    argv = ["--env", "CPABicycleFullRange-v1", "--timesteps", "256", "--n-envs", "4"]
    argv += ["--checkpoint-every", "256", "--eval-episodes", "0", "--no-progress"]
    argv += ["--hyperparams", json.dumps({"n_steps": 64, "batch_size": 64, "n_epochs": 1})]
    argv += ["--env-kwargs", json.dumps(kw), "--out", str(tmp_path / "run")]
    assert train_main(argv) == 0
    pol = load_policy(tmp_path / "run")
    assert pol.env_kwargs == MEMORY and pol.obs_size == len(OBS_NAMES) + 8
    rs = evaluate(pol, 2, 5, {"time_limit": 0.4}, env_id="CPABicycleFullRange-v1")
    assert len(rs) == 2 and all(np.isfinite(r["rms_roll_deg"]) for r in rs)
