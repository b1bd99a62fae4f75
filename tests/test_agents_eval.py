"""Evaluation: "balanced" means upright, survival is its own number, the batched
vector-env evaluation equals single envs bit for bit, reports and the atlas."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.evaluation.atlas import ATLAS_SPEEDS  # noqa: E402
from cpa_gym_agents.evaluation.evaluate import main as evaluate_main
from cpa_gym_agents.policies.baselines import LQRPolicy, PassivePolicy  # noqa: E402
from cpa_gym_agents.policies.loading import load_policy  # noqa: E402
from cpa_gym_agents.rollouts.episodes import evaluate  # noqa: E402
from cpa_gym_agents.rollouts.metrics import BALANCE_MAX_RMS_ROLL_DEG, episode_result, summarize  # noqa: E402
from cpa_gym_agents.tasks import make_env, task_info  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained" / "v0" / "ppo"  # a CPABicycle-v0 policy
FRESH_SEED = 7_000_000


@pytest.fixture(scope="module")
def task():
    return task_info(make_env())


def _single_env_reference(policy, jobs, env_kwargs=None):
    """What evaluation did before it was batched: one gymnasium.make env per episode, stepped
    in a Python loop, one batched policy call per step over all rows (finished rows keep
    their last observation), the policy network on one torch thread as in ``evaluate``
    (the thread count changes the last bits of a matrix product)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _reference_loop(policy, jobs, env_kwargs)
    finally:
        torch.set_num_threads(threads)


def _reference_loop(policy, jobs, env_kwargs):
    envs = [make_env("CPABicycle-v0", env_kwargs) for _ in jobs]
    first = [
        e.reset(seed=s, options=None if v is None else {"target_speed": v})
        for e, (s, v) in zip(envs, jobs, strict=False)
    ]
    obs = np.stack([o for o, _ in first])
    n, task = len(jobs), task_info(envs[0])
    rec = [dict(roll=[], speed=[], act=[], heading=[], demand=[], reason=None) for _ in jobs]
    alive = np.ones(n, bool)
    policy.reset(n)
    t = 0
    while alive.any():
        act = policy.act(obs, episode_start=np.full(n, t == 0))
        for i in np.flatnonzero(alive):
            o, _, term, trunc, info = envs[i].step(act[i])
            obs[i] = o
            rec[i]["roll"].append(info["state"][4])
            rec[i]["speed"].append(info["speed"])
            rec[i]["act"].append(act[i])
            rec[i]["demand"].append(info["friction_demand"])
            # -v0: judged against the heading at reset, wrapped to (-pi, pi]
            d = info["heading"] - first[i][1]["heading"]
            rec[i]["heading"].append(
                math.remainder(d, 2 * math.pi)
                if abs(math.remainder(d, 2 * math.pi)) < math.pi
                else math.pi
            )
            if term or trunc:
                rec[i]["reason"], alive[i] = info["reason"], False
        t += 1
    return [
        episode_result(
            s,
            info["target_speed"],
            r["roll"],
            r["speed"],
            r["act"],
            r["reason"],
            task,
            r["heading"],
            r["demand"],
        )
        for (s, _), (_, info), r in zip(jobs, first, rec, strict=False)
    ]


@pytest.mark.parametrize("which", ["lqr", "ppo", "passive"])
def test_vector_evaluation_equals_single_envs_bit_for_bit(which, task):
    env = make_env()
    policy = {
        "lqr": lambda: LQRPolicy.from_env(env),
        "passive": PassivePolicy,
        "ppo": lambda: load_policy(PRETRAINED),
    }[which]()
    speeds = [0.8, 0.6 * task.weave_speed, 0.93 * task.weave_speed]
    got = evaluate(policy, 3, 4321, {"init_roll": math.radians(10)}, speeds)
    jobs = [(4321 + k + i * 3, v) for i, v in enumerate(speeds) for k in range(3)]
    assert [r["seed"] for r in got] == [s for s, _ in jobs]  # episode k keeps seed + k
    ref = _single_env_reference(policy, jobs, {"init_roll": math.radians(10)})
    assert got == ref  # every float, bitwise
    assert len({r["reason"] for r in got}) > 1 or which == "lqr"  # episodes of both kinds


def test_the_passive_weave_limit_cycle_survives_but_is_not_balanced(task):
    """Just below the weave speed the passive bicycle settles onto the stable weave of the
    Hopf bifurcation (RMS roll ~12 degrees at 0.95 x weave): it never falls, so survival
    counts it; balanced must not."""
    res = evaluate(
        PassivePolicy(), 10, FRESH_SEED, speeds=[0.95 * task.weave_speed], options={"alpha": 0.2}
    )
    assert all(r["survived"] for r in res)
    assert not any(r["success"] for r in res)
    assert min(r["final_rms_roll_deg"] for r in res) > 3 * BALANCE_MAX_RMS_ROLL_DEG
    assert all(abs(r["final_mean_speed"] / r["target_speed"] - 1) < 0.05 for r in res)


def test_lqr_ridden_episodes_are_balanced_across_the_range(task):
    speeds = [0.8, 1.8, 0.6 * task.weave_speed, 0.95 * task.weave_speed]
    s = summarize(evaluate(LQRPolicy.from_env(make_env()), 5, FRESH_SEED, speeds=speeds))
    assert s["overall"]["success"] == 1.0 and s["overall"]["survival"] == 1.0
    assert s["overall"]["final_rms_roll_deg"] < 0.1 * BALANCE_MAX_RMS_ROLL_DEG


def test_passive_balanced_rate_on_the_default_task_is_at_most_5_percent():
    s = summarize(evaluate(PassivePolicy(), 200, FRESH_SEED))["overall"]
    assert s["success"] <= 0.05
    assert s["survival"] >= 0.1  # the weave survives: survival alone counts it


def test_report_json_has_success_and_survival_per_policy_and_speed(tmp_path):
    out = tmp_path / "r.json"
    assert (
        evaluate_main(
            [
                "--policy",
                "lqr",
                "passive",
                "--episodes",
                "2",
                "--seed",
                "5",
                "--speeds",
                "1.0",
                "3.8",
                "--json",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    d = json.loads(out.read_text())
    assert d["env_id"] == "CPABicycle-v0" and set(d["policies"]) == {"lqr", "passive"}
    for p in d["policies"].values():
        blocks = [p["summary"]["overall"], *p["summary"]["by_speed"].values()]
        assert set(p["summary"]["by_speed"]) == {"1.0", "3.8"}
        for b in blocks:
            assert 0.0 <= b["success"] <= b["survival"] <= 1.0
        assert all(
            isinstance(e["success"], bool) and isinstance(e["survived"], bool)
            for e in p["episodes"]
        )
    assert d["policies"]["lqr"]["summary"]["overall"]["success"] == 1.0
    assert d["policies"]["passive"]["summary"]["by_speed"]["1.0"]["survival"] == 0.0


def test_atlas_draws_every_shipped_policy_and_baseline(tmp_path, task):
    png = tmp_path / "atlas.png"
    assert (
        evaluate_main(
            [
                "--atlas",
                str(png),
                "--episodes",
                "2",
                "--seed",
                "9",
                "--speeds",
                "1.0",
                "3.0",
                "--rolls",
                "3",
                "20",
                "--no-progress",
            ]
        )
        == 0
    )
    d = json.loads(png.with_suffix(".json").read_text())
    assert png.stat().st_size > 10_000
    assert set(d["policies"]) == {"full-range", "ppo", "robust", "lqr", "passive"}
    assert d["speeds"] == [1.0, 3.0] and d["rolls_deg"] == [3.0, 20.0]
    assert d["weave_speed"] == task.weave_speed
    assert d["steer_only_limit"] == pytest.approx(0.551, abs=0.002)
    for rows in d["policies"].values():
        assert np.shape(rows["success"]) == np.shape(rows["survival"]) == (2, 2)
        assert np.all(np.array(rows["success"]) <= np.array(rows["survival"]))
    # A cell of row R is the evaluation of --speeds ... --max-roll R with the same seeds.
    assert d["env_id"] == "CPABicycleFullRange-v1"  # the shipped policies' task
    lqr = summarize(
        evaluate(
            LQRPolicy.from_env(make_env(d["env_id"])),
            2,
            9,
            {"init_roll": math.radians(20)},
            [1.0, 3.0],
            env_id=d["env_id"],
        )
    )["by_speed"]
    assert d["policies"]["lqr"]["survival"][1] == [lqr["1.0"]["survival"], lqr["3.0"]["survival"]]
    assert len(ATLAS_SPEEDS) == 8


def test_progress_bar_counts_every_env_step(task):
    class Bar:
        n = 0

        def update(self, k):
            self.n += k

    bar = Bar()
    evaluate(PassivePolicy(), 3, 1, speeds=[1.0, 3.0], progress=bar)
    assert bar.n == 6 * task.max_steps


def test_env_id_selects_the_task_for_training_and_evaluation(tmp_path):
    """--env builds the same task everywhere: the SB3 training env (from the registration's
    keywords) starts exactly where the single env of that id does."""
    from cpa_gym_agents.tasks import make_sb3_env
    from cpa_gym_agents.training.train import parse_args

    full = "CPABicycleFullRange-v0"
    plan = parse_args(["--env", full, "--out", str(tmp_path / "f")])
    assert plan.env_id == full and plan.out == tmp_path / "f"
    sb3 = make_sb3_env(full, 3, seed=11)
    obs = sb3.reset()
    for i in range(3):
        o, _ = make_env(full).reset(seed=11 + i)
        np.testing.assert_array_equal(obs[i], o)
    lo, hi = sorted(make_env(full).reset(seed=s)[1]["target_speed"] for s in range(200))[::199]
    assert lo < 0.8 and hi > 3.5  # the full range, not 2.45-3.88
    out = tmp_path / "full.json"
    assert (
        evaluate_main(
            [
                "--env",
                full,
                "--policy",
                "lqr",
                "--episodes",
                "3",
                "--json",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert json.loads(out.read_text())["env_id"] == full
