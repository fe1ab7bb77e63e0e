"""The messages between the world and the onboard software, and inside the onboard software.

Small frozen dataclasses of numpy arrays. Recorded data is these messages, serialised
(:mod:`evnav.sim.log`). Units are SI; names carry frames (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Error-state layout of the navigation filter (15 states), used by every module that reads P.
IDX_P = slice(0, 3)  # position error, O axes [m]
IDX_V = slice(3, 6)  # velocity error, O axes [m/s]
IDX_TH = slice(6, 9)  # attitude error, local (body) axes [rad]: q_true = q_est ⊗ exp(dtheta)
IDX_BA = slice(9, 12)  # accelerometer bias error, B axes [m/s^2]
IDX_BG = slice(12, 15)  # gyro bias error, B axes [rad/s]
N_ERR = 15


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ImuSample:
    """One IMU output: mean body rate and mean specific force over ``(t - dt, t]``.

    ``omega_IB_B`` [rad/s] is the rate of B relative to inertial space as the gyros measure it;
    ``f_B`` [m/s^2] the specific force (non-gravitational acceleration) as the accelerometers
    measure it (eq. 1-2: truth plus bias plus noise).
    """

    t: float
    dt: float
    omega_IB_B: np.ndarray
    f_B: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "omega_IB_B", _ro(self.omega_IB_B))
        object.__setattr__(self, "f_B", _ro(self.f_B))


@dataclass(frozen=True)
class LaserProfile:
    """One line-laser profile: triangulated points in the sensor frame S at time ``t`` [s].

    ``pts_S`` is ``(N, 3)`` [m]; ``quality`` ``(N,)`` in [0, 1] (stripe quality, 1 = best);
    ``pixel_v`` the image row each point came from (the stripe runs along the rows).
    """

    t: float
    pts_S: np.ndarray
    quality: np.ndarray
    pixel_v: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "pts_S", _ro(np.reshape(self.pts_S, (-1, 3))))
        object.__setattr__(self, "quality", _ro(self.quality))
        object.__setattr__(self, "pixel_v", _ro(self.pixel_v))


@dataclass(frozen=True)
class ThrusterCommand:
    """On-times [s] of each thruster, starting at ``t`` and lasting at most ``period_s``."""

    t: float
    period_s: float
    on_time_s: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "on_time_s", _ro(self.on_time_s))


@dataclass(frozen=True)
class PoseFix:
    """A measured pose from matching a scan to the shape model.

    The pose refers to the scan's reference time ``t`` [s]. ``info`` is the 6×6 information matrix of
    the error ``[dp_O (m), dtheta_B (rad)]`` with ``p_true = p_O + dp_O``,
    ``q_true = q_OB ⊗ exp(dtheta_B)``. Directions the scan does not constrain have (near) zero
    information; ``observed`` is the number of constrained directions. ``sens`` (6×6, or None for
    none) is how the fix moves with the errors of the prediction that assembled the scan: the fix
    error ``fix ⊖ truth`` is ``sens @ [dv_O (m/s), dtheta_B (rad)]`` plus noise, ``dv``, ``dtheta`` the
    prediction's errors (truth ⊖ estimate) at ``t`` (:mod:`evnav.nav.assembly_error`).
    """

    t: float
    p_O: np.ndarray
    q_OB: np.ndarray
    info: np.ndarray
    n_points: int
    rms_m: float
    converged: bool
    observed: int = 6
    sens: np.ndarray | None = None

    def __post_init__(self):
        for k in ("p_O", "q_OB", "info"):
            object.__setattr__(self, k, _ro(getattr(self, k)))
        if self.sens is not None:
            object.__setattr__(self, "sens", _ro(self.sens))
            if self.sens.shape != (6, 6) or not np.isfinite(self.sens).all():
                raise ValueError(f"pose fix sens has shape {self.sens.shape} or is not finite; expected 6x6")


@dataclass(frozen=True)
class NavState:
    """The navigator's estimate at ``t`` [s]: what control and logging read.

    ``P`` is the 15×15 error-state covariance (layout ``IDX_*`` above). ``status`` is one of
    ``tracking``, ``degraded``, ``lost``.
    """

    t: float
    p_O: np.ndarray
    v_O: np.ndarray
    q_OB: np.ndarray
    b_a: np.ndarray
    b_g: np.ndarray
    omega_OB_B: np.ndarray
    P: np.ndarray
    status: str = "tracking"

    def __post_init__(self):
        for k in ("p_O", "v_O", "q_OB", "b_a", "b_g", "omega_OB_B", "P"):
            object.__setattr__(self, k, _ro(getattr(self, k)))


@dataclass(frozen=True)
class FixReport:
    """What the navigator did with one fix (for logs and the summary)."""

    t: float
    accepted: bool
    reason: str
    nis: float
    dof: int
    n_points: int
    observed: int
    extra: dict = field(default_factory=dict)
