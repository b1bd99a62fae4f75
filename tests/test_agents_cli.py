"""Command lines: every bad value is one argparse error line naming its flag (exit 2, no
traceback), validated before anything is written; an existing run is never overwritten
silently; a run too short to learn says so."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("stable_baselines3")

from cpa_gym_agents import rundir  # noqa: E402
from cpa_gym_agents.evaluation.evaluate import main as evaluate_main  # noqa: E402
from cpa_gym_agents.selection.seeds import _train_argv, load_config  # noqa: E402
from cpa_gym_agents.training.main import main as train_main  # noqa: E402
from cpa_gym_agents.training.solved import CHECK_SEED  # noqa: E402
from cpa_gym_agents.training.train import parse_args

ROOT = Path(__file__).resolve().parents[1]
TINY_PPO = json.dumps({"n_steps": 64, "batch_size": 64, "n_epochs": 1})


def _usage_error(main, argv, capsys, flag):
    """Run ``main(argv)``: exit status 2 and a last stderr line naming ``flag``."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert " error: " in last and flag in last.split(" error: ", 1)[1], err
    return last


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--policy", "lqr", "--speeds", "-1"], "--speeds"),
        (["--policy", "lqr", "--speeds", "2.5", "1e9"], "--speeds"),
        (["--policy", "lqr", "--env-kwargs", '{"foo": 1}'], "--env-kwargs"),
        (["--policy", "lqr", "--env-kwargs", '{"dt": -1}'], "--env-kwargs"),
        (["--policy", "lqr", "--env-kwargs", "{bad json"], "--env-kwargs"),
        (["--policy", "lqr", "--env-kwargs", "[1, 2]"], "--env-kwargs"),
        (["--policy", "README.md"], "--policy"),
        (["--policy", "no/such/run"], "--policy"),
        (["--policy", "lqr", "--env", "NoSuchTask-v0"], "--env"),
        (["--policy", "lqr", "--episodes", "0"], "--episodes"),
        (["--policy", "lqr", "--max-roll", "45"], "--max-roll"),
        (["--policy", "lqr", "--max-roll", "-3"], "--max-roll"),
        (["--atlas", "x.png", "--rolls", "40"], "--rolls"),
        (["--compare", "no_such_report.json"], "--compare"),
        (["--episodes", "3"], "--policy"),
    ],
)
def test_evaluate_cli_rejects_bad_values_in_one_line(argv, flag, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    last = _usage_error(evaluate_main, argv, capsys, flag)
    if argv[1] == "README.md":
        assert "README.zip" not in last and "not an SB3 model file" in last


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--env-kwargs", '{"dt": -1}'], "--env-kwargs"),
        (["--env-kwargs", '{"foo": 1}'], "--env-kwargs"),
        (["--env-kwargs", "not json"], "--env-kwargs"),
        (["--env", "NoSuchTask-v0"], "--env"),
        (["--algo", "dqn"], "--algo"),
        (["--timesteps", "0"], "--timesteps"),
        (["--n-envs", "0"], "--n-envs"),
        (["--checkpoint-every", "0"], "--checkpoint-every"),
        (["--eval-episodes", "-1"], "--eval-episodes"),
        (["--hyperparams", '{"no_such_key": 1}'], "--hyperparams"),
        (["--hyperparams", '{"noise_type": "pink"}'], "--hyperparams"),
        (["--resume", "no/such/checkpoint.zip"], "--resume"),
        (["--solve-every", "-1"], "--solve-every"),
        (["--solve-episodes", "0"], "--solve-episodes"),
        (["--env", "CPABicycle-v1", "--solve-every", "1000"], "--solve-every"),  # no grid there
    ],
)
def test_train_cli_rejects_bad_values_before_writing_anything(argv, flag, capsys, tmp_path):
    out = tmp_path / "run"
    _usage_error(train_main, argv + ["--out", str(out), "--no-progress"], capsys, flag)
    assert not out.exists()


def test_bad_values_from_a_real_shell_are_one_line_too(tmp_path):
    for cmd, flag in (
        (
            [
                sys.executable,
                "-m",
                "cpa_gym_agents",
                "evaluate",
                "--policy",
                "lqr",
                "--speeds",
                "-1",
            ],
            "--speeds",
        ),
        (
            [
                sys.executable,
                "train.py",
                "--env-kwargs",
                '{"dt": -1}',
                "--out",
                str(tmp_path / "r"),
            ],
            "--env-kwargs",
        ),
    ):
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr
        assert flag in r.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "r").exists()


def _earlier_run(out: Path) -> None:
    (out / "checkpoints").mkdir(parents=True)
    for name in ("model.zip", "vecnormalize.pkl", "eval.json"):
        (out / name).write_text("an earlier run")
    (out / "meta.json").write_text('{"algo": "sac"}')
    rundir.checkpoint_model(out, 100).write_text("old")
    rundir.checkpoint_stats(out, 100).write_text("old")
    (out / "notes.txt").write_text("the user's")


def test_an_existing_run_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    _earlier_run(out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    _usage_error(train_main, ["--out", str(out), "--no-progress"], capsys, "--out")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before

    assert (
        train_main(
            [
                "--out",
                str(out),
                "--overwrite",
                "--timesteps",
                "256",
                "--n-envs",
                "4",
                "--hyperparams",
                TINY_PPO,
                "--eval-episodes",
                "0",
                "--no-progress",
            ]
        )
        == 0
    )
    assert (out / "notes.txt").read_text() == "the user's"  # not ours: kept
    assert not (out / "eval.json").exists()  # the earlier run's: gone
    assert not rundir.checkpoint_model(out, 100).exists()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["algo"] == "ppo" and meta["status"] == "done" and meta["timesteps"] >= 256
    assert (out / "model.zip").read_bytes()[:2] == b"PK"


def test_resume_continues_its_own_run_without_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    common = [
        "--n-envs",
        "4",
        "--hyperparams",
        TINY_PPO,
        "--eval-episodes",
        "0",
        "--checkpoint-every",
        "256",
        "--no-progress",
    ]
    assert train_main(["--out", str(out), "--timesteps", "512", *common]) == 0
    plan = parse_args(["--resume", str(out), "--timesteps", "768", *common])
    assert plan.out == out and plan.resume == rundir.checkpoint_model(out, 512)
    assert plan.algo == "ppo" and plan.env_id == "CPABicycleFullRange-v1"  # the main job
    # Into another run's folder it needs --overwrite, which may not delete its own source.
    other = tmp_path / "other"
    _earlier_run(other)
    _usage_error(train_main, ["--resume", str(out), "--out", str(other), *common], capsys, "--out")
    _usage_error(train_main, ["--resume", str(out), "--overwrite", *common], capsys, "--overwrite")
    _usage_error(train_main, ["--resume", str(out), "--algo", "sac", *common], capsys, "--algo")


def test_too_few_timesteps_for_an_off_policy_update_warns(tmp_path, capsys):
    plan = parse_args(["--algo", "sac", "--timesteps", "5000", "--out", str(tmp_path / "s")])
    assert len(plan.warnings) == 1 and "learning_starts (5000)" in plan.warnings[0]
    assert not parse_args(
        ["--algo", "sac", "--timesteps", "5001", "--out", str(tmp_path / "s")]
    ).warnings
    assert not parse_args(["--timesteps", "64", "--out", str(tmp_path / "p")]).warnings  # PPO
    assert (
        train_main(
            [
                "--algo",
                "sac",
                "--timesteps",
                "64",
                "--n-envs",
                "4",
                "--eval-episodes",
                "0",
                "--no-progress",
                "--out",
                str(tmp_path / "s"),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "warning: --timesteps 64 does not exceed SAC's learning_starts (5000)" in err


def test_a_target_speed_outside_the_task_range_warns_with_the_range(capsys):
    from cpa_gym_agents.evaluation.evaluate import main as evaluate_main

    assert (
        evaluate_main(
            [
                "--policy",
                "passive",
                "--env",
                "CPABicycleFullRange-v1",
                "--speeds",
                "0.1",
                "--episodes",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "--speeds 0.1 m/s lies outside CPABicycleFullRange-v1's target range" in err
    assert "[0.551, 3.876]" in err
    assert (
        evaluate_main(
            [
                "--policy",
                "passive",
                "--env",
                "CPABicycleFullRange-v1",
                "--speeds",
                "0.56",
                "--episodes",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "warning" not in capsys.readouterr().err


def test_the_agents_import_from_outside_the_repository(tmp_path):
    code = (
        "import cpa_gym_agents as a, numpy as np; p = a.load_policy(a.PRETRAINED_DIR / "
        "'ppo'); act, _ = p.predict(np.zeros(p.obs_size, np.float32)); print(act.shape)"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0 and r.stdout.strip() == "(2,)", r.stderr


def _assert_the_main_job_is_the_searched_recipe(tmp_path):
    """The plan of ``python train.py`` with no flags is the recipe's, checked every 100k steps
    (on the full-range task only)."""
    plan = parse_args(["--out", str(tmp_path / "main")])
    assert plan.env_id == "CPABicycleFullRange-v1" and plan.algo == "ppo"
    assert plan.solve_every == 100_000 and plan.solve_episodes == 20
    cfg = load_config(ROOT / "agents/configs/recipes/full_range.yaml")
    recipe = parse_args(_train_argv(cfg, cfg["recipes"]["fast-lin-mirror"], 0, tmp_path / "r"))
    assert recipe.solve_every == 0  # cpa_gym_agents.selection.seeds adds its own check
    for field in (
        "n_envs",
        "total_timesteps",
        "env_kwargs",
        "algo_kwargs",
        "normalize",
        "seed",
        "policy",
    ):
        assert getattr(plan, field) == getattr(recipe, field), field
    assert cfg["check"] == {"every": plan.solve_every, "episodes": plan.solve_episodes}
    assert (
        yaml.safe_load((ROOT / "agents/configs/ppo.yaml").read_text())["CPABicycleFullRange-v1"][
            "n_envs"
        ]
        == 64
    )
    assert plan.policy == "MirrorMlpPolicy"
    for other in ("CPABicycle-v1", "CPABicycleFullRange-v0"):  # checks on request only
        assert not parse_args(["--env", other, "--out", str(tmp_path / "v")]).solve_every


def test_the_main_job_trains_the_searched_recipe_and_checks_the_targets(tmp_path, capsys):
    """``python train.py`` with no flags: the full-range task, recipe fast-lin-mirror of
    agents/configs/recipes/full_range.yaml (a symmetric policy), checked against the targets every
    100k steps with the seeds cpa_gym_agents.selection.seeds checks on (so seed S stops where the
    report's seed S did)."""
    _assert_the_main_job_is_the_searched_recipe(tmp_path)

    # A tiny budget: two checks, neither passed. The run says so, names the cells, records
    # every check with the seeds it used, and still writes, evaluates and exports.
    out = tmp_path / "tiny"
    capsys.readouterr()
    assert (
        train_main(
            [
                "--out",
                str(out),
                "--timesteps",
                "2048",
                "--solve-every",
                "1024",
                "--solve-episodes",
                "1",
                "--eval-episodes",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    cap = capsys.readouterr()
    assert "rounded up to whole rollouts of 1,024 = 64 envs x 16 steps" in cap.out
    assert "checking the targets every 1,024 env steps" in cap.out
    assert "no check passed within 2,048 steps" in cap.err and "from +-3 deg" in cap.err
    solve = json.loads((out / "solve.json").read_text())
    assert [h["steps"] for h in solve["history"]] == [1024, 2048]
    assert solve["seed"] == CHECK_SEED and solve["solved_at"] is None
    assert json.loads((out / "meta.json").read_text())["solved_at"] is None
    assert (out / "solve_best" / "model.zip").is_file() and (out / "policy.npz").is_file()
    assert "evaluate it:" in cap.out


def test_training_stops_at_the_first_check_passed(tmp_path, capsys, monkeypatch):
    """The stop itself, with a check that passes from its second call on."""
    import cpa_gym_agents.training.solved as solve

    calls = []

    def fake_call(self, policy):
        calls.append(1)
        ok = len(calls) >= 2
        return dict(solved=ok, why=[] if ok else ["speed 0: 0% < 99% from +-3 deg"])

    monkeypatch.setattr(solve.SolveCheck, "__post_init__", lambda self: None)
    monkeypatch.setattr(solve.SolveCheck, "__call__", fake_call)
    out = tmp_path / "run"
    assert (
        train_main(
            [
                "--out",
                str(out),
                "--timesteps",
                "8192",
                "--solve-every",
                "1024",
                "--eval-episodes",
                "0",
                "--no-progress",
            ]
        )
        == 0
    )
    meta = json.loads((out / "meta.json").read_text())
    assert meta["timesteps"] == 2048 and meta["solved_at"]["steps"] == 2048
    assert "passed the targets' check at 2,048 env steps" in capsys.readouterr().out


def test_a_resumed_run_keeps_its_earlier_checks(tmp_path, monkeypatch):
    """``--resume`` of a run with checks, into its own directory, from its checkpoint at
    2,048 steps: ``solve.json`` keeps the checks up to there and adds the new ones."""
    import cpa_gym_agents.training.solved as solve

    monkeypatch.setattr(solve.SolveCheck, "__post_init__", lambda self: None)
    monkeypatch.setattr(
        solve.SolveCheck,
        "__call__",
        lambda self, policy: dict(solved=False, why=["speed 0: 0% < 99% from +-3 deg"]),
    )
    out = tmp_path / "run"
    base = [
        "--out",
        str(out),
        "--solve-every",
        "1024",
        "--checkpoint-every",
        "2048",
        "--eval-episodes",
        "0",
        "--no-progress",
    ]
    assert train_main(base + ["--timesteps", "3072"]) == 0

    def steps():
        return [h["steps"] for h in json.loads((out / "solve.json").read_text())["history"]]

    assert steps() == [1024, 2048, 3072]
    assert train_main(base + ["--timesteps", "4096", "--resume", str(out)]) == 0
    assert steps() == [1024, 2048, 3072, 4096]


def test_train_py_says_what_it_does_before_loading_the_model():
    """The first line of ``python train.py`` is printed before numba, torch or the model is
    imported (they take seconds, and the first run compiles for minutes)."""
    code = (
        "import sys; from cpa_gym_agents.training.main import _announce; _announce([]); "
        "print(sorted(m for m in ('numba', 'torch', 'cpa_gym', 'stable_baselines3') "
        "if m in sys.modules))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert r.returncode == 0, r.stderr
    first, loaded = r.stdout.splitlines()
    assert "training on CPABicycleFullRange-v1" in first and "compiles" in first
    assert loaded == "[]"
