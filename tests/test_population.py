"""Characteristic speeds over a population of random bicycles."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cpa_gym.analysis.__main__ import main
from cpa_gym.analysis.population import QUANTILES, PopulationResult, draw_population, population
from cpa_gym.model.linear import (
    characteristic_speeds,
    single_threaded_blas,
    stable_range_of,
    steer_limit_of,
)
from cpa_gym.params import BicycleParameters

ROOT = Path(__file__).resolve().parents[1]
SPEEDS = ("weave", "capsize", "steer_limit")


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "cpa_gym.analysis", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(ROOT), "PATH": ""},
    )


def _uncached(params, steer_axis="consistent"):
    """characteristic_speeds computed afresh (not from its per-parameter-set cache)."""
    weave, capsize = stable_range_of.__wrapped__(params, steer_axis)
    limit = steer_limit_of.__wrapped__(params, steer_axis, 1.0)
    k = params.R + params.r
    return k * weave, k * capsize, k * limit


def _same(a, b, k):
    """Equal to the root-finders' tolerances (xtol 1e-9 and 1e-6 rad/s, in m/s)."""
    for x, y, tol in zip(a, b, (1e-9, 1e-9, 1e-6), strict=False):
        assert (x == y) or abs(x - y) <= 2 * tol * k, (a, b)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("population")
    res = _cli(
        "population", "--spread", "0.2", "-n", "6", "--seed", "3", "--out", str(out), "--quiet"
    )
    assert res.returncode == 0, res.stderr
    return out, res.stdout


def test_cli_small_run_files(cli_run):
    import matplotlib.image

    out, stdout = cli_run
    assert "weave speed" in stdout and "steer-only limit" in stdout and "95 %" in stdout
    assert "never self-stable" in stdout
    rows = list(csv.DictReader(open(out / "population.csv")))
    assert len(rows) == 6 and [int(r["index"]) for r in rows] == list(range(6))
    d = json.loads((out / "population.json").read_text())
    assert d["n"] == 6 and d["spread"] == 0.2 and d["seed"] == 3
    assert d["quantile_levels"] == list(QUANTILES)
    assert set(d["quantiles"]) == {"weave", "capsize", "steer_limit", "band"}
    assert len(d["bicycles"]) == 6
    never = np.mean([r["self_stable"] == "False" for r in rows])
    assert d["never_self_stable_fraction"] == pytest.approx(never)
    img = matplotlib.image.imread(out / "population.png")
    assert img.shape[0] > 300 and img.shape[1] > 300 and img.std() > 0.01


def test_cli_values_are_characteristic_speeds_of_the_same_draws(cli_run):
    out, _ = cli_run
    rows = list(csv.DictReader(open(out / "population.csv")))
    d = json.loads((out / "population.json").read_text())
    bikes = draw_population(6, 0.2, 3)
    for r, b, j in zip(rows, bikes, d["bicycles"], strict=False):
        assert BicycleParameters.from_dict(j["params"]) == b  # the drawn parameters
        got = tuple(float(r[k]) for k in SPEEDS)
        with single_threaded_blas():
            ref = _uncached(b)
        _same(got, ref, b.R + b.r)
        # the self-stable flag and the rad/s columns are consistent with the speeds
        assert (r["self_stable"] == "True") == math.isfinite(got[0])
        assert float(r["steer_limit_chi_dot"]) * (b.R + b.r) == pytest.approx(got[2])


def test_one_thread_does_not_change_the_values():
    """The BLAS thread limit is the only speed-up: with the default threads (and through the
    public, cached function) the first bicycle's speeds are the same."""
    b = draw_population(1, 0.2, 3)[0]
    s = characteristic_speeds(b)
    res = population(1, 0.2, 3)
    _same(
        (res.weave[0], res.capsize[0], res.steer_limit[0]),
        (s.weave, s.capsize, s.steer_limit),
        b.R + b.r,
    )


def test_spread_zero_gives_the_nominal_bicycle(tmp_path, capsys):
    assert main(["population", "--spread", "0", "-n", "4", "--out", str(tmp_path), "--quiet"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "population.csv")))
    nom = characteristic_speeds()
    assert len(rows) == 4
    for r in rows:
        assert tuple(float(r[k]) for k in SPEEDS) == (nom.weave, nom.capsize, nom.steer_limit)
    d = json.loads((tmp_path / "population.json").read_text())
    assert d["quantiles"]["weave"] == [nom.weave] * 5
    assert d["never_self_stable_fraction"] == 0.0
    assert all(
        BicycleParameters.from_dict(b["params"]) == BicycleParameters.thesis()
        for b in d["bicycles"]
    )
    assert "4.080" in capsys.readouterr().out


def test_draws_have_their_own_seeds():
    bikes = draw_population(5, 0.2, 11)
    assert draw_population(3, 0.2, 11) == bikes[:3]
    for i, b in enumerate(bikes):
        assert b == BicycleParameters.sample(np.random.default_rng([11, i]), 0.2)
    assert len(set(bikes)) == 5
    with pytest.raises(ValueError, match="seed"):
        draw_population(2, 0.2, -1)
    with pytest.raises(ValueError, match="n must be"):
        draw_population(0)


def test_quantiles_with_undefined_speeds():
    inf = math.inf
    nom = characteristic_speeds()
    z = np.zeros(5)
    res = PopulationResult(
        0.2,
        0,
        "consistent",
        1.0,
        (),
        (None,) * 5,
        np.array([1.0, 2.0, 3.0, inf, inf]),
        np.array([4.0, 3.0, inf, inf, inf]),
        np.array([0.5, 0.5, 0.5, 0.5, inf]),
        z,
        z,
        z,
        nom,
    )
    assert res.quantiles("weave")[0] == 1.0 and res.quantiles("weave")[2] == 3.0
    assert res.quantiles("weave")[3:] == [inf, inf]
    assert res.quantiles("band")[0] == 1.0 and res.quantiles("band")[-1] == inf
    assert list(res.self_stable) == [True, True, True, False, False]
    assert res.stable_fraction_at(1.5) == 0.2 and res.stable_fraction_at(2.5) == 0.4
    assert "self-stable width" in res.table()


def test_single_threaded_blas_restores():
    import threadpoolctl

    before = [p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]
    with single_threaded_blas():
        assert all(
            p["num_threads"] == 1
            for p in threadpoolctl.threadpool_info()
            if p["user_api"] == "blas"
        )
    assert [
        p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"
    ] == before


@pytest.mark.parametrize(
    "bad, flag",
    [
        (["--spread", "1"], "--spread"),
        (["--spread", "-0.1"], "--spread"),
        (["--spread", "lots"], "--spread"),
        (["-n", "0"], "-n"),
        (["-n", "2.5"], "-n"),
        (["--fields", "wheelbase,spokes"], "--fields"),
        (["--fields", ","], "--fields"),
        (["--seed", "-4"], "--seed"),
        (["--steer-axis", "sideways"], "--steer-axis"),
        (["--torque-bound", "0"], "--torque-bound"),
    ],
)
def test_cli_rejects_bad_arguments(tmp_path, capsys, bad, flag):
    with pytest.raises(SystemExit) as e:
        main(["population", "-n", "1", "--out", str(tmp_path), "--quiet", *bad])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error" in err and flag in err
    assert not (tmp_path / "population.csv").exists()


def test_cli_reports_a_spread_that_gives_no_bicycle(tmp_path, capsys, monkeypatch):
    import cpa_gym.analysis.population as pop

    def fail(*args, **kwargs):
        raise ValueError("spread 0.95 produced no valid bicycle in 100 attempts")

    monkeypatch.setattr(pop, "population", fail)
    with pytest.raises(SystemExit) as e:
        main(["population", "--spread", "0.95", "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--spread" in err and "no valid bicycle" in err
