"""Left-right symmetric policies (agents.mirror): exact by construction, kept by the safe
format, and the mirror they assume is the environment's own symmetry."""

import json

import gymnasium as gym
import numpy as np
import pytest

import cpa_gym  # noqa: F401
from agents.mirror import ACTION_SIGNS, MirrorRunningMeanStd, obs_signs
from agents.policies import load_policy
from agents.train import main as train_main
from cpa_gym.envs import OBS_NAMES
from cpa_gym.envs.path import path_obs_names


@pytest.fixture(scope="module")
def mirrored_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mirror") / "run"
    assert train_main(["--timesteps", "2048", "--hyperparams", '{"policy": "MirrorMlpPolicy"}',
                       "--solve-every", "0", "--eval-episodes", "0", "--no-progress",
                       "--out", str(out)]) == 0
    return out


def test_the_mirror_is_the_environments_symmetry():
    """Mirror a state (roll, steer, rates, heading, lateral position negated) and the steer
    torque: the episode is the mirror image of the original, observation by observation,
    with the same rewards (to rounding: the kernel's sums run in another order)."""
    signs = np.array(obs_signs(OBS_NAMES))
    ma = np.array(ACTION_SIGNS)
    env_a, env_b = gym.make("CPABicycleFullRange-v1"), gym.make("CPABicycleFullRange-v1")
    opts = {"target_speed": 0.9, "alpha": 0.05, "psi": -0.02, "alpha_dot": 0.1, "psi_dot": 0.2}
    mirrored = {"target_speed": 0.9, "alpha": -0.05, "psi": 0.02, "alpha_dot": -0.1,
                "psi_dot": -0.2}
    oa, _ = env_a.reset(seed=3, options=opts)
    ob, _ = env_b.reset(seed=3, options=mirrored)
    np.testing.assert_allclose(ob, signs * oa, rtol=0, atol=1e-7)
    rng = np.random.default_rng(0)
    for _ in range(100):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        oa, ra, ta, _, _ = env_a.step(a)
        ob, rb, tb, _, _ = env_b.step((ma * a).astype(np.float32))
        np.testing.assert_allclose(ob, signs * oa, rtol=1e-6, atol=1e-6)
        assert rb == pytest.approx(ra, abs=1e-9) and ta == tb


def test_a_mirrored_policy_is_exactly_symmetric_and_survives_the_safe_format(mirrored_run):
    spec = json.loads((mirrored_run / "policy.json").read_text())
    assert spec["policy_class"] == "MirrorMlpPolicy"
    assert spec["policy_kwargs"]["obs_signs"] == obs_signs(OBS_NAMES)
    safe = load_policy(mirrored_run)
    pickled = load_policy(mirrored_run / "model.zip", trust_pickle=True)
    obs = np.random.default_rng(1).normal(size=(64, 9)).astype(np.float32)
    signs = np.array(obs_signs(OBS_NAMES), np.float32)
    a = safe.act(obs)
    # Equal to rounding: the two halves of the batch may take different GEMM paths.
    np.testing.assert_allclose(a, np.array(ACTION_SIGNS, np.float32) * safe.act(obs * signs),
                               rtol=0, atol=1e-6)
    assert np.abs(a).max() > 1e-3                          # not trivially zero
    np.testing.assert_array_equal(a, pickled.act(obs))
    straight = np.zeros((3, 9), np.float32)
    straight[:, 4] = straight[:, 5] = (0.6, 1.5, 3.0)
    assert np.all(np.abs(safe.act(straight)[:, 0]) < 1e-6)   # no standing steer torque
    with np.load(mirrored_run / "normalize.npz") as z:
        assert np.all(z["obs_mean"][signs < 0] == 0.0)


def test_mirrored_statistics_count_each_batch_with_its_image():
    signs = np.array([-1.0, 1.0, -1.0])
    rms = MirrorRunningMeanStd(signs)
    x = np.random.default_rng(2).normal(loc=(0.7, 2.0, -0.3), size=(50, 3))
    rms.update(x)
    assert rms.mean[0] == 0.0 and rms.mean[2] == 0.0
    assert rms.mean[1] == pytest.approx(x[:, 1].mean(), rel=1e-3)
    assert rms.var[0] == pytest.approx(np.mean(x[:, 0] ** 2), rel=1e-3)


def test_every_tasks_observations_have_a_mirror_image():
    assert obs_signs(OBS_NAMES) == [-1, -1, -1, -1, 1, 1, 1, -1, -1]
    path = obs_signs(path_obs_names((1.0, 2.0, 4.0)))
    assert path[-5:] == [-1.0] * 5                      # heading and lateral error, curvatures
    assert obs_signs(OBS_NAMES[:2], frame_stack=3) == [-1.0, -1.0] * 3
    with pytest.raises(ValueError, match="'wind'.*mirror image is not known"):
        obs_signs(("roll", "wind"))


@pytest.mark.parametrize("argv, err", [
    (["--algo", "sac", "--hyperparams", '{"policy": "MirrorMlpPolicy"}'], "PPO's"),
    (["--hyperparams", '{"policy": "CnnPolicy"}'], "policy must be MlpPolicy or MirrorMlpPolicy"),
])
def test_bad_mirror_requests_fail_with_one_line(tmp_path, capsys, argv, err):
    with pytest.raises(SystemExit):
        train_main(argv + ["--timesteps", "64", "--out", str(tmp_path / "x"), "--no-progress",
                           "--solve-every", "0", "--eval-episodes", "0"])
    assert err in capsys.readouterr().err
