"""From a :class:`~evnav.config.ScenarioConfig` to the plain objects of one closed-loop run.

The world's parts (truth dynamics, as-built surface, IMU, laser and thruster simulation) are built
here; the onboard stack by its own factories, :func:`evnav.nav.factory.build_navigator` and
:mod:`evnav.control.factory`, the same ones a library user calls.
Random streams: one ``SeedSequence(seed)`` spawns independent generators for the as-built surface,
the IMU, the laser and the initial navigation error, so changing one part does not reshuffle the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evnav import frames
from evnav.config import ConfigError, ScenarioConfig
from evnav.control.allocation import Allocator, PulseModulator
from evnav.control.controller import Controller
from evnav.control.factory import build_allocator, build_controller, build_keepout, build_modulator, vehicle_spec
from evnav.control.footprint import LaserFootprint
from evnav.control.guidance import GuideLineMisses, InspectionPath, plan_pass, principal_axes
from evnav.control.keepout import KeepoutMonitor
from evnav.control.path import Leg, LegPath, plan_legs
from evnav.control.thrusters import VehicleSpec
from evnav.geometry.loading import RefinementTooLarge, load_mesh
from evnav.geometry.shape import ShapeModel
from evnav.nav.factory import build_navigator, imu_spec
from evnav.nav.navigator import Navigator
from evnav.nav.strapdown import NominalState, omega_IO_O
from evnav.nav.thrust_model import ThrustModel
from evnav.sensors.imu import ImuSimulator
from evnav.sensors.laser import LaserRig
from evnav.sim.asbuilt import as_built
from evnav.sim.damage import damage_from_config
from evnav.sim.dynamics import TruthDynamics, TruthState
from evnav.sim.plan import clearance_m
from evnav.sim.station import STATION_PATH_HINT, builtin_station

PATH_END_MARGIN_M = 0.3  # keep the pass this far inside a loaded mesh's extent
MIN_PASS_M = 0.1  # a default pass shorter than this says the mesh is too small (or in the wrong unit)
RAIL_FOLLOW_Y_M = 0.075  # guide line 75 mm beside the top line: the first rail row (105 mm) is 30 mm off centre


@dataclass
class Setup:
    """Everything one closed-loop run needs, world and onboard side by side (they share nothing)."""

    # world
    asbuilt: ShapeModel
    dynamics: TruthDynamics
    truth0: TruthState
    imu: ImuSimulator
    rig: LaserRig
    rig2: LaserRig | None  # the cross-hair rig's second line (laser.lines 2), else None
    T_BS: np.ndarray
    laser_rate_hz: float
    laser_simulation: str
    stripe_noise_px: float
    laser_dropouts_s: list
    rng_laser: np.random.Generator
    vehicle: VehicleSpec
    thrust_scale: np.ndarray  # true thrust of each thruster / nominal
    pulse_error: float  # 1-sigma relative error of each pulse
    rng_thrust: np.random.Generator
    # onboard
    model: ShapeModel
    T_OT: np.ndarray
    path: InspectionPath | LegPath
    navigator: Navigator
    controller: Controller
    allocator: Allocator
    modulator: PulseModulator
    # timing
    dt: float
    control_every: int
    # truth of the damage in the as-built surface (evnav.sim.defects.Defect), for the results folder
    damage: list = field(default_factory=list)
    # onboard: the keep-out monitor between the path and the controller (None: the path as it is)
    keepout: KeepoutMonitor | None = None


def sensor_mount(rig: LaserRig) -> np.ndarray:
    """``T_BS``: the laser end A and the camera straddle the body centre along x_B, looking along +z_B."""
    baseline = rig.d0_m * np.sin(rig.theta_rad)
    return frames.transform(np.eye(3), np.array([-0.5 * baseline, 0.0, 0.0]))


def laser_footprint(rig: LaserRig, T_BS: np.ndarray) -> LaserFootprint:
    """The rig as the planner sees it (:class:`evnav.control.footprint.LaserFootprint`)."""
    return LaserFootprint(rig.laser_rays_S()[1], rig.camera_centre_S.copy(), np.asarray(T_BS, float),
                          (rig.range_min_m, rig.range_max_m))


def _rig(theta_deg: float | None, d0_mm: float | None, focal_mm: float) -> LaserRig:
    """The rig of one line's calibration (θ [deg], d0 [mm]; none: the paper's) and focal length [mm]."""
    paper = LaserRig.paper()
    if theta_deg is None and d0_mm is None and np.isclose(focal_mm * 1e-3, paper.focal_m, rtol=1e-12, atol=0.0):
        return paper
    theta = np.radians(theta_deg) if theta_deg is not None else paper.theta_rad
    d0 = d0_mm * 1e-3 if d0_mm is not None else paper.d0_m
    return LaserRig.from_theta_d0(theta, d0, focal_m=focal_mm * 1e-3)


def laser_rig(cfg: ScenarioConfig) -> LaserRig:
    c = cfg.laser
    return _rig(c.theta_deg, c.d0_mm, c.focal_mm)


def laser_rig2(cfg: ScenarioConfig) -> LaserRig | None:
    """The cross-hair rig's second line (``laser.lines: 2``): the first line's optics unless its own
    calibration (``laser.line2_theta_deg``, ``laser.line2_d0_mm``) is given; None for one line."""
    c = cfg.laser
    if c.lines == 1:
        return None
    return _rig(c.theta_deg if c.line2_theta_deg is None else c.line2_theta_deg,
                c.d0_mm if c.line2_d0_mm is None else c.line2_d0_mm, c.focal_mm)


def target_model(cfg: ScenarioConfig) -> tuple[ShapeModel, bool]:
    """(known model, is the built-in station)."""
    t = cfg.target
    if t.file is None:
        return builtin_station(), True
    return load_mesh(t.file, units=t.units, scale=t.scale), False


def target_models(cfg: ScenarioConfig, rng: np.random.Generator) -> tuple[ShapeModel, ShapeModel, bool]:
    """(known model, as-built surface, is the built-in station)."""
    t = cfg.target
    model, builtin = target_model(cfg)
    try:
        surface = as_built(model, rms_m=t.asbuilt_rms_mm * 1e-3, corr_len_m=t.asbuilt_corr_len_m, rng=rng,
                           max_edge_m=t.asbuilt_max_edge_m)
    except RefinementTooLarge as e:
        hint = "raise target.asbuilt_max_edge_m" if builtin else (
            f"wrong --units {t.units} --scale {t.scale:g}? (ISS Mimic meshes are mm at 1:100: --units mm "
            "--scale 100); else raise target.asbuilt_max_edge_m")
        raise ConfigError(f"target{'' if builtin else f'.file {str(t.file)!r}'}: {e}: {hint}") from None
    return model, surface, builtin


def planned_path(cfg: ScenarioConfig, model: ShapeModel, builtin: bool, footprint: LaserFootprint):
    """``(path, survey plan or None)``: the survey of ``survey.region`` when set, else the guidance
    section's path (:func:`inspection_path`) with its ends trimmed to where the stripe sees the surface."""
    if cfg.survey.region is not None:
        from evnav.sim.plan import survey_from_config

        survey = survey_from_config(cfg, model, footprint)
        if survey.path is None:
            raise ConfigError(f"survey: the survey splits into {len(survey.sorties)} sorties (survey.sortie_max_s, "
                              "vehicle.propellant_kg): fly them with `evnav survey`, or one with --set survey.sortie=K")
        return survey.path, survey
    path = inspection_path(cfg, model, builtin)
    if isinstance(path, InspectionPath):
        path = _trim_unseen_ends(path, model, footprint)
    return path, None


def _trim_unseen_ends(path: InspectionPath, model: ShapeModel, footprint: LaserFootprint) -> InspectionPath:
    """The pass without the stretches at its ends where fewer than half the fan's rays give points
    (it would hold there, blind): the pass starts and ends where the stripe sees the surface."""
    from evnav.sim.plan import SEEN_SHARE, seen_share

    ok = seen_share(model, footprint, path.p_T, path.C_TR) >= SEEN_SHARE
    if ok[0] and ok[-1]:
        return path
    idx = np.flatnonzero(ok)
    if len(idx) < 3:
        raise ConfigError(f"the pass over {model.name!r} never sees the surface with half the laser's fan: "
                          "give guidance.start_T/heading_T over the structure")
    trimmed = path.sliced(int(idx[0]), int(idx[-1]))
    trimmed.trimmed_m = (float(path.s_m[idx[0]]), float(path.length_m - path.s_m[idx[-1]]))
    return trimmed


def inspection_path(cfg: ScenarioConfig, model: ShapeModel, builtin: bool) -> InspectionPath | LegPath:
    g = cfg.guidance
    if g.legs is not None:  # blends around edges aim the laser line, which sits off the centre
        legs = [Leg(c.start_T, c.end_T, c.up_T, standoff_m=g.standoff_m if c.standoff_m is None else c.standoff_m,
                    speed_mps=g.speed_mps if c.speed_mps is None else c.speed_mps, smooth_m=c.smooth_m,
                    reach_m=c.reach_m, extend_m=c.extend_m, blend_m=c.blend_m) for c in g.legs]
        return plan_legs(model, legs, look_from_B=sensor_mount(laser_rig(cfg))[:3, 3], clearance_m=clearance_m(cfg))
    wanted = g.speed_mps * cfg.duration_s
    try:
        return _single_pass(cfg, model, builtin, wanted)
    except GuideLineMisses as e:
        raise ConfigError(f"{e} (scenario: guidance.start_T = {g.start_T and list(g.start_T)}, guidance.heading_T = "
                          f"{g.heading_T and list(g.heading_T)}, pass length duration_s x guidance.speed_mps = "
                          f"{cfg.duration_s:g} s x {g.speed_mps:g} m/s, up to the mesh's extent)") from None


def _single_pass(cfg: ScenarioConfig, model: ShapeModel, builtin: bool, wanted: float) -> InspectionPath:
    g = cfg.guidance
    if builtin and g.start_T is None and g.heading_T is None:
        # Fly along the handrail row beside the top line, with the rail inside the laser swath
        # (±49 mm at 0.6 m): a rail in view fixes the cross-track position, and with it the roll
        # that the cylinder alone leaves free (docs/navigation.md).
        h = STATION_PATH_HINT
        start = h.start_T + np.array([0.0, RAIL_FOLLOW_Y_M, 0.0])
        return plan_pass(model, start, h.heading_T, up_T=h.up_T, length_m=min(wanted, h.length_m),
                         standoff_m=g.standoff_m, speed_mps=g.speed_mps, clearance_m=clearance_m(cfg))
    if g.start_T is None:  # centred pass along the longest axis: as long as the mesh allows
        c, axes = principal_axes(model)
        s_v = (model.vertices_T - c) @ axes[0]
        room = float(s_v.max() - s_v.min()) - 2.0 * PATH_END_MARGIN_M
        if room < MIN_PASS_M:
            size = " x ".join(f"{x:.3g}" for x in np.ptp(model.vertices_T, axis=0))
            raise ConfigError(
                f"target.file {str(cfg.target.file)!r}: the mesh ({size} m, {len(model.faces)} triangle"
                f"{'s' if len(model.faces) != 1 else ''}) is too small or flat for a pass: "
                f"{room + 2.0 * PATH_END_MARGIN_M:.3g} m along the axis a default pass follows, and a pass "
                f"keeps {PATH_END_MARGIN_M} m from each end (give guidance.start_T/heading_T for a shorter one)")
        wanted = min(wanted, room)
    return plan_pass(model, g.start_T, g.heading_T, length_m=wanted, standoff_m=g.standoff_m, speed_mps=g.speed_mps,
                     clearance_m=clearance_m(cfg))


def random_streams(seed: int) -> list[np.random.Generator]:
    """The target's, IMU's, laser's, initial state's and thrusters' generators of ``seed``."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)]


def world_target(cfg: ScenarioConfig, rng_target: np.random.Generator):
    """``(model, as-built surface, builtin, damage)``: the shape model and the world's surface with its
    damage (the same for every run of a seed, every sortie of a survey)."""
    model, surface, builtin = target_models(cfg, rng_target)
    surface, damage = damage_from_config(cfg.damage, model, surface, cfg.seed)
    return model, surface, builtin, damage


def build(cfg: ScenarioConfig) -> Setup:
    rng_target, rng_imu, rng_laser, rng_init, rng_thrust = random_streams(cfg.seed)

    model, surface, builtin, damage = world_target(cfg, rng_target)
    T_OT = frames.transform(frames.exp_so3(np.radians(cfg.target.attitude_OT_deg)), np.zeros(3))
    rig = laser_rig(cfg)
    T_BS = sensor_mount(rig)
    path, _ = planned_path(cfg, model, builtin, laser_footprint(rig, T_BS))

    vehicle = vehicle_spec(cfg.vehicle)
    dynamics = TruthDynamics(vehicle.inertia_B, altitude_m=cfg.orbit.altitude_km * 1e3)
    spec = imu_spec(cfg.imu)
    dt = 1.0 / spec.rate_hz
    period = 1.0 / cfg.control.rate_hz

    # Truth starts on the reference: at its position and attitude, moving with it.
    p_T, v_T, C_TR = path.reference(0.0)
    C_OT = T_OT[:3, :3]
    p0, v0, C_OB = C_OT @ p_T + T_OT[:3, 3], C_OT @ v_T, C_OT @ C_TR
    q0 = frames.dcm_to_quat(C_OB)
    _, w_TR_R = path.feedforward(0.0)
    truth0 = TruthState(0.0, p0, v0, q0, C_OB.T @ omega_IO_O(dynamics.n) + w_TR_R, vehicle.mass_kg)

    # Onboard: initial estimate off by the configured error (random sign per axis, fixed size), which
    # is also the filter's prior sigma (nav.factory.initial_covariance).
    n = cfg.nav
    sig_p, sig_th, sig_v = n.init_pos_err_mm * 1e-3, np.radians(n.init_att_err_deg), n.init_vel_err_mmps * 1e-3
    sgn = rng_init.choice([-1.0, 1.0], size=6)
    p_hat = p0 + sig_p * sgn[:3]
    q_hat = frames.quat_mul(q0, frames.exp_quat(-sig_th * sgn[3:]))
    v_hat = v0 + sig_v * rng_init.standard_normal(3)
    nominal = NominalState.from_arrays(0.0, p_hat, v_hat, q_hat)
    lay = vehicle.layout
    thrust_model = ThrustModel(lay.dirs_B, lay.thrust_N, vehicle.mass_kg, lay.isp_s)
    navigator = build_navigator(n, nominal, imu=spec, model=model, T_OT=T_OT, T_BS=T_BS, n_rad_s=dynamics.n,
                                thrust_model=thrust_model, control_period_s=period)

    return Setup(
        asbuilt=surface, dynamics=dynamics, truth0=truth0, imu=ImuSimulator(spec, rng_imu), rig=rig, rig2=laser_rig2(cfg),
        T_BS=T_BS, laser_rate_hz=cfg.laser.rate_hz, laser_simulation=cfg.laser.simulation,
        stripe_noise_px=cfg.laser.stripe_noise_px,
        laser_dropouts_s=[tuple(d) for d in cfg.laser.dropouts_s], rng_laser=rng_laser, vehicle=vehicle,
        thrust_scale=1.0 + cfg.vehicle.true_thrust_scale_error_pct * 1e-2 * rng_thrust.standard_normal(lay.n),
        pulse_error=cfg.vehicle.true_pulse_error_pct * 1e-2, rng_thrust=rng_thrust,
        model=model, T_OT=T_OT, path=path, navigator=navigator,
        controller=build_controller(cfg.control, vehicle, T_OT=T_OT, n_rad_s=dynamics.n),
        allocator=build_allocator(vehicle), modulator=build_modulator(cfg.control, vehicle, step_s=dt),
        dt=dt, control_every=int(round(period / dt)), damage=damage,
        keepout=build_keepout(cfg.control, model, path, T_OT=T_OT),
    )
