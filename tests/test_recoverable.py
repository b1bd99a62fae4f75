"""cpa_gym.analysis.recoverable: its CasADi step is the environment's integrator step (to
1e-8 of max(1, |entry|) per entry; measured 1.2e-12), a verdict "recoverable" holds when the
optimal torques are ridden in the environment, and the command line parses."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cpa_gym import BicycleParameters, CPABicycle
from cpa_gym.integrate import step_states, tableau

casadi = pytest.importorskip("casadi")

from cpa_gym.analysis import recoverable as rc  # noqa: E402


@pytest.mark.parametrize("draw", [None, 1, 2])
def test_casadi_step_equals_the_env_integrator_step(draw):
    rng = np.random.default_rng(draw or 0)
    params = BicycleParameters.thesis() if draw is None else BicycleParameters.sample(rng, 0.2)
    p = CPABicycle(params).p
    tb = tableau("vern8")
    full = rc.step_function(p, 0.02, tb.A, tb.b, full=True)
    ride = rc.step_function(p, 0.02, tb.A, tb.b)
    idx = list(rc.RIDE_STATES)
    n = 0
    for _ in range(60):
        s = np.zeros(10)
        s[[0, 1, 2, 3, 6]] = rng.uniform(-3, 3, 5)
        s[4:6] = rng.uniform(-0.7, 0.7, 2)
        s[7:9] = rng.uniform(-3, 3, 2)
        s[9] = rng.uniform(5, 80)
        T = rng.uniform(-1, 1, 2)
        ref, status = step_states(p, s, T[0], T[1])
        if status != 0:
            continue
        n += 1
        got = np.array(full(s, T)[0]).ravel()
        assert np.all(np.abs(got - ref) <= 1e-8 * np.maximum(1, np.abs(ref)))
        got5 = np.array(ride(s[idx], T)[0]).ravel()
        assert np.all(np.abs(got5 - ref[idx]) <= 1e-8 * np.maximum(1, np.abs(ref[idx])))
        stages = np.array(ride(s[idx], T)[1])
        assert stages.shape == (5, tb.stages) and np.array_equal(stages[:, 0], s[idx])
    assert n > 40


@pytest.mark.slow
def test_a_recoverable_verdict_is_confirmed_by_the_env():
    """5 degrees of lean at 1.2 m/s (below the steer-only limit): IPOPT finds torques within
    the limits, and riding them in CPABicycleEnv ends upright at the target speed."""
    nlp, env_kwargs, rim = rc.build_nlp(None, "consistent", 1.2, 3.0)
    roll = math.radians(5.0)
    r = rc.solve_recovery(nlp, rc.initial_state(roll, 1.2, rim))
    assert r.recoverable, r.statuses
    assert np.all(np.abs(r.torques) <= [1.0, 0.5])
    ride = rc.ride_in_env(env_kwargs, roll, 1.2, r.torques)
    assert ride["upright"], ride


def test_command_line_parses():
    from cpa_gym.analysis.__main__ import build_parser

    a = build_parser().parse_args(
        ["recoverable", "--speeds", "0.8", "1.2", "--horizon", "2", "--json", "x.json"]
    )
    assert a.command == "recoverable" and a.speeds == [0.8, 1.2] and a.horizon == 2.0
    assert a.json == "x.json"


@pytest.mark.parametrize("lam", [0.2, 0.349, 0.45, 0.6])
def test_the_steer_bound_cuts_no_admissible_state(lam):
    """Random (roll, steer) pairs with both margin terms >= min_margin and |roll| <= max_roll
    all lie within the NLP's steer bound, which is at least pi/2."""
    from cpa_gym.model.bicycle import margin_terms_of_trig

    max_roll, min_margin = math.radians(45.0), 0.25
    bound = rc.steer_limit(math.sin(lam), max_roll, min_margin)
    assert bound >= 0.5 * math.pi
    rng = np.random.default_rng(int(lam * 1000))
    a, s = rng.uniform(-max_roll, max_roll, 200_000), rng.uniform(-math.pi, math.pi, 200_000)
    m = np.minimum(*margin_terms_of_trig(np.sin(a), np.cos(a), np.sin(s), np.cos(s), math.sin(lam)))
    admissible = m >= min_margin
    assert admissible.sum() > 1000
    assert np.abs(s[admissible]).max() <= bound


def test_every_guess_starts_at_the_state_and_ends_as_named():
    x0 = np.array([0.3, 0.1, -0.2, 0.4, 5.0])
    up, tol = np.array([0.0, 0.0, 0.0, 0.0, 5.0]), 0.9 * rc.SPEED_TOLERANCE
    ends = {"line": up, "hold": x0, "upright": up, "fast": up, "late": up}
    ends |= {"brake": up * [1, 1, 1, 1, 1 - tol], "drive": up * [1, 1, 1, 1, 1 + tol]}
    assert set(ends) == set(rc.GUESSES)
    for kind in rc.GUESSES:
        X, U = rc._guess(kind, x0, 30, 0.5)
        assert X.shape == (31, 5) and U.shape == (30, 2) and not U[:, 0].any()
        assert np.array_equal(X[0], x0) and np.allclose(X[-1], ends[kind]), kind
        rear = {"brake": -0.5, "drive": 0.5}.get(kind, 0.0)
        assert np.all(U[:, 1] == rear), kind
    # "fast" is upright from a third of the horizon on, "late" still at x0 until then
    assert np.allclose(rc._guess("fast", x0, 30)[0][10:], up)
    assert np.allclose(rc._guess("late", x0, 30)[0][:11], x0)


class _Recorder:
    """An NLP stand-in that solves every problem it is given, returning its guess, and
    records the initial states and guesses it saw (a failure at roll ``fail_above``)."""

    n = 4
    limits = rc.Limits(0.02, 1.0, 0.5, 0.7, 0.25)

    def __init__(self, fail_above=np.inf):
        self.seen, self.fail_above = [], fail_above

    def solve(self, x0, X, U):
        self.seen.append((np.array(x0), np.array(X), np.array(U)))
        ok = x0[0] <= self.fail_above
        return ok, "Solve_Succeeded" if ok else "Infeasible", X + 1.0, U + 1.0


def test_continuation_walks_equal_steps_each_from_the_last_solution():
    x0 = np.array([0.4, 0.0, 0.0, 0.0, 5.0])
    warm = (np.zeros((5, 5)), np.zeros((4, 2)))
    warm[0][:, 4] = 5.0
    nlp = _Recorder(fail_above=0.0)  # nothing above upright solves: every attempt is made
    r = rc.solve_recovery(nlp, x0, warm, steps=4)
    assert r.attempts[:2] == ["warm", "continuation 1/4"] and not r.recoverable
    assert r.attempts[2:] == list(rc.GUESSES) and len(r.statuses) == len(r.attempts)
    nlp = _Recorder(fail_above=np.inf)
    nlp.solve = _fail_first(nlp.solve)
    r = rc.solve_recovery(nlp, x0, warm, steps=4)
    assert r.recoverable and r.attempts == ["warm"] + [f"continuation {k}/4" for k in range(1, 5)]
    rolls = [s[0][0] for s in nlp.seen[1:]]
    assert np.allclose(rolls, [0.1, 0.2, 0.3, 0.4])
    for k in range(2, 5):  # each step starts from the previous step's solution
        prev_X = nlp.seen[k - 1][1] + 1.0
        assert np.array_equal(nlp.seen[k][1][1:], prev_X[1:])
        assert np.array_equal(nlp.seen[k][1][0], nlp.seen[k][0])


def _fail_first(solve):
    calls = []

    def wrapped(x0, X, U):
        calls.append(1)
        ok, status, Xs, Us = solve(x0, X, U)
        return (
            (False, "Maximum_Iterations_Exceeded", Xs, Us)
            if len(calls) == 1
            else (ok, status, Xs, Us)
        )

    return wrapped


def test_the_search_climbs_the_ladder_then_bisects_its_last_step(monkeypatch):
    """With a stand-in verdict that recovers every |roll| <= 15.3 deg, the search brackets
    15.3 deg to the tolerance, from the ladder's steps of LADDER_STEP, and the mirror
    decides -lo and -hi from upright running."""
    edge, nlp = math.radians(15.3), _Recorder()
    nlp.speed, nlp.shooting = 1.0, type("S", (), {"rim": (0.3, 0.02)})()
    monkeypatch.setattr(rc, "build_nlp", lambda *a, **k: (nlp, {}, (0.3, 0.02)))
    calls = []

    def verdict(nlp_, env_kwargs, rim, speed, roll, warm, log):
        calls.append((roll, warm))
        ok = abs(roll) <= edge
        r = rc.Recovery(ok, np.full((4, 2), roll), np.full((5, 5), roll), [], 0.0)
        return {"roll_deg": math.degrees(roll), "recoverable": ok}, r

    monkeypatch.setattr(rc, "_verdict", verdict)
    res = rc.max_recoverable_roll(None, "consistent", 1.0, 0.08, math.radians(0.5))
    lo, hi = res["bracket"]
    assert lo <= edge < hi and hi - lo <= math.radians(0.5) and res["alpha_star"] == lo
    rolls = [c[0] for c in calls]
    assert np.allclose(rolls[:8], rc.LADDER_STEP * np.arange(1, 9))  # 2, 4, ..., 16 deg
    assert rolls[-2:] == [-lo, -hi] and res["mirror_agrees"]
    found = 0.0  # each positive verdict starts from the last recovery (upright running first)
    for roll, warm in calls[:-2]:
        assert warm[0][0, 0] == found
        found = roll if roll <= edge else found
    assert not calls[-1][1][0][:, 0].any()  # the mirror starts from upright running


def test_the_published_ceilings_shrink_with_the_friction_and_stay_below_atan_mu():
    """The shipped alpha* reports against two bounds no solver enters: a friction limit only
    removes torque histories, so a start recovered on a road of friction mu is recovered on
    every grippier road (each recovered lean below the first unrecovered lean of any larger
    mu); and the point-mass bound of docs/friction.md, no lean beyond atan mu caught (to stop
    a lean alpha the ground must push sideways with tan alpha times the weight)."""
    data = Path(__file__).resolve().parents[1] / "docs" / "data"
    by_mu: dict = {}
    for name in ("3s", "mu0.8", "mu0.5", "mu0.3"):
        rep = json.loads((data / f"recoverable_{name}.json").read_text())
        mu = rep.get("friction") or math.inf
        for v, (lo, hi) in zip(rep["speeds"], rep["bracket_deg"], strict=True):
            by_mu.setdefault(v, {})[mu] = (lo, hi)
    compared = 0
    for v, rows in by_mu.items():
        for mu, (lo, hi) in rows.items():
            assert lo < hi
            assert lo < math.degrees(math.atan(mu)), (v, mu)
            for grippier, (_, hi_g) in rows.items():
                if grippier > mu:
                    assert lo < hi_g, (v, mu, grippier)
                    compared += 1
    assert compared >= 10
