"""The surface map: per cell, count, mean and spread of the deviation along the model normal, incidence,
range and density; coverage; the uncovered patches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evnav.inspection.cells import CellGrid, components, neighbours_26, pack, voxel_keys
from evnav.inspection.placement import PlacedPoints


@dataclass(frozen=True)
class CellMap:
    """Per cell of a :class:`CellGrid` (NaN where no point): ``count`` all points, ``good`` those within
    incidence and range, ``mean_dev``/``std_dev`` [m] of the good points, ``incidence_deg`` [deg] and
    ``range_m`` [m] means, ``density_per_mm2`` good points per mm², ``covered`` (bool)."""

    count: np.ndarray
    good: np.ndarray
    mean_dev: np.ndarray
    std_dev: np.ndarray
    incidence_deg: np.ndarray
    range_m: np.ndarray
    density_per_mm2: np.ndarray
    covered: np.ndarray


@dataclass(frozen=True)
class Gap:
    """An uncovered patch: centre in T [m] (area-weighted, snapped to its nearest cell centre), area [m²]."""

    centre_T: np.ndarray
    area_m2: float
    cells: np.ndarray


def good_points(pts: PlacedPoints, max_incidence_deg: float, range_m: tuple[float, float]) -> np.ndarray:
    """Points at incidence <= ``max_incidence_deg`` within the calibrated ``range_m`` (lo, hi) [m]."""
    return (pts.cos_inc >= np.cos(np.radians(max_incidence_deg))) & (pts.range >= range_m[0]) & (pts.range <= range_m[1])


_CHUNK = 1 << 18  # points a pass: the keys' (N, 3) temporaries stay small (13.5 M points on a survey)


def point_cells(grid: CellGrid, pts: PlacedPoints) -> np.ndarray:
    """Cell index of each point (its closest model point's voxel), -1 outside the region."""
    out = np.empty(pts.n, np.int64)
    for a in range(0, pts.n, _CHUNK):
        out[a:a + _CHUNK] = grid.index(pack(voxel_keys(pts.cp_T[a:a + _CHUNK], grid.size_m)))
    return out


def dev_stats(grid: CellGrid, pts: PlacedPoints, idx: np.ndarray, good: np.ndarray):
    """Per cell the count of the points ``good`` in it, their mean deviation and its spread [m] (NaN where
    none): the detector's cell statistics (:func:`cell_map` without incidence, range and coverage); also
    the points' mask (``good`` and in the region), their cells and a free buffer of one float each."""
    m = grid.n
    g = (idx >= 0) & good
    ig = idx[g]
    n = np.bincount(ig, minlength=m).astype(float)
    buf = pts.dev[g]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(ig, buf, m) / n
        for a in range(0, len(buf), _CHUNK):  # (dev - mean)^2 in place: no temporaries over every point
            part = buf[a:a + _CHUNK]
            part -= mean[ig[a:a + _CHUNK]]
            np.square(part, out=part)
        var = np.bincount(ig, buf, m) / np.maximum(n - 1, 1)
    return n, mean, np.sqrt(var), g, ig, buf


def cell_map(grid: CellGrid, pts: PlacedPoints, idx: np.ndarray, good: np.ndarray, min_density_per_mm2: float) -> CellMap:
    m = grid.n
    count = np.bincount(idx[idx >= 0], minlength=m).astype(float)
    n, mean, std, g, ig, buf = dev_stats(grid, pts, idx, good)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.compress(g, pts.cos_inc, out=buf)
        for a in range(0, len(buf), _CHUNK):  # the incidence [deg] in place
            part = buf[a:a + _CHUNK]
            np.degrees(np.arccos(np.clip(part, -1, 1, out=part), out=part), out=part)
        inc = np.bincount(ig, buf, m) / n
        rng = np.bincount(ig, np.compress(g, pts.range, out=buf), m) / n
    density = n / (grid.area_m2 * 1e6)
    return CellMap(count, n, mean, std, inc, rng, density, density >= min_density_per_mm2)


def gaps(grid: CellGrid, covered: np.ndarray, min_area_m2: float) -> list[Gap]:
    """Connected patches of uncovered cells (touching voxels) of at least ``min_area_m2``, largest first."""
    members = np.flatnonzero(~covered)
    if members.size == 0:
        return []
    rows, cols = neighbours_26(grid.ijk, grid.key, members)
    out = []
    for comp in components(grid.n, members, rows, cols):
        a = float(grid.area_m2[comp].sum())
        if a >= min_area_m2:
            c = (grid.area_m2[comp, None] * grid.centre_T[comp]).sum(axis=0) / a
            c = grid.centre_T[comp[np.argmin(np.linalg.norm(grid.centre_T[comp] - c, axis=1))]]
            out.append(Gap(c.copy(), a, comp))
    out.sort(key=lambda g: -g.area_m2)
    return out
