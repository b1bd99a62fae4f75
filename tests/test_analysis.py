"""Stability analysis: linearisation, self-stable range, steady turns, steer controllability,
LQR, passive Monte Carlo and the CLI."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cpa_gym.analysis import (
    SteadyTurnError,
    eigenvalues,
    linearize,
    linearize_turn,
    lqr_gain,
    max_real_part,
    numerical_jacobian,
    passive_monte_carlo,
    self_stable_range,
    steady_turn,
    steady_turn_branch,
    steer_controllability_limit,
)
from cpa_gym.analysis.control import (
    kalman_rank,
    min_balancing_torque,
    modal_controllability,
    steer_system,
)
from cpa_gym.model.bicycle import CPABicycle
from cpa_gym.reference import simulate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bike():
    return CPABicycle()


@pytest.fixture(scope="module")
def appendix():
    return CPABicycle(steer_axis="appendix")


@pytest.fixture(scope="module")
def band(bike):
    return self_stable_range(bike)


def _sorted(ev):
    return ev[np.lexsort((ev.imag, ev.real))]


@pytest.mark.parametrize("axis", ["consistent", "appendix"])
@pytest.mark.parametrize("chi", [0.0, 10.0, 50.0, 65.0, 70.0, 100.0, 200.0])
def test_linearisation_matches_numerical_jacobian(axis, chi):
    b = CPABicycle(steer_axis=axis)
    A, B = linearize(b, chi)
    assert A.shape == (4, 4) and B.shape == (4, 2)
    ev = _sorted(np.linalg.eigvals(A))
    ev_num = _sorted(np.linalg.eigvals(numerical_jacobian(b, chi)))
    assert np.max(np.abs(ev - ev_num)) < 1e-6


def test_eigenvalues_sorted(bike):
    ev = eigenvalues(bike, 65.0)
    assert np.all(np.diff(ev.real) <= 1e-12)


@pytest.mark.parametrize("axis", ["consistent", "appendix"])
def test_self_stable_range_brackets_sign_changes(axis):
    b = CPABicycle(steer_axis=axis)
    weave, capsize = self_stable_range(b)
    assert 0 < weave < capsize < math.inf
    d = 1e-5
    assert max_real_part(b, weave - d) > 0 > max_real_part(b, weave + d)
    assert max_real_part(b, capsize - d) < 0 < max_real_part(b, capsize + d)
    # to 1e-6 rad/s: the root is bracketed within +-1e-6
    assert abs(max_real_part(b, weave)) < 1e-5 and abs(max_real_part(b, capsize)) < 1e-5
    mid = np.linspace(weave + 0.01, capsize - 0.01, 25)
    assert all(max_real_part(b, c) < 0 for c in mid)


def test_self_stable_range_agrees_with_finite_differences_and_the_thesis(bike, appendix, band):
    """Independent checks, not pinned outputs: the roots of the largest real part of the
    central-difference Jacobian of the nonlinear model give the same speeds, and chapter 5's
    passive runs (a limit cycle at 65 rad/s, asymptotically stable at 70) put the weave
    speed between 65 and 70 rad/s for both variants."""
    from scipy.optimize import brentq

    for b, (weave, capsize) in ((bike, band), (appendix, self_stable_range(appendix))):
        fd = lambda c: float(np.max(np.linalg.eigvals(numerical_jacobian(b, c)).real))  # noqa
        assert brentq(fd, weave - 0.5, weave + 0.5) == pytest.approx(weave, abs=1e-4)
        assert brentq(fd, capsize - 0.5, capsize + 0.5) == pytest.approx(capsize, abs=1e-4)
        assert 65.0 < weave < 70.0 < capsize


@pytest.mark.parametrize("where", ["inside", "below", "above"])
def test_small_perturbation_decays_inside_grows_outside(bike, band, where):
    weave, capsize = band
    chi = {"inside": 0.5 * (weave + capsize), "below": weave - 8.0, "above": capsize + 15.0}[where]
    s0 = bike.upright_state(chi, alpha=math.radians(0.5), psi=math.radians(0.5))
    r = simulate(bike, s0, 12.0, t_eval=np.linspace(0, 12.0, 1201))
    a = np.abs(r.alpha)
    first, last = a[r.t < 2.0].max(), a[r.t > r.t[-1] - 2.0].max()
    if where == "inside":
        assert r.reason == "time_limit" and last < 0.5 * first
    else:
        assert r.reason == "capsize" or last > 2.0 * first


def test_published_steady_turns(appendix):
    a, p = steady_turn(appendix, 65.0)
    assert round(a, 6) == 0.380725 and round(p, 6) == 0.199096
    a, p = steady_turn(appendix, 70.0)
    assert abs(a - 0.2928) < 1e-4 and abs(p - 0.1299) < 1e-4
    # residual of eqs 4.8-4.9 and of the rear-wheel equation 4.7
    d = appendix.state_derivative(appendix.upright_state(70.0, alpha=a, psi=p))
    assert np.max(np.abs(d[7:10])) < 1e-11


def test_steady_turn_error_and_branch(appendix, bike):
    with pytest.raises(SteadyTurnError):
        steady_turn(bike, 65.0, tol=1e-30)  # unreachable tolerance
    chis = np.arange(65.0, 59.9, -1.0)
    br = steady_turn_branch(appendix, chis)
    assert br.converged.all() and not br.trivial.any()
    assert br.alpha0[0] == pytest.approx(0.38072543, abs=1e-7)
    # the branch joins upright running at the capsize speed
    cap = self_stable_range(appendix)[1]
    br = steady_turn_branch(appendix, np.arange(70.0, cap + 3.0, 0.5), guess=(0.29, 0.13))
    assert br.trivial[-1] and not br.trivial[0]


def test_turn_linearisation_neutral_family(appendix):
    L = linearize_turn(appendix, 65.0)
    assert L.A.shape == (5, 5)
    assert abs(L.neutral_eigenvalue) < 1e-5
    assert L.family_residual < 1e-6
    assert L.transverse_eigenvalues.size == 4
    assert not L.stable  # the turns at 65 and 70 leave the circle (thesis fig. 5.1)


def test_controllability(bike):
    for c in (5.0, 30.0, 65.0, 100.0):
        A, b = steer_system(bike, c)
        assert kalman_rank(A, b) == 4
        ev, m = modal_controllability(A, b)
        assert np.all(m[ev.real >= 0] > 0)
    assert min_balancing_torque(bike, 75.0) == 0.0  # self-stable: nothing to do
    lim = steer_controllability_limit(bike)
    assert 5.0 < lim < 15.0
    assert min_balancing_torque(bike, lim - 0.1) > 1.0 > min_balancing_torque(bike, lim + 0.1)


def test_lqr_gain_stabilises(bike):
    for c in (10.0, 50.0, 100.0):
        K = lqr_gain(bike, c)
        assert K.shape == (1, 4)
        A, b = steer_system(bike, c)
        assert np.max(np.linalg.eigvals(A - b @ K).real) < 0
    K = lqr_gain(bike, 30.0, Q=np.eye(4), R=2.0)
    assert K.shape == (1, 4)
    with pytest.raises(ValueError):
        lqr_gain(bike, 30.0, Q=-np.eye(4))


def test_lqr_recovers_nonlinear_lean(bike):
    K = lqr_gain(bike, 50.0)
    s0 = bike.upright_state(50.0, alpha=math.radians(5.0))
    r = simulate(
        bike,
        s0,
        6.0,
        steer_torque=lambda t, s: float(-(K @ s[[4, 5, 7, 8]])[0]),
        t_eval=np.linspace(0, 6, 601),
        rtol=1e-8,
        atol=1e-8,
    )
    assert r.reason == "time_limit" and abs(r.alpha[-1]) < math.radians(0.1)


def test_passive_monte_carlo(bike, band):
    weave, capsize = band
    mid = 0.5 * (weave + capsize)
    res = passive_monte_carlo(bike, [50.0, mid], n_runs=100, t_end=10.0, seed=1)
    assert res.survival[1] >= 0.99 and res.decay_fraction[1] >= 0.99
    assert res.survival[0] <= 0.05
    assert res.median_growth_rate[1] < 0 < res.median_growth_rate[0]
    # reproducible with the same seed
    res2 = passive_monte_carlo(bike, [50.0], n_runs=20, t_end=4.0, seed=1)
    res3 = passive_monte_carlo(bike, [50.0], n_runs=20, t_end=4.0, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(res2.alpha0, res3.alpha0)
    assert res2.as_dict()["survival"] == res3.as_dict()["survival"]


def test_import_does_not_load_matplotlib():
    code = "import cpa_gym.analysis, sys; print('matplotlib' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(ROOT), "PATH": ""},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def _cli(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "cpa_gym.analysis", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(ROOT), "PATH": ""},
    )


def test_cli_stability(tmp_path):
    out = _cli("stability", "--out", str(tmp_path), "--quiet")
    assert out.returncode == 0, out.stderr
    assert "self-stable range" in out.stdout
    # The files hold what the library computes (the physics itself is checked elsewhere
    # against independent computations): the range, eigenvalue rows, the steer-only limit.
    import csv
    import json

    import matplotlib.image

    bike = CPABicycle()
    d = json.loads((tmp_path / "stability.json").read_text())
    weave, capsize = self_stable_range(bike)
    assert d["self_stable_range_rad_s"] == pytest.approx([weave, capsize], rel=1e-12)
    rim = bike.params.R + bike.params.r
    assert d["self_stable_range_m_s"] == pytest.approx([rim * weave, rim * capsize], rel=1e-12)
    assert d["steer_controllability_limit_rad_s"] == pytest.approx(
        steer_controllability_limit(bike), rel=1e-9
    )
    rows = list(csv.DictReader(open(tmp_path / "eigenvalues.csv")))
    assert len(rows) > 100
    for r in rows[::40]:
        chi = float(r["chi_dot"])
        ev = eigenvalues(bike, chi)
        got = np.array([float(r[f"re{k}"]) + 1j * float(r[f"im{k}"]) for k in range(4)])
        np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(ev), atol=1e-9)
        assert float(r["speed"]) == pytest.approx(rim * chi)
    ctrl = list(csv.DictReader(open(tmp_path / "controllability.csv")))
    assert {int(r["kalman_rank"]) for r in ctrl} <= {3, 4} and len(ctrl) > 100
    img = matplotlib.image.imread(tmp_path / "eigenvalues.png")
    assert img.shape[0] > 200 and img.shape[1] > 200 and img.std() > 0.01  # not blank


@pytest.mark.parametrize(
    "bad",
    [
        ["stability", "--params", "/nonexistent/params.json"],
        ["stability", "--steer-axis", "sideways"],
        ["wobble"],
        ["passive", "--runs", "-3"],
    ],
)
def test_cli_rejects_bad_arguments(tmp_path, bad):
    out = _cli(*bad, "--out", str(tmp_path))
    assert out.returncode == 2
    assert "error" in out.stderr
