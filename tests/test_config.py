"""Scenario config: defaults, validation messages, YAML loading, overrides."""

import pytest

from evnav.config import ConfigError, dump_config, load_config, override, parse_config
from evnav.sim.run import resolve_scenario, shipped_scenarios


def test_defaults_are_the_default_mission():
    cfg = parse_config({})
    assert cfg.duration_s == 600.0 and cfg.seed == 1
    assert cfg.guidance.standoff_m == 0.6 and cfg.guidance.speed_mps == 0.03
    assert cfg.nav.init_pos_err_m == 0.02 and cfg.nav.init_att_err_deg == 0.5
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
