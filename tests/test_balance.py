"""cpa_gym.analysis.balance and window_programs: the balanced ceiling under pushes. The step
map against the model's own linearisation stepped exactly, an episode's pushes against what
its steps apply, the programs against their constraints and a feedback controller, the
refinement against the nonlinear step, the rides against the environment, bad inputs."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg as sla

pytest.importorskip("casadi")

import cpa_gym  # noqa: E402,F401
from cpa_gym.actuation import actuator_constants, rate_limit_gap  # noqa: E402
from cpa_gym.analysis import balance as ba  # noqa: E402
from cpa_gym.analysis import window_programs as wp  # noqa: E402
from cpa_gym.analysis.__main__ import main  # noqa: E402
from cpa_gym.envs import REALISTIC_ENV_ID  # noqa: E402
from cpa_gym.envs.bicycle import CPABicycleEnv  # noqa: E402
from cpa_gym.model.bicycle import ALPHA  # noqa: E402
from cpa_gym.model.linear import linearize, yaw_rate_row  # noqa: E402

WINDOW = 100  # steps of the judged window at the tasks' 0.02 s


@pytest.fixture(scope="module")
def cfg():
    env = gym.make(REALISTIC_ENV_ID)
    yield env.unwrapped.cfg
    env.close()


def _pulse(n, force=20.0, steps=5):
    f = np.zeros(n)
    f[:steps] = force
    return f


@pytest.mark.parametrize("speed", [0.56, 2.45])
def test_the_step_map_is_the_linear_model_stepped_exactly(cfg, speed):
    """Central differences of one Verner-8 step equal the matrix exponential of the model's
    complex-step linearisation with the kinematic yaw row (roll, steer, rates, heading;
    inputs held over the step), and upright running is an equilibrium at every speed."""
    sm = wp.step_map(cfg, speed, "instant")
    chi = speed / cfg.rim
    A4, B4 = linearize(cfg.bike, chi)
    M = np.zeros((7, 7))
    M[:4, :4], M[:4, 5:] = A4, B4
    M[4, :4] = yaw_rate_row(cfg.bike, chi)
    E = sla.expm(M * cfg.dt)
    np.testing.assert_allclose(sm.Phi[:5, :5], E[:5, :5], atol=1e-8)
    np.testing.assert_allclose(sm.Gu[:5], E[:5, 5:], atol=1e-8)
    np.testing.assert_allclose(sm.Phi[:5, 5], 0.0, atol=1e-8)  # speed: no lateral effect
    assert not sm.lag and sm.Phi.shape == (6, 6)


def test_the_task_map_carries_the_exact_lag_and_a_push_enters_linearly(cfg):
    sm = wp.step_map(cfg, 0.8, "task")
    decay = math.exp(-cfg.dt / cfg.actuator_tau)
    assert sm.lag and sm.Phi.shape == (8, 8)
    np.testing.assert_allclose(sm.Phi[6:, 6:], decay * np.eye(2), atol=1e-9)
    np.testing.assert_allclose(sm.Gu[6:], (1.0 - decay) * np.eye(2), atol=1e-9)
    f = wp._model(cfg, sm.speed, sm.lag)
    z = np.zeros((1, 8))
    step = (f(z, np.zeros((1, 2)), np.array([2.0])) - f(z, np.zeros((1, 2)), np.zeros(1)))[0]
    np.testing.assert_allclose(step, 2.0 * sm.Gp, rtol=1e-5, atol=1e-5)
    assert abs(sm.Gp[2]) > 0  # a push rolls the bicycle within one step


def test_an_episode_s_pushes_are_what_its_steps_apply(cfg):
    """``episode_pushes`` reads the stream; the episode ridden by a policy that keeps it
    alive applies exactly those forces (``info["push"]``) at every step."""
    policies = pytest.importorskip("cpa_gym_agents.policies.registry")
    env = gym.make(REALISTIC_ENV_ID)
    policy = policies.make_policy("agents/pretrained/realistic", env)
    seed, speed = 7300123, 1.2
    want = ba.episode_pushes(REALISTIC_ENV_ID, seed, speed)
    obs, _ = env.reset(seed=seed, options={"target_speed": speed})
    policy.reset(1)
    seen = []
    for t in range(cfg.max_steps):
        act = policy.act(obs[None], episode_start=np.array([t == 0]))[0]
        obs, _, term, trunc, info = env.step(act)
        seen.append(info["push"])
        if term or trunc:
            break
    env.close()
    assert len(seen) > 200 and np.count_nonzero(want[: len(seen)]) >= 5
    np.testing.assert_array_equal(np.array(seen), want[: len(seen)])


def test_the_program_meets_its_constraints_and_beats_a_feedback_controller(cfg):
    """The verdict's program: its states follow the map, its commands the limits (zero on
    the delayed first step), its window roll the bound; and no torque history with the roll
    within bound has a smaller heading error: here that of an LQR on the same map."""
    sm = wp.step_map(cfg, 2.45, "task")
    f = _pulse(75, 15.0)
    r = wp.window_program(sm, f, cfg, WINDOW, held_steps=1)
    Z, C = r["states"], r["commands"]
    pred = Z[:-1] @ sm.Phi.T + C @ sm.Gu.T + np.outer(f, sm.Gp)
    np.testing.assert_allclose(Z[1:], pred, atol=1e-7)  # IPOPT's tolerance, the clip
    assert np.all(np.abs(C[:, 0]) <= cfg.max_steer_torque)
    assert np.all(C[0] == 0.0)
    assert r["roll_rms_deg"] <= wp.MAX_ROLL_RMS_DEG + 1e-6 and r["balanceable"]
    K = wp.tracking_gains(np.tile(sm.Phi, (75, 1, 1)), np.tile(sm.Gu, (75, 1, 1)))
    z, roll, head = np.zeros(8), [], []
    for k in range(75):
        c = np.zeros(2) if k == 0 else np.clip(-K[k] @ z, -1.0, 1.0) * [1.0, 0.5]
        z = sm.Phi @ z + sm.Gu @ c + sm.Gp * f[k]
        roll.append(z[0])
        head.append(z[4])
    lqr_roll, lqr_head = wp.window_rms_deg(roll, WINDOW), wp.window_rms_deg(head, WINDOW)
    assert lqr_roll <= wp.MAX_ROLL_RMS_DEG  # a competitor within the bound ...
    assert r["heading_rms_deg"] <= lqr_head  # ... is not better than the optimum
    assert r["heading_rms_deg"] < 0.9 * lqr_head


def test_without_feedback_a_ride_is_the_environment_fed_the_same_commands(cfg):
    """``ride_program``'s own loop (delay, lag, pushes, termination) against
    ``CPABicycleEnv`` with the task's delay and lag, one scripted pulse, the same commands."""
    sm = wp.step_map(cfg, 1.2, "task")
    n = 60
    f = _pulse(n, 18.0)
    r = wp.window_program(sm, f, cfg, WINDOW, held_steps=1)
    ride = wp.ride_program(cfg, sm, r, f, "task", feedback=False)
    env = CPABicycleEnv(action_delay=cfg.action_delay, actuator_tau=cfg.actuator_tau)
    opts = {"alpha": 0.0, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0}
    opts.update(chi_dot=1.2 / cfg.rim, target_speed=1.2)
    opts["push"] = {"time": 0.0, "force": 18.0, "duration": 0.1}
    env.reset(seed=0, options=opts)
    C = np.vstack([r["commands"][1:], np.zeros((1, 2))])  # sent a step before they act
    roll, head = [], []
    for c in C:
        _, _, term, trunc, info = env.step(c / np.array([cfg.max_steer_torque, 0.5]))
        roll.append(info["state"][ALPHA])
        head.append(info["heading"])
        assert not (term or trunc)
    assert ride["ended"] == ""
    np.testing.assert_allclose(ride["roll"], roll, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ride["heading"], head, rtol=0, atol=1e-12)


def test_a_ride_with_feedback_follows_the_program_where_the_model_is_linear(cfg):
    """At 2.45 m/s a 20 N push leaves roll and steer small: the ridden nonlinear bicycle
    ends within 2 % of the program's window measures."""
    sm = wp.step_map(cfg, 2.45, "task")
    f = _pulse(60)
    r = wp.window_program(sm, f, cfg, WINDOW, 1, objective="margin")
    ride = wp.ride_program(cfg, sm, r, f, "task")
    assert ride["ended"] == ""
    for k in ("roll", "heading"):
        got = wp.window_rms_deg(ride[k], WINDOW)
        want = r[f"{k}_rms_deg"]
        assert abs(got - want) <= 0.02 * want + 1e-3, (k, got, want)


@pytest.mark.slow
def test_a_refined_trajectory_is_one_of_the_nonlinear_step_and_rides_balanced(cfg):
    """At 0.56 m/s the push's recovery steers 35-50 degrees: refined on the nonlinear step
    the program's trajectory has defects below 1e-6, its first steps are the environment's
    own (fed its commands), and tracked it rides balanced where the upright map's did not."""
    seed, speed = 7300035, 0.56
    forces = ba.episode_pushes(REALISTIC_ENV_ID, seed, speed)
    k0 = ba._first_onset(forces, cfg.max_steps - 250)
    f = forces[k0:]
    sm = wp.step_map(cfg, speed, "task")
    lin = wp.window_program(sm, f, cfg, WINDOW, 1)
    ref = wp.refine(cfg, sm, f, WINDOW, 1, lin)
    assert ref["converged"] and ref["defect"] < wp.REFINE_DEFECT
    assert math.degrees(np.abs(ref["states"][:, 1]).max()) > 30.0
    assert not lin["balanceable"] and ref["balanceable"]
    open_loop = wp.ride_program(cfg, sm, ref, f, "task", feedback=False)
    np.testing.assert_allclose(open_loop["roll"][:40], ref["states"][1:41, 0], atol=1e-4)
    row = ba._decide_model(cfg, sm, "task", f, WINDOW)
    assert row["verdict"] == "ridden" and row["refined"]["ride"]["balanced"]


def test_bad_inputs_fail_with_what_was_wrong(cfg, tmp_path):
    with pytest.raises(ValueError, match="actuators must be one of"):
        wp.step_map(cfg, 1.0, "slow")
    sm = wp.step_map(cfg, 1.0)
    with pytest.raises(ValueError, match="objective must be"):
        wp.window_program(sm, _pulse(10), cfg, WINDOW, objective="roll")
    with pytest.raises(ValueError, match="one number per step"):
        wp.window_program(sm, [], cfg, WINDOW)
    with pytest.raises(ValueError, match="no random pushes"):
        ba.balance_ceiling("CPABicycleFullRange-v1", [1.0], 1, 0)
    with pytest.raises(ValueError, match="holds the heading"):
        ba.balance_ceiling(REALISTIC_ENV_ID, [1.0], 1, 0, env_kwargs={"heading_command": "random"})
    with pytest.raises(ValueError, match="span must lie in"):
        ba.balance_ceiling(REALISTIC_ENV_ID, [1.0], 1, 0, span=1.0)
    with pytest.raises(SystemExit):
        main(["balance", "--env", "CPABicycleFullRange-v1", "--json", str(tmp_path / "x.json")])
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="reaction must be a whole number"):
            ba.balance_ceiling(REALISTIC_ENV_ID, [1.0], 1, 0, reaction=bad)
    with pytest.raises(SystemExit):
        main(["balance", "--reaction", "-1", "--json", str(tmp_path / "x.json")])


def test_a_later_reaction_holds_the_first_commands_and_never_helps(cfg):
    """With ``reaction`` K the program's first (delay + K) commands are upright running's
    (zero), and its optimum is no better than the one that answers at once: the same
    program with fewer torque histories to choose from."""
    sm = wp.step_map(cfg, 0.56, "task")
    f = _pulse(150, 18.0)
    best = {}
    for k in (0, 2, 4):
        held = cfg.action_delay + k
        r = wp.window_program(sm, f, cfg, WINDOW, held_steps=held)
        assert np.all(r["commands"][:held] == 0.0) and np.any(r["commands"][held] != 0.0)
        best[k] = r["heading_rms_deg"]
    assert best[0] <= best[2] + 1e-6 <= best[4] + 2e-6
    assert best[4] > best[0]  # the held steps cost something at the slow end
    row = ba._decide_model(cfg, sm, "task", f, WINDOW, reaction=4)
    assert row["linear"]["heading_rms_deg"] == pytest.approx(best[4], rel=1e-6)


def test_the_command_writes_every_episode_s_verdict(tmp_path):
    out = tmp_path / "balance.json"
    main(
        ["balance", "--speeds", "2.45", "--episodes", "3", "--seed", "7300400", "--json", str(out)]
    )
    r = json.loads(out.read_text())
    assert r["speeds"] == [2.45] and r["episodes"] == 3 and r["seed"] == 7300400
    rows = r["rows"][0]
    assert [x["seed"] for x in rows] == [7300400, 7300401, 7300402]
    verdicts = {"no push", "ridden", "undecided", "not balanceable"}
    for name in wp.ACTUATORS:
        assert all(x[name]["verdict"] in verdicts for x in rows)
        ridden = np.mean([x[name]["verdict"] in ("no push", "ridden") for x in rows])
        assert r["ridden"][name] == [ridden] and r["ceiling"][name][0] >= ridden


def test_within_the_gap_the_rate_limit_never_acts(cfg):
    """The rate-limited model's commands stay within R tau of the torque acting at each
    step's start, so its trajectory rides the same with the task's rate limit on or off."""
    sm = wp.step_map(cfg, 0.8, "rate-limited")
    gap = rate_limit_gap(actuator_constants(cfg.actuator_tau, cfg.torque_rate_limit))
    np.testing.assert_allclose(gap, [cfg.torque_rate_limit * cfg.actuator_tau] * 2)
    assert np.all(np.isinf(rate_limit_gap(actuator_constants(cfg.actuator_tau, None))))
    assert np.all(np.isinf(rate_limit_gap(actuator_constants(None, cfg.torque_rate_limit))))
    f = _pulse(60)
    r = wp.window_program(sm, f, cfg, WINDOW, 1, objective="margin", gap=gap)
    T = r["states"][:-1, len(wp.MAP_STATES) :]
    assert np.all(np.abs(r["commands"] - T) <= gap + 1e-7)
    free = wp.ride_program(cfg, sm, r, f, "rate-limited", feedback=False)
    limited = wp.ride_program(cfg, sm, r, f, "rate-limited", feedback=False, rate_limit=True)
    np.testing.assert_allclose(limited["roll"], free["roll"], rtol=0, atol=1e-9)
    refined = wp.refine(cfg, sm, f, WINDOW, 1, r, objective="margin", gap=gap)
    T = refined["states"][:-1, len(wp.MAP_STATES) :]
    assert refined["converged"] and np.all(np.abs(refined["commands"] - T) <= gap + 1e-7)
    unlimited = wp.window_program(sm, f, cfg, WINDOW, 1, objective="margin")
    T = unlimited["states"][:-1, len(wp.MAP_STATES) :]
    assert np.max(np.abs(unlimited["commands"] - T)) > gap[0]  # without it the gap is used


def test_no_controller_balances_an_episode_the_ceiling_calls_not_balanceable():
    """The published report against the published evaluation of the same episodes: every
    share is its rows' count, and no evaluated controller ends balanced where the ceiling
    says that no torque history could."""
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "docs" / "data"
    report = json.loads((data / "balance.json").read_text())
    evaluation = json.loads((data / "realistic_eval.json").read_text())
    assert report["env_id"] == evaluation["env_id"] == REALISTIC_ENV_ID
    assert report["seed"] == evaluation["seed"] and report["speeds"] == evaluation["speeds"]
    checked = 0
    for i, v in enumerate(report["speeds"]):
        rows = {r["seed"]: r for r in report["rows"][i]}
        assert len(rows) == report["episodes"] == evaluation["episodes_per_speed"]
        for name in wp.ACTUATORS:
            verdicts = [r[name]["verdict"] for r in rows.values()]
            ridden = np.mean([x in ("no push", "ridden") for x in verdicts])
            assert report["ridden"][name][i] == pytest.approx(ridden)
            assert report["ceiling"][name][i] >= report["ridden"][name][i]
        for policy in evaluation["policies"].values():
            for e in policy["episodes"]:
                if e["target_speed"] == v and e["success"]:
                    assert rows[e["seed"]]["task"]["verdict"] != "not balanceable", e["seed"]
                    checked += 1
    assert checked > 300


def test_where_ipopt_solves_neither_linear_program_the_verdict_is_undecided(cfg, monkeypatch):
    """Neither a "not balanceable" (nothing was decided) nor a crash: the share stays an upper
    bound."""
    sm = wp.step_map(cfg, 0.56, "task")

    def failed(*args, **kwargs):
        return wp.no_solution("Infeasible_Problem_Detected")

    monkeypatch.setattr(ba, "window_program", failed)
    row = ba._decide_model(cfg, sm, "task", _pulse(150, 18.0), WINDOW, reaction=2)
    assert row["verdict"] == "undecided" and "refined" not in row
