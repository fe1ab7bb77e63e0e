"""Error-state transition of the strapdown prediction: ``Phi`` and ``Qd`` (paper eq. 10).

:func:`error_transition` gives ``Phi``, the exact Jacobian of one :func:`strapdown.predict` step
(``prediction="imu"``: eq. 5 driven by the accelerometers) or of :func:`strapdown.predict_commanded`
(``"thrust"``: driven by the commanded thrust), checked block by block against finite differences in
tests/test_eskf.py, and ``Qd`` from the noise densities of :class:`ProcessNoise`. Derivation:
docs/conventions.md, sec. 6, 7 and 10. Error state as in :mod:`evnav.nav.eskf`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from evnav import frames
from evnav.messages import IDX_BA, IDX_BG, IDX_TH, N_ERR, ImuSample
from evnav.nav import strapdown as sd

_I3 = np.eye(3)


@dataclass(frozen=True)
class ProcessNoise:
    """IMU noise densities (eq. 1-4), unmodelled accelerations and the thrust-error model.

    ``sigma_g`` [rad/s/sqrt(Hz)] angle random walk, ``sigma_a`` [m/s^2/sqrt(Hz)] velocity random walk,
    ``sigma_bg`` [rad/s^2/sqrt(Hz)] and ``sigma_ba`` [m/s^3/sqrt(Hz)] bias random walks, ``q_acc``
    [m/s^2/sqrt(Hz)] white acceleration in O that the accelerometers do not sense (gravity-model and
    linearisation error of eq. 5), in both predictions.

    Thrust prediction only (docs/conventions.md, sec. 10): ``q_model`` [m/s^2/sqrt(Hz)] white
    non-gravitational acceleration the model does not know but the accelerometers sense (differential
    drag, solar pressure, plume impingement); ``thrust_frac_sigma`` [-] 1σ relative error of a commanded
    impulse (magnitude and direction, isotropic); ``thrust_corr_s`` [s] how long one thrust error lasts
    (a control period). The thrust error is white acceleration of PSD
    ``(thrust_frac_sigma |f_cmd|)^2 thrust_corr_s``: over a sample the velocity variance grows by
    ``(thrust_frac_sigma |f_cmd|)^2 thrust_corr_s dt``, and a pulse lasting ``thrust_corr_s`` gets
    exactly ``(thrust_frac_sigma |dv_cmd|)^2`` (shorter pulses get more: conservative). Given each
    thruster's force the filter uses ``Σ_j |f_j|^2`` for ``|f_cmd|^2`` (each thruster errs on its own).
    Defaults: the shipped configuration (``nav.assumed_pulse_error_pct`` 1.5 %, a 10 Hz control
    period; ``q_acc`` and ``q_model`` are no config settings, their values docs/conventions.md sec. 10).
    """

    sigma_g: float
    sigma_a: float
    sigma_bg: float
    sigma_ba: float
    q_acc: float = 0.0
    q_model: float = 1e-6
    thrust_frac_sigma: float = 0.015
    thrust_corr_s: float = 0.1

    def __post_init__(self):
        for k in ("sigma_g", "sigma_a", "sigma_bg", "sigma_ba", "q_acc", "q_model", "thrust_frac_sigma",
                  "thrust_corr_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"process noise {k}={v!r} must be finite and non-negative")

    def sensed_psd(self, f_sq: float) -> float:
        """PSD [m^2/s^4/Hz] of the thrust prediction's acceleration error that the accelerometers sense,
        for a mean squared commanded specific force ``f_sq`` [m^2/s^4]:
        ``q_model^2 + thrust_frac_sigma^2 thrust_corr_s f_sq``."""
        return self.q_model**2 + self.thrust_frac_sigma**2 * self.thrust_corr_s * f_sq


def _van_loan_qd(F: np.ndarray, Qc: np.ndarray, dt: float) -> np.ndarray:
    """Discrete process noise ``Qd = int_0^dt expm(F s) Qc expm(F s)^T ds`` of ``x' = F x + w``,
    ``E[w w^T] = Qc delta`` over ``dt`` [s] (Van Loan 1978): ``E = expm([[-F, Qc], [0, F^T]] dt)``,
    ``Qd = E22^T E12``, symmetrised."""
    k = F.shape[0]
    M = np.zeros((2 * k, 2 * k))
    M[0:k, 0:k] = -F * dt
    M[0:k, k:] = Qc * dt
    M[k:, k:] = F.T * dt
    E = expm(M)
    Qd = E[k:, k:].T @ E[0:k, k:]
    return 0.5 * (Qd + Qd.T)


@lru_cache(maxsize=64)
def _transition_constants(n: float, dt: float, noise: ProcessNoise):
    """Per-``dt`` parts of ``Phi`` and ``Qd`` (docs/conventions.md, sec. 7). Read-only arrays.

    ``Qd`` of the translation comes from Van Loan (1978) on ``[dp; dv; db_a(O axes)]`` driven by the
    accelerometer white noise plus ``q_acc`` and the accelerometer bias walk; both are isotropic, so
    only the cross block ``E[dx_h db_a^T]`` depends on the attitude (right factor ``C_OB``).
    """
    Phi_h, Gam = sd.hill_discrete(n, dt)
    Phi0 = np.eye(N_ERR)
    Phi0[0:6, 0:6] = Phi_h
    qa = noise.sigma_a**2 + noise.q_acc**2
    F9 = np.zeros((9, 9))
    F9[0:6, 0:6] = sd.hill_matrix(n)
    F9[3:6, 6:9] = -_I3
    Qd9 = _van_loan_qd(F9, np.diag([0.0, 0.0, 0.0, qa, qa, qa] + [noise.sigma_ba**2] * 3), dt)
    Q0 = np.zeros((N_ERR, N_ERR))
    Q0[0:6, 0:6] = Qd9[0:6, 0:6]
    Q0[IDX_BA, IDX_BA] = noise.sigma_ba**2 * dt * _I3
    sg2, sbg2 = noise.sigma_g**2, noise.sigma_bg**2
    # attitude and gyro bias: d(dtheta)/dt = -db_g - n_g, d(db_g)/dt = n_bg (rotation by the body
    # rate over one step neglected in these terms: relative error |omega| dt)
    Q0[IDX_TH, IDX_TH] = (sg2 * dt + sbg2 * dt**3 / 3.0) * _I3
    Q0[IDX_TH, IDX_BG] = Q0[IDX_BG, IDX_TH] = -0.5 * sbg2 * dt**2 * _I3
    Q0[IDX_BG, IDX_BG] = sbg2 * dt * _I3
    X = Qd9[0:6, 6:9].copy()
    for a in (Phi0, Gam, Q0, X):
        a.setflags(write=False)
    return Phi0, Gam, Q0, X


@lru_cache(maxsize=64)
def _model_constants(n: float, dt: float, noise: ProcessNoise):
    """Per-``dt`` parts of ``Phi`` and ``Qd`` of the thrust prediction (docs/conventions.md, sec. 10).

    ``Phi0``, ``Gamma`` as in :func:`_transition_constants`; ``Qr`` the attitude, bias blocks of ``Qd``
    (``db_a`` no longer drives the translation); ``Qu`` the translation block of ``Qd`` for a white
    acceleration of unit PSD in O (Van Loan on eq. 5), scaled by the PSD of the step. Read-only.
    """
    Phi0, Gam, Q0, _ = _transition_constants(n, dt, noise)
    Qr = Q0.copy()
    Qr[0:6, 0:6] = 0.0
    Qu = _van_loan_qd(sd.hill_matrix(n), np.diag([0.0, 0.0, 0.0, 1.0, 1.0, 1.0]), dt)
    for a in (Qr, Qu):
        a.setflags(write=False)
    return Phi0, Gam, Qr, Qu


def _mm3(a, b) -> tuple[float, ...]:
    """Product of two 3x3 matrices given as row-major 9-sequences of floats (row-major 9-tuple)."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


def _transition(nominal: sd.NominalState, n: float, dt: float, tx: float, ty: float, tz: float,
                fx: float, fy: float, fz: float, noise: ProcessNoise, q2: float | None = None):
    """``(Phi, Qd, Gamma, C_m)`` of one step from floats: body increment ``(tx, ty, tz)`` [rad], the
    body specific force ``(fx, fy, fz)`` [m/s^2] that drives eq. 5 (``f_m - b_a`` or ``f_cmd``).
    ``q2`` None: accelerometer prediction (sec. 7); else the thrust prediction (sec. 10) with white
    acceleration of PSD ``q2`` [m^2/s^4/Hz] in O. The 3x3 blocks are products of floats (few numpy
    calls: this runs once per covariance block)."""
    qm, _ = sd.attitude_step(nominal.q_OB.tolist(), n, dt, tx, ty, tz)
    c = frames.quat_to_dcm_floats(*qm)
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = c
    # M = -C_m skew(f), row i: (c_i2 fy - c_i1 fz, c_i0 fz - c_i2 fx, c_i1 fx - c_i0 fy)
    M = (c02 * fy - c01 * fz, c00 * fz - c02 * fx, c01 * fx - c00 * fy,
         c12 * fy - c11 * fz, c10 * fz - c12 * fx, c11 * fx - c10 * fy,
         c22 * fy - c21 * fz, c20 * fz - c22 * fx, c21 * fx - c20 * fy)
    jr = frames.right_jacobian_floats
    rj, rj2 = jr(tx, ty, tz), jr(0.5 * tx, 0.5 * ty, 0.5 * tz)  # [R^T, Jr] of dtheta and of dtheta/2
    MR, MJ = _mm3(M, rj2[0:9]), _mm3(M, rj2[9:18])
    h = -0.5 * dt
    if q2 is None:
        Phi0, Gam, Q0, X = _transition_constants(n, dt, noise)
        ba = (-c00, -c01, -c02, -c10, -c11, -c12, -c20, -c21, -c22)  # Phi_h,ba = -Gamma C_m
    else:
        Phi0, Gam, Q0, Qu = _model_constants(n, dt, noise)
        ba = (0.0,) * 9  # sec. 10: the accelerometer bias does not drive the thrust prediction
    g = -dt
    # B = [M R(dth/2)^T, Phi_h,ba's factor, -(dt/2) M Jr(dth/2)]; the attitude rows [R(dth)^T, 0, -dt Jr(dth)]
    rows = np.array([MR[0], MR[1], MR[2], ba[0], ba[1], ba[2], h * MJ[0], h * MJ[1], h * MJ[2],
                     MR[3], MR[4], MR[5], ba[3], ba[4], ba[5], h * MJ[3], h * MJ[4], h * MJ[5],
                     MR[6], MR[7], MR[8], ba[6], ba[7], ba[8], h * MJ[6], h * MJ[7], h * MJ[8],
                     rj[0], rj[1], rj[2], 0.0, 0.0, 0.0, g * rj[9], g * rj[10], g * rj[11],
                     rj[3], rj[4], rj[5], 0.0, 0.0, 0.0, g * rj[12], g * rj[13], g * rj[14],
                     rj[6], rj[7], rj[8], 0.0, 0.0, 0.0, g * rj[15], g * rj[16], g * rj[17]]).reshape(2, 3, 9)
    Phi = Phi0.copy()
    Phi[0:6, 6:15] = Gam @ rows[0]
    Phi[IDX_TH, 6:15] = rows[1]
    Cm = np.array(c).reshape(3, 3)
    Qd = Q0.copy()
    if q2 is None:
        Xc = X @ Cm
        Qd[0:6, IDX_BA] = Xc
        Qd[IDX_BA, 0:6] = Xc.T
    else:
        Qd[0:6, 0:6] = q2 * Qu
    return Phi, Qd, Gam, Cm


def error_transition(nominal: sd.NominalState, imu: ImuSample, n: float, noise: ProcessNoise, *,
                     prediction: str = "imu", f_cmd_B=None, f_cmd_sq: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Qd)`` (15x15 each) of the error state over the step ``nominal.t -> imu.t``.

    ``Phi`` is the Jacobian of :func:`strapdown.predict` (``prediction="imu"``) or of
    :func:`strapdown.predict_commanded` (``"thrust"``) with respect to the error state at the start
    (docs/conventions.md, sec. 7 and 10)::

        Phi_hh = expm(A dt)                          Phi_h,th = Gamma M R(dth/2)^T
        Phi_h,ba = -Gamma C_m  ("imu"), 0 ("thrust")  Phi_h,bg = -Gamma M (dt/2) Jr(dth/2)
        Phi_th,th = R(dth)^T                         Phi_th,bg = -dt Jr(dth)

    with ``dth = (omega_m - b_g) dt``, ``C_m = C_OB`` at mid-interval, ``M = -C_m skew(f)``,
    ``f = f_m - b_a`` ("imu") or ``f_cmd_B`` [m/s^2] ("thrust", zero if None), ``Gamma`` the held-input
    integral of eq. 5. ``Qd`` from the noise densities in ``noise``; in "thrust" the thrust error uses
    ``f_cmd_sq`` [m^2/s^4], the mean of ``|f_cmd|^2`` over the step (default ``|f_cmd_B|^2``).
    """
    dt = sd.step_dt(nominal.t, imu)
    wx, wy, wz, fx, fy, fz = sd.imu_floats(imu)
    gx, gy, gz = nominal.b_g.tolist()
    tx, ty, tz = (wx - gx) * dt, (wy - gy) * dt, (wz - gz) * dt
    if prediction == "imu":
        ax, ay, az = nominal.b_a.tolist()
        return _transition(nominal, n, dt, tx, ty, tz, fx - ax, fy - ay, fz - az, noise)[:2]
    _check_prediction(prediction)
    cx, cy, cz = (0.0, 0.0, 0.0) if f_cmd_B is None else sd.force_floats(f_cmd_B)
    f_sq = cx * cx + cy * cy + cz * cz if f_cmd_sq is None else float(f_cmd_sq)
    if not (math.isfinite(f_sq) and f_sq >= 0.0):
        raise ValueError(f"mean squared commanded specific force f_cmd_sq={f_cmd_sq!r} must be finite and >= 0")
    q2 = noise.q_acc**2 + noise.sensed_psd(f_sq)
    return _transition(nominal, n, dt, tx, ty, tz, cx, cy, cz, noise, q2)[:2]


def _check_prediction(prediction) -> None:
    if prediction not in ("imu", "thrust"):
        raise ValueError(f"prediction={prediction!r} must be 'imu' or 'thrust'")


def predict_cov(P: np.ndarray, Phi: np.ndarray, Qd: np.ndarray) -> np.ndarray:
    """``P+ = Phi P Phi^T + Qd`` (eq. 10), symmetrised."""
    P = Phi @ P @ Phi.T + Qd
    return 0.5 * (P + P.T)


def fix_error_prior(var: np.ndarray, length: float, order: int) -> np.ndarray:
    """Stationary covariance of the fix-error states (docs/navigation.md, sec. 3): ``diag(var)`` for
    ``order`` 1 (``b``, 6); for ``order`` 2 (``[b; b']``, 12, ``b'`` the rate per metre flown)
    ``diag(var, var / length^2)``."""
    var = np.asarray(var, dtype=float)
    return np.diag(var) if order == 1 else np.diag(np.concatenate([var, var / length**2]))


def fix_error_transition(dist: float, var: np.ndarray, length: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """``(F, Q)`` of the fix-error states over ``dist`` [m] flown, per component of variance ``var``
    (6,) and length ``length`` [m] (docs/navigation.md, sec. 3).

    ``order`` 1: first-order Gauss-Markov, ``F = rho I``, ``Q = (1 - rho^2) diag(var)``,
    ``rho = exp(-dist / length)`` (correlation ``exp(-d / l)``: rough, its change over ``d`` grows as
    ``sqrt(d)``). ``order`` 2: the Matérn-3/2 process ``b'' = -lam^2 b - 2 lam b' + w`` with
    ``lam = 1 / length`` (correlation ``(1 + d / l) exp(-d / l)``: smooth, its change grows as ``d``;
    its curvature at zero that of a Gaussian correlation ``exp(-d^2 / 2 l^2)``),
    ``F = exp(-x) [[1 + x, d], [-lam x, 1 - x]]``, ``x = lam d``, ``Q = P_inf - F P_inf F^T``
    (Hartikainen & Särkkä 2010), laid out ``[b (6); b' (6)]``.
    """
    var = np.asarray(var, dtype=float)
    if order == 1:
        rho = math.exp(-dist / length)
        return rho * np.eye(6), np.diag((1.0 - rho * rho) * var)
    lam = 1.0 / length
    x = lam * dist
    e = math.exp(-x)
    f = np.array([[e * (1.0 + x), e * dist], [-e * lam * x, e * (1.0 - x)]])
    p_inf = np.diag([1.0, lam * lam])
    q = p_inf - f @ p_inf @ f.T  # per unit variance
    F = np.kron(f, np.eye(6))
    Q = np.kron(0.5 * (q + q.T), np.diag(var))
    return F, Q
