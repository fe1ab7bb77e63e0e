"""Rotations and rigid transforms: Hamilton quaternions (scalar first), DCMs, SO(3) exp/log.

Conventions (docs/conventions.md):
- ``q_AB`` is a unit Hamilton quaternion ``[w, x, y, z]`` with ``v_A = q_AB ⊗ v_B ⊗ q_AB*``;
  ``C_AB = quat_to_dcm(q_AB)`` so that ``v_A = C_AB @ v_B``.
- Composition follows the frames: ``q_AC = q_AB ⊗ q_BC``, ``C_AC = C_AB @ C_BC``.
- Attitude perturbations are local (right): ``q_true = q_est ⊗ exp_quat(dtheta_B)``,
  ``C_true = C_est @ exp_so3(dtheta_B)`` (Solà 2017, "Quaternion kinematics for the error-state
  Kalman filter", sec. 4 and 7).
- ``T_AB`` is the 4×4 homogeneous transform taking B points to A: ``p_A = T_AB @ [p_B, 1]``.

Everything works on float64 numpy arrays of single rotations; the ``*_floats`` kernels take and
return plain Python floats for the paths that run at the IMU rate (strapdown, transition, truth).
"""

from __future__ import annotations

import math

import numpy as np

EPS_ANGLE = 1e-8


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative scalar part (one representative of ±q)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q!r} has no direction (norm {n})")
    q = q / n
    return q if q[0] >= 0.0 else -q


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (Solà 2017, eq. 12)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate = inverse of a unit quaternion: ``q_BA = quat_conj(q_AB)``."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """``C_AB`` from ``q_AB`` (Solà 2017, eq. 115)."""
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    return np.array(quat_to_dcm_floats(w, x, y, z)).reshape(3, 3)


def quat_to_dcm_floats(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """Row-major entries of ``C_AB`` from ``q_AB = (w, x, y, z)`` as floats (Solà 2017, eq. 115): the one
    place of the formula, on plain floats for the hot paths (strapdown, transition, truth dynamics)."""
    x2, y2, z2 = x + x, y + y, z + z  # doubling is exact: 2 (a ± b) == 2a ± 2b to the last bit
    xx, yy, zz = x * x2, y * y2, z * z2
    xy, xz, yz = x * y2, x * z2, y * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return (1.0 - (yy + zz), xy - wz, xz + wy,
            xy + wz, 1.0 - (xx + zz), yz - wx,
            xz - wy, yz + wx, 1.0 - (xx + yy))


def dcm_to_quat(C: np.ndarray) -> np.ndarray:
    """``q_AB`` from ``C_AB`` (Shepperd's method, numerically safe for every angle)."""
    C = np.asarray(C, dtype=float)
    tr = np.trace(C)
    d = np.array([tr, C[0, 0], C[1, 1], C[2, 2]])
    i = int(np.argmax(d))
    if i == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        q = [w, (C[2, 1] - C[1, 2]) / (4 * w), (C[0, 2] - C[2, 0]) / (4 * w), (C[1, 0] - C[0, 1]) / (4 * w)]
    elif i == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * C[0, 0] - tr)
        q = [(C[2, 1] - C[1, 2]) / (4 * x), x, (C[0, 1] + C[1, 0]) / (4 * x), (C[0, 2] + C[2, 0]) / (4 * x)]
    elif i == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * C[1, 1] - tr)
        q = [(C[0, 2] - C[2, 0]) / (4 * y), (C[0, 1] + C[1, 0]) / (4 * y), y, (C[1, 2] + C[2, 1]) / (4 * y)]
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * C[2, 2] - tr)
        q = [(C[1, 0] - C[0, 1]) / (4 * z), (C[0, 2] + C[2, 0]) / (4 * z), (C[1, 2] + C[2, 1]) / (4 * z), z]
    return quat_normalize(np.array(q))


def exp_quat(phi: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``phi`` [rad] (Solà 2017, eq. 101)."""
    phi = np.asarray(phi, dtype=float)
    a = np.linalg.norm(phi)
    if a < EPS_ANGLE:
        q = np.array([1.0, 0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2]])
        return q / np.linalg.norm(q)
    s = np.sin(0.5 * a) / a
    return np.array([np.cos(0.5 * a), s * phi[0], s * phi[1], s * phi[2]])


def log_quat(q: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of ``q``, angle in [0, π] (Solà 2017, eq. 105)."""
    q = quat_normalize(q)
    v = q[1:]
    sv = np.linalg.norm(v)
    if sv < EPS_ANGLE:
        return 2.0 * v / q[0]
    return 2.0 * np.arctan2(sv, q[0]) * v / sv


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``phi`` (Rodrigues)."""
    phi = np.asarray(phi, dtype=float)
    a = np.linalg.norm(phi)
    K = skew(phi)
    if a < EPS_ANGLE:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(a) / a) * K + ((1.0 - np.cos(a)) / (a * a)) * K @ K


def log_so3(C: np.ndarray) -> np.ndarray:
    """Rotation vector of the rotation matrix ``C``."""
    return log_quat(dcm_to_quat(C))


def right_jacobian_floats(ax: float, ay: float, az: float) -> list[float]:
    """Row-major entries of ``exp_so3(a)^T`` then of ``Jr(a)`` (18 floats), with
    ``exp(a + d) ≈ exp(a) exp(Jr(a) d)`` (Solà 2017, eq. 77 and 183): both from the same coefficients.

    With ``K = skew(a)``, ``K^2 = a a^T - |a|^2 I``: ``R = I + c1 K + c2 K^2``, ``Jr = I - c2 K + c3 K^2``.
    """
    t2 = ax * ax + ay * ay + az * az
    if t2 < 1e-8:  # series, error below |a|^4 / 120
        c1, c2, c3 = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        t = math.sqrt(t2)
        sn, cs = math.sin(t), math.cos(t)
        c1, c2, c3 = sn / t, (1.0 - cs) / t2, (t - sn) / (t2 * t)
    xx, yy, zz, xy, xz, yz = ax * ax - t2, ay * ay - t2, az * az - t2, ax * ay, ax * az, ay * az
    # R^T = I - c1 K + c2 K^2
    return [1.0 + c2 * xx, c1 * az + c2 * xy, -c1 * ay + c2 * xz,
            -c1 * az + c2 * xy, 1.0 + c2 * yy, c1 * ax + c2 * yz,
            c1 * ay + c2 * xz, -c1 * ax + c2 * yz, 1.0 + c2 * zz,
            1.0 + c3 * xx, c2 * az + c3 * xy, -c2 * ay + c3 * xz,
            -c2 * az + c3 * xy, 1.0 + c3 * yy, c2 * ax + c3 * yz,
            c2 * ay + c3 * xz, -c2 * ax + c3 * yz, 1.0 + c3 * zz]


def rotation_angle(C_or_q: np.ndarray) -> float:
    """Angle [rad] of a rotation given as DCM or quaternion."""
    a = np.asarray(C_or_q, dtype=float)
    return float(np.linalg.norm(log_so3(a) if a.shape == (3, 3) else log_quat(a)))


def transform(C_AB: np.ndarray, p_AB_A: np.ndarray) -> np.ndarray:
    """4×4 ``T_AB`` from rotation ``C_AB`` and the position of B's origin in A."""
    T = np.eye(4)
    T[:3, :3] = C_AB
    T[:3, 3] = p_AB_A
    return T


def transform_inv(T_AB: np.ndarray) -> np.ndarray:
    """``T_BA`` from ``T_AB``."""
    C = T_AB[:3, :3]
    return transform(C.T, -C.T @ T_AB[:3, 3])


def apply(T_AB: np.ndarray, pts_B: np.ndarray) -> np.ndarray:
    """``pts_A = T_AB · pts_B`` for ``(N, 3)`` points."""
    return pts_B @ T_AB[:3, :3].T + T_AB[:3, 3]


def attitude_error(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Local attitude error ``dtheta`` [rad] with ``q_true = q_est ⊗ exp(dtheta)``, estimate minus truth
    is ``-dtheta``; this returns ``log(q_true* ⊗ q_est)``, the rotation taking truth to estimate, in body axes."""
    return log_quat(quat_mul(quat_conj(q_true), q_est))
