"""Random bicycles near a base parameter set: the draws of ``BicycleParameters.sample``
(whose docstring is their contract), kept apart from the parameter set itself.

The functions here know the fields by name and build every draw with ``dataclasses.replace``
(which validates it), so this module does not import ``cpa_gym.params``, which calls it.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from . import checks

__all__ = [
    "SAMPLE_FIELDS",
    "SAMPLE_LAYOUT",
    "SAMPLE_ATTEMPTS",
    "INERTIA_FIELDS",
    "inertia_tensor",
    "sample_fields",
    "as_generator",
    "sample_near",
]

#: Fields that ``sample`` perturbs by default: masses, centre-of-mass positions, inertia
#: tensors, wheelbase, caster, R and r (not gravity, steer damping or the wheel inertias).
SAMPLE_FIELDS = (
    "wheelbase",
    "caster",
    "R",
    "r",
    "m_rear_wheel",
    "m_rear_frame",
    "x_rear_frame",
    "z_rear_frame",
    "I_rear_frame",
    "m_front_frame",
    "x_front_frame",
    "z_front_frame",
    "I_front_frame",
    "m_front_wheel",
)
#: Layout of the factor vector that ``sample`` draws at every attempt: (field, number of
#: factors), in this order, for every field whether selected or not (23 factors).
SAMPLE_LAYOUT = (
    ("gravity", 1),
    ("wheelbase", 1),
    ("caster", 1),
    ("R", 1),
    ("r", 1),
    ("m_rear_wheel", 1),
    ("m_rear_frame", 1),
    ("x_rear_frame", 1),
    ("z_rear_frame", 1),
    ("I_rear_frame", 3),
    ("m_front_frame", 1),
    ("x_front_frame", 1),
    ("z_front_frame", 1),
    ("I_front_frame", 3),
    ("m_front_wheel", 1),
    ("I_rear_wheel", 2),
    ("I_front_wheel", 1),
    ("steer_damping", 1),
)
#: Attempts ``sample`` makes before it gives up on a spread.
SAMPLE_ATTEMPTS = 100
#: The fields that hold an inertia tensor (six entries each).
INERTIA_FIELDS = ("I_rear_frame", "I_front_frame")


@functools.lru_cache(maxsize=64)
def _second_moments(c: tuple):
    """(tensor, principal second moments, principal axes) of inertia entries ``c``: cached,
    because ``sample`` scales the same base tensors at every draw."""
    t = inertia_tensor(c)
    s, V = np.linalg.eigh(np.trace(t) / 2 * np.eye(3) - t)
    for a in (t, s, V):
        a.setflags(write=False)
    return t, s, V


def inertia_tensor(c):
    """The symmetric 3 x 3 tensor of the six entries (Ixx, Iyy, Izz, Ixy, Ixz, Iyz)."""
    ixx, iyy, izz, ixy, ixz, iyz = c
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


def sample_fields(fields) -> tuple:
    """``sample``'s ``fields`` as a tuple of known field names."""
    known = tuple(name for name, _ in SAMPLE_LAYOUT)
    if fields is None:
        fields = SAMPLE_FIELDS
    elif isinstance(fields, str):
        fields = (fields,)
    try:
        fields = tuple(fields)
    except TypeError:
        raise TypeError(
            f"fields must be a sequence of field names or None, got {type(fields).__name__}"
        ) from None
    for name in fields:
        if not isinstance(name, str):
            raise TypeError(f"fields must be field names (str), got {name!r}")
    unknown = sorted(set(fields) - set(known))
    if unknown:
        raise ValueError(
            f"unknown field(s) to sample: {', '.join(unknown)}; known: {', '.join(known)}"
        )
    return fields


def as_generator(rng) -> np.random.Generator:
    """``sample``'s ``rng``: a ``numpy.random.Generator`` as it is, a non-negative int as the
    seed of a new one; anything else is a ``TypeError``."""
    if checks.is_integer(rng):
        if rng < 0:
            raise ValueError(f"a seed must be a non-negative integer, got {rng}")
        rng = np.random.default_rng(int(rng))
    elif not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator or an int seed, got {type(rng).__name__}"
        )
    return rng


def sample_near(base, rng, spread: float, selected: set, max_attempts: int):
    """A random bicycle near ``base``: the ``selected`` fields scaled by factors drawn from
    ``rng`` with ``spread`` (checked arguments, ``BicycleParameters.sample``), redrawn up to
    ``max_attempts`` times until the bicycle is valid."""
    if spread == 0.0 or not selected:
        return base
    derived_rear, derived_front = _derived_wheels(base, selected)
    size = sum(width for _, width in SAMPLE_LAYOUT)
    last = None
    for _ in range(int(max_attempts)):
        changes = _scaled_fields(base, selected, rng.uniform(1.0 - spread, 1.0 + spread, size=size))
        if derived_rear:
            changes["I_rear_wheel"] = None
        if derived_front:
            changes["I_front_wheel"] = None
        try:
            return dataclasses.replace(base, **changes)
        except ValueError as e:
            last = e
    raise ValueError(
        f"spread {spread} produced no valid bicycle in {max_attempts} "
        f"attempts (fields: {', '.join(sorted(selected))}); last violation: "
        f"{last}. Use a smaller spread or fewer fields."
    )


def _derived_wheels(base, selected) -> tuple[bool, bool]:
    """Whether the rear and front wheel inertias are recomputed from the drawn bicycle:
    not named in ``selected``, and the base's are the defaults."""
    m1, R, r = base.m_rear_wheel, base.R, base.r
    derived_rear = "I_rear_wheel" not in selected and all(
        math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
        for a, b in zip(
            base.I_rear_wheel,
            ((5 / 8 * r**2 + R**2 / 2) * m1, (3 / 4 * r**2 + R**2) * m1),
            strict=False,
        )
    )
    derived_front = "I_front_wheel" not in selected and math.isclose(
        base.I_front_wheel, 2 / 5 * base.m_front_wheel * r**2, rel_tol=1e-12, abs_tol=0.0
    )
    return derived_rear, derived_front


def _scaled_fields(base, selected, k) -> dict:
    """The selected fields of ``base`` scaled by the factors ``k`` (``SAMPLE_LAYOUT``)."""
    changes, i = {}, 0
    for name, width in SAMPLE_LAYOUT:
        f, i = k[i : i + width], i + width
        if name not in selected:
            continue
        v = getattr(base, name)
        if name in INERTIA_FIELDS:
            changes[name] = _scale_tensor(v, f)
        elif name == "I_rear_wheel":
            changes[name] = _scale_wheel(v, f)
        else:
            changes[name] = v * float(f[0])
    return changes


def _scale_tensor(c, f) -> tuple:
    """Scale the principal second moments of the tensor ``c`` (six entries) by ``f``
    (three factors, ascending second moments), keeping the principal axes."""
    t, s, V = _second_moments(tuple(c))
    S = (V * (s * np.asarray(f, dtype=float))) @ V.T
    t2 = np.trace(S) * np.eye(3) - S
    out = [t2[0, 0], t2[1, 1], t2[2, 2], t2[0, 1], t2[0, 2], t2[1, 2]]
    tol = 1e-12 * float(np.trace(t))
    for j in (3, 4, 5):  # a product zero by symmetry stays zero (not rounding noise)
        if c[j] == 0.0 and abs(out[j]) <= tol:
            out[j] = 0.0
    return tuple(float(x) for x in out)


def _scale_wheel(c, f) -> tuple:
    """Scale an axisymmetric wheel's (diametral, axial) moments through its second
    moments in its plane (factor ``f[0]``) and along its axle (``f[1]``)."""
    diam, axial = c
    s_plane, s_axle = axial / 2, diam - axial / 2
    return (f[0] * s_plane + f[1] * s_axle, 2 * f[0] * s_plane)
