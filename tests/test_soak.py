"""Soak: >= 10^6 vector-env steps with random actions on randomly perturbed bicycles.

No exception, no non-finite number in observations, rewards or infos, flat memory, and every
episode ends with a reason in {"capsize", "singular", "time_limit"}. Run with ``pytest -s`` to
see the counts.
"""

from __future__ import annotations

import collections
import dataclasses
import resource
import time

import numpy as np
import pytest
from envref import check_friction_demand

from cpa_gym import BicycleParameters
from cpa_gym.envs import CPABicycleVectorEnv

TOTAL_STEPS = 10**6
N_ENVS = 256
N_SETS = 6
REASONS = {"capsize", "singular", "time_limit"}


def current_rss_mb() -> float:
    """Resident set size now (Linux /proc), else the peak from getrusage."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return peak_rss_mb()


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KB on Linux


def perturbed_parameters(rng, frac=0.2):
    """Thesis bicycle with every scalar and every inertia entry scaled by 1 +- frac; redrawn
    until it validates."""
    base = BicycleParameters.thesis()
    for _ in range(1000):
        changes = {}
        for f in dataclasses.fields(base):
            v = getattr(base, f.name)
            if f.name in ("I_rear_wheel", "I_front_wheel"):
                continue  # keep the homogeneous-wheel defaults
            if isinstance(v, tuple):
                changes[f.name] = tuple(x * (1 + rng.uniform(-frac, frac)) for x in v)
            else:
                changes[f.name] = v * (1 + rng.uniform(-frac, frac))
        try:
            return BicycleParameters(**changes)
        except ValueError:
            continue
    raise AssertionError("no valid perturbation in 1000 draws")


def check_finite(obs, rew, info, where):
    assert np.all(np.isfinite(obs)), f"{where}: non-finite observation"
    assert np.all(np.isfinite(rew)), f"{where}: non-finite reward"
    for k, v in info.items():
        if k == "weave_speed" and v is None:
            continue  # documented: None for a bicycle that is never self-stable
        if k == "friction_demand":  # documented: inf where a wheel lifts off
            check_friction_demand(v, info["contact_forces"], f"{where}: info[{k!r}]")
            continue
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            assert np.all(np.isfinite(v)), f"{where}: non-finite info[{k!r}]"


def soak_venv(rng):
    """(a vector env of a randomly perturbed bicycle, time limit and observation noise, its
    keywords); a bicycle that is never self-stable gets a target speed range."""
    params = perturbed_parameters(rng)
    kw = dict(
        params=params,
        time_limit=float(rng.choice([1.0, 2.5, 5.0, 10.0])),
        obs_noise=float(rng.choice([0.0, 0.01])),
    )
    try:
        venv = CPABicycleVectorEnv(num_envs=N_ENVS, **kw)
    except ValueError as e:  # no self-stable speed: give a target range
        assert "speed_range" in str(e)
        venv = CPABicycleVectorEnv(num_envs=N_ENVS, speed_range=(1.5, 3.5), **kw)
    return venv, kw


def check_step(obs, rew, term, trunc, info, pending, where):
    """Check one vector step (``pending``: the envs that ended on the previous one, reset
    now); returns the envs whose episodes ended."""
    check_finite(obs, rew, info, where)
    assert np.all((rew >= 0) & (rew <= 1)), f"{where}: reward out of [0, 1]"
    ended = term | trunc
    assert not np.any(term & trunc)
    assert not np.any(ended & pending), "an autoreset step reported an episode end"
    assert np.all(rew[pending] == 0) and np.all(info["time"][pending] == 0)
    if ended.any():
        mask = info["_reason"]
        np.testing.assert_array_equal(mask, ended)
        r = info["reason"][ended]
        assert set(r) <= REASONS, set(r)
        assert all(x == "time_limit" for x in info["reason"][trunc])
        assert all(x in ("capsize", "singular") for x in info["reason"][term])
    else:
        assert "_reason" not in info
    return ended


@pytest.mark.slow
def test_soak_million_vector_steps():
    rng = np.random.default_rng(20240607)
    steps_per_set = -(-TOTAL_STEPS // (N_SETS * N_ENVS))
    reasons = collections.Counter()
    total = episodes = 0
    rss_warm = None
    t0 = time.perf_counter()
    log = []
    for k in range(N_SETS):
        venv, kw = soak_venv(rng)
        obs, info = venv.reset(seed=1000 * k)
        check_finite(obs, np.zeros(1), info, f"set {k} reset")
        assert venv.observation_space.contains(obs)
        pending = np.zeros(N_ENVS, bool)  # ended on the previous step (autoreset now)
        for t in range(steps_per_set):
            actions = rng.uniform(-1.5, 1.5, (N_ENVS, 2))  # beyond [-1, 1]: clipped
            obs, rew, term, trunc, info = venv.step(actions)
            total += N_ENVS
            ended = check_step(obs, rew, term, trunc, info, pending, f"set {k} step {t}")
            if ended.any():
                reasons.update(info["reason"][ended].tolist())
                episodes += int(ended.sum())
            pending = ended
            if k == 0 and t == 50:
                rss_warm = current_rss_mb()
        log.append(
            f"set {k}: weave {venv.weave_speed:.3g} m/s, speed_range "
            f"{tuple(round(x, 3) for x in venv.cfg.target_speeds)}, {kw['time_limit']} s, "
            f"noise {kw['obs_noise']}"
        )
        venv.close()
    elapsed = time.perf_counter() - t0
    rss_end = current_rss_mb()
    growth = rss_end - rss_warm
    summary = (
        f"{total} steps in {elapsed:.1f} s, {episodes} episodes ended: {dict(reasons)}; "
        f"RSS after warm-up {rss_warm:.1f} MB, at end {rss_end:.1f} MB "
        f"(growth {growth:+.1f} MB), peak RSS {peak_rss_mb():.1f} MB"
    )
    print("\n" + "\n".join(log) + "\n" + summary)
    assert total >= TOTAL_STEPS, summary
    assert sum(reasons.values()) == episodes and episodes > 0, summary
    assert reasons["capsize"] > 0 and reasons["time_limit"] > 0, summary
    assert growth < 50.0, summary
