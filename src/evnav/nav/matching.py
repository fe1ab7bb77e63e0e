"""Model matching: align an assembled scan (body frame) to the known shape model (paper §2.1).

Point-to-plane Gauss–Newton with exact closest points re-queried every iteration, robust IRLS
weights, an outlier gate that shrinks as the match converges, and a step restricted to the
directions the scan constrains. Derivation: docs/matching.md.

Pose and error conventions (docs/conventions.md): ``T_TB`` takes body points to the structure frame;
the estimate is perturbed as ``p_TB ← p_TB + dp_T``, ``C_TB ← C_TB exp(dtheta_B)`` and the
information matrix refers to ``[dp_T (m), dtheta_B (rad)]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evnav import frames
from evnav.messages import PoseFix
from evnav.nav.shape import ShapeQueries

MATCH_ROT_SCALE_M = 0.1  # rotation→length [m] in the matcher's step [dp, L dθ]: a scan patch's width (docs/matching.md sec. 5)
MIN_EIG = 1e-3  # normalised information below which a direction counts as unobserved
_MAD_TO_SIGMA = 1.4826  # Gaussian: sigma = 1.4826 · median(|r|)
_I3 = np.eye(3)
_I3.setflags(write=False)


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """:func:`evnav.frames.exp_so3` of a float64 3-vector ``phi`` [rad] (Rodrigues), its operations in
    its order without its wrappers (the matcher's step, once per iteration): the norm as numpy's
    ``sqrt(phi . phi)``, ``skew(phi)``, ``I + (sin a / a) K + ((1 - cos a) / a^2) K @ K``."""
    a = math.sqrt(phi.dot(phi))
    x, y, z = phi.tolist()
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    if a < frames.EPS_ANGLE:
        return _I3 + K + 0.5 * K @ K
    return _I3 + (math.sin(a) / a) * K + ((1.0 - math.cos(a)) / (a * a)) * K @ K


@dataclass(frozen=True)
class MatchResult:
    """Outcome of :func:`match_scan`.

    ``info`` [m⁻², m⁻¹, rad⁻²] is the 6×6 information of ``[dp_T, dtheta_B]`` on the directions the
    match solved (zero elsewhere, and everywhere when it failed early). ``eigvals`` (ascending, all
    six) are those of the normalised information ``S JᵀWJ S / Σw``, ``S = diag(1, 1, 1, 1/L, 1/L, 1/L)``,
    ``L = MATCH_ROT_SCALE_M``: dimensionless, about 1 for a direction every point constrains, 0 for an
    unconstrained one (docs/matching.md, eq. M7). ``n_points`` counts the points given, ``n_inliers``
    those used at the end, ``gate_m`` the final outlier gate.
    """

    T_TB: np.ndarray
    info: np.ndarray
    n_inliers: int
    rms_m: float
    converged: bool
    iterations: int
    eigvals: np.ndarray
    reason: str
    n_points: int = 0
    gate_m: float = float("nan")

    def observed(self, min_eig: float = MIN_EIG) -> int:
        """Number of constrained directions (normalised eigenvalue above ``min_eig``)."""
        return int(np.count_nonzero(self.eigvals > min_eig))


def point_to_plane(pts_B: np.ndarray, C_TB: np.ndarray, p_TB: np.ndarray, cp_T: np.ndarray,
                   n_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``r_i = n_iᵀ(C_TB p_i + p_TB − c_i)`` [m] and their ``(N, 6)`` Jacobian.

    Columns: ``∂r/∂dp_T = n_Tᵀ``, ``∂r/∂dtheta_B = (p_B × n_B)ᵀ`` with ``n_B = C_TBᵀ n_T``
    (docs/matching.md, eq. M3, from ``C exp(θ) p ≈ C p − C [p]× θ``)."""
    return _residual_jacobian(pts_B, pts_B @ C_TB.T + p_TB, C_TB, cp_T, n_T)


def _residual_jacobian(pts_B, q_T, C_TB, cp_T, n_T):
    r = np.einsum("ij,ij->i", n_T, q_T - cp_T)
    J = np.empty((pts_B.shape[0], 6))
    J[:, :3] = n_T
    n_B = n_T @ C_TB
    x, y, z = pts_B[:, 0], pts_B[:, 1], pts_B[:, 2]
    J[:, 3] = y * n_B[:, 2] - z * n_B[:, 1]  # p_B × n_B, by components (faster than np.cross)
    J[:, 4] = z * n_B[:, 0] - x * n_B[:, 2]
    J[:, 5] = x * n_B[:, 1] - y * n_B[:, 0]
    return r, J


def _median(a: np.ndarray) -> float:
    """``np.median`` of a finite non-empty 1-D array, bit for bit (the same partition and mean of the
    middle pair), without its wrapper's cost (it runs once per matching iteration)."""
    k = a.size // 2
    if a.size % 2:
        return float(np.partition(a, k)[k])
    part = np.partition(a, (k - 1, k))
    return float((part[k - 1] + part[k]) / 2.0)


def huber_weights(r: np.ndarray, huber_m: float) -> np.ndarray:
    """Huber IRLS weights of residuals ``r`` [m]: 1 within ``huber_m`` [m], ``huber_m / |r|`` beyond."""
    return huber_m / np.maximum(np.abs(r), huber_m)  # within huber_m: huber_m / huber_m, exactly 1


def shifted(T_TB: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """``T_TB`` perturbed by ``dx = [dp_T, dtheta_B]`` (6,) as in this module: ``p + dp``, ``C exp(dtheta)``."""
    return frames.transform(T_TB[:3, :3] @ frames.exp_so3(dx[3:]), T_TB[:3, 3] + dx[:3])


def pose_difference(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """``dx`` (6,) with ``T_b = shifted(T_a, dx)``: ``[p_b - p_a, log(C_a^T C_b)]``."""
    return np.concatenate([T_b[:3, 3] - T_a[:3, 3], frames.log_so3(T_a[:3, :3].T @ T_b[:3, :3])])


def _check_transform(T_TB0) -> np.ndarray:
    T = np.asarray(T_TB0, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"T_TB0 must be a finite 4x4 transform, got shape {T.shape}")
    C = T[:3, :3]
    ortho = float(np.abs(C.T @ C - np.eye(3)).max())
    if ortho > 1e-6 or np.linalg.det(C) < 0:
        raise ValueError(f"T_TB0 rotation is not a proper rotation (|CᵀC − I| = {ortho:.2e})")
    return T


def _check_inputs(pts_B, weights):
    pts = np.asarray(pts_B, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts_B must be (N, 3), got shape {pts.shape}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise ValueError(f"pts_B has {int(bad.sum())} non-finite rows (first at index {int(np.argmax(bad))})")
    if weights is None:
        w = np.ones(pts.shape[0])
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (pts.shape[0],) or not np.isfinite(w).all() or (w < 0).any():
            raise ValueError(f"weights must be ({pts.shape[0]},) finite and >= 0, got shape {w.shape}")
    return pts, w


def match_scan(model: ShapeQueries, pts_B, T_TB0, **kwargs) -> MatchResult:
    """Align body-frame points ``pts_B`` (N, 3) [m] to ``model`` starting from ``T_TB0`` (4×4).

    ``model.closest(pts_T) -> (cp_T, normals_T, dist)`` gives the exact closest model points, their
    outward face normals and distances. Each iteration (docs/matching.md): closest points at the
    current pose; Huber IRLS weights (threshold ``huber_m`` [m]) times the prior ``weights``; the
    Gauss–Newton step along the eigen-directions of the normalised ``JᵀWJ`` whose eigenvalue exceeds
    ``min_eig · Σw`` (the others stay at the prediction), halved while it keeps turning back, clamped
    to ``reject_m``. Points farther than the gate are dropped: the gate is ``reject_m`` [m] until a
    step is below ``shrink_below_m`` [m], then (the fine phase) it shrinks to
    ``max(4 sigma_m, gate_k · 1.4826 · median|r|)`` and points whose face is seen from
    ``view_origin_B`` ((3,) or (N, 3) [m], the sensor; default the body origin) from behind or at
    ``cos(incidence) < min_cos_incidence`` are dropped too (a face the sensor cannot see: the far
    side of an edge, or an internal face of overlapping shells, nearer to a noisy point than its own
    face). Converged in the fine phase once the gate is settled and the step is below ``tol``
    [m, rotation scaled by ``rot_scale_m``] or below ``tol_sd`` standard deviations.
    ``info = JᵀWJ / sigma_m²`` at the solution on the solved directions (eq. M6; it treats point errors
    as independent). Raises ``ValueError`` for malformed input; too few points or inliers give
    ``converged=False`` with the reason. The keywords are those of :func:`match_scans`.
    """
    return match_scans(model, pts_B, [T_TB0], **kwargs)[0]


def match_scans(model: ShapeQueries, pts_B, starts, *, max_iter: int = 15, huber_m: float = 0.005,
                reject_m: float = 0.05, sigma_m: float = 0.0005, min_points: int = 50, tol: float = 1e-7, weights=None,
                rot_scale_m: float = MATCH_ROT_SCALE_M, min_eig: float = MIN_EIG, gate_k: float = 5.0,
                shrink_below_m: float = 1e-3, view_origin_B=(0.0, 0.0, 0.0), min_cos_incidence: float = 0.1,
                tol_sd: float = 0.1) -> list[MatchResult]:
    """:func:`match_scan` of the same points from each pose of ``starts`` (4x4 each), in lockstep:
    every iteration asks the model once for the closest points of all the matches still running
    (stacked, the answers split back), so that ``k`` matches cost one query per iteration, not ``k``.
    Each result equals its own :func:`match_scan` bit for bit (a closest point does not depend on
    the other points of its query; every other operation is per match)."""
    pts, w_prior = _check_inputs(pts_B, weights)
    T0s = [_check_transform(T) for T in starts]
    for name, v in (("huber_m", huber_m), ("reject_m", reject_m), ("sigma_m", sigma_m), ("tol", tol),
                    ("rot_scale_m", rot_scale_m), ("min_eig", min_eig)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0, got {v!r}")
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter!r}")
    n_pts = int(pts.shape[0])
    o_B = np.asarray(view_origin_B, dtype=float)
    if o_B.shape not in ((3,), (n_pts, 3)) or not np.isfinite(o_B).all():
        raise ValueError(f"view_origin_B must be finite with shape (3,) or ({n_pts}, 3), got {o_B.shape}")
    use = w_prior > 0
    if int(use.sum()) < min_points:
        return [_failed(T0, n_pts, 0, f"too few points: {int(use.sum())} < min_points {min_points}") for T0 in T0s]
    pts, w_prior = pts[use], w_prior[use]
    if o_B.ndim == 2:
        o_B = o_B[use]
    opts = (max_iter, huber_m, reject_m, sigma_m, min_points, tol, rot_scale_m, min_eig, gate_k, shrink_below_m,
            min_cos_incidence, tol_sd)
    runs = [_solve(pts, w_prior, o_B, T0, n_pts, *opts) for T0 in T0s]
    out: list = [None] * len(runs)
    asks = {i: next(g) for i, g in enumerate(runs)}  # every match asks at its first iteration
    while asks:
        ids = list(asks)
        q = asks[ids[0]] if len(ids) == 1 else np.concatenate([asks[i] for i in ids])
        cp_T, n_T, dist = model.closest(q)
        cp_T, n_T, dist = np.asarray(cp_T, float), np.asarray(n_T, float), np.asarray(dist, float)
        for k, i in enumerate(ids):
            sl = slice(k * pts.shape[0], (k + 1) * pts.shape[0])
            try:
                asks[i] = runs[i].send((cp_T[sl], n_T[sl], dist[sl]))
            except StopIteration as done:
                out[i] = done.value
                del asks[i]
    return out


def _solve(pts, w_prior, o_B, T0, n_pts, max_iter, huber_m, reject_m, sigma_m, min_points, tol, rot_scale_m,
           min_eig, gate_k, shrink_below_m, min_cos_incidence, tol_sd):
    """One match (docs/matching.md) as a generator: it yields the points [m, T] whose closest points
    it needs, is sent ``(cp_T, n_T, dist)`` back, and returns its :class:`MatchResult`."""
    C, p = T0[:3, :3].copy(), T0[:3, 3].copy()
    L = rot_scale_m
    scale = np.array([1.0, 1.0, 1.0, 1.0 / L, 1.0 / L, 1.0 / L])
    gate, fine = reject_m, False
    converged, reason = False, f"max_iter {max_iter} reached"
    dy_prev, damp = np.zeros(6), 1.0
    for it in range(1, max_iter + 1):
        q_T = pts @ C.T + p
        cp_T, n_T, dist = yield q_T
        r, J = _residual_jacobian(pts, q_T, C, cp_T, n_T)
        inl = dist <= gate
        if fine and min_cos_incidence > 0:
            los = (o_B @ C.T + p) - cp_T  # from the closest point toward the sensor
            cos_inc = np.einsum("ij,ij->i", n_T, los) / np.maximum(np.linalg.norm(los, axis=1), 1e-12)
            inl &= cos_inc >= min_cos_incidence
        n_in = int(np.count_nonzero(inl))
        if n_in < min_points:
            return _failed(frames.transform(C, p), n_pts, it,
                           f"too few inliers: {n_in} < min_points {min_points} within gate {gate:.4f} m")
        w = w_prior * inl * huber_weights(r, huber_m)
        J *= scale  # normalised coordinates y = [dp, L·dtheta]
        Jw = J * w[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        w_sum = float(np.add.reduce(w))  # w.sum() without its wrapper
        lam, V = np.linalg.eigh(H)
        keep = lam > min_eig * w_sum
        dy = -V[:, keep] @ ((V[:, keep].T @ g) / lam[keep])  # eq. M5, constrained subspace only
        damp = 0.5 * damp if float(dy @ dy_prev) < 0.0 else min(1.0, 2.0 * damp)  # cycles of switching
        dy_prev = dy  # correspondences turn the step back and forth: halve it while they do
        dy = damp * dy
        size = math.sqrt(dy.dot(dy))  # np.linalg.norm of a vector, without its wrapper
        if size > reject_m:
            dy *= reject_m / size
            size = reject_m
        step_sd = math.sqrt(max(float(dy @ H @ dy), 0.0)) / sigma_m  # the step in standard deviations
        p = p + dy[:3]
        C = C @ exp_so3(dy[3:] / L)
        if size >= shrink_below_m:
            continue
        new_gate = min(gate, max(4.0 * sigma_m, gate_k * _MAD_TO_SIGMA * _median(np.abs(r[inl]))))
        settled = fine and new_gate >= 0.95 * gate  # the fine phase has run and the gate moved < 5 %
        gate, fine = new_gate, True
        if settled and (size < tol or step_sd < tol_sd):
            converged, reason = True, "ok"
            break
    r_in = r[inl]  # the last iteration's inliers
    if not converged:
        reason = f"max_iter {max_iter} reached (last step {size:.1e} m, {step_sd:.2f} sd)"
    # points and body origin far from where the initial guess put them: the match left the basin
    moved = max(float(np.linalg.norm((pts @ C.T + p) - (pts @ T0[:3, :3].T + T0[:3, 3]), axis=1).max()),
                float(np.linalg.norm(p - T0[:3, 3])))
    if converged and moved > 2.0 * reject_m:
        converged, reason = False, f"moved {moved:.3f} m from the initial guess (> 2 reject_m)"
    Vk = V[:, keep]
    # Directions the scan does not constrain at the solution stay at the prediction: steps taken
    # along them while the gate was wide (edge points on side faces) are taken back (eq. M5b).
    y = np.concatenate([p - T0[:3, 3], L * frames.log_so3(T0[:3, :3].T @ C)])
    y = Vk @ (Vk.T @ y)
    p, C = T0[:3, 3] + y[:3], T0[:3, :3] @ exp_so3(y[3:] / L)
    info = (Vk * lam[keep]) @ Vk.T / np.outer(scale, scale) / sigma_m**2  # eq. M6, solved directions only
    return MatchResult(T_TB=frames.transform(C, p), info=0.5 * (info + info.T), n_inliers=int(r_in.size),
                       rms_m=float(np.sqrt(np.mean(r_in**2))), converged=converged, iterations=it,
                       eigvals=lam / w_sum, reason=reason, n_points=n_pts, gate_m=float(gate))


def _failed(T: np.ndarray, n_pts: int, it: int, reason: str) -> MatchResult:
    return MatchResult(T_TB=T, info=np.zeros((6, 6)), n_inliers=0, rms_m=float("nan"), converged=False,
                       iterations=it, eigvals=np.zeros(6), reason=reason, n_points=n_pts)


def to_pose_fix(result: MatchResult, T_OT: np.ndarray, t: float, *, min_eig: float = MIN_EIG) -> PoseFix:
    """The match as a :class:`PoseFix` in the orbit frame O at time ``t`` [s].

    ``T_OB = T_OT T_TB``; the error ``[dp_O, dtheta_B] = G [dp_T, dtheta_B]`` with
    ``G = blockdiag(C_OT, I)`` (orthogonal), so ``Λ_O = G⁻ᵀ Λ_T G⁻¹ = G Λ_T Gᵀ`` (eq. M8).
    ``observed`` counts normalised eigenvalues above ``min_eig`` (invariant under G)."""
    T = np.asarray(T_OT, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"T_OT must be a finite 4x4 transform, got shape {T.shape}")
    T_OB = T @ result.T_TB
    G = np.eye(6)
    G[:3, :3] = T[:3, :3]
    info = G @ result.info @ G.T
    return PoseFix(t=float(t), p_O=T_OB[:3, 3].copy(), q_OB=frames.dcm_to_quat(T_OB[:3, :3]),
                   info=0.5 * (info + info.T), n_points=int(result.n_inliers), rms_m=float(result.rms_m),
                   converged=bool(result.converged), observed=result.observed(min_eig))
