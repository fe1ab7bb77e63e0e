"""Strapdown prediction in the target's orbit frame O (paper eq. 5-6).

The nominal state is ``[p_O, v_O, q_OB, b_a, b_g]`` (docs/conventions.md, sec. 3-5):

- translation, eq. 5 (Hill / Clohessy-Wiltshire in O axes)::

      d/dt [p; v] = A(n) [p; v] + [0; C_OB (f_m - b_a)],   A = [[0, I], [K(n), -2 skew(omega_IO_O)]]

  with ``K(n) = diag(3n^2, -n^2, 0)`` and ``omega_IO_O = (0, -n, 0)``; integrated exactly for the input
  held constant over the step, the attitude taken at mid-interval;
- attitude, eq. 6 in our frames: ``q_OB' = 1/2 q_OB ⊗ omega_OB_B``,
  ``omega_OB_B = omega_IB_B - C_BO omega_IO_O``; exactly, for a constant orbit rate and a body
  increment ``dtheta_B = (omega_m - b_g) dt``::

      q_OB(k+1) = exp(-omega_IO_O dt) ⊗ q_OB(k) ⊗ exp(dtheta_B)

Beside the paper's accelerometer-driven translation, :func:`predict_commanded` drives eq. 5 with the
*commanded* specific force ``C_OB f_cmd_B`` instead of ``C_OB (f_m - b_a)`` (the "thrust" prediction of
docs/conventions.md, sec. 10); the attitude is the same gyro step.

The hot path works on Python floats and cached per-``dt`` constants (it runs at the IMU rate): eq. 5
on the 27 non-zeros of its held-input transition, no numpy product.
States are never modified in place; :func:`predict` returns a new one that may share arrays with
its input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from evnav.frames import EPS_ANGLE, quat_to_dcm_floats
from evnav.messages import ImuSample


@dataclass(slots=True)
class NominalState:
    """Nominal (estimated) navigation state at time ``t`` [s].

    ``p_O`` [m], ``v_O`` [m/s]: position and velocity relative to the orbit-frame origin, O axes;
    ``q_OB`` attitude (Hamilton, scalar first); ``b_a`` [m/s^2], ``b_g`` [rad/s]: accelerometer and
    gyro bias estimates, B axes. Arrays are float64 and treated as immutable.
    """

    t: float
    p_O: np.ndarray
    v_O: np.ndarray
    q_OB: np.ndarray
    b_a: np.ndarray
    b_g: np.ndarray

    @classmethod
    def from_arrays(cls, t, p_O, v_O, q_OB, b_a=(0.0, 0.0, 0.0), b_g=(0.0, 0.0, 0.0)) -> NominalState:
        """Checked constructor: shapes, finiteness, unit quaternion (normalised)."""
        vals = {}
        for name, a, shape in (("p_O", p_O, (3,)), ("v_O", v_O, (3,)), ("q_OB", q_OB, (4,)),
                               ("b_a", b_a, (3,)), ("b_g", b_g, (3,))):
            a = np.array(a, dtype=float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"nominal state {name}={a!r} must be a finite array of shape {shape}")
            vals[name] = a
        nq = float(np.linalg.norm(vals["q_OB"]))
        if nq < 1e-6:
            raise ValueError(f"nominal state q_OB={vals['q_OB']!r} has no direction")
        vals["q_OB"] = vals["q_OB"] / nq
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"nominal state t={t!r} is not finite")
        return cls(t=t, **vals)


def mean_motion(mu: float, r: float) -> float:
    """Mean motion ``n = sqrt(mu / r^3)`` [rad/s] of a circular orbit of radius ``r`` [m]."""
    if not (math.isfinite(mu) and mu > 0.0):
        raise ValueError(f"gravitational parameter mu={mu!r} must be positive")
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"orbit radius r={r!r} must be positive")
    return math.sqrt(mu / r**3)


def omega_IO_O(n: float) -> np.ndarray:
    """Angular velocity of O relative to I in O axes, ``(0, -n, 0)`` [rad/s] (y_O is against the orbit normal)."""
    return np.array([0.0, -n, 0.0])


def hill_matrix(n: float) -> np.ndarray:
    """System matrix ``A`` (6x6) of eq. 5 for the state ``[p_O; v_O]``.

    ``A = [[0, I], [K, -2 skew(omega_IO_O)]]``, ``K = diag(3n^2, -n^2, 0)``; ``skew((0, -n, 0))``
    is the matrix the paper prints as ``[n x]`` (docs/conventions.md, sec. 3).
    """
    A = np.zeros((6, 6))
    A[0:3, 3:6] = np.eye(3)
    A[3, 0] = 3.0 * n * n
    A[4, 1] = -n * n
    # -2 skew((0, -n, 0)) = -2 [[0, 0, -n], [0, 0, 0], [n, 0, 0]]
    A[3, 5] = 2.0 * n
    A[5, 3] = -2.0 * n
    return A


@lru_cache(maxsize=64)
def hill_discrete(n: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` of eq. 5 over ``dt`` [s] for an input held constant: ``x+ = Phi x + Gamma u``.

    ``Phi = expm(A dt)`` (6x6), ``Gamma = int_0^dt expm(A s) ds [0; I]`` (6x3), both from one
    exponential of the augmented 9x9 matrix ``[[A, B], [0, 0]] dt`` (Van Loan 1978). Read-only.
    """
    M = np.zeros((9, 9))
    M[0:6, 0:6] = hill_matrix(n) * dt
    M[3:6, 6:9] = np.eye(3) * dt
    E = expm(M)
    Phi, Gam = E[0:6, 0:6].copy(), E[0:6, 6:9].copy()
    Phi.setflags(write=False)
    Gam.setflags(write=False)
    return Phi, Gam


@lru_cache(maxsize=64)
def _step_constants(n: float, dt: float) -> tuple[np.ndarray, float, float, float, float]:
    """``[Phi | Gamma]`` (6x9) and the orbit-frame quarter/half-angle sines and cosines for ``dt``."""
    Phi, Gam = hill_discrete(n, dt)
    PG = np.hstack([Phi, Gam])
    PG.setflags(write=False)
    # exp(-omega_IO_O dt) is a rotation by +n dt about y_O: (cos(n dt/2), 0, sin(n dt/2), 0)
    return PG, math.cos(0.5 * n * dt), math.sin(0.5 * n * dt), math.cos(0.25 * n * dt), math.sin(0.25 * n * dt)


def round_dt(dt: float) -> float:
    """``dt`` [s] rounded to whole nanoseconds (kept as is below 0.5 ns), so that the per-``dt``
    matrices are cached across samples."""
    dt_ns = round(dt * 1e9)
    return dt_ns / 1e9 if dt_ns > 0 else dt


def step_dt(state_t: float, imu: ImuSample) -> float:
    """Elapsed time [s] from the state to the sample, rounded by :func:`round_dt` (the rounding,
    < 0.5 ns, does not accumulate: the new state takes the sample's time). ``ValueError`` naming
    ``t`` unless it is positive."""
    t = float(imu.t)
    dt = t - state_t
    if not dt > 0.0 or not math.isfinite(dt):
        raise ValueError(f"IMU sample t={t!r} is not after the state time t={state_t!r}")
    return round_dt(dt)


def imu_floats(imu: ImuSample, checked: bool = False) -> tuple[float, float, float, float, float, float]:
    """``(wx, wy, wz, fx, fy, fz)`` of a sample; ``ValueError`` naming the field if not finite or not (3,).
    ``checked``: the sample passed :meth:`ImuSample.check` (the navigator's door): not checked again."""
    w, f = imu.omega_IB_B, imu.f_B
    if checked:
        return (*w.tolist(), *f.tolist())
    if w.shape != (3,):
        raise ValueError(f"IMU sample omega_IB_B has shape {w.shape}, expected (3,)")
    if f.shape != (3,):
        raise ValueError(f"IMU sample f_B has shape {f.shape}, expected (3,)")
    wx, wy, wz = w.tolist()
    fx, fy, fz = f.tolist()
    if not math.isfinite(wx + wy + wz):
        raise ValueError(f"IMU sample omega_IB_B={w.tolist()} at t={imu.t} is not finite")
    if not math.isfinite(fx + fy + fz):
        raise ValueError(f"IMU sample f_B={f.tolist()} at t={imu.t} is not finite")
    return wx, wy, wz, fx, fy, fz


def qmul_floats(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product of two quaternions given as floats (Solà 2017, eq. 12)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def expq_floats(x, y, z):
    """``exp(r)`` of a rotation vector ``r = (x, y, z)`` [rad] as a float 4-tuple (:func:`frames.exp_quat`'s
    formula: Solà 2017, eq. 101; below ``EPS_ANGLE`` the first-order quaternion, normalised)."""
    a = math.sqrt(x * x + y * y + z * z)
    if a < EPS_ANGLE:
        w, x, y, z = 1.0, 0.5 * x, 0.5 * y, 0.5 * z
        m = math.sqrt(w * w + x * x + y * y + z * z)
        return w / m, x / m, y / m, z / m
    h = math.sin(0.5 * a) / a
    return math.cos(0.5 * a), h * x, h * y, h * z


def attitude_step(q, n, dt, dthx, dthy, dthz):
    """Mid-interval and end attitudes ``(q_mid, q_end)`` as float 4-tuples (eq. 6, exact form).

    ``q_end = exp(-omega_IO_O dt) ⊗ q ⊗ exp(dtheta)``, ``q_mid`` the same with ``dt/2``, ``dtheta/2``;
    ``q_end`` is normalised. ``exp(dtheta/2)`` (Solà 2017, eq. 101), the products (eq. 12, as
    :func:`qmul_floats`) and the orbit rotation about y_O on the left written out (the IMU-rate path).
    """
    _, c1, s1, c2, s2 = _step_constants(n, dt)
    ang = math.sqrt(dthx * dthx + dthy * dthy + dthz * dthz)  # half_increment(dtheta)
    if ang < 1e-8:
        hw, k = 1.0 - ang * ang / 32.0, 0.25
    else:
        hw, k = math.cos(0.25 * ang), math.sin(0.25 * ang) / ang
    hx, hy, hz = k * dthx, k * dthy, k * dthz
    # exp(dtheta) = exp(dtheta/2)^2 = (hw^2 - |h|^2, 2 hw h)
    ew, ex, ey, ez = hw * hw - hx * hx - hy * hy - hz * hz, 2 * hw * hx, 2 * hw * hy, 2 * hw * hz
    qw, qx, qy, qz = q
    mw, mx, my, mz = (qw * hw - qx * hx - qy * hy - qz * hz, qw * hx + qx * hw + qy * hz - qz * hy,  # q ⊗ h
                      qw * hy - qx * hz + qy * hw + qz * hx, qw * hz + qx * hy - qy * hx + qz * hw)
    qm = c2 * mw - s2 * my, c2 * mx + s2 * mz, c2 * my + s2 * mw, c2 * mz - s2 * mx  # (c, 0, s, 0) ⊗ m
    mw, mx, my, mz = (qw * ew - qx * ex - qy * ey - qz * ez, qw * ex + qx * ew + qy * ez - qz * ey,  # q ⊗ e
                      qw * ey - qx * ez + qy * ew + qz * ex, qw * ez + qx * ey - qy * ex + qz * ew)
    ww, wx, wy, wz = c1 * mw - s1 * my, c1 * mx + s1 * mz, c1 * my + s1 * mw, c1 * mz - s1 * mx
    k = 1.0 / math.sqrt(ww * ww + wx * wx + wy * wy + wz * wz)
    if ww < 0.0:
        k = -k
    return qm, (ww * k, wx * k, wy * k, wz * k)


def force_floats(f_cmd_B) -> tuple[float, float, float]:
    """``(fx, fy, fz)`` of a commanded specific force [m/s^2]; ``ValueError`` naming ``f_cmd_B``
    unless it is 3 finite numbers."""
    try:
        a = f_cmd_B.tolist() if isinstance(f_cmd_B, np.ndarray) else list(f_cmd_B)
        fx, fy, fz = (float(v) for v in a)
    except (TypeError, ValueError):
        raise ValueError(f"commanded specific force f_cmd_B={f_cmd_B!r} must be 3 numbers") from None
    if not math.isfinite(fx + fy + fz):
        raise ValueError(f"commanded specific force f_cmd_B={a} is not finite")
    return fx, fy, fz


# Non-zero entries of [Phi | Gamma] (6x9) per row: eq. 5 couples x, z and their rates in the orbit
# plane, y and its rate out of it, and the stiffness K has no z column (z drifts freely), so
# expm(A dt) and its integral keep these zeros exactly (checked once per dt by _hill_floats).
_HILL_NZ = ((0, 3, 5, 6, 8), (1, 4, 7), (0, 2, 3, 5, 6, 8), (0, 3, 5, 6, 8), (1, 4, 7), (0, 3, 5, 6, 8))


@lru_cache(maxsize=64)
def _hill_floats(n: float, dt: float) -> tuple[float, ...]:
    """The 27 non-zero entries of ``[Phi | Gamma]`` (:func:`hill_discrete`) as floats, row by row in
    the order of ``_HILL_NZ``; ``RuntimeError`` if an entry taken as zero is not exactly 0."""
    PG = _step_constants(n, dt)[0]
    rest = PG.copy()
    for i, cols in enumerate(_HILL_NZ):
        rest[i, list(cols)] = 0.0
    if rest.any():
        raise RuntimeError(f"eq. 5 transition for n={n!r}, dt={dt!r} has non-zeros outside its structure")
    return tuple(float(PG[i, j]) for i, cols in enumerate(_HILL_NZ) for j in cols)


def propagate(state: NominalState, t: float, dt: float, n: float, tx: float, ty: float, tz: float,
              fx: float, fy: float, fz: float) -> NominalState:
    """One step of eq. 5-6 from plain floats: body increment ``(tx, ty, tz) = (omega_m - b_g) dt``
    [rad] and the body-axis specific force ``(fx, fy, fz)`` [m/s^2] that drives the translation,
    held over ``dt`` [s] (taken at mid-interval attitude); the new state has time ``t`` [s].
    Eq. 5 is ``[p; v]+ = Phi [p; v] + Gamma C_m f`` written out on the non-zeros of ``[Phi | Gamma]``."""
    qm, qe = attitude_step(state.q_OB.tolist(), n, dt, tx, ty, tz)
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = quat_to_dcm_floats(*qm)
    px, py, pz = state.p_O.tolist()
    vx, vy, vz = state.v_O.tolist()
    ux = c00 * fx + c01 * fy + c02 * fz
    uy = c10 * fx + c11 * fy + c12 * fz
    uz = c20 * fx + c21 * fy + c22 * fz
    (a0, a3, a5, a6, a8, b1, b4, b7, c0, c2, c3, c5, c6, c8, d0, d3, d5, d6, d8, e1, e4, e7,
     f0, f3, f5, f6, f8) = _hill_floats(n, dt)
    p = np.array((a0 * px + a3 * vx + a5 * vz + a6 * ux + a8 * uz,
                  b1 * py + b4 * vy + b7 * uy,
                  c0 * px + c2 * pz + c3 * vx + c5 * vz + c6 * ux + c8 * uz))
    v = np.array((d0 * px + d3 * vx + d5 * vz + d6 * ux + d8 * uz,
                  e1 * py + e4 * vy + e7 * uy,
                  f0 * px + f3 * vx + f5 * vz + f6 * ux + f8 * uz))
    return NominalState(t, p, v, np.array(qe), state.b_a, state.b_g)


def predict(state: NominalState, imu: ImuSample, n: float) -> NominalState:
    """Propagate the nominal state to ``imu.t`` with one IMU sample (eq. 5-6).

    ``imu.omega_IB_B`` [rad/s] and ``imu.f_B`` [m/s^2] are held constant over ``dt = imu.t - state.t``;
    the bias estimates are removed; the orbit rate is taken out in body axes through the exact
    attitude step; the translation is integrated exactly for the mid-interval specific force
    ``C_OB(t + dt/2) (f_m - b_a)``. ``n`` [rad/s] is the target's mean motion.
    Raises ``ValueError`` if time does not move forward or a sample field is not finite.
    """
    dt = step_dt(state.t, imu)
    wx, wy, wz, fx, fy, fz = imu_floats(imu)
    gx, gy, gz = state.b_g.tolist()
    ax, ay, az = state.b_a.tolist()
    return propagate(state, float(imu.t), dt, n, (wx - gx) * dt, (wy - gy) * dt, (wz - gz) * dt,
                     fx - ax, fy - ay, fz - az)


def predict_commanded(state: NominalState, imu: ImuSample, n: float, f_cmd_B) -> NominalState:
    """Thrust prediction (docs/conventions.md, sec. 10): eq. 6 from the gyros as in :func:`predict`,
    eq. 5 driven by the commanded specific force ``C_OB(t + dt/2) f_cmd_B`` instead of the
    accelerometers.

    ``f_cmd_B`` [m/s^2] (3,) is the mean commanded specific force over the sample interval in B
    (thruster on-times x nominal thrust directions / estimated mass); ``imu.f_B`` is checked but not
    used. Raises ``ValueError`` as :func:`predict` and if ``f_cmd_B`` is not 3 finite numbers.
    """
    dt = step_dt(state.t, imu)
    wx, wy, wz, _, _, _ = imu_floats(imu)
    fx, fy, fz = force_floats(f_cmd_B)
    gx, gy, gz = state.b_g.tolist()
    return propagate(state, float(imu.t), dt, n, (wx - gx) * dt, (wy - gy) * dt, (wz - gz) * dt, fx, fy, fz)
