"""The counter-based streams of the observation noise and the random pushes
(cpa_gym.envs.streams): the published SplitMix64 sequence, normal and independent numbers,
and episodes whose draws do not depend on how long they last."""

import math

import numpy as np
import pytest
from numba import njit
from scipy import stats

from cpa_gym.envs import CPABicycleEnv, streams

M64 = 2**64 - 1


def splitmix64(seed, n):
    """Vigna's reference SplitMix64 (prng.di.unimi.it/splitmix64.c), in Python integers."""
    out, x = [], seed
    for _ in range(n):
        x = (x + 0x9E3779B97F4A7C15) & M64
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
        out.append(z ^ (z >> 31))
    return out


@njit
def _uniforms(key, n):
    return [streams.uniform(key, np.uint64(c)) for c in range(n)]


def test_the_uniforms_are_splitmix64s_outputs():
    """The reference's first outputs from seed 1234567 (6457827717110365317, ... as published
    with it) and from random keys, each to its top 52 bits plus a half."""
    assert splitmix64(1234567, 2) == [6457827717110365317, 3203168211198807973]
    for key in (1234567, 0, M64, 0x0123456789ABCDEF):
        want = [((z >> 12) + 0.5) / 2.0**52 for z in splitmix64(key, 50)]
        assert _uniforms(np.uint64(key), 50) == want


def _noise(keys, steps, m=9, sigma=None, bias=None):
    out = np.zeros((len(keys), m))
    s = np.ones(m) if sigma is None else sigma
    b = np.zeros((0, m)) if bias is None else bias
    streams.noise_rows(np.asarray(keys, np.uint64), np.asarray(steps), 0, 10**12, s, b, out)
    return out


def test_the_noise_is_standard_normal_and_independent():
    """20,000 steps of nine quantities: the Kolmogorov-Smirnov test does not reject the
    normal (a fixed key, so this is one fixed sample), and no correlation between quantities,
    consecutive steps or two keys exceeds 4 / sqrt(n)."""
    n = 20000
    x = _noise(np.full(n, 12345, np.uint64), np.arange(n))
    y = _noise(np.full(n, 12346, np.uint64), np.arange(n))
    assert stats.kstest(x.ravel(), "norm").pvalue > 0.01
    assert abs(x.mean()) < 4 / math.sqrt(x.size) and x.std() == pytest.approx(1.0, abs=0.01)
    lim = 4 / math.sqrt(n)
    c = np.corrcoef(np.hstack([x, y]).T)
    assert np.max(np.abs(c - np.eye(18))) < lim
    for j in range(9):
        assert abs(np.corrcoef(x[:-1, j], x[1:, j])[0, 1]) < lim


def test_the_noise_scales_with_sigma_and_adds_the_bias():
    keys, steps = np.arange(5, dtype=np.uint64), np.arange(5) * 7
    z = _noise(keys, steps)
    sigma = np.linspace(0.0, 0.8, 9)
    bias = np.arange(45.0).reshape(5, 9)
    got = _noise(keys, steps, sigma=sigma, bias=bias)
    np.testing.assert_array_equal(got, sigma * z + bias)
    assert np.all(got[:, 0] == bias[:, 0])  # zero deviation: the offset exactly


def test_an_episode_noise_and_its_successor_do_not_depend_on_its_length():
    """Two envs of different time limits and one seed see the same noisy observations while
    both run, and the next episode starts the same after 5 or 40 steps of the first."""
    kw = dict(obs_noise=0.01, push_force=30.0, push_interval=0.2)
    a, b = CPABicycleEnv(time_limit=1.0, **kw), CPABicycleEnv(time_limit=5.0, **kw)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert oa.tobytes() == ob.tobytes()
    for _ in range(40):
        oa, *_, ia = a.step(np.zeros(2))
        ob, *_, ib = b.step(np.zeros(2))
        assert oa.tobytes() == ob.tobytes() and ia["push"] == ib["push"]
    c = CPABicycleEnv(time_limit=1.0, **kw)
    c.reset(seed=3)
    for _ in range(5):
        c.step(np.zeros(2))
    assert a.reset()[0].tobytes() == c.reset()[0].tobytes()


def _pushes_seen(env, seed, options, n):
    env.reset(seed=seed, options=options)
    seen = []
    for _ in range(n):
        _, _, term, trunc, info = env.step(np.zeros(2))
        seen.append(info["push"])
        if term or trunc:
            break
    return np.array(seen)


def test_the_lazily_drawn_pulses_are_the_episode_schedule():
    """What the steps apply (info["push"]) is the row's schedule computed afresh from its
    key (PushSchedule.forces); the scripted pulse adds its force on its steps only."""
    env = CPABicycleEnv(push_force=25.0, push_interval=0.1, time_limit=2.0)
    core = env.unwrapped._core
    scripted = {"push": {"time": 0.2, "force": 5.0, "duration": 0.1}}
    seen = _pushes_seen(env, 11, scripted, 60)
    want = core.pushes.forces(0, 60, core.cfg)
    assert seen.size > 25 and np.count_nonzero(want) > 5
    np.testing.assert_array_equal(seen, want[: seen.size])
    plain = _pushes_seen(env, 11, None, 60)
    n = min(seen.size, plain.size)
    extra = np.zeros(n)
    extra[10:15] = 5.0
    np.testing.assert_allclose(seen[:n] - plain[:n], extra, atol=1e-12)
