"""Verify a tracking match against wrong local minima by matching again from other starts.

A feature pulls the match only once its points overlap it: with the prior a centimetre off along
the surface, the match can converge at the prior in a direction it reports as observed, and its
innovation is then near zero, so no gate can see it (docs/navigation.md, sec. 3, part 4). For each
direction the match claims and along which the prior is wide (``sigma_prior > min_sigma_m``), the
scan is matched again from the prior's estimate moved by ``±s`` along that direction, ``s = k
sigma_prior`` or a cap (with the prior's correlations: ``dx = ±s P u / sigma_prior^2``). The
direction is verified when both converge within ``max(tol_m, 3 sigma_match)`` of the first match
along it (``sigma_match`` from the match's own information); a direction that is not verified is
removed from the fix's information, so the filter keeps its prior there (docs/navigation.md,
sec. 4). An acquired pick is checked the same way from the pick itself (docs/survey.md, sec. 8),
where the match must also take back a share of the shift; a direction that it does not take back
is kept when the points themselves tell the shifted poses from the pick: the acquisition's score
(:func:`evnav.nav.acquire.surface_scores`, truncated sight offsets) worsens by a margin on both
sides. That keeps a rail's edge (points fall off its top; point-to-plane matching does not pull
along it) and drops a smooth cylinder's axis (nothing changes along it).

Coordinates as in :mod:`evnav.nav.matching`: ``[dp_T, dtheta_B]``; a direction is a row
``u = v^T D`` with ``v`` a unit eigenvector of the information scaled by
``D = diag(1, 1, 1, L, L, L)`` (``L = info_rot_scale_m``): :func:`evnav.nav.updates.scaled_directions`,
the directions of the pose update.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from evnav.nav.acquire import surface_scores
from evnav.nav.matching import MATCH_ROT_SCALE_M, MatchResult, match_scans, pose_difference, shifted
from evnav.nav.shape import ShapeQueries
from evnav.nav.updates import INFO_ROT_SCALE_M, scaled_directions


def verify_match(model: ShapeQueries, pts_B: np.ndarray, T_prior: np.ndarray, result: MatchResult, P_T: np.ndarray, *,
                 match_kwargs: dict | None = None, info_rot_scale_m: float = INFO_ROT_SCALE_M, info_eig_min: float = 100.0,
                 min_sigma_m: float = 3e-3, k: float = 1.0, tol_m: float = 1e-3, max_shift_m: float = np.inf,
                 min_pull: float = 0.0, score_margin: float = 0.0, score_tau_m: float = 3e-3) -> tuple[MatchResult, dict]:
    """``(result with the unverified directions removed from its information, report)``.

    ``T_prior`` (4x4) the prior pose the first match started from, ``result`` that match (converged),
    ``P_T`` (6x6) the prior covariance of ``[dp_T, dtheta_B]``; directions as in the pose update
    (``info_rot_scale_m`` [m], ``info_eig_min`` [1/m^2]). ``report``:
    ``checked``, ``dropped`` and ``scored`` (numbers of directions; ``scored``: kept by the score)
    and ``matches`` (extra matches run).

    ``max_shift_m`` [m] caps each start's shift (an acquired pick is checked from the pick itself
    moved by at most the tracking matcher's basin); ``min_pull`` [-] is the share of the shift the
    match from there must take back: a direction the points do not pull along (a smooth cylinder's
    axis, where an acquisition pin or a few tilted facets claim it) keeps the start's offset and is
    dropped, however small the tolerance ``max(tol_m, 3 sigma_match)`` makes it look.
    ``score_margin`` [-] > 0: a direction that fails is kept if the score of the points (truncated at
    ``score_tau_m`` [m], sight offsets from the view origin ``match_kwargs["view_origin_B"]``) at both
    shifted starts is worse than at ``result`` by at least this (0: no such check). The starts are
    scored where they are, not set back onto the surface: a standoff the matcher takes back only
    part of (its weak pitch along a narrow scan stays at the start) is confirmed by every point.
    """
    for name, v in (("info_rot_scale_m", info_rot_scale_m), ("info_eig_min", info_eig_min), ("k", k), ("tol_m", tol_m)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"verify_match {name}={v!r} must be positive")
    if not (max_shift_m > 0 and 0.0 <= min_pull < 1.0):
        raise ValueError(f"verify_match max_shift_m={max_shift_m!r} must be > 0 and min_pull={min_pull!r} in [0, 1)")
    if not (np.isfinite(score_margin) and score_margin >= 0 and np.isfinite(score_tau_m) and score_tau_m > 0):
        raise ValueError(f"verify_match score_margin={score_margin!r} must be >= 0 and score_tau_m={score_tau_m!r} > 0")
    if not (np.isfinite(min_sigma_m) and min_sigma_m >= 0):
        raise ValueError(f"verify_match min_sigma_m={min_sigma_m!r} must be >= 0")
    P_T = np.asarray(P_T, dtype=float)
    if P_T.shape != (6, 6) or not np.isfinite(P_T).all():
        raise ValueError(f"verify_match P_T has shape {P_T.shape} or is not finite; expected a finite 6x6 matrix")
    d, lam, V = scaled_directions(result.info, info_rot_scale_m)
    info = result.info.copy()
    report = {"checked": 0, "dropped": 0, "scored": 0, "matches": 0}
    o_B = np.asarray((match_kwargs or {}).get("view_origin_B", np.zeros(3)), dtype=float).reshape(-1, 3).mean(axis=0)
    checks = []  # (lambda, u, tol, its two starts) of each direction to check
    for lk, v in zip(lam, V.T):
        if lk < info_eig_min:
            continue
        u = v * d
        Pu = P_T @ u
        sig_p = float(np.sqrt(u @ Pu))
        if not sig_p > min_sigma_m:
            continue
        shift = min(k * sig_p, max_shift_m)
        tol = max(tol_m, 3.0 / np.sqrt(lk))
        if min_pull > 0.0:
            tol = min(tol, (1.0 - min_pull) * shift)
        starts = [shifted(T_prior, sign * (shift / (k * sig_p)) * k * Pu / sig_p) for sign in (1.0, -1.0)]
        checks.append((lk, u, tol, starts))  # u·dx = ±shift; exactly ±k Pu/σ_p uncapped
    # the starts matched together, one closest-point query per iteration for all (issue 12 sec. 1): the
    # first start of every direction, then the second of those the first agreed on (as one by one)
    def matched(starts: list) -> list:
        return match_scans(model, pts_B, starts, **(match_kwargs or {})) if starts else []

    def agrees(alt, u, tol) -> bool:
        return bool(alt.converged and abs(u @ pose_difference(result.T_TB, alt.T_TB)) <= tol)

    first = [agrees(alt, u, tol) for alt, (_, u, tol, _) in zip(matched([c[3][0] for c in checks]), checks)]
    again = [j for j, ok in enumerate(first) if ok]
    second = dict(zip(again, matched([checks[j][3][1] for j in again])))
    report["checked"], report["matches"] = len(checks), len(checks) + len(again)
    for j, (lk, u, tol, starts) in enumerate(checks):
        agree = first[j] and agrees(second[j], u, tol)
        if not agree and score_margin > 0.0:  # the points tell the shifted poses apart: a rail's edge
            sc = surface_scores(model, pts_B, [result.T_TB] + starts, o_B, score_tau_m, set_back=False)[0]
            agree = bool(min(sc[1], sc[2]) >= sc[0] + score_margin)
            report["scored"] += int(agree)
        if not agree:
            report["dropped"] += 1
            info -= lk * np.outer(u, u)  # info = D info_s D: lambda v v^T out of info_s
    if report["dropped"]:
        info = 0.5 * (info + info.T)
        result = replace(result, info=info, eigvals=_normalised_eigvals(result, info))
    return result, report


def _normalised_eigvals(result: MatchResult, info: np.ndarray) -> np.ndarray:
    """``result.eigvals`` (normalised, :class:`MatchResult`) of the information ``info`` left: the
    normalised matrix is ``S info S`` times a constant, recovered from the match's own."""
    s = np.array([1.0, 1.0, 1.0, 1.0 / MATCH_ROT_SCALE_M, 1.0 / MATCH_ROT_SCALE_M, 1.0 / MATCH_ROT_SCALE_M])
    full = np.linalg.eigvalsh(result.info * np.outer(s, s))
    scale = result.eigvals[-1] / full[-1] if full[-1] > 0 else 0.0
    return np.clip(scale * np.linalg.eigvalsh(info * np.outer(s, s)), 0.0, None)
