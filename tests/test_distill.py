"""``python -m cpa_gym_agents distill``: behaviour cloning and DAgger into a shipped network
(with the cheap ``lqr`` as the teacher here; ``mpc-rt`` is the default)."""

import json

import numpy as np
import pytest

from cpa_gym_agents.__main__ import main
from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy
from cpa_gym_agents.policies.registry import make_baseline
from cpa_gym_agents.tasks import make_env

INIT = PRETRAINED_DIR / "full-range"


@pytest.mark.slow
def test_distilling_moves_the_network_towards_the_teacher(tmp_path):
    out = tmp_path / "student"
    args = [
        "distill",
        "--init",
        str(INIT),
        "--out",
        str(out),
        "--teacher",
        "lqr",
        "--rounds",
        "1",
        "--episodes",
        "2",
        "--epochs",
        "30",
        "--speeds",
        "0.8",
        "--max-roll",
        "10",
        "--lr",
        "1e-3",
    ]
    assert main(args) == 0
    meta = json.loads((out / "meta.json").read_text())
    rec = meta["distilled"]
    assert rec["teacher"] == "lqr" and [r["round"] for r in rec["rounds"]] == [0, 1]
    assert sum(r["labels"] for r in rec["rounds"]) > 0
    # on fresh observations of the teacher's own rides, the student acts nearer to it
    env = make_env("CPABicycleFullRange-v1", {"init_roll": np.radians(10.0)})
    lqr, before, after = make_baseline("lqr", env), load_policy(INIT), load_policy(out)
    obs, labels = [], []
    o, _ = env.reset(seed=123, options={"target_speed": 0.8})
    for t in range(300):
        a = lqr.act(o[None], episode_start=np.array([t == 0]))[0]
        obs.append(o)
        labels.append(a)
        o, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    obs, labels = np.array(obs), np.array(labels)
    err_before = np.mean((before.act(obs) - labels) ** 2)
    err_after = np.mean((after.act(obs) - labels) ** 2)
    assert err_after < 0.5 * err_before, (err_before, err_after)


@pytest.mark.parametrize(
    "bad", [["--rounds", "-1"], ["--episodes", "0"], ["--beta", "2"], ["--lr", "0"]]
)
def test_bad_arguments_are_refused_naming_them(tmp_path, capsys, bad):
    with pytest.raises(SystemExit):
        main(["distill", "--init", str(INIT), "--out", str(tmp_path / "x"), *bad])
    assert bad[0] in capsys.readouterr().err


def test_an_init_without_a_safe_policy_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["distill", "--init", str(tmp_path), "--out", str(tmp_path / "x")])
    assert "policy.json" in capsys.readouterr().err


@pytest.mark.slow
def test_the_distilled_policy_beats_full_range_at_the_slow_end_on_test_only_seeds():
    """From +-20 deg at 0.56 m/s, on seeds no training, selection or docs table used."""
    from cpa_gym_agents.rollouts.episodes import evaluate

    rates = {}
    for name in ("distilled/full-range", "full-range"):
        res = evaluate(
            load_policy(PRETRAINED_DIR / name),
            100,
            seed=9800000,
            env_kwargs={"init_roll": np.radians(20.0)},
            speeds=[0.56],
            env_id="CPABicycleFullRange-v1",
        )
        rates[name] = np.mean([r["success"] for r in res])
    assert rates["distilled/full-range"] > rates["full-range"] + 0.1, rates
