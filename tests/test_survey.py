"""Survey planning, clearance and predicted coverage (evnav.control.survey, clearance, footprint).

Truth: the swath from the rig's constants and from the lit points on a plate; strip spacing from
the swath formula; clearance re-checked along the flown reference at 1 mm with Open3D's exact
closest points and, at 2 cm, with trimesh's brute-force point-triangle distances; coverage of a
plate against the swath × length."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from evnav.config import ConfigError
from evnav.control.clearance import REQUIRED_M
from evnav.control.footprint import lit_points, predict_coverage, region_cells, sensor_poses
from evnav.control.guidance import plan_pass
from evnav.control.survey import EDGE_MARGIN_M, SurveyError, plan_survey
from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel
from evnav.sensors.laser import LaserRig
from evnav.sim.build import laser_footprint, sensor_mount
from evnav.sim.testbeds import TRUSS_Z_M, truss_module


@pytest.fixture(scope="module")
def footprint():
    rig = LaserRig.paper()
    return laser_footprint(rig, sensor_mount(rig))


def _plate(half=2.0):
    """Plate with its top face at x = 0 (normal +x), 2·half square, 4 cm thick."""
    b = trimesh.creation.box((0.04, 2 * half, 2 * half))
    b.apply_translation([-0.02, 0.0, 0.0])
    return ShapeModel(b.vertices, b.faces, "plate")


def _dense_clearance(model, path, step_m=0.001):
    """Distances from the flown reference sampled every ``step_m`` of its own time law."""
    t = np.linspace(0.0, path.duration_s, int(path.duration_s * 0.03 / step_m) + 2)
    p = np.array([path.reference(x)[0] for x in t])
    return p, model.closest(p)[2]


def _brute_distance(model, pts):
    tri = model.vertices_T[model.faces]
    out = np.empty(len(pts))
    for i, q in enumerate(pts):
        c = trimesh.triangles.closest_point(tri, np.repeat(q[None], len(tri), 0))
        out[i] = np.linalg.norm(c - q, axis=1).min()
    return out


def test_swath_from_the_rig_and_from_lit_points(footprint):
    rig = LaserRig.paper()
    y_max = rig.cv * rig.pixel_m * rig.d0_m / rig.focal_m  # ray of row 0 at the REF distance s
    assert footprint.swath_m(0.6) == pytest.approx(2 * 0.6 * y_max / rig.s_m, rel=1e-9)
    assert 0.095 < footprint.swath_m(0.6) < 0.1  # docs/sensor.md: ±49 mm at REF
    plate = _plate()
    C = np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]])  # z_B looks along -x at the plate
    T = sensor_poses(footprint, np.array([[0.6, 0.0, 0.0]]), C[None])
    _, pts, _ = lit_points(plate, footprint, T)
    assert np.ptp(pts[:, 1]) == pytest.approx(footprint.swath_m(0.6), abs=2e-4)


def test_strip_spacing_follows_the_swath_and_the_outer_swaths_reach_past_the_edges(footprint):
    plate = _plate()
    lo, hi = (-0.1, -0.25, -0.3), (0.1, 0.25, 0.3)
    faces = region_faces(plate, lo, hi, (1, 0, 0), 10)
    m = EDGE_MARGIN_M
    plan = plan_survey(plate, faces, lo, hi, footprint, overlap=0.2, strip_axis_T=(0, 0, 1), smooth_m=0.2)
    S = footprint.swath_m(0.6)
    n = math.ceil((0.5 + 2 * m - S) / (0.8 * S)) + 1
    assert plan.strips == n and plan.spacing_m == pytest.approx((0.5 + 2 * m - S) / (n - 1), abs=5e-4)  # W to 2 mm
    assert plan.spacing_m <= 0.8 * S
    y = np.round(plan.path.p_T[:, 1], 4)
    ys = np.unique(y[plan.path.v_mps > 0.02])  # the strips at speed (not the pivots)
    assert len(ys) == n
    assert np.diff(ys) == pytest.approx(plan.spacing_m, abs=1e-3)
    assert ys[0] - S / 2 == pytest.approx(-0.25 - m, abs=2e-3) and ys[-1] + S / 2 == pytest.approx(0.25 + m, abs=2e-3)
    assert plan.gaps == [] and plan.clearance_m >= 0.59
    # the stripe (63.5 mm behind the body centre, docs/survey.md sec. 3) runs m past both ends of every strip
    x_s = float(footprint.stripe_offset_B(0.6)[0])
    z = plan.path.p_T[:, 2]  # the strips (the pivots move across them at their ends)
    assert z.min() + x_s == pytest.approx(-0.3 - m, abs=2e-3) and z.max() + x_s == pytest.approx(0.3 + m, abs=2e-3)
    with pytest.raises(SurveyError, match="edge margin 60 mm must be in"):
        plan_survey(plate, faces, lo, hi, footprint, strip_axis_T=(0, 0, 1), edge_margin_m=0.06)
    # with an overrun the strips run on past both ends by it, across the region as before
    o = 0.15
    run_on = plan_survey(plate, faces, lo, hi, footprint, overlap=0.2, strip_axis_T=(0, 0, 1), smooth_m=0.2,
                         overrun_m=o)
    z_o = run_on.path.p_T[:, 2]
    assert z_o.min() + x_s == pytest.approx(-0.3 - m - o, abs=2e-3) and z_o.max() + x_s == pytest.approx(0.3 + m + o, abs=2e-3)
    assert run_on.strips == n and run_on.spacing_m == plan.spacing_m
    assert run_on.path.duration_s == pytest.approx(plan.path.duration_s + n * 2 * o / 0.03, rel=0.02)
    with pytest.raises(SurveyError, match="strip overrun -10 mm must be >= 0"):
        plan_survey(plate, faces, lo, hi, footprint, strip_axis_T=(0, 0, 1), overrun_m=-0.01)


@pytest.mark.parametrize("shift_T", [(0.0, 0.02, 0.0), (0.0, -0.02, 0.0), (0.0, 0.0, 0.02), (0.0, 0.0, -0.02)])
def test_a_plan_flown_20mm_off_still_covers_the_region(footprint, shift_T):
    """The flight is off the plan by its navigation and tracking errors (survey-patch: 7.8 mm RMS, 24.8 mm at
    most): the plan is predicted on the plate moved by -shift, which is the path flown shift off. With the
    swaths and the strips' ends reaching the edge margin past the region the region stays covered; with
    the outer swaths ending on the edges (margin 0, the planner before) a sliver of 20 mm x the region's
    length (or width) is lost at one edge."""
    plate = _plate()
    lo, hi = (-0.1, -0.25, -0.3), (0.1, 0.25, 0.3)
    faces = region_faces(plate, lo, hi, (1, 0, 0), 10)
    moved = _plate()
    moved.vertices_T = moved.vertices_T - np.asarray(shift_T)
    moved = ShapeModel(moved.vertices_T, moved.faces, "moved plate")
    lo_m, hi_m = np.asarray(lo) - shift_T, np.asarray(hi) - shift_T
    cells = region_cells(moved, region_faces(moved, lo_m, hi_m, (1, 0, 0), 10), lo_m, hi_m, 0.005)
    share = {}
    for m in (0.0, EDGE_MARGIN_M):
        plan = plan_survey(plate, faces, lo, hi, footprint, strip_axis_T=(0, 0, 1), smooth_m=0.2, edge_margin_m=m)
        share[m] = predict_coverage(moved, plan.path, footprint, cells, min_points=20, laser_rate_hz=30.0).share
    lost = 0.02 * (0.6 if shift_T[1] else 0.5) / 0.3  # the sliver's share of the 0.5 m x 0.6 m region
    assert share[EDGE_MARGIN_M] == pytest.approx(1.0, abs=1e-3)
    assert 1.0 - share[0.0] == pytest.approx(lost, rel=0.25)


def test_hidden_surface_is_no_part_of_the_region():
    """A 3 mm strip laid on a plate (overlapping closed shells, as the station's seams are built) hides
    the plate under it: the planner's cells and the inspection's grid both leave it out, and both give the
    visible area in closed form (the plate less the strip's foot plus the strip's top; the strip's 3 mm sides
    lie outside the 10° cone)."""
    from evnav.inspection.cells import cell_grid

    plate = trimesh.creation.box((0.04, 1.0, 1.0))
    plate.apply_translation([-0.02, 0.0, 0.0])
    strip = trimesh.creation.box((0.003 + 0.001, 0.05, 1.0))  # its foot 1 mm into the plate
    strip.apply_translation([0.001, 0.0, 0.0])
    both = trimesh.util.concatenate([plate, strip])
    model = ShapeModel(both.vertices, both.faces, "plate with a strip")
    lo, hi = (-0.1, -0.2, -0.2), (0.1, 0.2, 0.2)
    faces = region_faces(model, lo, hi, (1, 0, 0), 10)
    visible = 0.4 * 0.4 - 0.05 * 0.4 + 0.05 * 0.4  # the plate's square less the foot, plus the strip's top
    grid = cell_grid(model, faces, 0.005, box_T=(np.asarray(lo), np.asarray(hi)))
    assert grid.area_m2.sum() == pytest.approx(visible, rel=2e-3)  # the foot counted too: 0.18 m^2
    assert region_cells(model, faces, lo, hi, 0.005).area_m2.sum() == pytest.approx(visible, rel=2e-3)


def test_plate_coverage_is_the_swath_times_the_length(footprint):
    plate = _plate()
    path = plan_pass(plate, (0.0, 0.0, -0.5), (0, 0, 1), up_T=(1, 0, 0), length_m=1.0, smooth_m=0.2)
    lo, hi = (-0.1, -0.3, -1.0), (0.1, 0.3, 1.0)
    faces = region_faces(plate, lo, hi, (1, 0, 0), 10)
    cell = 0.005
    cells = region_cells(plate, faces, lo, hi, cell)
    assert cells.area_m2.sum() == pytest.approx(0.6 * 2.0, rel=1e-9)
    cov = predict_coverage(plate, path, footprint, cells, min_points=20, laser_rate_hz=30.0)
    covered = cov.share * cells.area_m2.sum()
    S, L = footprint.swath_m(0.6), path.length_m
    assert covered == pytest.approx(S * L, abs=2 * cell * (S + L))


def test_default_pass_over_the_truss_stops_before_it(footprint):
    model = truss_module()
    kw = dict(up_T=(1, 0, 0), length_m=7.4)
    old = plan_pass(model, (2.1, 0, 0.3), (0, 0, 1), clearance_m=1e-6, **kw)  # no clearance rule: through the truss
    assert _dense_clearance(model, old)[1].min() < 0.25
    path = plan_pass(model, (2.1, 0, 0.3), (0, 0, 1), **kw)
    p, d = _dense_clearance(model, path)
    assert d.min() >= REQUIRED_M - 1e-6
    assert _brute_distance(model, p[::20]).min() >= REQUIRED_M - 1e-6
    assert len(path.gaps) == 1 and path.gaps[0].clearance_m < 0.25
    assert path.p_T[:, 2].max() < TRUSS_Z_M[0] - 0.3  # ends before the truss, at the clearance from it


def test_survey_under_the_truss_reports_gaps_and_stays_clear(footprint):
    model = truss_module()
    lo, hi = (1.9, -0.3, 2.2), (2.3, 0.3, 3.4)
    plan = plan_survey(model, region_faces(model, lo, hi, (1, 0, 0), 30), lo, hi, footprint)
    assert plan.gaps and all(g.where.startswith("strip") for g in plan.gaps)
    p, d = _dense_clearance(model, plan.path)
    assert d.min() >= REQUIRED_M - 1e-6
    assert _brute_distance(model, p[::40]).min() >= REQUIRED_M - 1e-6


def test_survey_node2_is_clear_of_every_face(footprint):
    from evnav.sim.build import planned_path, target_model
    from evnav.sim.run import resolve_scenario

    cfg = resolve_scenario("survey-node2")
    model, builtin = target_model(cfg)
    path, survey = planned_path(cfg, model, builtin, footprint)
    assert survey is not None and survey.strips == survey.strips_planned and not survey.gaps
    _, d = _dense_clearance(model, path)
    assert d.min() >= cfg.control.keepout_m + cfg.guidance.nav_margin_m - 1e-6


def test_shipped_paths_keep_the_clearance_unchanged(footprint):
    from evnav.control.clearance import chord_clearance
    from evnav.sim.build import planned_path
    from evnav.sim.run import shipped_scenarios
    from evnav.sim.station import builtin_station

    model = builtin_station()
    for name in ("default", "flat-panel"):
        path, _ = planned_path(shipped_scenarios()[name], model, True, footprint)
        assert chord_clearance(model, path.p_T)[0].min() >= REQUIRED_M - 1e-5  # float32 closest points
        assert path.gaps == []
    assert path.duration_s == pytest.approx(1193.87, abs=0.01)  # flat-panel: its pre-clearance duration


def test_bad_regions_are_errors(footprint):
    plate = _plate()
    with pytest.raises(SurveyError, match="selects no face"):
        plan_survey(plate, np.array([], dtype=np.int64), (5, 5, 5), (6, 6, 6), footprint)
    lo, hi = (-0.1, -0.03, -0.3), (0.1, 0.03, 0.3)
    with pytest.raises(SurveyError, match="narrower than the laser's 98 mm swath"):
        plan_survey(plate, region_faces(plate, lo, hi, (1, 0, 0), 10), lo, hi, footprint, strip_axis_T=(0, 0, 1))


def evnav(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "evnav.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


@pytest.mark.parametrize("sets, needle", [
    (["survey.region.box_min_T=[10,10,10]", "survey.region.box_max_T=[11,11,11]"], "selects no face"),
    (["survey.region.box_min_T=[1.9,0.03,2.58]", "survey.region.box_max_T=[2.3,0.1,3.82]"], "narrower than"),
    (["vehicle.propellant_kg=0.0005"], "alone does not fit in one sortie"),  # a strip beyond the propellant
])
def test_plan_bad_input_one_line(sets, needle, tmp_path):
    args = [a for s in sets for a in ("--set", s)]
    r = evnav("plan", "survey-patch", *args, "--out", str(tmp_path / "p"), cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0] and lines[0].startswith("evnav: survey"), r.stderr
    assert not (tmp_path / "p").exists()


def test_survey_config_errors_before_flying():
    from evnav.sim.build import build
    from evnav.sim.run import resolve_scenario

    with pytest.raises(ConfigError, match="propellant"):
        build(resolve_scenario("survey-node2", {"vehicle.propellant_kg": 0.01}))


@pytest.mark.slow
def test_plan_writes_a_complete_folder(tmp_path):
    r = evnav("plan", "survey-node2", "--out", str(tmp_path / "p"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert s["strips"] >= 10 and s["gaps_n"] == 0 and s["expected_coverage_pct"] > 97.0
    assert s["clearance_min_m"] >= s["clearance_required_m"]
    rows = np.loadtxt(tmp_path / "p" / "path.csv", delimiter=",", skiprows=1)
    assert rows[-1, 0] == pytest.approx(s["time_s"], abs=1e-6)
    assert (tmp_path / "p" / "coverage.png").stat().st_size > 10_000
