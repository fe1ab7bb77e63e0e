"""Bumps the model's own relief explains: a raised feature moved by the pose error is not damage.

A point truly on a feature that stands ``h`` above the skin (a 3 mm seam strip, a 6 mm bolt head on it, a
handrail's foot or bar), placed by a pose that is off along the surface by more than the feature mask
(docs/inspection.md sec. 5 step 4), lands on the skin beside it and reads as a bump of ``h``: on
`survey-patch`'s ten seeds 25 of the 70 false alarms were such bumps 21-38 mm from a feature, 3.0-3.1 mm
high beside the seam strips, 9.1-9.4 mm beside their bolts, 13-47 mm beside the rails, where the pose was
22-41 mm off (docs/results.md sec. 15.10). A bump of height ``h`` with model surface standing at least
``frac h`` above its tangent plane within ``reach_m`` along it is dropped: onboard, the model only. A
protrusion beside a feature of its height cannot be told from the feature itself; a dip (a crater) is
never dropped. Applied to the candidates before the lip rule (:func:`evnav.inspection.detect.merge`): a moved
seam strip reads as a bump up to 100 mm long, and a crater within that of it would be taken as its lip.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel
from evnav.inspection.cells import CellGrid, cell_grid
from evnav.inspection.detect import Detection

MAX_HEIGHT_M = 0.15  # relief higher than this is another part of the model (the far hull), not a feature [m]


def context_cells(model: ShapeModel, grid: CellGrid, pad_m: float) -> CellGrid:
    """The cells of every face of the model within the region's box grown by ``pad_m`` [m] (walls,
    rails and bolts that the region's cone of normals leaves out)."""
    lo, hi = grid.centre_T.min(axis=0) - pad_m, grid.centre_T.max(axis=0) + pad_m
    return cell_grid(model, region_faces(model, lo, hi), grid.size_m, box_T=(lo, hi))


def relief_height(centre_T: np.ndarray, normal_T: np.ndarray, ctx_T: np.ndarray, reach_m: float) -> np.ndarray:
    """Per point ``centre_T`` (N, 3) [m] with unit normal ``normal_T`` (N, 3): the highest model cell
    centre of ``ctx_T`` (M, 3) above its tangent plane within ``reach_m`` [m] along it, up to
    :data:`MAX_HEIGHT_M` [m] (0 where none stands above)."""
    tree = cKDTree(ctx_T)
    out = np.zeros(len(centre_T))
    for i, (c, n) in enumerate(zip(centre_T, normal_T)):
        j = tree.query_ball_point(c, float(np.hypot(reach_m, MAX_HEIGHT_M)))
        if not j:
            continue
        d = ctx_T[j] - c
        h = d @ n
        along = np.linalg.norm(d - h[:, None] * n, axis=1)
        ok = (along <= reach_m) & (h <= MAX_HEIGHT_M)
        out[i] = max(float(h[ok].max()), 0.0) if ok.any() else 0.0
    return out


def drop_relief_bumps(found: list[Detection], grid: CellGrid, ctx: CellGrid, reach_m: float,
                      frac: float) -> tuple[list[Detection], list[Detection]]:
    """``(kept, dropped)``: the bumps (``depth_mm < 0``) of ``found`` with model relief of at least ``frac``
    times their height within ``reach_m`` [m] (:func:`relief_height`; the normal that of the region's
    cell nearest the detection) are dropped."""
    bumps = [k for k, d in enumerate(found) if d.depth_mm < 0]
    if not bumps or grid.n == 0 or ctx.n == 0:
        return list(found), []
    c = np.array([found[k].centre_T for k in bumps])
    n = grid.normal_T[cKDTree(grid.centre_T).query(c)[1]]
    h = relief_height(c, n, ctx.centre_T, reach_m)
    drop = {k for k, hk in zip(bumps, h) if hk >= frac * (-found[k].depth_mm) * 1e-3}
    return [d for k, d in enumerate(found) if k not in drop], [found[k] for k in sorted(drop)]
