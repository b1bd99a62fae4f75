"""The robustness matrix (``python -m cpa_gym_agents robustness``): its cells are the
evaluation's balanced rates on the task with that row's keywords, on the same starts."""

from __future__ import annotations

import numpy as np

from cpa_gym_agents.evaluation import robustness as rb
from cpa_gym_agents.policies.registry import make_policy
from cpa_gym_agents.rollouts.episodes import evaluate
from cpa_gym_agents.tasks import make_env


def test_a_cell_is_the_evaluation_with_the_row_s_keywords(tmp_path):
    rows = ["none", "action_delay 3", "obs_noise x5"]
    rep = rb.robustness_report(["lqr"], 4, 123, [0.8, 2.45], "+-3 deg", rows, log=lambda *_: None)
    pol = rep["policies"]["lqr"]
    assert pol["speeds"] == [0.8, 2.45] and list(pol["balanced"]) == rows
    env_id = pol["task"]
    lqr = make_policy("lqr", make_env(env_id))
    kw = {"init_roll": np.radians(3.0), "action_delay": 3}
    res = evaluate(lqr, 4, 123, kw, [0.8, 2.45], env_id=env_id)
    for j, v in enumerate([0.8, 2.45]):
        want = np.mean([r["success"] for r in res if r["target_speed"] == v])
        assert pol["balanced"]["action_delay 3"][j] == want
    md = rb.markdown_tables(rep)
    assert "| action_delay 3 |" in md and "0.8 m/s" in md
    assert rb.heat_map(rep, tmp_path / "m.png").stat().st_size > 1000


def test_every_row_is_a_valid_task():
    for kw in rb.ROWS.values():
        for n_obs in (8, 9):
            env = make_env(
                "CPABicycleFullRange-v1" if n_obs == 9 else "CPABicycleFullRange-v0",
                rb._fit(kw, n_obs),
            )
            env.reset(seed=0)
            env.close()


def test_the_command_line_rejects_a_missing_policy():
    import pytest

    with pytest.raises(SystemExit):
        rb.main(["--policies", "no/such/policy", "--episodes", "1"])


def test_the_docs_tables_are_those_of_the_docs_json():
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "docs" / "data"
    report = json.loads((root / "robustness.json").read_text())
    assert (root / "robustness_tables.md").read_text() == rb.markdown_tables(report)
    assert set(report["rows"]) == set(rb.ROWS)


def test_a_baseline_is_designed_for_the_row_it_rides():
    """``lqi`` designs its gains for the task's actuators: in a row with a delay its cell is
    the evaluation of the ``lqi`` built on that row's task, not on the task without it."""
    rows = ["action_delay 3"]
    rep = rb.robustness_report(["lqi"], 3, 321, [1.8], "+-3 deg", rows, log=lambda *_: None)
    env_id = rep["policies"]["lqi"]["task"]
    kw = {"init_roll": np.radians(3.0), "action_delay": 3}
    designed = make_policy("lqi", make_env(env_id, kw))
    assert designed.delay == 3 and make_policy("lqi", make_env(env_id)).delay == 0
    res = evaluate(designed, 3, 321, kw, [1.8], env_id=env_id)
    want = np.mean([r["success"] for r in res])
    assert rep["policies"]["lqi"]["balanced"]["action_delay 3"] == [want]
