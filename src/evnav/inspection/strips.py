"""Strip-to-strip registration: each strip of a survey fitted rigidly to the surface its earlier strips measured.

Adjacent strips see the same as-built surface where they overlap, so there the shape model's error and
the damage are common to both and cancel; what differs is each strip's navigation pose error (about
10 mm and 0.35 deg on ``survey-patch``, a 0.7-1.2 mm step along the normal between strips). Per strip, in
time order (the points split at the plan's strip start times; the approach goes with the first strip):

1. overlap cells: smooth cells (no crease, no model step) with at least ``min_cell_points`` good points
   of this strip and of the strips before it (their points already corrected);
2. point-to-plane, linearised about the overlap's centroid ``x0``: a small rigid motion ``dx = t + w x
   (p - x0)`` moves a point along its model normal ``n`` by ``n.t + w.((p - x0) x n)``; the unknowns are
   the normal offset ``t = a n0`` and the two tilts ``w = b1 e1 + b2 e2`` about the overlap's tangent axes
   (the tangential shifts and the turn about the normal do not show on a smooth surface: not estimated).
   Weighted least squares of ``ref - mean`` over the overlap cells, Tukey's biweight (c = 4.685 of a
   1.4826 MAD scale) for robustness, a few iterations;
3. the motion is applied to the strip's points to first order: ``pts += dx``, ``dev += n.dx``, the closest
   point moves by ``dx``'s tangential part (exact to ``|dx|^2 / R``, well under a micrometre here).

A strip with fewer than ``min_overlap_cells`` overlap cells (the first) keeps its pose: the navigator's,
registered to the model. The step between adjacent strips is the RMS over their common cells of the
difference of their cell means, before and after.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from evnav.inspection.cells import CellGrid
from evnav.inspection.placement import PlacedPoints

TUKEY_C = 4.685


@dataclass(frozen=True)
class StripCorrection:
    """One strip's registration: ``start_s`` [s], points and overlap cells, the correction (normal offset
    [mm], its mean over the knots where it varies along the strip; tilts about the overlap's two tangent
    axes [deg]) and the step to the strip before, RMS over their common cells [mm], before and after (NaN
    where they share no cell)."""

    index: int
    start_s: float
    points_n: int
    overlap_cells: int
    offset_mm: float
    tilt1_deg: float
    tilt2_deg: float
    step_before_mm: float
    step_after_mm: float


def strip_labels(t: np.ndarray, starts_s) -> np.ndarray:
    """The strip of each point time ``t`` [s]: the last start at or before it (the first strip before any)."""
    s = np.sort(np.asarray(starts_s, float))
    if len(t) > 1 and np.all(t[1:] >= t[:-1]):  # in time order (a flight's points): runs between the starts
        first = np.searchsorted(t, s, side="left")  # t[i] >= s[k] exactly from i = first[k] on
        lab = np.repeat(np.arange(-1, len(s)), np.diff(np.r_[0, first, len(t)]))
        return np.maximum(lab, 0, out=lab)
    return np.maximum(np.searchsorted(s, t, side="right") - 1, 0)


def label_ranges(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """``(label, start, stop)`` for each label present, in label order: the span ``[start, stop)`` of the
    points that holds all of that label's (one run each when the points are in time order, as a flight's
    strips are), so that the per-strip passes go over their span, not over every point."""
    if len(labels) == 0:
        return []
    cut = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    first, stop = np.r_[0, cut], np.r_[cut, len(labels)]
    lab = labels[first]
    return [(int(k), int(first[lab == k].min()), int(stop[lab == k].max())) for k in np.unique(lab)]


def _cell_sums(idx: np.ndarray, dev: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.bincount(idx, minlength=m).astype(float), np.bincount(idx, dev, m)


def _fit(A: np.ndarray, r: np.ndarray, sigma: np.ndarray, smooth: np.ndarray | None = None,
         iterations: int = 5, scale0_m: float = 3e-4) -> np.ndarray:
    """Robust least squares ``A x ~ r`` (Tukey's biweight on a 1.4826 MAD scale ``s``) with the prior
    ``x ~ N(0, sigma)`` (rows ``s x / sigma``: the navigator's own pose, registered to the model, is
    where a weakly observed direction stays) and rows ``smooth x ~ 0`` (second differences, as one cell each)."""
    w = np.ones(len(r))
    x = np.zeros(A.shape[1])
    sc = scale0_m
    P0 = np.zeros((0, A.shape[1])) if smooth is None else smooth
    for _ in range(iterations):
        sw = np.sqrt(w)
        P = np.vstack([np.diag(sc / np.asarray(sigma, float)), P0])
        x = np.linalg.lstsq(np.vstack([A * sw[:, None], P]), np.concatenate([r * sw, np.zeros(len(P))]), rcond=None)[0]
        e = r - A @ x
        s = 1.4826 * np.median(np.abs(e - np.median(e)))
        if not s > 0:
            break
        sc = s
        u = e / (TUKEY_C * s)
        w = np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)
    return x


def _hats(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """``(N, J)`` piecewise-linear hat functions of ``t`` on ``knots`` (constant beyond the ends)."""
    eye = np.eye(len(knots))
    out = np.empty((len(t), len(knots)))  # filled column by column: no column_stack copy of a strip's points
    for j in range(len(knots)):
        out[:, j] = np.interp(t, knots, eye[j])
    return out


def register_strips(grid: CellGrid, pts: PlacedPoints, idx: np.ndarray, good: np.ndarray, labels: np.ndarray,
                    usable: np.ndarray, *, min_cell_points: int = 5, min_overlap_cells: int = 50,
                    starts_s=None, knot_s: float = 0.0, sigma_offset_m: float = 0.002,
                    sigma_tilt_rad: float = 0.006) -> tuple[PlacedPoints, list[StripCorrection]]:
    """The points with each strip registered to the strips before it, and each strip's
    :class:`StripCorrection` (module docstring). ``idx`` the points' cells, ``good`` the points within
    incidence and range, ``labels`` their strips (:func:`strip_labels`), ``usable`` the cells fit on;
    ``knot_s`` > 0 [s]: the normal offset varies along the strip, piecewise linear in time with knots
    about that far apart (the pose error drifts within a strip), a second-difference prior between them;
    ``sigma_offset_m``, ``sigma_tilt_rad`` the prior 1-sigma of the correction (the pose's own error)."""
    m = grid.n
    dev, pts_T, cp_T = pts.dev.copy(), pts.pts_T.copy(), pts.cp_T.copy()
    inr = good & (idx >= 0)
    ref_n, ref_s = np.zeros(m), np.zeros(m)
    prev = None  # the strip before's (count, sum) before and after its correction
    out = []
    for k, a, b in label_ranges(labels):
        sel = labels[a:b] == k
        s = slice(a, b) if sel.all() else a + np.flatnonzero(sel)  # the strip's points (a view when one run)
        use = inr[s]
        i_use = idx[s][use]
        n_k, s_k = _cell_sums(i_use, dev[s][use], m)
        with np.errstate(invalid="ignore", divide="ignore"):
            both = usable & (n_k >= min_cell_points) & (ref_n >= min_cell_points)
            r = ref_s[both] / ref_n[both] - s_k[both] / n_k[both]
        c, nc = grid.centre_T[both], grid.normal_T[both]
        x = np.zeros(3)
        if both.sum() >= min_overlap_cells:
            x0 = c.mean(axis=0)
            n0 = nc.mean(axis=0)
            n0 /= np.linalg.norm(n0)
            e1 = np.cross(n0, [1.0, 0, 0] if abs(n0[0]) < 0.9 else [0, 1.0, 0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(n0, e1)
            lever = np.cross(c - x0, nc)
            tk = pts.t[s]
            nk = max(1, int(np.ceil((tk.max() - tk.min()) / knot_s))) + 1 if knot_s > 0 else 1
            knots = np.linspace(tk.min(), tk.max(), nk) if nk > 1 else np.array([tk.min()])
            with np.errstate(invalid="ignore", divide="ignore"):
                t_c = (np.bincount(i_use, tk[use], m) / n_k)[both]
            H = _hats(t_c, knots) if nk > 1 else np.ones((len(r), 1))
            A = np.column_stack([H * (nc @ n0)[:, None], lever @ e1, lever @ e2])
            prior = None
            if nk > 2:  # second differences of the knots' offsets ~ 0, as strongly as one cell each
                D = np.zeros((nk - 2, nk + 2))
                for j in range(nk - 2):
                    D[j, j:j + 3] = (1.0, -2.0, 1.0)
                prior = D
            sol = _fit(A, r, np.r_[np.full(nk, sigma_offset_m), sigma_tilt_rad, sigma_tilt_rad], prior)
            off = (_hats(tk, knots) if nk > 1 else np.ones((len(tk), 1))) @ sol[:nk]
            x = np.array([float(np.mean(sol[:nk])), sol[nk], sol[nk + 1]])
            nrm = pts.normal_T[s]
            dx = off[:, None] * n0 + np.cross(x[1] * e1 + x[2] * e2, pts_T[s] - x0)
            dn = np.einsum("ij,ij->i", dx, nrm)
            dev[s] += dn
            pts_T[s] += dx
            cp_T[s] += dx - dn[:, None] * nrm
        n_a, s_a = _cell_sums(i_use, dev[s][use], m)
        before = after = float("nan")
        if prev is not None:
            before = _step(prev[0], prev[1], n_k, s_k, usable, min_cell_points)
            after = _step(prev[0], prev[2], n_a, s_a, usable, min_cell_points)
        out.append(StripCorrection(int(k), float(starts_s[k]) if starts_s is not None else float("nan"),
                                   int(sel.sum()), int(both.sum()), x[0] * 1e3, float(np.degrees(x[1])),
                                   float(np.degrees(x[2])), before * 1e3, after * 1e3))
        prev = (n_k, s_k, s_a)
        ref_n += n_a
        ref_s += s_a
    return replace(pts, pts_T=pts_T, cp_T=cp_T, dev=dev), out


def _step(n1, s1, n2, s2, usable, min_cell_points) -> float:
    """RMS over the cells both strips hold of the difference of their cell means [m] (NaN: none)."""
    both = usable & (n1 >= min_cell_points) & (n2 >= min_cell_points)
    if not both.any():
        return float("nan")
    d = s2[both] / n2[both] - s1[both] / n1[both]
    return float(np.sqrt(np.mean(d**2)))


def step_rms(corr: list[StripCorrection], after: bool = True) -> float:
    """The steps between adjacent strips pooled (RMS of the per-pair RMS) [mm]; NaN without a pair."""
    v = np.array([c.step_after_mm if after else c.step_before_mm for c in corr])
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")
