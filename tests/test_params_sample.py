"""BicycleParameters.sample: random bicycles near a base."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpa_gym.params import BicycleParameters, _tensor

THESIS = BicycleParameters.thesis()
SCALARS = tuple(
    name
    for name, width in BicycleParameters.SAMPLE_LAYOUT
    if width == 1 and name != "I_front_wheel"
)
TENSORS = ("I_rear_frame", "I_front_frame")
ALL = tuple(name for name, _ in BicycleParameters.SAMPLE_LAYOUT)
TOL = 1e-12


def _second_moments(c, axes=None):
    """Principal second moments of tensor entries ``c`` (in the principal axes ``axes``,
    default: its own), and those axes."""
    t = _tensor(c)
    S = np.trace(t) / 2 * np.eye(3) - t
    if axes is None:
        s, axes = np.linalg.eigh(S)
        return s, axes
    return np.diag(axes.T @ S @ axes), axes


def _check_factors(p, base, spread, fields):
    """Every selected field is scaled by a factor inside [1 - spread, 1 + spread] (tensors:
    on each principal second moment, with the principal axes kept), every other field is
    unchanged, except default wheel inertias, which follow the drawn masses and radii."""
    lo, hi = 1 - spread - TOL, 1 + spread + TOL
    sel = set(fields)
    for name in SCALARS:
        b, v = getattr(base, name), getattr(p, name)
        if name in sel and b != 0:
            assert lo <= v / b <= hi, (name, v / b)
        else:
            assert v == b, name
    for name in TENSORS:
        b, v = getattr(base, name), getattr(p, name)
        if name not in sel:
            assert v == b, name
            continue
        s0, axes = _second_moments(b)
        s1 = _second_moments(v, axes)[0]
        assert np.all((lo <= s1 / s0) & (s1 / s0 <= hi)), (name, s1 / s0)
        # the base's principal axes are still principal: no off-diagonal second moments
        t = _tensor(v)
        off = axes.T @ (np.trace(t) / 2 * np.eye(3) - t) @ axes
        assert np.max(np.abs(off - np.diag(np.diag(off)))) < 1e-12 * np.trace(t)
        # principal moments of inertia (in the base's principal axes) move inside the spread
        m0 = np.diag(axes.T @ _tensor(b) @ axes)
        m1 = np.diag(axes.T @ t @ axes)
        assert np.all((lo <= m1 / m0) & (m1 / m0 <= hi)), (name, m1 / m0)
        for j in (3, 4, 5):  # products zero by symmetry stay exactly zero
            if b[j] == 0.0:
                assert v[j] == 0.0
    m, R, r = p.m_rear_wheel, p.R, p.r
    derived = ((5 / 8 * r**2 + R**2 / 2) * m, (3 / 4 * r**2 + R**2) * m)
    if "I_rear_wheel" in sel:
        (d0, a0), (d1, a1) = base.I_rear_wheel, p.I_rear_wheel
        k_plane, k_axle = (a1 / 2) / (a0 / 2), (d1 - a1 / 2) / (d0 - a0 / 2)
        assert lo <= k_plane <= hi and lo <= k_axle <= hi
    else:
        assert p.I_rear_wheel == pytest.approx(derived, rel=1e-14)
    if "I_front_wheel" in sel:
        assert lo <= p.I_front_wheel / base.I_front_wheel <= hi
    else:
        assert p.I_front_wheel == pytest.approx(2 / 5 * p.m_front_wheel * r**2, rel=1e-14)


@settings(max_examples=300, derandomize=True, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), spread=st.floats(0.0, 0.95))
def test_always_valid_and_inside_the_spread(seed, spread):
    p = BicycleParameters.sample(seed, spread)
    assert isinstance(p, BicycleParameters)
    BicycleParameters(**dataclasses.asdict(p))  # passes validation again
    _check_factors(p, THESIS, spread, BicycleParameters.SAMPLE_FIELDS)
    for name in TENSORS:
        ev = np.linalg.eigvalsh(_tensor(getattr(p, name)))
        assert ev[0] > 0 and ev[2] <= ev[0] + ev[1] * (1 + 1e-12)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    fields=st.lists(st.sampled_from(ALL), min_size=1, max_size=6, unique=True),
)
def test_selected_fields_only(seed, fields):
    p = BicycleParameters.sample(seed, 0.3, fields=fields)
    _check_factors(p, THESIS, 0.3, fields)


def test_reproducible_and_documented_draw_order():
    a = BicycleParameters.sample(1234)
    assert a == BicycleParameters.sample(1234)
    assert a == BicycleParameters.sample(np.random.default_rng(1234))
    assert a == BicycleParameters.sample(np.int64(1234))
    assert a != BicycleParameters.sample(1235)
    # one Generator: consecutive draws differ, and each attempt uses exactly 23 numbers
    rng = np.random.default_rng(7)
    b1, b2 = BicycleParameters.sample(rng), BicycleParameters.sample(rng)
    assert b1 != b2
    ref = np.random.default_rng(7)
    ref.uniform(size=23)
    assert BicycleParameters.sample(ref) == b2
    assert sum(w for _, w in BicycleParameters.SAMPLE_LAYOUT) == 23
    assert [f.name for f in dataclasses.fields(BicycleParameters)] == [
        n for n, _ in BicycleParameters.SAMPLE_LAYOUT
    ]
    # the factors are the documented uniform draw, by position in SAMPLE_LAYOUT
    k = np.random.default_rng(99).uniform(0.8, 1.2, size=23)
    p = BicycleParameters.sample(99, 0.2)
    pos = {}
    i = 0
    for name, w in BicycleParameters.SAMPLE_LAYOUT:
        pos[name], i = i, i + w
    for name in ("wheelbase", "caster", "R", "r", "m_rear_frame", "z_front_frame"):
        assert getattr(p, name) == getattr(THESIS, name) * k[pos[name]]
    # selecting fewer fields leaves the factors of the others unchanged
    q = BicycleParameters.sample(99, 0.2, fields=["m_rear_frame", "caster"])
    assert q.m_rear_frame == p.m_rear_frame and q.caster == p.caster
    assert q.wheelbase == THESIS.wheelbase


def test_spread_zero_and_no_fields_return_base():
    base = THESIS.replace(m_rear_frame=7.0, I_front_wheel=2e-5)
    assert BicycleParameters.sample(3, 0.0, base=base) is base
    assert BicycleParameters.sample(3, 0, base=base) is base
    assert BicycleParameters.sample(3, 0.5, base=base, fields=[]) is base
    assert BicycleParameters.sample(3, 0.0) == THESIS


def test_wheel_inertias():
    # default wheel inertias follow the drawn mass and radii ...
    p = BicycleParameters.sample(5, 0.2)
    assert p.I_front_wheel == 2 / 5 * p.m_front_wheel * p.r**2
    # ... explicit ones in the base are kept unless named ...
    base = THESIS.replace(I_rear_wheel=(4e-4, 7e-4), I_front_wheel=2e-5)
    q = BicycleParameters.sample(5, 0.2, base=base)
    assert q.I_rear_wheel == base.I_rear_wheel and q.I_front_wheel == base.I_front_wheel
    assert q.R != base.R
    # ... and named ones are scaled, inside the spread and physical
    for seed in range(50):
        f = BicycleParameters.SAMPLE_FIELDS + ("I_rear_wheel", "I_front_wheel")
        w = BicycleParameters.sample(seed, 0.5, base=base, fields=f)
        _check_factors(w, base, 0.5, f)
        d, a = w.I_rear_wheel
        assert 0 < a <= 2 * d


def test_other_base():
    base = THESIS.replace(
        wheelbase=1.0, caster=math.radians(30), m_rear_frame=9.0, steer_damping=0.1
    )
    for seed in range(20):
        _check_factors(
            BicycleParameters.sample(seed, 0.25, base=base),
            base,
            0.25,
            BicycleParameters.SAMPLE_FIELDS,
        )


@pytest.mark.parametrize("spread", [0.9, 0.99])
def test_extreme_spread_works_or_fails_clearly(spread):
    ok = 0
    for seed in range(100):
        try:
            p = BicycleParameters.sample(seed, spread)
        except ValueError as e:
            assert f"spread {spread}" in str(e) and "100 attempts" in str(e)
        else:
            ok += 1
            _check_factors(p, THESIS, spread, BicycleParameters.SAMPLE_FIELDS)
    assert ok == 100  # r >= R rejects ~10 % of the draws at 0.9: 100 attempts always suffice


def test_attempt_bound_and_error():
    # a crown radius just below R: with fields=["r"], about half the draws give r >= R
    base = THESIS.replace(r=THESIS.R * (1 - 1e-9))
    failures = []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        try:
            BicycleParameters.sample(rng, 0.5, base=base, fields=["r"], max_attempts=3)
        except ValueError as e:
            failures.append((seed, str(e), rng))
    assert 5 < len(failures) < 50  # ~ 1/8 of the seeds fail three times
    seed, msg, rng = failures[0]
    assert msg.startswith("spread 0.5 produced no valid bicycle in 3 attempts")
    assert "r (crown radius" in msg and "smaller spread" in msg
    # a failing call consumed exactly max_attempts * 23 numbers
    ref = np.random.default_rng(seed)
    ref.uniform(size=3 * 23)
    assert rng.uniform() == ref.uniform()
    # the same seed succeeds with the default bound, and the result is valid
    p = BicycleParameters.sample(seed, 0.5, base=base, fields=["r"])
    assert p.r < p.R


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"spread": 1.0}, ValueError, r"spread must lie in \[0, 1\)"),
        ({"spread": -0.1}, ValueError, r"spread must lie in \[0, 1\)"),
        ({"spread": float("nan")}, ValueError, r"spread must lie in \[0, 1\)"),
        ({"spread": "0.2"}, TypeError, "spread must be a real number"),
        ({"spread": True}, TypeError, "spread must be a real number"),
        (
            {"fields": ["wheelbase", "mass"]},
            ValueError,
            "unknown field.*mass.*known: gravity, wheelbase, caster",
        ),
        ({"fields": "spokes"}, ValueError, "unknown field.*spokes"),
        ({"fields": [1]}, TypeError, "field names"),
        ({"fields": 3}, TypeError, "fields must be"),
        ({"base": {"R": 0.05}}, TypeError, "base must be a BicycleParameters"),
        ({"max_attempts": 0}, ValueError, "max_attempts"),
    ],
)
def test_argument_errors(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        BicycleParameters.sample(0, **kwargs)


@pytest.mark.parametrize(
    "rng", [None, 1.5, "0", True, np.random.RandomState(0), np.random.default_rng(0).bit_generator]
)
def test_rng_type_errors(rng):
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator or an int seed"):
        BicycleParameters.sample(rng)


def test_negative_seed():
    with pytest.raises(ValueError, match="non-negative"):
        BicycleParameters.sample(-1)


def test_single_field_string():
    p = BicycleParameters.sample(4, 0.2, fields="m_rear_frame")
    assert p.replace(m_rear_frame=THESIS.m_rear_frame) == THESIS
