"""Physical parameters of the Constant Pitch Angle (CPA) bicycle.

Symbols follow the thesis (Table 4.1 and lines 547-587 of its Appendix A listing):

===================  ==========  ==========================================================
field                thesis      meaning
===================  ==========  ==========================================================
gravity              grav        gravitational acceleration, m/s^2
wheelbase            w           distance between the contact points, m (constant)
caster               lambda      steering-axis tilt from the vertical, rad
R                    Rp          rear torus major radius (hub to crown centre), m
r                    rp          crown radius of the torus = radius of the front sphere, m
m_rear_wheel         m1          kg
m_rear_frame         m2          kg
x_rear_frame,        xb, zb      rear-frame centre of mass, upright, from the rear contact
z_rear_frame                     point: forward and up, m
I_rear_frame         sigma2      inertia tensor about its centre of mass in the rear-frame
                                 axes S_B (x from the hub towards the centre of mass,
                                 z up in the rear plane), kg m^2
m_front_frame        m3          kg
x_front_frame,       xh, zh      front-frame centre of mass, upright, m
z_front_frame
I_front_frame        sigma3      inertia tensor about its centre of mass in the front-frame
                                 axes S_D (z along the steering axis, x perpendicular to it
                                 in the front plane), kg m^2
m_front_wheel        m4          kg
I_rear_wheel         I1xx, I1yy  (diametral, axial); default: homogeneous torus
I_front_wheel        I4          default: homogeneous sphere, 2/5 m4 r^2
steer_damping        nu          viscous steer damping, N m s/rad (eq. 4.1)
===================  ==========  ==========================================================

Inertia tensors are given by their six independent entries ``(Ixx, Iyy, Izz, Ixy, Ixz, Iyz)``
as they appear *in the tensor* (the thesis's ``sigma`` matrices), not as products of inertia
with the opposite sign.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from . import checks
from .params_sample import (
    INERTIA_FIELDS,
    SAMPLE_ATTEMPTS,
    SAMPLE_FIELDS,
    SAMPLE_LAYOUT,
    as_generator,
    sample_fields,
    sample_near,
)
from .params_sample import inertia_tensor as _tensor

__all__ = ["BicycleParameters", "KERNEL_PARAMETERS", "KERNEL_INDEX", "as_parameters"]

#: The symbols of the derivation, in the order of the generated kernel's parameter vector.
#: Defined here, at the bottom of the layers: the derivation (``cpa_gym.model.derive``) reads
#: it and writes it into the generated kernel, and ``numeric_vector`` fills it.
KERNEL_PARAMETERS = (
    "g",
    "w",
    "lam",
    "R",
    "r",
    "m1",
    "I1x",
    "I1y",
    "m2",
    "phi",
    "l2",
    "I2xx",
    "I2yy",
    "I2zz",
    "I2xy",
    "I2xz",
    "I2yz",
    "m3",
    "ws",
    "l3",
    "h3",
    "I3xx",
    "I3yy",
    "I3zz",
    "I3xy",
    "I3xz",
    "I3yz",
    "m4",
    "I4",
    "nu",
)
#: Position of each symbol in the kernel's parameter vector.
KERNEL_INDEX = {name: i for i, name in enumerate(KERNEL_PARAMETERS)}


@dataclasses.dataclass(frozen=True)
class BicycleParameters:
    """Parameters of the CPA bicycle; validated on construction (``ValueError`` names the field)."""

    gravity: float = 9.81
    wheelbase: float = 0.750
    caster: float = math.radians(20.0)
    R: float = 0.05
    r: float = 0.01
    m_rear_wheel: float = 0.35
    m_rear_frame: float = 6.425
    x_rear_frame: float = 0.5044
    z_rear_frame: float = 0.4279
    I_rear_frame: tuple = (0.06460, 2.59262, 2.54642, 0.0, 0.23102, 0.0)
    m_front_frame: float = 2.412
    x_front_frame: float = 0.7338
    z_front_frame: float = 0.3022
    I_front_frame: tuple = (0.03797, 0.03807, 0.00185, 0.0, -0.00393, 0.0)
    m_front_wheel: float = 0.3
    I_rear_wheel: tuple | None = None
    I_front_wheel: float | None = None
    steer_damping: float = 0.0

    # ------------------------------------------------------------------ construction
    @classmethod
    def thesis(cls, **overrides) -> BicycleParameters:
        """The example bicycle of Table 4.1 / Appendix A (steer damping 0)."""
        return cls(**overrides)

    def replace(self, **changes) -> BicycleParameters:
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)

    def __post_init__(self):
        """Convert every field to float (tensors to tuples) and validate the bicycle."""
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in INERTIA_FIELDS:
                set_(f.name, self._as_floats(f.name, v, 6))
            elif f.name == "I_rear_wheel":
                if v is not None:
                    set_(f.name, self._as_floats(f.name, v, 2))
            elif f.name == "I_front_wheel":
                if v is not None:
                    set_(f.name, self._as_float(f.name, v))
            else:
                set_(f.name, self._as_float(f.name, v))
        try:
            if self.I_rear_wheel is None:
                m, R, r = self.m_rear_wheel, self.R, self.r
                set_("I_rear_wheel", ((5 / 8 * r**2 + R**2 / 2) * m, (3 / 4 * r**2 + R**2) * m))
            if self.I_front_wheel is None:
                set_("I_front_wheel", 2 / 5 * self.m_front_wheel * self.r**2)
        except OverflowError:
            raise ValueError(
                f"R, r or the wheel masses are too large: the default wheel "
                f"inertias overflow (R={self.R}, r={self.r})"
            ) from None
        self._validate()

    @staticmethod
    def _as_float(name, v):
        return checks.real(name, v)

    @classmethod
    def _as_floats(cls, name, v, n):
        try:
            seq = tuple(v)
        except TypeError:
            raise TypeError(f"{name} must be a sequence of {n} numbers") from None
        if len(seq) != n:
            raise ValueError(f"{name} must have {n} entries, got {len(seq)}")
        return tuple(cls._as_float(f"{name}[{i}]", x) for i, x in enumerate(seq))

    def _validate(self):
        for name in (
            "gravity",
            "wheelbase",
            "R",
            "r",
            "m_rear_wheel",
            "m_rear_frame",
            "m_front_frame",
            "m_front_wheel",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.steer_damping < 0:
            raise ValueError(f"steer_damping must be non-negative, got {self.steer_damping}")
        if not -math.pi / 2 < self.caster < math.pi / 2:
            raise ValueError(f"caster must lie in (-pi/2, pi/2) rad, got {self.caster}")
        if self.r >= self.R:
            raise ValueError(
                f"r (crown radius {self.r}) must be smaller than R ({self.R}): "
                "the rear wheel must be a ring torus"
            )
        if self.wheelbase <= self.R + 2 * self.r:
            raise ValueError(
                f"wheelbase {self.wheelbase} too short: the front sphere would "
                f"overlap the rear wheel (needs > R + 2r = {self.R + 2 * self.r})"
            )
        if self.x_rear_frame <= 0:
            raise ValueError(
                "x_rear_frame must be positive: the rear-frame axis S_B is defined "
                "from the hub towards the rear-frame centre of mass"
            )
        for name in ("z_rear_frame", "z_front_frame"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"{name} must be above the ground (> 0), got {getattr(self, name)}"
                )
        for name in INERTIA_FIELDS:
            self._check_tensor(name, _tensor(getattr(self, name)))
        iyy, ixx = self.I_rear_wheel[1], self.I_rear_wheel[0]
        if ixx <= 0 or iyy <= 0:
            raise ValueError(
                f"I_rear_wheel must be positive, got {self.I_rear_wheel} (the "
                "default is the homogeneous torus of m_rear_wheel, R and r)"
            )
        if iyy > 2 * ixx * (1 + 1e-12):
            raise ValueError(
                f"I_rear_wheel violates the triangle inequality: axial {iyy} > 2 x diametral {ixx}"
            )
        if self.I_front_wheel <= 0:
            raise ValueError(
                f"I_front_wheel must be positive, got {self.I_front_wheel} (the "
                "default is the homogeneous sphere, 2/5 m_front_wheel r^2)"
            )
        if abs(math.cos(self.epsilon)) < 1e-6:
            raise ValueError(
                "caster and rear-frame pitch give a steering axis parallel to the "
                "rear-frame axis (cos(caster - pitch) = 0): geometry cannot be built"
            )

    @staticmethod
    def _check_tensor(name, t):
        ev = np.linalg.eigvalsh(t)
        if ev[0] <= 0:
            raise ValueError(f"{name} must be positive definite, principal moments {ev}")
        tol = 1e-12 * ev.sum()
        if ev[2] > ev[0] + ev[1] + tol:
            raise ValueError(f"{name} violates the triangle inequality: principal moments {ev}")

    # ------------------------------------------------------------------ derived quantities
    @property
    def pitch(self) -> float:
        """phi: constant pitch of the rear-frame axis x_B (through the rear-frame mass centre)."""
        return math.atan2(self.z_rear_frame - (self.R + self.r), self.x_rear_frame)

    @property
    def epsilon(self) -> float:
        """Reduced caster angle, lambda - phi."""
        return self.caster - self.pitch

    @property
    def l(self) -> float:  # noqa: E743  (the thesis's name for |BC|)
        """|BC|: hub B to the steering axis along x_B (thesis line 559)."""
        lam, eps = self.caster, self.epsilon
        return (-self.R * math.sin(lam) + self.wheelbase * math.cos(lam)) / math.cos(eps)

    @property
    def b(self) -> float:
        """|CE|: from C down the steering axis to the sphere centre E (thesis line 560)."""
        phi, eps = self.pitch, self.epsilon
        return (self.R * math.cos(phi) + self.wheelbase * math.sin(phi)) / math.cos(eps)

    @property
    def l2(self) -> float:
        """Distance from the hub to the rear-frame centre of mass along x_B (d2 = 0)."""
        return math.hypot(self.x_rear_frame, self.z_rear_frame - (self.R + self.r))

    @property
    def trail(self) -> float:
        """Trail of the consistent geometry: the steering axis meets the ground r tan(lambda)
        ahead of the front contact."""
        return self.r * math.tan(self.caster)

    @property
    def total_mass(self) -> float:
        """Total mass of the four bodies (kg)."""
        return self.m_rear_wheel + self.m_rear_frame + self.m_front_frame + self.m_front_wheel

    def steer_pivot(self, steer_axis: str = "consistent") -> float:
        """Distance from the hub B to the steering axis, measured perpendicular to the axis in the
        rear plane. ``consistent``: the axis passes through the sphere centre E; ``appendix``: the
        Appendix A listing's ``w cos(lambda)``, which misses E by R sin(lambda)."""
        if steer_axis == "consistent":
            return self.wheelbase * math.cos(self.caster) - self.R * math.sin(self.caster)
        checks.steer_axis(steer_axis)
        return self.wheelbase * math.cos(self.caster)

    def front_frame_offsets(self, steer_axis: str = "consistent") -> tuple[float, float]:
        """(l3, h3): front-frame mass centre from the pivot point, along x_D and the steering
        axis z_D, so that it sits at (x_front_frame, z_front_frame) upright (lines 573-578)."""
        lam = self.caster
        ws = self.steer_pivot(steer_axis)
        bs = ws * math.cos(lam)
        ks = self.R + self.r + ws * math.sin(lam)
        dx, dz = self.x_front_frame - bs, self.z_front_frame - ks
        return dx * math.cos(lam) + dz * math.sin(lam), -dx * math.sin(lam) + dz * math.cos(lam)

    def numeric_vector(self, steer_axis: str = "consistent") -> np.ndarray:
        """Flat float64 array in the order of the generated kernel's parameter vector
        (``KERNEL_PARAMETERS``)."""
        l3, h3 = self.front_frame_offsets(steer_axis)
        I1 = self.I_rear_wheel
        assert I1 is not None  # __post_init__ fills the default
        vals = {
            "g": self.gravity,
            "w": self.wheelbase,
            "lam": self.caster,
            "R": self.R,
            "r": self.r,
            "m1": self.m_rear_wheel,
            "I1x": I1[0],
            "I1y": I1[1],
            "m2": self.m_rear_frame,
            "phi": self.pitch,
            "l2": self.l2,
            "m3": self.m_front_frame,
            "ws": self.steer_pivot(steer_axis),
            "l3": l3,
            "h3": h3,
            "m4": self.m_front_wheel,
            "I4": self.I_front_wheel,
            "nu": self.steer_damping,
        }
        for pre, tens in (("I2", self.I_rear_frame), ("I3", self.I_front_frame)):
            for k, v in zip(("xx", "yy", "zz", "xy", "xz", "yz"), tens, strict=False):
                vals[pre + k] = v
        return np.array([vals[n] for n in KERNEL_PARAMETERS], dtype=np.float64)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """Field name -> value (tensors as lists): the JSON layout of ``save_json``."""
        d = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: dict) -> BicycleParameters:
        """The parameters of a ``to_dict`` mapping; unknown keys are a ValueError."""
        if not isinstance(d, dict):
            raise TypeError(f"parameters must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown parameter field(s): {', '.join(unknown)}")
        return cls(**d)

    def save_json(self, path: str | os.PathLike) -> None:
        """Write the parameters to ``path`` as JSON (``to_dict``)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load_json(cls, path: str | os.PathLike) -> BicycleParameters:
        """The parameters of a JSON file written by ``save_json``."""
        try:
            d = json.loads(Path(path).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(d)

    @classmethod
    def preset(cls, name: str) -> BicycleParameters:
        """The parameters of the named preset ("thesis")."""
        presets = {"thesis": cls.thesis}
        if name not in presets:
            raise ValueError(f"unknown parameter preset {name!r}; known: {sorted(presets)}")
        return presets[name]()

    # ------------------------------------------------------------------ random bicycles
    #: Fields that ``sample`` perturbs by default: masses, centre-of-mass positions, inertia
    #: tensors, wheelbase, caster, R and r (not gravity, steer damping or the wheel inertias).
    SAMPLE_FIELDS = SAMPLE_FIELDS
    #: Layout of the factor vector that ``sample`` draws at every attempt: (field, number of
    #: factors), in this order, for every field whether selected or not (23 factors).
    SAMPLE_LAYOUT = SAMPLE_LAYOUT
    #: Attempts ``sample`` makes before it gives up on a spread.
    SAMPLE_ATTEMPTS = SAMPLE_ATTEMPTS

    @classmethod
    def sample(
        cls,
        rng: np.random.Generator | int,
        spread: float = 0.2,
        base: BicycleParameters | None = None,
        fields: Iterable[str] | None = None,
        *,
        max_attempts: int = SAMPLE_ATTEMPTS,
    ) -> BicycleParameters:
        """A random bicycle near ``base`` (default: the thesis bicycle).

        Every selected field (``fields``, default ``SAMPLE_FIELDS``; any field name may be
        given) is scaled by its own factor drawn uniformly from [1 - spread, 1 + spread);
        unselected fields keep the base's values exactly. The caster is scaled as an angle.
        ``spread`` must lie in [0, 1); ``spread == 0`` (or no fields) returns ``base`` itself
        and draws nothing.

        Inertia tensors (``I_rear_frame``, ``I_front_frame``) get three factors, one per
        principal *second moment* of the body's mass distribution (the eigenvalues of
        S = tr(I)/2 - I, in ascending order), with the principal axes kept: the body is
        stretched or squeezed along its own principal axes, and I' = tr(S') - S'. Since the
        second moments stay positive, every drawn tensor is positive definite and satisfies
        the triangle inequality, products of inertia follow the axes (a product that is zero
        in the base stays exactly zero), and each principal moment of inertia, a sum of two
        second moments, changes by a factor between its two factors, so also inside
        [1 - spread, 1 + spread].

        Wheel inertias: if the base's are the defaults (homogeneous torus and sphere derived
        from the wheel masses, R and r), they are recomputed from the drawn masses and radii,
        unless ``fields`` names them. Named explicitly, ``I_front_wheel`` gets one factor and
        ``I_rear_wheel`` two, on the torus's second moments in its plane (I_axial / 2) and
        along its axle (I_diametral - I_axial / 2), the same way as the tensors. A base with
        non-default wheel inertias keeps them unless they are named.

        Draw order (stable; the environments draw a bicycle from each episode's seed): each
        attempt makes exactly one call ``rng.uniform(1 - spread, 1 + spread, size=23)`` whose
        entries are assigned by ``SAMPLE_LAYOUT``, the same positions whether a field is
        selected or not (so selecting fewer fields leaves the others' factors unchanged). A
        draw that fails validation is discarded and redrawn, up to ``max_attempts`` times;
        then ``ValueError`` names the spread. The same generator state (or the same integer
        seed, passed to ``numpy.random.default_rng``) gives the same bicycle.

        ``rng``: a ``numpy.random.Generator`` (advanced in place) or a non-negative int seed;
        anything else is a ``TypeError``.
        """
        spread, base, selected, rng = cls._sample_arguments(rng, spread, base, fields, max_attempts)
        return sample_near(base, rng, spread, selected, max_attempts)

    @classmethod
    def _sample_arguments(cls, rng, spread, base, fields, max_attempts):
        """``sample``'s arguments checked: (spread, base, the selected fields, generator)."""
        if not checks.is_real(spread):
            raise TypeError(f"spread must be a real number, got {type(spread).__name__}")
        spread = float(spread)
        if not 0.0 <= spread < 1.0:
            raise ValueError(f"spread must lie in [0, 1), got {spread}")
        if base is None:
            base = cls.thesis()
        elif not isinstance(base, BicycleParameters):
            raise TypeError(f"base must be a BicycleParameters or None, got {type(base).__name__}")
        fields = sample_fields(fields)
        if not checks.is_integer(max_attempts) or max_attempts < 1:
            raise ValueError(f"max_attempts must be a positive integer, got {max_attempts!r}")
        return spread, base, set(fields), as_generator(rng)


def as_parameters(
    params: BicycleParameters | str | None, prefix: str = "params: "
) -> BicycleParameters:
    """The ``BicycleParameters`` of ``params``: itself, a preset's (by name) or the thesis
    bicycle's (None); an unknown preset's ``ValueError`` starts with ``prefix``."""
    if params is None:
        return BicycleParameters.thesis()
    if isinstance(params, str):
        if not prefix:
            return BicycleParameters.preset(params)
        try:
            return BicycleParameters.preset(params)
        except ValueError as e:
            raise ValueError(f"{prefix}{e}") from None
    if isinstance(params, BicycleParameters):
        return params
    raise TypeError(
        f"params must be a BicycleParameters, a preset name or None, got {type(params).__name__}"
    )
