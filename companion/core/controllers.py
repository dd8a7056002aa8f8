"""Build a controller (eqs. 11, 15, 16-17, 18) from a gain-file section: :func:`build`.

A gain file (``configs/gains/*.yaml``) holds one mapping per loop; this module reads one such
mapping, already parsed (no YAML here). The keys, exactly (``SPEC_KEYS`` holds the same as data):

``type`` (required, every type)
    ``pid`` (eq. 15) | ``fopid`` (eqs. 16-17) | ``splane`` (eq. 11) | ``fopid-splane`` (eq. 18
    as the notes correct it: FOPID + ``ks`` * S-plane).

Gains. "per axis" means a number or a list of ``channels`` numbers (3 for x, y, z or roll,
pitch, yaw); all gains are finite and ``>= 0``.

``kp``, ``ki``, ``kd`` (pid, fopid, fopid-splane; required, per axis)
    proportional, integral and derivative gains.
``lam`` (fopid, fopid-splane; required, number in (0, 2))
    lambda, the order of the integral ``D^-lambda`` (1 = ordinary integral).
``mu`` (fopid, fopid-splane; required, number in (0, 2))
    the order of the derivative ``D^mu`` (1 = ordinary derivative).
``k1``, ``k2`` (splane, fopid-splane; required, per axis)
    the S-plane surface's error and error-rate gains of eq. 11.
``ks`` (splane, fopid-splane; required, per axis)
    the S-plane output gain ``K``: the term lies in ``(-ks, ks)``.

Options (all optional, defaults in brackets):

``operator`` (fopid, fopid-splane) [``gl``]
    ``gl`` (eq. 14, bounded memory) | ``oustaloup`` (band-limited filter).
``memory`` (fopid, fopid-splane) [200]
    GL memory, integer samples in [1, 100000]; history kept = ``memory * step_s`` seconds.
``band_rad_s`` (fopid, fopid-splane) [[0.01, 100.0]]
    Oustaloup band ``[lo, hi]`` rad/s, ``0 < lo < hi``; with ``tustin``, the centre
    ``sqrt(lo hi) < pi / step_s`` (the prewarp frequency must be below Nyquist).
``n`` (fopid, fopid-splane) [5]
    Oustaloup order, integer in [1, 20]: ``2 n + 1`` first-order sections.
``discretization`` (fopid, fopid-splane) [``tustin``]
    Oustaloup discretisation: ``tustin`` (prewarped corners) | ``matched`` (matched-z).
``derivative`` (fopid, fopid-splane) [``rate``]
    ``rate``: ``D^(mu-1)`` of the given error rate | ``error``: ``D^mu`` of the error.
``prime`` (fopid, fopid-splane) [true]
    boolean: seed a positive-order derivative's history with the first sample after a reset
    (no derivative kick).
``integral_limit`` (pid, fopid, fopid-splane) [inf]
    per axis, ``>= 0`` (``.inf`` allowed): clamp on the integral term ``|i|``.
``output_limit`` (every type) [inf]
    per axis, ``> 0`` (``.inf`` allowed): symmetric clamp ``|u| <= output_limit`` per channel.

Invalid specs raise :class:`SpecError` (a :class:`~companion.core.errors.ParameterError`) whose
``key``, ``allowed`` and ``got`` name the offending key, what is allowed and what came;
``companion/config.py`` turns that into exit status 2.
:func:`check_spec` runs the same checks without building.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from companion.core.controller_base import Controller
from companion.core.errors import ParameterError
from companion.core.fopid import FOPID
from companion.core.fopid_splane import FOPIDSPlane
from companion.core.pid import PID
from companion.core.splane import SPlane

__all__ = ["build", "check_spec", "SpecError", "SPEC_KEYS", "CONTROLLER_TYPES", "DEFAULTS"]

CONTROLLER_TYPES = ("pid", "fopid", "splane", "fopid-splane")

# One entry per key: "meaning" (one line), "kind" and the allowed range. Kinds:
#   "choice"   one of "choices"
#   "per_axis" a number or a list of `channels` numbers, each in the range
#   "number"   one number in the range
#   "integer"  one integer in the range
#   "band"     a list of two numbers [lo, hi] with lo_min < lo < hi
#   "bool"     true | false
# Range: "min", "max" (math.inf if unbounded) with "min_open" / "max_open" (exclusive bounds);
# "allow_inf": the value may be .inf. "allowed" says the same in words, for messages.
_K: dict[str, dict[str, Any]] = {
    "type": {"meaning": "the control law", "kind": "choice", "choices": list(CONTROLLER_TYPES),
             "allowed": "one of pid, fopid, splane, fopid-splane"},
    "kp": {"meaning": "proportional gain", "kind": "per_axis", "min": 0.0, "max": math.inf,
           "min_open": False, "max_open": True, "allow_inf": False,
           "allowed": "a finite number >= 0, or a list of one per axis"},
    "ki": {"meaning": "integral gain (of D^-lambda e)", "kind": "per_axis", "min": 0.0, "max": math.inf,
           "min_open": False, "max_open": True, "allow_inf": False,
           "allowed": "a finite number >= 0, or a list of one per axis"},
    "kd": {"meaning": "derivative gain (of D^mu e)", "kind": "per_axis", "min": 0.0, "max": math.inf,
           "min_open": False, "max_open": True, "allow_inf": False,
           "allowed": "a finite number >= 0, or a list of one per axis"},
    "lam": {"meaning": "lambda, order of the integral (1 = ordinary integral)", "kind": "number",
            "min": 0.0, "max": 2.0, "min_open": True, "max_open": True, "allow_inf": False,
            "allowed": "a number in (0, 2)"},
    "mu": {"meaning": "mu, order of the derivative (1 = ordinary derivative)", "kind": "number",
           "min": 0.0, "max": 2.0, "min_open": True, "max_open": True, "allow_inf": False,
           "allowed": "a number in (0, 2)"},
    "k1": {"meaning": "S-plane error gain (eq. 11)", "kind": "per_axis", "min": 0.0, "max": math.inf,
           "min_open": False, "max_open": True, "allow_inf": False,
           "allowed": "a finite number >= 0, or a list of one per axis"},
    "k2": {"meaning": "S-plane error-rate gain (eq. 11)", "kind": "per_axis", "min": 0.0, "max": math.inf,
           "min_open": False, "max_open": True, "allow_inf": False,
           "allowed": "a finite number >= 0, or a list of one per axis"},
    "ks": {"meaning": "S-plane output gain K (the term lies in (-ks, ks))", "kind": "per_axis",
           "min": 0.0, "max": math.inf, "min_open": False, "max_open": True, "allow_inf": False,
           "allowed": "a finite number >= 0, or a list of one per axis"},
    "operator": {"meaning": "fractional operator: Grunwald-Letnikov or Oustaloup filter",
                 "kind": "choice", "choices": ["gl", "oustaloup"], "default": "gl",
                 "allowed": "one of gl, oustaloup"},
    "memory": {"meaning": "GL memory in samples (history = memory * step_s)", "kind": "integer",
               "min": 1, "max": 100000, "min_open": False, "max_open": False, "allow_inf": False,
               "default": 200, "allowed": "an integer in [1, 100000]"},
    "band_rad_s": {"meaning": "Oustaloup band [lo, hi] in rad/s", "kind": "band", "min": 0.0,
                   "max": math.inf, "min_open": True, "max_open": True, "allow_inf": False,
                   "default": [0.01, 100.0],
                   "allowed": "a list [lo, hi] of numbers with 0 < lo < hi (sqrt(lo hi) < pi/step_s for tustin)"},
    "n": {"meaning": "Oustaloup order (2 n + 1 sections)", "kind": "integer", "min": 1, "max": 20,
          "min_open": False, "max_open": False, "allow_inf": False, "default": 5,
          "allowed": "an integer in [1, 20]"},
    "discretization": {"meaning": "Oustaloup discretisation", "kind": "choice",
                       "choices": ["tustin", "matched"], "default": "tustin",
                       "allowed": "one of tustin, matched"},
    "derivative": {"meaning": "D^mu from the given error rate (rate) or from the error (error)",
                   "kind": "choice", "choices": ["rate", "error"], "default": "rate",
                   "allowed": "one of rate, error"},
    "prime": {"meaning": "seed a positive-order derivative's history after reset (no kick)",
              "kind": "bool", "default": True, "allowed": "true or false"},
    "integral_limit": {"meaning": "clamp on the integral term |i|", "kind": "per_axis", "min": 0.0,
                       "max": math.inf, "min_open": False, "max_open": False, "allow_inf": True,
                       "default": math.inf,
                       "allowed": "a number >= 0 (.inf allowed), or a list of one per axis"},
    "output_limit": {"meaning": "symmetric clamp |u| <= output_limit per channel", "kind": "per_axis",
                     "min": 0.0, "max": math.inf, "min_open": True, "max_open": False,
                     "allow_inf": True, "default": math.inf,
                     "allowed": "a number > 0 (.inf allowed), or a list of one per axis"},
}

_FRACTIONAL_OPTIONS = ("operator", "memory", "band_rad_s", "n", "discretization", "derivative", "prime")
_REQUIRED = {
    "pid": ("type", "kp", "ki", "kd"),
    "fopid": ("type", "kp", "ki", "kd", "lam", "mu"),
    "splane": ("type", "k1", "k2", "ks"),
    "fopid-splane": ("type", "kp", "ki", "kd", "lam", "mu", "k1", "k2", "ks"),
}
_OPTIONAL = {
    "pid": ("integral_limit", "output_limit"),
    "fopid": _FRACTIONAL_OPTIONS + ("integral_limit", "output_limit"),
    "splane": ("output_limit",),
    "fopid-splane": _FRACTIONAL_OPTIONS + ("integral_limit", "output_limit"),
}

#: per type: {"required": {key: entry}, "optional": {key: entry}}; each entry is plain data
#: (meaning, kind, range, choices, default, allowed) -- see the comment above ``_K``.
def _copy_entry(entry: dict[str, Any]) -> dict[str, Any]:
    """A copy with its own lists, so that no two tables share a mutable value."""
    return {k: (list(v) if isinstance(v, list) else v) for k, v in entry.items()}


SPEC_KEYS: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    t: {"required": {k: _copy_entry(_K[k]) for k in _REQUIRED[t]},
        "optional": {k: _copy_entry(_K[k]) for k in _OPTIONAL[t]}}
    for t in CONTROLLER_TYPES
}

#: the default of every optional key
DEFAULTS: dict[str, Any] = {k: _copy_entry(v)["default"] for k, v in _K.items() if "default" in v}


class SpecError(ParameterError):
    """A controller spec that cannot be built; ``key``, ``allowed`` and ``got`` say where and what."""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _in_range(x: float, e: dict[str, Any]) -> bool:
    if math.isnan(x) or (math.isinf(x) and not e.get("allow_inf", False)):
        return False
    lo, hi = e["min"], e["max"]
    ok_lo = x > lo if e["min_open"] else x >= lo
    ok_hi = x < hi if e["max_open"] else x <= hi
    if math.isinf(x) and e.get("allow_inf", False):
        ok_hi = True
    return ok_lo and ok_hi


def _check_value(key: str, value, channels: int, step_s: float, spec: Mapping) -> None:
    e = _K[key]
    kind = e["kind"]
    bad = SpecError(key, e["allowed"], value)
    if kind == "choice":
        if not isinstance(value, str) or value not in e["choices"]:
            raise bad
    elif kind == "bool":
        if not isinstance(value, bool):
            raise bad
    elif kind == "number":
        if not _is_number(value) or not _in_range(float(value), e):
            raise bad
    elif kind == "integer":
        if not isinstance(value, int) or isinstance(value, bool) or not _in_range(float(value), e):
            raise bad
    elif kind == "per_axis":
        items = list(value) if isinstance(value, (list, tuple)) else [value]
        if isinstance(value, (list, tuple)) and len(items) != channels:
            raise SpecError(key, f"{e['allowed']} (a list needs exactly {channels} numbers)", value)
        if not all(_is_number(v) and _in_range(float(v), e) for v in items):
            raise bad
    elif kind == "band":
        if (not isinstance(value, (list, tuple)) or len(value) != 2
                or not all(_is_number(v) for v in value)):
            raise bad
        lo, hi = float(value[0]), float(value[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise bad
        if (spec.get("discretization", DEFAULTS["discretization"]) == "tustin"
                and math.sqrt(lo * hi) >= math.pi / step_s):
            raise SpecError(key, f"{e['allowed']}: here sqrt(lo hi) < {math.pi / step_s:.6g} rad/s "
                                 f"(step_s = {step_s})", value)
    else:  # pragma: no cover - the table above has no other kind
        raise AssertionError(kind)


def check_spec(spec: Mapping, step_s: float, channels: int) -> None:
    """Raise :class:`SpecError` unless ``spec`` is a valid controller mapping (see module docstring)."""
    if not isinstance(spec, Mapping):
        raise SpecError("(section)", "a mapping of controller keys", spec)
    kind = spec.get("type")
    if kind not in CONTROLLER_TYPES:
        raise SpecError("type", _K["type"]["allowed"], kind)
    required, optional = _REQUIRED[kind], _OPTIONAL[kind]
    for k in spec:
        if k not in required and k not in optional:
            allowed = ", ".join(required + optional)
            raise SpecError(str(k), f"not a key of a {kind} controller (keys: {allowed})", spec[k])
    for k in required:
        if k not in spec:
            raise SpecError(k, f"missing; required for {kind}: {_K[k]['allowed']}", None)
    for k, v in spec.items():
        if k != "type":
            _check_value(k, v, channels, step_s, spec)


def build(spec: Mapping, step_s: float, channels: int) -> Controller:
    """The controller a gain-file section describes, built for fixed step ``step_s`` on ``channels`` axes."""
    check_spec(spec, step_s, channels)
    kind = spec["type"]
    opt = {k: spec.get(k, DEFAULTS[k]) for k in _OPTIONAL[kind]}
    if "band_rad_s" in opt:
        opt["band_rad_s"] = tuple(float(v) for v in opt["band_rad_s"])
    if kind == "pid":
        return PID(spec["kp"], spec["ki"], spec["kd"], step_s, channels, **opt)
    if kind == "splane":
        return SPlane(spec["k1"], spec["k2"], spec["ks"], step_s, channels, **opt)
    if kind == "fopid":
        return FOPID(spec["kp"], spec["ki"], spec["kd"], spec["lam"], spec["mu"], step_s, channels, **opt)
    return FOPIDSPlane(spec["kp"], spec["ki"], spec["kd"], spec["lam"], spec["mu"],
                       spec["k1"], spec["k2"], spec["ks"], step_s, channels, **opt)
