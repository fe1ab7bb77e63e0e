"""The decision threshold on the reported depth (docs/inspection.md sec. 5 step 7, product.decide).

A constructed plate: a shallow dip (0.15 mm, 12 mm wide, what two swaths' edges leave, docs/results.md sec.
15.10) and a 3.5 mm x 0.6 mm crater, both found with the threshold off; with 0.3 mm the dip is dropped and the
crater kept. The expectations come from the surfaces as constructed (0.15 < 0.3 < 0.6 mm, the measured depth
within 0.15 mm of the true one), not from the product.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from evnav.config import InspectionConfig
from evnav.inspection.detect import Detection
from evnav.inspection.factory import inspection_params
from evnav.inspection.product import InspectionParams, Region, build_product, decide
from evnav.sim.defects import crater_height
from test_inspection_falarm import NOISE_M, _placed, _profiles
from test_inspection_strips import _plate

CRATER = (-0.04, 0.0, 3.5e-3, 6e-4)  # x, y, diameter, depth [m]
DIP = (0.04, 0.0, 0.012, 1.5e-4)  # x, y, width, depth [m]: a cosine bowl


def _det(depth_mm: float) -> Detection:
    return Detection(0.0, 0.0, 0.0, 5.0, depth_mm, 1.0, 100, 10)


def test_decide_keeps_holes_and_what_is_deep_or_high_enough():
    """Kept: |depth| at or above the threshold, dips and bumps alike, and a NaN depth (a hole); dropped: the
    rest, in order; a threshold of 0 keeps everything."""
    found = [_det(0.29), _det(0.305), _det(-0.2), _det(-0.31), _det(math.nan), _det(2.0)]
    kept, below = decide(found, 3e-4)
    assert [d.depth_mm for d in below] == [0.29, -0.2]
    k = [d.depth_mm for d in kept]
    assert len(k) == 4 and k[:2] == [0.305, -0.31] and math.isnan(k[2]) and k[3] == 2.0
    assert decide(found, 0.0) == (found, [])


def test_the_config_maps_to_the_params():
    """``inspection.report_depth_min_mm`` [mm] reaches the product in m; the library's default is the config's."""
    p = inspection_params(InspectionConfig(report_depth_min_mm=0.25), (0.431, 0.879))
    assert p.report_depth_min_m == pytest.approx(2.5e-4)
    assert inspection_params(InspectionConfig(), (0.431, 0.879)).report_depth_min_m == \
        InspectionParams().report_depth_min_m


@pytest.mark.parametrize("threshold_m", [0.0, 3e-4])
def test_a_shallow_dip_is_not_reported_and_a_crater_is(threshold_m):
    x, y, t, rng = _profiles(-0.1, 0.1, -0.045, 0.045, seed=8)
    cx, cy, D, depth = CRATER
    z = crater_height(np.hypot(x - cx, y - cy), D, depth, 0.2 * depth)
    dx, dy, W, dd = DIP
    r = np.hypot(x - dx, y - dy)
    z = z - dd * np.where(r < 0.5 * W, 0.5 * (1.0 + np.cos(2.0 * np.pi * r / W)), 0.0)
    z = z + rng.normal(0.0, NOISE_M, len(x))
    n = len(x)
    pts = _placed(np.column_stack([x, y, np.zeros(n)]), np.tile([0.0, 0.0, 1.0], (n, 1)), np.column_stack([x, y, z]), t)
    region = Region((-0.1, -0.045, -0.01), (0.1, 0.045, 0.01), (0.0, 0.0, 1.0), 30.0)
    p = InspectionParams(register_strips=False, step_clear_m=0.0, report_depth_min_m=threshold_m)
    res = build_product(_plate(), p, region, pts, 200, 0)

    def at(c, reach_m):
        return [d for d in res.detections if np.hypot(d.x_T_m - c[0], d.y_T_m - c[1]) < reach_m]

    crater = at(CRATER, 1.5e-3)
    assert len(crater) == 1 and crater[0].depth_mm == pytest.approx(depth * 1e3, abs=0.15)
    dip = at(DIP, 3e-3)
    if threshold_m:
        assert not dip and res.summary["below_decision_n"] >= 1
    else:  # found, as shallow as it is
        assert len(dip) == 1 and dip[0].depth_mm == pytest.approx(dd * 1e3, abs=0.1)
        assert "below_decision_n" not in res.summary
