"""Measurement updates of the error-state EKF (paper eq. 11-13): the gated Kalman update with the
ESKF reset, and the projected pose-fix update (docs/conventions.md, sec. 8).

Error state as in :mod:`evnav.nav.eskf`: ``[dp_O, dv_O, dtheta_B, db_a, db_g]`` (15) and, in the
navigator's filter, the fix-error states after them (``IDX_FIX``: the six a fix measures, then
their rates with a second-order model).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.linalg.lapack import dpotrs as _dpotrs
from scipy.stats import chi2

from evnav.frames import log_quat, quat_conj, quat_mul
from evnav.messages import IDX_BA, IDX_BG, IDX_P, IDX_TH, IDX_V, N_ERR, PoseFix
from evnav.nav import strapdown as sd

IDX_FIX = slice(N_ERR, N_ERR + 6)  # fix-error states [position O; attitude B] of the augmented filter
INFO_ROT_SCALE_M = 0.5  # rotation→length [m] of fix information in pose updates: lever arm to the points (conventions.md sec. 8)


@lru_cache(maxsize=128)
def chi2_gate(prob: float, dof: int) -> float:
    """Chi-square quantile: the NIS gate for ``dof`` degrees of freedom at probability ``prob``."""
    return float(chi2.ppf(prob, dof))


@lru_cache(maxsize=8)
def _eye(n: int) -> np.ndarray:
    """The identity ``n x n``, read-only (an update per accelerometer block and per fix needs two)."""
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


def inject(nominal: sd.NominalState, dx: np.ndarray) -> sd.NominalState:
    """Nominal ⊕ error: additive for p, v, biases; ``q <- q ⊗ exp(dtheta)`` (Solà 2017, eq. 283), the
    quaternion on floats (:func:`frames.exp_quat`'s formula)."""
    qw, qx, qy, qz = nominal.q_OB.tolist()
    q = sd.qmul_floats(qw, qx, qy, qz, *sd.expq_floats(*dx[IDX_TH].tolist()))
    m = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        m = -m
    return sd.NominalState(nominal.t, nominal.p_O + dx[IDX_P], nominal.v_O + dx[IDX_V],
                           np.array([q[0] / m, q[1] / m, q[2] / m, q[3] / m]), nominal.b_a + dx[IDX_BA],
                           nominal.b_g + dx[IDX_BG])


def error_state(nominal: sd.NominalState, truth: sd.NominalState) -> np.ndarray:
    """``truth ⊖ nominal`` (15,): the error state that :func:`inject` would add to reach the truth."""
    pw, px, py, pz = nominal.q_OB.tolist()  # quat_mul(quat_conj(q^), q) on floats: the same operations
    return np.concatenate([truth.p_O - nominal.p_O, truth.v_O - nominal.v_O,
                           log_quat(quat_mul((pw, -px, -py, -pz), truth.q_OB.tolist())),
                           truth.b_a - nominal.b_a, truth.b_g - nominal.b_g])


def pose_residual(nominal: sd.NominalState, p_fix: np.ndarray, q_fix: np.ndarray) -> np.ndarray:
    """``z = [p_fix - p^, log(q^* ⊗ q_fix)]`` (6,); ``z ≈ H dx`` with ``H`` selecting ``[dp, dtheta]``."""
    return np.concatenate([p_fix - nominal.p_O, log_quat(quat_mul(quat_conj(nominal.q_OB), q_fix))])


def _kalman_update(nominal, P, y, H, R, gate_prob, M=None):
    """Gated EKF update (eq. 11-13) with Joseph covariance and the ESKF reset. ``y = z - H 0``.

    ``P`` is 15x15 or, with the fix-error states, larger (``dx`` as long; :func:`inject` takes its
    first 15). ``M = E[dx v^T]`` (nxk): correlation of the prior error with the measurement noise ``v``
    (docs/conventions.md, sec. 10; Simon 2006, sec. 7.1), None for none. Returns
    ``(nominal, P, report, A)`` with ``A = G (I - K H)`` the map of the prior error onto the new one
    (None when gated); ``report`` carries the innovation covariance ``S``. The accelerometer update
    takes :func:`kalman_update3` instead (the same, to rounding, in fewer numpy calls).
    """
    k = y.shape[0]
    C = P @ H.T if M is None else P @ H.T + M  # cov(dx, z)
    S = H @ C + R if M is None else H @ C + (H @ M).T + R  # H P H^T + H M + M^T H^T + R
    S = 0.5 * (S + S.T)
    np.linalg.cholesky(S)  # LinAlgError unless S is positive definite
    W = np.linalg.solve(S, np.column_stack([y, C.T]))  # [S^-1 y, S^-1 C^T]
    nis = float(y @ W[:, 0])
    gate = chi2_gate(gate_prob, k)
    rep = {"nis": nis, "dof": k, "gate": gate, "S": S, "H": H, "y": y}
    if not nis <= gate:
        return nominal, P, {**rep, "accepted": False, "reason": f"gated: NIS {nis:.3g} > {gate:.3g} ({k} dof)"}, None
    K = W[:, 1:].T  # eq. 11: K = C S^-1 (= P H^T S^-1 without correlation)
    dx = K @ y  # eq. 12
    # eq. 13 in Joseph form, (I - KH) P (I - KH)^T + K R K^T [- (I - KH) M K^T - K M^T (I - KH)^T]:
    # stays symmetric positive definite for any gain and under rounding; the short form (I - KH) P does
    # not when a fix is far more precise than the prior (mm fixes on cm priors).
    IKH = _eye(P.shape[0]) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    if M is not None:
        X = IKH @ M @ K.T
        P = P - X - X.T
    # reset (Solà 2017, eq. 287): G = blockdiag(I, I, I - skew(dtheta)/2, I, I)
    G = _eye(P.shape[0]).copy()
    G[IDX_TH, IDX_TH] = _reset_block(dx)
    P = G @ P @ G.T
    P = 0.5 * (P + P.T)
    return inject(nominal, dx), P, {**rep, "accepted": True, "reason": "accepted", "dx": dx}, G @ IKH


def _reset_block(dx: np.ndarray) -> np.ndarray:
    """``I - skew(dtheta)/2`` (3x3) of the ESKF reset (Solà 2017, eq. 287), ``dtheta = dx[IDX_TH]``."""
    hx, hy, hz = (0.5 * dx[IDX_TH]).tolist()
    return np.array([[1.0, hz, -hy], [-hz, 1.0, hx], [hy, -hx, 1.0]])


def _chol3_inv(S: np.ndarray) -> tuple[tuple[float, ...], np.ndarray]:
    """``(L^-1, S^-1)`` of a symmetric 3x3 ``S`` by its Cholesky factor ``S = L L^T`` on floats:
    ``L^-1`` as its six lower entries ``(i00, i10, i11, i20, i21, i22)``, ``S^-1 = L^-T L^-1`` (3x3).
    ``LinAlgError`` (as :func:`np.linalg.cholesky`) unless ``S`` is positive definite."""
    (s00, s01, s02), (_, s11, s12), (_, _, s22) = S.tolist()
    d1 = s11 - s01 * s01 / s00 if s00 > 0.0 else -1.0
    if not d1 > 0.0:
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    l00 = math.sqrt(s00)
    l10, l20 = s01 / l00, s02 / l00
    l11 = math.sqrt(s11 - l10 * l10)
    l21 = (s12 - l20 * l10) / l11
    d2 = s22 - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    l22 = math.sqrt(d2)
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    a01, a02, a12 = i10 * i11 + i20 * i21, i20 * i22, i21 * i22
    Sinv = np.array([[i00 * i00 + i10 * i10 + i20 * i20, a01, a02], [a01, i11 * i11 + i21 * i21, a12],
                     [a02, a12, i22 * i22]])
    return (i00, i10, i11, i20, i21, i22), Sinv


def kalman_update3(nominal, P, y, H, R, gate_prob, M, want_A=True):
    """:func:`_kalman_update` for a 3-vector with correlated noise ``M`` (the accelerometer update), in
    few numpy calls: ``S`` factored and inverted on floats (:func:`_chol3_inv`), the NIS as ``|L^-1 y|^2``,
    ``K = C S^-1``, and the covariance by rank-3 corrections, the Joseph form expanded::

        (I - KH) P (I - KH)^T + K R K^T - (I - KH) M K^T - K M^T (I - KH)^T = P - K C^T - C K^T + K S K^T

    with ``C = P H^T + M``, ``S = H C + M^T H^T + R`` (exact for any gain ``K``), then the reset
    ``G P G^T`` as the attitude rows, then columns, times ``g = I - skew(dtheta)/2`` (``G`` is the
    identity elsewhere). The same returns; ``A = G (I - K H)`` only ``want_A`` (else None).
    [P: n x n, H: 3 x n, M: n x 3, R: 3 x 3]"""
    C = P @ H.T + M  # cov(dx, z)
    S = H @ C + (H @ M).T + R
    S = 0.5 * (S + S.T)
    (i00, i10, i11, i20, i21, i22), Sinv = _chol3_inv(S)
    y0, y1, y2 = y.tolist()
    u0, u1, u2 = i00 * y0, i10 * y0 + i11 * y1, i20 * y0 + i21 * y1 + i22 * y2  # L^-1 y
    nis = u0 * u0 + u1 * u1 + u2 * u2
    gate = chi2_gate(gate_prob, 3)
    rep = {"nis": nis, "dof": 3, "gate": gate, "S": S, "H": H, "y": y}
    if not nis <= gate:
        return nominal, P, {**rep, "accepted": False, "reason": f"gated: NIS {nis:.3g} > {gate:.3g} (3 dof)"}, None
    K = C @ Sinv  # eq. 11
    dx = K @ y  # eq. 12
    KCt = K @ C.T
    P = P - KCt - KCt.T + (K @ S) @ K.T
    g = _reset_block(dx)
    P[IDX_TH] = g @ P[IDX_TH]
    P[:, IDX_TH] = P[:, IDX_TH] @ g.T
    A = None
    if want_A:
        A = _eye(P.shape[0]) - K @ H
        A[IDX_TH] = g @ A[IDX_TH]
    return inject(nominal, dx), 0.5 * (P + P.T), {**rep, "accepted": True, "reason": "accepted", "dx": dx}, A


def _pose_H(U_t: np.ndarray, n: int = N_ERR, sens: np.ndarray | None = None, fix_states: bool = False) -> np.ndarray:
    """``U^T H`` for ``H`` selecting ``[dp_O, dtheta_B]`` out of the ``n`` error states, plus the
    fix's assembly sensitivity ``sens`` (6x6 on ``[dv_O, dtheta_B]``, :class:`messages.PoseFix`) and,
    with ``fix_states``, the fix error ``IDX_FIX`` (the fix measures the pose plus its error)."""
    H = np.zeros((U_t.shape[0], n))
    H[:, IDX_P] = U_t[:, 0:3]
    H[:, IDX_TH] = U_t[:, 3:6]
    if sens is not None:
        US = U_t @ sens
        H[:, IDX_V] = US[:, 0:3]
        H[:, IDX_TH] += US[:, 3:6]
    if fix_states:
        H[:, IDX_FIX] = U_t
    return H


def scaled_directions(info: np.ndarray, info_rot_scale_m: float):
    """``(d, lam, V)``: the fix information of ``[dp_O, dtheta_B]`` scaled to ``[dp, L dtheta]``
    (``d = [1, 1, 1, L, L, L]``, ``L = info_rot_scale_m`` [m]) and its eigenvalues (ascending) [1/m^2]
    and unit eigenvectors; a direction ``v`` measures ``(v d) · [dp, dtheta]`` [m]."""
    d = np.array([1.0, 1.0, 1.0, info_rot_scale_m, info_rot_scale_m, info_rot_scale_m])
    info_s = info / np.outer(d, d)
    lam, V = np.linalg.eigh(0.5 * (info_s + info_s.T))
    return d, lam, V


def _check_pose(p_fix, q_fix):
    p_fix = np.asarray(p_fix, dtype=float)
    q_fix = np.asarray(q_fix, dtype=float)
    if p_fix.shape != (3,) or not np.all(np.isfinite(p_fix)):
        raise ValueError(f"pose fix p_O={p_fix!r} must be a finite (3,) array")
    if q_fix.shape != (4,) or not np.all(np.isfinite(q_fix)) or np.linalg.norm(q_fix) < 1e-6:
        raise ValueError(f"pose fix q_OB={q_fix!r} must be a finite non-zero (4,) array")
    return p_fix, q_fix / np.linalg.norm(q_fix)


def pose_update_full(nominal: sd.NominalState, P: np.ndarray, p_fix, q_fix, R: np.ndarray,
                     gate_prob: float = 0.9999):
    """Plain pose update with a full 6x6 ``R`` [m^2, rad^2] for ``[dp_O, dtheta_B]`` of the fix.

    Returns ``(nominal_new, P_new, report)``; ``report`` has ``nis``, ``dof``, ``gate``, ``accepted``,
    ``reason`` and, when accepted, the applied correction ``dx``.
    """
    p_fix, q_fix = _check_pose(p_fix, q_fix)
    R = np.asarray(R, dtype=float)
    if R.shape != (6, 6) or not np.all(np.isfinite(R)):
        raise ValueError(f"pose fix R has shape {R.shape} or is not finite; expected a finite 6x6 matrix")
    return _kalman_update(nominal, P, pose_residual(nominal, p_fix, q_fix), _pose_H(np.eye(6)), R, gate_prob)[:3]


def pose_update(nominal: sd.NominalState, P: np.ndarray, fix: PoseFix, gate_prob: float = 0.9999,
                floor_pos_m: float = 1e-3, floor_att_rad: float = 1e-3, info_eig_min: float = 100.0,
                info_rot_scale_m: float = INFO_ROT_SCALE_M, max_prior_sigma_m: float = np.inf):
    """Projected pose update with the fix's 6x6 information matrix (docs/conventions.md, sec. 8).

    The information of ``[dp_O, dtheta_B]`` is scaled to ``[dp, L dtheta]`` (``L = info_rot_scale_m``
    [m]) and eigendecomposed; eigen-directions with at least ``info_eig_min`` [1/m^2] are measured,
    the others keep their prior exactly. For the kept ``U_k`` (columns ``D v_i``,
    ``D = diag(1, 1, 1, L, L, L)``): ``z_k = U_k^T z``, ``H_k = U_k^T H``,
    ``R_k = diag(1/lambda) + U_k^T R_floor U_k`` with ``R_floor = diag(floor_pos_m^2 I, floor_att_rad^2 I)``
    for the errors the point-to-plane information ignores (as-built surface deviation, scan assembly).
    Chi-square gate on the NIS with ``k`` dof at ``gate_prob``. A direction along which the prior is
    wider than ``max_prior_sigma_m`` [m] is not fused: a scan that repeats along it (a seam or rail
    every 0.7 m) could match the wrong copy, and the gate is then too wide to tell (sec. 8).

    Returns ``(nominal_new, P_new, report)``; ``report`` has ``nis``, ``dof``, ``gate``, ``accepted``,
    ``reason``, ``info_eigs`` (6, ascending, scaled [1/m^2]), ``observed_dirs`` (k, 6) (unit rows in
    ``[dp, L dtheta]``) and, when accepted, ``dx``.
    """
    return _pose_update(nominal, P, fix, gate_prob, floor_pos_m, floor_att_rad, info_eig_min, info_rot_scale_m,
                        max_prior_sigma_m)[:3]


def _pose_update(nominal, P, fix, gate_prob, floor_pos_m, floor_att_rad, info_eig_min, info_rot_scale_m,
                 max_prior_sigma_m=np.inf, b_fix=None, info_scale=1.0, prior_frac=0.0, max_sens_sigma_m=np.inf,
                 reset_with=None):
    """:func:`pose_update` that also returns the error map ``A`` of :func:`_kalman_update`. With
    ``b_fix`` (6,) the fix measures the pose plus the fix error ``IDX_FIX`` of that estimate (``P``
    larger than 15x15; further states after them are not measured).

    A gated fix's report carries its ``evidence`` (:func:`pose_evidence`). ``reset_with``: the evidence
    of an earlier gated fix; when this fix is gated too and the two agree on the pose error
    (:func:`evidence_agree`), the prior is taken to be wrong, not the fixes: ``P`` is widened by the
    error the innovation shows, ``w w^T`` with ``w = P H^T (H P H^T)^-1 y`` (so that ``H P H^T`` grows
    by ``y y^T``), and the fix is fused (docs/navigation.md, sec. 4). The report then has ``reset_nis``,
    the NIS before.

    ``max_sens_sigma_m`` [m]: a direction along which the fix's assembly sensitivity ``fix.sens``
    spreads the prior's velocity and attitude errors wider than this is not fused, whatever the
    ambiguity guard: the sensitivity is a first-order model, and on a direction the points barely
    constrain it is amplified by the inverse of their weak information (1.9 km/rad of pitch on
    ``bad-start`` seed 38 at t = 14 s, where the prior's 2° make it 63 m), so the row would read as
    a precise measurement of the attitude that the matcher never made (docs/navigation.md, sec. 4)."""
    p_fix, q_fix = _check_pose(fix.p_O, fix.q_OB)
    info = np.asarray(fix.info, dtype=float)
    if info.shape != (6, 6) or not np.all(np.isfinite(info)):
        raise ValueError(f"pose fix info has shape {info.shape} or is not finite; expected a finite 6x6 matrix")
    if not (info_rot_scale_m > 0.0 and info_eig_min > 0.0):
        raise ValueError(f"info_rot_scale_m={info_rot_scale_m!r} and info_eig_min={info_eig_min!r} must be positive")
    d, lam, V = scaled_directions(info, info_rot_scale_m)
    keep = lam >= info_eig_min
    k = int(keep.sum())
    base = {"info_eigs": lam, "observed_dirs": V[:, keep].T}
    if not fix.converged:
        return nominal, P, {**base, "nis": float("nan"), "dof": k, "gate": float("nan"),
                            "accepted": False, "reason": "match did not converge"}, None
    if k == 0:
        return nominal, P, {**base, "nis": float("nan"), "dof": 0, "gate": float("nan"),
                            "accepted": False, "reason": "no direction observed"}, None
    U_t = V[:, keep].T * d  # rows u_i^T = v_i^T D
    n = P.shape[0]
    H_k = _pose_H(U_t, n, fix.sens, b_fix is not None)
    prior_var = np.einsum("ij,jk,ik->i", H_k, P, H_k)
    narrow = np.sqrt(prior_var) <= max_prior_sigma_m
    if not narrow.any():
        return nominal, P, {**base, "nis": float("nan"), "dof": 0, "gate": float("nan"), "accepted": False,
                            "reason": "ambiguous: prior wider than max_prior_sigma_m in every observed direction"}, None
    if fix.sens is not None and np.isfinite(max_sens_sigma_m):
        US = U_t @ fix.sens  # the sensitivity's part of H, on [dv_O, dtheta_B]
        H_s = np.zeros_like(H_k)
        H_s[:, IDX_V], H_s[:, IDX_TH] = US[:, 0:3], US[:, 3:6]
        narrow &= np.sqrt(np.einsum("ij,jk,ik->i", H_s, P, H_s)) <= max_sens_sigma_m
        if not narrow.any():
            return nominal, P, {**base, "nis": float("nan"), "dof": 0, "gate": float("nan"), "accepted": False,
                                "reason": "assembly sensitivity wider than max_prior_sigma_m in every observed direction"}, None
    U_t, H_k, lam_k, prior_var = U_t[narrow], H_k[narrow], lam[keep][narrow], prior_var[narrow]
    R_floor = np.array([floor_pos_m**2] * 3 + [floor_att_rad**2] * 3)
    R_k = np.diag(1.0 / (info_scale * lam_k) + prior_frac**2 * prior_var) + (U_t * R_floor) @ U_t.T
    z = pose_residual(nominal, p_fix, q_fix)
    y = U_t @ (z if b_fix is None else z - b_fix)
    nom, P_new, rep, A = _kalman_update(nominal, P, y, H_k, R_k, gate_prob)
    if A is None:  # gated
        ev = pose_evidence(nominal.t, P, U_t, y, H_k, R_k)
        rep["evidence"] = ev
        if reset_with is not None and evidence_agree(reset_with, ev, P, gate_prob)[0]:
            HP = H_k @ P
            w = np.linalg.solve(HP @ H_k.T, HP).T @ y
            nis0 = rep["nis"]
            nom, P_new, rep, A = _kalman_update(nominal, P + np.outer(w, w), y, H_k, R_k, gate_prob)
            why = (f"accepted after a reset: NIS {nis0:.3g} > {rep['gate']:.3g} ({rep['dof']} dof), "
                   f"as the acquisition {nominal.t - reset_with['t']:.3g} s before")
            rep = {**rep, "reset_nis": nis0, "reason": why}
    return nom, P_new, {**base, **rep}, A


def pose_evidence(t: float, P: np.ndarray, U_t: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray) -> dict:
    """What a fix at ``t`` [s] says about the pose error ``e = [dp_O, dtheta_B]`` (6,) of the filter,
    for :func:`evidence_agree`: ``y = U e + v`` with ``U`` (k, 6) the fix's directions, ``v ~ N(0, R)``
    and ``R`` the fix's noise plus the spread its assembly sensitivity (``H`` beyond ``U``: velocity and
    attitude through the scan's motion) gives the prior's errors ``P``."""
    H_s = H.copy()
    H_s[:, IDX_P] = 0.0
    H_s[:, IDX_TH] -= U_t[:, 3:6]
    H_s[:, N_ERR:] = 0.0  # the fix-error states are part of the error the fixes share
    return {"t": float(t), "U": U_t, "y": y, "R": R + H_s @ P @ H_s.T}


def evidence_agree(a: dict, b: dict, P: np.ndarray, gate_prob: float, sigma_m: float = 0.1,
                   sigma_rad: float = 0.2) -> tuple[bool, float, int]:
    """Whether the fixes of evidence ``a`` and ``b`` (:func:`pose_evidence`, ``b`` the later) measure the
    same pose error. From a broad prior on it (``sigma_m`` [m], ``sigma_rad`` [rad]: not the filter's,
    which is in question), ``a`` predicts ``b``'s innovation; the position error may drift by the
    velocity error (``P[IDX_V]``, the later prior's) over the time between them. ``b``'s directions that
    ``a`` narrows to a tenth of the broad prior are tested: their NIS under the chi-square gate at
    ``gate_prob``. Returns ``(agree, nis, dof)``; no direction in common (``dof = 0``) does not agree."""
    Sb = np.diag([sigma_m**2] * 3 + [sigma_rad**2] * 3)
    Ua, Ub = a["U"], b["U"]
    Sa = Ua @ Sb @ Ua.T + a["R"]
    K = np.linalg.solve(Sa, Ua @ Sb).T
    m, Pa = K @ a["y"], Sb - K @ Ua @ Sb
    dt = b["t"] - a["t"]
    Up = Ub[:, 0:3]
    Cb = Ub @ Pa @ Ub.T
    S = Cb + b["R"] + dt * dt * (Up @ P[IDX_V, IDX_V] @ Up.T)
    lam, V = np.linalg.eigh(0.5 * (S + S.T))
    broad = np.einsum("ij,jk,ik->i", V.T @ Ub, Sb, V.T @ Ub)  # the broad prior's variance along each
    tested = lam < 0.01 * broad
    dof = int(tested.sum())
    if dof == 0:
        return False, float("nan"), 0
    r = V.T @ (b["y"] - Ub @ m)
    nis = float(np.sum(r[tested] ** 2 / lam[tested]))
    return nis <= chi2_gate(gate_prob, dof), nis, dof


def nees(err15: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` (chi-square with ``len(e)`` dof if consistent)."""
    e = np.asarray(err15, dtype=float)
    P = np.asarray(P, dtype=float)
    if P.shape != (e.size, e.size) or not (np.isfinite(P).all() and np.isfinite(e).all()):
        raise ValueError(f"nees needs a finite error ({e.shape}) and a finite square P to match ({P.shape})")
    # the LAPACK calls of scipy's cho_factor and cho_solve without their wrappers: the same bits
    c, info = _dpotrf(P, lower=False, overwrite_a=False, clean=False)
    if info != 0:
        raise np.linalg.LinAlgError(f"nees: P is not positive definite (LAPACK potrf info {info})")
    x, info = _dpotrs(c, e, lower=False, overwrite_b=False)
    return float(e @ x)
