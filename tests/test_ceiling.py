"""No controller beats the optimum: the LQR (and, slow-marked, the MPC) ridden from an initial
roll never reaches the recovery box from a roll that the committed ``recoverable`` report
(docs/data/recoverable_3s.json and _5s.json, from ``python -m cpa_gym.analysis
recoverable``) calls
unrecoverable, and cpa_gym_agents.ceilings.roll's measure agrees with a hand-rolled episode."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cpa_gym.analysis.recoverable import SPEED_TOLERANCE, UPRIGHT_BOX
from cpa_gym_agents.ceilings.roll import largest_recovered_roll, recovered_at_horizon
from cpa_gym_agents.policies.registry import make_baseline
from cpa_gym_agents.tasks import make_vec_env

DATA = Path(__file__).resolve().parents[1] / "docs" / "data"


def _report(name="recoverable_3s.json"):
    with open(DATA / name) as f:
        return json.load(f)


def _lqr():
    venv = make_vec_env("CPABicycleFullRange-v1", 1, {})
    pol = make_baseline("lqr", venv)
    venv.close()
    return pol


@pytest.mark.parametrize(
    "name, horizon", [("recoverable_3s.json", 3.0), ("recoverable_5s.json", 5.0)]
)
def test_the_lqr_never_recovers_a_roll_called_unrecoverable(name, horizon):
    rep, lqr = _report(name), _lqr()
    assert rep["horizon_s"] == horizon and len(rep["speeds"]) == len(rep["bracket_deg"])
    assert all(rep["mirror_agrees"])
    for v, (lo, hi) in zip(rep["speeds"], rep["bracket_deg"], strict=False):
        assert hi - lo <= rep["roll_tolerance_deg"] + 1e-9
        rolls = np.arange(0.0, 45.0, 0.5)
        ok = recovered_at_horizon(lqr, v, rolls, rep["horizon_s"])
        assert not ok[rolls >= hi].any(), (v, rolls[ok].max(), hi)
        assert ok[0], v  # upright stays upright


def test_recovered_at_horizon_matches_a_single_env_episode():
    """The vector measure against one CPABicycleEnv episode ridden by hand."""
    import gymnasium as gym

    lqr, v, roll, horizon = _lqr(), 1.2, 12.0, 3.0
    got = recovered_at_horizon(lqr, v, [roll], horizon)[0]
    env = gym.make("CPABicycleFullRange-v1")
    rim = env.unwrapped.cfg.rim
    obs, info = env.reset(
        seed=0,
        options={
            "alpha": math.radians(roll),
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "chi_dot": v / rim,
            "target_speed": v,
        },
    )
    lqr.reset(1)
    for t in range(int(round(horizon / env.unwrapped.cfg.dt))):
        a = lqr.act(obs[None], episode_start=np.array([t == 0]))[0]
        obs, _, term, trunc, info = env.step(a)
        assert not (term or trunc)
    s = info["state"]
    box = np.all(np.abs(s[[4, 5, 7, 8]]) <= np.array(UPRIGHT_BOX))
    fast = abs(info["speed"] - v) <= SPEED_TOLERANCE * v
    assert got == bool(box and fast)


@pytest.mark.slow
def test_mpc_recovers_within_the_limits_and_not_above_the_ceiling():
    pytest.importorskip("casadi")
    rep = _report()
    venv = make_vec_env("CPABicycleFullRange-v1", 1, {})
    mpc = make_baseline("mpc", venv)
    venv.close()
    v, hi = rep["speeds"][0], rep["bracket_deg"][0][1]
    ok = recovered_at_horizon(mpc, v, [5.0, hi + 2.0], rep["horizon_s"])
    assert ok[0] and not ok[1]
    assert mpc.solves == 2 * 150 and mpc.seconds > 0


def test_largest_recovered_roll_reads_the_grid():
    class Always:
        env_kwargs = {}

        def reset(self, n):
            pass

        def act(self, obs, episode_start=None):
            return np.zeros((len(obs), 2), np.float32)

    below, anywhere = largest_recovered_roll(Always(), 1.2, 0.04, step_deg=5.0)
    # two steps without torque: only the upright start ends in the box
    assert below == 0.0 and anywhere == 0.0


@pytest.mark.slow
def test_mpc_turns_to_a_commanded_heading_and_holds_it():
    """The MPC predicts the heading with the exact model (``LiftedShooting(heading=True)``):
    commanded 20 deg to the left at 1.2 m/s it turns there, upright, within 4 s."""
    pytest.importorskip("casadi")
    from cpa_gym_agents.tasks import make_env

    env = make_env("CPABicycleFullRange-v1", {})
    mpc = make_baseline("mpc", env)
    opts = {"alpha": 0.0, "psi": 0.0, "alpha_dot": 0.0, "psi_dot": 0.0, "target_speed": 1.2}
    _, info = env.reset(seed=3, options=opts)
    obs, info = env.reset(
        seed=3, options={**opts, "target_heading": info["heading"] + math.radians(20.0)}
    )
    mpc.reset(1)
    errors = []
    for t in range(200):
        a = mpc.act(obs[None, :], episode_start=np.array([t == 0]))[0]
        obs, _, term, trunc, info = env.step(a)
        assert not (term or trunc)
        errors.append(info["heading_error"])
    assert abs(errors[0]) > math.radians(15.0)
    assert abs(errors[-1]) < math.radians(1.0) and abs(info["state"][4]) < math.radians(2.0)
