"""The navigator from its config section: the one way ``evnav simulate`` and a library user build it.

As kiss-icp's ``get_registration(config)``: the config tree stops here, the classes below receive
plain SI arguments. :func:`build_navigator` takes the ``nav`` section, the ``imu`` section's
datasheet (:func:`imu_spec`) and what the vehicle and the mission fix (the shape model, the station's
pose, the sensor mount, the mean motion, the thrust model, the control period)::

    from evnav.config import ImuConfig, NavConfig
    nav = build_navigator(NavConfig(), nominal, imu=imu_spec(ImuConfig()), model=shape, T_OT=T_OT,
                          T_BS=T_BS, n_rad_s=n, thrust_model=ThrustModel(dirs_B, 0.02, 4.5, 27.0))

The defaults of :class:`ErrorStateEKF`, :class:`ProcessNoise` and :class:`Navigator` are the same
configuration (tests/test_factory.py builds both ways and compares them field by field); what a
constructor cannot default is the initial covariance (:func:`initial_covariance`: the initial errors
and the IMU's initial biases) and the noise densities (the IMU).
"""

from __future__ import annotations

import math

import numpy as np

from evnav.config import ImuConfig, NavConfig
from evnav.messages import IDX_BA, IDX_BG, IDX_P, IDX_TH, IDX_V, N_ERR
from evnav.nav.eskf import ErrorStateEKF, ProcessNoise
from evnav.nav.navigator import Navigator
from evnav.nav.shape import ShapeQueries
from evnav.nav.strapdown import NominalState
from evnav.nav.thrust_model import ThrustModel
from evnav.sensors.imu import ImuSpec

MIN_PRIOR_SIGMA = 1e-9  # an initial sigma of 0 (a perfect start) stays a positive-definite P0


def imu_spec(cfg: ImuConfig) -> ImuSpec:
    """The IMU spec in SI from the ``imu`` section's datasheet units (the simulation's IMU and the
    filter's noise model both use it)."""
    return ImuSpec.from_datasheet(name="Honeywell HG4930CA51, biases calibrated at rest", **cfg.model_dump())


def initial_covariance(cfg: NavConfig, imu: ImuSpec) -> np.ndarray:
    """``P0`` (15x15) [SI]: the initial position, velocity and attitude errors of ``cfg`` and the IMU's
    initial bias sigmas, independent per axis."""
    P0 = np.zeros((N_ERR, N_ERR))
    for idx, s in ((IDX_P, cfg.init_pos_err_mm * 1e-3), (IDX_V, cfg.init_vel_err_mmps * 1e-3),
                   (IDX_TH, math.radians(cfg.init_att_err_deg)), (IDX_BA, imu.sigma_ba0), (IDX_BG, imu.sigma_bg0)):
        P0[idx, idx] = np.eye(3) * max(s, MIN_PRIOR_SIGMA) ** 2
    return P0


def process_noise(cfg: NavConfig, imu: ImuSpec, control_period_s: float = 0.1) -> ProcessNoise:
    """The filter's noise densities: the IMU's, and the pulse error it assumes, lasting a control
    period ``control_period_s`` [s] (one command)."""
    return ProcessNoise(sigma_g=imu.sigma_g, sigma_a=imu.sigma_a, sigma_bg=imu.sigma_bg, sigma_ba=imu.sigma_ba,
                        thrust_frac_sigma=cfg.assumed_pulse_error_pct * 1e-2, thrust_corr_s=control_period_s)


def build_ekf(cfg: NavConfig, nominal: NominalState, *, imu: ImuSpec, n_rad_s: float, n_thrusters: int,
              control_period_s: float = 0.1) -> ErrorStateEKF:
    """The error-state EKF from ``nominal`` (the initial estimate) with ``n_thrusters`` thrust-scale
    states (thrust prediction) and the mean motion ``n_rad_s`` [rad/s]."""
    thrust = cfg.prediction == "thrust"
    return ErrorStateEKF(
        nominal, initial_covariance(cfg, imu), n_rad_s, process_noise(cfg, imu, control_period_s),
        prediction=cfg.prediction, cov_every=cfg.cov_every, gate_prob=cfg.gate_prob,
        floor_pos_m=cfg.fix_floor_pos_mm * 1e-3, floor_att_rad=math.radians(cfg.fix_floor_att_deg),
        fix_error_pos_m=cfg.fix_error_pos_mm * 1e-3, fix_error_att_rad=math.radians(cfg.fix_error_att_deg),
        fix_error_length_m=cfg.fix_error_length_m, fix_error_order=cfg.fix_error_order,
        info_scale=cfg.fix_info_scale, prior_frac=cfg.fix_prior_frac, max_prior_sigma_m=cfg.max_prior_sigma_mm * 1e-3,
        n_thrusters=n_thrusters, thrust_scale_sigma=cfg.assumed_thrust_scale_error_pct * 1e-2 if thrust else 0.0,
    )


def build_navigator(cfg: NavConfig, nominal: NominalState, *, imu: ImuSpec, model: ShapeQueries, T_OT: np.ndarray,
                    T_BS: np.ndarray, n_rad_s: float, thrust_model: ThrustModel | None,
                    control_period_s: float = 0.1) -> Navigator:
    """The navigator of the ``nav`` section, starting from the estimate ``nominal``.

    ``imu`` the IMU spec (:func:`imu_spec`), ``model`` the known shape model, ``T_OT`` (4x4) the
    station's pose in O, ``T_BS`` (4x4) the laser's mount in B, ``n_rad_s`` [rad/s] the mean motion,
    ``thrust_model`` the commanded thrust (needed by the thrust prediction; its thruster count sizes
    the thrust-scale states), ``control_period_s`` [s] one command's duration.
    """
    n_thr = 0 if thrust_model is None else int(thrust_model.F_dirs.shape[1])
    ekf = build_ekf(cfg, nominal, imu=imu, n_rad_s=n_rad_s, n_thrusters=n_thr, control_period_s=control_period_s)
    return Navigator(
        ekf, model, T_OT, T_BS, thrust_model, scan_window_s=cfg.scan_window_s, max_scan_points=cfg.max_scan_points,
        min_scan_points=cfg.min_scan_points,
        match_kwargs={"sigma_m": cfg.sigma_point_mm * 1e-3, "view_origin_B": np.asarray(T_BS, float)[:3, 3],
                      "min_eig": cfg.match_min_eig, "min_cos_incidence": cfg.min_cos_incidence},
        lost_sigma_m=cfg.lost_sigma_mm * 1e-3, degraded_sigma_m=cfg.degraded_sigma_mm * 1e-3,
        lost_rejections=cfg.lost_rejections, assembly_errors=cfg.fix_assembly_errors,
        match_latency_s=cfg.match_latency_s, acquire_sigma_m=cfg.acquire_sigma_mm * 1e-3,
        acquire_kwargs={"pin_sigma_m": cfg.acquire_pin_sigma_mm * 1e-3}, verify_sigma_m=cfg.verify_sigma_mm * 1e-3,
        verify_pick_m=cfg.verify_acquired_mm * 1e-3, verify_pick_margin=cfg.verify_acquired_margin,
        sight_share_min=cfg.sight_share_min,
    )
