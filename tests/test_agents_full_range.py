"""The shipped full-range policy on CPABicycleFullRange-v1 against its targets, on episode
seeds that neither training (0.., EvalCallback 1e6.., the final evaluation 2e6.., the solve
checks 5e6.., the confirmation 7e6..) nor the README's tables (8e6..) use. Balanced includes
the heading criterion (RMS heading error <= 5 deg over the last 2 s)."""

import math
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.policies.loading import load_policy  # noqa: E402
from cpa_gym_agents.policies.registry import make_baseline  # noqa: E402
from cpa_gym_agents.rollouts.episodes import evaluate  # noqa: E402
from cpa_gym_agents.rollouts.metrics import summarize  # noqa: E402
from cpa_gym_agents.tasks import make_env  # noqa: E402
from cpa_gym_agents.training.solved import FULL_RANGE_GRID, LQR_HIGH  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FULL_RANGE = ROOT / "agents" / "pretrained" / "full-range"
ENV = "CPABicycleFullRange-v1"
HIDDEN_SEED = 9_400_000


def _rates(policy, episodes, seed, roll_deg, options=None, speeds=FULL_RANGE_GRID):
    res = evaluate(
        policy,
        episodes,
        seed,
        {"init_roll": math.radians(roll_deg)},
        speeds,
        env_id=ENV,
        options=options,
    )
    return {float(k): v["success"] for k, v in summarize(res)["by_speed"].items()}


@pytest.fixture(scope="module")
def policy():
    p = load_policy(FULL_RANGE)
    assert p.env_id == ENV
    return p


@pytest.mark.slow
def test_full_range_policy_balances_every_grid_speed_on_course_from_3_degrees(policy):
    by = _rates(policy, 25, HIDDEN_SEED, 3.0)
    for v in FULL_RANGE_GRID:
        assert by[v] >= 0.96, (v, by)  # >= 24 of 25 (the target, 99 %, on 400 in README)


@pytest.mark.slow
def test_full_range_policy_catches_20_degree_starts_more_often_than_the_heading_lqr(policy):
    """The target, on the same 50 episodes per speed for both: at least the LQR's rate at
    every grid speed, and above it wherever the LQR is below 90 % (0.56 and 0.8 m/s; from
    1.2 m/s both balance every one)."""
    lqr = make_baseline("lqr", make_env(ENV))
    pol = _rates(policy, 50, HIDDEN_SEED + 1000, 20.0)
    ref = _rates(lqr, 50, HIDDEN_SEED + 1000, 20.0)
    for v in FULL_RANGE_GRID:
        assert pol[v] >= ref[v] and (ref[v] >= LQR_HIGH or pol[v] > ref[v]), (v, pol, ref)


@pytest.mark.slow
@pytest.mark.parametrize("turn_deg", [45.0, -45.0])
def test_full_range_policy_turns_where_told_at_every_grid_speed(policy, turn_deg):
    """The target: >= 95 % balanced from 0.8 m/s up (0.56 m/s is reported, not a target:
    there every turn survives)."""
    res = evaluate(
        policy,
        20,
        HIDDEN_SEED + 2000,
        {"init_roll": math.radians(3.0)},
        FULL_RANGE_GRID,
        env_id=ENV,
        options={"target_heading": math.radians(turn_deg)},
    )
    by = {float(k): v for k, v in summarize(res)["by_speed"].items()}
    for v in FULL_RANGE_GRID:
        assert by[v]["survival"] == 1.0, (v, by[v])
        if v >= 0.8:
            assert by[v]["success"] >= 0.95, (v, by[v])
