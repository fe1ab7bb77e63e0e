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
4. observability: the 2x2 curvature ``K`` of ``C`` at the best shift (differences of two pixels).
   A straight edge of height ``h`` and length ``L`` gives ``L h^2`` per pixel of shift across it, nothing
   along it; only the eigen-directions of ``K`` with eigenvalue at least ``min_edge_m`` x (1 mm)^2 per
   pixel (the equivalent of that much 1 mm edge) are corrected, the others keep the navigator's pose. A
   best shift on the search's border (no minimum inside) corrects nothing.

The correction moves the window's points along the surface (``pts += s_T``); those near a feature get
their closest model point again (exact), the others move their closest point with them (a tangential
shift on a smooth surface leaves the deviation). Returns the points, a per-point flag (registered) and
one :class:`NearWindow` a window.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.signal import fftconvolve

from evnav.geometry.shape import ShapeModel
from evnav.inspection.placement import PlacedPoints

SLOPE_MIN = 0.2  # |grad H| above this in a pixel: the model turns there (a wall, an edge) [-]


@dataclass(frozen=True)
class NearWindow:
    """One window's registration: strip, start time [s], points, feature pixels compared, the shift found
    along ``e1, e2`` [mm], the shift applied in T [mm] (only its observed directions), the observed
    directions' count (0-2) and the smaller eigenvalue of the curvature [equivalent mm of 1 mm edge]."""

    strip: int
    t0_s: float
    points_n: int
    pixels_n: int
    shift_mm: tuple
    applied_T_mm: tuple
    observed: int
    edge_min_mm: float


def _basis(n0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(n0, [1.0, 0.0, 0.0] if abs(n0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n0, e1)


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


def _run_centre(c: np.ndarray, i: int) -> float:
    """The centre of the run of values equal to ``c[i]`` (the minimum) about ``i`` (a flat bottom: rows of
    pixels the profiles, 1 mm apart, leave empty do not tell the shifts between them apart), else a parabola's
    vertex through ``c[i-1:i+2]`` [pixels]."""
    tol = 1e-9 * max(abs(c[i]), 1e-30) + 1e-24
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


def best_shift(M: np.ndarray, m: np.ndarray, H: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """The shift ``s`` [pixels] of the model image ``H`` (``M``'s shape plus ``S`` pixels a side) that
    minimises ``C(s) = sum m (M - H(. + s))^2``, sub-pixel; the 2x2 curvature of ``C`` there [per pixel^2,
    from differences of two pixels]; and whether the minimum lies inside the search (two pixels off its border)."""
    flip = (slice(None, None, -1), slice(None, None, -1))
    # sum_p m(p) X(p + s) for every s in [-S, S]^2: a 'valid' correlation
    corr = [fftconvolve(X, K[flip], mode="valid") for X, K in ((H, m * M), (H * H, m))]
    C = float(np.sum(m * M * M)) - 2.0 * corr[0] + corr[1]
    i, j = np.unravel_index(int(np.argmin(C)), C.shape)
    inside = 1 < i < C.shape[0] - 2 and 1 < j < C.shape[1] - 2
    s = np.array([i - S, j - S], float)
    if not inside:
        return s, np.zeros((2, 2)), False
    c0 = C[i, j]
    dii = (C[i + 2, j] + C[i - 2, j] - 2 * c0) / 4.0
    djj = (C[i, j + 2] + C[i, j - 2] - 2 * c0) / 4.0
    dij = (C[i + 2, j + 2] - C[i + 2, j - 2] - C[i - 2, j + 2] + C[i - 2, j - 2]) / 16.0
    s = np.array([_run_centre(C[:, j], i), _run_centre(C[i, :], j)]) - S
    return s, 0.5 * np.array([[dii, dij], [dij, djj]]), True


def register_near_features(model: ShapeModel, pts: PlacedPoints, use: np.ndarray, labels: np.ndarray,
                           near_pt: np.ndarray, *, window_s: float = 4.0, pixel_m: float = 5e-4,
                           max_shift_m: float = 0.015, reach_m: float = 0.01, clip_m: float = 0.01,
                           min_edge_m: float = 0.02, min_pixels: int = 100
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
            e1, e2 = _basis(n0)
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
            s, K, inside = best_shift(Mc * m, m, Hcl, S)
            lam, vec = np.linalg.eigh(K) if inside else (np.zeros(2), np.eye(2))
            # one pixel of shift across an edge of 1 mm height costs 1 mm^2 per pixel of edge length
            edge_mm = lam / 1e-6 * pixel_m * 1e3
            ok = edge_mm >= min_edge_m * 1e3
            s_obs = vec[:, ok] @ (vec[:, ok].T @ s) if inside else np.zeros(2)
            # the points sit at M(p); the model's feature at H(p + s): the points move by +s
            dT = (s_obs[0] * e1 + s_obs[1] * e2) * pixel_m
            out.append(NearWindow(int(k), float(t0), int(w.size), int(m.sum()), tuple(np.round(s * pixel_m * 1e3, 3)),
                                  tuple(np.round(dT * 1e3, 3)), int(ok.sum()) if inside else 0,
                                  float(edge_mm.min()) if inside else 0.0))
            if not ok.any() or not inside:
                continue
            pts_T[w] += dT
            q = w[near_pt[w]]
            rest = w[~near_pt[w]]
            cp_T[rest] += dT
            if q.size:
                c, nq = model.closest(pts_T[q])[:2]
                cp_T[q], nrm[q] = c, nq
                dev[q] = np.einsum("ij,ij->i", pts_T[q] - c, nq)
            done[w] = True
    return replace(pts, pts_T=pts_T, cp_T=cp_T, normal_T=nrm, dev=dev), done, out
