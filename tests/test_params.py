import dataclasses
import math

import numpy as np
import pytest

from cpa_gym import BicycleParameters


def test_thesis_values_match_table_4_1():
    p = BicycleParameters.thesis()
    assert p.wheelbase == 0.750 and p.caster == pytest.approx(math.radians(20))
    assert (p.R, p.r) == (0.05, 0.01)
    assert (p.m_rear_wheel, p.m_rear_frame, p.m_front_frame, p.m_front_wheel) == (
        0.35,
        6.425,
        2.412,
        0.3,
    )
    assert (p.x_rear_frame, p.z_rear_frame) == (0.5044, 0.4279)
    assert (p.x_front_frame, p.z_front_frame) == (0.7338, 0.3022)
    assert p.I_rear_frame == (0.06460, 2.59262, 2.54642, 0.0, 0.23102, 0.0)
    assert p.I_front_frame == (0.03797, 0.03807, 0.00185, 0.0, -0.00393, 0.0)
    # Appendix lines 553-554 and 586: homogeneous torus and sphere.
    assert p.I_rear_wheel == pytest.approx(
        ((5 / 8 * 1e-4 + 0.5 * 0.0025) * 0.35, (3 / 4 * 1e-4 + 0.0025) * 0.35)
    )
    assert p.I_front_wheel == pytest.approx(2 / 5 * 1e-4 * 0.3)
    assert p.steer_damping == 0.0


def test_derived_geometry_closes_the_cpa_loop():
    """Eq. 3.6 and w = l cos(phi) + b sin(lambda): the sphere centre sits at height r, a
    wheelbase ahead, for the l and b of the appendix listing."""
    p = BicycleParameters.thesis()
    phi, lam = p.pitch, p.caster
    assert p.R + p.l * math.sin(phi) - p.b * math.cos(lam) == pytest.approx(0, abs=1e-15)
    assert p.l * math.cos(phi) + p.b * math.sin(lam) == pytest.approx(p.wheelbase, abs=1e-15)
    assert p.epsilon == pytest.approx(lam - phi)
    assert p.trail == pytest.approx(0.01 * math.tan(lam))
    # l2 along x_B reaches the rear-frame mass centre.
    assert p.l2 * math.cos(phi) == pytest.approx(p.x_rear_frame)
    assert p.R + p.r + p.l2 * math.sin(phi) == pytest.approx(p.z_rear_frame)


@pytest.mark.parametrize("axis", ["consistent", "appendix"])
def test_front_frame_offsets_put_its_mass_centre_at_xh_zh(axis):
    p = BicycleParameters.thesis()
    lam = p.caster
    ws = p.steer_pivot(axis)
    l3, h3 = p.front_frame_offsets(axis)
    px, pz = ws * math.cos(lam), p.R + p.r + ws * math.sin(lam)
    assert px + l3 * math.cos(lam) - h3 * math.sin(lam) == pytest.approx(p.x_front_frame)
    assert pz + l3 * math.sin(lam) + h3 * math.cos(lam) == pytest.approx(p.z_front_frame)


def test_appendix_pivot_matches_listing_lines_573_578():
    p = BicycleParameters.thesis()
    lam = p.caster
    ws = p.wheelbase * math.cos(lam)
    ks, bs = p.R + p.r + ws * math.sin(lam), ws * math.cos(lam)
    l3 = (p.x_front_frame - bs) * math.cos(lam) + (p.z_front_frame - ks) * math.sin(lam)
    h3 = -(p.x_front_frame - bs) * math.sin(lam) + (p.z_front_frame - ks) * math.cos(lam)
    assert p.front_frame_offsets("appendix") == pytest.approx((l3, h3), abs=1e-15)


def test_json_roundtrip(tmp_path):
    p = BicycleParameters.thesis(steer_damping=0.2, wheelbase=0.8)
    f = tmp_path / "bike.json"
    p.save_json(f)
    assert BicycleParameters.load_json(f) == p


def test_json_errors(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        BicycleParameters.load_json(f)
    with pytest.raises(ValueError, match="wheel_base"):
        BicycleParameters.from_dict({"wheel_base": 1.0})


@pytest.mark.parametrize(
    "field",
    [
        "gravity",
        "wheelbase",
        "R",
        "r",
        "m_rear_wheel",
        "m_rear_frame",
        "m_front_frame",
        "m_front_wheel",
    ],
)
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_scalars_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        BicycleParameters.thesis(**{field: value})


@pytest.mark.parametrize(
    "field,value",
    [
        ("caster", math.pi / 2),
        ("caster", -2.0),
        ("steer_damping", -0.1),
        ("z_rear_frame", -0.1),
        ("z_front_frame", 0.0),
        ("x_rear_frame", -0.2),
        ("wheelbase", 0.06),
        ("I_front_wheel", -1.0),
        ("I_rear_wheel", (1.0, 3.0)),
        ("I_rear_frame", (1.0, 1.0, 1.0, 2.0, 0.0, 0.0)),  # not positive definite
        ("I_front_frame", (0.1, 0.1, 0.5, 0.0, 0.0, 0.0)),  # triangle inequality
        ("I_front_frame", (0.1, 0.1)),  # wrong length
        ("m_front_frame", float("nan")),
        ("R", float("inf")),
    ],
)
def test_invalid_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        BicycleParameters.thesis(**{field: value})


def test_ring_torus_required():
    with pytest.raises(ValueError, match=r"\br\b.*R"):
        BicycleParameters.thesis(r=0.06)


def test_wrong_types_raise_type_error():
    with pytest.raises(TypeError, match="wheelbase"):
        BicycleParameters.thesis(wheelbase="long")
    with pytest.raises(TypeError, match="caster"):
        BicycleParameters.thesis(caster=True)


def test_frozen():
    p = BicycleParameters.thesis()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.wheelbase = 1.0
    assert np.isfinite(p.numeric_vector()).all()


def test_preset_unknown():
    with pytest.raises(ValueError, match="preset"):
        BicycleParameters.preset("nope")


def test_parameter_order_has_one_home():
    """params.KERNEL_PARAMETERS is what the derivation reads and what it wrote into the
    three generated kernels."""
    from cpa_gym.model import _kernel, _kernel_casadi, _kernel_lanes
    from cpa_gym.params import KERNEL_PARAMETERS

    assert (
        _kernel.PARAMETERS
        == KERNEL_PARAMETERS
        == _kernel_lanes.PARAMETERS
        == _kernel_casadi.PARAMETERS
    )
    sympy = pytest.importorskip("sympy")  # noqa: F841
    from cpa_gym.model import symbols

    assert symbols.PARAMETERS is KERNEL_PARAMETERS
