"""The shipped full-range policy (issue 11) on seeds that neither training (0.., EvalCallback
1e6.., train.py's final evaluation 2e6..) nor the README's tables (7e6.., 8e6..) use."""

import math
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from agents.baselines import LQRPolicy  # noqa: E402
from agents.evaluate import evaluate, summarize  # noqa: E402
from agents.policies import load_policy  # noqa: E402
from agents.tasks import make_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FULL_RANGE = ROOT / "agents" / "pretrained" / "full-range"
HIDDEN_SEED = 9_400_000
SPEEDS = (0.55, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88)   # m/s, the grid


def _by_speed(policy, episodes, seed, env_kwargs=None):
    res = evaluate(policy, episodes, seed, env_kwargs, speeds=SPEEDS)
    return {float(k): v for k, v in summarize(res)["by_speed"].items()}


@pytest.mark.slow
def test_full_range_policy_balances_every_speed_from_the_default_start():
    by = _by_speed(load_policy(FULL_RANGE), 10, HIDDEN_SEED)
    for v in SPEEDS:
        assert by[v]["success"] == 1.0, (v, by[v])


@pytest.mark.slow
def test_full_range_policy_balances_the_default_task():
    s = summarize(evaluate(load_policy(FULL_RANGE), 100, HIDDEN_SEED + 1000))["overall"]
    assert s["success"] >= 0.99 and s["survival"] == 1.0


@pytest.mark.slow
def test_full_range_policy_catches_20_degree_starts_at_least_as_often_as_lqr():
    """Same seeds for both, from a +-20 deg start. Where the LQR fails (0.55 and 0.8 m/s) the
    policy balances more episodes than the LQR at 0.55 m/s and at least as many over both
    speeds together; at 0.8 m/s alone the two are level (84.5 % each on 200 other fresh
    episodes), so that speed alone is not asserted. From 1.2 m/s up it balances every one."""
    kw = {"init_roll": math.radians(20.0)}
    policy, lqr = load_policy(FULL_RANGE), LQRPolicy.from_env(make_env())
    slow = (0.55, 0.8)

    def rates(p, episodes, speeds):
        res = evaluate(p, episodes, HIDDEN_SEED + 2000, kw, speeds=speeds)
        return {float(k): v["success"] for k, v in summarize(res)["by_speed"].items()}

    pol, ref = rates(policy, 40, slow), rates(lqr, 40, slow)
    assert pol[0.55] > ref[0.55], (pol, ref)
    assert pol[0.55] + pol[0.8] >= ref[0.55] + ref[0.8], (pol, ref)
    fast = rates(policy, 10, SPEEDS[2:])
    assert all(fast[v] == 1.0 for v in SPEEDS[2:]), fast
