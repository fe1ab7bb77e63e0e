"""Damage detection: the deviation relative to its neighbourhood, tested against a level of detection.

1. Reference: at each cell a plane over the cell means within ``radius`` (weighted least squares in the
   cell's tangent plane, value and gradient), so the smooth as-built deviation and what is left of the
   pose error (an offset and a tilt over a few centimetres) drop out. Cells found damaged are left out
   of their neighbours' planes and the fit is repeated.
2. Level of detection, M3C2's (Lague et al. 2013, eq. 1): ``LoD95 = 1.96 sqrt(s1²/n1 + s2²/n2) + reg``.
   Here 1 is the measured bin (its points' spread and count) and 2 the reference, whose variance
   ``s2²/n2`` is the scatter of the cell means about their planes over the map (``sigma_ref``, a robust
   1.4826 MAD: the reference's own error, not reduced by averaging); ``reg`` an extra registration error.
3. Every point's residual (its deviation minus its cell's plane at the point) goes into bins of
   ``bin_m`` (a voxel hash like the cells); bins beyond their LoD95 of one sign that touch form a
   candidate; a candidate is a detection when its mean residual is ``z_min`` times the reference's
   error (the cluster statistic ``z = (|mean| - reg) / sqrt(s²/N + sigma_ref²)``): thousands of bins
   pass a 95 % test by chance, few such clusters do. ``confidence = erf(z / sqrt 2)``.

Why not py4dgeo's M3C2: it compares two point clouds with normals estimated from the points; here the
reference is the shape model, with exact normals and closest points, and the neighbourhood plane, so
M3C2 reduces to the mean along the known normal that this module computes; a second cloud sampled
from the mesh would only add its sampling noise and a C++ dependency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from evnav.inspection.cells import CellGrid, components, neighbours_26, pack, voxel_keys
from evnav.inspection.placement import PlacedPoints

Z95 = 1.96
CREASE_DEG = 10.0  # a cell whose model normals turn by more is an edge or a small feature [deg]


@dataclass(frozen=True)
class Detection:
    """One detected defect: centre in T [m], size [mm] (extent along its longest direction), depth [mm]
    (negative for a protrusion's height), confidence [0, 1], the points and bins it rests on."""

    x_T_m: float
    y_T_m: float
    z_T_m: float
    size_mm: float
    depth_mm: float
    confidence: float
    n_points: int
    n_bins: int

    @property
    def centre_T(self) -> np.ndarray:
        return np.array([self.x_T_m, self.y_T_m, self.z_T_m])


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit axes ``(e1, e2)`` (N, 3) of the planes normal to the unit rows ``n`` (N, 3), ``(e1, e2, n)``
    right-handed."""
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(n, e1)


def _pairs(grid: CellGrid, dst: np.ndarray, src: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(k into dst, j into the grid)`` of the ``src`` cells within ``radius_m`` of each ``dst``."""
    sm = cKDTree(grid.centre_T[dst]).sparse_distance_matrix(cKDTree(grid.centre_T[src]), radius_m,
                                                           output_type="ndarray")
    return sm["i"], src[sm["j"]]


_PAIRS_PER_PASS = 1_000_000  # neighbour pairs summed per pass (~25 MB of pairs)


def _neighbour_sums(grid: CellGrid, dst: np.ndarray, src: np.ndarray, radius_m: float, feat: np.ndarray) -> np.ndarray:
    """Per ``dst`` cell the sum of the rows of ``feat`` (one per ``src`` cell) over the ``src`` cells within
    ``radius_m``: a sparse product of the pairs (COO: no sort). The ``dst`` cells go in slabs (key order) of
    about :data:`_PAIRS_PER_PASS` pairs, each its own tree against one tree of ``src``: a cell's pairs come
    in the ``src`` tree's order whatever the ``dst`` tree (the dual traversal takes a node's lesser side
    first), so the sums are the same to the bit as in one pass, without gigabytes of pairs at once (the
    as-built plane: 63 M pairs on survey-patch, 2-3x the time in one pass)."""
    from scipy.sparse import coo_matrix

    per_disc = np.pi * radius_m**2 / grid.size_m**2
    n_pass = max(1, int(np.ceil(len(dst) * min(per_disc, len(src)) / _PAIRS_PER_PASS)))
    tree = cKDTree(grid.centre_T[src])
    out = np.empty((len(dst), feat.shape[1]))
    for part in np.array_split(np.arange(len(dst)), n_pass):
        sm = cKDTree(grid.centre_T[dst[part]]).sparse_distance_matrix(tree, radius_m, output_type="ndarray")
        ij = (sm["i"].astype(np.int32), sm["j"].astype(np.int32))  # COO's own index type: no check of them
        out[part] = coo_matrix((np.ones(len(sm)), ij), shape=(len(part), len(src))) @ feat
    return out


def median_reference(grid: CellGrid, mean: np.ndarray, weight: np.ndarray, radius_m: float,
                     max_cells: int = 400) -> np.ndarray:
    """Per cell, the median of the cell means of weight > 0 within ``radius_m`` (robust to damage covering
    up to half the disc: the first pass, before the planes), over an even subset of about ``max_cells``
    cells a disc (the median of 400 is as good as of 7000, at a fraction of the cost)."""
    dst = np.flatnonzero(np.isfinite(mean))
    src = np.flatnonzero((weight > 0) & np.isfinite(mean))
    per_disc = np.pi * radius_m**2 / grid.size_m**2
    src = src[:: max(1, int(per_disc / max_cells))]
    out = np.full(grid.n, np.nan)
    if src.size == 0:
        return out
    k, j = _pairs(grid, dst, src, radius_m)
    order = np.lexsort((mean[j], k))
    k, y = k[order], mean[j][order]
    start = np.searchsorted(k, np.arange(len(dst)))
    cnt = np.bincount(k, minlength=len(dst))
    has = cnt > 0
    lo = start[has] + (cnt[has] - 1) // 2
    hi = start[has] + cnt[has] // 2
    out[dst[has]] = 0.5 * (y[lo] + y[hi])
    return out


def plane_reference(grid: CellGrid, mean: np.ndarray, weight: np.ndarray, radius_m: float, at: np.ndarray | None = None,
                    *, leverage: bool = False):
    """Per cell with a mean (of ``at``, a mask, if given): the plane's value [m], gradient in T (tangent)
    and the RMS of the neighbours about it [m] (the reference's local error), over the cells within
    ``radius_m`` of weight > 0 (weighted least squares in the cell's tangent plane); NaN where fewer
    than 6 such cells. ``leverage``: a fourth array, the plane's leverage at the cell
    ``sqrt(S0 (A^-1)_00)`` [-] (the standard error of the plane's value at the cell over that of a mean of
    the same neighbours: 1 where they surround the cell symmetrically, about 1.9 for a half disc, more
    where the cell lies beyond them: a strip's end, a region's edge, a narrow band).

    The normal equations from moments: one sparse product of the neighbour pairs with per-cell
    ``w, w c, w c c^T, w y, w y c, w y^2, 1`` (``c`` the centres less their mean, ``y`` the means), then with
    ``d = c_j - c_i``: ``sum w d = S1 - S0 c_i``, ``sum w d d^T = S2 - S1 c_i^T - c_i S1^T + S0 c_i c_i^T``,
    ``sum w y d = Y1 - Y0 c_i`` projected on the tangent basis; the residual's ``sum w e^2 = YY - 2 x.b + x^T A x``."""
    e1, e2 = tangent_basis(grid.normal_T)
    dst = np.flatnonzero(np.isfinite(mean) & (True if at is None else at))
    src = np.flatnonzero((weight > 0) & np.isfinite(mean))
    val, rms = np.full(grid.n, np.nan), np.full(grid.n, np.nan)
    grad = np.full((grid.n, 3), np.nan)
    lev = np.full(grid.n, np.nan)
    if src.size < 6:
        return (val, grad, rms, lev) if leverage else (val, grad, rms)
    m = len(dst)
    c = grid.centre_T[src] - grid.centre_T[src].mean(axis=0)
    w, y = weight[src], mean[src]
    wc, wy = w[:, None] * c, w * y
    iu = ([0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2])
    feat = np.column_stack([w, wc, wc[:, iu[0]] * c[:, iu[1]], wy, wy[:, None] * c, wy * y, np.ones(len(src))])
    S = _neighbour_sums(grid, dst, src, radius_m, feat)
    S0, S1, Y0, Y1, YY, cnt = S[:, 0], S[:, 1:4], S[:, 10], S[:, 11:14], S[:, 14], S[:, 15]
    S2 = np.empty((m, 3, 3))
    S2[:, iu[0], iu[1]] = S[:, 4:10]
    S2[:, iu[1], iu[0]] = S[:, 4:10]
    ci = grid.centre_T[dst] - grid.centre_T[src].mean(axis=0)
    E = np.stack([e1[dst], e2[dst]], axis=1)  # (m, 2, 3)
    Sd = S1 - S0[:, None] * ci
    S1c = S1[:, :, None] * ci[:, None, :]
    Sdd = S2 - S1c - S1c.transpose(0, 2, 1) + S0[:, None, None] * ci[:, :, None] * ci[:, None, :]
    A = np.empty((m, 3, 3))
    A[:, 0, 0] = S0
    A[:, 0, 1:] = A[:, 1:, 0] = np.einsum("mkj,mj->mk", E, Sd)
    A[:, 1:, 1:] = np.einsum("mkj,mjl,mnl->mkn", E, Sdd, E)
    b = np.column_stack([Y0, np.einsum("mkj,mj->mk", E, Y1 - Y0[:, None] * ci)])
    ok = (cnt >= 6) & (np.abs(np.linalg.det(A)) > 1e-30)
    x = np.full((m, 3), np.nan)
    x[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    sse = np.maximum(YY - 2.0 * np.einsum("mk,mk->m", x, b) + np.einsum("mk,mkn,mn->m", x, A, x), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms[dst] = np.sqrt(sse / S0 * cnt / np.maximum(cnt - 3, 1))
    val[dst] = x[:, 0]
    grad[dst] = x[:, 1:2] * e1[dst] + x[:, 2:3] * e2[dst]
    if not leverage:
        return val, grad, rms
    # var(value at the cell) = s^2 (A^-1)_00 = s^2 cof_00 / det A; a mean of the same cells: s^2 / S0
    det = np.linalg.det(A)
    with np.errstate(invalid="ignore", divide="ignore"):
        a00 = (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1]) / det
        lev[dst] = np.where(ok, np.sqrt(np.maximum(S0 * a00, 1.0)), np.nan)
    return val, grad, rms, lev


def robust_sigma(r: np.ndarray) -> float:
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else math.nan


def smooth_cells(grid: CellGrid, clear_m: float, crease_deg: float = CREASE_DEG,
                 features_T: np.ndarray | None = None) -> np.ndarray:
    """Cells farther than ``clear_m`` [m] from any cell whose model normals turn by more than
    ``crease_deg`` [deg] (an edge, a bolt, a handrail, a seam): where the model is one smooth surface.
    Near such a feature the navigator's pose error moves the points across it and the deviation there
    is the feature's, not damage (a 5 mm pose error beside a 10 mm bolt reads as a 10 mm bump).
    ``features_T`` (K, 3) [m]: more feature cells' centres (the model's beyond the region's faces)."""
    feat = np.flatnonzero(grid.crease_deg > crease_deg)
    pts = grid.centre_T[feat] if features_T is None else np.vstack([grid.centre_T[feat], features_T])
    ok = np.ones(grid.n, bool)
    if len(pts):
        near = cKDTree(pts).query(grid.centre_T, distance_upper_bound=clear_m + 0.5 * grid.size_m)[0]
        ok = ~np.isfinite(near)
        ok[feat] = False
    return ok


def step_cells(grid: CellGrid, min_step_m: float = 0.001, reach_m: float | None = None) -> np.ndarray:
    """Cells beside a step of the model's surface: a cell within ``reach_m`` (default two cell edges) [m]
    whose centre stands more than ``min_step_m`` [m] off this cell's tangent plane (a seam strip's edge,
    whose wall faces the region's cone of normals leaves out, so no crease marks it). A smooth surface's
    sag over ``reach`` is ``reach^2 / 2R``: 0.02 mm at 10 mm on a 2 m hull."""
    reach_m = 2.0 * grid.size_m if reach_m is None else reach_m
    if grid.n == 0:
        return np.zeros(0, bool)
    tree = cKDTree(grid.centre_T)
    sm = tree.sparse_distance_matrix(tree, reach_m, output_type="ndarray")
    i, j = sm["i"], sm["j"]
    h = np.abs(np.einsum("ij,ij->i", grid.centre_T[j] - grid.centre_T[i], grid.normal_T[i]))
    out = np.zeros(grid.n, bool)
    out[i[h > min_step_m]] = True
    return out


def near(grid: CellGrid, mask: np.ndarray, dist_m: float) -> np.ndarray:
    """Cells within ``dist_m`` [m] of a cell of ``mask`` (those included)."""
    out = mask.copy()
    if mask.any() and dist_m > 0:
        d = cKDTree(grid.centre_T[mask]).query(grid.centre_T, distance_upper_bound=dist_m + 0.5 * grid.size_m)[0]
        out |= np.isfinite(d)
    return out


def detect(grid: CellGrid, pts: PlacedPoints, idx: np.ndarray, good: np.ndarray, cell_mean: np.ndarray,
           cell_std: np.ndarray, cell_n: np.ndarray, *, radius_m: float, bin_m: float, reg_m: float = 0.0,
           z_min: float = 5.0, min_bins: int = 3, min_cell_points: int = 5, iterations: int = 3,
           smooth: np.ndarray | None = None, coarse_m: float | None = None, leverage: bool = False,
           veto=None):
    """Detections (list of :class:`Detection`, most confident first) and the map-level numbers
    ``{sigma_ref_m, sigma_point_m, damaged_mask}`` (the cells left out of the planes); see the module
    docstring. ``idx`` the points' cells, ``good`` the points within incidence and range, ``cell_*`` the
    cells' statistics of those points; ``smooth`` the cells tested (:func:`smooth_cells`; None: all);
    ``coarse_m`` the radius of the first, median, reference (default ``4 radius_m``: a lost panel wider
    than the swath and longer than the plane's disc must not become its own reference); ``leverage``: the
    reference's error at a cell is its neighbours' scatter times the plane's leverage there
    (:func:`plane_reference`), so a one-sided neighbourhood (a strip's end, the region's edge, a swath's
    edge) needs a deeper residual; ``veto`` a function of the list of candidate detections returning those
    kept, applied before the lip and piece merge (a dropped bump must not take a crater beside it as its lip)."""
    coarse_m = 4.0 * radius_m if coarse_m is None else coarse_m
    usable = np.isfinite(cell_mean) & (cell_n >= min_cell_points)
    if smooth is not None:
        usable &= smooth
    mean = np.where(usable, cell_mean, np.nan)
    weight = usable.astype(float)
    ref = median_reference(grid, mean, weight, coarse_m)
    local = np.full(grid.n, np.nan)
    lev = np.ones(grid.n)
    for it in range(iterations + 1):
        if it:
            ref, grad, local, *lv = plane_reference(grid, mean, weight, radius_m, leverage=leverage)
            lev = lv[0] if leverage else lev
            wide = np.isfinite(mean) & ~np.isfinite(ref)  # inside damage wider than the disc: the wide plane
            if wide.any():
                ref2, grad2, local2, *lv2 = plane_reference(grid, mean, weight, coarse_m, at=wide, leverage=leverage)
                ref[wide], grad[wide], local[wide] = ref2[wide], grad2[wide], local2[wide]
                if leverage:
                    lev[wide] = lv2[0][wide]
        r = mean - ref
        sigma_ref = robust_sigma(r[weight > 0])
        # the reference's error: its neighbours' scatter, at least the map's (times the plane's leverage)
        s_ref = np.fmax(local, sigma_ref) * lev
        with np.errstate(invalid="ignore"):
            lod = Z95 * np.sqrt(cell_std**2 / np.maximum(cell_n, 1) + s_ref**2) + reg_m
            damaged = np.abs(r) > lod
        weight = (usable & ~damaged).astype(float)
    sel = good & (idx >= 0)
    sel[sel] = np.isfinite(ref[idx[sel]]) & usable[idx[sel]] & np.isfinite(s_ref[idx[sel]])
    p_idx = idx[sel]
    cp = pts.cp_T[sel]
    res = pts.dev[sel] - ref[p_idx] - np.einsum("ij,ij->i", grad[p_idx], cp - grid.centre_T[p_idx])
    s_pref = s_ref[p_idx]
    # per point, NaN where untested: the residual and the reference's error (diagnostics)
    info = {"sigma_ref_m": sigma_ref, "damaged_mask": damaged, "residual_m": np.full(pts.n, np.nan),
            "s_ref_pt_m": np.full(pts.n, np.nan)}
    info["residual_m"][sel], info["s_ref_pt_m"][sel] = res, s_pref
    if res.size == 0 or not np.isfinite(sigma_ref):
        return [], info
    ijk = voxel_keys(cp, bin_m)
    key, inv = np.unique(pack(ijk), return_inverse=True)
    nb = len(key)
    n = np.bincount(inv, minlength=nb).astype(float)
    mu = np.bincount(inv, res, nb) / n
    var = np.bincount(inv, (res - mu[inv]) ** 2, nb) / np.maximum(n - 1, 1)
    pos = np.stack([np.bincount(inv, cp[:, k], nb) for k in range(3)], 1) / n[:, None]
    first = np.zeros(nb, np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    bijk = ijk[first]
    s_bref = np.bincount(inv, s_pref, nb) / n  # the reference's error at each bin
    # the points' spread about their bin's mean over the whole map, robust (a bin's own spread of 3-4
    # points would favour the quiet ones; damage and edges would inflate a plain pooled variance)
    three = n[inv] >= 3
    s2_pt = (robust_sigma((res - mu[inv])[three]) ** 2 * float(np.mean(n[inv][three] / (n[inv][three] - 1)))
             if three.any() else float(np.mean(var)))
    info["sigma_point_m"] = math.sqrt(s2_pt)
    lod_b = Z95 * np.sqrt(s2_pt / n + s_bref**2) + reg_m
    sig = (n >= 3) & (np.abs(mu) > lod_b)
    out = []
    for sign in (-1.0, 1.0):
        members = np.flatnonzero(sig & (np.sign(mu) == sign))
        if members.size == 0:
            continue
        rows, cols = neighbours_26(bijk, key, members)
        for comp in components(nb, members, rows, cols):
            if comp.size < min_bins:
                continue
            d = _describe(comp, n, mu, s2_pt, pos, bin_m, s_bref, reg_m)
            if d is not None and d[1] >= z_min:
                out.append(d[0])
    return merge(out if veto is None else veto(out)), info


def merge(found: list[Detection]) -> list[Detection]:
    """Deepest first: a detection of the other sign centred within the size of a deeper one is its lip
    (a crater's raised rim is a ring out to one diameter from its centre, docs/damage.md, seen in pieces)
    and is dropped; one of the same sign whose footprint overlaps a deeper one's is a piece of it and is
    merged into it (its size grows to span both, its centre the point-weighted mean of the pieces': two
    equally deep pieces must not leave the centre on whichever sorted first). Distinct defects'
    footprints never overlap."""
    kept: list[Detection] = []
    for d in sorted(found, key=lambda d: -abs(d.depth_mm)):
        for i, k in enumerate(kept):
            dist = float(np.linalg.norm(k.centre_T - d.centre_T)) * 1e3
            if np.sign(k.depth_mm) != np.sign(d.depth_mm) and dist < max(k.size_mm, d.size_mm):
                break
            if np.sign(k.depth_mm) == np.sign(d.depth_mm) and dist < 0.5 * (k.size_mm + d.size_mm):
                n_pts = k.n_points + d.n_points
                c = (k.n_points * k.centre_T + d.n_points * d.centre_T) / n_pts
                kept[i] = replace(k, size_mm=max(k.size_mm, dist + 0.5 * (k.size_mm + d.size_mm)),
                                  **dict(zip(("x_T_m", "y_T_m", "z_T_m"), map(float, c))),
                                  n_points=n_pts, n_bins=k.n_bins + d.n_bins)
                break
        else:
            kept.append(d)
    kept.sort(key=lambda d: -d.confidence)
    return kept


def _describe(comp, n, mu, s2_pt, pos, bin_m, s_bref, reg_m):
    """(Detection, z) of one cluster of bins."""
    N = n[comp].sum()
    m = float((n[comp] * mu[comp]).sum() / N)
    s_ref = float((n[comp] * s_bref[comp]).sum() / N)
    z = (abs(m) - reg_m) / math.sqrt(s2_pt / N + s_ref**2)
    w = np.abs(mu[comp]) * n[comp]
    c = (w[:, None] * pos[comp]).sum(0) / w.sum()
    # extent along the cluster's principal direction, plus one bin
    X = pos[comp] - c
    if comp.size >= 3:
        _, _, vt = np.linalg.svd(X, full_matrices=False)
        proj = X @ vt[0]
        size = float(proj.max() - proj.min()) + bin_m
    else:
        size = float(np.linalg.norm(X, axis=1).max() * 2) + bin_m
    # depth from the most extreme bin with enough points (positive into the surface)
    solid = comp[n[comp] >= 3]
    ext = float(mu[solid].min() if m < 0 else mu[solid].max())
    conf = math.erf(z / math.sqrt(2.0)) if z > 0 else 0.0
    return Detection(float(c[0]), float(c[1]), float(c[2]), size * 1e3, -ext * 1e3, conf, int(N), int(comp.size)), z
