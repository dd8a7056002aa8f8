"""Configuration files: YAML loading and schema checks (design.md, "Configuration files").

Every YAML file the project reads is described by a *schema*: a dict ``{key: Field | schema}``
(a nested dict is a nested mapping). :func:`validate` checks a parsed document against a schema
and returns it with the defaults filled in; anything wrong raises :class:`ConfigError`, whose text
names the file, the dotted key and what is allowed::

    configs/vehicles/z410.yaml: inertia: list of 3 numbers, each in [1e-06, 100], got [0.02, 0.02]

The CLI turns a ConfigError into exit status 2 with that message alone on stderr (a user's mistake
is not a crash: no traceback). A missing file and a YAML syntax error are reported the same way.

Preset names: ``resolve_preset("vehicles", "z410")`` is ``CONFIG_DIR / "vehicles" / "z410.yaml"``;
a value containing ``/`` or ending in ``.yaml`` is a path and used as given.
"""
from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "CONFIG_DIR", "ConfigError", "Field", "REQUIRED", "load_config", "load_yaml", "validate",
    "resolve_preset", "preset_names", "describe_schema",
]


def _default_config_dir() -> Path:
    """COMPANION_CONFIG_DIR if set; else the checkout's ``configs/`` next to the package (an
    editable install, as the README and docs/service.md install it); else ``./configs`` when
    there is one (a non-editable install run from the checkout, as the systemd unit's
    WorkingDirectory does); else the copy a wheel installs under ``<prefix>/share/companion/configs``
    (pyproject's data-files); else ``./configs`` (whose absence the loaders then report)."""
    env = os.environ.get("COMPANION_CONFIG_DIR")
    if env:
        return Path(env)
    beside = Path(__file__).resolve().parent.parent / "configs"
    if beside.is_dir():
        return beside
    here = Path.cwd() / "configs"
    if here.is_dir():
        return here
    installed = Path(sys.prefix) / "share" / "companion" / "configs"
    if installed.is_dir():
        return installed
    return here


CONFIG_DIR: Path = _default_config_dir()


class _Required:
    """Marker: the key has no default and must be present."""

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()

NUMBER_OR_LIST3 = "number-or-list3"
_KINDS = (float, int, str, bool, list, dict, NUMBER_OR_LIST3)
_KIND_NAMES = {float: "number", int: "integer", str: "string", bool: "boolean (true/false)",
               list: "list", dict: "mapping", NUMBER_OR_LIST3: "a number or a list of 3 numbers"}


class ConfigError(Exception):
    """A configuration file is wrong. ``str(e) == "<file>: <dotted.key>: <allowed>, got <value>"``."""

    def __init__(self, file, key: str, allowed: str, got: Any = None, *, has_value: bool = True):
        self.file = str(file)
        self.key = key
        self.allowed = allowed
        self.got = got
        self.has_value = has_value
        super().__init__(str(self))

    def __str__(self) -> str:
        got = _show(self.got) if self.has_value else "nothing (the key is missing)"
        return f"{self.file}: {self.key}: {self.allowed}, got {got}"


class _Said(str):
    """A description of what was found (printed as is, not quoted like a string value)."""


def _show(value: Any) -> str:
    if isinstance(value, _Said):
        return str(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, Mapping):
        return "a mapping" if value else "an empty mapping"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fmt_num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Field:
    """One value in a schema.

    ``kind``: ``float`` (a finite number; ints are accepted and converted), ``int``, ``str``,
    ``bool``, ``list``, ``dict`` or ``"number-or-list3"``. ``min``/``max``: inclusive bounds (per
    item for lists); ``max=math.inf`` (``min=-math.inf``) also admits YAML's ``.inf`` (``-.inf``). ``choices``: the allowed values. ``length``: the list length. ``item``: a
    Field (or a schema dict) every list item / mapping value must satisfy. ``default``: the value
    when the key is absent (``REQUIRED``: it must be present; ``None``: optional, may be null).
    """

    kind: Any
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    length: int | None = None
    item: Any = None
    default: Any = REQUIRED
    doc: str = ""

    def __init__(self, kind, *, min=None, max=None, choices=None, length=None, item=None,
                 default=REQUIRED, doc=""):
        if kind not in _KINDS:
            raise TypeError(f"Field kind must be one of {_KINDS}, got {kind!r}")
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "min", min)
        object.__setattr__(self, "max", max)
        object.__setattr__(self, "choices", tuple(choices) if choices is not None else None)
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "item", item)
        object.__setattr__(self, "default", default)
        object.__setattr__(self, "doc", doc)

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    # -- the "what is allowed" text ---------------------------------------------------------
    def _bounds(self) -> str:
        text = self._finite_bounds()
        if self.max == math.inf or self.min == -math.inf:
            text += (" " if text else "") + "(.inf allowed)"
        return text

    def _finite_bounds(self) -> str:
        lo = None if self.min == -math.inf else self.min
        hi = None if self.max == math.inf else self.max
        if lo is not None and hi is not None:
            return f"in [{_fmt_num(lo)}, {_fmt_num(hi)}]"
        if lo is not None:
            return f">= {_fmt_num(lo)}"
        if hi is not None:
            return f"<= {_fmt_num(hi)}"
        return ""

    def describe(self) -> str:
        if self.choices is not None:
            text = "one of " + ", ".join(_show(c) for c in self.choices)
        elif self.kind is list:
            n = f"list of {self.length}" if self.length is not None else "list of"
            if isinstance(self.item, Field):
                text = f"{n} {_plural(self.item.describe())}"
            elif isinstance(self.item, dict):
                text = f"{n} mappings"
            else:
                b = self._bounds()
                text = f"{n} numbers, each {b}" if b else f"{n} values"
        elif self.kind == NUMBER_OR_LIST3:
            b = self._bounds()
            text = "a number or a list of 3 numbers" + (f", each {b}" if b else "")
        elif self.kind is dict:
            text = "a mapping"
            if isinstance(self.item, Field):
                text += f" whose values are {self.item.describe()}"
        else:
            text = _KIND_NAMES[self.kind]
            b = self._bounds()
            if b:
                text += " " + b
        if not self.required and self.default is None:
            text += " (or null)"
        return text


def _plural(desc: str) -> str:
    for s, p in (("number", "numbers"), ("integer", "integers"), ("string", "strings"),
                 ("boolean", "booleans")):
        if desc.startswith(s):
            return p + desc[len(s):].replace(" in [", ", each in [").replace(" >= ", ", each >= ") \
                .replace(" <= ", ", each <= ")
    return desc


def _in_choices(v: Any, choices: tuple) -> bool:
    """``v in choices`` without Python's True == 1 and 1 == 1.0 surprises across kinds."""
    for c in choices:
        if _is_number(v) and _is_number(c):
            if v == c:
                return True
        elif type(v) is type(c) and v == c:
            return True
    return False


def _check_number(v: Any, f: Field, file: str, key: str, allowed: str, integer: bool) -> Any:
    if integer:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(file, key, allowed, v)
    else:
        if not _is_number(v) or math.isnan(v):
            raise ConfigError(file, key, allowed, v)
        v = float(v)
        # infinity only where a bound says so: max=math.inf allows .inf, min=-math.inf allows -.inf
        if math.isinf(v) and not ((v > 0 and f.max == math.inf) or (v < 0 and f.min == -math.inf)):
            raise ConfigError(file, key, allowed, v)
    if (f.min is not None and v < f.min) or (f.max is not None and v > f.max):
        raise ConfigError(file, key, allowed, v)
    return v


def _check_field(v: Any, f: Field, file: str, key: str) -> Any:
    allowed = f.describe()
    if v is None:
        if not f.required and f.default is None:
            return None
        raise ConfigError(file, key, allowed, v)
    if f.choices is not None and f.kind is not list:
        if not _in_choices(v, f.choices):
            raise ConfigError(file, key, allowed, v)
        return float(v) if f.kind is float else v
    k = f.kind
    if k is float:
        return _check_number(v, f, file, key, allowed, integer=False)
    if k is int:
        return _check_number(v, f, file, key, allowed, integer=True)
    if k is str:
        if not isinstance(v, str):
            raise ConfigError(file, key, allowed, v)
        return v
    if k is bool:
        if not isinstance(v, bool):
            raise ConfigError(file, key, allowed, v)
        return v
    if k == NUMBER_OR_LIST3:
        if _is_number(v):
            return _check_number(v, f, file, key, allowed, integer=False)
        if not isinstance(v, list) or len(v) != 3:
            raise ConfigError(file, key, allowed, v)
        out = []
        for i, x in enumerate(v):
            if not _is_number(x):
                raise ConfigError(file, f"{key}[{i}]", allowed, x)
            out.append(_check_number(x, f, file, f"{key}[{i}]", allowed, integer=False))
        return out
    if k is list:
        if not isinstance(v, list):
            raise ConfigError(file, key, allowed, v)
        if f.length is not None and len(v) != f.length:
            raise ConfigError(file, key, allowed, v)
        out = []
        for i, x in enumerate(v):
            ik = f"{key}[{i}]"
            if isinstance(f.item, Field):
                out.append(_check_field(x, f.item, file, ik))
            elif isinstance(f.item, dict):
                out.append(validate(x, f.item, file, _prefix=ik))
            elif f.min is not None or f.max is not None:
                out.append(_check_number(x, f, file, ik, allowed, integer=False))
            else:
                out.append(x)
        if f.choices is not None:
            for i, x in enumerate(out):
                if not _in_choices(x, f.choices):
                    raise ConfigError(file, f"{key}[{i}]", allowed, x)
        return out
    if k is dict:
        if not isinstance(v, Mapping):
            raise ConfigError(file, key, allowed, v)
        out = {}
        for kk, x in v.items():
            ik = f"{key}.{kk}"
            if isinstance(f.item, Field):
                out[kk] = _check_field(x, f.item, file, ik)
            elif isinstance(f.item, dict):
                out[kk] = validate(x, f.item, file, _prefix=ik)
            else:
                out[kk] = x
        return out
    raise TypeError(f"unknown Field kind {k!r}")  # pragma: no cover - guarded in Field()


def _copy_default(d: Any) -> Any:
    if isinstance(d, list):
        return list(d)
    if isinstance(d, dict):
        return dict(d)
    return d


def _all_defaulted(schema: dict) -> bool:
    return all(_all_defaulted(v) if isinstance(v, dict) else not v.required
               for v in schema.values())


def validate(data: Any, schema: dict, file: str, *, _prefix: str = "") -> dict:
    """Check ``data`` against ``schema``; return a new dict with defaults filled in.

    Raises :class:`ConfigError` for an unknown key, a missing required key, a wrong type or an
    out-of-range value; the error names ``file``, the dotted key and what is allowed.
    """
    file = str(file)
    where = _prefix or "(top level)"
    if data is None and not _prefix:
        raise ConfigError(file, where, "a mapping of the keys " + ", ".join(schema), _Said("an empty file"))
    if not isinstance(data, Mapping):
        raise ConfigError(file, where, "a mapping of the keys " + ", ".join(schema), data)
    out: dict = {}
    for key in data:
        if key not in schema:
            dotted = f"{_prefix}.{key}" if _prefix else str(key)
            raise ConfigError(file, dotted,
                              "not a known key; allowed here: " + ", ".join(map(str, schema)), key)
    for key, spec in schema.items():
        dotted = f"{_prefix}.{key}" if _prefix else key
        if isinstance(spec, dict):
            if key not in data:
                if _all_defaulted(spec):
                    out[key] = validate({}, spec, file, _prefix=dotted)
                    continue
                raise ConfigError(file, dotted, "required mapping of the keys " + ", ".join(spec),
                                  None, has_value=False)
            if data[key] is None and _all_defaulted(spec):     # "limits:" with nothing under it
                out[key] = validate({}, spec, file, _prefix=dotted)
                continue
            out[key] = validate(data[key], spec, file, _prefix=dotted)
            continue
        if not isinstance(spec, Field):
            raise TypeError(f"schema entry {dotted!r} must be a Field or a dict, got {spec!r}")
        if key not in data:
            if spec.required:
                raise ConfigError(file, dotted, "required: " + spec.describe(), None,
                                  has_value=False)
            out[key] = _copy_default(spec.default)
            continue
        out[key] = _check_field(data[key], spec, file, dotted)
    return out


def load_yaml(path) -> Any:
    """Read a YAML file (safe_load). A missing file or bad YAML raises ConfigError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(p, "(file)", "an existing YAML file", _Said("no such file")) from None
    except IsADirectoryError:
        raise ConfigError(p, "(file)", "a YAML file", _Said("a directory")) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(p, "(file)", "a readable UTF-8 YAML file", _Said(str(e))) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "(yaml)"
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(p, where, "valid YAML syntax", _Said(problem)) from None


def load_config(path, schema: dict) -> dict:
    """Read the YAML file at ``path`` and :func:`validate` it against ``schema``."""
    return validate(load_yaml(path), schema, str(path))


def preset_names(kind: str) -> list[str]:
    """The preset names available for ``kind`` (``configs/<kind>/*.yaml``)."""
    d = CONFIG_DIR / kind
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def resolve_preset(kind: str, name_or_path) -> Path:
    """``"z410"`` -> ``CONFIG_DIR/kind/"z410.yaml"``; a value with "/" or ending ".yaml" is a path.

    A preset name that does not exist raises ConfigError listing the presets there are. A path is
    returned as given (a missing file is reported when it is loaded).
    """
    s = str(name_or_path)
    if "/" in s or s.endswith(".yaml") or s.endswith(".yml") or os.sep in s:
        return Path(s)
    p = CONFIG_DIR / kind / f"{s}.yaml"
    if not p.is_file():
        names = preset_names(kind)
        what = kind[:-1] if kind.endswith("s") else kind
        allowed = (f"a {what} preset (one of: {', '.join(names)})" if names
                   else f"a {what} preset (there are none in {CONFIG_DIR / kind})")
        raise ConfigError(p, kind, allowed + " or a path to a YAML file", s)
    return p


def describe_schema(schema: dict, _prefix: str = "") -> list[str]:
    """One line per key: ``dotted.key: what is allowed [default] - doc`` (for documentation)."""
    lines: list[str] = []
    for key, spec in schema.items():
        dotted = f"{_prefix}.{key}" if _prefix else key
        if isinstance(spec, dict):
            lines.append(f"{dotted}: mapping")
            lines.extend(describe_schema(spec, dotted))
            continue
        text = f"{dotted}: {spec.describe()}"
        if not spec.required:
            text += f" [default {spec.default!r}]"
        if spec.doc:
            text += f" - {spec.doc}"
        lines.append(text)
    return lines


# ------------------------------------------------------------------------------------------------
# Schemas and loaders of the core's files. Each loader returns the core object; a value the
# schema lets through but the core object refuses (a ValueError "key: reason" from its
# constructor, e.g. a vehicle that cannot hover) is reported as a ConfigError for that key.
# ------------------------------------------------------------------------------------------------

def _core_error(file, e: ValueError, default_key: str) -> ConfigError:
    """Turn the core's ``ValueError("key: what is allowed, got value")`` into a ConfigError."""
    text = str(e)
    key, sep, rest = text.partition(": ")
    keys = [k.strip() for k in key.split("/")]
    if not sep or not all(k.replace(".", "_").replace("[", "").replace("]", "").isidentifier()
                          for k in keys):
        key, rest = default_key, text
    allowed, sep, got = rest.rpartition(", got ")
    if not sep:
        return ConfigError(file, key, rest, _Said("a value the model refuses"))
    return ConfigError(file, key, allowed, _Said(got))


VEHICLE_SCHEMA: dict = {
    "name": Field(str, doc="free-form vehicle name"),
    "mass_kg": Field(float, min=0.05, max=50.0, doc="take-off mass, kg"),
    "g": Field(float, min=9.0, max=10.5, doc="gravity, m/s^2"),
    "inertia": Field(list, length=3, item=Field(float, min=1e-6, max=100.0),
                     doc="[Ix, Iy, Iz] principal moments, kg m^2"),
    "arm_m": Field(float, min=0.01, max=5.0, doc="centre to rotor axis, m"),
    "layout": Field(str, choices=("+", "x"), doc="rotor layout (mixer.py gives the rotor order)"),
    "thrust_coeff": Field(float, min=1e-9, max=1.0, doc="b in T_i = b w_i^2, N s^2"),
    "torque_coeff": Field(float, min=1e-12, max=1.0, doc="d in Q_i = d w_i^2, N m s^2"),
    "rotor_min_rad_s": Field(float, min=0.0, max=10000.0, doc="idle rotor speed, rad/s"),
    "rotor_max_rad_s": Field(float, min=1.0, max=10000.0, doc="full-throttle rotor speed, rad/s"),
    "motor_tau_s": Field(float, min=0.0, max=1.0, doc="first-order motor time constant, s"),
    "drag_linear": Field(list, length=3, item=Field(float, min=0.0, max=100.0),
                         doc="[K1, K2, K3] translational drag, N s/m (earth frame)"),
    "drag_angular": Field(list, length=3, item=Field(float, min=0.0, max=100.0),
                          doc="[K4, K5, K6] rotational drag, N m s (body frame)"),
    "thrust_model": Field(str, choices=("rotor_speed_squared", "linear"), default=None,
                          doc="T_i = b w_i^2 (default), or linear in the motor command (PX4 SIH)"),
    "notes": Field(str, default=None, doc="free text: where the values come from"),
}


def load_vehicle(name_or_path):
    """``configs/vehicles/<name>.yaml`` (or a path) -> ``companion.core.vehicle.VehicleParams``."""
    from companion.core.vehicle import VehicleParams

    path = resolve_preset("vehicles", name_or_path)
    data = load_config(path, VEHICLE_SCHEMA)
    try:
        return VehicleParams.from_mapping(data)
    except ValueError as e:
        raise _core_error(path, e, "(vehicle)") from None


def _tagged_schema(data: Any, file: str, tag: str, schemas: Mapping[str, dict]) -> dict:
    """The schema picked by the value of ``data[tag]`` (e.g. a trajectory's ``kind``)."""
    choice = Field(str, choices=tuple(schemas))
    if not isinstance(data, Mapping):
        validate(data, {tag: choice}, file)          # reports the top-level problem
    if tag not in data:
        raise ConfigError(file, tag, "required: " + choice.describe(), None, has_value=False)
    _check_field(data[tag], choice, file, tag)
    return schemas[data[tag]]


_TRAJ_COMMON: dict = {
    "frame": Field(str, choices=("ned", "paper"), default="ned",
                   doc="frame of the position parameters: NED, or the paper's z-up (x, -y, -z)"),
    "duration_s": Field(float, min=0.01, max=86400.0, doc="length of the run, s"),
    "yaw": Field(str, choices=("constant", "tangent"), default="constant",
                 doc="constant heading yaw_deg, or along the horizontal velocity (+ yaw_deg)"),
    "yaw_deg": Field(float, min=-360.0, max=360.0, default=0.0, doc="NED heading, degrees"),
    "start_m": Field(list, length=3, item=Field(float), default=None,
                     doc="declared vehicle start [x, y, z] m in frame (null: the first point)"),
}
_TRAJ_RAMP = {"ramp_s": Field(float, min=0.0, max=86400.0, default=0.0,
                              doc="smooth start from rest over this time, s (<= duration_s)")}
_TRAJ_TURN = {
    "radius_m": Field(float, min=1e-3, max=1e5, doc="m"),
    "omega_rad_s": Field(float, min=-100.0, max=100.0, doc="angular rate, rad/s, not 0"),
    "phase_deg": Field(float, min=-360.0, max=360.0, default=0.0, doc="degrees"),
}
TRAJECTORY_SCHEMAS: dict = {
    "spiral": {"kind": Field(str, choices=("spiral",)), **_TRAJ_COMMON, **_TRAJ_RAMP,
               "center_m": Field(list, length=2, item=Field(float), doc="[x, y] m, in frame"),
               **_TRAJ_TURN,
               "z0_m": Field(float, doc="z at t = 0, m, in frame (paper: up; ned: down)"),
               "climb_rate_m_s": Field(float, min=-100.0, max=100.0,
                                       doc="dz/dt, m/s, in frame")},
    "circle": {"kind": Field(str, choices=("circle",)), **_TRAJ_COMMON, **_TRAJ_RAMP,
               "center_m": Field(list, length=3, item=Field(float), doc="[x, y, z] m, in frame"),
               **_TRAJ_TURN},
    "figure8": {"kind": Field(str, choices=("figure8",)), **_TRAJ_COMMON, **_TRAJ_RAMP,
                "center_m": Field(list, length=3, item=Field(float), doc="[x, y, z] m, in frame"),
                "amplitude_m": Field(list, length=2, item=Field(float, min=1e-3, max=1e5),
                                     doc="[ax, ay] half-length, half-width, m"),
                "omega_rad_s": _TRAJ_TURN["omega_rad_s"], "phase_deg": _TRAJ_TURN["phase_deg"]},
    "hover": {"kind": Field(str, choices=("hover",)), **_TRAJ_COMMON,
              "position_m": Field(list, length=3, item=Field(float), doc="[x, y, z] m, in frame")},
}


def load_trajectory_spec(name_or_path) -> dict:
    """The checked mapping of a trajectory file (``kind`` selects the schema)."""
    path = resolve_preset("trajectories", name_or_path)
    data = load_yaml(path)
    schema = _tagged_schema(data, str(path), "kind", TRAJECTORY_SCHEMAS)
    return validate(data, schema, str(path))


def build_trajectory(spec: Mapping, file="(trajectory)"):
    """``companion.core.trajectories.build(spec)``, its refusals reported as ConfigError."""
    from companion.core import trajectories

    try:
        return trajectories.build(spec)
    except ValueError as e:
        raise _core_error(file, e, "(trajectory)") from None


def load_trajectory(name_or_path):
    """``configs/trajectories/<name>.yaml`` (or a path) -> a core Trajectory (``sample(t_s)``)."""
    path = resolve_preset("trajectories", name_or_path)
    return build_trajectory(load_trajectory_spec(path), path)


def _field_from_spec_entry(e: Mapping, required: bool, channels: int) -> Field:
    """A Field for one entry of ``companion.core.controllers.SPEC_KEYS``.

    Open bounds ("> 0", "< 2") are not checked here: ``controllers.check_spec`` runs after the
    schema and refuses them with its exact wording, reported for the same key.
    """
    default = REQUIRED if required else e.get("default", REQUIRED)
    doc = e.get("meaning", "")
    kind = e["kind"]
    hi_inf = math.inf if e.get("allow_inf") else None
    lo = e.get("min")
    hi = e.get("max")
    hi = hi_inf if hi is None or hi == math.inf else hi
    # an open bound is left to check_spec, whose message states it exactly ("in (0, 2)")
    if e.get("min_open"):
        lo = None
    if e.get("max_open") and hi is not None and hi != math.inf:
        hi = None
    if kind == "choice":
        return Field(str, choices=tuple(e["choices"]), default=default, doc=doc)
    if kind == "bool":
        return Field(bool, default=default, doc=doc)
    if kind == "number":
        return Field(float, min=lo, max=hi, default=default, doc=doc)
    if kind == "integer":
        return Field(int, min=lo, max=hi, default=default, doc=doc)
    if kind == "per_axis":
        if channels == 3:
            return Field(NUMBER_OR_LIST3, min=lo, max=hi, default=default, doc=doc)
        return Field(float, min=lo, max=hi, default=default, doc=doc)
    if kind == "band":
        return Field(list, length=2, item=Field(float, min=lo), default=default, doc=doc)
    raise TypeError(f"controllers.SPEC_KEYS: unknown kind {kind!r}")


def controller_schemas(channels: int = 3) -> dict[str, dict]:
    """Schema per controller ``type`` for a gain-file section, built from ``SPEC_KEYS``."""
    from companion.core.controllers import SPEC_KEYS

    out: dict[str, dict] = {}
    for ctype, keys in SPEC_KEYS.items():
        schema: dict = {}
        for k, e in keys["required"].items():
            schema[k] = _field_from_spec_entry(e, True, channels)
        for k, e in keys["optional"].items():
            schema[k] = _field_from_spec_entry(e, False, channels)
        schema["type"] = Field(str, choices=(ctype,), doc="the control law")
        out[ctype] = schema
    return out


def validate_controller(data: Any, file: str, section: str, *, step_s: float,
                        channels: int = 3) -> dict:
    """Check one controller section (``position:`` / ``attitude:``) of a gain file.

    The schema first (types, ranges, unknown and missing keys), then
    ``controllers.check_spec`` for what depends on the step (e.g. an Oustaloup band below
    Nyquist); either reports ``<file>: <section>.<key>: ...``.
    """
    from companion.core import controllers

    schemas = controller_schemas(channels)
    if not isinstance(data, Mapping):
        raise ConfigError(file, section, "a mapping with a controller 'type' (one of "
                          + ", ".join(schemas) + ")", data)
    if "type" not in data:
        raise ConfigError(file, f"{section}.type", "required: one of "
                          + ", ".join(repr(t) for t in schemas), None, has_value=False)
    choice = Field(str, choices=tuple(schemas))
    _check_field(data["type"], choice, file, f"{section}.type")
    spec = validate(data, schemas[data["type"]], file, _prefix=section)
    try:
        controllers.check_spec(spec, step_s, channels)
    except controllers.SpecError as e:
        raise ConfigError(file, f"{section}.{e.key}", e.allowed, e.got) from None
    return spec


_WINDOW = {
    "t_start_s": Field(float, min=0.0, max=86400.0, default=0.0, doc="start, s"),
    "t_end_s": Field(float, min=0.0, max=86400.0, default=None,
                     doc="end, s, > t_start_s (null: no end)"),
}
_RANGE_N = Field(list, length=2, item=Field(float, min=0.0, max=1e4),
                 doc="[lo, hi], lo <= hi, N")
_RANGE_S = Field(list, length=2, item=Field(float, min=1e-3, max=1e5),
                 doc="[lo, hi], lo <= hi, s")
DISTURBANCE_SECTIONS: dict = {
    "control_noise": {
        "t_start_s": Field(float, min=0.0, max=86400.0, doc="start of the window, s"),
        "t_end_s": Field(float, min=0.0, max=86400.0, doc="end of the window, s, > t_start_s"),
        "sigma_pos_m_s2": Field(NUMBER_OR_LIST3, min=0.0, max=1e3,
                                doc="white noise on the position loop's wanted acceleration, "
                                    "m/s^2 per NED axis"),
        "sigma_att_rad_s2": Field(NUMBER_OR_LIST3, min=0.0, max=1e4,
                                  doc="white noise on the attitude controller's output, rad/s^2 "
                                      "per FRD axis"),
    },
    "square_wind": {
        "amplitude_n": _RANGE_N, "period_s": _RANGE_S,
        "direction_ned": Field(list, length=3, item=Field(float), default=None,
                               doc="direction (normalised), null: random horizontal from the seed"),
        **_WINDOW,
    },
    "constant_wind": {"force_n": Field(list, length=3, item=Field(float, min=-1e4, max=1e4),
                                       doc="force, N, NED"), **_WINDOW},
    "gusts": {
        "amplitude_n": _RANGE_N, "duration_s": _RANGE_S,
        "mean_interval_s": Field(float, min=1e-3, max=1e6, doc="mean time between gusts, s"),
        "vertical_fraction": Field(float, min=0.0, max=1.0, default=0.0,
                                   doc="vertical share of the gust direction"),
        **_WINDOW,
    },
    "turbulence": {
        "sigma_n": Field(NUMBER_OR_LIST3, min=0.0, max=1e4, doc="standard deviation, N per NED axis"),
        "tau_s": Field(float, min=1e-3, max=1e5, doc="correlation time, s"),
        **_WINDOW,
    },
}
DISTURBANCE_SCHEMA: dict = {
    "notes": Field(str, default=None, doc="free text"),
    **{name: Field(dict, default=None, doc="section (absent or null: off)")
       for name in DISTURBANCE_SECTIONS},
}


def load_disturbance_spec(name_or_path) -> dict:
    """The checked mapping of a disturbance file; absent sections come back as None (off)."""
    path = resolve_preset("disturbances", name_or_path)
    data = load_yaml(path)
    if data is None:
        data = {}                       # an empty disturbance file: no disturbance at all
    top = validate(data, DISTURBANCE_SCHEMA, str(path))
    for name, schema in DISTURBANCE_SECTIONS.items():
        if top[name] is not None:
            top[name] = validate(top[name], schema, str(path), _prefix=name)
    try:                                # cross-key checks (t_end_s > t_start_s, lo <= hi)
        from companion.core import disturbance

        disturbance.build(top, 0)
    except ValueError as e:
        raise _core_error(path, e, "(disturbance)") from None
    return top


def load_disturbance(name_or_path, seed: int = 0):
    """``configs/disturbances/<name>.yaml`` (or a path) -> ``core.disturbance.Disturbance`` seeded."""
    from companion.core import disturbance

    path = resolve_preset("disturbances", name_or_path)
    spec = load_disturbance_spec(path)
    try:
        return disturbance.build(spec, seed)
    except ValueError as e:
        raise _core_error(path, e, "(disturbance)") from None


def disturbance_window(spec: Mapping | None) -> tuple[float, float] | None:
    """The window to close up on in the figures: the control noise's (the paper: 15-20 s), else
    the first windowed wind section's; None when nothing is windowed."""
    if not spec:
        return None
    cn = spec.get("control_noise")
    if cn:
        return float(cn["t_start_s"]), float(cn["t_end_s"])
    for name in ("square_wind", "constant_wind", "gusts", "turbulence"):
        sec = spec.get(name)
        if sec and sec.get("t_end_s") is not None:
            return float(sec.get("t_start_s", 0.0)), float(sec["t_end_s"])
    return None


# -- gain files -------------------------------------------------------------------------------------
# Layout (companion/core/simulate.py): ``position`` and ``attitude`` controller sections
# (controllers.SPEC_KEYS, 3 channels each), ``loop`` (simulate.LOOP_KEYS, PX4's defaults) and
# ``rates``. The controllers' step depends on the rates, so the sections are checked against the
# rates of the same file (the CLI checks again when --rate-pos-hz / --rate-att-hz override them).
# tests/unit/test_config.py checks that ``loop`` has simulate's keys and defaults.
RATE_DEFAULTS = {"rate_pos_hz": 100.0, "rate_att_hz": 500.0}
LOOP_SECTION = "loop"
GAINS_SCHEMA: dict = {
    "notes": Field(str, default=None, doc="free text: where the gains come from"),
    "position": Field(dict, doc="controller of x, y, z (NED): error m -> wanted acceleration m/s^2"),
    "attitude": Field(dict, doc="controller of roll, pitch, yaw (FRD): error rad -> rad/s^2"),
    LOOP_SECTION: {
        "tilt_max_deg": Field(float, min=0.0, max=90.0, default=45.0,
                              doc="largest tilt the position loop asks for, degrees, in (0, 90) "
                                  "(PX4 MPC_TILTMAX_AIR)"),
        "thrust_min_norm": Field(float, min=0.0, max=1.0, default=0.12,
                                 doc="least collective thrust, fraction of the maximum, < 1 "
                                     "(MPC_THR_MIN)"),
        "thrust_max_norm": Field(float, min=0.0, max=1.0, default=1.0,
                                 doc="largest collective thrust, fraction of the maximum, "
                                     "> thrust_min_norm and above hover (MPC_THR_MAX)"),
        "rate_max_deg_s": Field(NUMBER_OR_LIST3, min=0.0, max=3600.0, default=[220.0, 220.0, 200.0],
                                doc="body-rate limits, deg/s, > 0 (MC_ROLLRATE_MAX ...)"),
        "feedforward": Field(bool, default=True,
                             doc="feed the reference acceleration (position loop) and the "
                                 "reference attitude's body rate (attitude loop) forward"),
        "thrust_projection": Field(str, choices=("planned", "current"), default="planned",
                                   doc="the tilt the collective thrust is projected with: the "
                                       "wanted attitude's, or the current one (slow attitude "
                                       "loops)"),
        "yaw_weight": Field(float, min=0.0, max=1.0, default=1.0,
                            doc="heading share of the attitude error, in (0, 1], roll/pitch "
                                "first (PX4 MC_YAW_WEIGHT)"),
    },
    "rates": {
        "rate_pos_hz": Field(float, min=1.0, max=1000.0, default=RATE_DEFAULTS["rate_pos_hz"],
                             doc="position loop rate, Hz"),
        "rate_att_hz": Field(float, min=1.0, max=10000.0, default=RATE_DEFAULTS["rate_att_hz"],
                             doc="attitude loop rate, Hz, an integer multiple of rate_pos_hz"),
    },
}


def check_rates(rate_pos_hz: float, rate_att_hz: float, physics_hz: float | None, file: str,
                keys: tuple[str, str, str] = ("rates.rate_pos_hz", "rates.rate_att_hz",
                                              "physics_hz")) -> None:
    """Each rate an integer multiple of the slower one (what ``simulate`` requires)."""
    def multiple(fast, slow):
        r = fast / slow
        return r >= 1.0 - 1e-9 and abs(r - round(r)) <= 1e-9 * max(1.0, r)

    if not multiple(rate_att_hz, rate_pos_hz):
        raise ConfigError(file, keys[1], f"an integer multiple of the position rate "
                                         f"{rate_pos_hz:g} Hz", rate_att_hz)
    if physics_hz is not None and not (physics_hz >= 1000.0 and multiple(physics_hz, rate_att_hz)):
        raise ConfigError(file, keys[2], f"at least 1000 Hz and an integer multiple of the "
                                         f"attitude rate {rate_att_hz:g} Hz", physics_hz)


def validate_gains(data: Any, file: str, *, rate_pos_hz: float | None = None,
                   rate_att_hz: float | None = None) -> dict:
    """Check a gain-file mapping; the controller sections against the step of their loop
    (the file's ``rates`` unless overridden)."""
    top = validate(data, GAINS_SCHEMA, file)
    pos_hz = top["rates"]["rate_pos_hz"] if rate_pos_hz is None else float(rate_pos_hz)
    att_hz = top["rates"]["rate_att_hz"] if rate_att_hz is None else float(rate_att_hz)
    check_rates(pos_hz, att_hz, None, file)
    top["position"] = validate_controller(top["position"], file, "position", step_s=1.0 / pos_hz)
    top["attitude"] = validate_controller(top["attitude"], file, "attitude", step_s=1.0 / att_hz)
    loop, sec = top[LOOP_SECTION], LOOP_SECTION
    if not 0.0 < loop["tilt_max_deg"] < 90.0:
        raise ConfigError(file, f"{sec}.tilt_max_deg", "a number in (0, 90)", loop["tilt_max_deg"])
    if loop["thrust_min_norm"] >= 1.0:
        raise ConfigError(file, f"{sec}.thrust_min_norm", "a number in [0, 1)",
                          loop["thrust_min_norm"])
    if not loop["thrust_max_norm"] > loop["thrust_min_norm"]:
        raise ConfigError(file, f"{sec}.thrust_max_norm",
                          f"a number in (thrust_min_norm = {loop['thrust_min_norm']:g}, 1]",
                          loop["thrust_max_norm"])
    rm = loop["rate_max_deg_s"]
    if any(r <= 0.0 for r in (rm if isinstance(rm, list) else [rm])):
        raise ConfigError(file, f"{sec}.rate_max_deg_s", "a number or a list of 3 numbers, "
                          "each in (0, 3600]", rm)
    if not loop["yaw_weight"] > 0.0:
        raise ConfigError(file, f"{sec}.yaw_weight", "a number in (0, 1]", loop["yaw_weight"])
    return top


def load_gains(name_or_path, *, rate_pos_hz: float | None = None,
               rate_att_hz: float | None = None) -> dict:
    """``configs/gains/<name>.yaml`` (or a path) -> the checked mapping ``{position, attitude,
    loop, rates, notes}``; ``position`` / ``attitude`` are ready for ``controllers.build``,
    ``loop`` for ``simulate(loop=...)``."""
    path = resolve_preset("gains", name_or_path)
    return validate_gains(load_yaml(path), str(path), rate_pos_hz=rate_pos_hz,
                          rate_att_hz=rate_att_hz)


def check_loop_for_vehicle(gains: Mapping, vehicle, file) -> None:
    """The ``loop`` settings that depend on the vehicle (thrust_max_norm above its hover
    thrust), as ``simulate.LoopSettings`` checks them."""
    from companion.core import simulate

    try:
        simulate.LoopSettings.from_mapping(gains[LOOP_SECTION], vehicle)
    except ValueError as e:
        raise _core_error(file, e, LOOP_SECTION) from None
