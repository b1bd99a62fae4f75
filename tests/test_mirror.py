"""Left-right symmetric policies (cpa_gym_agents.policies.mirror): exact by construction, kept by
the safe format, and the mirror they assume is the environment's own symmetry."""

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.running_mean_std import RunningMeanStd

import cpa_gym  # noqa: F401
from cpa_gym.envs import OBS_NAMES
from cpa_gym.envs.path_config import path_obs_names
from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy
from cpa_gym_agents.policies.mirror import ACTION_SIGNS, MirrorRunningMeanStd, obs_signs
from cpa_gym_agents.policies.symmetrize import main as symmetrize_main
from cpa_gym_agents.policies.symmetrize import symmetric_statistics, symmetrize
from cpa_gym_agents.training.main import main as train_main


@pytest.fixture(scope="module")
def mirrored_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mirror") / "run"
    assert (
        train_main(
            [
                "--timesteps",
                "2048",
                "--hyperparams",
                '{"policy": "MirrorMlpPolicy"}',
                "--solve-every",
                "0",
                "--eval-episodes",
                "0",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_the_mirror_is_the_environments_symmetry():
    """Mirror a state (roll, steer, rates, heading, lateral position negated) and the steer
    torque: the episode is the mirror image of the original, observation by observation,
    with the same rewards (to rounding: the kernel's sums run in another order)."""
    signs = np.array(obs_signs(OBS_NAMES))
    ma = np.array(ACTION_SIGNS)
    env_a, env_b = gym.make("CPABicycleFullRange-v1"), gym.make("CPABicycleFullRange-v1")
    opts = {"target_speed": 0.9, "alpha": 0.05, "psi": -0.02, "alpha_dot": 0.1, "psi_dot": 0.2}
    mirrored = {
        "target_speed": 0.9,
        "alpha": -0.05,
        "psi": 0.02,
        "alpha_dot": -0.1,
        "psi_dot": -0.2,
    }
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
    np.testing.assert_allclose(
        a, np.array(ACTION_SIGNS, np.float32) * safe.act(obs * signs), rtol=0, atol=1e-6
    )
    assert np.abs(a).max() > 1e-3  # not trivially zero
    np.testing.assert_array_equal(a, pickled.act(obs))
    straight = np.zeros((3, 9), np.float32)
    straight[:, 4] = straight[:, 5] = (0.6, 1.5, 3.0)
    assert np.all(np.abs(safe.act(straight)[:, 0]) < 1e-6)  # no standing steer torque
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
    assert path[-5:] == [-1.0] * 5  # heading and lateral error, curvatures
    assert obs_signs(OBS_NAMES[:2], frame_stack=3) == [-1.0, -1.0] * 3
    with pytest.raises(ValueError, match="'wind'.*mirror image is not known"):
        obs_signs(("roll", "wind"))


@pytest.mark.parametrize(
    "argv, err",
    [
        (["--algo", "sac", "--hyperparams", '{"policy": "MirrorMlpPolicy"}'], "PPO's"),
        (
            ["--hyperparams", '{"policy": "CnnPolicy"}'],
            "policy must be MlpPolicy or MirrorMlpPolicy",
        ),
        (["--hyperparams", '{"callback": "my.Callback"}'], "takes no rl-zoo callback"),
    ],
)
def test_bad_mirror_requests_fail_with_one_line(tmp_path, capsys, argv, err):
    with pytest.raises(SystemExit):
        train_main(
            argv
            + [
                "--timesteps",
                "64",
                "--out",
                str(tmp_path / "x"),
                "--no-progress",
                "--solve-every",
                "0",
                "--eval-episodes",
                "0",
            ]
        )
    assert err in capsys.readouterr().err


PLAIN = PRETRAINED_DIR / "base" / "full-range-turns"


def test_symmetric_statistics_are_those_the_mirrored_statistics_would_have_counted():
    signs = [-1.0, 1.0, -1.0]
    x = np.random.default_rng(4).normal(loc=(0.7, 2.0, -0.3), scale=(0.5, 1.0, 2.0), size=(400, 3))
    plain, mirrored = RunningMeanStd(shape=(3,)), MirrorRunningMeanStd(signs)
    plain.update(x)
    mirrored.update(x)
    got = symmetric_statistics({"obs_mean": plain.mean, "obs_var": plain.var}, signs)
    # Equal but for the prior (count 1e-4) each starts with, weighed against 400 or 800 rows.
    np.testing.assert_allclose(got["obs_mean"], mirrored.mean, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(got["obs_var"], mirrored.var, rtol=1e-5)


def test_symmetrize_averages_a_plain_policy_over_the_mirror(tmp_path):
    """The symmetrized policy is the average of the plain one over each observation and its
    mirror image: checked through load_policy on a copy of the plain policy that normalises
    with the symmetric statistics, where neither action is clipped."""
    out = tmp_path / "sym"
    symmetrize(PLAIN, out, check=200)
    spec = json.loads((out / "policy.json").read_text())
    assert spec["policy_class"] == "MirrorMlpPolicy" and spec["check"]["observations"] == 200
    with np.load(PLAIN / "policy.npz") as a, np.load(out / "policy.npz") as b:
        assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)
    same_stats = tmp_path / "plain"
    shutil.copytree(PLAIN, same_stats)
    shutil.copyfile(out / "normalize.npz", same_stats / "normalize.npz")
    sym, plain = load_policy(out), load_policy(same_stats)
    signs = np.array(obs_signs(OBS_NAMES), np.float32)
    ma = np.array(ACTION_SIGNS, np.float32)
    rng = np.random.default_rng(5)
    obs = rng.normal(0, 0.05, (400, 9)).astype(np.float32)
    obs[:, 4] = obs[:, 5] = rng.uniform(0.6, 3.8, 400)
    a, b = plain.act(obs), plain.act(obs * signs)
    inside = np.all(np.abs(a) < 0.999, axis=1) & np.all(np.abs(b) < 0.999, axis=1)
    assert inside.sum() > 100
    np.testing.assert_allclose(
        sym.act(obs)[inside], (0.5 * (a + ma * b))[inside], rtol=0, atol=1e-6
    )
    np.testing.assert_allclose(sym.act(obs * signs), ma * sym.act(obs), rtol=0, atol=1e-6)
    straight = np.zeros((3, 9), np.float32)
    straight[:, 4] = straight[:, 5] = (0.6, 1.5, 3.0)
    assert np.abs(plain.act(straight)[:, 0]).max() > 0.01  # the plain one's torque
    assert np.abs(sym.act(straight)[:, 0]).max() < 1e-6


def test_symmetrize_refuses_what_it_cannot_do(tmp_path, capsys):
    with pytest.raises(ValueError, match="another directory"):
        symmetrize(PLAIN, PLAIN)
    with pytest.raises(ValueError, match="MirrorMlpPolicy already"):
        symmetrize(PRETRAINED_DIR / "full-range", tmp_path / "x")
    with pytest.raises(SystemExit):
        symmetrize_main([str(tmp_path / "none"), "--out", str(tmp_path / "y")])
    assert "not a policy directory" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_a_mirror_policy_is_not_warm_started_into_a_plain_one():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from cpa_gym_agents.tasks import make_sb3_env
    from cpa_gym_agents.training.warmstart import init_from

    venv = VecNormalize(make_sb3_env("CPABicycleFullRange-v1", 2, 0))
    model = PPO(
        "MlpPolicy",
        venv,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [256, 256], "log_std_init": -1.5},
    )
    with pytest.raises(ValueError, match="is a MirrorMlpPolicy; train one too"):
        init_from(model, venv, PRETRAINED_DIR / "full-range", OBS_NAMES, OBS_NAMES)
