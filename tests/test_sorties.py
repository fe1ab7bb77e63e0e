"""Surveys split into sorties (evnav.control.sorties, evnav.sim.sorties, `evnav survey`).

Truth: the unsplit plan (each sortie's time from the unsplit path's own pieces, its strips and the
pivots between them), the limits themselves, and for the flight the placed points read back from the
sorties' files and put through one product, against the merged product and each sortie's own."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from evnav.control.survey import SurveyError, plan_survey
from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel
from evnav.sensors.laser import LaserRig
from evnav.sim.build import laser_footprint, sensor_mount

LO, HI = (-0.1, -0.25, -0.3), (0.1, 0.25, 0.3)


@pytest.fixture(scope="module")
def plate_plan():
    b = trimesh.creation.box((0.04, 4.0, 4.0))
    b.apply_translation([-0.02, 0.0, 0.0])
    plate = ShapeModel(b.vertices, b.faces, "plate")
    rig = LaserRig.paper()
    fp = laser_footprint(rig, sensor_mount(rig))
    faces = region_faces(plate, LO, HI, (1, 0, 0), 10)

    def plan(**kw):
        return plan_survey(plate, faces, LO, HI, fp, strip_axis_T=(0, 0, 1), smooth_m=0.2, **kw)

    return plan, plan()


def _piece_times(path) -> dict:
    return {name: t1 - t0 for name, t0, t1 in path.pieces}


def test_a_time_limit_splits_whole_strips_in_order_each_sortie_within_it(plate_plan):
    plan, whole = plate_plan
    assert len(whole.sorties) == 1 and whole.sorties[0].path is whole.path
    strips = whole.sorties[0].strips
    assert len(strips) >= 5
    max_s = whole.time_s / 2.5
    split = plan(sortie_max_s=max_s)
    assert split.path is None and len(split.sorties) >= 3
    assert [s for so in split.sorties for s in so.strips] == strips  # whole strips, in order, each once
    piece = _piece_times(whole.path)
    for so in split.sorties:
        assert so.time_s <= max_s
        inner = [f"pivot {a}-{b}" for a, b in zip(so.strips, so.strips[1:])]
        rest = sum(piece[s] for s in so.strips[1:] + inner)  # flown from a stop, as in the whole path
        first = so.time_s - rest  # the first strip starts at speed, in the whole path from a stop (but strip 0)
        if so.strips[0] == "strip 0":
            assert first == pytest.approx(piece["strip 0"], rel=1e-9)
        else:
            assert 0.5 * piece[so.strips[0]] < first < piece[so.strips[0]]
        assert so.path.clearance_min_m >= 0.43
    for a, b in zip(split.sorties, split.sorties[1:]):  # greedy: the next strip would not have fitted
        assert a.time_s + piece[f"pivot {a.strips[-1]}-{b.strips[0]}"] + piece[b.strips[0]] > max_s


def test_a_propellant_limit_splits_too_and_a_strip_beyond_a_limit_is_named(plate_plan):
    plan, whole = plate_plan
    rate = 1e-5  # [kg/s]: propellant a plain function of time here

    def kg(path):
        return rate * path.duration_s

    budget = kg(whole.path) / 2.2
    split = plan(sortie_max_kg=budget, kg_of=kg)
    assert len(split.sorties) >= 3
    for so in split.sorties:
        assert so.propellant_kg == pytest.approx(kg(so.path), rel=1e-12) and so.propellant_kg <= budget
    one_strip = _piece_times(whole.path)[whole.sorties[0].strips[0]]
    with pytest.raises(SurveyError, match=r"strip 0 alone does not fit in one sortie \(.* > survey.sortie_max_s") as e:
        plan(sortie_max_s=0.5 * one_strip)
    assert e.value.field == "sortie_max_s"


def test_bad_survey_input_is_one_line(tmp_path):
    from evnav.sim.campaign import CampaignError
    from evnav.sim.sorties import fly_survey

    with pytest.raises(CampaignError, match="has no survey.region"):
        fly_survey(None, out=tmp_path / "a", progress=False)
    with pytest.raises(CampaignError, match="evnav survey flies every sortie"):
        fly_survey("survey-node2", {"survey.sortie": 2}, out=tmp_path / "b", progress=False)
    r = subprocess.run([sys.executable, "-m", "evnav.cli", "survey", "default", "--out", str(tmp_path / "c")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no survey.region" in r.stderr
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
def test_survey_node2_in_sorties_merges_as_one_product(tmp_path):
    """survey-node2 in 3 sorties of at most 400 s, each flown 8 s: the merge is one product over all
    the sorties' points; a second call flies nothing and merges the same."""
    from evnav.inspection.factory import inspection_params, inspection_region
    from evnav.inspection.files import read_points_npz
    from evnav.inspection.product import PlacedPoints, build_product
    from evnav.sim.build import laser_rig, target_model
    from evnav.sim.run import resolve_scenario
    from evnav.sim.sorties import fly_survey

    sets = {"survey.sortie_max_s": 400, "duration_s": 8}
    r = fly_survey("survey-node2", sets, out=tmp_path / "s", workers=1, progress=False, run_reports=False)
    s = r.summary
    assert not r.failed and 2 <= s["sorties_n"] <= 3
    assert all(row["planned_time_s"] <= 400 and row["time_s"] == 8 for row in s["sorties"])
    names = [x for row in s["sorties"] for x in row["strips"]]
    assert names == [f"strip {k}" for k in range(11)]  # every strip of the one-sortie plan, once

    cfg = resolve_scenario("survey-node2", sets)
    model, _ = target_model(cfg)
    rig = laser_rig(cfg)
    params = inspection_params(cfg.inspection, (rig.range_min_m, rig.range_max_m))
    region = inspection_region(cfg.survey.region)
    parts, n_prof = [], 0
    for k, row in enumerate(s["sorties"]):
        d = r.out_dir / row["folder"]
        pts, n, _ = read_points_npz(d / "inspection" / "points.npz")
        own = json.loads((d / "summary.json").read_text())["inspection"]
        assert pts.n == own["points_n"] > 0 and n == own["profiles_n"]
        alone = build_product(model, params, region, pts, n, 0).summary  # the file holds what the run's product used
        assert alone["coverage_pct"] == pytest.approx(own["coverage_pct"], rel=1e-12)
        parts.append({f: getattr(pts, f) + (8.0 * k if f == "t" else 0.0) for f in PlacedPoints.__dataclass_fields__})
        n_prof += n
    cat = PlacedPoints(**{f: np.concatenate([p[f] for p in parts]) for f in parts[0]})
    expected = build_product(model, params, region, cat, n_prof, sum(
        json.loads((r.out_dir / row["folder"] / "summary.json").read_text())["inspection"]["profiles_unplaced"]
        for row in s["sorties"]))
    merged = r.product
    assert np.array_equal(merged.map.covered, expected.map.covered)
    assert np.array_equal(merged.points.t, expected.points.t)
    for key in ("coverage_pct", "gaps_n", "detections_n", "points_n", "profiles_n", "region_area_m2"):
        assert s["inspection"][key] == pytest.approx(expected.summary[key], rel=1e-12), key
    assert s["inspection"]["coverage_pct"] > max(row["coverage_pct"] for row in s["sorties"])
    assert s["inspection"]["survey_time_s"] == 8 * s["sorties_n"]
    assert (r.out_dir / "inspection" / "coverage.ply").is_file()
    assert json.loads((r.out_dir / "survey.json").read_text())["inspection"]["points_n"] == cat.n

    again = fly_survey("survey-node2", sets, out=tmp_path / "s", workers=1, progress=False, run_reports=False)
    assert sorted(again.skipped) == list(range(1, s["sorties_n"] + 1))
    assert again.summary["inspection"]["coverage_pct"] == s["inspection"]["coverage_pct"]


@pytest.mark.slow
def test_plan_lists_the_sorties_and_simulate_refuses_a_split_survey(tmp_path):
    def evnav(*args):
        return subprocess.run([sys.executable, "-m", "evnav.cli", *args], capture_output=True, text=True,
                              cwd=tmp_path, timeout=600)

    r = evnav("plan", "survey-node2", "--set", "survey.sortie_max_s=400", "--out", str(tmp_path / "p"))
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "p" / "plan.json").read_text())
    so = plan["sorties"]
    assert plan["sorties_n"] == len(so) == 3 and "sortie 3: time" in r.stdout
    assert all(x["time_s"] <= 400 and x["propellant_kg"] <= 0.8 * 0.3 for x in so)
    assert plan["time_s"] == pytest.approx(sum(x["time_s"] for x in so), rel=1e-12)
    assert [s for x in so for s in x["strips"]] == [f"strip {k}" for k in range(plan["strips"])]
    assert sorted(p.name for p in (tmp_path / "p").glob("path-sortie*.csv")) == [f"path-sortie{k}.csv" for k in (1, 2, 3)]
    r = evnav("simulate", "survey-node2", "--set", "survey.sortie_max_s=400", "--duration", "5",
              "--out", str(tmp_path / "s"))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "splits into 3 sorties" in r.stderr
    assert not (tmp_path / "s").exists()


def test_merged_strip_starts_shift_each_sortie_and_start_its_first_strip_with_it():
    """Sorties of 100 s and 50 s: the second's strips move by 100 s and its first starts at 100 s (its
    approach goes with it, not with the first sortie's last strip); a strip past a capped sortie's end is dropped."""
    from evnav.sim.sorties import merged_strip_starts

    assert merged_strip_starts([[10.0, 60.0, 120.0], [20.0, 40.0]], [100.0, 50.0]) == [10.0, 60.0, 100.0, 140.0]
    assert merged_strip_starts([[10.0], [30.0]], [5.0, 50.0]) is None  # one strip reached: nothing to register
