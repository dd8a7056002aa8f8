"""companion/config.py: the schema primitives, the loaders, and every shipped YAML file."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion import config
from companion.config import CONFIG_DIR, ConfigError, Field, load_config, resolve_preset, validate

SCHEMA = {
    "mass_kg": Field(float, min=0.01, max=100.0, doc="take-off mass"),
    "layout": Field(str, choices=("+", "x")),
    "inertia": Field(list, length=3, item=Field(float, min=0.0)),
    "drag": Field("number-or-list3", min=0.0, default=0.0),
    "memory": Field(int, min=1, default=64),
    "enabled": Field(bool, default=True),
    "label": Field(str, default=None),
    "limits": {"tilt_max_deg": Field(float, min=0.0, max=90.0, default=35.0)},
}
GOOD = {"mass_kg": 1.5, "layout": "x", "inertia": [0.02, 0.02, 0.04]}


def _error(data, schema=SCHEMA) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        validate(data, schema, "vehicle.yaml")
    return info.value


def test_a_valid_mapping_comes_back_with_the_defaults_filled_in():
    # GIVEN a mapping with only the required keys  WHEN validated
    out = validate(dict(GOOD), SCHEMA, "vehicle.yaml")
    # THEN defaults appear, nested ones included, and numbers are floats
    assert out["drag"] == 0.0 and out["memory"] == 64 and out["enabled"] is True
    assert out["label"] is None and out["limits"] == {"tilt_max_deg": 35.0}
    assert out["inertia"] == [0.02, 0.02, 0.04]


def test_an_integer_is_accepted_where_a_number_is_wanted_and_becomes_a_float():
    out = validate({**GOOD, "mass_kg": 2}, SCHEMA, "vehicle.yaml")
    assert out["mass_kg"] == 2.0 and isinstance(out["mass_kg"], float)


def test_the_message_has_the_shape_file_key_allowed_got():
    # GIVEN an out-of-range mass  WHEN validated  THEN str(e) is "<file>: <key>: <allowed>, got <v>"
    e = _error({**GOOD, "mass_kg": 0.0})
    assert (e.file, e.key) == ("vehicle.yaml", "mass_kg")
    assert e.allowed == "number in [0.01, 100]"
    assert str(e) == "vehicle.yaml: mass_kg: number in [0.01, 100], got 0.0"


def test_an_unknown_key_is_refused_and_the_allowed_keys_are_listed():
    e = _error({**GOOD, "mas_kg": 1.0})
    assert e.key == "mas_kg"
    assert "mass_kg" in e.allowed and "layout" in e.allowed


def test_an_unknown_nested_key_is_named_with_its_dotted_path():
    e = _error({**GOOD, "limits": {"tilt_max": 30}})
    assert e.key == "limits.tilt_max" and "tilt_max_deg" in e.allowed


def test_a_missing_required_key_is_named_and_says_what_it_must_be():
    data = dict(GOOD)
    del data["layout"]
    e = _error(data)
    assert e.key == "layout" and "required" in e.allowed and "'x'" in e.allowed
    assert str(e).endswith("got nothing (the key is missing)")


@pytest.mark.parametrize("key, value", [
    ("mass_kg", "heavy"), ("mass_kg", True), ("mass_kg", None), ("mass_kg", float("nan")),
    ("mass_kg", [1.0]), ("memory", 2.5), ("memory", True), ("enabled", "yes"), ("enabled", 1),
    ("layout", 1), ("inertia", 0.02), ("inertia", {"x": 1}), ("limits", 5), ("drag", "none"),
])
def test_a_value_of_the_wrong_type_is_refused(key, value):
    e = _error({**GOOD, key: value})
    assert e.key == key or e.key.startswith(key + "[")


@pytest.mark.parametrize("data, key", [
    ({**GOOD, "mass_kg": 100.5}, "mass_kg"),
    ({**GOOD, "memory": 0}, "memory"),
    ({**GOOD, "layout": "h"}, "layout"),
    ({**GOOD, "inertia": [0.02, 0.02]}, "inertia"),
    ({**GOOD, "inertia": [0.02, -0.02, 0.04]}, "inertia[1]"),
    ({**GOOD, "drag": [0.1, 0.1]}, "drag"),
    ({**GOOD, "drag": [0.1, 0.1, -1]}, "drag[2]"),
    ({**GOOD, "drag": -0.1}, "drag"),
    ({**GOOD, "limits": {"tilt_max_deg": 91}}, "limits.tilt_max_deg"),
])
def test_a_value_out_of_range_is_refused_with_the_bounds(data, key):
    e = _error(data)
    assert e.key == key


def test_bounds_are_inclusive():
    out = validate({**GOOD, "mass_kg": 100.0, "limits": {"tilt_max_deg": 0}}, SCHEMA, "f.yaml")
    assert out["mass_kg"] == 100.0 and out["limits"]["tilt_max_deg"] == 0.0


def test_number_or_list3_takes_either_form():
    assert validate({**GOOD, "drag": 0.1}, SCHEMA, "f")["drag"] == 0.1
    assert validate({**GOOD, "drag": [0.1, 0, 2]}, SCHEMA, "f")["drag"] == [0.1, 0.0, 2.0]


def test_true_is_not_taken_for_the_choice_one():
    schema = {"n": Field(int, choices=(1, 2))}
    assert validate({"n": 1}, schema, "f") == {"n": 1}
    assert _error({"n": True}, schema).key == "n"


def test_a_list_of_mappings_is_checked_item_by_item():
    schema = {"legs": Field(list, item={"t_s": Field(float, min=0.0)})}
    assert validate({"legs": [{"t_s": 1}]}, schema, "f") == {"legs": [{"t_s": 1.0}]}
    assert _error({"legs": [{"t_s": 1}, {"t": 2}]}, schema).key == "legs[1].t"


def test_an_empty_document_or_a_non_mapping_is_refused_at_the_top_level():
    assert _error(None).key == "(top level)"
    assert _error([1, 2]).key == "(top level)"


def test_load_config_reports_a_missing_file(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "nope.yaml", SCHEMA)
    assert info.value.file.endswith("nope.yaml") and "no such file" in str(info.value)


def test_load_config_reports_bad_yaml_with_the_line(tmp_path):
    # GIVEN a file with an unclosed bracket on line 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("inertia: [0.02, 0.02\nlayout: x\n")
    # WHEN loaded  THEN the error names the file and the line, and says YAML syntax is wanted
    with pytest.raises(ConfigError) as info:
        load_config(bad, SCHEMA)
    assert info.value.file == str(bad)
    assert info.value.key.startswith("line ") and "YAML" in info.value.allowed


def test_load_config_reads_and_validates(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("mass_kg: 1.5\nlayout: x\ninertia: [0.02, 0.02, 0.04]\n")
    assert load_config(good, SCHEMA)["memory"] == 64


def test_a_preset_name_resolves_under_the_config_dir_and_a_path_is_kept():
    names = config.preset_names("vehicles")
    if names:
        assert resolve_preset("vehicles", names[0]) == CONFIG_DIR / "vehicles" / f"{names[0]}.yaml"
    assert resolve_preset("vehicles", "my/own.yaml") == Path("my/own.yaml")
    assert resolve_preset("vehicles", "own.yaml") == Path("own.yaml")


def test_an_unknown_preset_name_lists_the_presets_there_are():
    with pytest.raises(ConfigError) as info:
        resolve_preset("vehicles", "no-such-vehicle")
    assert info.value.got == "no-such-vehicle" and "preset" in info.value.allowed


def test_describe_schema_gives_one_line_per_key():
    lines = config.describe_schema(SCHEMA)
    assert "mass_kg: number in [0.01, 100] - take-off mass" in lines
    assert any(line.startswith("limits.tilt_max_deg:") for line in lines)


# ------------------------------------------------------------------------------------------------
# The loaders of the core's files
# ------------------------------------------------------------------------------------------------

def _write(tmp_path, name, text) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _vehicle_yaml(**override) -> str:
    base = {"name": "test", "mass_kg": 1.4, "g": 9.81, "inertia": [0.02, 0.02, 0.035],
            "arm_m": 0.205, "layout": "x", "thrust_coeff": 1.2e-5, "torque_coeff": 2.0e-7,
            "rotor_min_rad_s": 100.0, "rotor_max_rad_s": 900.0, "motor_tau_s": 0.03,
            "drag_linear": [0.1, 0.1, 0.2], "drag_angular": [0.001, 0.001, 0.002]}
    base.update(override)
    import yaml
    return yaml.safe_dump({k: v for k, v in base.items() if v is not None})


def test_a_vehicle_file_loads_into_vehicle_params(tmp_path):
    v = config.load_vehicle(_write(tmp_path, "v.yaml", _vehicle_yaml()))
    assert v.name == "test" and v.layout == "x" and v.inertia.shape == (3,)
    assert 0.0 < v.hover_thrust_norm < 1.0


def test_a_vehicle_that_cannot_hover_is_refused_naming_the_keys(tmp_path):
    # GIVEN rotors too weak for the mass: each value is in range on its own
    path = _write(tmp_path, "weak.yaml", _vehicle_yaml(rotor_max_rad_s=300.0))
    # WHEN loaded  THEN the model's refusal comes back as a ConfigError for those keys
    with pytest.raises(ConfigError) as info:
        config.load_vehicle(path)
    assert info.value.file == str(path) and "rotor_max_rad_s" in info.value.key
    assert "hover" in info.value.allowed


def test_a_vehicle_with_idle_above_full_speed_is_refused(tmp_path):
    path = _write(tmp_path, "v.yaml", _vehicle_yaml(rotor_min_rad_s=950.0))
    with pytest.raises(ConfigError) as info:
        config.load_vehicle(path)
    assert info.value.key == "rotor_max_rad_s"


def test_a_trajectory_kind_selects_its_keys(tmp_path):
    # GIVEN a hover file with a spiral's key  WHEN loaded  THEN that key is unknown for a hover
    path = _write(tmp_path, "t.yaml", "kind: hover\nduration_s: 5\nposition_m: [0, 0, -2]\n"
                                      "radius_m: 3\n")
    with pytest.raises(ConfigError) as info:
        config.load_trajectory(path)
    assert info.value.key == "radius_m" and "position_m" in info.value.allowed


def test_a_trajectory_without_a_known_kind_is_refused(tmp_path):
    with pytest.raises(ConfigError) as info:
        config.load_trajectory(_write(tmp_path, "t.yaml", "kind: helix\nduration_s: 5\n"))
    assert info.value.key == "kind" and "'spiral'" in info.value.allowed


def test_a_trajectory_ramp_longer_than_the_run_is_refused_by_the_model(tmp_path):
    path = _write(tmp_path, "t.yaml", "kind: circle\nduration_s: 5\ncenter_m: [0, 0, -3]\n"
                                      "radius_m: 2\nomega_rad_s: 0.5\nramp_s: 8\n")
    with pytest.raises(ConfigError) as info:
        config.load_trajectory(path)
    assert info.value.key == "ramp_s"


def test_a_trajectory_loads_and_samples(tmp_path):
    path = _write(tmp_path, "t.yaml", "kind: hover\nduration_s: 5\nposition_m: [1, 2, -3]\n")
    traj = config.load_trajectory(path)
    assert traj.duration_s == 5.0 and list(traj.sample(1.0).p) == [1.0, 2.0, -3.0]


def test_an_empty_disturbance_file_means_no_disturbance(tmp_path):
    spec = config.load_disturbance_spec(_write(tmp_path, "d.yaml", "# nothing\n"))
    assert all(spec[s] is None for s in config.DISTURBANCE_SECTIONS)
    assert config.disturbance_window(spec) is None


def test_a_disturbance_section_is_checked_with_dotted_keys(tmp_path):
    path = _write(tmp_path, "d.yaml", "control_noise:\n  t_start_s: 15\n  t_end_s: 20\n"
                                      "  sigma_pos_m_s2: -1\n  sigma_att_rad_s2: 1\n")
    with pytest.raises(ConfigError) as info:
        config.load_disturbance(path)
    assert info.value.key == "control_noise.sigma_pos_m_s2"


def test_a_disturbance_window_ending_before_it_starts_is_refused(tmp_path):
    path = _write(tmp_path, "d.yaml", "control_noise:\n  t_start_s: 15\n  t_end_s: 10\n"
                                      "  sigma_pos_m_s2: 1\n  sigma_att_rad_s2: 1\n")
    with pytest.raises(ConfigError) as info:
        config.load_disturbance(path)
    assert info.value.key == "control_noise.t_end_s"


def test_the_control_noise_window_is_the_figures_close_up(tmp_path):
    path = _write(tmp_path, "d.yaml", "control_noise:\n  t_start_s: 15\n  t_end_s: 20\n"
                                      "  sigma_pos_m_s2: 1\n  sigma_att_rad_s2: [1, 1, 0.5]\n")
    assert config.disturbance_window(config.load_disturbance_spec(path)) == (15.0, 20.0)
    d = config.load_disturbance(path, seed=7)
    assert d.seed == 7


# ------------------------------------------------------------------------------------------------
# Every shipped file through its loader (drift between schemas and files fails here)
# ------------------------------------------------------------------------------------------------

def _loader_for(rel: Path):
    """The loader that reads a file under configs/ (the plant's and the service's are theirs)."""
    import importlib

    folder = rel.parts[0] if len(rel.parts) > 1 else None
    if folder == "vehicles":
        return config.load_vehicle
    if folder == "trajectories":
        return config.load_trajectory
    if folder == "disturbances":
        return config.load_disturbance
    if folder == "gains":
        return config.load_gains
    if folder == "scenarios":
        return importlib.import_module("hil.scenario").load_scenario
    if rel == Path("companion.yaml"):
        return importlib.import_module("companion.service.settings").load
    return None


SHIPPED = sorted(p.relative_to(CONFIG_DIR) for p in CONFIG_DIR.rglob("*")
                 if p.suffix in (".yaml", ".yml"))


@pytest.mark.parametrize("rel", SHIPPED, ids=[str(p) for p in SHIPPED])
def test_every_shipped_yaml_file_loads_through_its_loader(rel):
    # GIVEN a file under configs/  WHEN its loader reads it by path  THEN no ConfigError is raised
    loader = _loader_for(rel)
    assert loader is not None, f"configs/{rel}: no loader reads this folder; add one to config.py"
    assert loader(str(CONFIG_DIR / rel)) is not None


def test_every_vehicle_gain_pair_shipped_is_flyable():
    # GIVEN every shipped vehicle and gain file  THEN the gain file's loop limits fit the vehicle
    # (thrust_max_norm above its hover thrust), as the CLI checks before a run
    for v in config.preset_names("vehicles"):
        vehicle = config.load_vehicle(v)
        for g in config.preset_names("gains"):
            config.check_loop_for_vehicle(config.load_gains(g), vehicle, g)


@pytest.mark.parametrize("gains", ["pid", "fopid", "fopid-splane"])
def test_the_paper_vehicle_flies_eq_21_inside_its_envelope(gains):
    # GIVEN the paper's vehicle, eq. 21 and a paper gain file
    vehicle = config.load_vehicle(config.resolve_preset("vehicles", "paper"))
    traj = config.load_trajectory(config.resolve_preset("trajectories", "spiral-paper"))
    g = config.load_gains(gains)
    loop, u_max = g["loop"], float(g["position"]["output_limit"])
    a_h = max(math.hypot(*traj.sample(t).a[:2]) for t in np.linspace(0.0, traj.duration_s, 81))
    tilt = math.radians(loop["tilt_max_deg"])
    # THEN the tilt limit leaves the position controller its whole horizontal output limit on top
    # of what the spiral itself needs (a limit the controller can never reach is a design error)
    assert math.tan(tilt) * vehicle.g >= 0.99 * (a_h + math.hypot(u_max, u_max))  # 78 deg: 78.02 rounded
    # AND at that tilt the thrust it may use still holds its altitude, with 10 % to spare
    thrust = loop["thrust_max_norm"] * vehicle.max_thrust_n
    assert thrust * math.cos(tilt) >= 1.1 * vehicle.mass_kg * vehicle.g


def test_the_cli_defaults_and_the_paper_scenario_are_shipped_presets():
    from companion import bench, cli

    wanted = [("trajectories", cli.DEFAULTS["trajectory"]), ("vehicles", cli.DEFAULTS["vehicle"]),
              ("gains", cli.DEFAULTS["controller"]), ("disturbances", cli.DEFAULTS["disturbance"])]
    wanted += [("gains", c) for c in cli.COMPARE_DEFAULT.split(",")]
    wanted += [(k, bench.PAPER_SCENARIO[n]) for k, n in (
        ("trajectories", "trajectory"), ("vehicles", "vehicle"), ("gains", "controller"),
        ("disturbances", "disturbance"))]
    missing = [f"{k}/{n}.yaml" for k, n in wanted if n not in config.preset_names(k)]
    assert not missing, f"presets the CLI names but configs/ lacks: {missing}"


def test_the_gain_loop_schema_matches_what_simulate_reads():
    from companion.core import simulate

    loop = config.GAINS_SCHEMA[config.LOOP_SECTION]
    assert set(loop) == set(simulate.LOOP_KEYS)
    assert {k: f.default for k, f in loop.items()} == simulate.LOOP_DEFAULTS


def test_the_controller_schemas_cover_every_spec_key():
    from companion.core.controllers import SPEC_KEYS

    for ctype, schema in config.controller_schemas().items():
        keys = set(SPEC_KEYS[ctype]["required"]) | set(SPEC_KEYS[ctype]["optional"])
        assert set(schema) == keys


def test_infinity_is_accepted_only_where_the_bound_is_infinite():
    schema = {"limit": Field(float, min=0.0, max=math.inf), "gain": Field(float, min=0.0)}
    assert validate({"limit": math.inf, "gain": 1}, schema, "f")["limit"] == math.inf
    assert _error({"limit": 1.0, "gain": math.inf}, schema).key == "gain"


def test_an_empty_nested_mapping_whose_keys_all_have_defaults_takes_them():
    out = validate({**GOOD, "limits": None}, SCHEMA, "f")
    assert out["limits"] == {"tilt_max_deg": 35.0}


def test_the_config_dir_is_the_env_then_the_checkout_then_the_working_directory(tmp_path, monkeypatch):
    # GIVEN each of the three places the presets can come from
    import companion.config as cfgmod
    monkeypatch.setenv("COMPANION_CONFIG_DIR", str(tmp_path / "elsewhere"))
    # THEN the environment wins
    assert cfgmod._default_config_dir() == tmp_path / "elsewhere"
    monkeypatch.delenv("COMPANION_CONFIG_DIR")
    # THEN in a checkout it is the configs/ folder beside the package
    assert cfgmod._default_config_dir() == Path(cfgmod.__file__).resolve().parent.parent / "configs"
    # WHEN the package is installed without its checkout (no configs/ beside it)
    monkeypatch.setattr(cfgmod, "__file__", str(tmp_path / "site-packages" / "companion" / "config.py"))
    monkeypatch.chdir(tmp_path)
    # THEN ./configs of the working directory is used when there is one
    (tmp_path / "configs").mkdir()
    assert cfgmod._default_config_dir() == tmp_path / "configs"
    # WHEN there is none, but a wheel installed its copy under the prefix
    (tmp_path / "configs").rmdir()
    shared = tmp_path / "prefix" / "share" / "companion" / "configs"
    shared.mkdir(parents=True)
    monkeypatch.setattr(cfgmod.sys, "prefix", str(tmp_path / "prefix"))
    # THEN that copy is used
    assert cfgmod._default_config_dir() == shared
    # AND with neither, ./configs is named (the loaders report it missing)
    shared.rmdir()
    assert cfgmod._default_config_dir() == tmp_path / "configs"


def test_a_wheel_carries_every_preset_folder_as_data_files():
    # GIVEN pyproject's data-files (what a wheel installs under <prefix>/share/companion/configs)
    import fnmatch
    import tomllib
    root = Path(__file__).resolve().parents[2]
    data = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    # THEN every file under configs/ matches one pattern, installed in its own folder
    for f in sorted(p for p in (root / "configs").rglob("*") if p.is_file()):
        rel = f.relative_to(root).as_posix()
        dest = "share/companion/" + f.parent.relative_to(root).as_posix()
        assert any(fnmatch.fnmatch(rel, pat) for pat in data.get(dest, [])), \
            f"{rel}: not in [tool.setuptools.data-files] {dest!r}"


# ------------------------------------------------------------------------------------------------
# The core's errors are structured: the key reported is the error's key, never read from its text
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["mass_kg: a number in [0, 1], got 3", "", "no colon at all",
                                  "rotor_min_rad_s / g: reworded, got 7"])
def test_a_reworded_core_message_cannot_change_the_key_reported(tmp_path, monkeypatch, text):
    # GIVEN the vehicle model refusing a good file with a ParameterError for thrust_coeff whose
    # message text says anything at all (a reworded message, or one naming another key)
    from companion.core import errors, vehicle

    class Reworded(errors.ParameterError):
        def __str__(self) -> str:
            return text

    def refuse(cls, d):
        raise Reworded("thrust_coeff", "whatever the core now says", 1.2e-5)

    monkeypatch.setattr(vehicle.VehicleParams, "from_mapping", classmethod(refuse))
    path = _write(tmp_path, "v.yaml", _vehicle_yaml())
    # WHEN loaded  THEN the ConfigError names the error's key, allowed and got, whatever its text
    with pytest.raises(ConfigError) as info:
        config.load_vehicle(path)
    assert (info.value.key, info.value.allowed, info.value.got) == (
        "thrust_coeff", "whatever the core now says", 1.2e-5)
    assert str(info.value) == f"{path}: thrust_coeff: whatever the core now says, got 1.2e-05"


def test_every_core_refusal_a_loader_reports_carries_the_key_the_file_spells(tmp_path):
    # GIVEN values each schema lets through but the core refuses (cross-key checks)
    cases = [
        (config.load_vehicle, _vehicle_yaml(rotor_min_rad_s=950.0), "rotor_max_rad_s"),
        (config.load_trajectory, "kind: circle\nduration_s: 5\ncenter_m: [0, 0, -3]\n"
                                 "radius_m: 2\nomega_rad_s: 0\n", "omega_rad_s"),
        (config.load_disturbance, "gusts:\n  amplitude_n: [3, 1]\n  duration_s: [1, 2]\n"
                                  "  mean_interval_s: 4\n", "gusts.amplitude_n"),
    ]
    for loader, text, key in cases:
        with pytest.raises(ConfigError) as info:
            loader(_write(tmp_path, "f.yaml", text))
        # THEN the key comes from the core's ParameterError, as the file spells it
        assert info.value.key == key, str(info.value)


def test_an_integer_beyond_any_float_is_refused_not_a_crash():
    # GIVEN 10**400 (YAML reads it as an int) where a number is wanted  THEN a ConfigError
    assert _error({**GOOD, "mass_kg": 10 ** 400}).key == "mass_kg"


def test_a_key_with_a_newline_is_shown_escaped_so_the_message_stays_one_line():
    e = _error({**GOOD, "a\nb": 1})
    assert "\n" not in str(e) and "'a\\nb'" in str(e)


def _core_builders():
    """(what, build(mapping), the shipped mapping, {dotted key: how to put a value there})."""
    import yaml

    from companion.core import controllers, disturbance, simulate, trajectories, vehicle

    def shipped(rel):
        return yaml.safe_load((CONFIG_DIR / rel).read_text(encoding="utf-8"))

    def put(section, key):
        return lambda base, bad: {**base, section: {**base[section], key: bad}}

    out = [("vehicle", vehicle.VehicleParams.from_mapping, shipped("vehicles/z410.yaml"),
            {k: None for k in config.VEHICLE_SCHEMA if k != "notes"})]
    for kind in config.TRAJECTORY_SCHEMAS:
        out.append((f"trajectory {kind}", trajectories.build, shipped(f"trajectories/{kind}.yaml"),
                    {k: None for k in config.TRAJECTORY_SCHEMAS[kind]}))
    dist = {**shipped("disturbances/paper.yaml"), **shipped("disturbances/gusts.yaml"),
            **shipped("disturbances/square-wind.yaml"), **shipped("disturbances/constant-wind.yaml"),
            "turbulence": {"sigma_n": 1.0, "tau_s": 1.0}}
    out.append(("disturbance", lambda d: disturbance.build(d, 0), dist,
                {f"{s}.{k}": put(s, k) for s, keys in config.DISTURBANCE_SECTIONS.items()
                 for k in keys}))
    veh = config.load_vehicle("z410")
    out.append(("loop", lambda d: simulate.LoopSettings.from_mapping(d["loop"], veh),
                {"loop": {}}, {f"loop.{k}": put("loop", k) for k in simulate.LOOP_KEYS}))
    gains = config.load_gains("fopid-splane")["position"]
    out.append(("controller", lambda d: controllers.build(d, 0.01, 3), gains,
                {k: None for k in controllers.SPEC_KEYS["fopid-splane"]["optional"]}
                | {k: None for k in controllers.SPEC_KEYS["fopid-splane"]["required"]}))
    return out


@pytest.mark.parametrize("what, build, base, keys", _core_builders(),
                         ids=[b[0] for b in _core_builders()])
def test_the_core_names_each_bad_value_by_the_key_its_file_spells(what, build, base, keys):
    # GIVEN a shipped mapping and, for each key its schema has, values of the wrong kind or range
    # given to the core directly (no schema in front)
    from companion.core.errors import ParameterError

    for key, put in keys.items():
        refused = False
        for bad in ("x", -1e9, [1], True):
            data = put(base, bad) if put else {**base, key: bad}
            try:
                build(data)
            except ParameterError as e:
                # THEN a refusal is a ParameterError whose key is the file's (dotted) key
                assert e.key == key, f"{what}: {key} = {bad!r} reported as {e.key!r}"
                refused = True
        # AND every key refuses at least one of them (nothing slips past as another exception)
        assert refused, f"{what}: {key} accepted 'x', -1e9, [1] and true"
