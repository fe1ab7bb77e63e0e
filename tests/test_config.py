"""Scenario config: defaults, validation messages, YAML loading, overrides, renamed keys, bad input
(strict types, non-finite values, deep nesting, alias bombs, binary files), the field reference."""

import math
import time
import typing

import pytest
from pydantic import BaseModel

from evnav.config import (
    MAX_DEPTH,
    QUOTE_CHARS,
    SECTIONS,
    ConfigError,
    ImuConfig,
    LegConfig,
    MountConfig,
    ScenarioConfig,
    VehicleConfig,
    dump_config,
    is_expert,
    load_config,
    override,
    parse_config,
    parse_sets,
)
from evnav.sim.run import resolve_scenario, shipped_scenarios


def test_defaults_are_the_default_mission():
    cfg = parse_config({})
    assert cfg.duration_s == 600.0 and cfg.seed == 1
    assert cfg.guidance.standoff_m == 0.6 and cfg.guidance.speed_mps == 0.03
    assert cfg.nav.init_pos_err_mm == 20.0 and cfg.nav.init_att_err_deg == 0.5 and cfg.nav.prediction == "thrust"
    assert cfg.imu.rate_hz == 100.0 and cfg.laser.rate_hz == 30.0 and cfg.laser.stripe_noise_px == 0.1


@pytest.mark.parametrize(
    "data, field",
    [
        ({"guidance": {"speed_mps": 0.1}}, "guidance.speed_mps"),
        ({"guidance": {"standoff_m": 1.2}}, "guidance.standoff_m"),
        ({"duration_s": -1}, "duration_s"),
        ({"target": {"units": "parsec"}}, "target.units"),
        ({"target": {"scale": 0}}, "target.scale"),
        ({"nav": {"scan_window_s": float("nan")}}, "nav.scan_window_s"),
        ({"nav": {"fix_error_order": 3}}, "nav.fix_error_order"),
        ({"nav": {"verify_sigma_mm": -1}}, "nav.verify_sigma_mm"),
        ({"laser": {"typo": 1}}, "laser.typo"),
        ({"control": {"rate_hz": 7}}, "control.rate_hz"),
        ({"laser": {"dropouts_s": [[50, 40]]}}, "dropouts_s"),
        ({"laser": {"lines": 3}}, "laser.lines"),
        ({"laser": {"line2_theta_deg": 12.0}}, "laser: line2_theta_deg is set but lines is 1"),
    ],
)
def test_bad_settings_name_field_in_one_line(data, field):
    with pytest.raises(ConfigError) as e:
        parse_config(data, "scn.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("scn.yaml:") and field in msg


def test_yaml_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: [1,\n")
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_config(lst)


def test_round_trip_and_override(tmp_path):
    cfg = override(parse_config({}), {"seed": 7, "nav.scan_window_s": 0.5})
    assert cfg.seed == 7 and cfg.nav.scan_window_s == 0.5
    f = tmp_path / "resolved.yaml"
    f.write_text(dump_config(cfg))
    again = load_config(f)
    assert again == cfg
    with pytest.raises(ConfigError, match="duration_s"):
        override(cfg, {"duration_s": 0})


def test_shipped_scenarios_and_resolution(tmp_path):
    names = shipped_scenarios()
    assert "default" in names
    assert resolve_scenario("default") == names["default"]
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        resolve_scenario("nope")
    with pytest.raises(ConfigError, match="no such mesh file"):
        resolve_scenario(None, {"target.file": str(tmp_path / "none.stl")})


def test_default_laser_settings_build_the_papers_rig():
    from evnav.sensors.laser import LaserRig
    from evnav.sim.build import laser_rig

    assert laser_rig(parse_config({})) == LaserRig.paper()
    other = laser_rig(parse_config({"laser": {"theta_deg": 14.0, "d0_mm": 550.0}}))
    assert abs(other.theta_rad - 0.24434609527920614) < 1e-12 and abs(other.d0_m - 0.55) < 1e-12


def test_second_line_rig_is_the_first_unless_calibrated_apart():
    from evnav.sim.build import laser_rig, laser_rig2

    assert laser_rig2(parse_config({})) is None
    cfg = parse_config({"laser": {"lines": 2}})
    assert laser_rig2(cfg) == laser_rig(cfg)
    own = laser_rig2(parse_config({"laser": {"lines": 2, "line2_d0_mm": 600.0}}))
    assert abs(own.d0_m - 0.6) < 1e-12 and own.theta_rad == laser_rig(cfg).theta_rad


# ---------------------------------------------------------------- renamed settings

RENAMED = [
    ("laser", "model", "image", "laser.simulation"),
    ("vehicle", "thrust_n", 0.02, "vehicle.thrust_N"),
    ("vehicle", "thrust_scale_error_pct", 2.0, "vehicle.true_thrust_scale_error_pct"),
    ("vehicle", "pulse_error_pct", 1.0, "vehicle.true_pulse_error_pct"),
    ("nav", "thrust_error_pct", 1.5, "nav.assumed_pulse_error_pct"),
    ("nav", "thrust_scale_pct", 2.0, "nav.assumed_thrust_scale_error_pct"),
    ("nav", "init_pos_err_m", 0.0866, "nav.init_pos_err_mm"),
    ("nav", "init_vel_err_mps", 0.001, "nav.init_vel_err_mmps"),
]


@pytest.mark.parametrize("section, old, value, new", RENAMED)
def test_old_names_name_the_new_field(section, old, value, new, tmp_path):
    f = tmp_path / "old.yaml"
    f.write_text(f"{section}:\n  {old}: {value}\n")
    with pytest.raises(ConfigError) as e:
        load_config(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: {section}.{old} was renamed to {new}") and "\n" not in msg
    with pytest.raises(ConfigError, match=f"command line: {section}.{old} was renamed to {new}"):
        override(parse_config({}), {f"{section}.{old}": value})


def test_renamed_unit_gives_the_value_in_the_new_unit():
    with pytest.raises(ConfigError, match=r"0\.0866 is 86\.6 in the new unit"):
        parse_config({"nav": {"init_pos_err_m": 0.0866}})


def test_old_prediction_value_names_the_new_one():
    with pytest.raises(ConfigError, match="nav.prediction: 'model' was renamed to 'thrust'"):
        override(parse_config({}), parse_sets(["nav.prediction=model"]))
    assert override(parse_config({}), parse_sets(["nav.prediction=imu"])).nav.prediction == "imu"


def test_shipped_scenarios_use_the_new_names():
    cfg = shipped_scenarios()["bad-start"]
    assert cfg.nav.init_pos_err_mm == 86.6 and cfg.nav.init_pos_err_mm * 1e-3 == 0.0866  # the per-axis 15 cm / sqrt(3)


# ---------------------------------------------------------------- --set


def test_set_values_are_read_as_yaml():
    got = parse_sets(["nav.prediction=imu", "laser.dropouts_s=[[1,2]]", "duration_s=60", "nav.fix_assembly_errors=false",
                     "target.attitude_OT_deg=[0, 0, 90.5]", "name=a b"])
    assert got == {"nav.prediction": "imu", "laser.dropouts_s": [[1, 2]], "duration_s": 60,
                   "nav.fix_assembly_errors": False, "target.attitude_OT_deg": [0, 0, 90.5], "name": "a b"}
    cfg = override(parse_config({}), got)
    assert cfg.laser.dropouts_s == [(1.0, 2.0)] and cfg.target.attitude_OT_deg == (0.0, 0.0, 90.5)


@pytest.mark.parametrize("items, needle", [
    (["nav.prediction"], "expected KEY=VALUE"),
    (["=3"], "expected KEY=VALUE"),
    (["nav..x=3"], "expected KEY=VALUE"),
    (["seed=1", "seed=2"], "seed given twice"),
    (["laser.dropouts_s=[[1,2]"], "--set laser.dropouts_s: not valid YAML"),
])
def test_set_bad_syntax_is_one_line(items, needle):
    with pytest.raises(ConfigError, match=needle) as e:
        parse_sets(items)
    assert "\n" not in str(e.value)


def test_override_names_unknown_sections_and_indexes_legs():
    with pytest.raises(ConfigError, match="unknown setting 'navv.seed'"):
        override(parse_config({}), {"navv.seed": 1})
    with pytest.raises(ConfigError, match="nav.typo"):
        override(parse_config({}), {"nav.typo": 1})
    legs = [{"start_T": [0, 0, 0], "end_T": [1, 0, 0], "up_T": [0, 0, 1]}, {"start_T": [1, 0, 0], "end_T": [2, 0, 0],
                                                                            "up_T": [0, 0, 1]}]
    cfg = override(parse_config({"guidance": {"legs": legs}}), {"guidance.legs.1.speed_mps": 0.02})
    assert cfg.guidance.legs[1].speed_mps == 0.02 and cfg.guidance.legs[0].speed_mps is None
    with pytest.raises(ConfigError, match="is not a section or list index"):
        override(cfg, {"guidance.legs.5.speed_mps": 0.02})


# ---------------------------------------------------------------- bad input (issue 10, item 8)


@pytest.mark.parametrize("data, field", [
    ({"duration_s": True}, "duration_s"),
    ({"duration_s": "60"}, "duration_s"),
    ({"seed": 1.5}, "seed"),
    ({"nav": {"fix_error_order": True}}, "nav.fix_error_order"),
    ({"nav": {"fix_assembly_errors": 1}}, "nav.fix_assembly_errors"),
    ({"nav": {"max_scan_points": False}}, "nav.max_scan_points"),
])
def test_bools_and_strings_are_not_numbers(data, field):
    with pytest.raises(ConfigError, match=field):
        parse_config(data, "scn.yaml")


@pytest.mark.parametrize("text, field", [
    ("target:\n  attitude_OT_deg: [0, .nan, 0]\n", "target.attitude_OT_deg.1"),
    ("guidance:\n  start_T: [.nan, 0, 0]\n  heading_T: [0, 0, 1]\n", "guidance.start_T.0"),
    ("guidance:\n  start_T: [0, 0, .inf]\n  heading_T: [0, 0, 1]\n", "guidance.start_T.2"),
    ("duration_s: .nan\n", "duration_s"),
    ("vehicle:\n  mass_kg: .inf\n", "vehicle.mass_kg"),
])
def test_non_finite_values_name_field_and_file(text, field, tmp_path):
    f = tmp_path / "nan.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: {field}: Input should be a finite number") and "\n" not in msg


def test_deep_nesting_is_one_line_not_a_recursion_error(tmp_path):
    for text in ("seed: " + "[" * 3000 + "]" * 3000 + "\n",
                 "".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "x: 1\n"):
        f = tmp_path / "deep.yaml"
        f.write_text(text)
        with pytest.raises(ConfigError) as e:
            load_config(f)
        assert str(e.value) == f"{f}: nested deeper than {MAX_DEPTH} levels; a scenario has 4"
    deep: dict = {}
    node = deep
    for _ in range(3000):  # a dict built in Python: the same limit before pydantic recurses
        node["k"] = node = {}
    with pytest.raises(ConfigError, match="nested deeper"):
        parse_config(deep)


BILLION_LAUGHS = """\
a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
seed: *f
"""


def test_alias_expansion_is_refused_and_errors_quote_little(tmp_path):
    assert len(BILLION_LAUGHS.encode()) < 300  # 9^6 = 531,441 strings once expanded
    f = tmp_path / "laughs.yaml"
    f.write_text(BILLION_LAUGHS)
    t0 = time.process_time()
    with pytest.raises(ConfigError) as e:
        load_config(f)
    assert time.process_time() - t0 < 30.0  # bounded work, not a timing test: the walk stops at the limit
    msg = str(e.value)
    assert msg.startswith(f"{f}: holds more than") and len(msg) < 300
    # a large value that passes the size limit is still quoted in at most QUOTE_CHARS characters
    big = {"seed": [["lol"] * 9] * 9, "name": "x" * 5000, "laser": {"dropouts_s": "y" * 5000}}
    with pytest.raises(ConfigError) as e:
        parse_config(big, "big.yaml")
    msg = str(e.value)
    assert "seed" in msg and "laser.dropouts_s" in msg and len(msg) < 3 * (QUOTE_CHARS + 120)


def test_binary_and_other_unreadable_files_name_the_file(tmp_path):
    cases = {
        "latin1.yaml": "name: caf\xe9\n".encode("latin-1"),
        "binary.yaml": bytes(range(256)),
        "nul.yaml": b"seed: 1\x00\x00\n",
        "date.yaml": b"name: 2001-13-01\n",
        "tag.yaml": b"seed: !!python/object:os.system x\n",
        "int.yaml": b"seed: !!int x\n",
    }
    for name, raw in cases.items():
        f = tmp_path / name
        f.write_bytes(raw)
        with pytest.raises(ConfigError) as e:
            load_config(f)
        msg = str(e.value)
        assert msg.startswith(f"{f}: ") and "\n" not in msg and len(msg) < 300, (name, msg)
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_config(tmp_path / "latin1.yaml")
    huge = tmp_path / "huge.yaml"
    huge.write_text("# " + "x" * 1_100_000 + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        load_config(huge)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)  # a folder


# ---------------------------------------------------------------- the reference


def _numeric(ann) -> bool:
    return ann in (float, int) or any(_numeric(a) for a in typing.get_args(ann))


def _models(model, seen):
    """``model`` and every sub-model its fields hold (sections, list entries, optional blocks)."""
    seen.append(model)
    for f in model.model_fields.values():
        stack = [f.annotation]
        while stack:
            a = stack.pop()
            if isinstance(a, type) and issubclass(a, BaseModel) and a not in seen:
                _models(a, seen)
            stack.extend(typing.get_args(a))
    return seen


def test_every_field_has_a_description_with_its_unit():
    models = _models(ScenarioConfig, [])
    assert {LegConfig, MountConfig, *SECTIONS.values()} <= set(models) and len(models) >= 16
    for model in models:
        for name, f in model.model_fields.items():
            if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel):
                continue
            assert f.description, f"{model.__name__}.{name} has no description"
            if _numeric(f.annotation) and typing.get_origin(f.annotation) is not typing.Literal:
                assert f.description.rstrip().endswith("]"), f"{model.__name__}.{name}: no [unit] at the end"
    assert is_expert(SECTIONS["nav"].model_fields["cov_every"]) and not is_expert(SECTIONS["nav"].model_fields["prediction"])


def test_vehicle_and_imu_defaults_are_the_library_defaults():
    from evnav.control.factory import vehicle_spec
    from evnav.control.thrusters import mini_aercam
    from evnav.nav.factory import imu_spec
    from evnav.sensors.imu import ImuSpec

    v, m = vehicle_spec(VehicleConfig()), mini_aercam()
    assert (v.mass_kg, v.propellant_kg, v.radius_m) == (m.mass_kg, m.propellant_kg, m.radius_m)
    assert (v.layout.thrust_N, v.layout.min_on_s, v.layout.isp_s) == (m.layout.thrust_N, m.layout.min_on_s, m.layout.isp_s)
    spec = ImuSpec.from_datasheet(gyro_bias_init_deg_hr=0.25, accel_bias_init_ug=25.0)
    got = imu_spec(ImuConfig())
    assert [getattr(got, k) for k in ("rate_hz", "sigma_g", "sigma_bg", "sigma_bg0", "sigma_a", "sigma_ba", "sigma_ba0")] == \
        [getattr(spec, k) for k in ("rate_hz", "sigma_g", "sigma_bg", "sigma_bg0", "sigma_a", "sigma_ba", "sigma_ba0")]
    assert math.isclose(got.sigma_bg0, math.radians(0.25) / 3600.0, rel_tol=1e-15)


def test_cross_section_checks_name_both_fields():
    with pytest.raises(ConfigError, match="vehicle.propellant_kg=0.5 must be below vehicle.mass_kg=0.4"):
        parse_config({"vehicle": {"mass_kg": 0.4, "propellant_kg": 0.5}})
    with pytest.raises(ConfigError, match="accel_frac"):
        parse_config({"control": {"accel_frac": 0.7, "torque_frac": 0.5}})
    with pytest.raises(ConfigError, match="degraded_sigma_mm"):
        parse_config({"nav": {"degraded_sigma_mm": 200.0}})
