"""Policies whose observation is not the plain 8 numbers: trained with ``observe_params=True``
(13 numbers a step) or with ``frame_stack`` k (their last k observations). Each loads with
``load_policy``, is evaluated on environments that give it what it was trained on, and acts
as it did in training."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor  # noqa: E402

from cpa_gym_agents.policies.loading import load_policy  # noqa: E402
from cpa_gym_agents.rollouts.episodes import evaluate, policy_env_kwargs  # noqa: E402
from cpa_gym_agents.selection.heldout import evaluate_heldout, load_heldout  # noqa: E402
from cpa_gym_agents.tasks import make_sb3_env, make_vec_env  # noqa: E402
from cpa_gym_agents.training.main import main as train_main  # noqa: E402
from cpa_gym_agents.training.train import parse_args  # noqa: E402

ENV = "CPABicycleFullRange-v0"
TINY_PPO = {"n_steps": 64, "batch_size": 64, "n_epochs": 1}
SHORT = {"param_spread": 0.2, "time_limit": 0.6}


def _train(out, env_kwargs, frame_stack=None, eval_episodes=0):
    hp = dict(TINY_PPO, **({} if frame_stack is None else {"frame_stack": frame_stack}))
    argv = [
        "--env",
        ENV,
        "--timesteps",
        "512",
        "--n-envs",
        "4",
        "--checkpoint-every",
        "256",
        "--eval-episodes",
        str(eval_episodes),
        "--no-progress",
        "--hyperparams",
        json.dumps(hp),
        "--env-kwargs",
        json.dumps(env_kwargs),
        "--out",
        str(out),
    ]
    assert train_main(argv) == 0
    return out


@pytest.fixture(scope="module")
def observing(tmp_path_factory):
    # The final evaluation table needs the observation keywords of such a run.
    return _train(
        tmp_path_factory.mktemp("obs") / "run", {**SHORT, "observe_params": True}, eval_episodes=4
    )


@pytest.fixture(scope="module")
def stacked(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("stack") / "run", SHORT, frame_stack=3)


def test_train_py_completes_for_a_policy_that_observes_the_bicycle(observing):
    report = json.loads((observing / "eval.json").read_text())
    assert report["policies"]["ppo"]["summary"]["overall"]["episodes"] == 4
    pol = load_policy(observing)
    assert (pol.obs_size, pol.frame_stack, pol.env_kwargs) == (13, 1, {"observe_params": True})


def test_an_observing_policy_gets_environments_that_show_it_the_bicycle(observing):
    pol = load_policy(observing)
    # evaluate() adds observe_params itself; naming it False is a conflict, said as such.
    rs = evaluate(pol, 2, 5, {"time_limit": 0.4}, env_id=ENV)
    assert len(rs) == 2 and all(np.isfinite(r["rms_roll_deg"]) for r in rs)
    assert policy_env_kwargs(pol, {"time_limit": 0.4}) == {
        "time_limit": 0.4,
        "observe_params": True,
    }
    with pytest.raises(ValueError, match="observe_params=True .* observe_params=False"):
        evaluate(pol, 1, 0, {"observe_params": False}, env_id=ENV)
    # The plain 8-number observation is refused with the reason, not a shape error deep in torch.
    obs, _ = make_vec_env(ENV, 2).reset(seed=0)
    with pytest.raises(ValueError, match="observes 13 numbers a step.*observe_params=True"):
        pol.act(obs)
    # The held-out evaluation builds each bicycle's env itself: it must pass the keyword too.
    out = evaluate_heldout({"obs": pol}, load_heldout()[:1], episodes=1, speeds=(0.55, 3.0))
    assert len(out["obs"]) == 2


def test_a_meta_json_that_contradicts_the_model_is_refused(observing, tmp_path):
    import shutil

    d = tmp_path / "run"
    shutil.copytree(observing, d)
    meta = json.loads((d / "meta.json").read_text())
    meta["env_kwargs"]["observe_params"] = False
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="observes 13 numbers a step, but its meta.json"):
        load_policy(d)
    # Without a meta.json the model's shape alone says what it observes.
    lone = tmp_path / "lone"
    lone.mkdir()
    for f in ("policy.json", "policy.npz", "normalize.npz"):
        shutil.copy(observing / f, lone / f)
    assert load_policy(lone).env_kwargs == {"observe_params": True}
    (lone / "policy.json").unlink()
    for f in ("model.zip", "vecnormalize.pkl"):  # the same for SB3's own files
        shutil.copy(observing / f, lone / f)
    assert load_policy(lone, trust_pickle=True).env_kwargs == {"observe_params": True}


def test_a_stacked_policy_sees_exactly_what_vecframestack_showed_it_in_training(stacked):
    pol, acting = load_policy(stacked), load_policy(stacked)
    assert (pol.obs_size, pol.frame_stack, pol.env_kwargs) == (8, 3, {})
    assert pol.model.observation_space.shape == (24,)
    # Training's chain (VecFrameStack over VecNormalize, the run's own statistics) beside the
    # policy's own history fed the raw observations of an identical env, over episodes that
    # end and reset (0.6 s each).
    vn = load_policy(stacked).vec_normalize
    vn.set_venv(VecMonitor(make_sb3_env(ENV, 4, 321, SHORT)))
    vn.training = False
    chain = VecFrameStack(vn, 3)
    twin = make_sb3_env(ENV, 4, 321, SHORT)
    want, raw = chain.reset(), twin.reset()
    pol.reset(4)
    acting.reset(4)
    start = np.ones(4, bool)
    rng = np.random.default_rng(3)
    resets = 0
    for _ in range(80):
        np.testing.assert_array_equal(
            pol.stacked(pol.normalize(raw.astype(np.float32)), start), want
        )
        np.testing.assert_array_equal(
            acting.act(raw, start),
            np.clip(acting.model.predict(want, deterministic=True)[0], -1, 1),
        )
        act = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        want, _, _, _ = chain.step(act)
        raw, _, start, _ = twin.step(act)
        resets += int(start.sum())
    assert resets >= 4  # the history was cleared at episode starts, not only at the first


def test_frame_stack_is_validated_and_kept_on_resume(stacked, capsys):
    for bad in (0, -2, 2.5, True, "4"):
        with pytest.raises(SystemExit):
            parse_args(
                [
                    "--env",
                    ENV,
                    "--hyperparams",
                    json.dumps({"frame_stack": bad}),
                    "--out",
                    "/nonexistent/x",
                ]
            )
        assert "frame_stack must be a positive int" in capsys.readouterr().err
    plan = parse_args(["--resume", str(stacked), "--timesteps", "1024", "--no-progress"])
    assert plan.frame_stack == 3


def test_the_evaluate_cli_rides_an_observing_policy_and_names_a_conflict(observing, capsys):
    from cpa_gym_agents.evaluation.evaluate import main as evaluate_main

    assert (
        evaluate_main(
            [
                "--policy",
                str(observing),
                "--env",
                ENV,
                "--episodes",
                "2",
                "--env-kwargs",
                '{"time_limit": 0.4}',
                "--no-progress",
            ]
        )
        == 0
    )
    assert "ppo" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        evaluate_main(
            [
                "--policy",
                str(observing),
                "--env",
                ENV,
                "--episodes",
                "1",
                "--env-kwargs",
                '{"observe_params": false}',
                "--no-progress",
            ]
        )
    assert "needs the env keyword observe_params=True" in capsys.readouterr().err
