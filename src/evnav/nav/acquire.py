"""Re-acquisition: match a scan from starting guesses spanning the prior; keep what they agree on.

The tracking matcher (:func:`evnav.nav.matching.match_scan`) converges from a few centimetres: its
gate is 5 cm and a feature pulls only once its points overlap it. When the prior is wider:

1. **Standoff.** Each point's offset along its line of sight from the sensor to the first model
   surface on that line (:func:`sight_offsets`); every peak of their histogram holding a share of
   the points is a standoff guess (a rail top 0.125 m above the skin makes one). If none lies within
   the prior, each line whose first surface ends it well before its point is followed on through the
   surfaces behind (:func:`_offsets_behind`): a prior off along the track can put the points in the
   shadow of a rail they were seen beside. If still none, a peak up to ``max_lift_m`` beyond the
   points (they lie on a rail the prior has moved away) gives the surface fit, which is then set back
   to the prior's standoff; solutions outside the prior along the look axis are then dropped. "Within
   the prior" is ``n_sigma`` of the prior's σ along the look axis, plus ``2 fit_gate_m``; before the
   raised surface is tried, of the median σ of the offsets themselves (:func:`_prior_offsets`) where
   that is wider: where the stripe meets a surface aslant (75° on Node 2 after the pass) a pose error
   moves the offsets ``1/cos`` as far as along the look axis.
2. **Surface fit.** From each guess the matcher with a narrow gate fits the surface, not the
   features: standoff and tilts. Its information spans the directions ``U`` the surface fixes.
3. **Search.** The prior conditioned on those directions, ``Σ_c = Σ − Σ U (Uᵀ Σ U)⁻¹ Uᵀ Σ``, keeps
   ``Uᵀ z = 0``: offsets drawn from it slide the scan along the surface (along and across a flat
   panel; along a cylinder and around its axis). ``U`` is taken from the fit's information with the
   translations along the surface marginalised out, and the grid is searched under both
   conditionings: a fit from a wrong start can catch a feature, and conditioning on where that puts
   the scan along the surface shrinks the grid to the wrong copy; on a surface seen aslant the
   surface part alone can narrow it through the prior's position-attitude correlation instead
   (docs/navigation.md, sec. 4). The scores decide. For a shift ``s`` of the scan centroid ``c`` across
   the look axis, ``s = G z`` with ``G = Eᵀ [I, −C_TB [c]× / L]``, the most likely offset is
   ``z = Σ_c Gᵀ (G Σ_c Gᵀ)⁻¹ s`` (Gaussian conditioning). A grid of ``s`` over ``±n_sigma`` standard
   deviations along the principal axes of ``G Σ_c Gᵀ`` is scored by the truncated squared offset
   along the lines of sight, ``score = mean(min(d², τ²)) / τ²`` (0 for a perfect fit, 1 when nothing
   fits; truncated least squares, Yang, Shi & Carlone 2020, eq. 3), each pose first set back onto the
   surface; the best cells (apart by two steps) are searched again on finer grids (``levels``).
4. **Refine and decide.** The best guesses are matched with the tracking settings and scored again
   with all points. Directions the search pinned that the point-to-plane information does not carry
   (a rail's edges) are added with ``res_m``: the fit worsens by ``margin`` a distance ``res_m`` away
   on both sides. Solutions that differ in a direction the best observes are rivals; a rival scoring
   within ``margin`` of the best makes the directions in which they differ ambiguous, and those are
   marginalised out of the pick's information (Schur complement). No pick if nothing is left or if
   the best fits fewer than ``min_share`` of the points within ``τ``.

Coordinates ``z = D [dp_T, dtheta_B]``, ``D = diag(1, 1, 1, L, L, L)``, ``L = MATCH_ROT_SCALE_M`` (as in
:mod:`evnav.nav.matching`); information matrices refer to ``[dp_T (m), dtheta_B (rad)]``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from evnav import frames
from evnav.nav.matching import MATCH_ROT_SCALE_M, MatchResult, match_scan, match_scans, pose_difference, shifted
from evnav.nav.shape import ShapeQueries

_D = np.array([1.0, 1.0, 1.0, MATCH_ROT_SCALE_M, MATCH_ROT_SCALE_M, MATCH_ROT_SCALE_M])


@dataclass(frozen=True)
class Candidate:
    """One refined solution: ``score`` (lower is better), ``share`` of the points within τ, ``rms_m``
    [m] of their offsets, and the match."""

    score: float
    share: float
    rms_m: float
    result: MatchResult


@dataclass(frozen=True)
class Acquisition:
    """Outcome of :func:`acquire`: ``result`` the pick with its information restricted to the resolved
    directions (None for no pick), ``candidates`` the distinct solutions (best first), ``resolved`` the
    number of directions kept, ``n_hypotheses`` the guesses scored, ``reason`` why (``"ok"`` or not)."""

    result: MatchResult | None
    candidates: tuple[Candidate, ...]
    resolved: int
    n_hypotheses: int
    reason: str


def sight_offsets(model, pts_B: np.ndarray, poses: list, origin_B=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``(K, N)`` offsets [m] along the line of sight from ``origin_B`` (the sensor, (3,) [m]) through
    each body point to the first model surface on it, for each pose ``T_TB`` (positive: the surface
    lies beyond the point; ``inf`` where the line meets nothing). As the sensor ranges, so a point on
    a rail's side face is seen where the sensor saw it."""
    o_T, u_T, r = _sight_lines(pts_B, poses, origin_B)
    t_hit = model.cast_rays(np.repeat(o_T, len(r), axis=0), u_T.reshape(-1, 3))[0]
    return np.asarray(t_hit, float).reshape(len(poses), -1) - r


def _sight_lines(pts_B: np.ndarray, poses: list, origin_B) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lines of sight of :func:`sight_offsets`: origins ``(K, 3)`` and unit directions ``(K, N, 3)`` in T
    for each pose, and the range ``(N,)`` [m] of each point along its line."""
    o_B = np.asarray(origin_B, dtype=float)
    u_B = pts_B - o_B
    r = np.sqrt(np.einsum("ij,ij->i", u_B, u_B))
    u_B = u_B / r[:, None]
    C = np.stack([T[:3, :3] for T in poses])
    o_T = np.einsum("kij,j->ki", C, o_B) + np.stack([T[:3, 3] for T in poses])
    return o_T, np.einsum("kij,nj->kni", C, u_B), r


def _prior_offsets(model, pts_B: np.ndarray, T_TB: np.ndarray, origin_B: np.ndarray, cov: np.ndarray,
                   min_cos: float = 0.2) -> tuple[np.ndarray, float]:
    """The offsets (N,) of :func:`sight_offsets` at ``T_TB`` and the median over the lines [m] of the prior's
    standard deviation of each: a pose error ``[dp_T, dtheta_B]`` (covariance ``cov``) moves the surface met
    along a line of direction ``u`` by ``n . (dp_T - C_TB [r_B]x dtheta_B) / (u . n)`` (``n`` the surface's
    normal there, ``r_B`` the point met from the body origin), ``|u . n|`` taken as at least ``min_cos``."""
    (o_T,), (u_T,), r = _sight_lines(pts_B, [T_TB], origin_B)
    t_hit, nrm, _ = model.cast_rays(np.repeat(o_T[None], len(r), axis=0), u_T)
    t_hit, nrm = np.asarray(t_hit, float), np.asarray(nrm, float)
    d = t_hit - r
    hit = np.isfinite(t_hit)
    if not hit.any():
        return d, 0.0
    n, u = nrm[hit], u_T[hit]
    C = T_TB[:3, :3]
    r_B = (o_T + t_hit[hit, None] * u - T_TB[:3, 3]) @ C  # C^T (p - t)
    J = np.concatenate([n, np.cross(r_B, n @ C)], axis=1)  # -n^T C [r]x dθ = (r x C^T n) . dθ
    sig = np.sqrt(np.einsum("ij,jk,ik->i", J, cov, J)) / np.maximum(np.abs(np.einsum("ij,ij->i", u, n)), min_cos)
    return d, float(np.median(sig))


def _offsets_behind(model, pts_B: np.ndarray, T_TB: np.ndarray, origin_B: np.ndarray, d: np.ndarray,
                    max_abs_m: float, max_hits: int = 4, step_m: float = 1e-3) -> np.ndarray:
    """The offsets ``d`` (N,) of :func:`sight_offsets` at ``T_TB``, each line whose first surface lies more
    than ``max_abs_m`` [m] before its point followed on through further surfaces (at most ``max_hits``,
    back faces skipped) to the first within ``max_abs_m`` of it or beyond it."""
    (o_T,), (u_T,), r = _sight_lines(pts_B, [T_TB], origin_B)
    out = np.array(d, dtype=float)
    t = out + r  # range of the surface met so far along each line
    todo = np.flatnonzero(np.isfinite(out) & (out < -max_abs_m))
    for _ in range(max_hits):
        if todo.size == 0:
            break
        start = t[todo] + step_m
        dt, nrm, _ = model.cast_rays(o_T + start[:, None] * u_T[todo], u_T[todo])
        t[todo] = start + np.asarray(dt, float)
        front = np.einsum("ij,ij->i", np.asarray(nrm, float), u_T[todo]) < 0  # NaN for a miss: not front
        hit = np.isfinite(t[todo])
        out[todo[hit & front]] = t[todo[hit & front]] - r[todo[hit & front]]
        out[todo[~hit]] = np.inf
        todo = todo[hit & ((~front) | (out[todo] < -max_abs_m))]
    return out


def fit_score(d: np.ndarray, tau_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of offsets ``d`` (K, N) [m]: ``score = mean(min(d², τ²))/τ²``, ``share`` of ``|d| ≤ τ``
    and the RMS [m] of those (NaN if none)."""
    a = np.abs(np.atleast_2d(d))
    ok = a <= tau_m
    share = ok.mean(axis=1)
    sq = np.where(ok, a, 0.0) ** 2
    rms = np.sqrt(sq.sum(axis=1) / np.maximum(ok.sum(axis=1), 1))
    score = (np.minimum(a, tau_m) ** 2).mean(axis=1) / tau_m**2
    return score, share, np.where(ok.any(axis=1), rms, np.nan)


def standoff_guesses(d: np.ndarray, n_total: int, *, bin_m: float = 0.01, min_share: float = 0.1,
                     max_abs_m: float = np.inf, max_guesses: int = 3) -> list[float]:
    """Offsets [m] along the look axis at which at least ``min_share`` of ``n_total`` points lie: peaks
    of the histogram of ``d`` (``bin_m`` bins, three-bin sums), most points first, each the median of
    the offsets within 1.5 bins, at most ``max_abs_m`` from zero and two bins apart."""
    d = d[np.isfinite(d) & (np.abs(d) <= max_abs_m + 2 * bin_m)]
    if d.size == 0:
        return []
    edges = np.arange(d.min() - 2 * bin_m, d.max() + 3 * bin_m, bin_m)
    h3 = np.convolve(np.histogram(d, edges)[0].astype(float), np.ones(3), mode="same")
    centres = 0.5 * (edges[:-1] + edges[1:])
    peaks = [i for i in range(len(h3)) if h3[i] >= min_share * n_total
             and h3[i] >= h3[max(i - 1, 0)] and h3[i] >= h3[min(i + 1, len(h3) - 1)]]
    out: list[float] = []
    for i in sorted(peaks, key=lambda i: -h3[i]):
        m = float(np.median(d[np.abs(d - centres[i]) <= 1.5 * bin_m]))
        if abs(m) <= max_abs_m and all(abs(m - o) > 2 * bin_m for o in out):
            out.append(m)
    return out[:max_guesses]


def _median_finite(d: np.ndarray) -> np.ndarray:
    """Median of the finite entries of each row of ``d`` (0 for a row without any); rows that are all
    finite (most) by ``np.median``, the same order statistic as ``np.nanmedian`` without its per-row loop."""
    fin = np.isfinite(d)
    out = np.zeros(d.shape[0])
    full = fin.all(axis=1)
    if full.any():
        out[full] = np.median(d[full], axis=1)
    some = fin.any(axis=1) & ~full
    if some.any():
        out[some] = np.nanmedian(np.where(fin[some], d[some], np.nan), axis=1)
    return out


def _observed(info: np.ndarray, rel: float = 1e-9) -> np.ndarray:
    """Orthonormal basis (z coordinates) of the directions ``info`` constrains."""
    lam, V = np.linalg.eigh(info / np.outer(_D, _D))
    return V[:, lam > rel * max(float(lam.max()), 1e-300)]


def _slide(result: MatchResult, cov_z: np.ndarray, c_B: np.ndarray, surface_only: bool = False):
    """``(B, sig, Gw)`` at ``result.T_TB`` (step 3): offsets ``z = B s`` for centroid shifts ``s`` (2,)
    [m] along the principal axes of their prior conditioned on the directions ``result`` observed,
    the standard deviations ``sig`` (2,) [m] along those axes, and ``Gw`` (2, 6) with ``s = Gw z``.
    ``surface_only``: condition only on what ``result`` says with the translations along the surface
    marginalised out (standoff, tilts), so that a feature the surface fit caught from a wrong start
    does not narrow the search along the surface to the wrong copy."""
    T = result.T_TB
    a = T[:3, 2]
    E = np.linalg.svd(np.eye(3) - np.outer(a, a))[0][:, :2]
    G = E.T @ np.hstack([np.eye(3), -T[:3, :3] @ frames.skew(c_B) / MATCH_ROT_SCALE_M])
    # surface_only: the translations along the surface marginalised out of the fit's information first
    U = _observed(_marginalise(result.info, np.vstack([E, np.zeros((3, 2))])) if surface_only else result.info)
    cov_c = cov_z - cov_z @ U @ np.linalg.solve(U.T @ cov_z @ U, U.T @ cov_z) if U.shape[1] else cov_z
    S = G @ cov_c @ G.T
    lam, W = np.linalg.eigh(0.5 * (S + S.T))
    B = cov_c @ G.T @ np.linalg.pinv(S, rcond=1e-9, hermitian=True) @ W
    return B, np.sqrt(np.maximum(lam, 0.0)), W.T @ G


def _scores(model, pts_B, T: np.ndarray, B: np.ndarray, s: np.ndarray, o_B, tau_m: float):
    """Scores of the poses ``T ⊕ B s_k`` (each set back onto the surface along its look axis first:
    the linear slide leaves a cylinder by s²/2R) and those poses."""
    return surface_scores(model, pts_B, [shifted(T, B @ x / _D) for x in s], o_B, tau_m)


def surface_scores(model, pts_B: np.ndarray, poses: list, o_B, tau_m: float, *, set_back: bool = True):
    """Scores (:func:`fit_score`) of the body points ``pts_B`` at each pose ``T_TB`` of ``poses``, each
    pose first set back onto the surface along its look axis by the median sight offset (the poses
    are moved in place; ``set_back=False``: scored where they are), and those poses."""
    d = sight_offsets(model, pts_B, poses, o_B)
    if not set_back:
        return fit_score(d, tau_m)[0], poses
    shift = _median_finite(d)
    for P, dz in zip(poses, shift):
        P[:3, 3] += dz * P[:3, 2]
    return fit_score(d - shift[:, None], tau_m)[0], poses


def _grid(half: np.ndarray, step: float) -> np.ndarray:
    """Points ``(K, 2)`` of a grid of spacing ``step`` [m] over ``±half`` (2,) [m]."""
    k = np.floor(half / step + 0.5).astype(int)
    a, b = np.meshgrid(np.arange(-k[0], k[0] + 1), np.arange(-k[1], k[1] + 1), indexing="ij")
    return step * np.column_stack([a.ravel(), b.ravel()]).astype(float)


def acquire(model: ShapeQueries, pts_B, T_TB0, cov_T, *, match_kwargs: dict | None = None, n_sigma: float = 2.5,
            step_m: float = 0.02, max_hypotheses: int = 600, n_refine: int = 4, tau_m: float = 0.003,
            min_share: float = 0.9, margin: float = 0.05, same_m: float = 0.01, score_points: int = 300,
            standoff_share: float = 0.1, fit_gate_m: float = 0.02, levels: int = 3,
            res_m: float = 0.005, pin_sigma_m: float | None = None, max_lift_m: float = 0.3) -> Acquisition:
    """Match body points ``pts_B`` (N, 3) [m] to ``model`` (``closest`` and ``cast_rays``) from guesses
    spanning the prior pose ``T_TB0`` (4×4) with covariance ``cov_T`` (6×6 of ``[dp_T (m), dtheta_B
    (rad)]``); the steps are in the module docstring.

    ``match_kwargs`` go to every :func:`match_scan` (``reject_m`` becomes ``fit_gate_m`` [m] for the
    surface fits); ``step_m`` [m] is the grid spacing of the centroid shift (about a feature's width:
    from within half of it the matcher converges), widened to keep each standoff guess within
    ``max_hypotheses``; ``tau_m`` [m] the fit tolerance; ``margin`` the score a rival must lose by;
    ``same_m`` [m] (z units) the difference in observed directions below which two solutions are one;
    ``score_points`` the subsample scored per guess; ``standoff_share`` the share a standoff peak needs;
    ``pin_sigma_m`` [m] the σ a direction pinned by the search gets (default ``res_m``); ``max_lift_m`` [m]
    the highest raised surface (above the one the prior's lines of sight end on) the points may lie on.
    Raises ``ValueError`` for malformed input.
    """
    pts = np.asarray(pts_B, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0 or not np.isfinite(pts).all():
        raise ValueError(f"acquire: pts_B must be finite (N>0, 3), got shape {pts.shape}")
    T0 = np.asarray(T_TB0, dtype=float)
    if T0.shape != (4, 4) or not np.isfinite(T0).all():
        raise ValueError(f"acquire: T_TB0 must be a finite 4x4 transform, got shape {T0.shape}")
    cov = np.asarray(cov_T, dtype=float)
    if cov.shape != (6, 6) or not np.isfinite(cov).all() or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() <= 0:
        raise ValueError(f"acquire: cov_T must be a finite positive definite 6x6 matrix, got shape {cov.shape}")
    for name, v in (("n_sigma", n_sigma), ("step_m", step_m), ("tau_m", tau_m), ("margin", margin),
                    ("same_m", same_m), ("fit_gate_m", fit_gate_m), ("max_lift_m", max_lift_m)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"acquire: {name} must be > 0, got {v!r}")
    kw = {"max_iter": 30, **(match_kwargs or {})}
    cov_z = cov * np.outer(_D, _D)
    n = pts.shape[0]
    sub = pts[(np.arange(min(score_points, n)) * n) // min(score_points, n)]
    c_B = pts.mean(axis=0)
    a0 = T0[:3, 2]
    sig_a = float(np.sqrt(a0 @ cov[:3, :3] @ a0))
    o_B = np.asarray(kw.get("view_origin_B", np.zeros(3)), dtype=float)
    o_B = o_B if o_B.shape == (3,) else o_B.mean(axis=0)

    # 1. standoff guesses; if none, from the surfaces behind the first ones (a rail's shadow); if none, as
    # far as the prior spreads the offsets along the lines of sight (wider where the stripe meets the
    # surface aslant)
    max_abs = n_sigma * sig_a + 2.0 * fit_gate_m
    d0, sig_d = _prior_offsets(model, pts, T0, o_B, cov)
    guesses = standoff_guesses(d0, n, min_share=standoff_share, max_abs_m=max_abs)
    if not guesses:
        guesses = standoff_guesses(_offsets_behind(model, pts, T0, o_B, d0, max_abs), n, min_share=standoff_share,
                                   max_abs_m=max_abs)
    if not guesses and sig_d > sig_a:
        max_abs = n_sigma * sig_d + 2.0 * fit_gate_m
        guesses = standoff_guesses(d0, n, min_share=standoff_share, max_abs_m=max_abs)
    lifts = [0.0] * len(guesses)
    if not guesses:  # points on a raised surface (a rail top) that the prior put elsewhere: the surface below
        # them fits the tilts, and the search along the surface runs at the prior's standoff
        guesses = [m for m in standoff_guesses(d0, n, min_share=standoff_share, max_abs_m=max_lift_m) if m > max_abs]
        lifts = guesses
    # 2.-3. surface fit from each guess, coarse grid along the surface, then a finer one around its best cells
    starts: list = []
    n_hyp = 0
    fit_starts = [T0.copy() for _ in guesses]
    for Tg, m in zip(fit_starts, guesses):
        Tg[:3, 3] += m * a0
    fits = match_scans(model, pts, fit_starts, **{**kw, "reject_m": fit_gate_m})  # one query per iteration
    for fit, lift in zip(fits, lifts):
        if fit.n_inliers == 0:
            continue
        if lift:
            T = fit.T_TB.copy()
            T[:3, 3] -= lift * a0
            fit = replace(fit, T_TB=T)
        for surface_only in (False, True):  # conditioned on all the fit observed, and on its surface part
            B, sig, _ = _slide(fit, cov_z, c_B, surface_only=surface_only)
            step = step_m
            while len(s := _grid(n_sigma * sig, step)) > max_hypotheses:
                step *= 1.25
            sc, poses = _scores(model, sub, fit.T_TB, B, s, o_B, tau_m)
            n_hyp += len(s)
            cells: list[int] = []  # the best cells at least two steps apart, each searched down the levels
            for i in np.argsort(sc):
                if all(np.linalg.norm(s[i] - s[j]) >= 2.0 * step for j in cells):
                    cells.append(int(i))
                if len(cells) == n_refine:
                    break
            # each cell searched down the levels: a 5 x 5 grid at a fifth of the spacing around its best so
            # far, the cells' grids scored in one cast per level (each cell's search is its own)
            x = [s[i] for i in cells]
            best_sc = [sc[i] for i in cells]
            best_T = [poses[i] for i in cells]
            h = step
            for _ in range(levels - 1):
                h /= 5.0
                g = _grid(np.full(2, 2.0 * h), h)
                xs = np.concatenate([xc + g for xc in x])  # never empty: cells holds the grid's best
                sc2, poses2 = _scores(model, sub, fit.T_TB, B, xs, o_B, tau_m)
                n_hyp += len(xs)
                for c in range(len(x)):
                    k = c * len(g) + int(np.argmin(sc2[c * len(g):(c + 1) * len(g)]))
                    if sc2[k] < best_sc[c]:
                        x[c], best_sc[c], best_T[c] = xs[k], sc2[k], poses2[k]
            starts += [(float(b), T) for b, T in zip(best_sc, best_T)]
    if not starts:
        return Acquisition(None, (), 0, 0, "no standoff guess: no surface within the prior along the look axis")

    # 4. refine the best guesses and decide
    picked: list = []  # the best starts, distinct (the two grids often find the same cell)
    for _, T in sorted(starts, key=lambda h: h[0]):
        if all(np.linalg.norm(_D * pose_difference(T, P)) > same_m for P in picked):
            picked.append(T)
        if len(picked) == n_refine:
            break
    starts = picked
    results = [r for r in match_scans(model, pts, starts, **kw) if r.n_inliers > 0]
    if not results:
        return Acquisition(None, (), 0, n_hyp, "no guess converged")
    if any(lifts):  # from a raised surface's guess the match can slide down onto the surface below (the
        # standoff 0.125 m off): a solution the prior rules out along the look axis is dropped
        results = [r for r in results if abs(a0 @ (r.T_TB[:3, 3] - T0[:3, 3])) <= max_abs]
        if not results:
            return Acquisition(None, (), 0, n_hyp, "every solution lies outside the prior along the look axis")
    score, share, rms = fit_score(sight_offsets(model, pts, [r.T_TB for r in results], o_B), tau_m)
    cands = sorted((Candidate(float(a), float(b), float(c), r) for a, b, c, r in zip(score, share, rms, results)),
                   key=lambda c: c.score)
    best = cands[0]
    if not best.result.converged:  # the matcher's limit cut it short: once more from where it stopped
        again = match_scan(model, pts, best.result.T_TB, **kw)
        if not again.converged:
            return Acquisition(None, tuple(cands), 0, n_hyp, f"best guess did not converge: {again.reason}")
        sc1, sh1, rm1 = fit_score(sight_offsets(model, pts, [again.T_TB], o_B), tau_m)
        best = Candidate(float(sc1[0]), float(sh1[0]), float(rm1[0]), again)
        cands = sorted([best] + cands[1:], key=lambda c: c.score)
    # directions the search resolved that the matcher's point-to-plane information does not carry (a
    # rail's edges): the fit worsens by `margin` a distance res_m away on both sides; known to res_m
    B, sig, Gw = _slide(best.result, cov_z, c_B)
    info = best.result.info / np.outer(_D, _D)
    for j in np.flatnonzero(sig > res_m):
        e = np.zeros((3, 2))
        e[:, j] = (-res_m, 0.0, res_m)
        sc3 = _scores(model, pts, best.result.T_TB, B, e, o_B, tau_m)[0]
        if min(sc3[0], sc3[2]) >= sc3[1] + margin:
            info = info + np.outer(Gw[j], Gw[j]) / (res_m if pin_sigma_m is None else pin_sigma_m) ** 2
    info = info * np.outer(_D, _D)
    U = _observed(info)
    distinct = [best]
    for c in cands[1:]:
        if all(np.linalg.norm(U.T @ (_D * pose_difference(o.result.T_TB, c.result.T_TB))) > same_m for o in distinct):
            distinct.append(c)
    if best.share < min_share:
        return Acquisition(None, tuple(distinct), 0, n_hyp, f"best guess fits {best.share:.0%} of the points "
                           f"within {tau_m * 1e3:.1f} mm (< {min_share:.0%})")
    rivals = [c for c in distinct[1:] if c.score < best.score + margin]
    if rivals:
        A = np.column_stack([U @ (U.T @ (_D * pose_difference(best.result.T_TB, c.result.T_TB))) for c in rivals])
        Q, sv, _ = np.linalg.svd(A, full_matrices=False)
        info = _marginalise(info, Q[:, sv > same_m])
    resolved = _observed(info).shape[1] if np.abs(info).max() > 0 else 0
    if resolved == 0:
        return Acquisition(None, tuple(distinct), 0, n_hyp, f"ambiguous: {len(rivals)} rival(s) fit as well")
    why = "ok" if not rivals else f"ok, {U.shape[1] - resolved} direction(s) ambiguous with {len(rivals)} rival(s)"
    return Acquisition(replace(best.result, info=info), tuple(distinct), resolved, n_hyp, why)


def _marginalise(info: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Information ``[dp, dtheta]`` left when the z-directions ``Q`` (orthonormal columns) are
    marginalised out: the Schur complement of their block, in the directions orthogonal to them."""
    Lz = info / np.outer(_D, _D)
    K = np.linalg.svd(np.eye(6) - Q @ Q.T)[0][:, : 6 - Q.shape[1]]
    Lkk, Lka, Laa = K.T @ Lz @ K, K.T @ Lz @ Q, Q.T @ Lz @ Q
    Lm = Lkk - Lka @ np.linalg.pinv(Laa, rcond=1e-9, hermitian=True) @ Lka.T
    out = (K @ Lm @ K.T) * np.outer(_D, _D)
    return 0.5 * (out + out.T)
