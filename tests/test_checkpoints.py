"""``cpa_gym_agents.selection.checkpoints``: the best late checkpoint of a run on a check set of
bicycles."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from cpa_gym_agents import rundir
from cpa_gym_agents.policies.loading import load_policy
from cpa_gym_agents.selection.checkpoints import candidates, check_checkpoints, main, rank_key
from cpa_gym_agents.selection.heldout import draw_heldout, evaluate_heldout, save_heldout
from cpa_gym_agents.training.train import parse_args, train

TINY_PPO = json.dumps({"n_steps": 64, "batch_size": 64, "n_epochs": 1})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 1024-step run of the full-range task with checkpoints every 256 steps."""
    out = tmp_path_factory.mktemp("ckpt") / "run"
    train(
        parse_args(
            [
                "--env",
                "CPABicycleFullRange-v1",
                "--timesteps",
                "1024",
                "--n-envs",
                "4",
                "--checkpoint-every",
                "256",
                "--eval-episodes",
                "0",
                "--solve-every",
                "0",
                "--no-progress",
                "--hyperparams",
                TINY_PPO,
                "--out",
                str(out),
            ]
        )
    )
    return out


def _fake_run(d, steps, total):
    (d / rundir.CHECKPOINTS).mkdir(parents=True)
    for s in steps:
        rundir.checkpoint_model(d, s).write_bytes(b"")
    (d / rundir.MODEL).write_bytes(b"")
    (d / rundir.META).write_text(json.dumps({"timesteps": total}))
    return d


def test_candidates_are_the_nearest_checkpoints_and_the_end(tmp_path):
    d = _fake_run(tmp_path / "r", [100, 200, 300, 400, 500, 600, 700, 800, 900], 1000)
    got = candidates(d, (0.5, 0.62, 0.9))
    assert list(got) == [500, 600, 900, 1000]
    assert got[1000] == d / rundir.MODEL and got[600] == rundir.checkpoint_model(d, 600)
    # two fractions nearest the same checkpoint give it once
    assert list(candidates(d, (0.5, 0.52))) == [500, 1000]


def test_candidates_say_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="finished run"):
        candidates(tmp_path)
    d = _fake_run(tmp_path / "r", [], 1000)
    with pytest.raises(FileNotFoundError, match="no checkpoints"):
        candidates(d)
    d = _fake_run(tmp_path / "s", [500], 1000)
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        candidates(d, (1.0,))
    (d / rundir.META).write_text("{}")
    with pytest.raises(ValueError, match="timesteps"):
        candidates(d)


def _results(rates: dict) -> list[dict]:
    """Episodes with the given balanced fraction per grid speed (10 each)."""
    return [
        {"grid_speed": v, "success": i < round(10 * p), "survived": True}
        for v, p in rates.items()
        for i in range(10)
    ]


def test_rank_is_the_worst_grid_speed_then_the_overall_rate_then_the_later():
    a = rank_key(_results({0.55: 0.9, 0.8: 1.0}), 100)
    b = rank_key(_results({0.55: 1.0, 0.8: 0.8}), 200)
    c = rank_key(_results({0.55: 0.8, 0.8: 0.9}), 300)
    assert a[:2] == pytest.approx((0.9, 0.95)) and b[:2] == pytest.approx((0.8, 0.9))
    assert max([a, b, c])[2] == 100  # the worst speed decides first
    assert max([b, c])[2] == 200  # then the overall rate
    d = rank_key(_results({0.55: 0.9, 0.8: 1.0}), 400)
    assert max([a, d])[2] == 400  # then the later checkpoint
    with pytest.raises(ValueError, match="no episodes"):
        rank_key([], 1)


@pytest.mark.slow
def test_the_kept_candidate_is_the_best_and_exports_to_the_same_actions(run, tmp_path, capsys):
    bikes = draw_heldout(2, seed=777)
    result = check_checkpoints(run, bikes, episodes=1, fractions=(0.25, 0.5))
    assert list(result["candidates"]) == [256, 512, 1024]
    keys = {s: k for s, (k, _) in result["candidates"].items()}
    assert result["kept"] == max(keys, key=keys.get)
    # the rates are those of the candidate ridden on its own, model file by model file
    for s, m in candidates(run, (0.25, 0.5)).items():
        alone = evaluate_heldout({"p": load_policy(m, trust_pickle=True)}, bikes, 1, 5_000_000)["p"]
        assert keys[s] == rank_key(alone, s)
    save_heldout(tmp_path / "check.json", bikes, 777)
    dest = tmp_path / "kept"
    assert (
        main(
            [
                str(run),
                "--trust-pickle",
                "--bicycles",
                str(tmp_path / "check.json"),
                "--episodes",
                "1",
                "--fractions",
                "0.25",
                "0.5",
                "--no-progress",
                "--export",
                str(dest),
                "--json",
                str(tmp_path / "c.json"),
            ]
        )
        == 0
    )
    assert f"kept: {result['model']}" in capsys.readouterr().out
    assert json.loads((tmp_path / "c.json").read_text())["kept"] == result["kept"]
    obs = np.random.default_rng(0).normal(size=(20, load_policy(dest).obs_size))
    sb3 = load_policy(result["model"], trust_pickle=True)
    np.testing.assert_allclose(load_policy(dest).act(obs), sb3.act(obs), atol=1e-6)


class _Payload:
    def __reduce__(self):
        import pathlib

        return (pathlib.Path.write_text, (pathlib.Path(self.target), "ran"))


def test_without_trust_pickle_nothing_is_loaded(tmp_path, capsys):
    d = _fake_run(tmp_path / "r", [500], 1000)
    p = _Payload()
    p.target = str(tmp_path / "pwned")
    rundir.checkpoint_model(d, 500).write_bytes(pickle.dumps(p))
    rundir.checkpoint_stats(d, 500).write_bytes(pickle.dumps(p))
    with pytest.raises(SystemExit) as e:
        main([str(d)])
    assert e.value.code == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not (tmp_path / "pwned").exists()
    with pytest.raises(SystemExit):
        main([str(d), "--trust-pickle", "--bicycles", str(tmp_path / "none.json")])
    assert "python -m cpa_gym_agents heldout --draw" in capsys.readouterr().err
