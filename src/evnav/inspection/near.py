"""Along-surface registration of each strip's points to the model's features (docs/inspection.md sec. 8).

The navigator's pose is 7 mm RMS off along the surface, so near a bolt, a seam strip's edge or a handrail
the points land beside the feature that made them and read as its height: detection masks 20 mm there
(sec. 5 step 4). Here the points near the features are registered to the model's own features, so that
mask can shrink to what the registration leaves.

Per strip, in windows of ``window_s`` of the strip's time (the pose error drifts slowly: a window is a
few centimetres of track), on the window's tangent plane (origin ``o`` and normal ``n0`` the mean of its
closest points and normals, axes ``e1, e2``):

1. heights: each point's ``h = (p - o).n0`` into pixels of ``pixel_m`` at ``(u, v) = ((p - o).e1, (p - o).e2)``
   (mean per pixel, mask ``m``), and the model's ``H(u, v)``, the first hit of a ray along ``-n0``;
2. both relative to the window's base surface (the median of ``H``; the measured one less the median of
   ``h - H``, the normal offset) and clipped to ``+-clip_m``, so a handrail's 100 mm top weighs as a 10 mm
   step: the registration is on the features' outlines;
3. the pixels within ``reach_m`` of a model feature (``|grad H|`` above 0.2: a step, a bolt, a bar) are
   compared: ``C(s) = sum_p m(p) (M(p) - H(p + s))^2`` for every shift ``s`` of whole pixels within
   ``max_shift_m`` (two correlations by FFT), the best refined per axis to the centre of a flat bottom
   (the empty rows between profiles 1 mm apart) or a parabola's vertex;
4. observability: the eigen-directions of the cost's 2x2 curvature at the best shift (differences of two
   pixels) and, along each, the cost's rise per pixel of shift: a straight edge of height ``h`` and length
   ``L`` adds ``L h^2 |t|`` for a shift ``t`` across it and nothing along it, so the rise is counted as
   that much edge of a 1 mm step. A direction is corrected when the smaller one-sided rise two pixels out
   is at least ``min_edge_m`` (a minimum, not the edge of a plateau where the features are out of the
   points' reach); the others keep the navigator's pose. A best shift on the search's border, or one that
   leaves more than ``max_rms_m`` RMS between the images (a false lock: a feature's height left),
   places nothing. A window is *placed* when the images, the points put where the correction puts them,
   differ by at most ``max_rms_m`` RMS; its points may be tested closer to the features, except those
   within a millimetre of a pixel that still differs by more than ``max_dev_m`` (a feature's height read
   where the model has none, or none where it has one: a seam strip is 3 mm proud, a bolt 6 mm; a crater
   of 3-12 mm is 0.5-2.4 mm deep). A direction neither corrected nor seen (a plateau: the features out of
   the points' reach) then needs no correction: at every shift it allows, the points see no feature.

The correction moves the window's points along the surface (``pts += s_T``); those near a feature get
their closest model point again (exact), the others move their closest point with them (a tangential
shift on a smooth surface leaves the deviation). Returns the points, a per-point flag (placed) and
one :class:`NearWindow` a window.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.signal import fftconvolve

from evnav.geometry.shape import ShapeModel
from evnav.inspection.detect import tangent_basis
from evnav.inspection.placement import PlacedPoints

SLOPE_MIN = 0.2  # |grad H| above this in a pixel: the model turns there (a wall, an edge) [-]


@dataclass(frozen=True)
class NearWindow:
    """One window's registration: strip, start time [s], points, feature pixels compared, the shift found
    along ``e1, e2`` [mm], the shift applied in T [mm] (only its observed directions), the observed
    directions' count (0-2), the smaller of the two directions' rises [mm of 1 mm edge], the RMS
    of ``M - H`` at the shift applied [mm] and whether the window is placed (module docstring)."""

    strip: int
    t0_s: float
    points_n: int
    pixels_n: int
    shift_mm: tuple
    applied_T_mm: tuple
    observed: int
    edge_min_mm: float
    rms_mm: float = float("nan")
    placed: bool = False


def model_heights(model: ShapeModel, o: np.ndarray, n0: np.ndarray, e1: np.ndarray, e2: np.ndarray,
                  u: np.ndarray, v: np.ndarray, above_m: float = 0.3) -> np.ndarray:
    """The model's height [m] along ``n0`` above ``o`` at the tangent-plane grid ``u x v`` [m] (first hit of
    a ray along ``-n0`` from ``above_m`` over the plane; NaN for a miss), shape ``(len(u), len(v))``."""
    U, V = np.meshgrid(u, v, indexing="ij")
    org = o + U.reshape(-1, 1) * e1 + V.reshape(-1, 1) * e2 + above_m * n0
    t = model.cast_rays(org, np.broadcast_to(-n0, org.shape))[0]
    h = above_m - t
    h[~np.isfinite(t)] = np.nan
    return h.reshape(U.shape)


def _run_centre(c: np.ndarray, i: int, tol: float) -> float:
    """The centre of the run of values within ``tol`` of the minimum ``c[i]`` (a flat bottom: the rows of
    pixels left empty between profiles 1 mm apart do not tell the shifts between them apart), else a
    parabola's vertex through ``c[i-1:i+2]`` [pixels] (a long run, a plateau, is judged by
    :func:`directions`)."""
    lo = i
    while lo > 0 and c[lo - 1] <= c[i] + tol:
        lo -= 1
    hi = i
    while hi < len(c) - 1 and c[hi + 1] <= c[i] + tol:
        hi += 1
    if hi > lo or not 0 < i < len(c) - 1:
        return 0.5 * (lo + hi)
    d2 = c[i + 1] + c[i - 1] - 2.0 * c[i]
    return i + (0.5 * (c[i - 1] - c[i + 1]) / d2 if d2 > 0 else 0.0)


def best_shift(M: np.ndarray, m: np.ndarray, H: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray | None]:
    """The shift ``s`` [pixels] of the model image ``H`` (``M``'s shape plus ``S`` pixels a side) that
    minimises ``C(s) = sum m (M - H(. + s))^2``, sub-pixel, and the cost ``C`` over every whole-pixel shift
    (index ``s + S``); ``C`` None where the minimum lies within two pixels of the search's border."""
    flip = (slice(None, None, -1), slice(None, None, -1))
    # sum_p m(p) X(p + s) for every s in [-S, S]^2: a 'valid' correlation
    corr = [fftconvolve(X, K[flip], mode="valid") for X, K in ((H, m * M), (H * H, m))]
    C = float(np.sum(m * M * M)) - 2.0 * corr[0] + corr[1]
    i, j = np.unravel_index(int(np.argmin(C)), C.shape)
    if not (1 < i < C.shape[0] - 2 and 1 < j < C.shape[1] - 2):
        return np.array([i - S, j - S], float), None
    tol = 1e-7 * float(C.max() - C[i, j]) + 1e-30  # the FFT's round-off on equal sums
    return np.array([_run_centre(C[:, j], i, tol), _run_centre(C[i, :], j, tol)]) - S, C


def directions(C: np.ndarray, s: np.ndarray, S: int, pixel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The eigen-directions ``V`` (columns) of the cost's curvature at ``s`` and, along each, the smaller of
    the cost's two one-sided rises two pixels out, per pixel of shift, as edge length [m] of a 1 mm step (a
    shift of ``t`` pixels across an edge of height ``h`` and length ``L`` pixels adds ``L h^2 |t|``): a
    direction is observed when it is large (a minimum, not the edge of a plateau)."""
    from scipy.ndimage import map_coordinates

    def at(q):  # C at a fractional shift q (2,) [pixels], bilinear, clipped to the search
        return float(map_coordinates(C, np.clip(q + S, 0, np.array(C.shape) - 1)[:, None], order=1, mode="nearest")[0])

    c0 = at(s)
    i, j = np.clip(np.round(s + S).astype(int), 2, np.array(C.shape) - 3)
    dii = (C[i + 2, j] + C[i - 2, j] - 2 * C[i, j]) / 4.0
    djj = (C[i, j + 2] + C[i, j - 2] - 2 * C[i, j]) / 4.0
    dij = (C[i + 2, j + 2] - C[i + 2, j - 2] - C[i - 2, j + 2] + C[i - 2, j - 2]) / 16.0
    V = np.linalg.eigh(np.array([[dii, dij], [dij, djj]]))[1]
    near = np.array([min(at(s + 2.0 * V[:, k]), at(s - 2.0 * V[:, k])) - c0 for k in range(2)])
    return V, near * pixel_m / 1e-6 / 2.0


def register_near_features(model: ShapeModel, pts: PlacedPoints, use: np.ndarray, labels: np.ndarray,
                           near_pt: np.ndarray, *, window_s: float = 4.0, pixel_m: float = 5e-4,
                           max_shift_m: float = 0.035, reach_m: float = 0.01, clip_m: float = 0.01,
                           min_edge_m: float = 0.02, max_rms_m: float = 5e-4, max_dev_m: float = 0.0025,
                           min_pixels: int = 100
                           ) -> tuple[PlacedPoints, np.ndarray, list[NearWindow]]:
    """The points with each strip's windows registered to the model's features (module docstring), a per
    point flag (its window corrected in at least one direction) and the windows. ``use`` the points the
    fit reads (within range), ``labels`` their strips, ``near_pt`` the points near a feature (their
    closest points are queried again after the shift); lengths [m], ``window_s`` [s]."""
    pts_T, cp_T, nrm, dev = pts.pts_T.copy(), pts.cp_T.copy(), pts.normal_T.copy(), pts.dev.copy()
    done = np.zeros(pts.n, bool)
    out: list[NearWindow] = []
    S = int(round(max_shift_m / pixel_m))
    R = reach_m / pixel_m
    order = np.argsort(pts.t, kind="stable")
    for k in np.unique(labels):
        ks = order[labels[order] == k]  # this strip's points in time order
        if ks.size == 0:
            continue
        t = pts.t[ks]
        edges = np.arange(t[0], t[-1] + window_s, window_s)
        cut = np.searchsorted(t, edges)
        for a, b, t0 in zip(cut[:-1], cut[1:], edges[:-1]):
            w = ks[a:b]
            f = w[use[w] & near_pt[w]]
            if f.size < min_pixels:
                continue
            fit = w[use[w]]
            o = cp_T[f].mean(axis=0)
            n0 = nrm[fit].mean(axis=0)
            for _ in range(2):  # the surface's normal, not the walls'
                n0 /= np.linalg.norm(n0)
                n0 = nrm[fit][nrm[fit] @ n0 > np.cos(np.radians(10.0))].mean(axis=0)
            n0 /= np.linalg.norm(n0)
            (e1,), (e2,) = tangent_basis(n0[None])
            d = pts_T[fit] - o
            uu, vv, hh = d @ e1, d @ e2, d @ n0
            lo = np.array([uu.min(), vv.min()])
            iu = np.floor((uu - lo[0]) / pixel_m).astype(np.int64)
            iv = np.floor((vv - lo[1]) / pixel_m).astype(np.int64)
            shape = (int(iu.max()) + 1, int(iv.max()) + 1)
            cnt = np.zeros(shape)
            np.add.at(cnt, (iu, iv), 1.0)
            Msum = np.zeros(shape)
            np.add.at(Msum, (iu, iv), hh)
            u = lo[0] + (np.arange(-S, shape[0] + S) + 0.5) * pixel_m
            v = lo[1] + (np.arange(-S, shape[1] + S) + 0.5) * pixel_m
            H = model_heights(model, o, n0, e1, e2, u, v)
            base = np.nanmedian(H)
            if not np.isfinite(base):
                continue
            H = np.where(np.isfinite(H), H, base)
            gu, gv = np.gradient(H, pixel_m)
            feat = np.hypot(gu, gv) > SLOPE_MIN
            has = cnt > 0
            Mm = np.where(has, Msum / np.maximum(cnt, 1), 0.0)
            Hc = H[S:S + shape[0], S:S + shape[1]]  # the model at zero shift
            off = np.median((Mm - Hc)[has])  # the normal offset (as-built and pose), robust
            near_feat = distance_transform_edt(~feat)[S:S + shape[0], S:S + shape[1]] <= R + S
            m = (has & near_feat).astype(float)
            if m.sum() < min_pixels or not feat.any():
                continue
            Mc = np.clip(Mm - off - base, -clip_m, clip_m)
            Hcl = np.clip(H - base, -clip_m, clip_m)
            s, C = best_shift(Mc * m, m, Hcl, S)
            if C is not None:
                vec, near_e = directions(C, s, S, pixel_m)
            else:
                vec, near_e = np.eye(2), np.zeros(2)
            ok = near_e >= min_edge_m
            s_obs = vec[:, ok] @ (vec[:, ok].T @ s)
            # the images compared where the points are put: the residual's RMS (a false lock leaves a
            # feature's height) and each pixel that still reads a feature's height
            si = np.round(s_obs).astype(int) + S
            E = Mc - Hcl[si[0]:si[0] + shape[0], si[1]:si[1] + shape[1]]
            rms = float(np.sqrt(np.sum(m * E**2) / m.sum()))
            placed = C is not None and rms <= max_rms_m
            bad = distance_transform_edt(~((m > 0) & (np.abs(E) > max_dev_m))) <= 2.0
            # the points sit at M(p); the model's feature at H(p + s): the points move by +s
            dT = (s_obs[0] * e1 + s_obs[1] * e2) * pixel_m
            out.append(NearWindow(int(k), float(t0), int(w.size), int(m.sum()), tuple(np.round(s * pixel_m * 1e3, 3)),
                                  tuple(np.round(dT * 1e3, 3)), int(ok.sum()), float(near_e.min()) * 1e3, rms * 1e3,
                                  placed))
            if placed:
                done[fit] = ~bad[iu, iv]
            if not ok.any():
                continue
            pts_T[w] += dT
            q = w[near_pt[w]]
            rest = w[~near_pt[w]]
            cp_T[rest] += dT
            if q.size:
                c, nq = model.closest(pts_T[q])[:2]
                cp_T[q], nrm[q] = c, nq
                dev[q] = np.einsum("ij,ij->i", pts_T[q] - c, nq)
    return replace(pts, pts_T=pts_T, cp_T=cp_T, normal_T=nrm, dev=dev), done, out
