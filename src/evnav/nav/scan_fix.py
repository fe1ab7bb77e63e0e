"""From one scan window to a pose fix: assemble, match (or acquire), verify, assembly sensitivity.

A pure stage: it reads the profiles, the predicted poses at their times and the prior at the scan's
reference time, and returns what the window gives (:class:`ScanOutcome`); the filter is not touched.
The navigator (:mod:`evnav.nav.navigator`) schedules the outcome for when the matcher would be done and
fuses it then (:mod:`evnav.nav.fusion`).

- the profiles go into the body frame at ``t_ref`` with the predicted relative motion
  (:func:`evnav.nav.scan.assemble_scan`, paper §2.1);
- the scan is matched from the prediction (:func:`evnav.nav.matching.match_scan`) and the directions
  it claims are verified from starts a prior σ away (:func:`evnav.nav.verify.verify_match`); when the
  prior is wider than the matcher's basin, or the navigator is lost, it is acquired from guesses
  spanning the prior (:func:`evnav.nav.acquire.acquire`), and the fix may pass the filter's ambiguity
  guard;
- the fix carries how it moves with the prediction's errors (:mod:`evnav.nav.assembly_error`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from evnav import frames
from evnav.messages import IDX_P, IDX_TH, FixReport, LaserProfile, PoseFix
from evnav.nav.acquire import acquire, fit_score, sight_offsets
from evnav.nav.assembly_error import assembly_sensitivity
from evnav.nav.matching import match_scan, to_pose_fix
from evnav.nav.scan import assemble_scan
from evnav.nav.shape import ShapeQueries
from evnav.nav.strapdown import NominalState
from evnav.nav.verify import verify_match


@dataclass(frozen=True, slots=True)
class ScanOutcome:
    """What one scan window gives: ``out`` a fix to fuse or the report of why there is none,
    ``extra`` what the report of the fix adds (acquisition, verification, match statistics),
    ``bypass`` the fix was acquired (its ambiguity ruled out: it may pass the filter's guard)."""

    out: PoseFix | FixReport
    extra: dict
    bypass: bool = False


def no_fix(t: float, reason: str, n: int) -> FixReport:
    """The report of a window at ``t`` [s] that gave no fix, with ``n`` points."""
    return FixReport(t=t, accepted=False, reason=reason, nis=float("nan"), dof=0, n_points=int(n), observed=0)


def pose_prior_T(P: np.ndarray, C_TO: np.ndarray) -> np.ndarray:
    """Prior covariance (6x6) of the pose ``[dp_T, dtheta_B]`` a match starts from, of the filter's
    error-state covariance ``P`` (layout ``messages.IDX_*``) and the rotation ``C_TO``."""
    i6 = np.r_[np.arange(P.shape[0])[IDX_P], np.arange(P.shape[0])[IDX_TH]]
    G = np.eye(6)
    G[:3, :3] = C_TO  # [dp_T, dtheta_B] = G [dp_O, dtheta_B]
    return G @ P[np.ix_(i6, i6)] @ G.T


def centroid_sigma(P_T: np.ndarray, T_TB: np.ndarray, c_B: np.ndarray) -> float:
    """Prior standard deviation [m] of the scan centroid ``c_B`` (B), largest direction, from the pose
    prior ``P_T`` (:func:`pose_prior_T`) at ``T_TB``."""
    J = np.hstack([np.eye(3), -T_TB[:3, :3] @ frames.skew(c_B)])  # p + C exp(dθ) c ≈ p + C c − C [c]× dθ
    return float(np.sqrt(np.linalg.eigvalsh(J @ P_T @ J.T)[-1]))


def scan_fix(model: ShapeQueries, profiles: list[LaserProfile], poses: list, x: NominalState, P_T: np.ndarray,
             T_OT: np.ndarray, T_BS: np.ndarray, *, lost: bool, max_points: int, match_kwargs: dict,
             acquire_sigma_m: float, acquire_kwargs: dict, verify_sigma_m: float, info_rot_scale_m: float,
             info_eig_min: float, assembly_errors: bool, verify_pick_m: float = 0.015,
             verify_pick_margin: float = 0.05, sight_share_min: float = 0.0) -> ScanOutcome:
    """The outcome of the scan of ``profiles`` (``poses[i] = (p_O, q_OB)`` the predicted pose at
    ``profiles[i].t``), referred to the estimate ``x`` (its time ``x.t`` [s] is the fix's), with the
    pose prior ``P_T`` (:func:`pose_prior_T`). ``T_OT`` the target's pose in O, ``T_BS`` the sensor
    mount. Acquired when ``lost`` or when the prior σ of the scan centroid exceeds
    ``acquire_sigma_m`` [m]; verified where the prior σ exceeds ``verify_sigma_m`` [m] > 0 (0: not
    verified; ``info_rot_scale_m`` [m], ``info_eig_min`` [1/m^2] as the filter scales the information);
    ``max_points`` the scan's size; ``assembly_errors``: the fix carries its assembly sensitivity.
    ``verify_pick_m`` [m] > 0 (with ``verify_sigma_m`` > 0): an acquired pick is verified too, from
    the pick moved by at most this along each direction it claims; the match from there must take
    back half of it (docs/survey.md, sec. 8), or the acquisition's score of the points must worsen by
    ``verify_pick_margin`` [-] at both shifted starts (0: no score check); 0: acquired picks are not verified.
    ``sight_share_min`` [-]: a tracking match is refused when fewer of its points than this share lie within
    the acquisition's ``tau_m`` of where the sensor's lines of sight at the matched pose first meet the model
    (:func:`evnav.nav.acquire.sight_offsets`): points the model says the sensor cannot see from there, as
    when a rail seen at one edge is matched at its other (docs/navigation.md, sec. 4); 0: not checked.
    The keyword dictionaries go to :func:`match_scan` and :func:`acquire`."""
    t_ref = x.t
    pts_B, _, t_pts = assemble_scan(profiles, poses, t_ref, x.p_O, x.q_OB, T_BS, max_points=max_points,
                                    with_times=True)
    T_TB = frames.transform_inv(T_OT) @ frames.transform(frames.quat_to_dcm(x.q_OB), x.p_O)
    extra: dict = {}
    acquiring = lost or centroid_sigma(P_T, T_TB, pts_B.mean(axis=0)) > acquire_sigma_m
    if acquiring:
        acq = acquire(model, pts_B, T_TB, P_T, match_kwargs=match_kwargs, **acquire_kwargs)
        extra = {"acquired": True, "hypotheses": acq.n_hypotheses, "resolved": acq.resolved,
                 "candidates": len(acq.candidates)}
        result = acq.result
        point_info = acq.candidates[0].result.info if acq.candidates else None  # the pick's own match's
        if result is None:
            return ScanOutcome(no_fix(t_ref, f"acquire: {acq.reason}", pts_B.shape[0]), extra)
        if verify_sigma_m > 0.0 and verify_pick_m > 0.0:  # the pick's directions must pull the matcher back
            result, extra["verify"] = verify_match(
                model, pts_B, result.T_TB, result, P_T, match_kwargs=match_kwargs, info_rot_scale_m=info_rot_scale_m,
                info_eig_min=info_eig_min, min_sigma_m=verify_sigma_m, max_shift_m=verify_pick_m, min_pull=0.5,
                score_margin=verify_pick_margin, score_tau_m=acquire_kwargs.get("tau_m", 3e-3))
    else:
        result = match_scan(model, pts_B, T_TB, **match_kwargs)
        if not result.converged:
            return ScanOutcome(no_fix(t_ref, f"match: {result.reason}", pts_B.shape[0]), {})
        if sight_share_min > 0.0:
            share = float(fit_score(sight_offsets(model, pts_B, [result.T_TB], T_BS[:3, 3]),
                                    acquire_kwargs.get("tau_m", 3e-3))[1][0])
            if share < sight_share_min:
                return ScanOutcome(no_fix(t_ref, f"sight lines: {share:.0%} of the points where the model lets the "
                                                 f"sensor see them (< {sight_share_min:.0%})", pts_B.shape[0]), {})
        if verify_sigma_m > 0.0:
            result, extra["verify"] = verify_match(
                model, pts_B, T_TB, result, P_T, match_kwargs=match_kwargs,
                info_rot_scale_m=info_rot_scale_m, info_eig_min=info_eig_min, min_sigma_m=verify_sigma_m)
    if not acquiring:
        point_info = result.info
    fix = to_pose_fix(result, T_OT, t_ref)
    if assembly_errors:
        C_BO = frames.quat_to_dcm(x.q_OB).T
        # the matcher's solution moves with the assembly's errors through its own point-to-plane
        # information, not the acquisition's pins: along a pinned direction the points do not pull, and
        # the pin's small information would amplify (Lambda^+) a shift the matcher never makes
        sens = assembly_sensitivity(model, pts_B, t_pts - t_ref, replace(result, info=point_info), C_BO @ x.v_O,
                                    C_BO, T_OT, sigma_m=match_kwargs.get("sigma_m", 5e-4),
                                    huber_m=match_kwargs.get("huber_m", 5e-3))
        fix = replace(fix, sens=sens)
    extra.update(rms_m=float(result.rms_m), iterations=int(result.iterations), n_inliers=int(result.n_inliers))
    return ScanOutcome(fix, extra, bypass=acquiring)
