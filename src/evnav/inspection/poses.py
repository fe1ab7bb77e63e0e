"""The navigator's poses at many profile times at once: :func:`evnav.nav.scan.interpolate_pose` and
:func:`evnav.frames.quat_to_dcm` over arrays (the same formulas row by row, Solà 2017 eq. 101, 105, 115),
so a batch of profiles is placed without a Python loop per profile."""

from __future__ import annotations

import numpy as np

EPS_ANGLE = 1e-8  # as evnav.frames


def _mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products ``p ⊗ q`` of ``(N, 4)`` quaternions (Solà 2017, eq. 12)."""
    pw, px, py, pz = p.T
    qw, qx, qy, qz = q.T
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw], axis=1)


def quat_to_dcm_batch(q: np.ndarray) -> np.ndarray:
    """``C_AB`` ``(N, 3, 3)`` from ``q_AB`` ``(N, 4)`` (Solà 2017, eq. 115, as ``frames.quat_to_dcm_floats``)."""
    w, x, y, z = q.T
    x2, y2, z2 = x + x, y + y, z + z
    xx, yy, zz, xy, xz, yz = x * x2, y * y2, z * z2, x * y2, x * z2, y * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return np.stack([1.0 - (yy + zz), xy - wz, xz + wy, xy + wz, 1.0 - (xx + zz), yz - wx,
                     xz - wy, yz + wx, 1.0 - (xx + yy)], axis=1).reshape(-1, 3, 3)


def interpolate_poses(t, t0, p0, q0, t1, p1, q1) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(p_O (N, 3), q_OB (N, 4))`` at times ``t`` ``(N,)`` [s] between ``(t0, p0, q0)`` and
    ``(t1, p1, q1)`` row by row: position linear, attitude slerp on the shorter arc (as
    :func:`evnav.nav.scan.interpolate_pose`; the caller brackets ``t``)."""
    dt = t1 - t0
    same = dt < 1e-12
    s = np.clip((t - t0) / np.where(same, 1.0, dt), 0.0, 1.0)
    p = p0 + s[:, None] * (p1 - p0)
    # log(q0* ⊗ q1), the representative of non-negative scalar part (frames.log_quat)
    r = _mul(q0 * np.array([1.0, -1.0, -1.0, -1.0]), q1)
    r /= np.linalg.norm(r, axis=1)[:, None]
    r *= np.where(r[:, :1] >= 0.0, 1.0, -1.0)
    v = r[:, 1:]
    sv = np.linalg.norm(v, axis=1)
    small = sv < EPS_ANGLE
    with np.errstate(invalid="ignore", divide="ignore"):
        dq = np.where(small[:, None], 2.0 * v / r[:, :1], (2.0 * np.arctan2(sv, r[:, 0]) / sv)[:, None] * v)
    phi = s[:, None] * dq
    a = np.linalg.norm(phi, axis=1)
    tiny = a < EPS_ANGLE
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(tiny[:, None], np.column_stack([np.ones_like(a), 0.5 * phi]),
                     np.column_stack([np.cos(0.5 * a), (np.sin(0.5 * a) / a)[:, None] * phi]))
    e[tiny] /= np.linalg.norm(e[tiny], axis=1)[:, None]
    q = _mul(q0, e)
    p[same], q[same] = p0[same], q0[same]
    return p, q
