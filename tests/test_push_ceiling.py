"""cpa_gym.analysis.pushes: the push ceiling's attempts (warm start, continuation in the force,
then the guesses), its ladder-then-bisection search with the mirror, and one real verdict each
way confirmed (or not) by riding the torques in the environment with the same pulse."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

from cpa_gym.analysis import pushes as pu  # noqa: E402
from cpa_gym.analysis import recoverable as rc  # noqa: E402


class _Recorder:
    """An NLP stand-in: solves while its ``push`` is at most ``fail_above`` N, returning its
    guess plus one, and records (push, x0, X) of every solve."""

    n = 6
    limits = rc.Limits(0.02, 1.0, 0.5, 0.7, 0.25)

    def __init__(self, fail_above=np.inf):
        self.seen, self.fail_above, self.push = [], fail_above, 0.0
        self.shooting = type("S", (), {"rim": (0.3, 0.02), "push_steps": 2, "p": None})()

    def solve(self, x0, X, U):
        self.seen.append((self.push, np.array(x0), np.array(X)))
        ok = self.push <= self.fail_above
        return ok, "Solve_Succeeded" if ok else "Infeasible", X + 1.0, U + 1.0


def test_continuation_walks_the_force_in_equal_steps_each_from_the_last_solution(monkeypatch):
    monkeypatch.setattr(pu, "_passive_guess", lambda nlp, x0, f: rc._guess("hold", x0, nlp.n))
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 5.0])
    warm = (np.zeros((7, 5)), np.zeros((6, 2)))
    nlp = _Recorder(fail_above=-1.0)  # nothing solves: every attempt is made
    r = pu.decide_push(nlp, x0, 20.0, warm, warm_force=12.0)
    assert not r["survivable"]
    assert r["attempts"] == ["warm", "continuation 1/4"] + list(pu.PUSH_GUESSES)
    assert len(r["ipopt"]) == len(r["attempts"])
    nlp = _Recorder(fail_above=np.inf)
    first = []

    def fail_first(x0_, X, U, solve=nlp.solve):
        first.append(1)
        ok, st, Xs, Us = solve(x0_, X, U)
        return (False, "Infeasible", Xs, Us) if len(first) == 1 else (ok, st, Xs, Us)

    nlp.solve = fail_first
    r = pu.decide_push(nlp, x0, 20.0, warm, warm_force=12.0)
    assert r["survivable"]
    assert r["attempts"] == ["warm"] + [f"continuation {k}/4" for k in range(1, 5)]
    assert np.allclose([s[0] for s in nlp.seen[1:]], [14.0, 16.0, 18.0, 20.0])
    for k in range(2, 5):  # each step starts from the last solution, at the same x0
        assert np.array_equal(nlp.seen[k][2][1:], nlp.seen[k - 1][2][1:] + 1.0)
        assert np.array_equal(nlp.seen[k][2][0], x0)
    assert nlp.push == 20.0


def test_the_search_climbs_the_ladder_then_bisects_and_checks_the_other_side(monkeypatch):
    edge, calls = 23.4, []
    monkeypatch.setattr(pu, "push_nlp", lambda *a, **k: _Recorder())

    def verdict(nlp, env_kwargs, speed, duration, force, warm, warm_force, log):
        calls.append((force, warm_force, warm))
        ok = abs(force) <= edge
        return {"force_N": force, "survivable": ok}, (
            (np.full((7, 5), force), None) if ok else None
        )

    monkeypatch.setattr(pu, "_verdict", verdict)
    monkeypatch.setattr(pu, "upright_recovery", lambda nlp: (np.zeros((7, 5)), np.zeros((6, 2))))
    keys = ("params", "friction", "action_delay", "actuator_tau", "torque_rate_limit")
    cfg = type("C", (), {"steer_axis": "consistent", **dict.fromkeys(keys)})()
    res = pu.max_push_force(cfg, 1.0, 0.12, 0.04, tol=0.5)
    lo, hi = res["bracket"]
    assert lo <= edge < hi and hi - lo <= 0.5 and res["force"] == lo
    forces = [c[0] for c in calls]
    assert forces[:5] == [5.0, 10.0, 15.0, 20.0, 25.0]
    assert forces[-2:] == [-lo, -hi] and res["mirror_agrees"]
    last = 0.0  # every positive verdict continues from the last survived force and solution
    for force, warm_force, warm in calls[:-2]:
        assert warm_force == last and warm[0][0, 0] == last
        last = force if force <= edge else last
    assert calls[-1][1] == 0.0 and not calls[-1][2][0].any()


def test_bad_durations_fail_clearly():
    from cpa_gym.envs.task import TaskConfig

    cfg = TaskConfig()
    with pytest.raises(ValueError, match="whole number of control steps"):
        pu.push_nlp(cfg, 1.2, 1.0, 0.03)
    with pytest.raises(ValueError, match="before the horizon"):
        pu.push_nlp(cfg, 1.2, 0.1, 0.1)


def test_command_line_parses():
    from cpa_gym.analysis.__main__ import COMMANDS, build_parser

    a = build_parser().parse_args(
        ["pushes", "--speeds", "0.8", "--duration", "0.2", "--force-tol", "2", "--json", "p.json"]
    )
    assert a.command == "pushes" and a.duration == 0.2 and a.force_tol == 2.0
    assert "pushes" in COMMANDS
    a = build_parser().parse_args(["pushes", "--actuator-tau", "0.03", "--torque-rate-limit", "20"])
    assert a.actuator_tau == 0.03 and a.torque_rate_limit == 20.0


def test_a_rate_limit_without_a_lag_is_a_usage_error(tmp_path, capsys):
    from cpa_gym.analysis.__main__ import main

    argv = ["pushes", "--speeds", "0.8", "--torque-rate-limit", "20", "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "a pure rate limit is not in it" in capsys.readouterr().err
    assert not (tmp_path / "pushes.json").exists()


@pytest.mark.slow(minutes=3)
def test_a_small_push_is_survived_and_a_huge_one_is_not():
    """At 2.45 m/s: 5 N for 0.1 s is survived (IPOPT's torques ridden in CPABicycleEnv with
    the same pulse end upright at the target speed); 400 N is not."""
    from cpa_gym.envs.task import TaskConfig

    nlp = pu.push_nlp(TaskConfig(), 2.45, 1.5, 0.1)
    kw = {"params": None, "steer_axis": "consistent", "friction": None}
    up = rc.upright_recovery(nlp)
    v, sol = pu._verdict(nlp, kw, 2.45, 0.1, 5.0, up, 0.0, print)
    assert v["survivable"] and sol is not None, v
    assert np.all(np.abs(sol[1]) <= [1.0 + 1e-9, 0.5 + 1e-9])
    v, sol = pu._verdict(nlp, kw, 2.45, 0.1, 400.0, up, 0.0, print)
    assert not v["survivable"] and sol is None


def test_a_delayed_ceiling_holds_the_first_torques_and_rides_them_commanded_early():
    """With action_delay=2 the NLP's first two torques are zero, and its solution, commanded
    two steps early in CPABicycleEnv(action_delay=2) with the same pulse, ends where the NLP
    says (its steps are the environment's) and upright; commanded on time it does not."""
    from cpa_gym.envs.task import TaskConfig

    nlp = pu.push_nlp(TaskConfig(action_delay=2), 2.45, 1.5, 0.1)
    kw = {"params": None, "steer_axis": "consistent", "friction": None, "action_delay": 2}
    v, sol = pu._verdict(nlp, kw, 2.45, 0.1, 20.0, rc.upright_recovery(nlp), 0.0, print)
    assert v["survivable"] and sol is not None, v
    X, U = sol
    assert np.all(U[:2] == 0.0) and np.any(U[2:] != 0.0)
    pulse = {"time": 0.0, "force": 20.0, "duration": 0.1}
    early = rc.ride_in_env(kw, 0.0, 2.45, np.vstack([U[2:], np.zeros((2, 2))]), push=pulse)
    np.testing.assert_allclose(early["final"], X[-1], rtol=1e-6, atol=1e-6)
    on_time = rc.ride_in_env(kw, 0.0, 2.45, U, push=pulse)
    assert np.max(np.abs(on_time["final"] - X[-1])) > 1e-3


def test_a_lagged_ceiling_rides_its_commands_through_the_same_lag_and_rate_limit():
    """With actuator_tau and a torque_rate_limit the NLP's torques are commands: ridden in
    CPABicycleEnv with the same actuators and pulse they end where the NLP says and upright,
    every step starting within R tau of its command (so the rate limit never acted); ridden
    without the lag the same commands end elsewhere."""
    from cpa_gym.analysis.shooting_layout import lag_values
    from cpa_gym.envs.task import TaskConfig

    act = {"actuator_tau": (0.03, 0.05), "torque_rate_limit": (20.0, 10.0)}
    nlp = pu.push_nlp(TaskConfig(**act), 2.45, 1.5, 0.1)
    kw = {"params": None, "steer_axis": "consistent", "friction": None, **act}
    v, sol = pu._verdict(nlp, kw, 2.45, 0.1, 20.0, rc.upright_recovery(nlp), 0.0, print)
    assert v["survivable"] and sol is not None, v
    X, U = sol
    sh = nlp.shooting
    _, _, D = lag_values(U, (0.03, 0.05), sh.A, sh.h)
    assert np.all(np.abs(D) <= np.array([0.6, 0.5]) * (1.0 + 1e-6))
    pulse = {"time": 0.0, "force": 20.0, "duration": 0.1}
    lagged = rc.ride_in_env(kw, 0.0, 2.45, U, push=pulse)
    np.testing.assert_allclose(lagged["final"], X[-1], rtol=1e-6, atol=1e-6)
    plain = {k: kw[k] for k in ("params", "steer_axis", "friction")}
    direct = rc.ride_in_env(plain, 0.0, 2.45, U, push=pulse)
    assert np.max(np.abs(direct["final"] - X[-1])) > 1e-3


def test_a_lag_on_one_torque_alone_bounds_no_gap_and_leaves_the_other_torque_free():
    """actuator_tau = (tau, 0) without a rate limit: no gap bound on either torque (no NaN
    from inf x 0), and the rear torque's lag rows make it act as commanded."""
    from cpa_gym.analysis.shooting_layout import lag_values
    from cpa_gym.envs.task import TaskConfig

    nlp = pu.push_nlp(TaskConfig(actuator_tau=(0.03, 0.0)), 2.45, 0.2, 0.1)
    assert not np.isnan(nlp.lbx).any() and not np.isnan(nlp.ubx).any()
    assert np.all(np.isinf(nlp.max_gap))
    rate = pu.push_nlp(
        TaskConfig(actuator_tau=0.03, torque_rate_limit=(20.0, 10.0)), 2.45, 0.2, 0.1
    )
    np.testing.assert_allclose(rate.max_gap, [0.6, 0.3], rtol=1e-15)
    U = np.random.default_rng(0).uniform(-1, 1, (nlp.n, 2))
    T, V, _ = lag_values(U, (0.03, 0.0), nlp.shooting.A, nlp.shooting.h)
    assert np.array_equal(T[1:, 1], U[:, 1]) and np.array_equal(
        V[:, 1], np.repeat(U[:, 1], nlp.shooting.S)
    )


def test_the_push_nlp_refuses_what_it_does_not_model():
    from cpa_gym.envs.task import TaskConfig

    with pytest.raises(ValueError, match="a pure rate limit is not in it"):
        pu.push_nlp(TaskConfig(torque_rate_limit=20.0), 2.45, 1.5, 0.1)
    with pytest.raises(ValueError, match="a pure rate limit is not in it"):
        pu.push_nlp(TaskConfig(actuator_tau=(0.03, 0.0), torque_rate_limit=20.0), 2.45, 1.5, 0.1)
    with pytest.raises(ValueError, match="not the \\*_range keywords"):
        pu.push_nlp(TaskConfig(action_delay_range=(0, 2)), 2.45, 1.5, 0.1)
    with pytest.raises(ValueError, match="shorter than the horizon"):
        pu.push_nlp(TaskConfig(action_delay=75), 2.45, 1.5, 0.1)


def test_on_a_road_a_push_past_mu_over_its_share_slips_before_a_delayed_torque_acts():
    """From upright running with zero torque, the rear wheel's friction demand is the push
    times a constant (0.0182 / N for the thesis bicycle, the same at every speed), so a torque
    that starts at zero (one step of action delay) cannot keep a push above mu / k from slipping
    at its onset: the ceiling of ``CPABicycleRealistic-v1``'s actuators on its road is mu / k
    (43.97 N), the bracket of the search with them (docs/robustness.md)."""
    import gymnasium as gym

    from cpa_gym import CPABicycle

    bike, mu = CPABicycle(), 0.8
    s = np.zeros(10)
    k = []
    for v in (0.8, 2.45):
        s[9] = v / (bike.params.R + bike.params.r)
        F = bike.contact_forces(s, 0.0, 0.0, push=10.0)
        k.append(np.hypot(F[0, 0], F[0, 1]) / F[0, 2] / 10.0)
        assert np.hypot(*bike.contact_forces(s, 0.0, 0.0)[0, :2]) < 1e-9
    assert k[0] == pytest.approx(k[1], rel=1e-9)
    edge = mu / k[0]
    assert edge == pytest.approx(43.97, abs=0.01)
    # the published search with those actuators on that road brackets it at both speeds
    rep = json.loads((Path(__file__).parents[1] / "docs/data/pushes_realistic.json").read_text())
    assert rep["friction"] == mu and rep["action_delay"] == 1
    for lo, hi in rep["bracket_N"]:
        assert lo <= edge < hi
    env = gym.make("CPABicycleFullRange-v1", action_delay=1, friction=mu).unwrapped
    for force, slips in ((1.01 * edge, True), (0.99 * edge, False)):
        for action in ([1.0, 1.0], [-1.0, -1.0]):
            env.reset(
                seed=0,
                options={
                    "alpha": 0.0,
                    "psi": 0.0,
                    "alpha_dot": 0.0,
                    "psi_dot": 0.0,
                    "target_speed": 0.8,
                    "push": {"time": 0.0, "force": force, "duration": 0.1},
                },
            )
            _, _, term, _, info = env.step(np.array(action, dtype=np.float32))
            assert bool(term and info["reason"] == "slip") == slips, (force, action)
