"""One way to build the onboard stack: a library user who builds the navigator and the controller the
documented ways (the factories from default config sections, or the plain constructors with their
defaults) gets, attribute by attribute, what ``evnav simulate`` flies (:func:`evnav.sim.build.build`).
"""

import dataclasses
import math

import numpy as np
import pytest

from evnav.config import ControlConfig, ImuConfig, NavConfig, VehicleConfig, parse_config
from evnav.control.allocation import Allocator, PulseModulator
from evnav.control.controller import Controller
from evnav.control.factory import build_allocator, build_controller, build_modulator, vehicle_spec
from evnav.control.thrusters import mini_aercam
from evnav.messages import IDX_BA, IDX_BG, IDX_P, IDX_TH, IDX_V, N_ERR
from evnav.nav.eskf import ErrorStateEKF, ProcessNoise
from evnav.nav.factory import build_navigator, imu_spec
from evnav.nav.navigator import Navigator
from evnav.nav.strapdown import mean_motion
from evnav.nav.thrust_model import ThrustModel
from evnav.sensors.imu import ImuSpec
from evnav.sim.build import build

MU, R_EARTH = 3.986004418e14, 6378137.0  # [m^3/s^2], [m]: the user's own orbit constants (WGS 84)


def assert_same(a, b, path="", seen=None):
    """``a`` and ``b`` hold the same values in every attribute, recursively (arrays bit for bit)."""
    seen = set() if seen is None else seen
    if a is b or (id(a), id(b)) in seen:
        return
    seen.add((id(a), id(b)))
    assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), path
    elif isinstance(a, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), f"{path}: {a!r} != {b!r}"
    elif isinstance(a, (int, str, bool, type(None), slice)):
        assert a == b, f"{path}: {a!r} != {b!r}"
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]", seen)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{path}: length {len(a)} != {len(b)}"
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{k}]", seen)
    else:
        names = [f.name for f in dataclasses.fields(a)] if dataclasses.is_dataclass(a) else []
        names += [k for k in getattr(a, "__dict__", {}) if k not in names]
        assert names, f"{path}: nothing to compare in a {type(a).__name__}"
        for k in names:
            assert_same(getattr(a, k), getattr(b, k), f"{path}.{k}", seen)


@pytest.fixture(scope="module")
def flown():
    """What ``evnav simulate`` builds for the default mission, and the user's inputs to rebuild it."""
    s = build(parse_config({"duration_s": 60.0}))
    return s, s.navigator.ekf.x  # the initial estimate (the user gives their own; the simulation draws it)


def test_nav_factory_from_default_sections_is_what_simulate_flies(flown):
    s, nominal = flown
    vehicle = vehicle_spec(VehicleConfig())
    lay = vehicle.layout
    n = mean_motion(MU, R_EARTH + 400e3)
    nav = build_navigator(NavConfig(), nominal, imu=imu_spec(ImuConfig()), model=s.model, T_OT=s.T_OT, T_BS=s.T_BS,
                          n_rad_s=n, thrust_model=ThrustModel(lay.dirs_B, lay.thrust_N, vehicle.mass_kg, lay.isp_s))
    assert_same(nav, s.navigator, "navigator")


def test_nav_constructor_defaults_are_what_simulate_flies(flown):
    """The plain classes with only what no default can know: the initial estimate and its covariance,
    the IMU's noise, the mean motion, the thruster count; the shape model, the poses, the thrusters."""
    s, nominal = flown
    imu = ImuSpec.from_datasheet(gyro_bias_init_deg_hr=0.25, accel_bias_init_ug=25.0)  # calibrated at rest
    P0 = np.zeros((N_ERR, N_ERR))
    for idx, sig in ((IDX_P, 0.02), (IDX_V, 0.001), (IDX_TH, math.radians(0.5)), (IDX_BA, imu.sigma_ba0),
                     (IDX_BG, imu.sigma_bg0)):
        P0[idx, idx] = np.eye(3) * sig**2
    noise = ProcessNoise(sigma_g=imu.sigma_g, sigma_a=imu.sigma_a, sigma_bg=imu.sigma_bg, sigma_ba=imu.sigma_ba)
    lay = mini_aercam().layout
    ekf = ErrorStateEKF(nominal, P0, mean_motion(MU, R_EARTH + 400e3), noise, n_thrusters=lay.n)
    nav = Navigator(ekf, s.model, s.T_OT, s.T_BS, ThrustModel(lay.dirs_B, lay.thrust_N, 4.5, lay.isp_s))
    assert_same(nav, s.navigator, "navigator")
    # the parts the issue names, spelled out against the shipped values (docs/config.md)
    flown_ekf = s.navigator.ekf
    assert flown_ekf.prediction == "thrust" and flown_ekf.cov_every == 10
    assert flown_ekf.update_kw == {"gate_prob": 0.9999, "floor_pos_m": 0.5e-3, "floor_att_rad": math.radians(0.3),
                                   "info_eig_min": 100.0, "info_rot_scale_m": 0.5, "max_prior_sigma_m": 0.1,
                                   "info_scale": 0.04, "prior_frac": 0.3}
    assert flown_ekf.noise.thrust_frac_sigma == 0.015 and flown_ekf.noise.thrust_corr_s == 0.1
    assert flown_ekf.fix_error == (2e-3, math.radians(0.3), 0.5, 1)
    assert np.allclose(np.sqrt(np.diag(flown_ekf.P_thrust_scale)), 0.02, rtol=1e-15, atol=0.0)
    assert np.array_equal(flown_ekf.P, P0)
    m = s.navigator.match_kwargs
    assert m.keys() == {"sigma_m", "min_eig", "min_cos_incidence", "view_origin_B"}
    assert (m["sigma_m"], m["min_eig"], m["min_cos_incidence"]) == (0.5e-3, 0.02, 0.0)
    assert np.array_equal(m["view_origin_B"], s.T_BS[:3, 3])
    assert s.navigator.acquire_kwargs == {"pin_sigma_m": 0.015}
    assert (s.navigator.max_scan_points, s.navigator.min_scan_points, s.navigator.verify_sigma_m) == (250, 200, 0.003)


def test_imu_prediction_has_no_thrust_scale_states_by_default(flown):
    s, nominal = flown
    imu = imu_spec(ImuConfig())
    nav = build_navigator(NavConfig(prediction="imu"), nominal, imu=imu, model=s.model, T_OT=s.T_OT, T_BS=s.T_BS,
                          n_rad_s=1e-3, thrust_model=None)
    assert nav.ekf.prediction == "imu" and nav.ekf.thrust_scale.size == 0
    ekf = ErrorStateEKF(nominal, np.eye(N_ERR) * 1e-6, 1e-3, ProcessNoise(1e-5, 1e-4, 1e-7, 1e-6), prediction="imu",
                        n_thrusters=12)
    assert ekf.thrust_scale.size == 0
    with pytest.raises(ValueError, match="thrust-scale states need"):
        ErrorStateEKF(nominal, np.eye(N_ERR) * 1e-6, 1e-3, ProcessNoise(1e-5, 1e-4, 1e-7, 1e-6), prediction="imu",
                      n_thrusters=12, thrust_scale_sigma=0.02)


def test_control_factories_and_constructor_defaults_are_what_simulate_flies(flown):
    s, _ = flown
    n = mean_motion(MU, R_EARTH + 400e3)
    vehicle = vehicle_spec(VehicleConfig())
    assert_same(vehicle, s.vehicle, "vehicle")
    assert_same(mini_aercam(), s.vehicle, "vehicle")
    assert_same(build_controller(ControlConfig(), vehicle, T_OT=s.T_OT, n_rad_s=n), s.controller, "controller")
    assert_same(Controller(mini_aercam(), s.T_OT, n), s.controller, "controller")
    assert_same(build_allocator(vehicle), s.allocator, "allocator")
    assert_same(Allocator(vehicle.layout.allocation_matrix(), vehicle.layout.thrust_N), s.allocator, "allocator")
    assert_same(build_modulator(ControlConfig(), vehicle, step_s=0.01), s.modulator, "modulator")
    assert_same(PulseModulator(vehicle.layout), s.modulator, "modulator")


def test_comparison_sees_a_changed_setting(flown):
    """The field-by-field comparison fails on one differing setting (it compares, not just walks)."""
    s, nominal = flown
    vehicle = vehicle_spec(VehicleConfig())
    lay = vehicle.layout
    for cfg in (NavConfig(fix_floor_pos_mm=0.6), NavConfig(cov_every=5), NavConfig(lost_rejections=4)):
        nav = build_navigator(cfg, nominal, imu=imu_spec(ImuConfig()), model=s.model, T_OT=s.T_OT, T_BS=s.T_BS,
                              n_rad_s=s.dynamics.n, thrust_model=ThrustModel(lay.dirs_B, lay.thrust_N, 4.5, lay.isp_s))
        with pytest.raises(AssertionError):
            assert_same(nav, s.navigator, "navigator")
    with pytest.raises(AssertionError, match="k_v"):
        assert_same(build_controller(ControlConfig(omega_trans_rad_s=0.2), vehicle, T_OT=s.T_OT, n_rad_s=s.dynamics.n),
                    s.controller, "controller")
