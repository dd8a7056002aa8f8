"""Vehicle parameters of the quadrotor model: the symbols of the paper's eqs. 7-8 (m, g, Ix..Iz,
l, b, d, K1..K6) plus what a real vehicle adds (rotor-speed limits, motor time constant, layout).

The paper's Table 1 did not survive extraction; ``configs/vehicles/paper.yaml`` holds an ASSUMED
textbook set, ``configs/vehicles/z410.yaml`` a real Z410 with every value's source.

Thrust map for normalised thrust (PX4 with THR_MDL_FAC = 1 style, design.md):
``thrust_n = thrust_norm * max_thrust_n`` with ``max_thrust_n = 4 b w_max^2``, so
``hover_thrust_norm = m g / max_thrust_n``.

YAML keys of a vehicle file are exactly the field names of :class:`VehicleParams` (all required),
plus an optional free-text ``notes``. Units and allowed ranges (checked by ``__post_init__``, which
raises ``ParameterError`` naming the key):

======================  ============================  ==========================================
key                     unit / type                   allowed
======================  ============================  ==========================================
name                    string                        non-empty
mass_kg                 kg                            > 0
g                       m/s^2 (gravity)               > 0
inertia                 [Ix, Iy, Iz] kg m^2           3 numbers, each > 0; each <= sum of the
                                                      other two (+1 %: a rigid body's triangle
                                                      inequality)
arm_m                   m, centre to rotor axis       > 0
layout                  string                        "+" or "x" (see mixer.py for rotor order)
thrust_coeff            b, N s^2 (T_i = b w_i^2)      > 0
torque_coeff            d, N m s^2 (Q_i = d w_i^2)    > 0
rotor_min_rad_s         rad/s, idle rotor speed       >= 0
rotor_max_rad_s         rad/s, full-throttle speed    > rotor_min_rad_s
motor_tau_s             s, first-order motor lag      >= 0 (0: rotors follow at once)
drag_linear             [K1, K2, K3] N s/m            3 numbers, each >= 0 (earth frame, eq. 7)
drag_angular            [K4, K5, K6] N m s            3 numbers, each >= 0 (body frame, eq. 7)
======================  ============================  ==========================================

and one optional key:

======================  ============================  ==========================================
thrust_model            string                        "rotor_speed_squared" (default): T_i =
                                                      b w_i^2, Q_i = d w_i^2 (eq. 8); "linear":
                                                      thrust and torque linear in the motor
                                                      command (PX4 SIH: T_i = T_max u_i), with
                                                      u_i = w_i / rotor_max_rad_s, so
                                                      T_i = b w_max w_i, Q_i = d w_max w_i
======================  ============================  ==========================================

Under ``linear`` the rotor "speed" is the motor command scaled by ``rotor_max_rad_s`` (a nominal
full-command speed: SIH models no rotor speed), so ``b w_max^2`` is still the per-rotor thrust at
full command (SIH_T_MAX), ``d w_max^2`` the reaction torque there (SIH_Q_MAX), and the motor lag
``motor_tau_s`` acts on the command (SIH_T_TAU). ``rotor_effect`` maps a speed to what eq. 8
multiplies (w^2, or w_max w); every derived quantity below goes through it.

The vehicle must be able to hover: ``max_thrust_n > mass_kg * g``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from companion.core.errors import ParameterError

LAYOUTS = ("+", "x")
THRUST_MODELS = ("rotor_speed_squared", "linear")

_VECTOR_FIELDS = ("inertia", "drag_linear", "drag_angular")
_OPTIONAL_FIELDS = {"thrust_model": "rotor_speed_squared"}     # key -> default


def _vec3(name: str, value: Any, minimum: float, strict: bool) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, "a list of 3 numbers", value) from None
    if a.shape != (3,):
        raise ParameterError(name, "a list of 3 numbers", value)
    bad = ~np.isfinite(a) | ((a <= minimum) if strict else (a < minimum))
    if bad.any():
        rel = ">" if strict else ">="
        raise ParameterError(name, f"3 numbers, each {rel} {minimum:g}", a.tolist())
    a.setflags(write=False)
    return a


def _number(name: str, value: Any, minimum: float, strict: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(name, "a number", value)
    v = float(value)
    if not math.isfinite(v) or (v <= minimum if strict else v < minimum):
        rel = ">" if strict else ">="
        raise ParameterError(name, f"a number {rel} {minimum:g}", value)
    return v


@dataclass(frozen=True, eq=False)
class VehicleParams:
    """The model's parameters; see the module docstring for units and ranges.

    Vectors (``inertia``, ``drag_linear``, ``drag_angular``) are read-only float64 arrays of shape
    (3,); lists are accepted and converted.
    """

    name: str
    mass_kg: float
    g: float
    inertia: np.ndarray
    arm_m: float
    layout: str
    thrust_coeff: float
    torque_coeff: float
    rotor_min_rad_s: float
    rotor_max_rad_s: float
    motor_tau_s: float
    drag_linear: np.ndarray
    drag_angular: np.ndarray
    thrust_model: str = "rotor_speed_squared"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("name", "a non-empty string", self.name)
        if self.thrust_model not in THRUST_MODELS:
            raise ParameterError("thrust_model", f"one of {', '.join(THRUST_MODELS)}", self.thrust_model)
        if self.layout not in LAYOUTS:
            raise ParameterError("layout", "one of '+', 'x'", self.layout)
        s = object.__setattr__
        s(self, "mass_kg", _number("mass_kg", self.mass_kg, 0.0, True))
        s(self, "g", _number("g", self.g, 0.0, True))
        s(self, "arm_m", _number("arm_m", self.arm_m, 0.0, True))
        s(self, "thrust_coeff", _number("thrust_coeff", self.thrust_coeff, 0.0, True))
        s(self, "torque_coeff", _number("torque_coeff", self.torque_coeff, 0.0, True))
        s(self, "rotor_min_rad_s", _number("rotor_min_rad_s", self.rotor_min_rad_s, 0.0, False))
        s(self, "rotor_max_rad_s", _number("rotor_max_rad_s", self.rotor_max_rad_s, 0.0, True))
        s(self, "motor_tau_s", _number("motor_tau_s", self.motor_tau_s, 0.0, False))
        s(self, "inertia", _vec3("inertia", self.inertia, 0.0, True))
        s(self, "drag_linear", _vec3("drag_linear", self.drag_linear, 0.0, False))
        s(self, "drag_angular", _vec3("drag_angular", self.drag_angular, 0.0, False))
        if self.rotor_max_rad_s <= self.rotor_min_rad_s:
            raise ParameterError("rotor_max_rad_s", f"a number > rotor_min_rad_s ({self.rotor_min_rad_s:g})",
                                 self.rotor_max_rad_s)
        i = self.inertia
        for k in range(3):
            if i[k] > 1.01 * (i[(k + 1) % 3] + i[(k + 2) % 3]):
                raise ParameterError("inertia", "each principal moment at most the sum of the other "
                                     "two (a rigid body)", i.tolist())
        if self.max_thrust_n <= self.weight_n:
            raise ParameterError(
                "rotor_max_rad_s / thrust_coeff", f"the vehicle must be able to hover, i.e. the max "
                f"thrust 4 b w_max^2 (N) > m g ({self.weight_n:.3f} N)", round(self.max_thrust_n, 3))

    # -- derived quantities ---------------------------------------------------------------------
    @property
    def weight_n(self) -> float:
        """m g, N."""
        return self.mass_kg * self.g

    @property
    def linear_thrust(self) -> bool:
        """True for ``thrust_model: linear``."""
        return self.thrust_model == "linear"

    def rotor_effect(self, w: float) -> float:
        """What eq. 8's matrix multiplies for one rotor: w^2, or w_max w under ``linear``."""
        return self.rotor_max_rad_s * w if self.thrust_model == "linear" else w * w

    def rotor_speed_of_effect(self, s: float) -> float:
        """Inverse of :meth:`rotor_effect` (s >= 0)."""
        return s / self.rotor_max_rad_s if self.thrust_model == "linear" else math.sqrt(s)

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust at full rotor speed, 4 b w_max^2 (N): thrust_norm = 1."""
        return 4.0 * self.thrust_coeff * self.rotor_max_rad_s ** 2

    @property
    def min_thrust_n(self) -> float:
        """Collective thrust at idle rotor speed, 4 b effect(w_min) (N)."""
        return 4.0 * self.thrust_coeff * self.rotor_effect(self.rotor_min_rad_s)

    @property
    def hover_thrust_norm(self) -> float:
        """Normalised thrust that holds the vehicle level in still air: m g / max_thrust_n."""
        return self.weight_n / self.max_thrust_n

    @property
    def thrust_to_weight(self) -> float:
        """max_thrust_n / (m g)."""
        return self.max_thrust_n / self.weight_n

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight: sqrt(m g / (4 b)) (``linear``:
        m g / (4 b w_max))."""
        return self.rotor_speed_of_effect(self.weight_n / (4.0 * self.thrust_coeff))

    def thrust_n_from_norm(self, thrust_norm: float) -> float:
        """The linear thrust map: thrust_norm * max_thrust_n (N)."""
        return float(thrust_norm) * self.max_thrust_n

    def thrust_norm_from_n(self, thrust_n: float) -> float:
        """Inverse of :meth:`thrust_n_from_norm` (not clipped)."""
        return float(thrust_n) / self.max_thrust_n

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The required YAML keys of a vehicle file, in declaration order."""
        return tuple(f.name for f in fields(cls) if f.name not in _OPTIONAL_FIELDS)

    @classmethod
    def optional_field_names(cls) -> tuple[str, ...]:
        """The optional YAML keys (absent or null: the default)."""
        return tuple(_OPTIONAL_FIELDS)

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> "VehicleParams":
        """Build from a vehicle-file mapping: exactly the required field names, the optional
        ones (absent or null: their default), plus optional ``notes``.

        Raises ``ParameterError`` (its ``key``) for a missing or unknown key or a bad value.
        """
        names = cls.field_names()
        optional = cls.optional_field_names()
        unknown = [k for k in d if k not in names and k not in optional and k != "notes"]
        if unknown:
            raise ParameterError(unknown[0],
                                 f"not a known key; allowed: {', '.join(names + optional)}, notes",
                                 d[unknown[0]])
        missing = [k for k in names if k not in d]
        if missing:
            raise ParameterError(missing[0], "required key is missing", None)
        kw = {k: d[k] for k in names}
        kw.update({k: d[k] for k in optional if d.get(k) is not None})
        return cls(**kw)

    def to_mapping(self) -> dict[str, Any]:
        """The inverse of :meth:`from_mapping` (plain floats and lists; for logs and metadata).
        An optional key at its default is left out, so the paper's and the Z410's mappings (and
        what is recorded of them) are unchanged."""
        out: dict[str, Any] = {}
        for k in self.field_names():
            v = getattr(self, k)
            out[k] = [float(x) for x in v] if k in _VECTOR_FIELDS else v
        for k, default in _OPTIONAL_FIELDS.items():
            if getattr(self, k) != default:
                out[k] = getattr(self, k)
        return out

    # frozen dataclass with array fields: compare and hash by value
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, VehicleParams):
            return NotImplemented
        return self.to_mapping() == other.to_mapping()

    def __hash__(self) -> int:
        m = self.to_mapping()
        return hash(tuple(tuple(v) if isinstance(v, list) else v for v in m.values()))
