"""cpa_gym_agents.ceilings.states: the ceiling on an evaluation's own initial states. The states are
the evaluation's, a certificate is a ride that ends in the recovery box, and no controller
ends upright from a state the committed report calls unrecoverable."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cpa_gym.analysis.recoverable import GUESSES, RIDE_STATES, in_recovery_box
from cpa_gym_agents.ceilings.states import (
    ceiling_rows,
    certified,
    certifiers,
    format_ceiling_table,
    initial_states,
    load_reports,
    merge_reports,
    report_for,
    ride_torques,
    state_ceiling,
)
from cpa_gym_agents.evaluation.evaluate import main as evaluate_main
from cpa_gym_agents.policies.registry import make_baseline
from cpa_gym_agents.rollouts.episodes import evaluate
from cpa_gym_agents.tasks import make_env, make_vec_env

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "docs" / "data" / "ceiling_states_20deg.json"
#: The dry road's reports (one run per group of speeds, 0.56 m/s in two runs of 25 seeds), by
#: the search with continuation and every guess of GUESSES.
DRY_REPORT = tuple(
    ROOT / "docs" / "data" / f"ceiling_states_20deg_mu0.8_{part}.json"
    for part in ("at0.56_seeds0-24", "at0.56_seeds25-49", "at0.8", "from1.2")
)
#: Each report's fewest IPOPT attempts behind a "not recoverable": the three guesses of its
#: day; the warm start, at least one continuation step and every guess.
MIN_ATTEMPTS = {REPORT: 3, DRY_REPORT: 2 + len(GUESSES)}
ENV = "CPABicycleFullRange-v1"
KW = {"init_roll": math.radians(20.0)}


def test_initial_states_are_the_evaluations_resets():
    seeds, targets, states = initial_states(ENV, 3, 123, [0.56, 2.45], KW)
    assert list(seeds) == [123, 124, 125, 126, 127, 128]
    assert list(targets) == [0.56] * 3 + [2.45] * 3
    for s, v, x in zip(seeds, targets, states, strict=False):
        env = make_env(ENV, KW)
        _, info = env.reset(seed=int(s), options={"target_speed": float(v)})
        assert np.array_equal(info["state"], x)
    assert np.abs(np.degrees(states[:, 0])).max() <= 20.0


def test_a_commanded_turn_starts_from_the_same_states():
    """So the ceiling of the +-3 deg starts is also that of the 45 deg turns' starts."""
    kw = {"init_roll": math.radians(3.0)}
    straight = initial_states(ENV, 3, 8_000_000, [0.56, 3.0], kw)[2]
    for h in (45.0, -45.0):
        turn = initial_states(
            ENV, 3, 8_000_000, [0.56, 3.0], kw, {"target_heading": math.radians(h)}
        )[2]
        assert np.array_equal(straight, turn)


def test_a_certificate_is_a_ride_that_ends_in_the_box():
    venv = make_vec_env(ENV, 1, KW)
    lqr = make_baseline("lqr", venv)
    venv.close()
    ok = certified(lqr, ENV, 4, 77, [0.8], 3.0, KW)
    for k in range(4):  # the same episodes ridden one by one in the single env
        env = make_env(ENV, KW)
        obs, info = env.reset(seed=77 + k, options={"target_speed": 0.8})
        lqr.reset(1)
        ended = False
        for t in range(150):
            a = lqr.act(obs[None, :], episode_start=np.array([t == 0]))[0]
            obs, _, term, trunc, info = env.step(a)
            ended |= term or trunc
        assert ok[k] == (not ended and bool(in_recovery_box(info["state"], info["speed"], 0.8)))
    assert ok.any()
    todo = np.array([True, False, True, True])  # a ride of some of them: the same verdicts
    part = certified(lqr, ENV, 4, 77, [0.8], 3.0, KW, todo=todo)
    assert np.array_equal(part[todo], ok[todo]) and not part[~todo].any()


def test_two_shipped_policies_of_one_folder_name_certify_under_their_own_names():
    venv = make_vec_env(ENV, 1, KW)
    pols = certifiers(
        ["lqr", "agents/pretrained/full-range", "agents/pretrained/road/full-range"], venv
    )
    venv.close()
    assert list(pols) == ["lqr", "full-range", "road/full-range"]
    assert pols["full-range"] is not pols["road/full-range"]


def test_reports_of_one_task_and_road_at_other_speeds_merge_into_one_ceiling():
    venv = make_vec_env(ENV, 1, {})
    lqr = {"lqr": make_baseline("lqr", venv)}
    venv.close()
    kw3, quiet = {"init_roll": math.radians(3.0)}, {"log": lambda *_: None}
    slow = dict(state_ceiling(ENV, 2, 40, [0.8], 3.0, lqr, kw3, **quiet), path="slow")
    # the fast group with the seeds a whole-grid run [0.8, 2.45] gives it: 40 + 2 x 1
    fast = dict(state_ceiling(ENV, 2, 42, [2.45], 3.0, lqr, kw3, **quiet), path="fast")
    dry = dict(
        state_ceiling(ENV, 2, 40, [0.8], 3.0, lqr, {**kw3, "friction": 0.8}, **quiet), path="dry"
    )
    merged = report_for([fast, dry, slow], ENV, kw3["init_roll"])
    assert list(merged["by_speed"]) == ["0.8", "2.45"]
    assert merged["states"] == fast["states"] + slow["states"]
    assert merged["path"] == "fast, slow" and merged["seed"] is None
    assert merged["runs"] == [
        {"path": "fast", "speeds": [2.45], "seed": 42, "episodes": 2},
        {"path": "slow", "speeds": [0.8], "seed": 40, "episodes": 2},
    ]
    whole = state_ceiling(ENV, 2, 40, [0.8, 2.45], 3.0, lqr, kw3, **quiet)

    def states(rep):  # the states and verdicts, not the solver's timings
        keys = ("seed", "target_speed", "ride_state", "recoverable")
        return sorted(tuple(str(st[k]) for k in keys) for st in rep["states"])

    assert states(merged) == states(whole)
    assert report_for([fast, dry, slow], ENV, kw3["init_roll"], 0.8)["path"] == "dry"
    assert report_for([fast, slow], ENV, kw3["init_roll"], 0.5) is None
    with pytest.raises(ValueError, match="two reports decide the state of seed 40 at 0.8 m/s"):
        report_for([slow, dict(slow, path="again")], ENV, kw3["init_roll"])
    with pytest.raises(ValueError, match="differ in horizon_s"):
        report_for([slow, dict(fast, horizon_s=5.0)], ENV, kw3["init_roll"])


def test_runs_over_other_seeds_of_one_speed_merge_into_that_speeds_ceiling():
    """A long speed split into runs of seeds S.. and S+n..: the merged row is the whole
    run's, counted from the states."""
    venv = make_vec_env(ENV, 1, {})
    pols = {"passive": make_baseline("passive", venv), "lqr": make_baseline("lqr", venv)}
    venv.close()
    kw, quiet = {"init_roll": math.radians(3.0)}, {"log": lambda *_: None}
    whole = state_ceiling(ENV, 4, 60, [1.8], 3.0, pols, kw, **quiet)
    halves = [
        dict(state_ceiling(ENV, 2, seed, [1.8], 3.0, pols, kw, **quiet), path=str(seed))
        for seed in (60, 62)
    ]
    merged = report_for(halves, ENV, kw["init_roll"])
    assert merged["by_speed"] == whole["by_speed"]
    assert merged["episodes_per_speed"] == 4
    assert [st["seed"] for st in merged["states"]] == [60, 61, 62, 63]
    assert [r["seed"] for r in merged["runs"]] == [60, 62]


def test_zero_torques_from_a_lean_do_not_recover():
    assert not ride_torques(ENV, 5, 0.56, np.zeros((150, 2)), KW)


def test_ceiling_rows_match_seeds_and_flag_a_controller_above_the_ceiling():
    report = {
        "states": [
            {"seed": 1, "target_speed": 0.5, "recoverable": True},
            {"seed": 2, "target_speed": 0.5, "recoverable": False},
        ]
    }

    def ep(s, b, u):
        return {"seed": s, "target_speed": 0.5, "success": b, "upright": u}

    rows, bad = ceiling_rows(
        report,
        {
            "a": [ep(1, True, True), ep(2, False, False), ep(3, True, True)],
            "b": [ep(1, False, True), ep(2, False, True)],
        },
    )
    assert rows == [
        {
            "speed": 0.5,
            "states": 2,
            "ceiling": 0.5,
            "a": {"episodes": 2, "balanced": 0.5, "upright": 0.5},
            "b": {"episodes": 2, "balanced": 0.0, "upright": 1.0},
        }
    ]
    assert bad == [("b", 2, 0.5)]
    text = format_ceiling_table(rows, ["a", "b"], 3.0)
    assert "| 0.5 | 2 | 50% | 50% / 50% (+0) | 0% / 100% (-50) |" in text
    with pytest.raises(ValueError, match="no 'upright' measure"):
        ceiling_rows(report, {"old": [{"seed": 1, "target_speed": 0.5, "success": True}]})


def _report(path=REPORT):
    """The committed report at ``path``, or the reports at a tuple of paths read as one."""
    paths = path if isinstance(path, tuple) else (path,)
    for p in paths:
        if not p.exists():
            pytest.skip(f"{p} not computed here")
    return merge_reports(load_reports(paths))


def _runs(rep):
    """(speeds, seed, episodes per speed) of a report's runs: a merged report lists them,
    and each run's episodes have the seeds of its own speed list."""
    whole = {
        "speeds": [float(v) for v in rep["by_speed"]],
        "seed": rep["seed"],
        "episodes": rep["episodes_per_speed"],
    }
    return [(r["speeds"], r["seed"], r["episodes"]) for r in rep.get("runs", [whole])]


@pytest.mark.parametrize("path", [REPORT, DRY_REPORT], ids=["grippy", "dry"])
def test_the_committed_report_covers_the_evaluation_states(path):
    rep = _report(path)
    parts = [
        initial_states(rep["env_id"], episodes, seed, speeds, rep["env_kwargs"])
        for speeds, seed, episodes in _runs(rep)
    ]
    seeds, states = (np.concatenate([p[i] for p in parts]) for i in (0, 2))
    assert [s["seed"] for s in rep["states"]] == seeds.tolist()
    ride = np.array([s["ride_state"] for s in rep["states"]])
    assert np.array_equal(ride, states[:, list(RIDE_STATES)])
    for s in rep["states"]:
        if s["decided_by"] in ("optimiser", "not recoverable"):
            assert s["ipopt_statuses"], s
        if s["decided_by"] == "not recoverable":  # every guess was tried
            assert len(s["ipopt_statuses"]) >= MIN_ATTEMPTS[path], s


def test_a_start_recoverable_on_the_dry_road_is_recoverable_on_the_grippy_one():
    """Every torque history that holds on a road of friction 0.8 also holds where the ground
    supplies any force: on the starts both committed reports decided (the same seeds, the
    same states), the dry road's recoverable ones are a subset of the grippy road's."""
    dry, grippy = _report(DRY_REPORT), _report(REPORT)

    def by_key(rep):
        return {(st["seed"], round(st["target_speed"], 6)): st for st in rep["states"]}

    d, g = by_key(dry), by_key(grippy)
    both = sorted(set(d) & set(g))
    assert len(both) >= 50
    for k in both:
        assert d[k]["ride_state"] == g[k]["ride_state"], k
        assert g[k]["recoverable"] or not d[k]["recoverable"], k
    assert sum(not d[k]["recoverable"] for k in both) > sum(not g[k]["recoverable"] for k in both)


@pytest.mark.slow
@pytest.mark.parametrize(
    "path, names",
    [
        (REPORT, ("lqr", "passive", "agents/pretrained/full-range")),
        (
            DRY_REPORT,
            ("lqr", "passive", "agents/pretrained/full-range", "agents/pretrained/road/full-range"),
        ),
    ],
    ids=["grippy", "dry"],
)
def test_no_controller_ends_upright_where_the_report_says_unrecoverable(path, names):
    """The ceiling is at least every controller's upright rate on the same states: a
    controller that ends upright from a state the optimiser gave up on means a false
    verdict (or a recovery slower than the horizon)."""
    from cpa_gym_agents.policies.registry import make_policy

    rep = _report(path)
    speeds = [float(v) for v in rep["by_speed"]]
    probe = make_vec_env(rep["env_id"], 1, rep["env_kwargs"])
    pols = {n: make_policy(n, probe) for n in names}
    probe.close()
    results = {
        n: [
            r
            for run, seed, episodes in _runs(rep)
            for r in evaluate(p, episodes, seed, rep["env_kwargs"], run, env_id=rep["env_id"])
        ]
        for n, p in pols.items()
    }
    rows, bad = ceiling_rows(rep, results)
    assert not bad
    assert len(rows) == len(speeds)
    for r in rows:
        for n in pols:
            assert r[n]["upright"] <= r["ceiling"]


def _lqr_ceiling_report(tmp_path):
    """The LQR and the +-3 deg state ceiling it certifies: two starts at 0.8 and two at
    2.45 m/s from seed 5, and the report's path."""
    from cpa_gym_agents.ceilings.states import state_ceiling

    venv = make_vec_env(ENV, 1, {})
    lqr = make_baseline("lqr", venv)
    venv.close()
    kw3 = {"init_roll": math.radians(3.0)}
    rep = state_ceiling(ENV, 2, 5, [0.8, 2.45], 3.0, {"lqr": lqr}, kw3, log=lambda *_: None)
    path = tmp_path / "c3.json"
    path.write_text(json.dumps(rep))
    return lqr, rep, path


def test_the_atlas_gains_the_ceiling_and_flags_a_controller_above_it(tmp_path):
    from cpa_gym_agents.ceilings.states import load_reports
    from cpa_gym_agents.evaluation.atlas import atlas, atlas_plot

    lqr, rep, path = _lqr_ceiling_report(tmp_path)
    assert rep["by_speed"]["0.8"]["decided_by"] == {"lqr": 2}
    data = atlas({"lqr": lqr}, 2, 5, [0.8, 2.45], [3.0, 10.0], ENV, ceilings=load_reports([path]))
    assert data["ceiling"]["recoverable"] == [[1.0, 1.0], [None, None]]
    assert data["ceiling"]["above"] == []
    assert data["policies"]["lqr"]["upright"] == [[1.0, 1.0], [1.0, 1.0]]
    atlas_plot(data, tmp_path / "atlas.png")
    assert (tmp_path / "atlas.png").stat().st_size > 0
    # A report that (falsely) calls a state the LQR recovers unrecoverable is caught.
    rep["states"][0]["recoverable"] = False
    path.write_text(json.dumps(rep))
    data = atlas({"lqr": lqr}, 2, 5, [0.8, 2.45], [3.0], ENV, ceilings=load_reports([path]))
    assert data["ceiling"]["recoverable"] == [[0.5, 1.0]]
    assert data["ceiling"]["above"] == [("lqr", 5, 0.8, 3.0)]


def test_an_atlas_of_fewer_episodes_rides_the_first_starts_of_a_ceiling_report(tmp_path):
    from cpa_gym_agents.ceilings.states import load_reports
    from cpa_gym_agents.evaluation.atlas import atlas
    from cpa_gym_agents.rollouts.episodes import episode_jobs

    lqr, rep, path = _lqr_ceiling_report(tmp_path)
    reports = load_reports([path])
    # One episode per cell: without a stride the second speed rides seed 6, which the report
    # rode at 0.8 m/s, not at 2.45 m/s; with the report's stride it rides its first start there.
    plain = atlas({"lqr": lqr}, 1, 5, [0.8, 2.45], [3.0], ENV, ceilings=reports)
    strided = atlas({"lqr": lqr}, 1, 5, [0.8, 2.45], [3.0], ENV, ceilings=reports, seed_stride=2)
    assert plain["ceiling"]["recoverable"] == [[1.0, None]]
    assert strided["ceiling"]["recoverable"] == [[1.0, 1.0]] and strided["seed_stride"] == 2
    assert "seed_stride" not in plain
    first = {(s["target_speed"], s["seed"]) for s in rep["states"]}
    assert {(v, s) for s, v in episode_jobs(1, 5, [0.8, 2.45], 2)} <= first
    with pytest.raises(ValueError, match="seed_stride must be >= episodes"):
        episode_jobs(3, 5, [0.8, 2.45], 2)
    with pytest.raises(TypeError, match="seed_stride must be an int"):
        episode_jobs(1, 5, [0.8], 2.5)
    with pytest.raises(ValueError, match="it needs speeds"):
        episode_jobs(1, 5, None, 2)
    with pytest.raises(SystemExit):
        evaluate_main(["--policy", "lqr", "--episodes", "2", "--seed-stride", "4"])


def _evaluate_lqr(speeds, seed, max_roll, *more):
    """``evaluate --policy lqr`` on ENV, two episodes per speed, without a progress bar."""
    argv = ["--policy", "lqr", "--env", ENV, "--speeds", speeds, "--episodes", "2"]
    return evaluate_main(argv + ["--seed", seed, "--max-roll", max_roll, "--no-progress", *more])


def test_evaluate_prints_the_ceiling_of_merged_reports(tmp_path, capsys):
    venv = make_vec_env(ENV, 1, {})
    lqr = make_baseline("lqr", venv)
    venv.close()
    kw3 = {"init_roll": math.radians(3.0)}
    rep = state_ceiling(ENV, 2, 40, [0.8], 3.0, {"lqr": lqr}, kw3, log=lambda *_: None)
    (tmp_path / "c.json").write_text(json.dumps(rep))
    for k, v in enumerate(("0.8", "2.45")):  # two runs of two episodes: one report each
        assert _evaluate_lqr(v, str(40 + 2 * k), "3", "--json", str(tmp_path / f"r{k}.json")) == 0
    capsys.readouterr()
    assert (
        evaluate_main(
            [
                "--compare",
                str(tmp_path / "r0.json"),
                str(tmp_path / "r1.json"),
                "--json",
                str(tmp_path / "m.json"),
                "--ceiling",
                str(tmp_path / "c.json"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "| 0.8 | 2 | 100% | 100% / 100% (+0) |" in out  # 2.45 m/s has no verdicts
    merged = json.loads((tmp_path / "m.json").read_text())
    assert len(merged["policies"]["lqr"]["episodes"]) == 4 and len(merged["sources"]) == 2
    # Another initial-roll range has other states: no report matches, and it says so.
    assert _evaluate_lqr("0.8", "40", "20", "--ceiling", str(tmp_path / "c.json")) == 1
    assert "no report among" in capsys.readouterr().err


def test_the_committed_mpc_runs_end_upright_exactly_where_the_ceiling_says():
    """``docs/data/mpc_20deg.json`` (``cpa_gym_agents.evaluation.evaluate --policy mpc`` on some of
    the same starts, merged with ``--compare ... --json``): the MPC, an independent method, ends
    upright from every start the ceiling calls recoverable and from none of the others."""
    from cpa_gym_agents.evaluation.reports import read_report

    path = ROOT / "docs" / "data" / "mpc_20deg.json"
    if not path.exists():
        pytest.skip(f"{path} not computed here")
    _, runs = read_report(path)
    rows, bad = ceiling_rows(_report(), runs)
    assert not bad
    verdict = {(s["seed"], s["target_speed"]): s["recoverable"] for s in _report()["states"]}
    for e in runs["mpc"]:
        assert e["upright"] == verdict[(e["seed"], e["target_speed"])], e["seed"]
    assert {round(r["speed"], 2) for r in rows} == {0.56, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88}


@pytest.mark.parametrize("name", ["atlas_v1", "atlas_optimum"])
def test_no_published_atlas_has_a_controller_above_its_ceiling(name):
    docs = Path(__file__).parents[1] / "docs"
    d = json.loads((docs / "figures" / f"{name}.json").read_text())
    ceiling = d["ceiling"]
    assert ceiling["above"] == []
    for rows in d["policies"].values():
        for c_row, u_row in zip(ceiling["recoverable"], rows["upright"], strict=True):
            for c, u in zip(c_row, u_row, strict=True):
                assert c is not None and u <= c + 1e-12
    # Its cells are the first starts of the reports the ceiling row comes from.
    for report in ceiling["reports"]:
        rep = json.loads((Path(__file__).parents[1] / report).read_text())
        assert d.get("seed_stride", d["episodes_per_cell"]) == rep["episodes_per_speed"]
        assert d["seed"] == rep["seed"]
