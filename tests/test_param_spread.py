"""A new bicycle every episode: ``param_spread``, ``observe_params``, the compiled
characteristic speeds they rely on, and the per-row parameters of the batched step."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from envref import check_friction_demand

import cpa_gym  # noqa: F401
from cpa_gym import BicycleParameters, CPABicycle
from cpa_gym.envs import N_OBS, TaskConfig
from cpa_gym.envs.spec import N_BALANCE_OBS, PARAM_OBS_NAMES
from cpa_gym.envs.vector import CPABicycleVectorEnv
from cpa_gym.model import speeds
from cpa_gym.model.linear import characteristic_speeds, linearize

FULL = "CPABicycleFullRange-v0"


def _bikes(n, seed=31):
    return [BicycleParameters.sample(np.random.default_rng([seed, i])) for i in range(n)]


def test_canonical_form_reproduces_the_linearisation_at_any_speed():
    """The roll/steer linearisation is q'' + (C0 + c C1) q' + (K0 + c^2 K2) q = b T_s: the
    four matrices read at two speeds predict the complex-step linearisation at others."""
    for params in [BicycleParameters.thesis(steer_damping=0.3)] + _bikes(4):
        bike = CPABicycle(params)
        K0, K2, C0, C1, b = speeds.canonical(bike.p)
        for chi in (3.0, 37.0, 160.0, 290.0):
            A, B = linearize(bike, chi)
            scale = np.abs(A).max()
            assert np.allclose(A[2:, :2], -(K0 + chi**2 * K2), rtol=0, atol=1e-12 * scale)
            assert np.allclose(A[2:, 2:], -(C0 + chi * C1), rtol=0, atol=1e-12 * scale)
            assert np.allclose(B[2:, 0], b, rtol=1e-12, atol=0)


def test_the_python_route_of_the_linearisation_gives_the_compiled_bits():
    """``speeds.upright_columns_python`` (the kernel's Python source on Python complex
    numbers, used while the compiled complex specialisation is not cached) and the compiled
    ``upright_columns`` agree bit for bit, on drawn bicycles (damped or not) over the speed
    range of the analyses."""
    for params in [
        BicycleParameters.thesis(),
        BicycleParameters.thesis(steer_damping=0.3),
    ] + _bikes(6, seed=47):
        p = np.ascontiguousarray(CPABicycle(params).p, dtype=np.float64)
        for chi in (0.0, 0.5, 2.0, 9.17890438476526, 37.0, 68.0, 100.0, 160.0, 299.5):
            py, nb = speeds.upright_columns_python(p, chi), speeds.upright_columns(p, chi)
            assert np.array_equal(py, nb), (params, chi, np.max(np.abs(py - nb)))
            assert np.array_equal(speeds.columns(p, chi), nb)


def test_compiled_speeds_match_the_eigenvalue_analysis():
    """Weave, capsize (Routh-Hurwitz) and steer-only limit (Ackermann gain, modal response,
    strided scan below the weave speed) agree with cpa_gym.model.linear (eigenvalues,
    Riccati, every grid point) on drawn bicycles, self-stable or not, to the tolerances of
    their root finders."""
    stable = 0
    for params in [BicycleParameters.thesis()] + _bikes(14):
        w, c, lim = speeds.speeds_of(CPABicycle(params).p, 1.0, True)
        ref = characteristic_speeds(params)
        if math.isinf(ref.weave_chi_dot):
            assert math.isinf(w) and math.isinf(c) and math.isnan(lim)
            continue
        stable += 1
        assert w == pytest.approx(ref.weave_chi_dot, abs=1e-8)
        if math.isinf(ref.capsize_chi_dot):
            assert math.isinf(c)
        else:
            assert c == pytest.approx(ref.capsize_chi_dot, abs=1e-8)
        assert lim == pytest.approx(ref.steer_limit_chi_dot, abs=2e-6)
    assert stable >= 5


def test_zero_spread_rides_the_fixed_bicycle_and_draws_nothing_more():
    """param_spread=0 is the fixed-bicycle task: one shared parameter row, the nominal bicycle, and
    an episode stream whose first draw is still the target speed."""
    env = gym.make("CPABicycle-v0", param_spread=0.0)
    cfg = env.unwrapped.cfg
    obs, info = env.reset(seed=123)
    core = env.unwrapped._core
    assert core.P.shape == (1, cfg.p.size) and np.array_equal(core.P[0], cfg.p)
    lo, hi = cfg.target_speeds
    assert info["target_speed"] == np.random.default_rng(123).uniform(lo, hi)
    assert info["params"] == {
        k: (tuple(v) if isinstance(v, list) else v) for k, v in cfg.params.to_dict().items()
    }


@pytest.mark.parametrize("env_id", ["CPABicycle-v0", FULL])
def test_each_episode_rides_its_own_bicycle_with_its_own_speed_range(env_id):
    """The drawn bicycle is reproducible from the seed, and its target follows its own weave
    speed and steer-only limit, checked against the eigenvalue analysis of the parameters
    that info reports."""
    env = gym.make(env_id, param_spread=0.2)
    seen = set()
    for seed in range(4):
        _, info = env.reset(seed=seed)
        _, again = env.reset(seed=seed)
        assert again["params"] == info["params"]
        params = BicycleParameters.from_dict(info["params"])
        seen.add(params.wheelbase)
        ref = characteristic_speeds(params)
        assert info["weave_speed"] == pytest.approx(ref.weave, rel=1e-9)
        lo = ref.steer_limit if env_id == FULL else 0.6 * ref.weave
        assert lo * (1 - 1e-7) <= info["target_speed"] <= 0.95 * ref.weave * (1 + 1e-9)
        assert env.unwrapped.bike.params == params
    assert len(seen) == 4


def test_batched_envs_with_per_row_bicycles_match_single_envs_bit_for_bit():
    """Rows of the vector env (own parameter vector each, inside the one compiled call,
    with next-step autoresets drawing new bicycles) are the single envs with the same seeds."""
    n, steps = 5, 160
    kw = dict(param_spread=0.2, speed_range="full", init_roll=0.3)
    venv = CPABicycleVectorEnv(num_envs=n, num_threads=1, **kw)
    obs, info = venv.reset(seed=40)
    singles = [gym.make("CPABicycle-v0", **kw) for _ in range(n)]
    sobs = [e.reset(seed=40 + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    ends = 0
    for t in range(steps):
        assert np.array_equal(obs.view(np.uint32), np.array(sobs).view(np.uint32)), t
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, r, term, trunc, info = venv.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                sobs[i], _ = e.reset()
                assert r[i] == 0.0
            else:
                sobs[i], ri, te, tr, si = e.step(a[i])
                assert r[i] == ri and term[i] == te and trunc[i] == tr
                assert np.array_equal(info["state"][i], si["state"])
                assert info["weave_speed"][i] == si["weave_speed"]
        done = term | trunc
        ends += int(done.sum())
    assert ends >= 3  # some rows rode more than one bicycle


def _walk_finite(x, path="info"):
    if isinstance(x, dict):
        for k, v in x.items():
            if k == "friction_demand":  # inf, by definition, where a wheel lifts off
                check_friction_demand(v, x["contact_forces"], f"{path}[{k!r}]")
                continue
            _walk_finite(v, f"{path}[{k!r}]")
    elif isinstance(x, (list, tuple, np.ndarray)):
        assert np.all(np.isfinite(np.asarray(x, dtype=np.float64))), path
    elif isinstance(x, (float, int)):
        assert math.isfinite(x), path
    else:
        assert x is None or isinstance(x, str), (path, type(x))


def test_every_info_value_stays_finite_with_drawn_bicycles():
    env = gym.make(FULL, param_spread=0.2, observe_params=True)
    _, info = env.reset(seed=7)
    _walk_finite(info)
    rng = np.random.default_rng(1)
    for _ in range(300):
        obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 2))
        _walk_finite(info)
        assert np.isfinite(r) and env.observation_space.contains(obs)
        if te or tr:
            _, info = env.reset()
            _walk_finite(info)
    venv = CPABicycleVectorEnv(num_envs=3, param_spread=0.2)
    _, vinfo = venv.reset(seed=2)
    _walk_finite(vinfo)


@pytest.mark.parametrize("env_id", [FULL, "CPABicycleFullRange-v1"])
def test_observe_params_appends_the_documented_summary(env_id):
    env = gym.make(env_id, param_spread=0.2, observe_params=True)
    base = N_OBS if env_id.endswith("-v1") else N_BALANCE_OBS  # heading_error in v1
    assert env.observation_space.shape == (base + len(PARAM_OBS_NAMES),)
    obs, info = env.reset(seed=5)
    params = BicycleParameters.from_dict(info["params"])
    ref = characteristic_speeds(params)
    expect = [ref.weave, ref.steer_limit, params.wheelbase, params.trail, params.total_mass]
    np.testing.assert_allclose(obs[base:], np.array(expect, np.float32), rtol=1e-6)
    o2, *_ = env.step(np.zeros(2))
    assert np.array_equal(o2[base:], obs[base:])  # constant over the episode
    blind = gym.make(env_id, param_spread=0.2)
    assert blind.observation_space.shape == (base,)  # off by default


@pytest.mark.parametrize(
    "kw, err",
    [
        ({"param_spread": -0.1}, ValueError),
        ({"param_spread": 1.0}, ValueError),
        ({"param_spread": "0.2"}, TypeError),
        ({"param_spread": True}, TypeError),
        ({"observe_params": "yes"}, TypeError),
    ],
)
def test_bad_randomisation_keywords_fail_loudly(kw, err):
    with pytest.raises(err, match=next(iter(kw))):
        TaskConfig(**kw)
