"""IMU error model (paper eq. 1–4): white noise plus random-walk biases on gyros and accelerometers.

Measurement equations over one sample interval ``(t - dt, t]`` (B axes)::

    omega_c = omega + b_g + n_g        # eq. 2: gyro output = true mean rate + bias + white noise
    f_c     = f     + b_a + n_a        # eq. 1: accel output = true mean specific force + bias + noise
    d b_g / dt = w_g,  d b_a / dt = w_a  # eq. 3–4: biases are random walks driven by white noise

In discrete time the mean of continuous white noise of density ``sigma`` [unit/√Hz] over ``dt`` has
standard deviation ``sigma / sqrt(dt)``; a random walk of strength ``sigma_b`` [unit/s/√Hz] gains
``sigma_b * sqrt(dt)`` per step. Densities are per axis and one-sided in the Allan sense:
the Allan deviation of the white part is ``sigma / sqrt(tau)`` and of the random walk
``sigma_b * sqrt(tau / 3)`` (IEEE Std 952-1997, annex C).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evnav.constants import G0
from evnav.messages import ImuSample

UG = 1e-6 * G0  # one micro-g [m/s^2]
DEG_PER_H = 180.0 / math.pi * 3600.0  # [deg/h] per [rad/s]

_DEG = math.pi / 180.0
NOISE_BLOCK = 100  # samples whose noise one draw from the generator provides
_SQRT_H = 60.0  # sqrt(3600 s)


@dataclass(frozen=True)
class ImuSpec:
    """IMU error specification in SI, per axis, 1σ.

    ``sigma_g`` gyro angle random walk [rad/s/√Hz = rad/√s]; ``sigma_bg`` gyro bias random-walk
    strength [rad/s²/√Hz]; ``sigma_bg0`` initial gyro bias [rad/s]; ``sigma_a`` accelerometer velocity
    random walk [m/s²/√Hz = m/s/√s]; ``sigma_ba`` accelerometer bias random-walk strength [m/s³/√Hz];
    ``sigma_ba0`` initial accelerometer bias [m/s²]; ``rate_hz`` output rate [Hz].
    """

    rate_hz: float = 100.0
    sigma_g: float = 0.0
    sigma_bg: float = 0.0
    sigma_bg0: float = 0.0
    sigma_a: float = 0.0
    sigma_ba: float = 0.0
    sigma_ba0: float = 0.0
    name: str = "custom"

    def __post_init__(self):
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"ImuSpec.rate_hz must be finite and > 0, got {self.rate_hz!r}")
        for k in ("sigma_g", "sigma_bg", "sigma_bg0", "sigma_a", "sigma_ba", "sigma_ba0"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuSpec.{k} must be finite and >= 0, got {v!r}")

    @classmethod
    def from_datasheet(
        cls,
        *,
        rate_hz: float = 100.0,
        gyro_arw_deg_rthr: float = 0.04,
        gyro_bias_instability_deg_hr: float = 0.25,
        gyro_bias_init_deg_hr: float = 7.0,
        accel_vrw_mps_rthr: float = 0.03,
        accel_bias_instability_ug: float = 25.0,
        accel_bias_init_ug: float = 1700.0,
        bias_tau_s: float = 300.0,
        name: str = "custom",
    ) -> ImuSpec:
        """Spec from datasheet units (defaults: Honeywell HG4930CA51, see :meth:`default`).

        Conversions (per axis):

        - ARW ``[°/√h] → [rad/√s]``: ``× (π/180) / 60``; VRW ``[m/s/√h] → [m/s/√s]``: ``/ 60``.
        - bias ``[°/h] → [rad/s]``: ``× (π/180) / 3600``; ``[µg] → [m/s²]``: ``× 1e-6 g0``.
        - Bias instability ``B`` (the flat floor of the Allan deviation, which is what the datasheet's
          "in-run bias stability (Allan variance)" row quotes) becomes a random-walk strength ``K`` by
          asking the random walk to reach that Allan deviation at the averaging time ``bias_tau_s``:
          ``K sqrt(tau/3) = B  →  K = B sqrt(3 / bias_tau_s)`` (IEEE Std 952-1997, annex C).
          A random walk keeps growing past ``bias_tau_s`` where the real floor stays flat, so this is
          conservative for longer runs; 300 s sits inside the 100–1000 s span where tactical MEMS
          floors lie and is half of a 600 s mission.
        - Bias repeatability (turn-on to turn-on, 1σ) is the initial bias σ.
        """
        args = dict(
            rate_hz=rate_hz, gyro_arw_deg_rthr=gyro_arw_deg_rthr,
            gyro_bias_instability_deg_hr=gyro_bias_instability_deg_hr,
            gyro_bias_init_deg_hr=gyro_bias_init_deg_hr, accel_vrw_mps_rthr=accel_vrw_mps_rthr,
            accel_bias_instability_ug=accel_bias_instability_ug, accel_bias_init_ug=accel_bias_init_ug,
            bias_tau_s=bias_tau_s,
        )
        for k, v in args.items():
            try:
                ok = math.isfinite(float(v)) and float(v) >= 0.0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"ImuSpec.from_datasheet: {k} must be a finite number >= 0, got {v!r}")
        (rate_hz, gyro_arw_deg_rthr, gyro_bias_instability_deg_hr, gyro_bias_init_deg_hr, accel_vrw_mps_rthr,
         accel_bias_instability_ug, accel_bias_init_ug, bias_tau_s) = (float(v) for v in args.values())
        if bias_tau_s <= 0.0:
            raise ValueError(f"ImuSpec.from_datasheet: bias_tau_s must be > 0, got {bias_tau_s!r}")
        rw = math.sqrt(3.0 / bias_tau_s)
        return cls(
            rate_hz=rate_hz,
            sigma_g=gyro_arw_deg_rthr * _DEG / _SQRT_H,
            sigma_bg=gyro_bias_instability_deg_hr * _DEG / 3600.0 * rw,
            sigma_bg0=gyro_bias_init_deg_hr * _DEG / 3600.0,
            sigma_a=accel_vrw_mps_rthr / _SQRT_H,
            sigma_ba=accel_bias_instability_ug * 1e-6 * G0 * rw,
            sigma_ba0=accel_bias_init_ug * 1e-6 * G0,
            name=name,
        )

    @classmethod
    def default(cls) -> ImuSpec:
        """Honeywell HG4930CA51 tactical-grade MEMS IMU.

        Source: Honeywell, "HG4930 MEMS Inertial Measurement Unit — Performance and Environmental
        Manual", July 2017 (file hg4930_perfandenvriomanual_jul2017), performance specification table,
        HG4930CA51 column. Values as read from that table by public users of the manual (the
        primary PDF was not readable here):

        ===============================  =============  ==========================
        row                              datasheet      SI (this spec)
        ===============================  =============  ==========================
        gyro angular random walk (max)   0.04 °/√h      1.164e-5 rad/√s
        gyro in-run bias stability (1σ)  0.25 °/h       K = 1.21e-7 rad/s²/√Hz
        gyro bias repeatability (1σ)     7 °/h          3.39e-5 rad/s
        accel velocity random walk (max) 0.03 m/s/√h    5.0e-4 m/s²/√Hz
        accel in-run bias stability (1σ) 0.025 mg       K = 2.45e-5 m/s³/√Hz
        accel bias repeatability (1σ)    1.7 mg         1.67e-2 m/s²
        ===============================  =============  ==========================

        Random-walk strengths use ``bias_tau_s = 300`` (see :meth:`from_datasheet`). The VRW of
        0.03 m/s/√h is what drives position drift between laser fixes.
        """
        return cls.from_datasheet(name="Honeywell HG4930CA51")


def _vec3(name: str, v) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    x, y, z = a.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return x, y, z


class ImuSimulator:
    """Turns true mean rates and specific forces into IMU samples with the errors of ``spec``.

    ``rng`` is a ``numpy.random.Generator`` that the simulator owns (it draws the noise of
    ``NOISE_BLOCK`` samples at a time; a generator shared with other draws would interleave differently
    from one draw per sample). Initial biases ``b_a0`` [m/s²], ``b_g0`` [rad/s] are
    drawn from ``N(0, sigma_ba0²)``, ``N(0, sigma_bg0²)`` per axis unless given. After each
    :meth:`sample`, ``b_a`` and ``b_g`` hold the true biases contained in that sample (for logging).
    """

    def __init__(self, spec: ImuSpec, rng: np.random.Generator, b_a0=None, b_g0=None):
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.spec = spec
        self._rng = rng
        draw = rng.standard_normal(6)
        ba = _vec3("b_a0", b_a0) if b_a0 is not None else tuple((spec.sigma_ba0 * draw[:3]).tolist())
        bg = _vec3("b_g0", b_g0) if b_g0 is not None else tuple((spec.sigma_bg0 * draw[3:]).tolist())
        self._ba = list(ba)
        self._bg = list(bg)
        self._t_last = -math.inf
        self._noise: list[float] = []  # standard normals drawn ahead, 12 per sample (see sample())
        self._k = 0

    @property
    def b_a(self) -> np.ndarray:
        """True accelerometer bias [m/s²], B axes."""
        return np.array(self._ba)

    @property
    def b_g(self) -> np.ndarray:
        """True gyro bias [rad/s], B axes."""
        return np.array(self._bg)

    def sample(self, t: float, dt: float, omega_IB_B_true_mean, f_B_true_mean) -> ImuSample:
        """IMU output for ``(t - dt, t]`` [s] from the true mean body rate [rad/s] and specific force [m/s²].

        The biases first take one random-walk step of ``dt`` (eq. 3–4); the output is the truth plus
        those biases plus white noise of std ``sigma / sqrt(dt)`` (eq. 1–2).
        """
        t = float(t)
        dt = float(dt)
        if not math.isfinite(t):
            raise ValueError(f"IMU sample time t must be finite, got {t!r}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"IMU sample interval dt must be finite and > 0, got {dt!r}")
        if t <= self._t_last:
            raise ValueError(f"IMU sample time t={t!r} does not move forward from {self._t_last!r}")
        wx, wy, wz = _vec3("omega_IB_B_true_mean", omega_IB_B_true_mean)
        fx, fy, fz = _vec3("f_B_true_mean", f_B_true_mean)
        s = self.spec
        # 12 standard normals per sample, drawn NOISE_BLOCK samples ahead: numpy's Generator gives the same
        # numbers whatever the draw sizes, so the samples equal one draw of 12 each (when no one else
        # draws from this generator in between; the simulator owns it)
        k = self._k
        if k == len(self._noise):
            self._noise, k = self._rng.standard_normal(12 * NOISE_BLOCK).tolist(), 0
        n0, n1, n2, n3, n4, n5, n6, n7, n8, n9, n10, n11 = self._noise[k : k + 12]
        self._k = k + 12
        sq = math.sqrt(dt)
        kbg, kba = s.sigma_bg * sq, s.sigma_ba * sq  # eq. 3–4: random-walk step
        ng, na = s.sigma_g / sq, s.sigma_a / sq  # white noise on the interval mean
        bg, ba = self._bg, self._ba
        bg[0] += kbg * n0
        bg[1] += kbg * n1
        bg[2] += kbg * n2
        ba[0] += kba * n3
        ba[1] += kba * n4
        ba[2] += kba * n5
        omega = [wx + bg[0] + ng * n6, wy + bg[1] + ng * n7, wz + bg[2] + ng * n8]  # eq. 2
        f = [fx + ba[0] + na * n9, fy + ba[1] + na * n10, fz + ba[2] + na * n11]  # eq. 1
        self._t_last = t
        return ImuSample(t=t, dt=dt, omega_IB_B=omega, f_B=f)
