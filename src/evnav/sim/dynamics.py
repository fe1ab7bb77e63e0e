"""Truth dynamics of the vehicle: nonlinear relative orbit motion and rigid-body attitude, fixed-step RK4.

The target's centre of mass flies a circular Kepler orbit of radius ``r`` and rate ``n = sqrt(mu/r³)``;
the orbit frame O sits there (x radial out, z along-track, y = z × x) and turns with
``omega_IO_O = (0, -n, 0)``. The vehicle's motion relative to O (two-body gravity of both bodies and
the transport theorem applied twice) is::

    p'' = -2 w × p' - w × (w × p) - mu (R + p)/|R + p|³ + mu R/R³ + C_OB F_B / m,   R = (r, 0, 0)

with the gravity difference evaluated without cancellation: with ``|R + p|² = r² (1 + e)``,
``e = (2 r x + |p|²)/r²`` and ``g = (1 + e)^(-3/2) - 1 = expm1(-1.5 log1p(e))``,
``-mu (R+p)/|R+p|³ + mu R/R³ = -n² (p + (R + p) g)`` (the idea behind Battin's f(q) in Encke's method).

Attitude: ``q_OB' = ½ q_OB ⊗ (omega_IB_B - C_BO omega_IO_O)``, ``J w' = tau - w × J w`` (Euler), with
the gravity-gradient torque ``3 n² r̂_B × J r̂_B``, ``r̂_B = C_BO x_O`` (Wie 2008) on request.
Force and torque are constant in B over a step; mass is constant over a step (the caller updates it).

The inner loop is plain Python floats: one RK4 step costs ~17 µs (benchmarks/bench_dynamics.py).
The onboard filter uses the Hill equations; this truth must not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from evnav.constants import MU_EARTH, R_EARTH
from evnav.frames import exp_quat, exp_so3, quat_mul
from evnav.nav.strapdown import mean_motion

_F8 = np.dtype(np.float64)


def orbit(altitude_m: float = 400e3, mu: float = MU_EARTH, r_earth: float = R_EARTH) -> tuple[float, float]:
    """Radius ``r`` [m] and mean motion ``n = sqrt(mu / r³)`` [rad/s] of a circular orbit."""
    if not (math.isfinite(altitude_m) and altitude_m > -r_earth * 0.5):
        raise ValueError(f"orbit altitude_m must be finite and above the Earth's centre, got {altitude_m!r}")
    r = r_earth + altitude_m
    return r, mean_motion(mu, r)


@dataclass
class TruthState:
    """True vehicle state at ``t`` [s]: position [m] and velocity [m/s] relative to O in O axes,
    attitude ``q_OB`` (unit, scalar first), body rate wrt inertial [rad/s] in B, mass [kg]."""

    t: float
    p_O: np.ndarray
    v_O: np.ndarray
    q_OB: np.ndarray
    omega_IB_B: np.ndarray
    mass_kg: float


class IntervalTruth(NamedTuple):
    """What an ideal IMU sees over one step ``(t, t + dt]``, B axes."""

    omega_IB_B_mean: np.ndarray  # Δθ_IB_B / dt [rad/s], Δθ = log(q_IB(t)* ⊗ q_IB(t + dt))
    f_B_mean: np.ndarray  # F_B / m [m/s²] (force and mass constant over the step)


def _floats(name: str, v, n: int) -> list[float]:
    if type(v) is np.ndarray and v.dtype == _F8 and v.shape == (n,):  # the usual case, without a copy
        return v.tolist()
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a.tolist()


class TruthDynamics:
    """Fixed-step RK4 propagator of :class:`TruthState` for a vehicle of inertia ``J_B`` [kg m²].

    ``altitude_m`` [m] of the target's circular orbit, ``mu`` [m³/s²], ``r_earth`` [m];
    ``gravity_gradient`` adds the gravity-gradient torque.
    """

    def __init__(self, J_B, altitude_m: float = 400e3, mu: float = MU_EARTH, r_earth: float = R_EARTH,
                 gravity_gradient: bool = True):
        J = np.asarray(J_B, dtype=float)
        if J.shape != (3, 3) or not np.all(np.isfinite(J)):
            raise ValueError(f"J_B must be a finite 3x3 matrix, got shape {J.shape}")
        if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * np.abs(J).max()):
            raise ValueError(f"J_B must be symmetric, got {J.tolist()}")
        if np.linalg.eigvalsh(J).min() <= 0.0:
            raise ValueError(f"J_B must be positive definite, got eigenvalues {np.linalg.eigvalsh(J).tolist()}")
        self.J_B = J.copy()
        self.r, self.n = orbit(altitude_m, mu, r_earth)
        self.gravity_gradient = bool(gravity_gradient)
        k_gg = 3.0 * self.n**2 if gravity_gradient else 0.0
        self._deriv = _make_derivative(self.r, self.n, J, np.linalg.inv(J), k_gg)
        self._dt_cached = None
        self._e_half = (1.0, 0.0)

    def step(self, state: TruthState, F_B, tau_B, dt: float = 0.01) -> tuple[TruthState, IntervalTruth]:
        """Advance ``state`` by ``dt`` [s] under force ``F_B`` [N] and torque ``tau_B`` [N m], both
        constant in B over the step. Returns the new state and the ideal IMU truth for the interval."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dynamics step dt must be finite and > 0, got {dt!r}")
        if not math.isfinite(state.t):
            raise ValueError(f"TruthState.t must be finite, got {state.t!r}")
        m = float(state.mass_kg)
        if not (m > 0.0 and math.isfinite(m)):
            raise ValueError(f"TruthState.mass_kg must be finite and > 0, got {state.mass_kg!r}")
        fx, fy, fz = _floats("F_B", F_B, 3)
        tx, ty, tz = _floats("tau_B", tau_B, 3)
        q0 = _floats("TruthState.q_OB", state.q_OB, 4)
        qn = math.sqrt(q0[0] * q0[0] + q0[1] * q0[1] + q0[2] * q0[2] + q0[3] * q0[3])
        if not abs(qn - 1.0) < 1e-6:
            raise ValueError(f"TruthState.q_OB must be a unit quaternion, got {q0} (norm {qn})")
        fx, fy, fz = fx / m, fy / m, fz / m
        y = _floats("TruthState.p_O", state.p_O, 3) + _floats("TruthState.v_O", state.v_O, 3) + q0 \
            + _floats("TruthState.omega_IB_B", state.omega_IB_B, 3)

        d = self._deriv
        h2 = 0.5 * dt
        k1 = d(y, fx, fy, fz, tx, ty, tz)
        k2 = d([a + h2 * b for a, b in zip(y, k1)], fx, fy, fz, tx, ty, tz)
        k3 = d([a + h2 * b for a, b in zip(y, k2)], fx, fy, fz, tx, ty, tz)
        k4 = d([a + dt * b for a, b in zip(y, k3)], fx, fy, fz, tx, ty, tz)
        h6 = dt / 6.0
        y1 = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]
        if not math.isfinite(sum(y1)):
            raise ValueError(f"dynamics step from t={state.t!r} produced a non-finite state "
                             f"(state {state!r}, force {F_B!r}, torque {tau_B!r})")

        qw, qx, qy, qz = y1[6:10]
        s = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * s, qx * s, qy * s, qz * s

        # Rotation increment wrt I: q_IB(t)* ⊗ q_IB(t+dt) = q_OB(t)* ⊗ exp(omega_IO_O dt) ⊗ q_OB(t+dt)
        # because q_IO(t+dt) = q_IO(t) ⊗ exp(omega_IO_O dt) (omega_IO_O is constant in O).
        if dt != self._dt_cached:
            self._dt_cached = dt
            self._e_half = (math.cos(0.5 * self.n * dt), -math.sin(0.5 * self.n * dt))  # exp_quat((0,-n dt,0))
        ew, ey = self._e_half
        aw, ax, ay, az = q0[0], -q0[1], -q0[2], -q0[3]  # q_OB(t)*
        # b = a ⊗ e, e = (ew, 0, ey, 0)
        bw = aw * ew - ay * ey
        bx = ax * ew - az * ey
        by = aw * ey + ay * ew
        bz = az * ew + ax * ey
        # c = b ⊗ q_OB(t+dt)
        cw = bw * qw - bx * qx - by * qy - bz * qz
        cx = bw * qx + bx * qw + by * qz - bz * qy
        cy = bw * qy - bx * qz + by * qw + bz * qx
        cz = bw * qz + bx * qy - by * qx + bz * qw
        if cw < 0.0:
            cw, cx, cy, cz = -cw, -cx, -cy, -cz
        sv = math.sqrt(cx * cx + cy * cy + cz * cz)
        k = 2.0 * math.atan2(sv, cw) / sv / dt if sv > 1e-12 else 2.0 / cw / dt  # log_quat / dt

        new = TruthState(
            t=state.t + dt,
            p_O=np.array(y1[0:3]),
            v_O=np.array(y1[3:6]),
            q_OB=np.array((qw, qx, qy, qz)),
            omega_IB_B=np.array(y1[10:13]),
            mass_kg=m,
        )
        return new, IntervalTruth(np.array((k * cx, k * cy, k * cz)), np.array((fx, fy, fz)))


def _make_derivative(r: float, n: float, J: np.ndarray, Jinv: np.ndarray, k_gg: float):
    """The state derivative as a closure over the constants (plain floats for speed)."""
    n2 = n * n
    two_n = 2.0 * n
    inv_r2 = 1.0 / (r * r)
    J00, J01, J02, J10, J11, J12, J20, J21, J22 = J.ravel().tolist()
    I00, I01, I02, I10, I11, I12, I20, I21, I22 = Jinv.ravel().tolist()
    expm1, log1p = math.expm1, math.log1p

    def deriv(y, fx, fy, fz, tx, ty, tz):
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = y
        # C_OB: frames.quat_to_dcm_floats written out (the same operations, without the call)
        x2, y2, z2 = qx + qx, qy + qy, qz + qz
        xx, yy, zz = qx * x2, qy * y2, qz * z2
        xy, xz, yz = qx * y2, qx * z2, qy * z2
        sx, sy, sz = qw * x2, qw * y2, qw * z2
        c00, c01, c02 = 1.0 - (yy + zz), xy - sz, xz + sy
        c10, c11, c12 = xy + sz, 1.0 - (xx + zz), yz - sx
        c20, c21, c22 = xz - sy, yz + sx, 1.0 - (xx + yy)
        # translation: exact two-body gravity difference + frame terms + thrust in O
        e = (2.0 * r * px + px * px + py * py + pz * pz) * inv_r2
        g = expm1(-1.5 * log1p(e))
        ax = two_n * vz - n2 * (r + px) * g + c00 * fx + c01 * fy + c02 * fz
        ay = -n2 * py * (1.0 + g) + c10 * fx + c11 * fy + c12 * fz
        az = -two_n * vx - n2 * pz * g + c20 * fx + c21 * fy + c22 * fz
        # attitude kinematics: omega_OB_B = omega_IB_B - C_BO omega_IO_O, C_BO omega_IO_O = -n C_OB[1, :]
        ox, oy, oz = wx + n * c10, wy + n * c11, wz + n * c12
        dqw = -0.5 * (qx * ox + qy * oy + qz * oz)
        dqx = 0.5 * (qw * ox + qy * oz - qz * oy)
        dqy = 0.5 * (qw * oy - qx * oz + qz * ox)
        dqz = 0.5 * (qw * oz + qx * oy - qy * ox)
        # Euler: J w' = tau + tau_gg - w × J w, tau_gg = 3 n² r̂ × J r̂ with r̂_B = C_OB[0, :]
        hx = J00 * wx + J01 * wy + J02 * wz
        hy = J10 * wx + J11 * wy + J12 * wz
        hz = J20 * wx + J21 * wy + J22 * wz
        mx = tx - (wy * hz - wz * hy)
        my = ty - (wz * hx - wx * hz)
        mz = tz - (wx * hy - wy * hx)
        if k_gg:
            jx = J00 * c00 + J01 * c01 + J02 * c02
            jy = J10 * c00 + J11 * c01 + J12 * c02
            jz = J20 * c00 + J21 * c01 + J22 * c02
            mx += k_gg * (c01 * jz - c02 * jy)
            my += k_gg * (c02 * jx - c00 * jz)
            mz += k_gg * (c00 * jy - c01 * jx)
        return (
            vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz,
            I00 * mx + I01 * my + I02 * mz,
            I10 * mx + I11 * my + I12 * mz,
            I20 * mx + I21 * my + I22 * mz,
        )

    return deriv


def quat_IO(t: float, n: float) -> np.ndarray:
    """``q_IO(t)`` with I chosen to coincide with O at ``t = 0``: ``exp_quat(omega_IO_O t)``."""
    return exp_quat(np.array([0.0, -n * t, 0.0]))


def target_inertial(t: float, r: float, n: float) -> tuple[np.ndarray, np.ndarray]:
    """Target position [m] and velocity [m/s] in I (Earth-centred, equal to O's axes at ``t = 0``)."""
    C_IO = exp_so3(np.array([0.0, -n * t, 0.0]))
    return C_IO @ np.array([r, 0.0, 0.0]), C_IO @ np.array([0.0, 0.0, n * r])


def inertial_from_orbit(t: float, p_O, v_O, n: float) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle position and velocity relative to the target in I axes from ``p_O``, ``v_O``:
    ``rho_I = C_IO p_O``, ``rho_dot_I = C_IO (v_O + omega_IO_O × p_O)`` (transport theorem)."""
    C_IO = exp_so3(np.array([0.0, -n * t, 0.0]))
    w = np.array([0.0, -n, 0.0])
    p_O = np.asarray(p_O, dtype=float)
    return C_IO @ p_O, C_IO @ (np.asarray(v_O, dtype=float) + np.cross(w, p_O))


def orbit_from_inertial(t: float, rho_I, rho_dot_I, n: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`inertial_from_orbit`."""
    C_OI = exp_so3(np.array([0.0, n * t, 0.0]))
    w = np.array([0.0, -n, 0.0])
    p_O = C_OI @ np.asarray(rho_I, dtype=float)
    return p_O, C_OI @ np.asarray(rho_dot_I, dtype=float) - np.cross(w, p_O)


def quat_IB(t: float, q_OB, n: float) -> np.ndarray:
    """``q_IB = q_IO(t) ⊗ q_OB``."""
    return quat_mul(quat_IO(t, n), np.asarray(q_OB, dtype=float))
