"""Integrator faults: a state driven to a capsize, the constraint singularity or a non-finite
derivative in the middle of a control step ends the episode with the right reason, a finite
final state, and leaves the environment (or the other sub-environments) healthy.

(The model refusing out-of-domain states is in tests/test_model.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from envref import next_step_reference

from cpa_gym.envs import CPABicycleEnv, CPABicycleVectorEnv

CALM = {"alpha": 0.0, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0}

# name -> (env keywords, reset options, action, expected reason, steps allowed)
FAULTS = {
    # roll rate at the bound from a 29 degree lean: past 45 degrees inside the first step
    "capsize_roll_rate": ({}, {"alpha": 0.5, "alpha_dot": 19.5}, [0.0, 0.0], "capsize", 1),
    # a capsize threshold just above the initial roll range: falls over within a few steps
    "capsize_tiny_max_roll": (
        {"max_roll": 0.06, "speed_range": (1.0, 1.2)},
        {"alpha": 0.05, "alpha_dot": 0.5},
        [0.0, 0.0],
        "capsize",
        20,
    ),
    # large steer, large steer rate and full steer torque: through the margin in one step
    "singular_steer": (
        {},
        {"psi": 1.2, "psi_dot": 40.0, "chi_dot": 30.0},
        [1.0, 0.0],
        "singular",
        1,
    ),
    # an absurd (but valid) torque scale makes the derivative overflow in the first
    # substep: a non-finite integration result, reported as "singular"
    "nonfinite_torque": ({"max_steer_torque": 1e300}, {}, [1.0, 0.0], "singular", 1),
}


def run_to_fault(env, opts, action, max_steps, seed=3):
    obs0, info0 = env.reset(seed=seed, options=opts)
    for k in range(max_steps):
        obs, r, term, trunc, info = env.step(np.array(action))
        if term or trunc:
            return k + 1, info0, (obs, r, term, trunc, info)
    raise AssertionError(f"no fault within {max_steps} steps")


def episode(env, seed, n, options=None):
    out = [env.reset(seed=seed, options=options)]
    rng = np.random.default_rng(seed)
    scale = 0.3 if env.cfg.max_steer_torque < 1e3 else 0.0  # 1e300 N m: zero torque only
    for _ in range(n):
        out.append(env.step(rng.uniform(-scale, scale, 2)))
        if out[-1][2] or out[-1][3]:
            break
    return out


def assert_same_episode(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=False):
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[-1]["state"], y[-1]["state"])
        assert x[1:-1] == y[1:-1]


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_ends_episode_with_reason_and_env_recovers(name):
    kw, opts, action, reason, max_steps = FAULTS[name]
    env = CPABicycleEnv(**kw)
    n, info0, (obs, r, term, trunc, info) = run_to_fault(env, opts, action, max_steps)
    assert term and not trunc and info["reason"] == reason, (n, info.get("reason"))
    s = info["state"]
    assert s.shape == (10,) and np.all(np.isfinite(s)), s
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    assert r == 0.0
    assert all(math.isfinite(info[k]) for k in ("energy", "heading", "speed", "time"))
    cfg = env.cfg
    if reason == "capsize":
        assert abs(s[4]) > cfg.max_roll
        assert cfg.bike.constraint_margin(s) > 0  # still in the model's domain
    elif name == "singular_steer":
        assert cfg.min_margin <= cfg.bike.constraint_margin(s) < cfg.min_margin + 0.2
    else:  # non-finite in the first substep: the start state is kept, nothing moved
        np.testing.assert_array_equal(s, info0["state"])
    cfg.bike.check_state(s)  # the model accepts it
    # The next reset gives a normal episode, bit for bit the one a fresh env gives.
    after = episode(env, 11, 40, CALM)
    assert after[0][1]["time"] == 0.0 and "reason" not in after[0][1]
    assert len(after) > 3 and not after[1][2], "the new episode failed at once"
    assert_same_episode(after, episode(CPABicycleEnv(**kw), 11, 40, CALM))
    # Stepping after the terminal step without reset does not crash or leak non-finite numbers.
    env2 = CPABicycleEnv(**kw)
    run_to_fault(env2, opts, action, max_steps)
    obs2, r2, term2, trunc2, info2 = env2.step(np.zeros(2))
    assert np.all(np.isfinite(obs2)) and math.isfinite(r2) and np.all(np.isfinite(info2["state"]))


def check_vector_against_refs(venv, kw, seed, row_opts, actions):
    n = venv.num_envs
    first, ref = next_step_reference(kw, seed, row_opts, actions)
    options = {k: [o[k] for o in row_opts] for k in row_opts[0]}
    obs, info = venv.reset(seed=seed, options=options)
    np.testing.assert_array_equal(obs, np.stack([f[0] for f in first]))
    ended = {}
    for t, a in enumerate(actions):
        obs, rew, term, trunc, info = venv.step(a)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert np.all(np.isfinite(info["state"])) and np.all(np.isfinite(info["energy"]))
        for i in range(n):
            o, r, te, tr, inf = ref[t][i]
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {t}, sub-env {i}")
            np.testing.assert_array_equal(info["state"][i], inf["state"])
            assert (rew[i], term[i], trunc[i]) == (r, te, tr), (t, i)
            if te or tr:
                assert info["_reason"][i] and info["reason"][i] == inf["reason"]
                ended.setdefault(i, []).append((t, inf["reason"]))
    return ended


def test_vector_env_faulting_sub_envs_autoreset_others_unaffected():
    kw = {}
    seed = 40
    row_opts = [
        dict(CALM, chi_dot=60.0),
        {"alpha": 0.0, "psi": 1.2, "alpha_dot": 0.0, "psi_dot": 40.0, "chi_dot": 30.0},
        {"alpha": 0.5, "psi": 0.0, "alpha_dot": 19.5, "psi_dot": 0.0, "chi_dot": 60.0},
        dict(CALM, chi_dot=65.0),
    ]
    rng = np.random.default_rng(0)
    T = 40
    actions = rng.uniform(-0.2, 0.2, (T, 4, 2))
    actions[0, 1] = [1.0, 0.0]  # full steer torque into the singularity
    venv = CPABicycleVectorEnv(num_envs=4, **kw)
    ended = check_vector_against_refs(venv, kw, seed, row_opts, actions)
    assert ended.get(1, [None])[0] == (0, "singular"), ended
    assert ended.get(2, [None])[0] == (0, "capsize"), ended
    assert 0 not in ended and 3 not in ended, ended  # the others ran on untouched


def test_vector_env_nonfinite_fault_in_one_row():
    kw = {"max_steer_torque": 1e300}
    seed = 7
    row_opts = [dict(CALM, chi_dot=60.0)] * 3
    T = 15
    actions = np.zeros((T, 3, 2))
    actions[:, 0] = [1.0, 0.0]  # 1e300 N m: overflows in the first substep
    actions[:, 2] = [1e-302, 0.1]  # 0.01 N m: fine
    venv = CPABicycleVectorEnv(num_envs=3, **kw)
    ended = check_vector_against_refs(venv, kw, seed, row_opts, actions)
    assert [r for _, r in ended[0]] and all(r == "singular" for _, r in ended[0]), ended
    assert ended[0][0][0] == 0 and 1 not in ended and 2 not in ended, ended


def test_vector_env_tiny_max_roll_every_row_capsizes_and_restarts():
    venv = CPABicycleVectorEnv(num_envs=8, max_roll=0.06, speed_range=(1.0, 1.2))
    venv.reset(seed=5, options={"alpha": 0.055, "alpha_dot": 0.5})
    counts = np.zeros(8, int)
    pending = np.zeros(8, bool)
    for _t in range(300):
        obs, rew, term, trunc, info = venv.step(np.zeros((8, 2)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(info["state"]))
        assert not np.any((term | trunc) & pending)
        assert np.all(info["time"][pending] == 0) and np.all(rew[pending] == 0)
        if term.any():
            assert set(info["reason"][term]) == {"capsize"}
            assert np.all(np.abs(info["state"][term, 4]) > 0.06)
        counts += term
        pending = term | trunc
    assert np.all(counts >= 2), counts  # every row fell, restarted and fell again
