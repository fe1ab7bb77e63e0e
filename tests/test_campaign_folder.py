"""A campaign's bookkeeping without flying: seed ranges, the folder's manifest and complete runs, the
bounds, and the CSV and pooled JSON of hand-made runs."""

import csv
import io
import json
import math

import numpy as np
import pytest
import yaml

from evnav.config import ConfigError, dump_config, parse_config, parse_sets
from evnav.sim.campaign import CampaignError, parse_seeds
from evnav.sim.campaign_folder import CampaignFolder, config_hash, first_difference, flatten, flight_config
from evnav.sim.campaign_results import csv_text, pooled
from evnav.sim.verdict import diverged, limits, violations


def test_seed_ranges():
    assert parse_seeds("1-5,8") == [1, 2, 3, 4, 5, 8]
    assert parse_seeds("7") == [7] and parse_seeds(" 3 - 3 ".replace(" ", "")) == [3]
    assert len(parse_seeds("1-100")) == 100


@pytest.mark.parametrize("text, needle", [("a-b", "'a-b' is not a seed"), ("5-1", "runs backwards"), ("", "is not a seed"),
                                          ("1-3,2", "seed 2 given twice"), ("-3", "is not a seed"), ("1--2", "not a seed"),
                                          ("1.5", "not a seed"), ("0-200000", "more than 100000")])
def test_malformed_seed_ranges_are_one_line(text, needle):
    with pytest.raises(CampaignError, match=needle) as e:
        parse_seeds(text)
    assert "\n" not in str(e.value) and "--seeds" in str(e.value)


def test_set_values_are_yaml_and_need_an_equals_sign():
    assert parse_sets(["duration_s=60", "nav.prediction=imu", "laser.dropouts_s=[[1, 2]]"]) == {
        "duration_s": 60, "nav.prediction": "imu", "laser.dropouts_s": [[1, 2]]}
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_sets(["duration_s"])
    with pytest.raises(ConfigError, match="not valid YAML"):
        parse_sets(["nav.gate_prob=[1"])


def test_flatten_and_the_first_difference():
    assert flatten({"a": 1, "n": {"b": [1.5, 2], "c": {"d": "x"}}}) == {"a": 1, "n.b.0": 1.5, "n.b.1": 2, "n.c.d": "x"}
    a = flight_config(parse_config({}), seed=False)
    b = flight_config(parse_config({"nav": {"verify_sigma_mm": 0.0}}), seed=False)
    assert first_difference(a, b) == "nav.verify_sigma_mm is 3.0 there, 0.0 here"
    assert first_difference(a, a) is None
    assert config_hash(a) != config_hash(b)
    # a folder from before a setting existed: the same when the setting is at its default here
    old = {**a, "laser": {k: v for k, v in a["laser"].items() if k != "lines"}}
    assert first_difference(old, a) is None
    two = flight_config(parse_config({"laser": {"lines": 2}}), seed=False)
    assert first_difference(old, two) == "laser.lines is '(unset)' there, 2 here"


def test_the_hash_leaves_out_seed_and_bounds_but_not_the_flight():
    c = parse_config({"seed": 4})
    assert "seed" in flight_config(c) and "seed" not in flight_config(c, seed=False)
    looser = parse_config({"seed": 4, "bounds": {"nees_mean_max": 99.0}})
    assert config_hash(flight_config(c)) == config_hash(flight_config(looser))
    # the config as run() writes it (YAML) hashes like the config in memory
    assert config_hash(flight_config(yaml.safe_load(dump_config(c)))) == config_hash(flight_config(c))


def _fake_run(folder: CampaignFolder, cfg, extra: str = ""):
    d = folder.run_dir(cfg.seed)
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(dump_config(cfg) + extra)
    (d / "summary.json").write_text(json.dumps({"seed": cfg.seed, "nav": {}}))


def test_folder_claims_checks_and_finds_complete_runs(tmp_path):
    base = parse_config({"duration_s": 30})
    f = CampaignFolder(tmp_path / "c")
    with f.locked():
        f.claim(base)
        f.claim(base)  # the same config again: fine
        assert f.completed(parse_config({"duration_s": 30, "seed": 2})) is None
        _fake_run(f, parse_config({"duration_s": 30, "seed": 2}))
        assert f.completed(parse_config({"duration_s": 30, "seed": 2}))["seed"] == 2
        _fake_run(f, parse_config({"duration_s": 31, "seed": 3}))  # flown with something else
        with pytest.raises(ConfigError, match="s0003 was flown with another config: duration_s is 31.0 there, 30.0 here"):
            f.completed(parse_config({"duration_s": 30, "seed": 3}))
        (f.runs / ".s0004.abc123").mkdir()  # a run killed before its rename
        (f.runs / ".s0004.abc123" / "timeseries.tmp").write_text("half")
        assert f.clean_stale() == [".s0004.abc123"] and not (f.runs / ".s0004.abc123").exists()
        with pytest.raises(ConfigError, match="holds another campaign: nav.gate_prob is 0.9999 there, 0.99 here"):
            f.claim(parse_config({"duration_s": 30, "nav": {"gate_prob": 0.99}}))
        # a run flown before a setting existed (its config.yaml lacks it) is complete at that setting's default
        old = yaml.safe_load(dump_config(parse_config({"duration_s": 30, "seed": 5})))
        del old["laser"]["lines"]
        d = f.run_dir(5)
        d.mkdir()
        (d / "config.yaml").write_text(yaml.safe_dump(old))
        (d / "summary.json").write_text(json.dumps({"seed": 5, "nav": {}}))
        assert f.completed(parse_config({"duration_s": 30, "seed": 5}))["seed"] == 5
        with pytest.raises(ConfigError, match="laser.lines is '\\(unset\\)' there, 2 here"):
            f.completed(parse_config({"duration_s": 30, "seed": 5, "laser": {"lines": 2}}))


def test_folder_refuses_a_non_campaign_and_a_second_campaign_at_once(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a campaign folder") as e, CampaignFolder(tmp_path / "x").locked() as f:
        f.claim(parse_config({}))
    assert "\n" not in str(e.value)
    assert (tmp_path / "x" / "notes.txt").read_text() == "mine"
    with CampaignFolder(tmp_path / "y").locked():
        with pytest.raises(ConfigError, match="another campaign is running"), CampaignFolder(tmp_path / "y").locked():
            pass


def _summary(seed, pos_rms, pos_final, nees_mean, standoff_min=0.45, beyond=0.0, ratios=(0.5, -1.0, 1.5)):
    return {"seed": seed, "scenario": "default", "duration_s": 100.0, "wall_time_s": 10.0, "realtime_factor": 10.0,
            "nav": {"pos_err_rms_m": pos_rms, "pos_err_final_m": pos_final, "att_err_rms_deg": 0.5, "nees_mean": nees_mean,
                    "beyond_3sigma_max_s": beyond, "nis_sum": 10.0, "nis_dof_sum": 12, "b_g_err_over_sigma_final": list(ratios),
                    "b_a_err_over_sigma_final": [1.0, 1.0, 1.0], "thrust_scale_err_final": [0.01, -0.02],
                    "thrust_scale_sigma_final": [0.01, 0.01], "time_in_state_s": {"lost": 0.0}},
            "control": {"standoff_min_m": standoff_min, "standoff_max_m": 0.6, "speed_max_mps": 0.03}}


def test_bounds_name_what_a_run_misses_and_which_misses_are_divergences():
    b = parse_config({}).bounds
    lim = limits(b)
    assert lim["nav.pos_err_final_m"] == ("max", pytest.approx(0.005)) and lim["control.standoff_min_m"] == ("min", 0.4)
    assert violations(_summary(1, 0.004, 0.003, 12.0), b) == []
    v = violations(_summary(2, 0.004, 0.007, 12.0, standoff_min=0.35), b)
    assert v == ["nav.pos_err_final_m 0.007 > 0.005", "control.standoff_min_m 0.35 < 0.4"] and diverged(v)
    assert not diverged(violations(_summary(3, 0.004, 0.003, 45.0), b))  # a high NEES alone is no divergence
    assert diverged(violations(_summary(4, 0.004, 0.003, 12.0, beyond=12.5), b))
    assert violations(_summary(5, 0.004, math.nan, 12.0), b) == ["nav.pos_err_final_m nan > 0.005"]


def _row(s, status="ok", b=None):
    b = b or parse_config({}).bounds
    v = violations(s, b) if s else []
    return {"seed": s["seed"] if s else 9, "status": status, "summary": s, "violations": v, "diverged": diverged(v),
            "folder": f"runs/s{(s['seed'] if s else 9):04d}", "has_report": False}


def test_csv_has_a_row_per_run_with_every_summary_scalar():
    runs = [_row(_summary(1, 0.004, 0.003, 12.0)), _row(_summary(2, 0.004, 0.007, 12.0)), _row(None, "failed")]
    rows = list(csv.DictReader(io.StringIO(csv_text(runs))))
    assert [r["seed"] for r in rows] == ["1", "2", "9"]
    assert [(r["status"], r["bounds"]) for r in rows] == [("ok", "pass"), ("ok", "fail"), ("failed", "")]
    assert rows[1]["violations"] == "nav.pos_err_final_m 0.007 > 0.005" and rows[2]["folder"] == "runs/s0009"
    assert float(rows[0]["nav.b_g_err_over_sigma_final.2"]) == 1.5 and rows[0]["nav.time_in_state_s.lost"] == "0.0"
    assert rows[2]["nav.pos_err_rms_m"] == ""
    assert float(rows[0]["nav.pos_err_rms_m"]) == 0.004  # exact round trip


def test_pooled_figures_of_hand_made_runs():
    t = np.arange(1, 1001) * 0.1
    s = [_summary(1, 0.003, 0.002, 15.0), _summary(2, 0.004, 0.009, 15.0, ratios=(1.0, 1.0, 1.0))]
    runs = [_row(x) for x in s] + [_row(None, "failed")]
    traces = {1: {"t": t, "nees": np.full(t.size, 14.0)}, 2: {"t": t, "nees": np.full(t.size, 16.0)}}
    p = pooled(runs, traces, limits(parse_config({}).bounds))
    assert p["runs"] == 3 and p["flown"] == 2 and p["failed"] == [9]
    assert p["errors"]["pos_rms_pooled_m"] == pytest.approx(math.sqrt((0.003**2 + 0.004**2) / 2))
    assert p["settle_s"] == 30.0 and p["nees"]["time_average"] == pytest.approx(15.0) and p["nees"]["time_average_inside"]
    assert p["nees"]["steps"] == int(np.sum(t >= 30.0))
    assert p["nis"]["per_dof"] == pytest.approx(20.0 / 24)
    assert p["bias"]["b_g"]["mean_square_per_axis"] == pytest.approx([(0.25 + 1) / 2, 1.0, (2.25 + 1) / 2])
    assert p["bias"]["thrust_scale"]["mean_square"] == pytest.approx((1 + 4) / 2)
    assert p["bounds"]["runs_meeting"] == 1 and p["bounds"]["checks"]["nav.pos_err_final_m"]["runs_meeting"] == 1
    assert [d["seed"] for d in p["divergences"]] == [2]
    json.dumps(p, allow_nan=False)  # strict JSON
