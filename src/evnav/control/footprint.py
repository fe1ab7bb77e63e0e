"""What the line laser sees from a planned pose, for planning: the swath, the lit points, the
predicted coverage of a region (docs/survey.md).

The planner gets the sensor as plain data (:class:`LaserFootprint`, built from
:class:`evnav.sensors.laser.LaserRig` by :func:`evnav.control.factory.laser_footprint`), so control
keeps to its layer. A fan ray counts as a point where it hits a face that faces the laser and the
camera, the lens centre sees the hit, the hit lies in the calibrated range (distance from the laser
end A along z_S) and its incidence (angle between the ray and the face normal) is at most
``MAX_INCIDENCE_DEG``; these are the geometric sensor's rules (:func:`evnav.sensors.laser.simulate_profiles`)
and the inspection product's coverage rule.

Coverage: the region is the region faces clipped to the region box, sampled finely and binned in
cubic cells of ``cell_m`` (:func:`region_cells`); a point counts in the cell of the region sample
nearest to it, and a cell is covered when at least ``min_points`` points count in it
(:func:`covered_share`). Both take plain arrays, so the flown points (the
inspection product's) and the predicted ones are counted by the same rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from evnav.geometry.region import exterior
from evnav.geometry.shape import ShapeModel

MAX_INCIDENCE_DEG = 60.0


@dataclass(frozen=True)
class LaserFootprint:
    """The line laser as the planner needs it: unit fan directions ``fan_dirs_S`` (M, 3) from the
    laser end A (S's origin), the lens centre ``camera_S`` (3,) [m], the mounting ``T_BS`` (4x4) and
    the calibrated range ``range_m`` = (min, max) [m] of distances from A along z_S."""

    fan_dirs_S: np.ndarray
    camera_S: np.ndarray
    T_BS: np.ndarray
    range_m: tuple[float, float]

    @property
    def half_angle_rad(self) -> float:
        """Half-angle of the fan about z_S [rad] (±4.66° for the paper's rig)."""
        d = self.fan_dirs_S
        return float(np.max(np.arctan2(np.abs(d[:, 1]), d[:, 2])))

    def swath_m(self, standoff_m: float) -> float:
        """Width of the stripe on a surface square to z_S at ``standoff_m`` [m] from A [m]:
        ``2 r tan(half-angle)`` (98 mm at 0.6 m for the paper's rig)."""
        return 2.0 * float(standoff_m) * math.tan(self.half_angle_rad)

    def stripe_offset_B(self, standoff_m: float) -> np.ndarray:
        """Where the stripe's centre falls in B [m] on a surface ``standoff_m`` below the body along
        z_B (the laser end sits off the body centre)."""
        R, t = self.T_BS[:3, :3], self.T_BS[:3, 3]
        z = R[:, 2]
        lam = (standoff_m - t[2]) / z[2]
        return t + lam * z


def sensor_poses(footprint: LaserFootprint, p_T: np.ndarray, C_TB: np.ndarray) -> np.ndarray:
    """``T_TS`` (K, 4, 4) of the sensor for body positions ``p_T`` (K, 3) [m] and attitudes ``C_TB``."""
    T = np.zeros((len(p_T), 4, 4))
    T[:, :3, :3] = C_TB
    T[:, :3, 3] = p_T
    T[:, 3, 3] = 1.0
    return T @ footprint.T_BS


def lit_points(model: ShapeModel, footprint: LaserFootprint, T_TS: np.ndarray, ray_step: int = 1):
    """Points the sensor measures from the poses ``T_TS`` (K, 4, 4), every ``ray_step``-th fan ray:
    ``(pose index (P,), points_T (P, 3) [m], face ids (P,))`` (rules in the module docstring)."""
    dirs_S = footprint.fan_dirs_S[::ray_step]
    m = len(dirs_S)
    R, p = T_TS[:, :3, :3], T_TS[:, :3, 3]
    dirs_T = (dirs_S @ R.transpose(0, 2, 1)).reshape(-1, 3)
    t, n, tri = model.cast_rays(np.repeat(p, m, axis=0), dirs_T)
    idx = np.flatnonzero(np.isfinite(t) & (t > 0))
    k = idx // m
    d, n = dirs_T[idx], n[idx]
    pts = p[k] + t[idx, None] * d
    cam = np.einsum("kij,j->ki", R, footprint.camera_S)[k] + p[k]
    z_S = t[idx] * dirs_S[idx - k * m, 2]
    cos_i = -(n * d).sum(axis=1)
    ok = ((cos_i >= math.cos(math.radians(MAX_INCIDENCE_DEG))) & ((n * (cam - pts)).sum(axis=1) > 0)
          & (z_S >= footprint.range_m[0]) & (z_S <= footprint.range_m[1]))
    idx, k, pts, cam = idx[ok], k[ok], pts[ok], cam[ok]
    if len(idx):
        vis = model.visible(cam, pts)
        idx, k, pts = idx[vis], k[vis], pts[vis]
    return k, pts, tri[idx]


def region_samples(model: ShapeModel, faces: np.ndarray, box_min_T, box_max_T, step_m: float):
    """The region (its faces clipped to the box) sampled on a square lattice of ``step_m`` [m] in each
    face's plane: ``(points_T (P, 3) [m], area of each (P,) [m²], face id of each (P,))``.

    Each face is clipped to the box (Sutherland–Hodgman against its six planes), the clipped polygon
    fanned into triangles, and every sample carries its share of its triangle's area."""
    lo, hi = np.asarray(box_min_T, float), np.asarray(box_max_T, float)
    pts, w, ids = [], [], []
    faces = np.asarray(faces, dtype=np.int64)
    for f, v in zip(faces, model.vertices_T[model.faces[faces]]):
        poly = _clip(list(v), lo, hi)
        for k in range(1, len(poly) - 1):
            q, area = _sample_triangle(poly[0], poly[k], poly[k + 1], step_m)
            if area > 0.0:
                pts.append(q)
                w.append(np.full(len(q), area / len(q)))
                ids.append(np.full(len(q), f))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    return np.vstack(pts), np.concatenate(w), np.concatenate(ids)


@dataclass
class RegionCells:
    """The region in cells of ``cell_m`` [m]: sorted cell codes ``codes`` (C,) (:func:`cell_codes`),
    the region's area in each ``area_m2`` (C,) [m²], and the region samples (a KD-tree) with the cell
    each belongs to, so that a measured point counts in the cell of the surface nearest to it (a
    point a hair below a cell boundary is not lost to the cell beyond)."""

    codes: np.ndarray
    area_m2: np.ndarray
    cell_m: float
    tree: cKDTree
    sample_cell: np.ndarray

    def cell_of(self, points_T: np.ndarray) -> np.ndarray:
        """Index of each point's cell (-1: farther than a cell from the region's surface)."""
        if not len(self.codes) or not len(points_T):
            return np.full(len(points_T), -1)
        d, i = self.tree.query(points_T, distance_upper_bound=self.cell_m)
        out = np.full(len(points_T), -1)
        ok = np.isfinite(d)
        out[ok] = self.sample_cell[i[ok]]
        return out


def region_cells(model: ShapeModel, faces: np.ndarray, box_min_T, box_max_T, cell_m: float) -> RegionCells:
    """The region's :class:`RegionCells` from the :func:`~evnav.geometry.region.exterior` samples of :func:`region_samples`
    at ``cell_m / 3``."""
    pts, w, fid = region_samples(model, faces, box_min_T, box_max_T, cell_m / 3.0)
    outside = exterior(model, pts, model.face_normals_T[fid])
    pts, w = pts[outside], w[outside]
    if not len(pts):
        return RegionCells(np.zeros(0, np.int64), np.zeros(0), cell_m, cKDTree(np.zeros((1, 3))), np.zeros(1, int))
    keys, inv = np.unique(cell_codes(pts, cell_m), return_inverse=True)
    return RegionCells(keys, np.bincount(inv.ravel(), weights=w, minlength=len(keys)), cell_m, cKDTree(pts),
                       inv.ravel())


def cell_codes(points_T, cell_m: float) -> np.ndarray:
    """One int64 per point naming its cubic cell of ``cell_m`` [m]: 21 bits per axis (±5 km at 5 mm)."""
    k = np.floor(np.asarray(points_T, float) / cell_m).astype(np.int64) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def cell_centres(codes: np.ndarray, cell_m: float) -> np.ndarray:
    """Centres [m] (C, 3) of the cells named by :func:`cell_codes`."""
    mask = (1 << 21) - 1
    k = np.column_stack([codes >> 42, (codes >> 21) & mask, codes & mask]) - (1 << 20)
    return (k + 0.5) * cell_m


def _clip(poly: list, lo: np.ndarray, hi: np.ndarray) -> list:
    """The convex polygon ``poly`` (list of 3-vectors) clipped to the box ``lo``-``hi``."""
    for axis in range(3):
        for bound, sign in ((lo[axis], 1.0), (hi[axis], -1.0)):
            out = []
            for i, a in enumerate(poly):
                b = poly[(i + 1) % len(poly)]
                da, db = sign * (a[axis] - bound), sign * (b[axis] - bound)
                if da >= 0.0:
                    out.append(a)
                if (da >= 0.0) != (db >= 0.0):
                    out.append(a + (da / (da - db)) * (b - a))
            poly = out
            if len(poly) < 3:
                return []
    return poly


def _sample_triangle(a, b, c, step_m: float):
    """Points of a square lattice of spacing ``step_m`` in the plane of ``abc`` that fall inside it
    (its centroid if none does), and its area [m²]."""
    e1 = b - a
    L = float(np.linalg.norm(e1))
    nrm = np.cross(e1, c - a)
    area = 0.5 * float(np.linalg.norm(nrm))
    if area <= 0.0:
        return np.zeros((0, 3)), 0.0
    e1 = e1 / L
    e2 = np.cross(nrm / (2.0 * area), e1)
    cx, cy = float((c - a) @ e1), float((c - a) @ e2)  # b at (L, 0), c at (cx, cy), cy > 0
    xs = np.arange(min(0.0, cx) + 0.5 * step_m, max(L, cx), step_m)
    ys = np.arange(0.5 * step_m, cy, step_m)
    x, y = (g.ravel() for g in np.meshgrid(xs, ys, indexing="ij"))
    v = y / cy  # barycentric weights of c and b
    u = (x - v * cx) / L
    inside = (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0)
    if not inside.any():
        return ((a + b + c) / 3.0)[None], area
    return a + x[inside, None] * e1 + y[inside, None] * e2, area


def covered_share(points_T, weight, cells: RegionCells, min_points: float) -> tuple[float, np.ndarray]:
    """Share of the region's area in covered cells, and the point count of each cell ``(C,)``: points
    ``points_T`` (P, 3) [m] already filtered by the rules above, each counting ``weight`` points (a
    number or (P,)), each in the cell of the region surface nearest to it (within a cell)."""
    pts = np.asarray(points_T, float).reshape(-1, 3)
    wt = np.broadcast_to(np.asarray(weight, float), (len(pts),))
    k = cells.cell_of(pts)
    counts = np.bincount(k[k >= 0], weights=wt[k >= 0], minlength=len(cells.codes))
    covered = counts >= min_points
    return float(cells.area_m2[covered].sum() / cells.area_m2.sum()), counts


@dataclass
class CoveragePrediction:
    """Predicted coverage: ``share`` of the region's area covered, the points per cell (``counts``,
    over ``cells``), the points hit (``points_T``, a sample: each stands for
    ``weight`` profiles' points) and the sensor poses ray-cast."""

    share: float
    counts: np.ndarray
    cells: RegionCells
    points_T: np.ndarray
    weight: float
    poses: int
    min_points: float


def reference_poses(path, t: np.ndarray, step_s: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """The reference positions (K, 3) [m] and attitudes (K, 3, 3) of ``path`` at the times ``t`` [s]:
    ``reference`` every ``step_s`` [s], linear in between (the attitude's nearest rotation, by SVD:
    at the 0.05 rad/s slew limit the chord errs by θ²/8 = 1e-4 rad over 0.2 s)."""
    knots = np.append(np.arange(0.0, path.duration_s, step_s), path.duration_s)
    ref = [path.reference(x) for x in knots]
    P = np.array([r[0] for r in ref])
    C = np.array([r[2] for r in ref])
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    f = np.clip((t - knots[k]) / np.maximum(knots[k + 1] - knots[k], 1e-12), 0.0, 1.0)
    p = P[k] + f[:, None] * (P[k + 1] - P[k])
    M = C[k] + f[:, None, None] * (C[k + 1] - C[k])
    U, _, Vt = np.linalg.svd(M)
    return p, U @ Vt


def predict_coverage(model: ShapeModel, path, footprint: LaserFootprint, cells: RegionCells, *,
                     min_points: float, laser_rate_hz: float, ray_step: int = 8,
                     batch: int = 300, t_from_s: float = 0.0) -> CoveragePrediction:
    """Ray-cast the fan from the planned sensor poses of ``path`` (``reference(t)``, ``duration_s``)
    at the laser's rate ``laser_rate_hz`` [Hz], every ``ray_step``-th ray; each hit stands for
    ``ray_step`` measured points; :func:`covered_share` counts them in the region's cells. Profiles
    fall where they will be flown (1 mm apart at 3 cm/s); the rays are thinned across track (every
    8th: 1 mm apart at 0.6 m, a fifth of a 5 mm cell), so a cell's count is its flown count to
    within a ray's share. ``t_from_s`` [s]: only the profiles after this time (the rest of a path whose
    start was predicted before, :func:`add_coverage`)."""
    if not (isinstance(ray_step, int) and ray_step >= 1):
        raise ValueError(f"ray_step must be an integer >= 1, got {ray_step!r}")
    t = np.arange(0.0, path.duration_s + 1e-9, 1.0 / laser_rate_hz)
    t = t[t > t_from_s + 1e-9] if t_from_s > 0.0 else t
    p_T, C_TB = reference_poses(path, t)
    pts = []
    for i in range(0, len(t), batch):
        T = sensor_poses(footprint, p_T[i:i + batch], C_TB[i:i + batch])
        pts.append(lit_points(model, footprint, T, ray_step)[1])
    pts = np.vstack(pts) if pts else np.zeros((0, 3))
    weight = float(ray_step)
    share, counts = covered_share(pts, weight, cells, min_points)
    return CoveragePrediction(share, counts, cells, pts, weight, len(t), min_points)


def add_coverage(a: CoveragePrediction, b: CoveragePrediction) -> CoveragePrediction:
    """The prediction of flying the profiles of both ``a`` and ``b`` (same cells, weight and rule)."""
    counts = a.counts + b.counts
    covered = counts >= a.min_points
    return CoveragePrediction(float(a.cells.area_m2[covered].sum() / a.cells.area_m2.sum()), counts, a.cells,
                              np.vstack([a.points_T, b.points_T]), a.weight, a.poses + b.poses, a.min_points)
