"""``info["contact_forces"]`` and ``info["friction_demand"]`` in every task: the ground's
force on each wheel at the state ``step`` returns with the torques just applied (at reset:
the drawn state, no torque yet), the same in the single, vector, SB3 and path environments,
and the same numbers ``CPABicycle.contact_forces`` gives for that state and those torques
(whose physics tests/test_contact_forces.py checks against Newton-Euler)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cpa_gym  # noqa: F401
from cpa_gym import CPABicycle
from cpa_gym.envs import INFO_KEYS

ACTIONS = np.array([[0.7, -0.3], [-1.5, 0.2], [0.1, 1.0], [-0.4, -0.9]], np.float32)


def _model(env):
    cfg = env.unwrapped.cfg
    return CPABicycle(cfg.params, cfg.steer_axis), cfg


def _check(info, bike, ts, tr):
    ref = bike.contact_forces(info["state"], ts, tr)
    np.testing.assert_array_equal(info["contact_forces"], ref)
    horizontal = np.hypot(ref[:, 0], ref[:, 1])
    np.testing.assert_array_equal(info["friction_demand"], horizontal / ref[:, 2])


@pytest.mark.parametrize("env_id", ["CPABicycle-v0", "CPABicycleFullRange-v1", "CPABicyclePath-v0"])
def test_single_env_reports_the_forces_of_the_state_it_returns(env_id):
    env = gym.make(env_id)
    bike, cfg = _model(env)
    _, info = env.reset(seed=3)
    assert set(INFO_KEYS) <= set(info)
    assert info["contact_forces"].shape == (2, 3) and info["friction_demand"].shape == (2,)
    _check(info, bike, 0.0, 0.0)
    for a in ACTIONS:
        _, _, term, trunc, info = env.step(a)
        clipped = np.clip(a.astype(np.float64), -1.0, 1.0)
        _check(info, bike, clipped[0] * cfg.max_steer_torque, clipped[1] * cfg.max_wheel_torque)
        assert not (term or trunc)


def test_the_normal_forces_carry_the_weight_and_the_lateral_ones_the_turn():
    """Riding straight and upright at a steady speed the wheels carry the weight; steering
    makes the ground push sideways."""
    env = gym.make("CPABicycle-v0")
    bike, cfg = _model(env)
    _, info = env.reset(
        seed=0, options={"alpha": 0.0, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0}
    )
    weight = cfg.params.total_mass * cfg.params.gravity
    assert info["contact_forces"][:, 2].sum() == pytest.approx(weight, rel=1e-9)
    assert np.abs(info["contact_forces"][:, :2]).max() < 1e-9 * weight
    for _ in range(10):
        _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert np.abs(info["contact_forces"][:, 1]).max() > 1e-3 * weight


def test_vector_and_sb3_envs_report_each_row_as_the_single_env_does():
    pytest.importorskip("stable_baselines3")
    from cpa_gym.envs.sb3 import make_sb3_vec_env

    n, env_id = 3, "CPABicycleFullRange-v1"
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    _, vinfo = vec.reset(seed=[10 + i for i in range(n)])
    sb3 = make_sb3_vec_env(n, seed=10, env_id=env_id)
    sb3.reset()
    singles = [gym.make(env_id) for _ in range(n)]
    sinfos = [e.reset(seed=10 + i)[1] for i, e in enumerate(singles)]
    for i in range(n):
        np.testing.assert_array_equal(vinfo["contact_forces"][i], sinfos[i]["contact_forces"])
        np.testing.assert_array_equal(
            sb3.reset_infos[i]["friction_demand"], sinfos[i]["friction_demand"]
        )
    actions = ACTIONS[:n]
    _, _, _, _, vinfo = vec.step(actions)
    sb3.step_async(actions)
    _, _, _, infos = sb3.step_wait()
    for i in range(n):
        sinfo = singles[i].step(actions[i])[-1]
        np.testing.assert_array_equal(vinfo["contact_forces"][i], sinfo["contact_forces"])
        np.testing.assert_array_equal(vinfo["friction_demand"][i], sinfo["friction_demand"])
        np.testing.assert_array_equal(infos[i]["contact_forces"], sinfo["contact_forces"])


def test_drawn_bicycles_get_the_forces_of_their_own_parameters():
    """With a bicycle drawn per episode the vector env evaluates every row with its own
    parameters (the per-row lane kernels): each row as ``CPABicycle`` of that row's bicycle."""
    from cpa_gym import BicycleParameters

    n = 4
    vec = gym.make_vec(
        "CPABicycleFullRange-v1",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        param_spread=0.3,
    )
    vec.reset(seed=5)
    cfg = vec.cfg
    _, _, _, _, info = vec.step(ACTIONS[:n])
    for i in range(n):
        params = BicycleParameters.from_dict(
            {k: np.asarray(v[i]).tolist() for k, v in info["params"].items()}
        )
        bike = CPABicycle(params, cfg.steer_axis)
        a = np.clip(ACTIONS[i].astype(np.float64), -1.0, 1.0)
        ref = bike.contact_forces(
            info["state"][i], a[0] * cfg.max_steer_torque, a[1] * cfg.max_wheel_torque
        )
        np.testing.assert_array_equal(info["contact_forces"][i], ref)
    assert len({float(f) for f in info["contact_forces"][:, 0, 2]}) == n  # different bicycles
