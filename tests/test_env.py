"""CPABicycle-v0: API conformance, validation, determinism, physics and rendering."""

import copy
import itertools
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg as sl

import cpa_gym
from cpa_gym.envs import CPABicycleEnv, weave_speed
from cpa_gym.integrate import step_states
from cpa_gym.reference import simulate

DEG = math.pi / 180


@pytest.fixture(scope="module")
def env():
    e = CPABicycleEnv()
    yield e
    e.close()


def rollout(e, seed, n, action_seed=123, options=None):
    """Random-action rollout with resets; returns the list of step tuples."""
    rng = np.random.default_rng(action_seed)
    out = [e.reset(seed=seed, options=options)]
    for _ in range(n):
        step = e.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out.append(step)
        if step[2] or step[3]:
            out.append(e.reset())
    return out


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=False):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:-1] == y[1:-1]
        np.testing.assert_array_equal(x[-1]["state"], y[-1]["state"])


# --------------------------------------------------------------------------- registration
def test_import_does_not_load_torch_or_sb3():
    code = "import sys, cpa_gym; print('torch' in sys.modules, 'stable_baselines3' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=str(__import__("pathlib").Path(cpa_gym.__file__).parents[1]),
    )
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.parametrize(
    "env_id", ["CPABicycle-v0", "cpa_gym:CPABicycle-v0", "CPABicycleFullRange-v0"]
)
def test_make(env_id):
    e = gym.make(env_id)
    spec = gym.spec("CPABicycle-v0")
    # The episode length has one home, the env's own time_limit: no TimeLimit wrapper.
    assert spec.max_episode_steps is None
    assert spec.reward_threshold == 0.95 * e.unwrapped.cfg.max_return == 475.0
    assert spec.vector_entry_point == "cpa_gym.envs.vector:CPABicycleVectorEnv"
    assert isinstance(e.unwrapped, CPABicycleEnv)
    assert e.unwrapped.dt == 0.02 and e.metadata["render_fps"] == 50
    obs, info = e.reset(seed=0)
    assert e.observation_space.contains(obs)
    e.close()


@pytest.mark.parametrize(
    "env_id", ["CPABicycle-v0", "CPABicycleFullRange-v0", "CPABicycle-v1", "CPABicycleFullRange-v1"]
)
def test_gymnasium_checker_no_warnings(env_id):
    from gymnasium.utils.env_checker import check_env

    for mode in (None, "rgb_array"):
        e = gym.make(env_id, render_mode=mode)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            check_env(e.unwrapped, skip_render_check=False)
        assert not w, [str(x.message) for x in w]
        e.close()


@pytest.mark.parametrize(
    "env_id", ["CPABicycle-v0", "CPABicycleFullRange-v0", "CPABicycle-v1", "CPABicycleFullRange-v1"]
)
def test_sb3_checker_no_warnings(env_id):
    from stable_baselines3.common.env_checker import check_env

    e = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_env(e, warn=True)
    assert not w, [str(x.message) for x in w]


def test_passive_checker_through_make_no_warnings():
    e = gym.make("CPABicycle-v0")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        e.reset(seed=1)
        for _ in range(5):
            e.step(e.action_space.sample())
    assert not w, [str(x.message) for x in w]


# --------------------------------------------------------------------------- task definition
def test_default_speed_range_from_weave_speed(env):
    w = weave_speed()
    p = env.cfg.params
    from cpa_gym.analysis.linear import self_stable_range

    chi_w = self_stable_range(env.bike)[0]
    assert w == pytest.approx((p.R + p.r) * chi_w, rel=1e-12)
    lo, hi = env.cfg.target_speeds
    assert lo == pytest.approx(0.6 * w) and hi == pytest.approx(0.95 * w)
    for s in range(20):
        _, info = env.reset(seed=s)
        assert lo <= info["target_speed"] <= hi
        assert info["weave_speed"] == w
        st = info["state"]
        assert st[9] == pytest.approx(info["target_speed"] / (p.R + p.r))
        assert abs(st[4]) <= env.cfg.init_roll and abs(st[5]) <= env.cfg.init_steer
        assert abs(st[7]) <= env.cfg.init_roll_rate and abs(st[8]) <= env.cfg.init_steer_rate
        np.testing.assert_array_equal(st[[0, 1, 2, 3, 6]], 0.0)


def test_info_contents(env):
    obs, info = env.reset(seed=3)
    keys = {"state", "energy", "position", "heading", "speed", "target_speed", "weave_speed"}
    assert keys <= set(info) and "reason" not in info
    assert info["state"].dtype == np.float64 and info["state"].shape == (10,)
    assert info["energy"] == pytest.approx(env.bike.energy(info["state"]))
    obs, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert keys <= set(info)
    assert info["position"] == (info["state"][0], info["state"][1])
    assert info["heading"] == info["state"][2]
    assert info["speed"] == pytest.approx(env.bike.forward_speed(info["state"]))
    assert type(r) is float and type(term) is bool and type(trunc) is bool
    info["state"][4] = 1.0  # a copy: the env is not affected
    assert env.state[4] != 1.0


def test_observation_layout(env):
    obs, info = env.reset(
        seed=0,
        options={
            "alpha": 0.1,
            "psi": -0.05,
            "alpha_dot": 0.2,
            "psi_dot": -0.3,
            "chi_dot": 50.0,
            "target_speed": 3.2,
        },
    )
    s = info["state"]
    v = env.bike.forward_speed(s)
    yaw = env.bike.dependent_velocities(s)[2]
    np.testing.assert_allclose(obs, [0.1, -0.05, 0.2, -0.3, v, 3.2, v - 3.2, yaw], rtol=1e-6)
    assert obs.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))


def _reset_upright(e, target_speed, **options):
    """Reset ``e`` (seed 0) upright and straight, at rest in roll and yaw, at ``target_speed``;
    ``options``: more reset options."""
    e.reset(
        seed=0,
        options={
            "alpha": 0.0,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "target_speed": target_speed,
            **options,
        },
    )


def _passive_return(e, zero):
    """The return of the rest of ``e``'s episode with the action ``zero``; the episode must
    run to its time limit."""
    total, done = 0.0, False
    while not done:
        _, r, term, trunc, _ = e.step(zero)
        total += r
        done = term or trunc
    assert trunc and not term
    return total


def test_reward_favours_target_speed_not_weave_speed():
    e = CPABicycleEnv()
    w = e.weave_speed
    rim = e.cfg.rim
    zero = np.zeros(2, np.float32)
    _reset_upright(e, 0.6 * w)
    r_target = e.step(zero)[1]
    _reset_upright(e, 0.6 * w, chi_dot=1.05 * w / rim)
    r_fast = e.step(zero)[1]
    assert r_target == pytest.approx(1.0, abs=1e-6)
    assert r_fast < 0.55
    # A whole episode riding (passively, self-stable) above the weave speed earns less than
    # 280; balancing at the target (upright running is an equilibrium) earns 500.
    returns = {}
    for name, chi_dot in (("fast", 1.05 * w / rim), ("target", 0.6 * w / rim)):
        _reset_upright(e, 0.6 * w, chi_dot=chi_dot)
        returns[name] = _passive_return(e, zero)
    assert returns["fast"] < 280.0
    assert returns["target"] == pytest.approx(500.0, abs=1e-6)
    rng = np.random.default_rng(0)
    e.reset(seed=1)
    for _ in range(300):
        obs, r, term, trunc, info = e.step(rng.uniform(-1, 1, 2))
        assert 0.0 <= r <= 1.0
        if term:
            assert r == 0.0 and info["reason"] in ("capsize", "singular")
            break


# --------------------------------------------------------------------------- episode end
def test_capsize_terminates():
    e = CPABicycleEnv()
    w = e.weave_speed
    e.reset(
        seed=0,
        options={
            "alpha": 10 * DEG,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "target_speed": 0.6 * w,
        },
    )
    for _k in range(500):
        obs, r, term, trunc, info = e.step(np.zeros(2))
        if term or trunc:
            break
    assert term and not trunc and info["reason"] == "capsize"
    assert abs(info["state"][4]) > e.cfg.max_roll
    assert e.observation_space.contains(obs) and r == 0.0


def test_singular_terminates():
    e = CPABicycleEnv()
    e.reset(
        seed=0,
        options={"alpha": 0.0, "psi": 1.3, "alpha_dot": 0.0, "psi_dot": 3.0, "chi_dot": 20.0},
    )
    for _k in range(100):
        obs, r, term, trunc, info = e.step(np.array([1.0, 0.0]))
        if term or trunc:
            break
    assert term and info["reason"] == "singular"
    # the final state is the last one the integrator accepted, just above the threshold
    assert e.cfg.min_margin <= e.bike.constraint_margin(info["state"]) < e.cfg.min_margin + 0.05
    assert e.observation_space.contains(obs)


def test_time_limit_truncates():
    e = CPABicycleEnv(time_limit=0.2)
    w = e.weave_speed
    e.reset(
        seed=0,
        options={
            "alpha": 0.0,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "target_speed": 0.9 * w,
        },
    )
    flags = [e.step(np.zeros(2))[2:5] for _ in range(10)]
    assert all(not t and not tr for t, tr, _ in flags[:-1])
    term, trunc, info = flags[-1]
    assert trunc and not term and info["reason"] == "time_limit"
    assert info["time"] == pytest.approx(0.2)


def test_make_time_limit_matches_env():
    e = gym.make("CPABicycle-v0")
    e.reset(
        seed=0,
        options={
            "alpha": 0.0,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "target_speed": 0.9 * weave_speed(),
        },
    )
    for k in range(500):  # noqa: B007  (k is read after the loop)
        obs, r, term, trunc, info = e.step(np.zeros(2))
        if term or trunc:
            break
    assert k == 499 and trunc and info["reason"] == "time_limit"


# --------------------------------------------------------------------------- actions
def test_action_validation(env):
    env.reset(seed=0)
    for bad in (np.zeros(3), np.zeros((1, 2)), 0.0, [0.0]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    with pytest.raises(TypeError, match="action"):
        env.step("ab")
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    env.step([0.1, 0.2])  # lists are fine


def test_actions_are_clipped():
    e1, e2 = CPABicycleEnv(), CPABicycleEnv()
    e1.reset(seed=5)
    e2.reset(seed=5)
    a = e1.step(np.array([7.0, -3.0]))
    b = e2.step(np.array([1.0, -1.0], np.float32))
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]


def test_zero_action_is_zero_torque(env):
    _, info = env.reset(seed=11)
    s0 = info["state"]
    cfg = env.cfg
    out, _ = step_states(
        cfg.p, s0, 0.0, 0.0, cfg.dt, cfg.integrator, cfg.substeps, cfg.max_roll, cfg.min_margin
    )
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(info["state"], out)
    # and a = (1, 1) is (max_steer_torque, max_wheel_torque)
    _, info = env.reset(seed=11)
    out, _ = step_states(
        cfg.p,
        s0,
        cfg.max_steer_torque,
        cfg.max_wheel_torque,
        cfg.dt,
        cfg.integrator,
        cfg.substeps,
        cfg.max_roll,
        cfg.min_margin,
    )
    _, _, _, _, info = env.step(np.ones(2))
    np.testing.assert_array_equal(info["state"], out)


# --------------------------------------------------------------------------- physics
def test_zero_action_follows_dop853():
    e = CPABicycleEnv()
    chi = 70.0
    v = (e.cfg.params.R + e.cfg.params.r) * chi
    _, info = e.reset(
        seed=0,
        options={
            "alpha": 10 * DEG,
            "psi": -5 * DEG,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "chi_dot": chi,
            "target_speed": v,
        },
    )
    n = int(round(2.0 / e.dt))
    t = e.dt * np.arange(n + 1)
    ref = simulate(e.bike, info["state"], 2.0, rtol=1e-12, atol=1e-12, t_eval=t)
    assert ref.reason == "time_limit" and len(ref.t) == n + 1
    alphas = [info["state"][4]]
    for _k in range(n):
        obs, r, term, trunc, info = e.step(np.zeros(2, np.float32))
        assert not term
        alphas.append(info["state"][4])
    err = np.max(np.abs(np.array(alphas) - ref.states[:, 4]))
    assert err < 1e-6, err
    np.testing.assert_allclose(info["state"][[0, 1, 2]], ref.states[-1, [0, 1, 2]], atol=1e-6)


def _lqr_gain(bike, chi):
    from cpa_gym.analysis.linear import linearize

    A, B = linearize(bike, chi)
    b = B[:, :1]
    P = sl.solve_continuous_are(A, b, np.diag([10.0, 1.0, 1.0, 0.1]), np.array([[1.0]]))
    return (b.T @ P).ravel()


@pytest.mark.parametrize("frac", [0.6, 0.95])
def test_default_steer_limit_balances_worst_perturbation(frac):
    """Steer-only LQR + speed P loop within the default torque limits balances from every
    corner of the default perturbation box at both ends of the default speed range."""
    e = CPABicycleEnv()
    cfg = e.cfg
    v = frac * e.weave_speed
    K = _lqr_gain(e.bike, v / cfg.rim)
    peak = 0.0
    for sg in itertools.product((-1, 1), repeat=4):
        obs, _ = e.reset(
            options={
                "alpha": sg[0] * cfg.init_roll,
                "psi": sg[1] * cfg.init_steer,
                "alpha_dot": sg[2] * cfg.init_roll_rate,
                "psi_dot": sg[3] * cfg.init_steer_rate,
                "target_speed": v,
            }
        )
        ret = 0.0
        while True:
            ts = -K @ obs[:4].astype(float)
            peak = max(peak, abs(ts))
            a = np.array([ts / cfg.max_steer_torque, -2.0 * obs[6] / cfg.max_wheel_torque])
            obs, r, term, trunc, info = e.step(a)
            ret += r
            if term or trunc:
                break
        assert info["reason"] == "time_limit" and ret > 495
        assert info["speed"] < info["weave_speed"]
    assert peak < 0.6 * cfg.max_steer_torque


# --------------------------------------------------------------------------- determinism etc.
def test_same_seed_same_episode():
    assert_same(rollout(CPABicycleEnv(), 7, 300), rollout(CPABicycleEnv(), 7, 300))
    a, b = rollout(CPABicycleEnv(), 7, 5), rollout(CPABicycleEnv(), 8, 5)
    assert not np.array_equal(a[0][0], b[0][0])


def test_observation_noise():
    kw = dict(obs_noise=[0.01, 0.01, 0.02, 0.02, 0.05, 0.0, 0.05, 0.02])
    e = CPABicycleEnv(**kw)
    assert_same(rollout(e, 3, 200), rollout(CPABicycleEnv(**kw), 3, 200))
    obs, info = e.reset(seed=0)
    assert obs[5] == np.float32(info["target_speed"])  # zero std: exact
    diffs = []
    for _ in range(200):
        obs, r, term, trunc, info = e.step(np.zeros(2))
        diffs.append(obs[0] - info["state"][4])
        assert e.observation_space.contains(obs)
        if term or trunc:
            break
    assert 0.005 < np.std(diffs) < 0.02
    big = CPABicycleEnv(obs_noise=100.0)  # clipping keeps obs in the box
    obs, _ = big.reset(seed=0)
    assert big.observation_space.contains(obs)
    for _ in range(5):
        assert big.observation_space.contains(big.step(np.zeros(2))[0])


def test_pickle_and_deepcopy():
    e = CPABicycleEnv(obs_noise=0.01, render_mode="rgb_array")
    e.reset(seed=4)
    for _ in range(10):
        e.step(np.array([0.1, 0.0]))
    frame = e.render()
    clones = [pickle.loads(pickle.dumps(e)), copy.deepcopy(e)]
    acts = np.random.default_rng(0).uniform(-1, 1, (20, 2))
    ref = [e.step(x) for x in acts] + [e.reset()]
    for clone in clones:
        assert_same([clone.step(x) for x in acts] + [clone.reset()], ref)
        assert clone.render().shape == frame.shape


# --------------------------------------------------------------------------- reset options
def test_options_set_exact_state(env):
    opts = {
        "alpha": 0.1,
        "psi": -0.2,
        "alpha_dot": 0.3,
        "psi_dot": -0.4,
        "chi_dot": 55.0,
        "target_speed": 3.0,
    }
    _, info = env.reset(seed=0, options=opts)
    np.testing.assert_array_equal(info["state"][[4, 5, 7, 8, 9]], [0.1, -0.2, 0.3, -0.4, 55.0])
    assert info["target_speed"] == 3.0
    # keys left out are drawn as usual (same draws as without options)
    _, i1 = env.reset(seed=9)
    _, i2 = env.reset(seed=9, options={"alpha": 0.05})
    assert i2["state"][4] == 0.05 and i2["state"][5] == i1["state"][5]
    assert i2["target_speed"] == i1["target_speed"]
    # target speed alone also sets the initial rear-wheel rate
    _, i3 = env.reset(seed=9, options={"target_speed": 3.3})
    assert i3["state"][9] == pytest.approx(3.3 / env.cfg.rim)


@pytest.mark.parametrize(
    "opts, match",
    [
        ({"roll": 0.1}, "unknown reset option"),
        ({"alpha": float("nan")}, "alpha"),
        ({"psi": float("inf")}, "psi"),
        ({"alpha": 1.0}, "alpha"),  # beyond max_roll
        ({"chi_dot": -5.0}, "chi_dot"),
        ({"target_speed": 0.0}, "target_speed"),
        ({"target_speed": 1e3}, "target_speed"),
        ({"alpha_dot": 1e3}, "alpha_dot"),
        ({"psi_dot": "fast"}, "psi_dot"),
        ({"psi": 1.5}, "min_margin"),  # too close to the singularity
    ],
)
def test_bad_options(env, opts, match):
    # Python's rule: a value of the wrong type is a TypeError, a wrong value a ValueError.
    wrong_type = any(isinstance(v, str) for v in opts.values())
    with pytest.raises(TypeError if wrong_type else ValueError, match=match):
        env.reset(seed=0, options=opts)


# --------------------------------------------------------------------------- keywords
@pytest.mark.parametrize(
    "kw, match",
    [
        ({"params": "nope"}, "params"),
        ({"params": 3}, "params"),
        ({"steer_axis": "left"}, "steer_axis"),
        ({"speed_range": (3.0, 2.0)}, "speed_range"),
        ({"speed_range": (0.0, 2.0)}, r"speed_range\[0\]"),
        ({"speed_range": 2.0}, "speed_range"),
        ({"init_roll": -0.1}, "init_roll"),
        ({"init_steer": float("nan")}, "init_steer"),
        ({"init_roll_rate": -1.0}, "init_roll_rate"),
        ({"init_steer_rate": "x"}, "init_steer_rate"),
        ({"max_steer_torque": 0.0}, "max_steer_torque"),
        ({"max_wheel_torque": -1.0}, "max_wheel_torque"),
        ({"max_roll": 2.0}, "max_roll"),
        ({"max_roll": 0.01}, "max_roll"),
        ({"min_margin": 0.0}, "min_margin"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("inf")}, "dt"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "substeps"),
        ({"dt": 0.1, "substeps": 1}, "substeps"),
        ({"obs_noise": -0.1}, "obs_noise"),
        ({"obs_noise": [0.1, 0.2]}, "obs_noise"),
        ({"time_limit": -1.0}, "time_limit"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_bad_keywords(kw, match):
    wrong_type = {"params": 3, "speed_range": 2.0, "init_steer_rate": "x", "substeps": 2.5}
    is_type_error = any(wrong_type.get(k, object()) == v for k, v in kw.items())
    with pytest.raises(TypeError if is_type_error else ValueError, match=match):
        CPABicycleEnv(**kw)


def test_keywords_take_effect():
    e = CPABicycleEnv(
        params="thesis",
        steer_axis="appendix",
        speed_range=(1.0, 1.5),
        init_roll=0.0,
        init_steer=0.0,
        init_roll_rate=0.0,
        init_steer_rate=0.0,
        dt=0.01,
        substeps=2,
        time_limit=0.05,
    )
    assert e.dt == 0.01 and e.metadata["render_fps"] == 100
    assert e.weave_speed == weave_speed("thesis", "appendix")
    _, info = e.reset(seed=0)
    assert 1.0 <= info["target_speed"] <= 1.5
    np.testing.assert_array_equal(info["state"][[4, 5, 7, 8]], 0.0)
    steps = 0
    while True:
        steps += 1
        if e.step(np.zeros(2))[3]:
            break
    assert steps == 5


# --------------------------------------------------------------------------- rendering
def test_rgb_frame_shows_a_bicycle():
    e = CPABicycleEnv(render_mode="rgb_array")
    opts = {"alpha": 0.0, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0}
    e.reset(seed=0, options=opts)
    f0 = e.render()
    assert f0.dtype == np.uint8 and f0.ndim == 3 and f0.shape[2] == 3
    assert f0.std() > 10 and len(np.unique(f0.reshape(-1, 3), axis=0)) > 20
    e.reset(seed=0, options=dict(opts, alpha=0.4))
    f1 = e.render()
    e.reset(seed=0, options=dict(opts, psi=0.4))
    f2 = e.render()
    h, w = f0.shape[:2]
    rear = (slice(0, int(0.78 * h)), slice(0, int(0.45 * w)))
    assert np.mean(np.any(f0[rear] != f1[rear], axis=-1)) > 0.01  # lean shows
    assert np.mean(np.any(f0[rear] != f2[rear], axis=-1)) > 0.001  # steer shows
    for _ in range(20):
        e.step(np.array([0.5, 0.2]))
    assert not np.array_equal(e.render(), f2)
    e.close()


def test_record_video_writes_mp4(tmp_path):
    from gymnasium.wrappers import RecordVideo

    e = RecordVideo(
        gym.make("CPABicycle-v0", render_mode="rgb_array"),
        str(tmp_path / "v"),
        episode_trigger=lambda ep: True,
        disable_logger=True,
    )
    e.reset(seed=0)
    for _ in range(30):
        obs, r, term, trunc, info = e.step(e.action_space.sample() * 0.1)
        if term or trunc:
            break
    e.close()
    files = list((tmp_path / "v").glob("*.mp4"))
    assert files and files[0].stat().st_size > 1000


def test_human_mode_headless():
    e = CPABicycleEnv(render_mode="human")
    e.reset(seed=0)
    assert e.step(np.zeros(2))[0] is not None
    assert e.render() is None
    e.close()


def test_render_without_mode_warns(env):
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_reward_terms_add_up_and_the_upright_term_follows_its_formula():
    e = CPABicycleEnv(upright_cost_weight=0.3, upright_scale=math.radians(5.0))
    _, info = e.reset(seed=2, options={"alpha": math.radians(5.0)})
    assert info["reward_upright"] == 0.0  # nothing scored before a step
    _, r, term, _, info = e.step(np.array([0.2, -0.1]))
    assert not term
    alpha = info["state"][4]
    assert info["reward_upright"] == pytest.approx(
        -0.3 * (1 - math.exp(-((alpha / math.radians(5.0)) ** 2))), rel=1e-12
    )
    assert r == pytest.approx(
        1
        + info["reward_speed"]
        + info["reward_roll"]
        + info["reward_effort"]
        + info["reward_upright"],
        abs=1e-12,
    )
    assert CPABicycleEnv().reset(seed=2)[1]["reward_upright"] == 0.0  # off by default


@pytest.mark.parametrize("target", [0.8, 1.2, 3.0])
def test_upright_speed_widens_the_upright_scale_in_proportion_above_it(target):
    scale, ref = math.radians(5.0), 1.2
    e = CPABicycleEnv(
        speed_range="full", upright_cost_weight=0.3, upright_scale=scale, upright_speed=ref
    )
    _, info = e.reset(seed=2, options={"alpha": math.radians(5.0), "target_speed": target})
    _, _, term, _, info = e.step(np.array([0.2, -0.1]))
    assert not term
    widened = scale * max(1.0, target / ref)
    assert info["reward_upright"] == pytest.approx(
        -0.3 * (1 - math.exp(-((info["state"][4] / widened) ** 2))), rel=1e-12
    )
    with pytest.raises(ValueError, match="upright_speed must be >= 0"):
        CPABicycleEnv(upright_speed=-1.0)


def test_log_uniform_targets_cover_the_range_geometrically():
    lo, hi = 0.5, 4.0
    e = CPABicycleEnv(speed_range=(lo, hi), target_distribution="log-uniform")
    t = np.array([e.reset(seed=s)[1]["target_speed"] for s in range(400)])
    assert np.all((lo <= t) & (t <= hi))
    # Half of a log-uniform draw lies below the geometric mean (2 here, not the mean 2.25).
    assert abs(np.mean(t < math.sqrt(lo * hi)) - 0.5) < 0.08
    assert abs(np.mean(t < 0.5 * (lo + hi)) - 0.5) > 0.02
    with pytest.raises(ValueError, match="target_distribution"):
        CPABicycleEnv(target_distribution="normal")


@pytest.mark.parametrize("dist", ["uniform", "log-uniform"])
def test_target_power_moves_the_draw_to_the_low_end(dist):
    lo, hi = 0.5, 4.0
    plain = CPABicycleEnv(speed_range=(lo, hi), target_distribution=dist)
    two = CPABicycleEnv(speed_range=(lo, hi), target_distribution=dist, target_power=2.0)
    # The default draws what numpy's uniform draws from the same stream, bit for bit.
    for s in range(200):
        got = plain.cfg.draw_episode(np.random.default_rng(s), {})[2]
        rng = np.random.default_rng(s)
        want = (
            float(rng.uniform(lo, hi))
            if dist == "uniform"
            else math.exp(rng.uniform(math.log(lo), math.log(hi)))
        )
        assert got == want, (s, got, want)
    seeds = range(2000)
    t1 = np.array([plain.reset(seed=s)[1]["target_speed"] for s in seeds])
    t2 = np.array([two.reset(seed=s)[1]["target_speed"] for s in seeds])
    assert np.all((lo <= t2) & (t2 <= hi))
    # Position in the range, on the scale the distribution is uniform on.
    pos = (
        (lambda t: (t - lo) / (hi - lo))
        if dist == "uniform"
        else (lambda t: np.log(t / lo) / math.log(hi / lo))
    )
    # The same uniform draw, raised to the power: the episode stream stays aligned.
    np.testing.assert_allclose(pos(t2), pos(t1) ** 2, rtol=1e-9, atol=1e-12)
    # P(U^2 < 1/5) = sqrt(1/5) = 0.447, against 0.2 for the plain draw (2000 draws: sd 0.011).
    assert abs(np.mean(pos(t2) < 0.2) - math.sqrt(0.2)) < 0.04
    assert abs(np.mean(pos(t1) < 0.2) - 0.2) < 0.04
    with pytest.raises(ValueError, match="target_power must be > 0"):
        CPABicycleEnv(target_power=0.0)
    with pytest.raises(TypeError, match="target_power must be a real number"):
        CPABicycleEnv(target_power="2")
