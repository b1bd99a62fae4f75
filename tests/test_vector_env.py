"""The native vector env and the SB3 VecEnv against the single env, seed for seed."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from envref import next_step_reference
from gymnasium.vector import AutoresetMode

import cpa_gym  # noqa: F401  (registration)
from cpa_gym.envs import CPABicycleEnv, CPABicycleVectorEnv


@pytest.mark.parametrize(
    "kw",
    [{}, {"obs_noise": 0.01, "time_limit": 0.6}, {"speed_range": (1.0, 1.5), "time_limit": 1.0}],
)
def test_vector_matches_single_env(kw):
    n, seed, T = 4, 100, 160
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (T, n, 2)).astype(np.float32)
    first, ref = next_step_reference(kw, seed, [None] * n, actions)
    obs0 = np.stack([o for o, _ in first])
    venv = CPABicycleVectorEnv(num_envs=n, **kw)
    obs, info = venv.reset(seed=seed)
    np.testing.assert_array_equal(obs, obs0)
    n_done = 0
    for t in range(T):
        obs, rew, term, trunc, info = venv.step(actions[t])
        for i in range(n):
            o, r, te, tr, inf = ref[t][i]
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr, (t, i)
            np.testing.assert_array_equal(info["state"][i], inf["state"])
            assert info["target_speed"][i] == inf["target_speed"]
            assert info["energy"][i] == inf["energy"]
            if te or tr:
                n_done += 1
                assert info["_reason"][i] and info["reason"][i] == inf["reason"]
            elif "_reason" in info:
                assert not info["_reason"][i]
    assert n_done >= 3  # the comparison went through autoresets


def test_make_vec_uses_native_vector_env():
    venv = gym.make_vec("CPABicycle-v0", num_envs=3)
    assert isinstance(venv.unwrapped, CPABicycleVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.single_action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    assert info["state"].shape == (3, 10) and info["weave_speed"].shape == (3,)
    obs, r, term, trunc, info = venv.step(venv.action_space.sample())
    assert obs.shape == (3, 8) and r.shape == (3,) and term.dtype == bool
    venv.close()


def test_vector_time_limit_and_max_episode_steps():
    venv = CPABicycleVectorEnv(
        num_envs=2,
        time_limit=0.1,
        init_roll=0.0,
        init_steer=0.0,
        init_roll_rate=0.0,
        init_steer_rate=0.0,
    )
    venv.reset(seed=0)
    for _k in range(5):
        obs, r, term, trunc, info = venv.step(np.zeros((2, 2)))
    assert trunc.all() and not term.any() and list(info["reason"]) == ["time_limit"] * 2
    obs, r, term, trunc, info = venv.step(np.zeros((2, 2)))  # autoreset step
    assert not trunc.any() and np.all(r == 0) and np.all(info["time"] == 0)
    capped = gym.make_vec("CPABicycle-v0", num_envs=2, max_episode_steps=3)
    capped.reset(seed=0)
    for _k in range(3):
        trunc = capped.step(np.zeros((2, 2)))[3]
    assert trunc.all()


def test_vector_validation():
    venv = CPABicycleVectorEnv(num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="num_envs"):
        CPABicycleVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="max_roll"):
        CPABicycleVectorEnv(num_envs=2, max_roll=-1.0)
    with pytest.raises(ValueError, match="unknown reset option"):
        venv.reset(options={"beta": 1.0})


def test_vector_options_scalar_and_per_env():
    venv = CPABicycleVectorEnv(num_envs=3)
    obs, info = venv.reset(seed=0, options={"alpha": 0.05, "target_speed": [2.5, 3.0, 3.5]})
    np.testing.assert_array_equal(info["state"][:, 4], 0.05)
    np.testing.assert_array_equal(info["target_speed"], [2.5, 3.0, 3.5])


def test_vector_per_env_seed_list():
    venv = CPABicycleVectorEnv(num_envs=2)
    obs, _ = venv.reset(seed=[5, 9])
    e = CPABicycleEnv()
    np.testing.assert_array_equal(obs[1], e.reset(seed=9)[0])


# --------------------------------------------------------------------------- SB3
def test_sb3_vec_env_matches_single_env():
    from cpa_gym.envs.sb3 import CPABicycleSB3VecEnv, make_sb3_vec_env

    n, seed, T = 3, 40, 200
    kw = {"time_limit": 1.0}
    venv = make_sb3_vec_env(n, seed=seed, **kw)
    assert isinstance(venv, CPABicycleSB3VecEnv)
    envs = [CPABicycleEnv(**kw) for _ in range(n)]
    obs = venv.reset()
    np.testing.assert_array_equal(
        obs, np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    )
    rng = np.random.default_rng(2)
    n_trunc = n_term = 0
    for _t in range(T):
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, rew, dones, infos = venv.step(a)
        assert rew.dtype == np.float32 and dones.dtype == bool
        for i, e in enumerate(envs):
            o, r, te, tr, inf = e.step(a[i])
            assert np.float32(r) == rew[i] and dones[i] == (te or tr)
            if te or tr:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (tr and not te)
                assert infos[i]["reason"] == inf["reason"]
                n_trunc += tr
                n_term += te
                o, _ = e.reset()
            np.testing.assert_array_equal(obs[i], o)
    assert n_trunc >= 1 and n_term >= 1


def test_sb3_vec_env_checker_and_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from cpa_gym.envs.sb3 import make_sb3_vec_env

    venv = VecMonitor(make_sb3_vec_env(4, seed=0))
    assert venv.get_attr("render_mode") == [None] * 4
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * 4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # PPO's batch-size advice
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=64,
            batch_size=64,
            n_epochs=1,
            seed=0,
            device="cpu",
            verbose=0,
        )
        model.learn(total_timesteps=256)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4, 2)
    venv.close()


@pytest.mark.parametrize("spread, heading", [(0.0, None), (0.2, None), (0.0, "random")])
def test_info_of_one_row_is_that_row_of_the_batch_info(spread, heading):
    """The single env's and SB3's per-env info are row i of the vector env's info (with a
    fixed bicycle, with one drawn per episode, and with random heading commands)."""
    from cpa_gym.envs import INFO_KEYS
    from cpa_gym.envs.spec import HEADING_INFO_KEYS

    venv = CPABicycleVectorEnv(
        num_envs=3, param_spread=spread, heading_command=heading, heading_interval=0.02
    )
    venv.reset(seed=4)
    venv.step(np.full((3, 2), 0.3))
    core = venv._core
    keys = core.cfg.info_keys
    assert set(keys) == set(INFO_KEYS) | (set(HEADING_INFO_KEYS) if heading else set())
    cols = core.info()
    assert set(cols) == set(keys)
    for i in range(3):
        row = core.info(i)
        assert set(row) == set(keys)
        for k in keys:
            if cols[k] is None:
                assert row[k] is None
            elif k == "params":
                assert set(row[k]) == set(cols[k])
                for name, v in row[k].items():
                    np.testing.assert_array_equal(np.asarray(v), cols[k][name][i], err_msg=name)
            else:
                np.testing.assert_array_equal(np.asarray(row[k]), cols[k][i], err_msg=k)
        assert isinstance(row["energy"], float) and isinstance(row["position"], tuple)
