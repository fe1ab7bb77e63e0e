"""Per-strip detection (product.find_damage) and the feature mask over every face (product.context_features).

Synthetic placed points on a flat plate, no laser simulation: profiles across y, 1 mm apart along x, each
strip moved along the normal by its own pose error, point noise along the normal, and craters of the closed
form of evnav.sim.defects (3-3.5 mm wide, 0.5-0.6 mm deep). The expected values come from the applied
errors and the craters' formula, not from the product.
"""

from __future__ import annotations

import numpy as np
import pytest

from evnav.geometry.loading import subdivide
from evnav.geometry.shape import ShapeModel
from evnav.inspection.placement import PlacedPoints
from evnav.inspection.product import InspectionParams, Region, build_product
from evnav.sim.defects import crater_height

NOISE_M = 6e-5  # the rig's point noise along the normal
ACROSS_M, ALONG_M = 2.5e-4, 1e-3  # point pitch across the stripe (stride 2) and profile spacing
HALF_SWATH_M = 0.045
CRATER = (0.0, 0.01, 3e-3, 5e-4)  # x, y, diameter, depth [m]
REGION = Region((-0.2, -0.08, -0.01), (0.2, 0.08, 0.01), (0.0, 0.0, 1.0), 30.0)


def _plate(half: float = 0.3) -> ShapeModel:
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0.0]])
    return subdivide(ShapeModel(v, [[0, 1, 2], [0, 2, 3]], name="plate"), 0.05)


def _surface(x, y, craters=(CRATER,)):
    return sum(crater_height(np.hypot(x - cx, y - cy), D, d, 0.2 * d) for cx, cy, D, d in craters)


def _flight(offset_m: float, roll_rad: float, seed: int = 5, x0=-0.15, x1=0.15, y0=0.0, t0=0.0, step_m=0.0,
            craters=(CRATER,)):
    """Profiles across y (centred on ``y0``) every mm of x from ``t0`` [s]; each moved by its own offset and roll
    (``N(0, offset_m)``, ``N(0, roll_rad)``) and all by ``step_m`` (a strip's own offset). Returns the points,
    the applied error per point [m], the truth."""
    rng = np.random.default_rng(seed)
    xs = np.arange(x0, x1, ALONG_M)
    ys = np.arange(y0 - HALF_SWATH_M, y0 + HALF_SWATH_M, ACROSS_M)
    x, y = np.repeat(xs, len(ys)), np.tile(ys, len(xs))
    k = np.repeat(np.arange(len(xs)), len(ys))
    a, b = rng.normal(0.0, offset_m, len(xs)), rng.normal(0.0, roll_rad, len(xs))
    applied = a[k] + b[k] * (y - y0) + step_m
    true = _surface(x, y, craters)
    z = true + applied + rng.normal(0.0, NOISE_M, len(x))
    p = np.column_stack([x, y, z])
    n = len(p)
    cp = np.column_stack([x, y, np.zeros(n)])
    nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    t = t0 + k / 30.0
    return PlacedPoints(p, cp, nrm, t, z, np.ones(n), np.full(n, 0.6), np.full(n, 1e-3)), applied, true


def _cat(parts):
    return PlacedPoints(*[np.concatenate([getattr(q, k) for q in parts]) for k in PlacedPoints.__dataclass_fields__])


SECOND = (0.05, 0.04, 3.5e-3, 6e-4)  # a crater in the two strips' overlap


def _found(res, crater) -> bool:
    cx, cy, _, depth = crater
    return any(np.hypot(d.x_T_m - cx, d.y_T_m - cy) < 1.5e-3 and d.depth_mm == pytest.approx(depth * 1e3, abs=0.15)
               for d in res.detections)


@pytest.mark.parametrize("per_strip", [False, True])
def test_each_strip_against_its_own_reference(per_strip):
    """Two strips 70 mm apart (20 mm overlap), strip 1 0.4 mm off along the normal and not registered; one
    crater in strip 0 alone (y 10 mm), one in the overlap (y 40 mm). Tested strip by strip both are found,
    once each, where they are and as deep (to 0.15 mm), and nothing else deeper than the noise's clusters
    (0.2 mm); against one shared reference the step is the largest 'defect' and the craters are lost."""
    both = (CRATER, SECOND)
    pts = _cat([_flight(0.0, 0.0, seed=1, y0=0.0, t0=0.0, craters=both, x0=-0.25, x1=0.25)[0],
                _flight(0.0, 0.0, seed=2, y0=0.07, t0=20.0, step_m=4e-4, craters=both, x0=-0.25, x1=0.25)[0]])
    p = InspectionParams(detect_per_strip=per_strip, register_strips=False, step_clear_m=0.0)
    res = build_product(_plate(), p, REGION, pts, 2, 0, [0.0, 20.0])
    if not per_strip:
        assert not (_found(res, CRATER) and _found(res, SECOND))
        assert max(abs(d.depth_mm) for d in res.detections) > 1.0  # the 0.4 mm step read as a defect
        return
    assert _found(res, CRATER) and _found(res, SECOND)
    near = [d for d in res.detections if min(np.hypot(d.x_T_m - c[0], d.y_T_m - c[1]) for c in both) < 5e-3]
    assert len(near) == 2  # the overlap's crater once, not once per strip
    assert all(abs(d.depth_mm) < 0.2 for d in res.detections if d not in near)
