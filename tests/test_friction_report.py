"""``python -m cpa_gym_agents friction``: each controller's friction demand and its rates on
real roads. The demand it reports is the envs' ``info["friction_demand"]`` (whose forces
tests/test_contact_forces.py checks against Newton-Euler), and a road with friction ends
exactly the episodes whose demand on the grippy road exceeded it (same starts, same
torques until then)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.evaluation import friction  # noqa: E402
from cpa_gym_agents.policies.registry import make_policy  # noqa: E402
from cpa_gym_agents.rollouts.episodes import evaluate  # noqa: E402
from cpa_gym_agents.tasks import make_env  # noqa: E402

ENV = "CPABicycleFullRange-v1"


def test_episode_demand_is_the_largest_of_the_steps_info():
    env = make_env(ENV)
    lqr = make_policy("lqr", env)
    kw = {"init_roll": math.radians(20.0)}
    res = evaluate(lqr, 3, 123, kw, [0.56], env_id=ENV)
    one = make_env(ENV, kw)
    for r in res:
        obs, _ = one.reset(seed=r["seed"], options={"target_speed": 0.56})
        lqr.reset(1)
        demand, start = [], True
        while True:
            a = lqr.act(obs[None, :], episode_start=np.array([start]))[0]
            start = False
            obs, _, term, trunc, info = one.step(a)
            demand.append(info["friction_demand"])
            if term or trunc:
                break
        d = np.array(demand)
        assert r["max_friction_demand"] == d.max(axis=0).tolist()
        p99 = np.percentile(d, 99, axis=0, method="higher")
        np.testing.assert_array_equal(r["p99_friction_demand"], p99)


def test_a_road_ends_the_episodes_that_needed_more_grip():
    """An episode whose demand on the grippy road stayed well below mu rides the same on that
    road; one that survived it with a demand well above mu ends with "slip" or "lift_off"
    ("well": the road checks every integrator stage, info reports the steps' ends)."""
    env = make_env(ENV)
    lqr = make_policy("lqr", env)
    kw = {"init_roll": math.radians(20.0)}
    free = evaluate(lqr, 8, 321, kw, [0.56], env_id=ENV)
    peak = np.array([max(r["max_friction_demand"]) for r in free])
    mu = float(np.median(peak))  # half of them need more than this road has
    road = evaluate(lqr, 8, 321, {**kw, "friction": mu}, [0.56], env_id=ENV)
    for f, r, p in zip(free, road, peak, strict=True):
        if p <= 0.9 * mu:
            assert r["reason"] == f["reason"] and r["success"] == f["success"]
        elif p > 1.1 * mu and f["reason"] == "time_limit":
            assert r["reason"] in ("slip", "lift_off")


def test_the_command_writes_its_report(tmp_path, capsys):
    out = tmp_path / "friction.json"
    argv = ["--policies", "lqr", "--episodes", "2", "--speeds", "0.56", "--no-path"]
    assert friction.main([*argv, "--frictions", "0.5", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    cells = rep["policies"]["lqr"]["starts"]
    assert set(cells) == set(friction.START_SETS)
    for rows in cells.values():
        (row,) = rows
        assert row["episodes"] == 2 and set(row["balanced"]) == {"inf", "0.5"}
        assert row["demand"]["max_max"] >= row["demand"]["max_median"] >= 0
    assert "lqr" in capsys.readouterr().out
    argv += ["--frictions", "--starts", "+-20 deg", "--json", str(out)]
    assert friction.main(argv) == 0
    assert list(json.loads(out.read_text())["policies"]["lqr"]["starts"]) == ["+-20 deg"]


@pytest.mark.parametrize(
    "argv, why",
    [
        (["--frictions", "0"], "--frictions must be positive"),
        (["--episodes", "0"], "must be >= 1"),
        (["--policies", "nope"], "no such policy: nope"),
        (["--policies", "--no-path"], "nothing to ride"),
        (["--policies", "--figure", "f.png"], "--figure draws a recovery"),
    ],
)
def test_bad_arguments_are_refused(argv, why, capsys):
    with pytest.raises(SystemExit):
        friction.main(argv)
    assert why in capsys.readouterr().err


def test_the_path_policy_alone_is_named_by_its_shipped_folder(tmp_path):
    """``--policies`` with none rides the path policy alone; its table names it by its
    folder under ``pretrained`` on any checkout, another run by its spec."""
    out = tmp_path / "path.json"
    argv = ["--policies", "--path-episodes", "1", "--frictions", "--json", str(out)]
    assert friction.main(argv) == 0
    rep = json.loads(out.read_text())
    assert rep["policies"] == {} and len(rep["path"]["cells"]) == 16
    assert friction.markdown_tables(rep).startswith("**path** on `CPABicyclePath-v0`")
    assert friction._shipped_name("/elsewhere/agents/pretrained/road/path") == "road/path"
    assert friction._shipped_name("runs/path-seed1/export") == "runs/path-seed1/export"


def test_the_mpc_on_a_road_constrains_every_stage_to_its_friction():
    pytest.importorskip("casadi")
    from cpa_gym.analysis.shooting_stages import N_GRIP
    from cpa_gym_agents.policies.mpc import MPCPolicy

    free = MPCPolicy.from_env(make_env(ENV), horizon_steps=4)
    road = MPCPolicy.from_env(make_env(ENV, {"friction": 0.6}), horizon_steps=4)
    assert free.sh.friction is None and road.sh.friction == 0.6
    stages = road.sh.n * road.sh.S
    assert road.sh.n_g == free.sh.n_g + N_GRIP * stages
    assert np.all(road.lbg[free.sh.n_g :] == 0.0) and np.all(road.ubg[free.sh.n_g :] == np.inf)


def test_the_report_rides_each_road_with_a_baseline_built_for_it():
    """A baseline that models the road (``mpc``, ``mpc-rt``) rides each road of the report
    with that road's friction cones; a trained policy is the same network on every road."""
    pytest.importorskip("casadi")
    env = make_env(ENV)
    rt = make_policy("mpc-rt", env)
    roads = friction._road_policies("mpc-rt", ENV, rt, (0.8, 0.5))
    assert roads[None] is rt and rt.friction is None
    assert roads[0.8].friction == 0.8 and roads[0.5].friction == 0.5
    trained = object()
    same = friction._road_policies("agents/pretrained/full-range", ENV, trained, (0.8,))
    assert same == {None: trained, 0.8: trained}


@pytest.mark.parametrize(
    "stem",
    [
        "friction",
        "friction_road",
        "friction_road_path",
        "friction_road_robust",
        "friction_distilled",
        "friction_realistic",
        "friction_mpc_rt",
    ],
)
def test_the_docs_tables_are_those_of_their_report(stem):
    """docs/friction.md includes tables that ``--from-json`` makes from the JSON beside them."""
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "docs" / "data"
    report = json.loads((data / f"{stem}.json").read_text())
    assert (data / f"{stem}_tables.md").read_text() == friction.markdown_tables(report)
