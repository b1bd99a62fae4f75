"""The path-following optimum (``cpa_gym.analysis.path_optimum``): its closed-form lateral
errors against the environment's nearest-point search, and short solves whose torques the
environment's own integrator rides to the solution's states, inside the task's limits, no
worse than the baseline it starts from, and converged in the collocation step."""

import math

import numpy as np
import pytest

pytest.importorskip("casadi")

import gymnasium as gym  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

import cpa_gym  # noqa: E402, F401
from cpa_gym.analysis.path_optimum import PathOptimumNLP, _graph, lateral_errors, solve_path_optimum  # noqa: E402
from cpa_gym.envs.courses import named_course  # noqa: E402
from cpa_gym.envs.task import TaskConfig  # noqa: E402
from cpa_gym.model.bicycle import ALPHA, X, Y, rolling_speed  # noqa: E402

ENV_ID = "CPABicyclePath-v0"


@pytest.mark.parametrize("course", ["lane-change", "slalom"])
def test_the_foot_of_the_perpendicular_gives_the_environments_lateral_error(course):
    """For y = g(x) the NLP's error is the distance along the normal at the foot xi where
    (P - c(xi)) . c'(xi) = 0; the environment searches its polyline. Same signed number."""
    g, dg = _graph(course, np)
    c = named_course(course)
    rng = np.random.default_rng(3)
    for x in rng.uniform(1.0, 30.0, 40):
        off = rng.uniform(-0.8, 0.8)
        # a point off the curve along its normal at x
        t = np.array([1.0, dg(x)]) / math.hypot(1.0, dg(x))
        px, py = x - off * t[1], g(x) + off * t[0]
        xi = brentq(lambda u, px=px, py=py: (px - u) + (py - g(u)) * dg(u), x - 1.5, x + 1.5)
        e = ((py - g(xi)) - dg(xi) * (px - xi)) / math.hypot(1.0, dg(xi))
        hint = c.project(x, g(x), x)[1]
        assert e == pytest.approx(c.project(px, py, hint)[0], abs=2e-5)
        assert e == pytest.approx(off, abs=1e-9)


def test_lateral_errors_of_a_ride_follow_the_course_and_its_sign():
    ang = np.linspace(0.0, 5.0, 200)  # radians around the circle, radius 5.8
    states = np.zeros((ang.size, 10))
    states[:, X], states[:, Y] = 5.8 * np.sin(ang), 6.0 - 5.8 * np.cos(ang)
    e = lateral_errors("circle", states)
    assert np.allclose(e, 0.2, atol=1e-5)  # inside a left circle is left of it: +


def test_bad_input_is_refused_with_the_reason():
    cfg = TaskConfig()
    with pytest.raises(ValueError, match="course must be one of"):
        PathOptimumNLP(cfg, "random", 2.0)
    with pytest.raises(ValueError, match="speed must be a positive"):
        PathOptimumNLP(cfg, "slalom", 0.0)
    with pytest.raises(ValueError, match="intervals"):
        PathOptimumNLP(cfg, "slalom", 2.0, intervals=0)
    with pytest.raises(ValueError, match="param_spread"):
        PathOptimumNLP(TaskConfig(param_spread=0.1), "slalom", 2.0)


def _solve(course, speed, intervals, length):
    from cpa_gym_agents.ceilings.paths import _load, ride

    env = gym.make(ENV_ID)
    cfg = env.unwrapped.cfg
    guess = ride(_load("path-lqr", env), course, speed)
    opt = solve_path_optimum(
        cfg, course, speed, guess["states"], guess["torques"], intervals=intervals, length=length
    )
    return cfg, guess, opt


@pytest.fixture(scope="module")
def short_slalom():
    """8 m of the slalom at 3.5 m/s, two collocation intervals per control step."""
    return _solve("slalom", 3.5, 2, 8.0)


@pytest.mark.slow
def test_a_short_slalom_optimum_is_a_ride_of_the_environment_within_its_limits(short_slalom):
    cfg, guess, opt = short_slalom
    assert opt.success, opt.status
    n = opt.torques.shape[0]
    assert n == math.ceil(8.0 / 3.5 / cfg.dt)
    # The environment's Verner-8 step from every node, with that step's torques, lands on
    # the next node.
    assert opt.defect_position < 1e-6 and opt.defect_ride < 1e-4
    assert np.abs(opt.torques[:, 0]).max() <= cfg.max_steer_torque + 1e-9
    assert np.abs(opt.torques[:, 1]).max() <= cfg.max_wheel_torque + 1e-9
    assert np.abs(opt.states[:, ALPHA]).max() <= cfg.max_roll
    v = np.array([rolling_speed(s, cfg.p) for s in opt.states[1:]])
    assert np.all(np.abs(v / 3.5 - 1.0) <= 0.05 + 1e-7)
    # IPOPT started from the baseline's ride: the optimum is no worse over the same steps.
    e_guess = np.r_[0.0, guess["lateral"][:n]]
    assert opt.rms_lateral < np.sqrt(np.mean(e_guess**2))


@pytest.mark.slow
def test_the_optimum_does_not_depend_on_the_collocation_step(short_slalom):
    one = _solve("slalom", 3.5, 1, 8.0)[2]
    two = short_slalom[2]
    assert one.success and two.success
    assert one.rms_lateral == pytest.approx(two.rms_lateral, abs=1e-4)
    assert two.defect_ride < one.defect_ride / 4  # fourth order: 16 times smaller


def _published(name="path_optimum.json"):
    import json
    from pathlib import Path

    return json.loads((Path(__file__).parents[1] / "docs" / "data" / name).read_text())


@pytest.mark.parametrize("name, cells", [("path_optimum.json", 16), ("path_optimum_roll3.json", 7)])
def test_the_published_optimum_is_what_the_paths_page_says(name, cells):
    """Every cell solved, a ride of the environment, and the page's table is the file's."""
    from pathlib import Path

    rows = _published(name)["rows"]
    assert len(rows) == cells and all(r["success"] for r in rows)
    assert max(r["defect_position_m"] for r in rows) < 1e-5
    page = (Path(__file__).parents[1] / "docs" / "paths.md").read_text()

    def ridden(p):
        return f"{p['rms_lateral']:.3f}" + (
            "" if p["reason"] == "finished" else f" ({p['reason']})"
        )

    for r in rows:
        pol = r["policies"]
        cell = (
            f"| {r['course']} | {r['speed']:g} | {r['rms_lateral_m']:.3f} / "
            f"{r['max_lateral_m']:.2f} | {ridden(pol['path-lqr'])} | "
            f"{ridden(pol['agents/pretrained/path'])} |"
        )
        assert cell in page, cell


@pytest.mark.slow(minutes=1.5)
def test_the_published_slalom_optimum_at_3_5_m_s_is_reproduced():
    row = next(r for r in _published()["rows"] if (r["course"], r["speed"]) == ("slalom", 3.5))
    opt = _solve("slalom", 3.5, 1, 40.0)[2]
    assert opt.success
    assert opt.rms_lateral == pytest.approx(row["rms_lateral_m"], abs=1e-3)
    assert opt.rms_lateral < 0.25  # the path issue's target is within the limits


def test_a_published_ride_is_ridden_again_from_its_own_start():
    """``--from-json --policy`` rides a policy again from each row's start, its lean
    included: path-lqr's ride of the circle at 1.5 m/s from -3 deg comes out as published."""
    import copy

    from cpa_gym_agents.ceilings.paths import reride_rows

    row = next(
        r
        for r in _published("path_optimum_roll3.json")["rows"]
        if (r["course"], r["speed"]) == ("circle", 1.5)
    )
    published = row["policies"]["path-lqr"]
    again = copy.deepcopy(row)
    reride_rows([again], ["path-lqr"])
    got = again["policies"]["path-lqr"]
    assert got["reason"] == published["reason"]
    assert got["rms_lateral"] == pytest.approx(published["rms_lateral"], rel=1e-9)
    assert got["path_xy"] == published["path_xy"]
    assert again["rms_lateral_m"] == row["rms_lateral_m"]  # the optimum left alone
