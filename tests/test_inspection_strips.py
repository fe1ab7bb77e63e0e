"""Strip-to-strip registration and the model's step edges (evnav.inspection.strips, detect.step_cells).

Synthetic placed points, no laser simulation: the true surface is known in closed form, each strip's
points are the truth moved by a known rigid motion (a strip's pose error) plus seeded noise along the
normal, and the expected values come from that motion and that surface, not from the product.
"""

from __future__ import annotations

import numpy as np
import pytest

from evnav import frames
from evnav.geometry.loading import subdivide
from evnav.geometry.shape import ShapeModel
from evnav.inspection.placement import PlacedPoints
from evnav.inspection.product import InspectionParams, Region, build_product
from evnav.inspection.strips import strip_labels

NOISE_M = 5e-5  # along the normal, per point (the rig's ~0.06 mm)
SPACING_M = 0.001
REGION = Region((-0.2, -0.06, -0.01), (0.2, 0.08, 0.01), (0.0, 0.0, 1.0), 30.0)


def _plate(half: float = 0.3) -> ShapeModel:
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0.0]])
    return subdivide(ShapeModel(v, [[0, 1, 2], [0, 2, 3]], name="plate"), 0.05)


def _asbuilt(x, y):
    """The as-built surface's height over the plate [m]: smooth, 0.5 mm, common to both strips."""
    return 5e-4 * np.sin(2 * np.pi * x / 0.3) * np.cos(2 * np.pi * y / 0.4)


def _strip(model, y0, y1, t0, R, t_m, pivot, rng):
    """The points of one strip over y in [y0, y1]: the as-built surface moved by ``x -> R (x - pivot) +
    pivot + t_m`` (the strip's pose error) and noise along z, with their closest model points."""
    x, y = np.meshgrid(np.arange(-0.2, 0.2, SPACING_M), np.arange(y0, y1, SPACING_M), indexing="ij")
    x, y = x.ravel(), y.ravel()
    true = np.column_stack([x, y, _asbuilt(x, y)])
    p = (true - pivot) @ R.T + pivot + t_m
    p[:, 2] += rng.normal(0.0, NOISE_M, len(p))
    return _placed(model, p, t0 + (x - x.min()) / 0.03, true)


def _placed(model, p, t, true):
    cp, nrm, _ = model.closest(p)
    n = len(p)
    dev = np.einsum("ij,ij->i", p - cp, nrm)
    return PlacedPoints(p, cp, nrm, t, dev, np.ones(n), np.full(n, 0.6), np.full(n, 1e-3)), true


def _cat(parts):
    return PlacedPoints(*[np.concatenate([getattr(q, k) for q in parts]) for k in PlacedPoints.__dataclass_fields__])


@pytest.fixture(scope="module")
def two_strips():
    """Strip 0 (y -0.05..0.02, t 0-13 s) as flown; strip 1 (y 0.0..0.07, from t 20 s) 0.8 mm off along
    the normal and tilted 0.1 deg about y_T (along the strip) and 0.05 deg about x_T; 20 mm overlap."""
    model = _plate()
    rng = np.random.default_rng(7)
    a, ta = _strip(model, -0.05, 0.02, 0.0, np.eye(3), np.zeros(3), np.zeros(3), rng)
    R = frames.exp_so3(np.radians([0.05, 0.1, 0.0]))
    pivot = np.array([0.0, 0.035, 0.0])
    b, tb = _strip(model, 0.0, 0.07, 20.0, R, np.array([0.0, 0.0, 8e-4]), pivot, rng)
    return model, _cat([a, b]), np.concatenate([ta, tb]), R


def test_strip_labels_split_at_the_starts():
    assert strip_labels(np.array([-1.0, 0.0, 5.0, 20.0, 99.0]), [0.0, 20.0]).tolist() == [0, 0, 0, 1, 1]


RIGID = dict(strip_knot_s=0.0, strip_sigma_tilt_rad=0.006)  # one offset and two free tilts per strip


@pytest.mark.parametrize("kw", [RIGID, {}], ids=["rigid", "default"])
def test_registration_recovers_the_offset_and_tilt(two_strips, kw):
    """Rigid: the offset and both tilts; the default (the offset linear in time along the strip, the tilts
    held): the along-strip tilt as the offset's slope, the 0.05 deg roll left (0.03 mm over the swath)."""
    model, pts, true, R = two_strips
    p = InspectionParams(step_clear_m=0.0, register_strips=True, **kw)
    off = build_product(model, p, REGION, pts, 2, 0, [0.0, 20.0])
    first, second = off.strips
    assert first.overlap_cells == 0 and first.offset_mm == 0.0  # nothing before it: the model's pose kept
    applied = np.degrees(frames.log_so3(R))
    if kw == RIGID:  # the tilts: minus the applied rotation about the overlap's tangent axes (x_T, y_T up to sign)
        assert sorted(np.abs([second.tilt1_deg, second.tilt2_deg])) == pytest.approx(sorted(np.abs(applied[:2])),
                                                                                     abs=0.01)
    else:  # the roll about the strip (x_T) held: its tilt about x_T is the smaller
        assert min(abs(second.tilt1_deg), abs(second.tilt2_deg)) < 0.005
    # the step before: the applied motion along z at the overlap (y 0..0.02), its RMS in closed form
    x, y = np.meshgrid(np.arange(-0.2, 0.2, 0.005) + 0.0025, np.arange(0.0, 0.02, 0.005) + 0.0025, indexing="ij")
    c = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    pivot = np.array([0.0, 0.035, 0.0])
    dz = ((c - pivot) @ R.T + pivot)[:, 2] + 8e-4
    assert second.step_before_mm == pytest.approx(np.sqrt(np.mean(dz**2)) * 1e3, rel=0.1)
    # after: at the noise level of the cell means (25 points of 0.05 mm: 0.01 mm; a pair's difference 0.014)
    assert second.step_after_mm < 0.03
    assert off.summary["strip_step_rms_mm"] == pytest.approx(second.step_after_mm)
    # the whole second strip now lies on the as-built surface, not only its overlap
    sel = off.points.t >= 20.0
    err = off.points.dev[sel] - true[sel, 2]
    assert np.sqrt(np.mean(err**2)) < 2.0 * NOISE_M
    # without the registration the strip stays off by the applied motion
    raw = build_product(model, InspectionParams(step_clear_m=0.0, register_strips=False), REGION, pts, 2, 0,
                        [0.0, 20.0])
    assert np.sqrt(np.mean((raw.points.dev[sel] - true[sel, 2]) ** 2)) > 5e-4
    assert not raw.strips and "strip_step_rms_mm" not in raw.summary


def _stepped_plate() -> ShapeModel:
    """The plate with a seam strip 20 mm wide (x_T -0.01..0.01) 3 mm proud, its walls vertical."""
    plate = _plate()
    h, w, L = 0.003, 0.01, 0.3
    v = np.array([[-w, -L, h], [w, -L, h], [w, L, h], [-w, L, h], [-w, -L, 0], [w, -L, 0], [w, L, 0], [-w, L, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 5, 6], [1, 6, 2], [4, 0, 3], [4, 3, 7]])  # top, +x wall, -x wall
    strip = subdivide(ShapeModel(v, f, name="seam"), 0.05)
    nv = len(plate.vertices_T)
    return ShapeModel(np.vstack([plate.vertices_T, strip.vertices_T]), np.vstack([plate.faces, strip.faces + nv]),
                      name="stepped")


@pytest.mark.parametrize("clear_m, expect_none", [(0.0, False), (0.01, True)])
def test_a_model_step_moved_by_the_pose_is_no_detection(clear_m, expect_none):
    """The surface is the model (no damage); the pose is 4 mm off across the seam strip: without the mask
    its edges read as a 3 mm bump and a 3 mm dip, with it (10 mm > 4 mm) nothing is found."""
    model = _stepped_plate()
    rng = np.random.default_rng(3)
    x, y = np.meshgrid(np.arange(-0.08, 0.08, 0.0007), np.arange(-0.05, 0.05, 0.0007), indexing="ij")
    x, y = x.ravel(), y.ravel()
    z = np.where(np.abs(x) < 0.01, 0.003, 0.0)
    p = np.column_stack([x + 0.004, y, z + rng.normal(0.0, NOISE_M, x.size)])
    pts, _ = _placed(model, p, np.zeros(x.size), None)
    region = Region((-0.08, -0.05, -0.01), (0.08, 0.05, 0.01), (0.0, 0.0, 1.0), 30.0)
    # the features of every face would mask the seam's walls too: the step mask alone is tested here
    res = build_product(model, InspectionParams(step_clear_m=clear_m, features_all_faces=False), region, pts, 1, 0)
    assert (len(res.detections) == 0) == expect_none
    if expect_none:  # the mask covers the edges and little more: most of the area is still tested
        assert res.summary["tested_area_m2"] > 0.5 * res.summary["region_area_m2"]
