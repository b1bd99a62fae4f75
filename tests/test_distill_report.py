"""``python -m cpa_gym_agents distill-report``: distilled policies against the ceiling on
the ceiling's own starts."""

import json
import math

import pytest

from cpa_gym_agents.__main__ import main
from cpa_gym_agents.ceilings.roll import largest_recovered_roll
from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy
from cpa_gym_agents.rollouts.episodes import evaluate
from cpa_gym_agents.selection.distill_report import format_report, summary

DATA = PRETRAINED_DIR.parents[1] / "docs" / "data"
POLICY = PRETRAINED_DIR / "full-range"


def _trimmed(tmp_path, episodes=10):
    """The shipped ceiling reports cut to their first ``episodes`` starts at 0.56 m/s (the
    evaluation's seeds stay aligned: speed 0 is first) and alpha* at 0.56 m/s."""
    full = json.loads((DATA / "ceiling_states_20deg.json").read_text())
    first = [s for s in full["states"] if s["target_speed"] == 0.56][:episodes]
    cut = dict(full, states=first, episodes_per_speed=episodes, by_speed={})
    rec = json.loads((DATA / "recoverable_3s.json").read_text())
    rec = dict(rec, speeds=rec["speeds"][:1], bracket_deg=rec["bracket_deg"][:1])
    paths = tmp_path / "ceiling.json", tmp_path / "recoverable.json"
    paths[0].write_text(json.dumps(cut))
    paths[1].write_text(json.dumps(rec))
    return paths, first, rec


def test_report_rides_the_ceilings_starts_and_judges_its_targets(tmp_path):
    (ceil, rec_path), states, rec = _trimmed(tmp_path)
    out = tmp_path / "report.json"
    args = ["distill-report", str(POLICY), "--ceiling", str(ceil), "--recoverable", str(rec_path)]
    assert main([*args, "--episodes", "4", "--json", str(out)]) == 0
    (run,) = json.loads(out.read_text())["runs"]
    # the same starts ridden by evaluate directly, and the share counted from the states
    pol = load_policy(POLICY)
    cut = json.loads(ceil.read_text())
    res = evaluate(pol, 10, cut["seed"], cut["env_kwargs"], [0.56], env_id=cut["env_id"])
    assert [r["seed"] for r in res] == [s["seed"] for s in states]
    (large,) = run["large"]
    assert large["balanced"] == pytest.approx(sum(r["success"] for r in res) / 10)
    assert large["recoverable"] == pytest.approx(sum(s["recoverable"] for s in states) / 10)
    assert large["gap"] == pytest.approx(large["recoverable"] - large["balanced"])
    # the gap start by start: the recoverable starts it did not balance, and how they ended
    recoverable = {s["seed"] for s in states if s["recoverable"]}
    lost = [r for r in res if r["seed"] in recoverable and not r["success"]]
    assert lost, "full-range balances fewer of these starts than are recoverable"
    assert large["missed"] == [{"seed": r["seed"], "reason": r["reason"]} for r in lost]
    assert len(lost) == round(10 * large["gap"]) + sum(
        r["success"] for r in res if r["seed"] not in recoverable
    )
    (roll,) = run["largest_roll"]
    assert roll["alpha_star"] == rec["bracket_deg"][0][0]
    assert roll["largest"] == largest_recovered_roll(pol, 0.56, rec["horizon_s"])[0]
    # the verdicts move with their thresholds
    gap_points = 100 * large["gap"]
    assert summary([run], gap_points + 0.1, 2.0)["meet"]["large"] == 1
    assert summary([run], gap_points - 0.1, 2.0)["meet"]["large"] == 0
    short = roll["alpha_star"] - roll["largest"]
    assert summary([run], 3.0, short + 0.01)["meet"]["largest_roll"] == 1
    assert summary([run], 3.0, short - 0.01)["meet"]["largest_roll"] == 0
    # the turns: the README's 45 deg turns, half each way, on their own seeds
    small_kw = dict(cut["env_kwargs"], init_roll=math.radians(3.0))
    turns = []
    for j, sign in enumerate((1.0, -1.0)):
        opt = {"target_heading": sign * math.radians(45.0)}
        turns += evaluate(
            pol, 2, 9_800_000 + j * 100_000, small_kw, [0.56], env_id=cut["env_id"], options=opt
        )
    (turn,) = run["turns"]
    assert turn["balanced"] == pytest.approx(sum(r["success"] for r in turns) / 4)
    assert summary([run], 3.0, 2.0)["meet"]["turns"] == int(turn["balanced"] == 1.0)
    assert set(run["commands"][0]) == {"speed", "balanced", "upright"}
    met = summary([run], 3.0, 2.0)["meet"]["large"]
    assert f"within 3 points: {met}/1 runs" in format_report([run], 3.0, 2.0)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--ceiling", "README.md"], "--ceiling"),
        (["--recoverable", "docs/data/ceiling_states_20deg.json"], "not a python -m"),
    ],
)
def test_bad_arguments_are_refused(tmp_path, capsys, extra, message):
    (ceil, rec), _, _ = _trimmed(tmp_path)
    args = ["distill-report", str(POLICY), "--ceiling", str(ceil), "--recoverable", str(rec)]
    with pytest.raises(SystemExit):
        main([*args, *extra])
    assert message in capsys.readouterr().err


def test_a_folder_without_a_policy_is_refused(tmp_path, capsys):
    (ceil, rec), _, _ = _trimmed(tmp_path)
    with pytest.raises(SystemExit):
        main(["distill-report", str(tmp_path), "--ceiling", str(ceil), "--recoverable", str(rec)])
    assert "policy.json" in capsys.readouterr().err
