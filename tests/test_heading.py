"""The -v1 tasks' commanded heading: the reset option, the wrapped heading error, the random
commands and their seeding, the reward term, -v0's bits, the heading criterion of the success
measure, and the heading-holding LQR."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import v0_episodes  # tests/v0_episodes.py

import cpa_gym  # noqa: F401  (registration)
from cpa_gym import CPABicycle
from cpa_gym.envs import CPABicycleEnv, CPABicycleVectorEnv, TaskConfig
from cpa_gym.envs.compiled import heading_error
from cpa_gym.envs.spec import HEADING_ERROR, N_BALANCE_OBS, N_OBS, OBS_NAMES, wrap_angle
from cpa_gym.model.linear import yaw_rate_row

V1 = "CPABicycle-v1"
FULL_V1 = "CPABicycleFullRange-v1"
pytestmark = pytest.mark.filterwarnings("ignore:.*is out of date:DeprecationWarning")


# --------------------------------------------------------------------------- the task
def test_v1_observes_the_heading_error_v0_does_not():
    assert OBS_NAMES[HEADING_ERROR] == "heading_error" and N_OBS == 9
    assert gym.make("CPABicycle-v0").observation_space.shape == (N_BALANCE_OBS,)
    for env_id in (V1, FULL_V1):
        env = gym.make(env_id)
        assert env.observation_space.shape == (9,)
        assert env.observation_space.high[HEADING_ERROR] == np.float32(math.pi)
        _, info = env.reset(seed=0)
        assert info["target_heading"] == 0.0 == info["heading"]  # ride straight
        assert {"target_heading", "heading_error", "reward_heading"} <= set(info)
    assert "target_heading" not in gym.make("CPABicycle-v0").reset(seed=0)[1]


def test_target_heading_option_sets_the_command_in_the_frame_of_info_heading():
    env = gym.make(V1)
    obs, info = env.reset(seed=3, options={"target_heading": 0.7})
    assert info["target_heading"] == 0.7
    assert obs[HEADING_ERROR] == np.float32(-0.7) and info["heading_error"] == -0.7
    for _ in range(50):
        obs, _, _, _, info = env.step(np.zeros(2))
    assert info["target_heading"] == 0.7  # "hold" keeps it
    assert info["heading_error"] == pytest.approx(wrap_angle(info["heading"] - 0.7), abs=0)
    assert obs[HEADING_ERROR] == np.float32(info["heading_error"])
    # The option does not change anything else the reset draws.
    o_plain, _ = env.reset(seed=3)
    assert np.array_equal(
        o_plain[:N_BALANCE_OBS],
        gym.make(V1).reset(seed=3, options={"target_heading": 0.7})[0][:N_BALANCE_OBS],
    )


def test_v0_refuses_target_heading_with_the_reason():
    env = gym.make("CPABicycle-v0")
    with pytest.raises(ValueError, match="target_heading needs a task with a commanded"):
        env.reset(seed=0, options={"target_heading": 0.1})
    with pytest.raises(ValueError, match="must be finite"):
        gym.make(V1).reset(seed=0, options={"target_heading": math.inf})
    with pytest.raises(TypeError, match="target_heading"):
        gym.make(V1).reset(seed=0, options={"target_heading": "north"})


@pytest.mark.parametrize(
    "kw, err, match",
    [
        ({"heading_command": "circle"}, ValueError, "heading_command must be None or one of"),
        ({"heading_command": 1}, TypeError, "heading_command"),
        ({"heading_cost_weight": 0.5}, ValueError, "needs a commanded heading"),
        ({"heading_command": "random", "heading_interval": 0.0}, ValueError, "heading_interval"),
        ({"heading_command": "random", "heading_range": 4.0}, ValueError, "heading_range"),
        ({"heading_command": "hold", "heading_scale": -1.0}, ValueError, "heading_scale"),
        ({"heading_command": "hold", "obs_noise": [0.01] * 8}, ValueError, "9 standard deviations"),
    ],
)
def test_bad_heading_keywords_fail_loudly(kw, err, match):
    with pytest.raises(err, match=match):
        TaskConfig(**kw)


@pytest.mark.parametrize(
    "d, expect",
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (math.pi + 1e-9, -math.pi + 1e-9),
        (-math.pi + 1e-9, -math.pi + 1e-9),
        (2 * math.pi + 0.25, 0.25),
        (-4 * math.pi - 0.25, -0.25),
        (1e4, math.remainder(1e4, 2 * math.pi)),
    ],
)
def test_heading_error_wraps_to_minus_pi_exclusive_pi_inclusive(d, expect):
    for got in (heading_error(d, 0.0), heading_error(0.5 + d, 0.5), float(wrap_angle(d))):
        assert -math.pi < got <= math.pi
        assert got == pytest.approx(expect, abs=1e-9)


def test_heading_error_across_pi_in_the_env():
    env = gym.make(V1)
    obs, info = env.reset(seed=1, options={"target_heading": math.pi - 0.01})
    assert info["heading_error"] == pytest.approx(-math.pi + 0.01, abs=1e-12)
    obs, info = env.reset(seed=1, options={"target_heading": -(math.pi - 0.01)})
    assert info["heading_error"] == pytest.approx(math.pi - 0.01, abs=1e-12)
    obs, info = env.reset(seed=1, options={"target_heading": -math.pi})
    assert info["heading_error"] == pytest.approx(math.pi, abs=1e-12)
    assert obs[HEADING_ERROR] <= env.observation_space.high[HEADING_ERROR]
    assert env.observation_space.contains(obs)


# --------------------------------------------------------------------------- random commands
def _commands(seed, **kw):
    env = CPABicycleEnv(
        heading_command="random", heading_interval=0.5, time_limit=3.0, speed_range=(4.3, 4.4), **kw
    )  # self-stable: no capsize
    env.reset(seed=seed)
    out = []
    for _ in range(150):
        _, _, term, trunc, info = env.step(np.array([0.0, 0.0]))
        out.append(info["target_heading"])
        if term or trunc:
            break
    return np.array(out)


def test_random_commands_change_every_interval_within_range_and_follow_the_seed():
    c = _commands(4)
    assert c.size == 150
    change = np.flatnonzero(np.diff(np.r_[0.0, c]) != 0) + 1  # step counts
    assert change.tolist() == [25, 50, 75, 100, 125, 150]  # 0.5 s = 25 steps
    steps = np.diff(np.r_[0.0, c[change - 1]])
    assert np.all(np.abs(steps) <= math.radians(45.0)) and np.all(steps != 0)
    assert np.array_equal(c, _commands(4))  # same seed, same commands
    assert not np.array_equal(c, _commands(5))
    # Drawn after the rest of the episode: the balance observations ignore the commands.
    a = CPABicycleEnv(heading_command="random").reset(seed=9)[0]
    b = CPABicycleEnv(heading_command="hold").reset(seed=9)[0]
    assert np.array_equal(a, b)


def test_random_commands_single_and_vector_agree_bit_for_bit():
    kw = dict(
        heading_command="random",
        heading_interval=0.3,
        heading_cost_weight=0.5,
        time_limit=1.0,
        obs_noise=0.01,
    )
    n, seed = 3, 40
    venv = CPABicycleVectorEnv(num_envs=n, **kw)
    vobs, vinfo = venv.reset(seed=seed)
    envs = [CPABicycleEnv(**kw) for _ in range(n)]
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]
    rng = np.random.default_rng(0)
    for t in range(60):  # one episode of 50 steps, then next-step autoreset
        a = rng.uniform(-0.3, 0.3, (n, 2)).astype(np.float32)
        for i in range(n):
            assert np.array_equal(vobs[i], sobs[i]), (t, i)
        vobs, vr, vterm, vtrunc, vinfo = venv.step(a)
        for i, e in enumerate(envs):
            if t == 50:  # the vector env resets here, ignoring the action
                sobs[i], info = e.reset()
                continue
            sobs[i], r, term, trunc, info = e.step(a[i])
            assert r == vr[i] and info["target_heading"] == vinfo["target_heading"][i]
            assert info["reward_heading"] == vinfo["reward_heading"][i]


# --------------------------------------------------------------------------- reward
def test_heading_term_is_the_documented_cost():
    env = gym.make(V1)
    cfg = env.unwrapped.cfg
    assert cfg.heading_cost_weight == 0.5 and cfg.heading_scale == pytest.approx(math.radians(5.0))
    _, info = env.reset(seed=2, options={"target_heading": 1.0})
    _, r, _, _, info = env.step(np.array([0.1, 0.0]))
    e = info["heading_error"]
    s = cfg.heading_scale
    expect = -0.5 * 0.5 * (2 - math.exp(-((e / s) ** 2)) - math.exp(-((e / (6 * s)) ** 2)))
    assert info["reward_heading"] == pytest.approx(expect, rel=1e-12)
    parts = sum(
        info[k]
        for k in (
            "reward_speed",
            "reward_roll",
            "reward_effort",
            "reward_upright",
            "reward_heading",
        )
    )
    assert r == pytest.approx(1.0 + parts, abs=1e-12)
    assert -0.5 <= info["reward_heading"] < 0


# --------------------------------------------------------------------------- v0 unchanged
V0_BEFORE_V1 = Path(__file__).with_name("data") / "v0_episodes_before_v1.npz"


NOISY = "CPABicycle-v0 obs_noise"  # its recording drew the noise as one block at reset


@pytest.mark.parametrize("case", [c for c in v0_episodes.CASES if c != NOISY])
def test_v0_episodes_are_those_recorded_before_v1(case):
    """-v0 behaves as before the -v1 tasks were added: the same single- and vector-env
    episodes (observations, states, energy, reward terms, ends) as recorded by the commit
    before them (tests/v0_episodes.py says how): bit for bit on the CPU that recorded them,
    to a relative 1e-9 on others, whose C library computes some functions to other last bits
    (a change of the task shows up as a difference of order one)."""
    from cpa_gym_agents.provenance import cpu_model

    ref = np.load(V0_BEFORE_V1)
    exact = str(ref["cpu"]) == cpu_model()
    got = v0_episodes.episodes(case.split()[0], v0_episodes.CASES[case])
    for k, v in got.items():
        want = ref[f"{case}/{k}"]
        assert v.shape == want.shape, k
        if exact or k.endswith("flags"):
            np.testing.assert_array_equal(v, want, err_msg=k)
        else:
            np.testing.assert_allclose(v, want, rtol=1e-9, atol=1e-12, err_msg=k)


def _first_episode(flags):
    """How many steps the first episode of a (steps, 2) flags column lasted."""
    ends = np.flatnonzero(flags.any(axis=1))
    return int(ends[0]) + 1 if ends.size else flags.shape[0]


def test_v0_with_noise_differs_from_its_recording_only_in_the_noise():
    """The noisy -v0 case's recording drew each episode's noise as one block at reset; the
    env draws it step by step from a counter-based stream (cpa_gym.envs.streams), other noise
    and, as the stream's key takes fewer draws, other later episodes. Every first episode (the
    single env's, each vector row's) keeps its recorded states, energy, reward terms and
    end; its observations differ from the recorded ones by the difference of two
    independent noises (standard deviation sqrt(2) x 0.01, some 300 numbers)."""
    ref = np.load(V0_BEFORE_V1)
    got = v0_episodes.episodes("CPABicycle-v0", v0_episodes.CASES[NOISY])
    n_obs = got["vector_first"].shape[1] - 11
    k = _first_episode(ref[f"{NOISY}/single_flags"])
    np.testing.assert_array_equal(got["single_flags"][:k], ref[f"{NOISY}/single_flags"][:k])
    single, want = got["single"][: k + 1], ref[f"{NOISY}/single"][: k + 1]
    np.testing.assert_allclose(single[:, n_obs:], want[:, n_obs:], rtol=1e-9, atol=1e-12)
    diffs = [single[1:, :5] - want[1:, :5]]
    vec, vwant = got["vector"], ref[f"{NOISY}/vector"]
    for row in range(vec.shape[1]):
        k = _first_episode(ref[f"{NOISY}/vector_flags"][:, row])
        np.testing.assert_allclose(vec[:k, row, n_obs:], vwant[:k, row, n_obs:], rtol=1e-9)
        diffs.append(vec[:k, row, :5] - vwant[:k, row, :5])
    d = np.concatenate([x.ravel() for x in diffs])
    assert d.size > 300 and np.all(d != 0.0)
    assert np.std(d) == pytest.approx(math.sqrt(2.0) * 0.01, rel=0.15)


# --------------------------------------------------------------------------- the measure
def _task():
    from cpa_gym_agents.tasks import make_env, task_info

    return task_info(make_env("CPABicycle-v0"))


def test_the_measure_fails_a_hand_built_circle_and_passes_a_straight_run():
    from cpa_gym_agents.rollouts.metrics import BALANCE_MAX_RMS_HEADING_DEG, episode_result

    task = _task()
    n = task.max_steps
    t = np.arange(1, n + 1) * task.dt
    roll, speed, act = np.zeros(n), np.full(n, 3.0), np.zeros((n, 2))
    circling = wrap_angle(math.radians(30.0) * t)  # 30 deg/s, upright
    r = episode_result(0, 3.0, roll, speed, act, "time_limit", task, circling)
    assert r["survived"] and r["final_rms_roll_deg"] == 0 and not r["success"]
    assert r["upright"]  # upright at its speed, in the wrong direction
    assert r["heading_rms_deg"] > 90
    fallen = episode_result(
        0, 3.0, roll + math.radians(3.0), speed, act, "time_limit", task, circling
    )
    assert not fallen["upright"] and not fallen["success"]
    rng = np.random.default_rng(0)
    straight = np.radians(1.0) * rng.standard_normal(n)  # 1 deg of jitter
    r = episode_result(0, 3.0, roll, speed, act, "time_limit", task, straight)
    assert r["success"] and r["heading_rms_deg"] == pytest.approx(1.0, rel=0.2)
    # On the edge: a constant error at the threshold passes, just above it fails.
    edge = np.full(n, math.radians(BALANCE_MAX_RMS_HEADING_DEG) * (1 - 1e-9))
    assert episode_result(0, 3.0, roll, speed, act, "time_limit", task, edge)["success"]
    assert not episode_result(0, 3.0, roll, speed, act, "time_limit", task, edge * 1.01)["success"]
    # A steady turn that passes a criterion of roll and speed alone fails the heading criterion.
    slow_turn = np.radians(10.0) * t  # 10 deg/s
    assert not episode_result(0, 3.0, roll, speed, act, "time_limit", task, wrap_angle(slow_turn))[
        "success"
    ]


def test_evaluate_judges_v0_against_the_heading_at_reset_and_v1_against_the_command():
    from cpa_gym_agents.policies.baselines import LQRPolicy
    from cpa_gym_agents.rollouts.episodes import evaluate
    from cpa_gym_agents.tasks import make_env

    class Circle(LQRPolicy):
        """The heading LQR tracking a heading that turns at 10 deg/s: upright circling."""

        def _heading_error(self, obs, start):
            self.t = np.where(start, 0.0, getattr(self, "t", 0.0) + self.dt)
            return super()._heading_error(obs, start) - math.radians(10.0) * self.t

    res = evaluate(
        Circle.from_env(make_env("CPABicycle-v0")), 4, 0, None, [3.0], env_id="CPABicycle-v0"
    )
    assert all(r["survived"] for r in res)
    assert all(r["heading_rms_deg"] > 10 and not r["success"] for r in res), res
    lqr = evaluate_lqr(V1, {"target_heading": math.radians(20.0)})
    assert all(r["success"] for r in lqr) and max(r["heading_rms_deg"] for r in lqr) < 2.0


def evaluate_lqr(env_id, options, speeds=(1.2, 3.0), episodes=4):
    from cpa_gym_agents.policies.registry import make_baseline
    from cpa_gym_agents.rollouts.episodes import evaluate
    from cpa_gym_agents.tasks import make_env

    return evaluate(
        make_baseline("lqr", make_env(env_id)),
        episodes,
        100,
        None,
        list(speeds),
        env_id=env_id,
        options=options,
    )


# --------------------------------------------------------------------------- the LQR
def test_linearised_yaw_rate_is_the_kinematic_one():
    bike = CPABicycle()
    p = bike.params
    for chi in (5.0, 30.0, 64.0):
        v = (p.R + p.r) * chi
        c = yaw_rate_row(bike, chi)
        np.testing.assert_allclose(
            c,
            [
                0.0,
                v * math.cos(p.caster) / p.wheelbase,
                0.0,
                p.trail * math.cos(p.caster) / p.wheelbase,
            ],
            rtol=1e-9,
            atol=1e-15,
        )


def test_lqr_holds_the_heading_at_reset_on_v0_by_integrating_the_yaw_rate():
    from cpa_gym_agents.policies.registry import make_baseline
    from cpa_gym_agents.rollouts.episodes import evaluate
    from cpa_gym_agents.tasks import make_env

    res = evaluate(
        make_baseline("lqr", make_env("CPABicycle-v0")),
        6,
        7,
        {"init_roll": 0.1},
        [2.5],
        env_id="CPABicycle-v0",
    )
    assert all(r["success"] for r in res)
    no_loop = make_baseline("lqr", make_env("CPABicycle-v0"))
    no_loop.heading = False
    drift = evaluate(no_loop, 6, 7, {"init_roll": 0.1}, [2.5], env_id="CPABicycle-v0")
    # Without the loop a 0.1 rad start ends on another heading (a balance-only LQR drifts).
    assert np.mean([r["heading_rms_deg"] for r in drift]) > 3 * np.mean(
        [r["heading_rms_deg"] for r in res]
    )


def test_the_lqr_closed_loop_with_its_heading_column_is_stable_at_every_grid_speed():
    from cpa_gym.model.linear import heading_system
    from cpa_gym_agents.policies.baselines import LQRPolicy
    from cpa_gym_agents.tasks import make_env

    pol = LQRPolicy.from_env(make_env(V1))
    for chi, K in zip(pol.chi_grid, pol.gains, strict=False):
        A, b = heading_system(pol.bike, chi)
        assert np.max(np.linalg.eigvals(A - b @ K[None]).real) < -0.05, chi
    assert np.all(pol.gains[:, 4] < 0)  # left of the command: counter-steer left first
