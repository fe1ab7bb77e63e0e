"""Scan assembly: laser profiles gathered over a short window, put into one body frame (paper §2.1).

"The point cloud data in a short time period is unified to a same coordinate system by utilizing
short-term high precision of prediction": each profile's points go through the predicted pose at
their own time into O, then into the body frame at the reference time,

    pts_O    = p_O(t_i) + C_OB(t_i) (C_BS pts_S + p_BS_B)                       (eq. S1)
    pts_Bref = C_BO(t_ref) (pts_O − p_O(t_ref))                                  (eq. S2)

so only the predicted motion relative to ``t_ref`` matters, which the IMU gives well over ~1 s.
"""

from __future__ import annotations

import math

import numpy as np

from evnav import frames
from evnav.messages import LaserProfile
from evnav.nav.strapdown import expq_floats, qmul_floats


def _pose(p, q, what: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=float)
    if p.shape != (3,) or not all(map(math.isfinite, p.tolist())):
        raise ValueError(f"{what}: position must be a finite 3-vector, got {p!r}")
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not all(map(math.isfinite, q.tolist())) or abs(math.sqrt(float(q @ q)) - 1.0) > 1e-6:
        raise ValueError(f"{what}: q_OB must be a finite unit quaternion, got {q!r}")
    return p, q


def assemble_scan(profiles: list[LaserProfile], poses: list, t_ref: float, p_ref_O, q_ref_OB, T_BS, *,
                  max_points: int | None = None, voxel_m: float | None = None, with_times: bool = False):
    """All profiles' points in the body frame at ``t_ref`` [s]: ``(pts_B (N, 3) [m], weights (N,))``,
    and with ``with_times`` also each point's profile time ``(N,)`` [s].

    ``poses[i] = (p_O, q_OB)`` is the predicted pose at ``profiles[i].t``; ``(p_ref_O, q_ref_OB)`` the
    predicted pose at ``t_ref``; ``T_BS`` the sensor mount. Eq. S1–S2 in one product per profile:
    ``pts_Bref = R_i pts_S + t_i`` with ``R_i = C_BO(t_ref) C_OB(t_i) C_BS``. Weights are the profiles'
    stripe quality; points of zero quality are dropped. ``voxel_m`` keeps the first point of each cubic
    voxel; ``max_points`` then keeps an evenly strided subset (uniform over the scan's time order;
    without ``voxel_m`` it is picked first and only its points are transformed).
    Raises ``ValueError`` on mismatched lengths, times going backwards or non-finite values.
    """
    if len(profiles) != len(poses):
        raise ValueError(f"assemble_scan: {len(profiles)} profiles but {len(poses)} poses")
    if not np.isfinite(t_ref):
        raise ValueError(f"assemble_scan: t_ref must be finite, got {t_ref!r}")
    T = np.asarray(T_BS, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"assemble_scan: T_BS must be a finite 4x4 transform, got shape {T.shape}")
    p_ref, q_ref = _pose(p_ref_O, q_ref_OB, "reference pose")
    if voxel_m is not None and not (np.isfinite(voxel_m) and voxel_m > 0):
        raise ValueError(f"assemble_scan: voxel_m must be > 0, got {voxel_m!r}")
    if max_points is not None and max_points < 1:
        raise ValueError(f"assemble_scan: max_points must be >= 1, got {max_points!r}")
    C_BO_ref = frames.quat_to_dcm(q_ref).T
    C_BS, p_BS = T[:3, :3], T[:3, 3]
    K = len(profiles)
    fast = _batch_inputs(profiles, poses)
    if fast is None:  # something is wrong: the profile-by-profile checks name it (or pass a borderline norm)
        _check_each(profiles, poses)
        fast = _batch_inputs(profiles, poses, strict=False)
    p_O, q_OB, pts_S, q = fast
    counts = np.array([prof.pts_S.shape[0] for prof in profiles], dtype=np.int64)
    good = q > 0
    if not good.all():  # points of zero quality are dropped
        pts_S, q = pts_S[good], q[good]
        counts = np.bincount(np.repeat(np.arange(K), counts)[good], minlength=K)
    # eq. S1-S2 for every profile at once: the same 3x3 products, stacked (numpy's matmul multiplies
    # each matrix of a stack as it would alone)
    C_BOi = C_BO_ref @ dcm_batch(q_OB)
    R = C_BOi @ C_BS
    t = C_BOi @ p_BS + (C_BO_ref @ (p_O - p_ref)[:, :, None])[:, :, 0]
    times = np.array([float(prof.t) for prof in profiles])
    n = int(pts_S.shape[0])
    if voxel_m is None and max_points is not None and n > max_points:
        # the evenly strided subset picked before the transform: only the kept points are moved
        idx = (np.arange(max_points) * n) // max_points
        counts = np.diff(np.searchsorted(idx, np.r_[0, np.cumsum(counts)]))
        pts_S, q = pts_S[idx], q[idx]
        max_points = None
    c, ends = counts.tolist(), np.cumsum(counts).tolist()
    pts = np.concatenate([pts_S[e - m:e] @ R[k].T + t[k] for k, (m, e) in enumerate(zip(c, ends)) if m]
                         or [np.zeros((0, 3))])
    w, tp = q, np.repeat(times, counts)
    if voxel_m is not None:
        keys = np.floor(pts / voxel_m).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        first.sort()
        pts, w, tp = pts[first], w[first], tp[first]
    if max_points is not None and pts.shape[0] > max_points:
        idx = (np.arange(max_points) * pts.shape[0]) // max_points
        pts, w, tp = pts[idx], w[idx], tp[idx]
    return (pts, w, tp) if with_times else (pts, w)


def dcm_batch(q: np.ndarray) -> np.ndarray:
    """``C_AB`` ``(K, 3, 3)`` of the quaternions ``q_AB`` ``(K, 4)``: ``frames.quat_to_dcm_floats``'s
    operations in its order, on columns (Solà 2017, eq. 115)."""
    w, x, y, z = q.T
    x2, y2, z2 = x + x, y + y, z + z
    xx, yy, zz = x * x2, y * y2, z * z2
    xy, xz, yz = x * y2, x * z2, y * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return np.stack([1.0 - (yy + zz), xy - wz, xz + wy, xy + wz, 1.0 - (xx + zz), yz - wx,
                     xz - wy, yz + wx, 1.0 - (xx + yy)], axis=1).reshape(-1, 3, 3)


def _batch_inputs(profiles, poses, strict: bool = True):
    """``(p_O (K, 3), q_OB (K, 4), pts_S (N, 3), quality (N,))`` of all profiles stacked, or None
    (with ``strict``) when a check of :func:`_check_each` might fail: times going backwards, a pose
    not finite or not of unit norm, a point not finite."""
    try:
        p = np.array([pq[0] for pq in poses], dtype=float).reshape(len(poses), 3)
        q = np.array([pq[1] for pq in poses], dtype=float).reshape(len(poses), 4)
        pts = np.concatenate([prof.pts_S for prof in profiles] or [np.zeros((0, 3))])
        w = np.concatenate([_quality(prof) for prof in profiles] or [np.zeros(0)])
    except (ValueError, TypeError):
        if strict:
            return None
        raise
    if strict:
        t = [prof.t for prof in profiles]
        if any(b < a for a, b in zip(t, t[1:])) or not (np.isfinite(p).all() and np.isfinite(q).all()):
            return None
        if len(q) and not (np.abs(np.sqrt(np.einsum("ij,ij->i", q, q)) - 1.0) <= 1e-6).all():
            return None
        if pts.shape[1:] != (3,) or not np.isfinite(pts).all():
            return None
    return p, q, pts, w


def _quality(prof: LaserProfile) -> np.ndarray:
    q = np.asarray(prof.quality, dtype=float)
    n = prof.pts_S.shape[0]
    return q if q.shape == (n,) else np.broadcast_to(q, (n,))


def _check_each(profiles, poses) -> None:
    """The input checks of :func:`assemble_scan` profile by profile: ``ValueError`` naming the first
    profile whose time goes backwards, whose pose is not a finite position and unit quaternion, or
    whose points are not finite."""
    t_prev = -np.inf
    for k, (prof, (p_i, q_i)) in enumerate(zip(profiles, poses)):
        if prof.t < t_prev:
            raise ValueError(f"assemble_scan: profile {k} time {prof.t!r} s is before the previous {t_prev!r} s")
        t_prev = prof.t
        _pose(p_i, q_i, f"pose of profile {k}")
        if prof.pts_S.shape[0] and not np.isfinite(prof.pts_S).all():
            raise ValueError(f"assemble_scan: profile {k} (t={prof.t!r} s) has non-finite points")


def interpolate_pose(t: float, a: tuple, b: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(p_O, q_OB)`` at ``t`` [s] between ``a = (t0, p0, q0)`` and ``b = (t1, p1, q1)``.

    Position linear, attitude slerp ``q = q0 ⊗ exp(s log(q0* ⊗ q1))`` on the shorter arc,
    ``s = (t − t0)/(t1 − t0)``. Raises ``ValueError`` when ``t`` lies outside ``[t0, t1]`` (1 µs slack).
    The attitude is :func:`slerp_floats`, ``frames.quat_mul``/``log_quat``/``exp_quat`` on floats."""
    t0, p0, q0 = a
    t1, p1, q1 = b
    if not (math.isfinite(t) and math.isfinite(t0) and math.isfinite(t1)) or t1 < t0:
        raise ValueError(f"interpolate_pose: need finite t0 <= t1, got t0={t0!r}, t1={t1!r}, t={t!r}")
    if t < t0 - 1e-6 or t > t1 + 1e-6:
        raise ValueError(f"interpolate_pose: t={t!r} s outside [{t0!r}, {t1!r}] s")
    p0, q0 = np.asarray(p0, float), np.asarray(q0, float)
    if t1 - t0 < 1e-12:
        return p0.copy(), q0.copy()
    s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
    p = p0 + s * (np.asarray(p1, float) - p0)
    return p, np.array(slerp_floats(*q0.tolist(), *np.asarray(q1, float).tolist(), s))


def slerp_floats(aw, ax, ay, az, bw, bx, by, bz, s):
    """``q0 ⊗ exp_quat(s log_quat(q0* ⊗ q1))`` for ``q0 = (aw, ax, ay, az)``, ``q1 = (bw, bx, by, bz)``
    and ``s`` [-] on floats: the operations of ``frames.quat_mul``, ``quat_normalize``, ``log_quat``
    and ``exp_quat`` in their order (Solà 2017, eq. 12, 101, 105; a norm is the square root of the
    squares summed left to right, as numpy's ``dot``). ``ValueError`` as ``quat_normalize``."""
    rw, rx, ry, rz = qmul_floats(aw, -ax, -ay, -az, bw, bx, by, bz)  # q0* ⊗ q1
    n = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {np.array([rw, rx, ry, rz])!r} has no direction (norm {n})")
    rw, rx, ry, rz = rw / n, rx / n, ry / n, rz / n
    if not rw >= 0.0:
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    sv = math.sqrt(rx * rx + ry * ry + rz * rz)
    if sv < frames.EPS_ANGLE:  # log_quat's small-angle branch: 2 v / w
        dx, dy, dz = 2.0 * rx / rw, 2.0 * ry / rw, 2.0 * rz / rw
    else:
        k = 2.0 * math.atan2(sv, rw)
        dx, dy, dz = k * rx / sv, k * ry / sv, k * rz / sv
    return qmul_floats(aw, ax, ay, az, *expq_floats(s * dx, s * dy, s * dz))
