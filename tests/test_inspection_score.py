"""Scoring detections against the damage truth (evnav/sim/inspection_score.py) and pooling the scores.

Synthetic detections built from a truth list: perfect, shifted by a known offset, some missing,
false alarms added, depths off by a known amount; the one-to-one assignment where a greedy one
fails; edge cases (no truth, no detections); the truth CSV as damage.py writes it; pooling two
runs equals scoring their data together.
"""

import json
import math

import numpy as np
import pytest

from evnav.atomic import nan_to_null
from evnav.sim.damage import write_truth
from evnav.sim.defects import Defect
from evnav.sim.inspection_score import (
    TRUTH_COLUMNS,
    defects_tested,
    match,
    pod_by_size,
    read_csv,
    score_inspection,
)
from evnav.sim.pooling import inspection_statistics

AREA = 1.5  # [m^2]


def _truth():
    """Six defects 0.2 m apart on a plane z = 1: sizes 2-50 mm, a protrusion, a hole."""
    kinds = ["crater", "crater", "dent", "gouge", "protrusion", "hole"]
    size = [2.0, 3.5, 8.0, 25.0, 12.0, 50.0]
    depth = [0.3, 0.8, 1.5, 2.0, -3.0, math.inf]
    return {"kind": kinds, "x_T_m": [0.2 * i for i in range(6)], "y_T_m": [0.1] * 6, "z_T_m": [1.0] * 6,
            "size_mm": size, "depth_mm": depth}


def _dets(truth, shift_m=(0.0, 0.0, 0.0), depth_off_mm=0.0, keep=None):
    idx = range(len(truth["kind"])) if keep is None else keep
    return [{"x_T_m": truth["x_T_m"][i] + shift_m[0], "y_T_m": truth["y_T_m"][i] + shift_m[1],
             "z_T_m": truth["z_T_m"][i] + shift_m[2], "size_mm": truth["size_mm"][i],
             "depth_mm": (truth["depth_mm"][i] if math.isfinite(truth["depth_mm"][i]) else 10.0) + depth_off_mm,
             "confidence": 0.9} for i in idx]


def test_perfect_detections():
    t = _truth()
    s = score_inspection(_dets(t), t, AREA, np.array([1e-3, 2e-3, np.nan]), np.array([1e-3, 2e-3, 5e-3]))
    assert s["true_positives"] == 6 and s["missed"] == [] and s["false_alarms_n"] == 0
    assert s["false_alarms_per_m2"] == 0.0
    assert s["position_err_rms_mm"] == 0.0 and s["depth_err_rms_mm"] == 0.0 and s["asbuilt_err_rms_mm"] == 0.0
    assert s["score_sums"]["depth_n"] == 5  # the hole has no true depth


def test_shifted_detections_and_depth_errors():
    t = _truth()
    s = score_inspection(_dets(t, shift_m=(0.003, -0.004, 0.0), depth_off_mm=0.1), t, AREA,
                         np.array([1e-3, 2.5e-3]), np.array([1.2e-3, 2.1e-3]))
    assert s["true_positives"] == 6
    assert math.isclose(s["position_err_rms_mm"], 5.0, rel_tol=1e-9)  # 3-4-5
    assert math.isclose(s["depth_err_rms_mm"], 0.1, rel_tol=1e-9)
    assert math.isclose(s["asbuilt_err_rms_mm"], math.sqrt((0.2**2 + 0.4**2) / 2), rel_tol=1e-9)
    # beyond every gate (15 mm, or the size for the 25 and 50 mm defects): nothing matches
    s = score_inspection(_dets(t, shift_m=(0.0, 0.06, 0.0)), t, AREA)
    assert s["true_positives"] == 0 and s["false_alarms_n"] == 6 and len(s["missed"]) == 6
    assert math.isclose(s["false_alarms_per_m2"], 6 / AREA)
    # 30 mm off: inside the 50 mm hole's gate only
    s = score_inspection(_dets(t, shift_m=(0.0, 0.03, 0.0)), t, AREA)
    assert s["true_positives"] == 1 and {m["kind"] for m in s["missed"]} == set(t["kind"][:5])


def test_depth_error_over_its_allowance():
    # depths 0.3, 0.8, 1.5, 2.0 and -3.0 mm (the hole has none), each read 0.1 mm deeper: the allowance
    # is 0.2 mm but 0.3 mm for the 3 mm protrusion (10 %); 0.1 / 0.2 four times and 0.1 / 0.3 once
    t = _truth()
    s = score_inspection(_dets(t, depth_off_mm=0.1), t, AREA)
    assert math.isclose(s["depth_err_allowance_rms"], math.sqrt((4 * 0.5**2 + (1 / 3) ** 2) / 5), rel_tol=1e-12)
    # 0.6 mm higher on the 3 mm protrusion alone: twice its allowance
    d = _dets(t)
    d[4]["depth_mm"] -= 0.6
    s = score_inspection(d, t, AREA)
    assert math.isclose(s["depth_err_allowance_rms"], math.sqrt(2.0**2 / 5), rel_tol=1e-12)


def test_a_bump_does_not_find_a_crater_nor_a_dip_a_protrusion():
    t = _truth()
    d = _dets(t)
    d[1]["depth_mm"] = -3.2  # a 3.2 mm bump reported on the 3.5 mm crater
    d[4]["depth_mm"] = 3.0  # a dip on the protrusion
    d[5]["depth_mm"] = math.nan  # a hole's detection: no depth, agrees with any defect
    s = score_inspection(d, t, AREA)
    assert s["true_positives"] == 4 and s["false_alarms_n"] == 2
    assert [(m["kind"], m["size_mm"]) for m in s["missed"]] == [("crater", 3.5), ("protrusion", 12.0)]
    assert s["depth_err_rms_mm"] == 0.0
    # without the depths, the gate alone pairs them
    det_T = np.array([[r["x_T_m"], r["y_T_m"], r["z_T_m"]] for r in d])
    tru_T = np.column_stack([t["x_T_m"], t["y_T_m"], t["z_T_m"]])
    assert len(match(det_T, tru_T, np.array(t["size_mm"]))) == 6


def test_missing_and_false_alarms():
    t = _truth()
    dets = _dets(t, keep=[1, 2, 3, 4]) + [{"x_T_m": 3.0, "y_T_m": 0.0, "z_T_m": 1.0, "size_mm": 4.0, "depth_mm": 0.5,
                                           "confidence": 0.2}] * 3
    s = score_inspection(dets, t, AREA)
    assert s["true_positives"] == 4 and s["missed_n"] == 2 and s["false_alarms_n"] == 3
    assert [(m["kind"], m["size_mm"]) for m in s["missed"]] == [("crater", 2.0), ("hole", 50.0)]
    assert math.isclose(s["false_alarms_per_m2"], 2.0)
    # two detections on one defect: one true positive, one false alarm
    s = score_inspection(_dets(t, keep=[2, 2]), t, AREA)
    assert s["true_positives"] == 1 and s["false_alarms_n"] == 1


def test_assignment_is_one_to_one_and_global():
    # A lies 10 mm from T1 and 12 mm from T2; B 14 mm from T1 only. Greedy (A-T1) leaves B out;
    # the assignment pairs A-T2 and B-T1.
    truth_T = np.array([[0.0, 0.0, 0.0], [0.022, 0.0, 0.0]])
    det_T = np.array([[0.010, 0.0, 0.0], [-0.014, 0.0, 0.0]])
    assert sorted(match(det_T, truth_T, np.array([3.0, 3.0]))) == [(0, 1), (1, 0)]


def test_no_truth_and_no_detections():
    t = _truth()
    empty = {k: [] for k in TRUTH_COLUMNS}
    s = score_inspection(_dets(t), empty, AREA)
    assert s["true_positives"] == 0 and s["false_alarms_n"] == 6 and s["pod_by_size"] == []
    assert math.isnan(s["position_err_rms_mm"]) and "no curve" in s["pod_curve"]["reason"]
    s = score_inspection([], t, AREA)
    assert s["true_positives"] == 0 and s["missed_n"] == 6 and s["false_alarms_per_m2"] == 0.0
    assert math.isnan(s["depth_err_rms_mm"]) and math.isnan(s["asbuilt_err_rms_mm"])
    with pytest.raises(ValueError, match="region_area_m2"):
        score_inspection([], t, 0.0)
    with pytest.raises(ValueError, match=r"detections\[0\]: no field 'confidence'"):
        score_inspection([{"x_T_m": 0, "y_T_m": 0, "z_T_m": 0, "size_mm": 1, "depth_mm": 1}], t, AREA)


def test_pod_by_size_counts_by_hand():
    size = [2.0, 2.5, 4.0, 4.5, 12.0, 60.0]
    depth = [0.3, 0.7, 0.2, -0.6, 2.0, math.inf]
    hit = [False, True, True, False, True, True]
    bins = {(b["d_min_mm"], b["depth_min_mm"]): (b["n"], b["detected"]) for b in pod_by_size(size, depth, hit)}
    assert bins == {(2.0, 0.0): (2, 1), (3.0, 0.0): (2, 1), (10.0, 0.0): (1, 1), (50.0, 0.0): (1, 1),
                    (2.0, 0.5): (1, 1), (3.0, 0.5): (1, 0), (10.0, 0.5): (1, 1), (50.0, 0.5): (1, 1)}


def test_truth_from_the_csv_damage_writes(tmp_path):
    n = np.array([0.0, 0.0, 1.0])
    defects = [Defect("crater", np.array([0.1, 0.2, 1.0]), n, np.array([1.0, 0.0, 0.0]), 0.004, 0.004, 0.001),
               Defect("protrusion", np.array([0.4, 0.2, 1.0]), n, np.array([1.0, 0.0, 0.0]), 0.010, 0.010, -0.002)]
    path = write_truth(defects, tmp_path / "damage_truth.csv")
    from_csv = read_csv(path, TRUTH_COLUMNS)
    dets = [{"x_T_m": 0.102, "y_T_m": 0.2, "z_T_m": 1.0, "size_mm": 4.2, "depth_mm": 0.9, "confidence": 0.8}]
    a, b = score_inspection(dets, from_csv, AREA), score_inspection(dets, defects, AREA)
    for k in ("true_positives", "false_alarms_n", "pod_by_size"):
        assert a[k] == b[k], k
    for k in ("position_err_rms_mm", "depth_err_rms_mm"):  # the CSV keeps 1 um and 0.1 um
        assert a[k] == pytest.approx(b[k], abs=1e-3), k
    assert a["true_positives"] == 1 and a["missed"][0]["depth_mm"] == pytest.approx(-2.0)
    assert a["position_err_rms_mm"] == pytest.approx(2.0, abs=1e-3) and a["depth_err_rms_mm"] == pytest.approx(0.1)


def test_pooling_two_runs_equals_scoring_them_together():
    t = _truth()
    t2 = {k: (v + v if k != "x_T_m" else v + [x + 5.0 for x in v]) for k, v in t.items()}  # both runs side by side
    d1 = _dets(t, shift_m=(0.002, 0.0, 0.0), keep=[0, 2, 3, 5])
    d2 = _dets(t, shift_m=(0.0, 0.001, 0.0), depth_off_mm=0.2, keep=[1, 2, 4])
    d2_far = [{**d, "x_T_m": d["x_T_m"] + 5.0} for d in d2]
    s1 = score_inspection(d1, t, AREA, np.array([1e-3]), np.array([1.5e-3]))
    s2 = score_inspection(d2, t, AREA, np.array([2e-3, 0.0]), np.array([2e-3, 1e-3]))
    together = score_inspection(d1 + d2_far, t2, 2 * AREA, np.array([1e-3, 2e-3, 0.0]), np.array([1.5e-3, 2e-3, 1e-3]))
    via_json = [json.loads(json.dumps(nan_to_null(s))) for s in (s1, s2)]  # as campaign.py reads summaries
    p = inspection_statistics(via_json)
    assert p["true_positives"] == together["true_positives"] == 7
    assert p["false_alarms_per_m2"] == together["false_alarms_per_m2"]
    for k in ("depth_err_rms_mm", "depth_err_allowance_rms", "position_err_rms_mm", "asbuilt_err_rms_mm"):
        assert p[k] == pytest.approx(together[k], rel=1e-12), k
    key = lambda b: (b["depth_min_mm"], b["d_min_mm"])  # noqa: E731
    assert sorted(p["pod_by_size"], key=key) == sorted(together["pod_by_size"], key=key)
    assert p["pod_curve"]["n"] == together["pod_curve"]["n"] and p["pod_curve"]["hits"] == together["pod_curve"]["hits"]


def test_defects_in_the_tested_area_are_told_apart_and_pooled():
    # a row of 5 mm cells along x at y = 0.1, z = 1; the first half tested, the rest masked
    cells = np.column_stack([np.arange(0.0, 1.2, 0.005), np.full(240, 0.1), np.ones(240)])
    tested_cells = cells[:, 0] < 0.5
    t = _truth()  # x = 0, 0.2 ... 1.0: three in the tested half
    c = np.column_stack([t["x_T_m"], t["y_T_m"], t["z_T_m"]])
    flags = defects_tested(c + [0.002, 0.002, 0.0], cells, 0.005, tested_cells)
    assert flags.tolist() == [True, True, True, False, False, False]
    assert not defects_tested(c + [0.0, 0.02, 0.0], cells, 0.005, tested_cells).any()  # no cell within 5 mm
    d = _dets(t, keep=[0, 3])  # one found in each half
    s = score_inspection(d, t, AREA, tested=flags)
    assert [m["tested"] for m in s["missed"]] == [True, True, False, False]
    b = {(x["depth_min_mm"], x["d_min_mm"]): x for x in s["pod_by_size"]}
    assert (b[0.0, 2.0]["n_tested"], b[0.0, 2.0]["detected_tested"]) == (1, 1)  # the 2 mm crater at x = 0
    assert (b[0.0, 20.0]["n_tested"], b[0.0, 20.0]["detected_tested"], b[0.0, 20.0]["detected"]) == (0, 0, 1)
    assert sum(x["n_tested"] for x in s["pod_by_size"] if x["depth_min_mm"] == 0.0) == 3
    assert (s["pod_curve_tested"]["n"], s["pod_curve_tested"]["hits"]) == (2, 0)  # x = 0.2, 0.4: deep, tested, missed
    p = inspection_statistics([json.loads(json.dumps(nan_to_null(s)))] * 2)
    assert sum(x["detected_tested"] for x in p["pod_by_size"] if x["depth_min_mm"] == 0.0) == 2
    assert (p["pod_curve_tested"]["n"], p["pod_curve_tested"]["hits"]) == (4, 0)
    with pytest.raises(ValueError, match="5 tested flags for 6 defects"):
        score_inspection(d, t, AREA, tested=flags[:5])


def test_a_campaign_pools_the_scores_and_keeps_the_per_defect_lists_out_of_its_csv():
    import csv
    import io

    from evnav.config import parse_config
    from evnav.sim.campaign_results import csv_text, pooled
    from evnav.sim.verdict import limits
    from test_campaign_folder import _row, _summary

    t = _truth()
    runs = []
    for seed, keep in ((1, [0, 1, 2]), (2, [3, 4, 5])):
        s = _summary(seed, 0.004, 0.003, 12.0)
        s["inspection"] = json.loads(json.dumps(nan_to_null(score_inspection(_dets(t, keep=keep), t, AREA))))
        runs.append(_row(s))
    tr = np.arange(1, 501) * 0.1
    p = pooled(runs, {r["seed"]: {"t": tr, "nees": np.full(tr.size, 15.0)} for r in runs},
               limits(parse_config({}).bounds))
    assert p["inspection"]["true_positives"] == 6 and p["inspection"]["defects_n"] == 12
    assert p["inspection"]["region_area_m2"] == 2 * AREA
    head = next(csv.reader(io.StringIO(csv_text(runs))))
    assert "inspection.true_positives" in head and "inspection.pod_curve.a90_mm" in head
    assert not [h for h in head if h.startswith(("inspection.missed.", "inspection.score_sums."))]


def test_asbuilt_truth_is_the_distance_along_the_normal_off_the_damage():
    import trimesh

    from evnav.geometry.shape import ShapeModel
    from evnav.sim.inspection_score import asbuilt_truth

    plate = trimesh.creation.box((1.0, 1.0, 0.1))
    plate.apply_translation((0.0, 0.0, -0.05 + 0.0012))  # the built top 1.2 mm above the model's z = 0
    asbuilt = ShapeModel(plate.vertices, plate.faces)
    cells = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 0.0], [0.3, -0.2, 0.0], [0.9, 0.0, 0.0]])
    up = np.tile([0.0, 0.0, 2.0], (4, 1))  # normalised inside
    crater = Defect("crater", np.array([0.3, -0.2, 0.0012]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]),
                    0.01, 0.01, 0.001)
    dev = asbuilt_truth(asbuilt, cells, up, [crater])
    np.testing.assert_allclose(dev[:2], 1.2e-3, rtol=0, atol=1e-9)
    assert np.isnan(dev[2]) and np.isnan(dev[3])  # on the crater; off the plate
