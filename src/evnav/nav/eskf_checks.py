"""Checks of what :class:`evnav.nav.eskf.ErrorStateEKF` is built from: the nominal state, the
initial covariance and the settings, each refused in one line naming the field and the value."""

from __future__ import annotations

import math

import numpy as np

from evnav.messages import N_ERR
from evnav.nav import strapdown as sd
from evnav.nav.transition import ProcessNoise


def check_nominal(x) -> None:
    if not isinstance(x, sd.NominalState):
        raise ValueError(f"ErrorStateEKF nominal must be a strapdown.NominalState, got {type(x).__name__}")
    if not math.isfinite(x.t):
        raise ValueError(f"ErrorStateEKF nominal.t={x.t!r} is not finite")
    for k, shape in (("p_O", (3,)), ("v_O", (3,)), ("q_OB", (4,)), ("b_a", (3,)), ("b_g", (3,))):
        a = np.asarray(getattr(x, k))
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"ErrorStateEKF nominal.{k}={a.tolist()!r} must be a finite array of shape {shape}")
    nq = float(np.linalg.norm(x.q_OB))
    if abs(nq - 1.0) > 1e-6:
        raise ValueError(f"ErrorStateEKF nominal.q_OB has norm {nq!r}; expected a unit quaternion "
                         "(NominalState.from_arrays normalises)")


def check_P0(P0: np.ndarray) -> None:
    if P0.shape != (N_ERR, N_ERR) or not np.all(np.isfinite(P0)):
        raise ValueError(f"initial covariance P0 has shape {P0.shape} or is not finite; expected 15x15")
    scale = float(np.max(np.abs(P0)))
    asym = float(np.max(np.abs(P0 - P0.T)))
    if asym > 1e-9 * scale:
        i, j = np.unravel_index(np.argmax(np.abs(P0 - P0.T)), P0.shape)
        raise ValueError(f"initial covariance P0 is not symmetric: P0[{i},{j}]={P0[i, j]!r}, P0[{j},{i}]={P0[j, i]!r}")
    eig = np.linalg.eigvalsh(0.5 * (P0 + P0.T))
    if eig[0] < -1e-9 * max(eig[-1], 0.0):
        raise ValueError(f"initial covariance P0 is not positive semi-definite: smallest eigenvalue {eig[0]!r}")


def check_settings(n, noise, cov_every, gate_prob, floors, positive, max_prior_sigma_m, prior_frac) -> None:
    if not (math.isfinite(n) and n >= 0.0):
        raise ValueError(f"ErrorStateEKF mean motion n={n!r} rad/s must be finite and non-negative")
    if not isinstance(noise, ProcessNoise):
        raise ValueError(f"ErrorStateEKF noise must be a ProcessNoise, got {type(noise).__name__}")
    if not (float(cov_every).is_integer() and cov_every >= 1):
        raise ValueError(f"cov_every={cov_every!r} must be an integer of at least 1")
    if not (0.0 < gate_prob < 1.0):
        raise ValueError(f"gate_prob={gate_prob!r} must lie in (0, 1)")
    for k, v in floors.items():
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{k}={v!r} must be finite and non-negative")
    for k, v in positive.items():
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"{k}={v!r} must be finite and positive")
    if not max_prior_sigma_m > 0.0:
        raise ValueError(f"max_prior_sigma_m={max_prior_sigma_m!r} must be positive (inf: no limit)")
    if not (math.isfinite(prior_frac) and 0.0 <= prior_frac <= 1.0):
        raise ValueError(f"prior_frac={prior_frac!r} must lie in [0, 1]")


def check_fix_error(pos_m, att_rad, length_m, order) -> None:
    for k, v in (("fix_error_pos_m", pos_m), ("fix_error_att_rad", att_rad)):
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{k}={v!r} must be finite and non-negative")
    if not (math.isfinite(length_m) and length_m > 0.0):
        raise ValueError(f"fix_error_length_m={length_m!r} must be positive")
    if order not in (1, 2):
        raise ValueError(f"fix_error_order={order!r} must be 1 or 2")


def check_thrust_states(sigma, n_thrusters, prediction) -> None:
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f"thrust_scale_sigma={sigma!r} must be finite and non-negative")
    if int(n_thrusters) != n_thrusters or n_thrusters < 0:
        raise ValueError(f"n_thrusters={n_thrusters!r} must be a non-negative integer")
    if sigma > 0.0 and (n_thrusters == 0 or prediction != "thrust"):
        raise ValueError("thrust-scale states need n_thrusters > 0 and prediction='thrust'")
