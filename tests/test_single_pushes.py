"""cpa_gym_agents.evaluation.single_pushes: the largest single push a controller survives."""

import pytest

from cpa_gym_agents.evaluation import single_pushes as sp
from cpa_gym_agents.policies.registry import make_baseline
from cpa_gym_agents.rollouts.episodes import evaluate
from cpa_gym_agents.tasks import make_env


def _lqr(kw=None):
    env = make_env(sp.CEILING_ENV_ID, kw or {})
    return make_baseline("lqr", env)


def _upright(policy, force, kw, speed=2.45, episodes=2, seed=5):
    opts = {**sp._UPRIGHT, "push": {"time": 1.0, "force": force, "duration": 0.1}}
    res = evaluate(policy, episodes, seed, kw, [speed], env_id=sp.CEILING_ENV_ID, options=opts)
    return all(r["upright"] for r in res)


def test_the_bracket_is_survived_below_and_not_above_and_the_road_is_the_rides():
    """The search's bracket, checked by riding its ends again; on a road of mu = 0.3
    (``env_kwargs``) the same controller survives a smaller push than on the grippy one."""
    lqr = _lqr()
    lo, hi = sp.largest_single_push(lqr, 2.45, 0.1, 2, 5)
    assert 0.0 < lo < hi <= lo + sp.TOL
    assert _upright(lqr, lo, {}) and not _upright(lqr, hi, {})
    road = {"friction": 0.3}
    lo_road, hi_road = sp.largest_single_push(_lqr(road), 2.45, 0.1, 2, 5, road)
    assert _upright(lqr, lo_road, road) and not _upright(lqr, hi_road, road)
    assert hi_road <= lo


def test_bad_env_kwargs_are_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        sp.main(["--speeds", "0.8", "--env-kwargs", '{"friction": -1}'])
    assert e.value.code == 2 and "--env-kwargs" in capsys.readouterr().err
