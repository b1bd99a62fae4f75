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


def test_lean_starts_are_a_lean_alone_within_alpha_star(tmp_path):
    from cpa_gym_agents.tasks import task_info
    from cpa_gym_agents.training.distill import LeanStarts, ride_and_label

    report = PRETRAINED_DIR.parents[1] / "docs" / "data" / "recoverable_3s.json"
    rec = json.loads(report.read_text())
    leans = LeanStarts.from_report(report, share=1.0, seconds=0.5, dt=0.02)
    assert leans.steps == 25
    env = make_env("CPABicycleFullRange-v1", {"init_roll": np.radians(20.0)})
    rim = task_info(env).rim
    rng = np.random.default_rng(0)
    for v, (lo, _) in zip(rec["speeds"], rec["bracket_deg"], strict=True):
        opts = [leans.options(v, rim, rng) for _ in range(200)]
        alphas = np.degrees([o["alpha"] for o in opts])
        assert np.all(np.abs(alphas) <= lo) and np.abs(alphas).max() > 0.9 * lo
        assert (alphas > 0).any() and (alphas < 0).any()
        assert all(o["psi"] == o["alpha_dot"] == o["psi_dot"] == 0.0 for o in opts)
        assert all(o["chi_dot"] == pytest.approx(v / rim) and o["target_speed"] == v for o in opts)
    # ridden: every episode starts from such a state and lasts the lean's steps
    lqr = make_baseline("lqr", env)
    obs, act, _ = ride_and_label(env, None, lqr, 3, 5, [2.45], 1.0, rng, leans)
    assert obs.shape == (75, 9) and act.shape == (75, 2)
    first = obs[::25]
    assert np.all(first[:, 1:4] == 0.0) and np.all(np.abs(first[:, 0]) <= np.radians(44.5))


def test_turns_start_within_3_deg_with_the_heading_45_deg_away():
    from cpa_gym_agents.training.distill import ride_and_label, turn_options

    rng = np.random.default_rng(1)
    opts = [turn_options({"target_speed": 0.8}, rng) for _ in range(200)]
    alphas = np.degrees([o["alpha"] for o in opts])
    assert np.all(np.abs(alphas) <= 3.0) and np.abs(alphas).max() > 2.7
    assert sorted({round(np.degrees(o["target_heading"]), 9) for o in opts}) == [-45.0, 45.0]
    assert all(o["target_speed"] == 0.8 for o in opts)
    # ridden with every episode a turn: the first observed heading error is 45 deg (the
    # observation's last column, bounded at pi), the roll within 3 deg
    env = make_env("CPABicycleFullRange-v1", {"init_roll": np.radians(20.0)})
    lqr = make_baseline("lqr", env)
    obs, _, _ = ride_and_label(env, None, lqr, 2, 5, [0.8], 1.0, rng, turn_share=1.0)
    assert obs.shape == (1000, 9)
    first = obs[::500]
    np.testing.assert_allclose(np.abs(first[:, 8]), np.radians(45.0), atol=1e-6)
    assert np.all(np.abs(first[:, 0]) <= np.radians(3.0))


def test_clip_env_kwargs_and_labels_are_written(tmp_path):
    out = tmp_path / "student"
    turns = {"heading_command": "random", "heading_interval": 1.0, "heading_range": 0.5}
    args = ["distill", "--init", str(INIT), "--out", str(out), "--teacher", "lqr"]
    args += ["--rounds", "1", "--episodes", "1", "--epochs", "1", "--speeds", "1.2"]
    assert main([*args, "--clip-obs", "20", "--env-kwargs", json.dumps(turns)]) == 0
    norm = np.load(out / "normalize.npz")
    init = np.load(INIT / "normalize.npz")
    assert float(norm["clip_obs"]) == 20.0 and float(init["clip_obs"]) == 10.0
    for k in ("obs_mean", "obs_var"):
        np.testing.assert_array_equal(norm[k], init[k])
    assert load_policy(out).vec_normalize.clip_obs == 20.0
    labels = np.load(out / "labels.npz")
    rec = json.loads((out / "meta.json").read_text())["distilled"]
    assert np.bincount(labels["round"]).tolist() == [r["labels"] for r in rec["rounds"]]
    # the episodes had heading commands: the observed heading error jumps within them
    jumps = np.abs(np.diff(labels["observations"][: rec["rounds"][0]["labels"], 8]))
    assert jumps.max() > 0.1
    # the first label is the teacher's action at the first observation (the LQR has memory)
    lqr = make_baseline("lqr", make_env("CPABicycleFullRange-v1", turns))
    first = lqr.act(labels["observations"][:1], episode_start=np.array([True]))
    np.testing.assert_allclose(labels["actions"][:1], first, atol=1e-6)


@pytest.mark.parametrize(
    "bad, message",
    [
        (["--leans", "docs/data/recoverable_3s.json"], "--leans needs --speeds"),
        (["--clip-obs", "0"], "--clip-obs"),
        (["--lean-share", "1.5"], "--lean-share"),
        (["--turn-share", "-0.1"], "--turn-share"),
        (["--teacher", "lqr", "--teacher-kwargs", '{"nope": 1}'], "--teacher-kwargs"),
        (["--teacher", str(INIT), "--teacher-kwargs", '{"a": 1}'], "only a baseline"),
        (["--turn-share", "0.5", "--env", "CPABicycle-v0"], "--turn-share"),
        (["--env-kwargs", '{"init_roll": 0.1}'], "--max-roll"),
        (["--env-kwargs", '{"heading_command": "x"}'], "heading_command"),
    ],
)
def test_bad_distill_options_are_refused(tmp_path, capsys, bad, message):
    with pytest.raises(SystemExit):
        main(["distill", "--init", str(INIT), "--out", str(tmp_path / "x"), *bad])
    assert message in capsys.readouterr().err
