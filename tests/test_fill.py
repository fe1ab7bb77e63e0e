"""Fill-in passes (evnav.control.fill): a bar standing off a plate hides a band of the plate under it
from a fan looking along the normal; the planner's rolled pass along it sees under it.

Truth: the hidden band from the bar's geometry (|y| < w/2 - h tan α under a bar w wide, h off the
skin, α the fan's half-angle); the roll a one-sided look needs from the same geometry; clearance
re-checked on the fill pass's reference every 1 cm with trimesh's exact point-triangle distances (a
second implementation, not Open3D's); the patches against a hand-made covered mask."""

import math

import numpy as np
import pytest
import trimesh

from evnav.control.clearance import REQUIRED_M
from evnav.control.fill import rolled, uncovered_patches
from evnav.control.footprint import RegionCells, cell_codes, predict_coverage, region_cells
from evnav.control.survey import plan_survey, propellant_estimate_kg
from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel
from evnav.sensors.laser import LaserRig
from evnav.sim.build import laser_footprint, sensor_mount

BAR_W_M, BAR_H_M = 0.025, 0.1  # the station's handrail: 25 mm square, its underside 0.1 m off the skin
BAR_Y_M = 0.0025  # the bar's middle on a 5 mm cell's centre: that column of cells lies wholly in the band
BOX = ([-0.01, -0.16, -0.3], [0.01, 0.16, 0.3])  # the plate's top between |y| 0.16 m and |z| 0.3 m
RATE_HZ, MIN_POINTS, RAY_STEP = 30.0, 20, 8


@pytest.fixture(scope="module")
def footprint():
    rig = LaserRig.paper()
    return laser_footprint(rig, sensor_mount(rig))


@pytest.fixture(scope="module")
def bar_plate():
    """A plate with its top at x = 0 (normal +x) and a bar along z over y = 0, underside at x = h."""
    plate = trimesh.creation.box((0.04, 2.0, 2.0))
    plate.apply_translation([-0.02, 0.0, 0.0])
    bar = trimesh.creation.box((BAR_W_M, BAR_W_M, 1.2))
    bar.apply_translation([BAR_H_M + 0.5 * BAR_W_M, BAR_Y_M, 0.0])
    mesh = trimesh.util.concatenate([plate, bar])
    return ShapeModel(mesh.vertices, mesh.faces, "bar-plate"), mesh


def _plan(model, footprint, fill: bool):
    faces = region_faces(model, *BOX, (1.0, 0.0, 0.0), 20.0)
    cells = region_cells(model, faces, *BOX, 0.005)
    kw = {"cells": cells, "min_points": MIN_POINTS, "laser_rate_hz": RATE_HZ, "ray_step": RAY_STEP,
          "min_area_m2": 10e-4, "roll_max_rad": math.radians(16.0)}
    plan = plan_survey(model, faces, *BOX, footprint, strip_axis_T=(0.0, 0.0, 1.0), fill=kw if fill else None,
                       kg_of=_kg)
    cov = predict_coverage(model, plan.path, footprint, cells, min_points=MIN_POINTS, laser_rate_hz=RATE_HZ,
                           ray_step=RAY_STEP)
    return plan, cells, cov


def _kg(path):
    return propellant_estimate_kg(path, mass_kg=4.5, isp_s=27.0, rate_kg_s=0.5e-3 / 60.0)


def _under_bar(cells, half_m):
    """Cells whose centre lies under the bar within ``half_m`` of its middle, inside the region's z."""
    from evnav.control.footprint import cell_centres

    c = cell_centres(cells.codes, cells.cell_m)
    return (np.abs(c[:, 1] - BAR_Y_M) < half_m) & (np.abs(c[:, 2]) < 0.29)


@pytest.fixture(scope="module")
def plans(bar_plate, footprint):
    model, _ = bar_plate
    return _plan(model, footprint, False), _plan(model, footprint, True)


@pytest.mark.slow
def test_the_strips_leave_the_band_under_the_bar_and_the_fill_covers_it(plans, footprint):
    (p0, cells, c0), (p1, _, c1) = plans
    hidden = BAR_W_M / 2 - BAR_H_M * math.tan(footprint.half_angle_rad)  # 4.35 mm for the paper's rig
    band = _under_bar(cells, hidden - 0.5 * cells.cell_m)  # cells wholly inside the band
    assert band.sum() > 100  # one column of 5 mm cells along the 0.58 m
    ok0, ok1 = c0.counts >= MIN_POINTS, c1.counts >= MIN_POINTS
    assert ok0[band].mean() < 0.05  # the strips see (almost) nothing of the band
    assert ok1[band].mean() > 0.95  # the rolled pass sees under the bar
    assert c1.share > c0.share + 0.5 * band.sum() * 25e-6 / cells.area_m2.sum()
    assert not (ok0 & ~ok1).any()  # the fill adds points, it takes none away
    assert p1.strips == p0.strips and len(p1.fills) >= 1 and p0.fills == []
    assert p1.time_s > p0.time_s and p1.fill_time_s == pytest.approx(p1.time_s - p0.time_s, abs=1e-6)
    assert p1.fill_kg > 0.0 and p1.fill_kg == pytest.approx(_kg(p1.path) - _kg(p0.path), rel=1e-9)


@pytest.mark.slow
def test_the_roll_reaches_under_the_bar(plans):
    (_, _, _), (p1, _, _) = plans
    f = p1.fills[0]
    # a ray tilted by θ reaches under the bar to w/2 - h tan θ: the middle needs θ > atan(w / 2h) = 7.1°
    assert abs(f.roll_deg) > math.degrees(math.atan(BAR_W_M / (2 * BAR_H_M)))
    assert abs(f.roll_deg) <= 16.0 + 1e-9
    y = f.p_T[:, 1]
    assert np.all(np.sign(y - BAR_Y_M) == f.side) and np.all(np.abs(y - BAR_Y_M) > 0.05)  # beside the bar, on its side


@pytest.mark.slow
def test_the_fill_pass_keeps_the_clearance(plans, bar_plate):
    _, mesh = bar_plate
    (_, _, _), (p1, _, _) = plans
    path = p1.path
    (a, b), = [(t0, t1) for n, t0, t1 in path.pieces if n == "fill 0"]
    (pa, pb), = [(t0, t1) for n, t0, t1 in path.pieces if n.startswith("pivot") and n.endswith("fill 0")]
    t = np.linspace(pa, b, 4000)
    p = np.array([path.reference(x)[0] for x in t])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    p = np.column_stack([np.interp(np.arange(0.0, arc[-1], 0.01), arc, p[:, k]) for k in range(3)])
    assert len(p) > 50
    tri = mesh.triangles  # exact point-triangle distances by trimesh, every triangle (a second implementation)
    d = np.array([np.linalg.norm(trimesh.triangles.closest_point(tri, np.repeat(q[None], len(tri), 0)) - q,
                                 axis=1).min() for q in p])
    assert d.min() >= REQUIRED_M - 1e-5
    assert d.min() >= p1.clearance_m - 1e-4  # the planner's own check (5 mm, Open3D) saw no closer point


def test_rolled_keeps_the_look_point():
    C = np.eye(3)[None].repeat(2, axis=0)  # x_R = x_T, z_R = z_T: looking along +z
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    q, Cq = rolled(p, C, math.radians(30.0), 0.6)
    look = p + 0.6 * C[:, :, 2]
    np.testing.assert_allclose(q + 0.6 * Cq[:, :, 2], look, atol=1e-12)
    np.testing.assert_allclose(Cq[:, :, 0], C[:, :, 0], atol=1e-12)  # about x_R
    np.testing.assert_allclose(np.linalg.norm(q - look, axis=1), 0.6)
    np.testing.assert_allclose(Cq[0, :, 2], [0.0, -0.5, math.sqrt(3) / 2], atol=1e-12)


def test_patches_of_a_covered_mask():
    # a 10 x 10 plate of 1 cm cells with two uncovered blocks: 3 x 2 cells and one lone cell
    g = np.stack(np.meshgrid(np.arange(10), np.arange(10), indexing="ij"), -1).reshape(-1, 2)
    pts = np.column_stack([np.zeros(len(g)), (g + 0.5) * 0.01]) + 1e-4
    codes = cell_codes(pts, 0.01)
    order = np.argsort(codes)
    codes, g = codes[order], g[order]
    from scipy.spatial import cKDTree

    cells = RegionCells(codes, np.full(len(codes), 1e-4), 0.01, cKDTree(pts[order]), np.arange(len(codes)))
    covered = np.ones(len(codes), bool)
    block = (g[:, 0] >= 2) & (g[:, 0] < 5) & (g[:, 1] >= 6) & (g[:, 1] < 8)
    lone = (g[:, 0] == 8) & (g[:, 1] == 1)
    covered[block | lone] = False
    out = uncovered_patches(cells, covered, 0.0)
    assert [round(p.area_m2 * 1e4, 6) for p in out] == [6.0, 1.0]
    np.testing.assert_allclose(out[0].centre_T[1:], [0.035, 0.07], atol=1e-3)
    assert set(out[0].cells) == set(np.flatnonzero(block))
    assert [p.area_m2 for p in uncovered_patches(cells, covered, 2e-4)] == [pytest.approx(6e-4)]
    assert uncovered_patches(cells, np.ones(len(codes), bool), 0.0) == []


RAIL_W_M, RAIL_H_M = 0.03, 0.12  # a solid rail standing on the plate (its top 0.12 m nearer the sensor)


def _rail_plan(footprint, cross_track_m):
    """A plate with a solid rail along z, and a region (the plate's top and the rail's) as wide as five
    strips spaced so that two swaths overlap by 0.5 mm on the rail's top, which lies where strips 1 and 2
    meet; the plan with fill-in passes guarding ``cross_track_m``, the cells and the rail top's."""
    r, S, m = 0.6, footprint.swath_m(0.6), 0.025  # standoff, swath on the plate, the plan's edge margin
    spacing = S * (r - RAIL_H_M) / r - 0.0005
    half = 0.5 * (4 * spacing + S - 2 * m)  # five strips: (W + 2m - S) / 4 = spacing
    rail_y = -half - m + 0.5 * S + 1.5 * spacing  # between the centre lines of strips 1 and 2
    plate = trimesh.creation.box((0.04, 2.0, 2.0))
    plate.apply_translation([-0.02, 0.0, 0.0])
    rail = trimesh.creation.box((RAIL_H_M, RAIL_W_M, 1.2))
    rail.apply_translation([0.5 * RAIL_H_M, rail_y, 0.0])
    mesh = trimesh.util.concatenate([plate, rail])
    model = ShapeModel(mesh.vertices, mesh.faces, "rail-plate")
    box = ([-0.01, -half, -0.3], [RAIL_H_M + 0.01, half, 0.3])
    faces = region_faces(model, *box, (1.0, 0.0, 0.0), 20.0)
    cells = region_cells(model, faces, *box, 0.005)
    kw = {"cells": cells, "min_points": MIN_POINTS, "laser_rate_hz": RATE_HZ, "ray_step": RAY_STEP,
          "min_area_m2": 10e-4, "roll_max_rad": math.radians(16.0), "cross_track_m": cross_track_m}
    plan = plan_survey(model, faces, *box, footprint, strip_axis_T=(0.0, 0.0, 1.0), fill=kw, kg_of=_kg)
    from evnav.control.footprint import cell_centres

    c = cell_centres(cells.codes, cells.cell_m)
    top = (c[:, 0] > RAIL_H_M - 0.003) & (np.abs(c[:, 1] - rail_y) < 0.5 * RAIL_W_M - 0.003) & (np.abs(c[:, 2]) < 0.29)
    return model, plan, cells, top, rail_y


@pytest.mark.slow
def test_a_raised_top_where_two_swaths_barely_meet_gets_a_fill_pass(footprint):
    """On the rail's top the swath is S (r - h) / r: with the strips spaced for 20 % overlap of the 98 mm swath
    on the plate, two swaths overlap there by about 0.5 mm, so the strips as planned cover it and strips drifted
    apart by 2 x 10 mm leave a band. Planned for that drift, a fill-in pass covers the top on its own."""
    from evnav.control.fill import pass_counts

    model, p0, cells, top, rail_y = _rail_plan(footprint, 0.0)
    overlap_top = p0.swath_m * (0.6 - RAIL_H_M) / 0.6 - p0.spacing_m
    assert p0.strips == 5 and top.sum() > 100 and 0.0 < overlap_top < 0.002  # the swaths just meet on the top
    assert p0.fills == []  # as planned, nothing to fill: the top is (just) covered
    _, p1, _, _, _ = _rail_plan(footprint, 0.010)
    assert len(p1.fills) >= 1
    f = p1.fills[0]
    assert abs(f.patch.centre_T[1] - rail_y) < RAIL_W_M  # laid for the rail's top
    n = sum(pass_counts(model, footprint, cells, g.p_T, g.C_TR, step_m=0.03 / RATE_HZ, ray_step=RAY_STEP)
            for g in p1.fills)
    assert (n[top] >= MIN_POINTS).mean() > 0.95  # the fill passes alone cover the top: no strip boundary on it
