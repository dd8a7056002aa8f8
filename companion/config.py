"""The project's configuration files: where the presets are, their schemas and their loaders
(design.md, "Configuration files").

Each loader reads ``configs/<kind>/<name>.yaml`` (or a path), checks it against its schema
(:mod:`companion.schema`: unknown / missing key, wrong type, out of range) and builds the core
object; a value the schema lets through but the core refuses (a cross-key check, e.g. a vehicle
that cannot hover) comes back from the core as a
:class:`~companion.core.errors.ParameterError`, reported as a :class:`ConfigError` for that key
(``e.key``, ``e.allowed``, ``e.got``: the message text is never read). Any ConfigError names the
file, the dotted key and what is allowed; the CLI exits with status 2 and that one line.

Preset names: ``resolve_preset("vehicles", "z410")`` is ``CONFIG_DIR / "vehicles" / "z410.yaml"``;
a value containing ``/`` or ending in ``.yaml`` is a path and used as given.
"""
from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Callable

from companion.core.errors import ParameterError
from companion.schema import (NUMBER_OR_LIST3, REQUIRED, ConfigError, Field, Said, describe_schema,
                              load_config, load_yaml, tagged_schema, validate)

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


def _core_error(file, e: ValueError, default_key: str) -> ConfigError:
    """The core's :class:`ParameterError` as a ConfigError for its ``key``; any other ValueError
    (no key to name) for ``default_key``. The message text is never read for a key."""
    if isinstance(e, ParameterError):
        return ConfigError(file, e.key, e.allowed, e.got)
    return ConfigError(file, default_key, str(e), Said("a value the model refuses"))


def _built(file, default_key: str, build: Callable, *args):
    """``build(*args)`` (a core constructor), its refusal reported by :func:`_core_error`."""
    try:
        return build(*args)
    except ValueError as e:
        raise _core_error(file, e, default_key) from None


# -- vehicle files ------------------------------------------------------------------------------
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
    return _built(path, "(vehicle)", VehicleParams.from_mapping, load_config(path, VEHICLE_SCHEMA))


# -- trajectory files ---------------------------------------------------------------------------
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
    return validate(data, tagged_schema(data, str(path), "kind", TRAJECTORY_SCHEMAS), str(path))


def build_trajectory(spec: Mapping, file="(trajectory)"):
    """``companion.core.trajectories.build(spec)``, its refusals reported as ConfigError."""
    from companion.core import trajectories

    return _built(file, "(trajectory)", trajectories.build, spec)


def load_trajectory(name_or_path):
    """``configs/trajectories/<name>.yaml`` (or a path) -> a core Trajectory (``sample(t_s)``)."""
    path = resolve_preset("trajectories", name_or_path)
    return build_trajectory(load_trajectory_spec(path), path)


# -- controller sections of a gain file ---------------------------------------------------------
def _field_from_spec_entry(e: Mapping, required: bool, channels: int) -> Field:
    """A Field for one entry of ``companion.core.controllers.SPEC_KEYS`` (same bounds, open or
    closed; ``controllers.check_spec`` runs after it for what depends on the step)."""
    default = REQUIRED if required else e.get("default", REQUIRED)
    doc, kind = e.get("meaning", ""), e["kind"]
    hi = e.get("max")
    bounds = dict(min=e.get("min"), max=None if hi == math.inf and not e.get("allow_inf") else hi,
                  min_open=e.get("min_open", False), max_open=e.get("max_open", False))
    if kind == "choice":
        return Field(str, choices=tuple(e["choices"]), default=default, doc=doc)
    if kind == "bool":
        return Field(bool, default=default, doc=doc)
    if kind == "band":
        item = Field(float, min=bounds["min"], min_open=bounds["min_open"])
        return Field(list, length=2, item=item, default=default, doc=doc)
    ftype = {"number": float, "integer": int, "per_axis": NUMBER_OR_LIST3 if channels == 3 else float}
    if kind not in ftype:
        raise TypeError(f"controllers.SPEC_KEYS: unknown kind {kind!r}")
    return Field(ftype[kind], **bounds, default=default, doc=doc)


def controller_schemas(channels: int = 3) -> dict[str, dict]:
    """Schema per controller ``type`` for a gain-file section, built from ``SPEC_KEYS``."""
    from companion.core.controllers import SPEC_KEYS

    return {ctype: {**{k: _field_from_spec_entry(e, True, channels)
                       for k, e in keys["required"].items()},
                    **{k: _field_from_spec_entry(e, False, channels)
                       for k, e in keys["optional"].items()},
                    "type": Field(str, choices=(ctype,), doc="the control law")}
            for ctype, keys in SPEC_KEYS.items()}


def validate_controller(data: Any, file: str, section: str, *, step_s: float,
                        channels: int = 3) -> dict:
    """Check one controller section (``position:`` / ``attitude:``) of a gain file.

    The schema first (types, ranges, unknown and missing keys), then
    ``controllers.check_spec`` for what depends on the step (e.g. an Oustaloup band below
    Nyquist); either reports ``<file>: <section>.<key>: ...``.
    """
    from companion.core import controllers

    schema = tagged_schema(data, file, "type", controller_schemas(channels), prefix=section)
    spec = validate(data, schema, file, _prefix=section)
    try:
        controllers.check_spec(spec, step_s, channels)
    except ParameterError as e:
        raise ConfigError(file, f"{section}.{e.key}", e.allowed, e.got) from None
    return spec


# -- disturbance files --------------------------------------------------------------------------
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
    **{name: Field(dict, schema=schema, default=None, doc="section (absent or null: off)")
       for name, schema in DISTURBANCE_SECTIONS.items()},
}


def load_disturbance_spec(name_or_path) -> dict:
    """The checked mapping of a disturbance file; absent sections come back as None (off)."""
    from companion.core import disturbance

    path = resolve_preset("disturbances", name_or_path)
    data = load_yaml(path)
    top = validate({} if data is None else data, DISTURBANCE_SCHEMA, str(path))  # empty: none
    _built(path, "(disturbance)", disturbance.build, top, 0)  # cross-key: t_end_s > t_start_s ...
    return top


def load_disturbance(name_or_path, seed: int = 0):
    """``configs/disturbances/<name>.yaml`` (or a path) -> ``core.disturbance.Disturbance`` seeded."""
    from companion.core import disturbance

    path = resolve_preset("disturbances", name_or_path)
    return _built(path, "(disturbance)", disturbance.build, load_disturbance_spec(path), seed)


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
        "tilt_max_deg": Field(float, min=0.0, max=90.0, min_open=True, max_open=True, default=45.0,
                              doc="largest tilt the position loop asks for, degrees "
                                  "(PX4 MPC_TILTMAX_AIR)"),
        "thrust_min_norm": Field(float, min=0.0, max=1.0, max_open=True, default=0.12,
                                 doc="least collective thrust, fraction of the maximum "
                                     "(MPC_THR_MIN)"),
        "thrust_max_norm": Field(float, min=0.0, max=1.0, min_open=True, default=1.0,
                                 doc="largest collective thrust, fraction of the maximum, "
                                     "> thrust_min_norm and above hover (MPC_THR_MAX)"),
        "rate_max_deg_s": Field(NUMBER_OR_LIST3, min=0.0, max=3600.0, min_open=True,
                                default=[220.0, 220.0, 200.0],
                                doc="body-rate limits, deg/s (MC_ROLLRATE_MAX ...)"),
        "feedforward": Field(bool, default=True,
                             doc="feed the reference acceleration (position loop) and the "
                                 "reference attitude's body rate (attitude loop) forward"),
        "thrust_projection": Field(str, choices=("planned", "current"), default="planned",
                                   doc="the tilt the collective thrust is projected with: the "
                                       "wanted attitude's, or the current one (slow attitude "
                                       "loops)"),
        "yaw_weight": Field(float, min=0.0, max=1.0, min_open=True, default=1.0,
                            doc="heading share of the attitude error, roll/pitch first "
                                "(PX4 MC_YAW_WEIGHT)"),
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
    loop = top[LOOP_SECTION]
    if not loop["thrust_max_norm"] > loop["thrust_min_norm"]:
        raise ConfigError(file, f"{LOOP_SECTION}.thrust_max_norm",
                          f"a number in (thrust_min_norm = {loop['thrust_min_norm']:g}, 1]",
                          loop["thrust_max_norm"])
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

    _built(file, LOOP_SECTION, simulate.LoopSettings.from_mapping, gains[LOOP_SECTION], vehicle)
