"""Riding bicycles never seen in training: the committed held-out set, the grid mapped onto each
bicycle, the nominal and oracle LQR, ``cpa_gym_agents.evaluation.evaluate --params`` and the shipped
robust policy."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from cpa_gym import BicycleParameters
from cpa_gym.model.linear import characteristic_speeds
from cpa_gym_agents.evaluation.atlas import ATLAS_SPEEDS
from cpa_gym_agents.policies.registry import make_baseline
from cpa_gym_agents.selection.heldout import (
    HELD_OUT_N,
    draw_heldout,
    evaluate_heldout,
    grid_speeds,
    load_heldout,
)
from cpa_gym_agents.tasks import make_env

FULL = "CPABicycleFullRange-v0"


def test_committed_held_out_set_is_what_its_rule_draws():
    bikes = load_heldout()
    assert len(bikes) == HELD_OUT_N
    assert bikes[:3] == draw_heldout(3)
    assert len({b.wheelbase for b in bikes}) == HELD_OUT_N
    for b in bikes[:3]:  # self-stable, with a full range (eigenvalue analysis)
        s = characteristic_speeds(b)
        assert math.isfinite(s.weave) and 0 < s.steer_limit < 0.95 * s.weave


def test_grid_follows_each_bicycle_range_by_position():
    nominal = (0.5, 4.0)
    assert grid_speeds(nominal, nominal, (0.5, 1.0, 4.0)) == pytest.approx([0.5, 1.0, 4.0])
    v = grid_speeds((1.0, 8.0), nominal, (0.5, math.sqrt(2.0), 4.0))
    assert v == pytest.approx([1.0, 8.0**0.5, 8.0])  # ends to ends, middle to middle


def test_nominal_lqr_is_the_oracle_on_the_nominal_bicycle_only():
    thesis = make_env(FULL)
    a, b = make_baseline("lqr", thesis), make_baseline("lqr-nominal", thesis)
    np.testing.assert_array_equal(a.gains, b.gains)
    other = make_env(FULL, {"params": load_heldout()[0]})
    a, b = make_baseline("lqr", other), make_baseline("lqr-nominal", other)
    assert not np.allclose(a.gains, b.gains, rtol=1e-3)
    assert b.rim == pytest.approx(BicycleParameters.thesis().R + BicycleParameters.thesis().r)


def test_evaluate_cli_rides_the_bicycle_of_a_params_file(tmp_path):
    b = load_heldout()[7]
    f = tmp_path / "bike.json"
    b.save_json(f)
    out = tmp_path / "r.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cpa_gym_agents",
            "evaluate",
            "--policy",
            "lqr",
            "lqr-nominal",
            "--env",
            FULL,
            "--params",
            str(f),
            "--episodes",
            "3",
            "--no-progress",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads(out.read_text())
    assert rep["env_kwargs"]["params"]["file"] == str(f)
    assert rep["env_kwargs"]["params"]["wheelbase"] == b.wheelbase
    assert rep["weave_speed"] == pytest.approx(characteristic_speeds(b).weave)
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "cpa_gym_agents",
            "evaluate",
            "--policy",
            "lqr",
            "--params",
            str(tmp_path / "missing.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "--params" in bad.stderr


@pytest.mark.slow
def test_shipped_robust_policy_balances_held_out_bicycles():
    """The shipped robust policy (CPABicycleFullRange-v1) on the last 10 held-out bicycles,
    every grid speed, +-3 degree starts, on episode seeds no measurement in the docs uses (20
    episodes per speed). The docs measure it over the whole set (400 episodes per speed):
    100 % balanced at every grid speed but the highest, 99.0 % there, all four failures on
    one bicycle (48; the target is >= 95 % at every speed). Failures cluster on bicycles,
    so the thresholds are the 1 % quantiles of the Poisson-binomial count whose per-episode
    rates are each bicycle's own held-out rate at that speed (the docs' evaluation, other
    seeds; for these ten bicycles every one of those rates is 1, so every floor is all 20):
    the test fails for a broken or swapped policy, not by bad luck."""
    from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy

    pol = load_policy(PRETRAINED_DIR / "robust")
    assert pol.env_id == "CPABicycleFullRange-v1"
    res = evaluate_heldout({"robust": pol}, load_heldout()[-10:], episodes=2, seed=9_900_000)[
        "robust"
    ]
    assert len(res) == 10 * len(ATLAS_SPEEDS) * 2
    floor = dict(zip(ATLAS_SPEEDS, (20, 20, 20, 20, 20, 20, 20, 20), strict=False))
    for v in ATLAS_SPEEDS:
        ok = sum(r["success"] for r in res if r["grid_speed"] == v)
        assert ok >= floor[v], (v, ok)
