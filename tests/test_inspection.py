"""The inspection product (evnav.inspection) on a synthetic flat plate, no closed loop.

A plate model; its as-built surface carries a smooth deviation field and three defects (evnav.sim.damage);
the geometric laser looks straight down from the REF distance at known poses, one profile per mm along
x_T; the navigator's states are those exact poses. Expected values come from the truth (the defects as
placed, the as-built surface ray-cast at the cells) and from the geometry of the swath, not from the
product's own numbers.
"""

from __future__ import annotations

import csv

import numpy as np
import open3d as o3d
import pytest
import trimesh

from evnav import frames
from evnav.geometry.loading import subdivide
from evnav.geometry.shape import ShapeModel
from evnav.inspection.files import read_detections
from evnav.inspection.product import InspectionParams, Inspector, Region
from evnav.messages import NavState
from evnav.sensors.laser import LaserRig, simulate_profiles
from evnav.sim.asbuilt import as_built
from evnav.sim.build import sensor_mount
from evnav.sim.damage import damage_surface, place_defect

RIG = LaserRig.paper()
T_BS = sensor_mount(RIG)
T_OT = frames.transform(frames.exp_so3([0.3, -0.2, 0.5]), np.array([1.0, -2.0, 0.5]))  # T is not O
REGION = Region((-0.1, -0.06, -0.1), (0.1, 0.06, 0.1))
XS = np.arange(-0.1, 0.1, 0.001) + 0.00025  # sensor positions along x_T, 1 mm apart, off the 1 mm bin edges


def _plate(half: float = 0.25) -> ShapeModel:
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0.0]])
    return subdivide(ShapeModel(v, [[0, 1, 2], [0, 2, 3]], name="plate"), 0.1)


def _T_TS(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down -z_T, the fan along y_T
    T[:3, 3] = [x, 0.0, RIG.s_m]
    return T


def _state(t: float, T_TS: np.ndarray, sigma_m: float = 1e-3) -> NavState:
    T_OB = T_OT @ T_TS @ frames.transform_inv(T_BS)
    P = np.eye(15) * sigma_m**2
    return NavState(t, T_OB[:3, 3], np.zeros(3), frames.dcm_to_quat(T_OB[:3, :3]), np.zeros(3), np.zeros(3),
                    np.zeros(3), P)


@pytest.fixture(scope="module")
def scene():
    model = _plate()
    surf = as_built(model, rms_m=0.001, corr_len_m=0.5, rng=np.random.default_rng(4), max_edge_m=0.02)
    wanted = [place_defect(surf, "crater", [0.03, 0.012, 0.1], 0.010, 0.010, 0.001, source="a"),
              place_defect(surf, "protrusion", [-0.04, -0.02, 0.1], 0.012, 0.012, -0.001, source="b"),
              place_defect(surf, "crater", [0.07, -0.03, 0.1], 0.003, 0.003, 0.0005, source="c")]
    surf, defects = damage_surface(surf, wanted)
    Ts = [_T_TS(x) for x in XS]
    times = 0.033 * np.arange(len(XS))
    profiles = simulate_profiles(RIG, Ts, surf, 0.1, np.random.default_rng(1), times)
    ins = Inspector(model, T_OT, T_BS, InspectionParams(), REGION)
    for t, T, prof in zip(times, Ts, profiles):
        ins.on_profile(prof)  # before the state at its time: it waits for it
        ins.on_state(_state(t, T))
    return model, surf, defects, Ts, profiles, ins.finish()


def test_profiles_are_placed_with_the_navigators_poses(scene):
    _, _, _, Ts, profiles, res = scene
    want = np.vstack([frames.apply(T, p.pts_S[::2]) for T, p in zip(Ts, profiles)])  # point_stride 2
    assert res.points.n == len(want)
    assert np.abs(res.points.pts_T - want).max() < 1e-9


def test_placement_interpolates_between_states():
    model = _plate()
    prof = simulate_profiles(RIG, [_T_TS(0.005)], model, 0.0, np.random.default_rng(0), [0.5])[0]
    ins = Inspector(model, T_OT, T_BS, InspectionParams(point_stride=1), REGION)
    ins.on_state(_state(0.0, _T_TS(0.0)))
    ins.on_profile(prof)
    ins.on_state(_state(1.0, _T_TS(0.01)))  # the profile at 0.5 s lies half way: x = 5 mm
    pts = ins.placer.points()
    assert np.abs(pts.pts_T - frames.apply(_T_TS(0.005), prof.pts_S)).max() < 1e-9
    assert np.abs(pts.dev).max() < 1e-5  # the model plate itself: no deviation (float32 closest points)


def test_detections_match_the_defects(scene):
    *_, defects, _, _, res = scene
    assert len(res.detections) == len(defects), res.detections
    for d in defects:
        k = int(np.argmin([np.linalg.norm(x.centre_T - d.centre_T) for x in res.detections]))
        x = res.detections[k]
        assert np.linalg.norm(x.centre_T[:2] - d.centre_T[:2]) < 1e-3, (d.kind, x)
        depth = d.depth_m * 1e3
        assert abs(x.depth_mm - depth) <= max(0.1, 0.1 * abs(depth)), (d.kind, x.depth_mm, depth)
        assert 0.6 * d.size_m * 1e3 < x.size_mm < 1.4 * d.size_m * 1e3, (d.kind, x.size_mm)
        assert x.confidence > 0.99


def test_coverage_and_gaps_of_a_known_swath(scene):
    *_, profiles, res = scene
    # the swath's width on the plate: the fan's extent in the profiles (sensor level with the plate)
    y = np.concatenate([p.pts_S[:, 1] for p in profiles])
    half = 0.5 * (y.max() - y.min())
    cell = res.grid.size_m
    want = 2 * half * 0.2 / (0.12 * 0.2)  # swath over the 0.2 x 0.12 m region
    # the box cuts the faces' lattice samples (cell / 4 apart): at most half a step over its perimeter
    assert abs(res.summary["region_area_m2"] - 0.2 * 0.12) < 2 * (0.2 + 0.12) * cell / 8
    assert abs(res.summary["coverage_pct"] / 100 - want) < 2 * cell * 0.2 / (0.12 * 0.2)  # one cell per edge
    assert res.summary["gaps_n"] == 2  # the two strips beside the swath, each (60 mm - half) x 200 mm
    for g in res.gaps:
        assert abs(g.area_m2 - (0.06 - half) * 0.2) < cell * 0.2
        assert abs(abs(g.centre_T[1]) - 0.5 * (0.06 + half)) < cell


def test_asbuilt_map_recovers_the_smooth_deviation(scene):
    _, surf, defects, _, _, res = scene
    g = res.grid
    c = g.centre_T[res.map.covered]
    far = np.all([np.linalg.norm(c - d.centre_T, axis=1) > 2 * d.size_m for d in defects], axis=0)
    c = c[far]
    t, _, _ = surf.cast_rays(c + [0, 0, 0.1], np.tile([0.0, 0.0, -1.0], (len(c), 1)))
    truth = 0.1 - t  # the as-built surface's height over the model plate at the cell centres
    got = res.asbuilt_m[res.map.covered][far]
    assert np.sqrt(np.mean((got - truth) ** 2)) < 0.05e-3
    assert np.std(truth) > 0.05e-3  # there was a field to recover


def test_files_open_in_open3d_and_trimesh(scene, tmp_path):
    from evnav.report.inspection import write_product

    *_, defects, _, _, res = scene
    write_product(res, tmp_path, truth=defects)
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "coverage.ply"))
    assert len(mesh.triangles) == 2 * res.grid.n and mesh.has_vertex_colors()
    tm = trimesh.load(tmp_path / "coverage.ply", process=False)
    assert len(tm.faces) == 2 * res.grid.n
    assert tm.area == pytest.approx(res.grid.n * res.grid.size_m**2, rel=1e-6)
    cell = tm.metadata["_ply_raw"]["vertex"]["data"][::4]  # four corners a cell
    assert np.array_equal(cell["covered"].astype(bool), res.map.covered)
    tested = cell["tested"].astype(bool)
    assert np.array_equal(tested, res.tested) and tested.any()
    assert res.grid.area_m2[tested].sum() == pytest.approx(res.summary["tested_area_m2"], rel=1e-12)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "points.ply"))
    assert len(cloud.points) == res.points.n
    tc = trimesh.load(tmp_path / "points.ply")
    assert np.abs(np.asarray(tc.vertices) - res.points.pts_T).max() < 1e-12
    back = read_detections(tmp_path / "detections.csv")
    assert [round(d.depth_mm, 3) for d in back] == [round(d.depth_mm, 3) for d in res.detections]
    with (tmp_path / "gaps.csv").open() as fh:
        gaps = list(csv.DictReader(fh))
    assert [g["gap"] for g in gaps] == [f"G{k + 1}" for k in range(len(res.gaps))] and len(gaps) == 2
    for row, g in zip(gaps, res.gaps):
        assert [float(row[k]) for k in ("x_T_m", "y_T_m", "z_T_m")] == pytest.approx(g.centre_T, abs=1e-6)
        assert float(row["area_cm2"]) == pytest.approx(g.area_m2 * 1e4, abs=0.01)
    for name in ("coverage.png", "deviation.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_region_that_selects_no_face_is_refused():
    with pytest.raises(ValueError, match="selects no face"):
        Inspector(_plate(), T_OT, T_BS, region=Region((1.0, 1.0, 1.0), (2.0, 2.0, 2.0)))


@pytest.mark.slow
def test_damage_demo_simulated_and_replayed_give_the_same_product(tmp_path):
    """The closed loop's product and the replay's on its recording are one (the same states, the same
    profiles); the results folder holds every file, the summary the product's keys."""
    import csv
    import json

    from evnav.replay import replay
    from evnav.sim.run import resolve_scenario, run

    cfg = resolve_scenario("damage-demo", {"duration_s": 20.0, "recording.enabled": True})
    sim = run(cfg, out_dir=tmp_path / "sim", report=False)
    ins = sim.summary["inspection"]
    folder = tmp_path / "sim" / "inspection"
    for name in ("coverage.ply", "points.ply", "detections.csv", "coverage.png", "deviation.png", "damage_truth.csv"):
        assert (folder / name).is_file(), name
    assert json.loads((tmp_path / "sim" / "summary.json").read_text())["inspection"]["detections_n"] == ins["detections_n"]
    assert 0.0 < ins["coverage_pct"] <= 100.0 and ins["region_area_m2"] > 0.0
    assert ins["profiles_unplaced"] == 0 and ins["points_n"] > 100_000
    # the world scores the product against its truth: every detection is a true one or a false alarm
    assert ins["true_positives"] + ins["false_alarms_n"] == ins["detections_n"]
    assert ins["true_positives"] + ins["missed_n"] == json.loads((tmp_path / "sim" / "summary.json").read_text())[
        "damage"]["defects_n"]
    rep = replay(tmp_path / "sim" / "recording.mcap", out_dir=tmp_path / "rep", plots=False)
    for k in ("region_area_m2", "coverage_pct", "gaps_n", "gap_area_max_cm2", "detections_n", "points_n"):
        assert rep.summary["inspection"][k] == ins[k], k
    rows = lambda p: list(csv.reader(p.open()))  # noqa: E731
    assert rows(tmp_path / "rep" / "inspection" / "detections.csv") == rows(folder / "detections.csv")


@pytest.mark.slow
def test_survey_simulated_and_replayed_register_the_same_strips(tmp_path):
    """survey-patch cut to a 0.32 m x 0.52 m corner of its region, approached from z_T = 2.0 m, flown 150 s
    (45 s into its second strip, which starts at 105 s): the replay builds the plan's strip start times from
    the recording's configuration, as the run does, and registers the same strips to the same product."""
    from evnav.replay import replay
    from evnav.sim.run import resolve_scenario, run

    cfg = resolve_scenario("survey-patch", {"duration_s": 150.0, "recording.enabled": True,
                                            "survey.region.box_max_T": [2.3, 0.35, 3.1],
                                            "survey.start_T": [2.1, 0.075, 2.0], "survey.strip_overrun_mm": 0.0})
    ins = run(cfg, out_dir=tmp_path / "sim", report=False, plots=False).summary["inspection"]
    assert ins["strips_registered_n"] >= 1 and ins["strips_n"] >= 2
    rep = replay(tmp_path / "sim" / "recording.mcap", out_dir=tmp_path / "rep", plots=False, report=False)
    for k in ("strips_n", "strips_registered_n", "strip_step_rms_mm", "strip_step_before_rms_mm", "coverage_pct",
              "detections_n", "points_n"):
        assert rep.summary["inspection"][k] == ins[k], k


def test_ray_deviation_equals_the_closest_points_on_faces_and_edges():
    """Each point's own ray (from 0.6 m above, up to 40 deg off the normal) gives the exact closest
    point and signed deviation of the mesh (a box: faces, edges and corners), as ShapeModel.closest does
    (float32 there: 1e-6 m)."""
    from evnav.inspection.placement import face_duals, ray_deviation

    box = trimesh.creation.box(extents=[0.2, 0.1, 0.05])
    model = ShapeModel(np.asarray(box.vertices), np.asarray(box.faces), name="box")
    rng = np.random.default_rng(3)
    n = 4000
    # points within 3 mm of the top face z = 0.025, a quarter of them within 2 mm of its edges
    xy = rng.uniform([-0.1, -0.05], [0.1, 0.05], (n, 2))
    xy[: n // 4, 0] = np.sign(xy[: n // 4, 0]) * rng.uniform(0.098, 0.1005, n // 4)
    pts = np.column_stack([xy, 0.025 + rng.uniform(-0.003, 0.003, n)])
    tilt = np.radians(rng.uniform(0, 40, n))
    az = rng.uniform(0, 2 * np.pi, n)
    o = pts + 0.6 * np.column_stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    cp, nrm, dev, u = ray_deviation(model, o, pts, face_duals(model))
    c2, n2, dist = model.closest(pts)
    np.testing.assert_allclose(cp, c2, atol=1e-6)
    np.testing.assert_allclose(dev, np.einsum("ij,ij->i", pts - c2, n2), atol=1e-6)  # along the closest face's normal
    on_face = np.linalg.norm(np.cross(pts - c2, n2), axis=1) < 1e-6  # p - cp along the normal: |dev| = dist
    np.testing.assert_allclose(np.abs(dev[on_face]), dist[on_face], atol=1e-6)
    inside = np.abs(pts[:, 0]) < 0.0995  # off the x edges: a point below the top face is inside the box
    np.testing.assert_array_equal(np.sign(dev[inside]), np.sign(pts[inside, 2] - 0.025))
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)


def test_ray_cast_placement_gives_the_closest_point_product_on_the_plate(scene):
    """inspection.ray_cast: the same points, deviations and detections as the exact closest points."""
    model, _, _, Ts, profiles, res = scene
    ins = Inspector(model, T_OT, T_BS, InspectionParams(ray_cast=True), REGION)
    for t, T, prof in zip(0.033 * np.arange(len(XS)), Ts, profiles):
        ins.on_profile(prof)
        ins.on_state(_state(t, T))
    ray = ins.finish()
    np.testing.assert_allclose(ray.points.cp_T, res.points.cp_T, atol=1e-6)
    np.testing.assert_allclose(ray.points.dev, res.points.dev, atol=1e-6)
    np.testing.assert_allclose(ray.points.cos_inc, res.points.cos_inc, atol=1e-9)
    assert ray.summary["coverage_pct"] == pytest.approx(res.summary["coverage_pct"], abs=0.1)
    assert len(ray.detections) == len(res.detections)
    for a, b in zip(ray.detections, res.detections):
        assert np.linalg.norm(a.centre_T - b.centre_T) < 1e-4 and abs(a.depth_mm - b.depth_mm) < 0.01


def test_pieces_of_one_defect_merge_at_their_point_weighted_centre():
    from evnav.inspection.detect import Detection, merge

    a = Detection(1.0, 0.0, 0.0, size_mm=20.0, depth_mm=3.0, confidence=0.9, n_points=300, n_bins=10)
    b = Detection(1.0, 0.015, 0.0, size_mm=20.0, depth_mm=3.0, confidence=0.8, n_points=100, n_bins=4)
    for order in ([a, b], [b, a]):  # equally deep: the order they come in must not move the centre
        (m,) = merge(order)
        assert m.n_points == 400 and m.n_bins == 14
        assert np.allclose(m.centre_T, [1.0, 0.015 * 100 / 400, 0.0], atol=1e-15)
        assert m.size_mm == pytest.approx(15.0 + 20.0)
