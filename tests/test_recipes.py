"""Recipes judged by their time to solve: the targets as one check (cpa_gym_agents.training.solved),
recipes over seeds (cpa_gym_agents.selection.seeds) and the Optuna search
(cpa_gym_agents.selection.search), end to end on tiny budgets."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.selection.search import main as search_main  # noqa: E402
from cpa_gym_agents.selection.seeds import iqm_interval, load_config  # noqa: E402
from cpa_gym_agents.selection.seeds import main as seeds_main
from cpa_gym_agents.training.solved import LQR_HIGH, meets_targets  # noqa: E402

TINY = """
name: tiny
env: CPABicycleFullRange-v1
train_env_kwargs: {time_limit: 1.0}
timesteps: 2048
check: {every: 1024, episodes: 1, turn_deg: 45}
confirm: {episodes: 1}
recipes:
  small: {n_envs: 4, hyperparams: {n_steps: 256, batch_size: 256, n_epochs: 1,
                                   policy_kwargs: {net_arch: [16, 16]}}}
"""


def test_targets_from_3_degrees_and_against_the_lqr_from_20():
    ok, why = meets_targets([1.0, 1.0], [0.5, 1.0], [0.3, 1.0])
    assert ok and why == []
    ok, why = meets_targets([1.0, 0.98], [0.5, 1.0], [0.3, 1.0])  # 98 % < 99 %
    assert not ok and "speed 1: 98%" in why[0]
    ok, why = meets_targets([1.0, 1.0], [0.3, 1.0], [0.3, 1.0])  # level where LQR < 90 %
    assert not ok and "speed 0" in why[0] and 0.3 < LQR_HIGH
    assert meets_targets([1.0], [0.95], [0.95])[0]  # level where LQR >= 90 %
    assert not meets_targets([1.0], [0.9], [0.95])[0]


def test_the_turning_target_counts_from_0_8_m_s_in_both_directions():
    speeds = (0.56, 0.8, 3.88)
    good = [1.0, 1.0, 1.0]
    base = ([1.0] * 3, [1.0] * 3, [1.0] * 3)
    assert meets_targets(*base, turns={45.0: [0.0, 0.95, 1.0], -45.0: good}, speeds=speeds)[0]
    ok, why = meets_targets(*base, turns={45.0: good, -45.0: [1.0, 1.0, 0.94]}, speeds=speeds)
    assert not ok and why == ["speed 2: 94% < 95% turning -45 deg"]
    assert not meets_targets(*base, turns={45.0: [1.0, 0.9, 1.0]}, speeds=speeds)[0]


@pytest.mark.parametrize(
    "path",
    sorted((Path(__file__).resolve().parents[1] / "agents" / "configs" / "recipes").glob("*.yaml")),
)
def test_every_shipped_recipe_names_its_learning_rate_and_network(path):
    """Keys a recipe leaves out come from ppo.yaml's block, which changes with the shipped
    recipe: these two would change what a documented recipe means."""
    for name, r in load_config(path)["recipes"].items():
        hp = r.get("hyperparams", {})
        assert "learning_rate" in hp and "net_arch" in hp.get("policy_kwargs", {}), (path, name)


def test_a_fine_tuning_recipe_starts_from_its_policy():
    from cpa_gym_agents.selection.seeds import _train_argv

    argv = _train_argv(
        {"env": "CPABicycleFullRange-v1", "timesteps": 10, "train_env_kwargs": {}},
        {"init_from": "agents/pretrained/full-range"},
        3,
        "out",
    )
    assert argv[argv.index("--init-from") + 1] == "agents/pretrained/full-range"


def test_iqm_is_the_interquartile_mean_with_a_bootstrap_interval():
    x = [1.0, 2.0, 3.0, 4.0, 100.0, 5.0, 6.0, 7.0]
    m, lo, hi = iqm_interval(x)
    assert m == pytest.approx(np.mean(sorted(x)[2:6]))  # the middle half
    assert lo <= m <= hi and hi < 100
    assert iqm_interval([7.0, 7.0]) == (7.0, 7.0, 7.0)


def _check_seeds_runs(cfg, tmp_path, capsys):
    """``seeds`` on the tiny recipe: two seeds, neither solved, each with its checks."""
    out = tmp_path / "seeds"
    assert (
        seeds_main(
            [
                str(cfg),
                "--seeds",
                "2",
                "--jobs",
                "1",
                "--out",
                str(out),
                "--json",
                str(tmp_path / "r.json"),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "recipe small" in text and "IQM env steps" in text and "95 % CI" in text
    assert "min turn" in text
    res = json.loads((tmp_path / "r.json").read_text())
    assert sorted(r["seed"] for r in res) == [0, 1]
    for r in res:  # 2048 steps cannot solve the task: both say so
        assert not r["solved"] and r["steps"] == r["timesteps"] >= 2048
        solve = json.loads((out / f"small-seed{r['seed']}" / "solve.json").read_text())
        assert [h["steps"] for h in solve["history"]] == [1024, 2048]
        assert (out / f"small-seed{r['seed']}" / "solve_best" / "model.zip").is_file()
    assert "solved 0/2 seeds" in text


def _check_search_runs(cfg, tmp_path, capsys):
    """``search`` on the tiny recipe: two trials, the enqueued reference first."""
    ref = {
        "n_envs": 16,
        "n_steps": 64,
        "minibatches": 1,
        "width": 64,
        "learning_rate": 3e-4,
        "lr_schedule": "linear",
        "torch_threads": 1,
        "n_epochs": 3,
        "gamma": 0.99,
    }
    assert (
        search_main(
            [
                str(cfg),
                "--trials",
                "2",
                "--jobs",
                "1",
                "--study",
                str(tmp_path / "s.db"),
                "--out",
                str(tmp_path / "search"),
                "--enqueue",
                json.dumps(ref),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "steps (objective)" in text and "train s (objective)" in text
    import optuna

    trials = optuna.load_study(study_name="tiny", storage=f"sqlite:///{tmp_path / 's.db'}").trials
    assert len(trials) == 2 and trials[0].params == ref  # the reference ran first
    assert trials[0].user_attrs["recipe"]["hyperparams"]["learning_rate"] == "lin_3.000e-04"


@pytest.mark.slow
def test_seeds_and_search_run_end_to_end(tmp_path, capsys):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(TINY)
    assert load_config(cfg)["recipes"]["small"]["n_envs"] == 4
    _check_seeds_runs(cfg, tmp_path, capsys)
    _check_search_runs(cfg, tmp_path, capsys)
