"""Along-surface registration to the model's features (evnav.inspection.near), on synthetic placed points.

A plate with a raised strip (20 mm wide, 3 mm high, along y) and a square bolt head (16 mm, 6 mm high) on it;
the laser's points are the model's own first hits from above (the as-built equals the model here), placed
with a known along-surface error: every point moved by ``-shift``. The registration must find ``+shift``
in the directions the features observe (both, with the bolt; only across the strip without it) and change
nothing on a plate without features. The expected values are the applied shifts.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from evnav.geometry.shape import ShapeModel
from evnav.inspection.near import register_near_features
from evnav.inspection.placement import PlacedPoints

ACROSS_M, ALONG_M = 2.5e-4, 1e-3  # point pitch across the stripe and profile spacing (as the rig at stride 2)


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))


def _model(strip: bool, bolt: bool) -> ShapeModel:
    parts = [_box([-0.3, -0.3, -0.02], [0.3, 0.3, 0.0])]
    if strip:
        parts.append(_box([-0.01, -0.3, -0.001], [0.01, 0.3, 0.003]))
    if bolt:
        parts.append(_box([-0.008, -0.008, 0.002], [0.008, 0.008, 0.009]))
    m = trimesh.util.concatenate(parts)
    return ShapeModel(m.vertices, m.faces, name="plate")


def _points(model: ShapeModel, shift_m, seed: int = 3) -> tuple[PlacedPoints, np.ndarray]:
    """The model's hits from above over x, y in [-0.05, 0.05] m (profiles along y, 1 mm apart in x over 4 s),
    with 0.06 mm noise along z, placed moved by ``-shift_m``; and each point's feature flag (within 30 mm of x 0)."""
    rng = np.random.default_rng(seed)
    xs = np.arange(-0.05, 0.05, ALONG_M) + 3.7e-4  # profiles at no special phase to the edges
    ys = np.arange(-0.05, 0.05, ACROSS_M) + 1.1e-4
    x, y = np.repeat(xs, len(ys)), np.tile(ys, len(xs))
    o = np.column_stack([x, y, np.full(len(x), 0.5)])
    t_hit = model.cast_rays(o, np.tile([0.0, 0.0, -1.0], (len(x), 1)))[0]
    p = o + t_hit[:, None] * [0.0, 0.0, -1.0]
    p[:, 2] += rng.normal(0.0, 6e-5, len(x))
    p -= np.array([*shift_m, 0.0])
    cp, nrm = model.closest(p)[:2]
    dev = np.einsum("ij,ij->i", p - cp, nrm)
    n = len(p)
    t = np.repeat(np.arange(len(xs)), len(ys)) * 0.04  # 4 s over the 100 mm
    pts = PlacedPoints(p, cp, nrm, t, dev, np.ones(n), np.full(n, 0.6), np.full(n, 1e-3))
    return pts, np.abs(x) < 0.03


def _edge_distance(p_T, bolt: bool) -> np.ndarray:
    """Distance [m] along the plate from each true point to the nearest edge of the strip (and the bolt)."""
    x, y = np.abs(p_T[:, 0]), np.abs(p_T[:, 1])
    d = np.abs(x - 0.01)
    if bolt:
        inside = 0.008 - np.maximum(x, y)
        outside = np.hypot(np.maximum(x - 0.008, 0.0), np.maximum(y - 0.008, 0.0))
        d = np.minimum(d, np.where(inside > 0, inside, outside))
    return d


def _run(model, pts, near):
    n = pts.n
    return register_near_features(model, pts, np.ones(n, bool), np.zeros(n, np.int64), near, window_s=10.0)


@pytest.mark.parametrize("shift_mm", [(3.0, -2.0), (-4.0, 5.0)])
def test_bolt_and_strip_recover_a_known_shift(shift_mm):
    model = _model(strip=True, bolt=True)
    s = np.array(shift_mm) * 1e-3
    pts, near = _points(model, s)
    out, reg, win = _run(model, pts, near)
    assert len(win) == 1 and win[0].observed == 2
    got = np.array(win[0].applied_T_mm[:2]) * 1e-3
    # an edge across the track is sampled by profiles 1 mm apart: to half of that along x, 0.2 mm across
    assert abs(got[0] - s[0]) < 5e-4 and abs(got[1] - s[1]) < 2e-4, (got, s)
    # placed: every point farther than 2 mm from an edge (the pixels by an edge keep the sub-pixel error)
    far = _edge_distance(pts.pts_T + np.r_[s, 0.0], bolt=True) > 2e-3
    assert reg[far].mean() > 0.999 and reg.mean() > 0.9
    # the points are back on the model: their deviation is the noise, near the features too
    moved = out.pts_T - pts.pts_T
    assert np.allclose(moved[:, :2], got, atol=1e-6) and np.allclose(moved[:, 2], 0.0)
    assert np.sqrt(np.mean(out.dev[near] ** 2)) < 3e-4 < np.sqrt(np.mean(pts.dev[near] ** 2))


def test_a_straight_strip_corrects_only_across_it():
    """The strip's walls run along y: a shift along y is unobservable and stays the navigator's (0)."""
    model = _model(strip=True, bolt=False)
    s = np.array([3e-3, -3e-3])
    pts, near = _points(model, s)
    out, reg, win = _run(model, pts, near)
    assert win[0].observed == 1
    got = np.array(win[0].applied_T_mm) * 1e-3
    assert abs(got[0] - s[0]) < 5e-4 and abs(got[1]) < 1e-9 and abs(got[2]) < 1e-9
    # placed: along the strip nothing changes, so its points may be tested near it (2 mm from its edges)
    assert reg[_edge_distance(pts.pts_T + np.r_[s, 0.0], bolt=False) > 2e-3].mean() > 0.999


def test_a_plate_without_features_is_not_moved():
    """Nothing to register to: no window is fitted, no point moved or placed."""
    model = _model(strip=False, bolt=False)
    pts, near = _points(model, np.array([3e-3, 3e-3]))
    out, reg, win = _run(model, pts, near)
    assert np.array_equal(out.pts_T, pts.pts_T) and np.array_equal(out.dev, pts.dev)
    assert all(w.observed == 0 for w in win)
