"""The false-alarm rules of docs/inspection.md sec. 5 steps 2 and 6: the neighbourhood plane's leverage
(detect.plane_reference) and the bumps the model's relief explains (inspection/relief.py).

Synthetic placed points, no laser simulation. Expected values come from an explicit least-squares fit,
the half disc's closed form, and the applied pose error and surface (a 3 mm seam strip moved 30 mm along
the surface), not from the product.
"""

from __future__ import annotations

import numpy as np
import pytest

from evnav.geometry.shape import ShapeModel
from evnav.inspection.cells import cell_grid
from evnav.inspection.detect import plane_reference
from evnav.inspection.placement import PlacedPoints
from evnav.inspection.product import InspectionParams, Region, build_product
from evnav.sim.defects import crater_height
from test_inspection_strips import _plate, _stepped_plate

NOISE_M = 6e-5  # the rig's point noise along the normal


def test_leverage_is_the_fits_standard_error_ratio():
    """Cells of a plate cut at y = 0 (the region's edge): the leverage ``sqrt(S0 (A^-1)_00)`` equals that of
    an explicit least-squares fit of [1, dx, dy] over the same neighbours (1e-9), is 1 where they surround the
    cell symmetrically and, at the edge, tends to the half disc's closed form ``1 / sqrt(1 - (4/(3 pi))^2 4)``."""
    model = _plate()
    r = 0.03
    grid = cell_grid(model, np.arange(len(model.faces)), 0.005, box_T=(np.array([-0.1, 0.0, -0.01]),
                                                                      np.array([0.1, 0.1, 0.01])))
    mean = np.zeros(grid.n)
    w = np.ones(grid.n)
    _, _, _, lev = plane_reference(grid, mean, w, r, leverage=True)
    c = grid.centre_T
    for i in (int(np.argmin(np.hypot(c[:, 0], c[:, 1] - 0.05))), int(np.argmin(np.hypot(c[:, 0], c[:, 1])))):
        d = c - c[i]
        nb = np.linalg.norm(d, axis=1) <= r
        X = np.column_stack([np.ones(nb.sum()), d[nb, 0], d[nb, 1]])
        expected = np.sqrt(nb.sum() * np.linalg.inv(X.T @ X)[0, 0])
        assert lev[i] == pytest.approx(expected, abs=1e-9)
    inner = np.argmin(np.hypot(c[:, 0], c[:, 1] - 0.05))
    assert lev[inner] == pytest.approx(1.0, abs=1e-3)  # a full disc about the cell (its lattice nearly symmetric)
    edge = np.argmin(np.hypot(c[:, 0], c[:, 1]))
    half_disc = 1.0 / np.sqrt(1.0 - 4.0 * (4.0 / (3.0 * np.pi)) ** 2)  # 1.89
    assert lev[edge] == pytest.approx(half_disc, rel=0.15)  # the cell's centre lies 2.5 mm inside the cut


def _profiles(x0, x1, y0, y1, seed):
    """A grid of points (0.25 mm across, 1 mm along x) and its times (30 profiles a second along x)."""
    rng = np.random.default_rng(seed)
    xs = np.arange(x0, x1, 1e-3)
    ys = np.arange(y0, y1, 2.5e-4)
    x, y = np.repeat(xs, len(ys)), np.tile(ys, len(xs))
    t = (np.repeat(np.arange(len(xs)), len(ys))) / 30.0
    return x, y, t, rng


def _placed(cp, nrm, p, t) -> PlacedPoints:
    n = len(p)
    dev = np.einsum("ij,ij->i", p - cp, nrm)
    return PlacedPoints(p, cp, nrm, t, dev, np.ones(n), np.full(n, 0.6), np.full(n, 1e-3))


CRATER = (-0.04, 0.0, 3.5e-3, 6e-4)  # x, y, diameter, depth [m]


@pytest.mark.parametrize("leverage", [False, True])
def test_a_one_sided_neighbourhood_at_a_strip_end(leverage):
    """A strip runs out at the region's end (x = 0.1 m) while its pose drifts along the normal (0.3 mm over
    its last 40 mm, quadratic: a turn's onset). The plane there is fitted on cells behind the end only and
    reads the drift's curvature as a dip or bump; weighted by its leverage (1.9 at the end) it does not. A
    3.5 mm x 0.6 mm crater mid-strip is found either way, where it is and as deep (0.15 mm)."""
    x, y, t, rng = _profiles(-0.1, 0.1, -0.045, 0.045, seed=4)
    drift = 3e-4 * np.clip((x - 0.06) / 0.04, 0.0, None) ** 2
    cx, cy, D, depth = CRATER
    z = crater_height(np.hypot(x - cx, y - cy), D, depth, 0.2 * depth) + drift + rng.normal(0.0, NOISE_M, len(x))
    n = len(x)
    pts = _placed(np.column_stack([x, y, np.zeros(n)]), np.tile([0.0, 0.0, 1.0], (n, 1)), np.column_stack([x, y, z]), t)
    region = Region((-0.1, -0.045, -0.01), (0.1, 0.045, 0.01), (0.0, 0.0, 1.0), 30.0)
    p = InspectionParams(register_strips=False, step_clear_m=0.0, reference_leverage=leverage)
    res = build_product(_plate(), p, region, pts, 200, 0)
    crater = [d for d in res.detections if np.hypot(d.x_T_m - cx, d.y_T_m - cy) < 1.5e-3]
    assert len(crater) == 1 and crater[0].depth_mm == pytest.approx(depth * 1e3, abs=0.15)
    at_end = [d for d in res.detections if d.x_T_m > 0.05]
    assert bool(at_end) != leverage


@pytest.mark.parametrize("reach_m", [0.0, 0.05])
def test_a_seam_strip_moved_beyond_its_mask_is_no_bump(reach_m):
    """The seam strip's top (3 mm proud) placed 30 mm across it by the pose: beyond the 20 mm feature mask it
    reads as a 3 mm bump on the skin, 80 mm long, that takes a crater 68 mm away as its lip; the model's relief
    within 50 mm explains it and it is dropped before the lip rule, so the crater (a dip) is found. A 1 mm
    protrusion placed 80 mm from the seam is kept either way."""
    z0 = 0.0025  # the skin mid-voxel: the closest points' round-off must not move it across a cell's face
    base = _stepped_plate()
    model = ShapeModel(base.vertices_T + [0.0, 0.0, z0], base.faces, name="stepped")
    x, y, t, rng = _profiles(-0.19, 0.11, -0.04, 0.04, seed=6)
    top = np.abs(x) < 0.01
    crater = (0.075, 0.0, 3.5e-3, 6e-4)
    bump = (-0.12, 0.0, 0.012, 1e-3)  # a spherical cap: its height 1 mm, its width 12 mm
    z = np.where(top, 0.003, 0.0) + crater_height(np.hypot(x - crater[0], y), crater[2], crater[3], 0.2 * crater[3])
    rb = np.hypot(x - bump[0], y) / (0.5 * bump[2])
    z = z + bump[3] * np.clip(1.0 - rb**2, 0.0, None)
    shift = 0.03
    p = np.column_stack([x + shift, y, z0 + z + rng.normal(0.0, NOISE_M, len(x))])
    cp, nrm, _ = model.closest(p)
    pts = _placed(cp, nrm, p, t)
    region = Region((-0.16, -0.04, -0.01), (0.14, 0.04, 0.01), (0.0, 0.0, 1.0), 30.0)
    res = build_product(model, InspectionParams(register_strips=False, relief_reach_m=reach_m), region, pts, 300, 0)
    seam_bumps = [d for d in res.detections if d.depth_mm < -2.0 and 0.01 < d.x_T_m < 0.05]
    assert bool(seam_bumps) == (reach_m == 0.0)
    if reach_m:
        assert res.summary["relief_dropped_n"] >= 1
    found_crater = [d for d in res.detections if np.hypot(d.x_T_m - crater[0] - shift, d.y_T_m) < 2e-3]
    if not reach_m:  # the 80 mm bump took the crater 68 mm from its centre as its lip (detect.merge)
        assert not found_crater
    else:  # its most extreme 1 mm bin: 0.45-0.6 mm at a profile every mm
        assert len(found_crater) == 1 and found_crater[0].depth_mm == pytest.approx(0.6, abs=0.2)
    found_bump = [d for d in res.detections if np.hypot(d.x_T_m - bump[0] - shift, d.y_T_m) < 2e-3]
    assert len(found_bump) == 1 and found_bump[0].depth_mm == pytest.approx(-1.0, abs=0.15)
