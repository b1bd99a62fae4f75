"""cpa_gym.analysis.recoverable: its CasADi step is the environment's integrator step (to
1e-8 of max(1, |entry|) per entry; measured 1.2e-12), a verdict "recoverable" holds when the
optimal torques are ridden in the environment, and the command line parses."""

import math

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
