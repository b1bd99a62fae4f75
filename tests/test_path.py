"""CPABicyclePath-v0: course geometry against closed forms, the lateral error's sign, the
end reasons, single vs vector vs SB3 bit for bit, the checkers, bad input, the baseline
and the warm start."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import quad

import cpa_gym  # noqa: F401  (registration)
from cpa_gym.envs import CPABicyclePathEnv, CPABicyclePathVectorEnv, PathConfig
from cpa_gym.envs.courses import (
    COURSE_LENGTH,
    COURSE_NAMES,
    MAX_RANDOM_CURVATURE,
    named_course,
    random_course,
)

ENV_ID = "CPABicyclePath-v0"


# --------------------------------------------------------------------------- geometry
def test_circle_distance_and_sign_match_the_closed_form():
    """Lateral error = R - |p - centre| (positive inside the left-hand circle: left of the
    course), progress = R * the polar angle, for points within 1.5 m of the circle."""
    c = named_course("circle")
    rng = np.random.default_rng(0)
    for _ in range(200):
        phi = rng.uniform(0.2, COURSE_LENGTH / 6.0 - 0.2)
        d = rng.uniform(-1.5, 1.5)
        r = 6.0 - d
        x, y = r * math.sin(phi), 6.0 - r * math.cos(phi)
        lat, s, tangent = c.project(x, y, hint=6.0 * phi + rng.uniform(-0.5, 0.5))
        assert lat == pytest.approx(d, abs=2e-5)  # chord error DS^2 / (8 R) = 8e-6
        # Off the circle by d, the projection onto a chord of angle DS / R misplaces the
        # arc length by up to |d| DS / (2 R) (2.5 mm at 1.5 m) and the tangent by DS / R.
        assert s == pytest.approx(6.0 * phi, abs=abs(d) * 0.02 / 12 + 1e-9)
        assert tangent == pytest.approx(phi, abs=0.02 / 6)


def test_straight_distance_is_y_and_left_is_positive():
    c = named_course("straight")
    for x, y in [(3.0, 0.4), (17.2, -1.1), (39.0, 0.0)]:
        lat, s, tangent = c.project(x, y, hint=x)
        assert lat == pytest.approx(y, abs=1e-12) and s == pytest.approx(x, abs=1e-9)
        assert tangent == 0.0


@pytest.mark.parametrize(
    "name, f, df",
    [
        (
            "lane-change",
            lambda x: (
                0.0
                if x < 10
                else 2.0
                if x > 30
                else 2
                * (10 * ((x - 10) / 20) ** 3 - 15 * ((x - 10) / 20) ** 4 + 6 * ((x - 10) / 20) ** 5)
            ),
            lambda x: (
                0.0
                if x < 10 or x > 30
                else 2
                * (
                    30 * ((x - 10) / 20) ** 2
                    - 60 * ((x - 10) / 20) ** 3
                    + 30 * ((x - 10) / 20) ** 4
                )
                / 20
            ),
        ),
        (
            "slalom",
            lambda x: 1 - math.cos(2 * math.pi * x / 12),
            lambda x: 2 * math.pi / 12 * math.sin(2 * math.pi * x / 12),
        ),
    ],
)
def test_graph_courses_lie_on_their_curves_at_their_arc_lengths(name, f, df):
    """Every stored point is on y = f(x), and its arc length is the quadrature of
    sqrt(1 + f'^2) (scipy.quad: another integrator than the course's)."""
    c = named_course(name)
    inside = (c.s >= 0) & (c.s <= COURSE_LENGTH)
    pts, s = c.points[inside], c.s[inside]
    for k in range(0, len(s), 97):
        x, y = pts[k, 0], pts[k, 1]
        assert y == pytest.approx(f(x), abs=1e-12)
        arc = quad(lambda u: math.sqrt(1 + df(u) ** 2), 0.0, x, limit=200)[0]
        assert arc == pytest.approx(s[k], abs=1e-6)
        assert pts[k, 2] == pytest.approx(math.atan(df(x)), abs=1e-12)


def test_named_course_ends_and_extensions():
    for name in COURSE_NAMES:
        c = named_course(name)
        steps = np.hypot(*np.diff(c.points[:, :2], axis=0).T)
        assert np.allclose(steps, steps[0], atol=1e-5)  # arc-length spacing
        assert c.points[np.searchsorted(c.s, 0.0), :2] == pytest.approx([0.0, 0.0], abs=1e-12)
    end = named_course("circle").points[np.searchsorted(named_course("circle").s, 40.0)]
    assert end[:2] == pytest.approx([6 * math.sin(40 / 6), 6 - 6 * math.cos(40 / 6)], abs=1e-9)


def test_random_courses_obey_the_curvature_bound_and_continuous_heading():
    rng = np.random.default_rng(3)
    names = set()
    for _ in range(60):
        c = random_course(rng)
        names.add(c.name)
        inside = (c.s >= 0) & (c.s <= COURSE_LENGTH)
        if c.name == "chain":
            assert np.abs(c.points[inside, 3]).max() <= MAX_RANDOM_CURVATURE + 1e-12
        dth = np.abs(np.diff(c.points[:, 2]))
        assert dth.max() <= 0.02 * 0.28 + 1e-9  # heading continuous: DS * |kappa|
    assert "chain" in names and len(names) >= 3


# --------------------------------------------------------------------------- the env
def _ride(env, policy, seed, options):
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(1)
    start = True
    while True:
        a, _ = policy.predict(obs, episode_start=[start])
        start = False
        obs, r, te, tr, info = env.step(a)
        if te or tr:
            return te, tr, info


def test_end_reasons():
    from cpa_gym_agents.policies.registry import make_baseline

    env = gym.make(ENV_ID, course="straight")
    lqr = make_baseline("path-lqr", env)
    te, tr, info = _ride(env, lqr, 1, {"target_speed": 2.5})
    assert (te, tr, info["reason"]) == (False, True, "finished")
    assert info["progress"] >= COURSE_LENGTH and abs(info["lateral_error"]) < 0.2
    # Started at a fifth of the target speed with no time to spare: out of time.
    env = gym.make(ENV_ID, course="straight", time_margin=0.0)
    te, tr, info = _ride(env, lqr, 2, {"target_speed": 2.5, "chi_dot": 0.5 / 0.06})
    assert (te, tr, info["reason"]) == (False, True, "time_limit")
    assert info["time"] == pytest.approx(40.0 / 2.5, abs=0.02)
    # Steering to balance without any course: the straight course is left at 0.3 m.
    env = gym.make(ENV_ID, course="circle", off_course=0.3)
    te, tr, info = _ride(
        env, make_baseline("lqr", gym.make("CPABicycle-v0")), 3, {"target_speed": 2.0}
    )
    assert (te, tr, info["reason"]) == (True, False, "off_course")
    assert abs(info["lateral_error"]) > 0.3
    # No control at 0.8 m/s: it falls.
    env = gym.make(ENV_ID, course="slalom")
    te, tr, info = _ride(env, make_baseline("passive", env), 4, {"target_speed": 0.8})
    assert te and not tr and info["reason"] in ("capsize", "singular")


def test_checkers():
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(ENV_ID).unwrapped, skip_render_check=True)
    from stable_baselines3.common.env_checker import check_env as sb3_check

    sb3_check(CPABicyclePathEnv(course="lane-change"), warn=False)


def test_single_vector_sb3_bit_for_bit():
    from cpa_gym.envs.sb3 import CPABicyclePathSB3VecEnv, make_sb3_vec_env

    n, seed, T = 3, 77, 300
    kw = {"course": "random", "param_spread": 0.1, "obs_noise": 0.002, "time_margin": 0.0}
    rng = np.random.default_rng(5)
    actions = rng.uniform(-0.3, 0.3, (T, n, 2)).astype(np.float32)
    singles = [CPABicyclePathEnv(**kw) for _ in range(n)]
    first = [e.reset(seed=seed + i) for i, e in enumerate(singles)]
    venv = CPABicyclePathVectorEnv(num_envs=n, **kw)
    sb3 = make_sb3_vec_env(n, seed=seed, env_id=ENV_ID, **kw)
    assert isinstance(sb3, CPABicyclePathSB3VecEnv)
    obs, info = venv.reset(seed=seed)
    np.testing.assert_array_equal(obs, np.stack([o for o, _ in first]))
    np.testing.assert_array_equal(sb3.reset(), obs)
    assert list(info["course"]) == [i["course"] for _, i in first]
    done = [False] * n
    ends = 0
    for t in range(T):
        obs, rew, term, trunc, info = venv.step(actions[t])
        o3, r3, d3, i3 = sb3.step(actions[t])
        for i, e in enumerate(singles):
            if done[i]:
                o, inf = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, inf = e.step(actions[t][i])
                if te or tr:
                    ends += 1
                    assert info["reason"][i] == inf["reason"] == i3[i]["reason"]
                    np.testing.assert_array_equal(i3[i]["terminal_observation"], o)
                else:
                    np.testing.assert_array_equal(o3[i], o)
                    assert r3[i] == np.float32(r)
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
            for k in ("lateral_error", "progress", "course_heading_error", "reward_lateral"):
                assert info[k][i] == inf[k], k
            assert info["course"][i] == inf["course"]
            done[i] = te or tr
        if any(done):
            break
    assert ends >= 1


def test_info_and_observation_agree():
    env = CPABicyclePathEnv(course="circle")
    obs, info = env.reset(seed=0, options={"target_speed": 1.5})
    names = env.cfg.obs_names
    assert env.observation_space.shape == (len(names),) == (14,)
    assert set(env.cfg.info_keys) <= set(info)
    assert info["course"] == "circle" and info["progress"] == 0.0
    assert obs[names.index("curvature")] == pytest.approx(1 / 6)
    for _ in range(50):
        obs, r, te, tr, info = env.step(np.zeros(2))
    assert obs[names.index("lateral_error")] == pytest.approx(info["lateral_error"], abs=1e-6)
    assert obs[names.index("course_heading_error")] == pytest.approx(
        info["course_heading_error"], abs=1e-6
    )
    assert r == pytest.approx(
        1
        + sum(
            info[k]
            for k in (
                "reward_speed",
                "reward_roll",
                "reward_effort",
                "reward_upright",
                "reward_lateral",
                "reward_course_heading",
                "reward_progress",
            )
        ),
        abs=1e-12,
    )


def test_bad_input_is_refused_with_a_reason():
    with pytest.raises(ValueError, match="course must be one of"):
        gym.make(ENV_ID, course="figure-eight")
    with pytest.raises(TypeError, match="course must be a string"):
        gym.make(ENV_ID, course=3)
    with pytest.raises(ValueError, match="time_limit: the path task's time limit"):
        gym.make(ENV_ID, time_limit=5.0)
    with pytest.raises(ValueError, match="preview"):
        gym.make(ENV_ID, preview=(1.0, -2.0))
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=r"options\['course'\] must be one of"):
        env.reset(options={"course": "loop"})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"target_heading": 0.1})
    env.reset(seed=0, options={"course": "slalom"})
    assert env.unwrapped._core.course_names[0] == "slalom"


def test_time_limit_follows_the_target_speed():
    cfg = PathConfig.from_kwargs()
    assert cfg.episode_limit(0.8) == math.ceil((40 / 0.8 + 10) / cfg.dt - 1e-9)
    assert cfg.max_steps >= cfg.episode_limit(cfg.target_speeds[0])


# --------------------------------------------------------------------------- agents
def test_path_lqr_follows_the_circle_at_low_speed():
    from cpa_gym_agents.policies.registry import make_baseline
    from cpa_gym_agents.rollouts.paths import evaluate_path

    env = gym.make(ENV_ID)
    r = evaluate_path(make_baseline("path-lqr", env), "circle", 0.8, 4, 123)
    assert r.completion == 1.0 and r.rms_lateral.max() < 0.3


def test_warm_start_acts_as_its_source_on_shared_observations(tmp_path):
    """A path policy initialised from the first-stage full-range one (base/full-range, the
    shipped path policy's source) acts exactly as the source
    does when the new observations carry no information (zero weights on them)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from cpa_gym.envs.sb3 import make_sb3_vec_env
    from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy
    from cpa_gym_agents.tasks import obs_names_of
    from cpa_gym_agents.training.warmstart import column_map, init_from

    src_dir = PRETRAINED_DIR / "base" / "full-range"
    source = load_policy(src_dir)
    src_names = obs_names_of(gym.make("CPABicycleFullRange-v1").unwrapped.cfg)
    new_cfg = CPABicyclePathEnv().cfg
    assert column_map(new_cfg.obs_names, src_names)[:9] == list(range(9))
    venv = VecNormalize(make_sb3_vec_env(2, seed=0, env_id=ENV_ID))
    model = PPO(
        "MlpPolicy",
        venv,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [256, 256], "log_std_init": -1.5},
    )
    summary = init_from(model, venv, src_dir, new_cfg.obs_names, src_names)
    assert summary["new_observations"] == [
        "lateral_error",
        "curvature",
        "curvature_ahead_1m",
        "curvature_ahead_2m",
        "curvature_ahead_4m",
    ]
    rng = np.random.default_rng(0)
    obs9 = rng.normal(0, 0.1, (16, 9)).astype(np.float32)
    obs9[:, 4:6] = 1.5
    obs14 = np.concatenate([obs9, rng.normal(0, 0.3, (16, 5)).astype(np.float32)], axis=1)
    venv.training = False
    a_new, _ = model.predict(venv.normalize_obs(obs14), deterministic=True)
    np.testing.assert_allclose(np.clip(a_new, -1, 1), source.act(obs9), atol=1e-6)


def test_init_from_the_same_task_keeps_the_return_statistics():
    """A fine-tune of the shipped path policy on its own task starts with its return
    statistics (the rewards the critic learnt) and its observation statistics at their own
    count (so that they move as slowly as in the source's training); from another task the
    return statistics start afresh and the observation count is WARM_COUNT."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from cpa_gym.envs.sb3 import make_sb3_vec_env
    from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy
    from cpa_gym_agents.policies.mirror import MirrorActorCriticPolicy, mirror_normalizer, obs_signs
    from cpa_gym_agents.training.warmstart import WARM_COUNT, init_from

    src_dir = PRETRAINED_DIR / "path"
    norm = np.load(src_dir / "normalize.npz")
    source = load_policy(src_dir)
    names = CPABicyclePathEnv(**source.env_kwargs).cfg.obs_names  # its preview
    mirror = json.loads((src_dir / "policy.json").read_text())["policy_class"] == (
        "MirrorMlpPolicy"
    )
    for same in (True, False):
        venv = VecNormalize(make_sb3_vec_env(2, seed=0, env_id=ENV_ID, **source.env_kwargs))
        kw = {"net_arch": [256, 256], "log_std_init": -1.5}
        if mirror:  # the shipped policy's own kind, as train.py builds it
            kw["obs_signs"] = obs_signs(names)
            mirror_normalizer(venv, kw["obs_signs"])
        model = PPO(
            MirrorActorCriticPolicy if mirror else "MlpPolicy",
            venv,
            seed=0,
            device="cpu",
            policy_kwargs=kw,
        )
        summary = init_from(model, venv, src_dir, names, names, same_task=same)
        if same:
            assert summary["return_statistics"] == "copied"
            assert venv.ret_rms.var == float(norm["ret_var"]) != 1.0
            assert venv.ret_rms.count == float(norm["ret_count"])
            assert venv.obs_rms.count == float(norm["obs_count"]) > 10 * WARM_COUNT
        else:
            assert summary["return_statistics"] == "fresh"
            assert venv.ret_rms.var == 1.0
            assert venv.obs_rms.count == WARM_COUNT
        np.testing.assert_array_equal(venv.obs_rms.mean, norm["obs_mean"])
        np.testing.assert_array_equal(venv.obs_rms.var, norm["obs_var"])
    obs = np.random.default_rng(1).normal(0, 0.2, (16, len(names))).astype(np.float32)
    obs[:, 4:6] = 1.5
    venv.training = False
    a, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(np.clip(a, -1, 1), source.act(obs), atol=1e-6)


def test_evaluate_cli_runs_the_path_evaluation(capsys, tmp_path):
    import json

    from cpa_gym_agents.evaluation.evaluate import main

    out = tmp_path / "path.json"
    assert (
        main(
            [
                "--env",
                ENV_ID,
                "--policy",
                "path-lqr",
                "--course",
                "lane-change",
                "--speeds",
                "2.5",
                "0.3",
                "--episodes",
                "2",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "task CPABicyclePath-v0; courses lane-change; 2 episodes" in text
    assert "0.3 m/s lies outside the task's target range" in text
    rows = json.loads(out.read_text())["summaries"]["path-lqr"]
    assert [(r["course"], r["speed"], r["episodes"]) for r in rows] == [
        ("lane-change", 2.5, 2),
        ("lane-change", 0.3, 2),
    ]
    assert rows[0]["completion"] == 1.0


def test_the_path_evaluation_rides_on_the_task_keywords_it_is_given(capsys, tmp_path):
    """``--env-kwargs`` reaches the episodes: the 6 m circle at 2.5 m/s needs 0.11 of the
    load sideways in its steady turn alone (v^2 / (g R)), which a road of friction 0.1 does
    not hold."""
    import json

    from cpa_gym_agents.evaluation.evaluate import main

    argv = ["--env", ENV_ID, "--policy", "path-lqr", "--course", "circle", "--speeds", "2.5"]
    finished = {}
    for mu in (None, 0.1):
        out = tmp_path / f"{mu}.json"
        kw = ["--env-kwargs", json.dumps({"friction": mu})]
        assert main([*argv, "--episodes", "2", *kw, "--json", str(out)]) == 0
        rep = json.loads(out.read_text())
        assert rep["env_kwargs"] == {"friction": mu}
        finished[mu] = rep["summaries"]["path-lqr"][0]["completion"]
    assert finished == {None: 1.0, 0.1: 0.0}
    assert 'task keywords {"friction": 0.1}' in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([*argv, "--env-kwargs", '{"friction": -1}'])
    err = capsys.readouterr().err
    assert "--env-kwargs: " in err and "friction" in err


def test_path_evaluations_give_a_policy_the_preview_it_observes():
    """A policy trained with a longer preview is ridden in an environment that shows it,
    by the table (``evaluate_paths``) and by the optimum's rides alike."""
    from cpa_gym_agents.ceilings.paths import ride
    from cpa_gym_agents.rollouts.paths import evaluate_paths

    class Still:
        env_kwargs = {"preview": (1.0, 2.0, 4.0, 8.0)}
        seen = set()

        def reset(self, n):
            pass

        def act(self, obs, episode_start=None):
            self.seen.add(np.asarray(obs).shape[-1])
            return np.zeros((len(obs), 2), np.float32)

    pol = Still()
    evaluate_paths(pol, ["straight"], [2.5], 1, 0)
    ride(pol, "straight", 2.5)
    assert pol.seen == {PathConfig().n_obs + 1}
    with pytest.raises(ValueError, match="preview"):
        evaluate_paths(pol, ["straight"], [2.5], 1, 0, env_kwargs={"preview": (1.0, 2.0)})


def test_init_from_is_checked(tmp_path):
    from cpa_gym_agents.training.train import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--env", ENV_ID, "--init-from", str(tmp_path), "--out", str(tmp_path / "run")])


def test_init_from_a_policy_with_a_longer_preview(tmp_path):
    """A fine-tune of a policy trained with a longer preview, on that preview, copies every
    weight: the source's observation is built with the preview of its own meta.json."""
    from cpa_gym_agents.policies.loading import load_policy
    from cpa_gym_agents.training.main import main as train_main

    kw = json.dumps({"preview": [1.0, 2.0, 4.0, 8.0]})
    common = [
        "--env",
        ENV_ID,
        "--env-kwargs",
        kw,
        "--n-envs",
        "4",
        "--timesteps",
        "256",
        "--hyperparams",
        json.dumps(
            {
                "n_steps": 64,
                "batch_size": 64,
                "n_epochs": 1,
                "policy_kwargs": {"net_arch": [16, 16]},
            }
        ),
        "--eval-episodes",
        "0",
        "--no-progress",
    ]
    src, dst = tmp_path / "src", tmp_path / "dst"
    assert train_main([*common, "--out", str(src)]) == 0
    assert train_main([*common, "--init-from", str(src), "--out", str(dst)]) == 0
    warm = json.loads((dst / "meta.json").read_text())["warm_start"]
    assert warm["new_observations"] == [] and warm["widened"] == []
    assert load_policy(dst).obs_size == PathConfig(preview=(1, 2, 4, 8)).n_obs
