"""The closed loop: truth dynamics, IMU, line laser and thrusters around the onboard navigator and
controller.

Timing (docs/conventions.md): the dynamics and the IMU run at the IMU rate (step ``dt``); the
controller every ``control_every`` steps, its on-times quantised to whole steps; laser profiles at
their own rate, each taken at the true pose interpolated to its time and handed to the navigator once
the navigator has predicted past it. The onboard side only ever sees the messages.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from evnav import frames
from evnav.constants import G0
from evnav.messages import IDX_BA, IDX_BG, IDX_P, IDX_TH, IDX_V, N_ERR
from evnav.nav.eskf import error_state, nees
from evnav.nav.strapdown import NominalState
from evnav.sensors.imaging import image_profile
from evnav.sensors.laser import T_S_S2, cross_profile, simulate_cross_profiles, simulate_profiles
from evnav.sim.build import Setup
from evnav.sim.log import Recorder

RECORD_EVERY_S = 0.1
CLEARANCE_EVERY_S = 1.0  # the truth positions of every step are queried against the as-built surface in batches
POINTS_EVERY_PROFILES = 6  # profiles kept for the 3-D plot of measured points
POINTS_STRIDE = 16
_NO_INFO = np.full((6, 6), math.nan)  # fix rows without a matcher information (no match)
_NO_DX = np.full(N_ERR, math.nan)  # fix rows without an applied correction (of the 15 navigation states)


@dataclass
class Outcome:
    recorder: Recorder
    propellant_kg: float
    delta_v_mps: float
    n_profiles: int
    clearance_min_m: float  # smallest true distance to the as-built surface over every dynamics step [m]
    keepout_events: list  # the keep-out monitor's events (evnav.control.keepout.KeepoutEvent)
    inspection: object = None  # the inspection product (evnav.inspection.product.InspectionResult), if built
    placed_points: object = None  # a sortie's placed points before strip registration (evnav survey merges them)


def _in_dropout(t: float, dropouts) -> bool:
    return any(a <= t < b for a, b in dropouts)


def closed_loop(setup: Setup, duration_s: float, *, progress: bool = False, tap=None,
                recorder: Recorder | None = None, inspector=None) -> Outcome:
    """Fly ``duration_s`` [s]; ``tap`` (:class:`evnav.sim.record.SimRecording`) is handed every message
    the onboard side receives or reads, in order. The time series go to ``recorder`` (default: a new
    in-memory :class:`Recorder`; ``Recorder(stream_to=...)`` keeps a long run's memory bounded).
    ``inspector`` (:class:`evnav.inspection.product.Inspector`) is handed each navigation state the
    controller reads and each laser profile the navigator receives."""
    s = setup
    dt, nav, ctl = s.dt, s.navigator, s.controller
    layout = s.vehicle.layout
    A = layout.allocation_matrix()
    thrust = layout.thrust_N
    n_steps = int(round(duration_s / dt))
    T_TO = frames.transform_inv(s.T_OT)
    C_OT = s.T_OT[:3, :3]
    rec = Recorder() if recorder is None else recorder
    rec.set_attr("thruster_count", layout.n)
    rec.set_attr("T_OT", s.T_OT.tolist())
    rec.add_points("path_T", s.path.p_T)
    stride = max(1, s.model.vertices_T.shape[0] // 20000)
    rec.add_points("model_vertices_T", s.model.vertices_T[::stride])
    record_every = max(1, int(round(RECORD_EVERY_S / dt)))
    _record_model(rec, s)

    truth = s.truth0
    mass0 = truth.mass_kg
    prop_left = s.vehicle.propellant_kg
    propellant = 0.0
    laser_dt = 1.0 / s.laser_rate_hz
    k_laser = 0  # index of the next profile (time k_laser * laser_dt)
    n_profiles = 0
    wrenches = np.zeros((s.control_every, 6))
    pending: list[tuple[float, np.ndarray]] = []  # (time, T_TS) of profiles not yet simulated
    clearance = _Clearance(s.asbuilt, T_TO, max(1, int(round(CLEARANCE_EVERY_S / dt))))
    clearance.add(truth.p_O)
    keepout = s.keepout

    bar = None
    if progress:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        # no refresh thread: it would take the GIL from the loop ten times a second
        bar = Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                       TimeRemainingColumn(), transient=True, auto_refresh=False)
        bar.start()
        task = bar.add_task("sim", total=duration_s)

    try:
        for k in range(n_steps):
            t = k * dt
            j = k % s.control_every
            if j == 0:  # ---- control (onboard: navigation estimate only)
                est = nav.state()
                if keepout is None:
                    p_T, v_T, C_TR = s.path.reference(t)
                    a_T, w_TR_R = s.path.feedforward(t)
                else:  # the path's reference, stopped and moved out while the estimate is too close
                    p_T, v_T, C_TR, a_T, w_TR_R = keepout.reference(est, t)
                    rec.add("keepout", t, d_est_m=keepout.d_est_m, sigma_n_m=keepout.sigma_n_m,
                            d_adj_m=keepout.d_adj_m, offset_m=float(np.linalg.norm(keepout.offset_T)),
                            active=keepout.active)
                p_ref_O, v_ref_O, C_OR = ctl.reference_in_O(p_T, v_T, C_TR)
                F_cmd, tau_cmd = ctl.command(est, p_ref_O, v_ref_O, C_OR, omega_ref=w_TR_R, a_ref_O=C_OT @ a_T)
                u = s.allocator(np.concatenate([F_cmd, tau_cmd])) if prop_left > 0.0 else np.zeros(layout.n)
                cmd = s.modulator.modulate(t, np.clip(u / thrust, 0.0, 1.0))
                if tap is not None:
                    tap.command(t, est, cmd)
                if inspector is not None:
                    inspector.on_state(est)
                acc = nav.on_command(cmd)
                if acc is not None:
                    rec.add("accel", t, accepted=acc["accepted"], nis=acc["nis"])
                on_time = np.asarray(cmd.on_time_s)
                steps_on = np.rint(on_time / dt).astype(int)
                # true thrust: each thruster's own scale error and a fresh error per pulse
                true_thrust = thrust * s.thrust_scale * (1.0 + s.pulse_error * s.rng_thrust.standard_normal(layout.n))
                ends = set(steps_on.tolist())  # steps at which a thruster turns off
                for jj in range(s.control_every):  # wrench in each dynamics step of the period
                    if jj and jj not in ends:  # the same thrusters as the step before
                        wrenches[jj] = wrenches[jj - 1]
                    else:
                        wrenches[jj] = A @ (true_thrust * (steps_on > jj))
                used = float(true_thrust @ on_time) / (layout.isp_s * G0)  # the true impulse leaves as propellant
                used = min(used, prop_left)
                propellant += used
                prop_left -= used
                rec.add("thrusters", t, on_time_s=on_time, propellant_kg=propellant)
                rec.add("control", t, F_B=F_cmd, tau_B=tau_cmd, p_ref_O=p_ref_O)

            # ---- world: one dynamics step, the IMU sample of that interval
            w = wrenches[j]
            truth0 = truth
            truth, ideal = s.dynamics.step(truth, w[:3], w[3:], dt)
            truth.t = (k + 1) * dt  # k·dt, not a running sum: no drift over 60,000 steps
            clearance.add(truth.p_O)
            if j == s.control_every - 1:  # propellant leaves with the period's pulses
                truth.mass_kg = mass0 - propellant
            imu = s.imu.sample(truth.t, dt, ideal.omega_IB_B_mean, ideal.f_B_mean)
            if tap is not None:
                tap.imu(imu)
            report = nav.on_imu(imu)  # a fix whose matching finished during this sample
            if report is not None:
                record_fix(rec, report, tap, truth.t)

            # ---- laser profiles taken inside this step (simulated together at the end of the period)
            while k_laser * laser_dt <= truth.t + 1e-12:
                t_p = k_laser * laser_dt
                k_laser += 1
                if _in_dropout(t_p, s.laser_dropouts_s):
                    continue
                # true pose at the profile time: linear in position, normalised linear in attitude
                # (the step turns the body by under 1e-3 rad: the nlerp error is below 1e-10 rad)
                a = (t_p - truth0.t) / dt
                p_O = truth0.p_O + a * (truth.p_O - truth0.p_O)
                q = truth0.q_OB + a * (truth.q_OB - truth0.q_OB)
                T_OB = frames.transform(frames.quat_to_dcm(q / np.sqrt(q @ q)), p_O)
                pending.append((t_p, T_TO @ T_OB @ s.T_BS))
            if pending and (j == s.control_every - 1 or k == n_steps - 1):
                for prof, T_TS in zip(_profiles(s, pending), (T for _, T in pending)):
                    n_profiles += 1
                    if n_profiles % POINTS_EVERY_PROFILES == 0 and prof.pts_S.shape[0]:
                        rec.add_points("laser_pts_T", frames.apply(T_TS, prof.pts_S[::POINTS_STRIDE]))
                    if tap is not None:
                        tap.profile(prof, truth.t)
                    report = nav.on_profile(prof)
                    if inspector is not None:
                        inspector.on_profile(prof)
                    if report is not None:
                        record_fix(rec, report, tap, truth.t)
                pending = []

            if (k + 1) % record_every == 0:
                standoff = clearance.last_m()  # of truth.p_O, added this step
                _record(rec, s, truth, nav, standoff)
                if tap is not None:
                    tap.record(truth, nav, standoff)
                if bar is not None and (k + 1) % (10 * record_every) == 0:
                    bar.update(task, completed=truth.t, refresh=True)
    finally:
        if bar is not None:
            bar.stop()
    clearance_min = clearance.finish()
    events = [] if keepout is None else keepout.events
    for ev in events:
        rec.add("keepout_events", ev.t_start_s, t_end_s=ev.t_end_s, tau_s=ev.tau_s, d_est_min_m=ev.d_est_min_m,
                d_adj_min_m=ev.d_adj_min_m, sigma_n_max_m=ev.sigma_n_max_m, offset_max_m=ev.offset_max_m)
    mass1 = mass0 - propellant
    dv = layout.isp_s * G0 * math.log(mass0 / mass1)
    ekf = nav.ekf
    rec.set_attr("thrust_scale_true", (np.asarray(s.thrust_scale) - 1.0).tolist())
    rec.set_attr("thrust_scale_est", ekf.thrust_scale.tolist())
    rec.set_attr("thrust_scale_sigma", np.sqrt(np.diag(ekf.P_thrust_scale)).tolist())
    return Outcome(rec, propellant, dv, n_profiles, clearance_min, list(events))


class _Clearance:
    """The smallest true distance [m] from the vehicle's centre to the as-built surface over every
    position given (O components, ``T_TO`` takes them to T): exact closest points, queried
    ``batch`` positions at a time, or when :meth:`last_m` asks for the latest (a log record's standoff:
    a batched query gives each point's distance bit for bit as a one-point query does)."""

    def __init__(self, surface, T_TO: np.ndarray, batch: int):
        self.surface, self.C_TO, self.t_TO = surface, T_TO[:3, :3], T_TO[:3, 3]
        self.buf = np.empty((batch, 3))
        self.n = 0
        self.min_m = math.inf
        self._last_m = math.nan  # distance of the last position queried [m]

    def add(self, p_O: np.ndarray) -> None:
        self.buf[self.n] = p_O
        self.n += 1
        if self.n == len(self.buf):
            self._query()

    def _query(self) -> None:
        if self.n:
            _, _, dist = self.surface.closest(self.buf[: self.n] @ self.C_TO.T + self.t_TO)
            self.min_m = min(self.min_m, float(dist.min()))
            self._last_m = float(dist[-1])
            self.n = 0

    def last_m(self) -> float:
        """Distance [m] of the last position added (the positions waiting are queried now)."""
        self._query()
        return self._last_m

    def finish(self) -> float:
        self._query()
        return self.min_m


def _record_model(rec: Recorder, s: Setup) -> None:
    """What an offline bound needs of the filter's model and the thrusters (sim/crb.py): the filter's
    prediction, mean motion [rad/s], noise densities, initial covariance, fix error (1σ position
    [m], attitude [rad], decorrelation length [m], model order) and thrust-scale prior (1σ, 0: no such
    states); the thrusters' nominal directions in B and thrust [N]; the control period [s]."""
    ekf, layout = s.navigator.ekf, s.vehicle.layout
    rec.set_attr("nav_prediction", ekf.prediction)
    rec.set_attr("nav_mean_motion_rad_s", float(ekf.n))
    rec.set_attr("nav_noise", asdict(ekf.noise))
    rec.set_attr("nav_P0", np.asarray(ekf.P).tolist())
    rec.set_attr("nav_fix_error", list(ekf.fix_error))
    rec.set_attr("nav_thrust_scale_sigma", float(np.sqrt(ekf.P_thrust_scale[0, 0])) if ekf.thrust_scale.size else 0.0)
    rec.set_attr("thruster_dirs_B", np.asarray(layout.dirs_B).tolist())
    rec.set_attr("thrust_N", float(layout.thrust_N))
    rec.set_attr("control_period_s", s.control_every * s.dt)


def _profiles(s: Setup, pending) -> list:
    """The laser profiles at the pending sensor poses, in time order (both lines' points in one profile
    for the cross-hair rig)."""
    if s.laser_simulation == "image":  # render, extract the stripe, triangulate (docs/sensor.md)
        if s.rig2 is None:
            return [image_profile(s.rig, s.asbuilt, T_TS, s.rng_laser, t) for t, T_TS in pending]
        return [cross_profile(image_profile(s.rig, s.asbuilt, T_TS, s.rng_laser, t),
                              image_profile(s.rig2, s.asbuilt, T_TS @ T_S_S2, s.rng_laser, t)) for t, T_TS in pending]
    poses, times = [T for _, T in pending], [t for t, _ in pending]
    if s.rig2 is None:
        return simulate_profiles(s.rig, poses, s.asbuilt, s.stripe_noise_px, s.rng_laser, times)
    return simulate_cross_profiles(s.rig, s.rig2, poses, s.asbuilt, s.stripe_noise_px, s.rng_laser, times)


def record_fix(rec: Recorder, report, tap, t: float) -> None:
    """Log one fix report at ``t`` [s] (and hand it to the recording ``tap``, if any): the closed loop's
    and the replay's fix rows are written by this one function."""
    if tap is not None:
        tap.fix(report, t)
    ex = report.extra
    info, dx, ver = ex.get("info"), ex.get("dx"), ex.get("verify", {})
    rec.add("fix", report.t, accepted=report.accepted, nis=report.nis, dof=report.dof, n_points=report.n_points,
            observed=report.observed, rms_m=float(ex.get("rms_m", math.nan)), reason=report.reason,
            verify_checked=int(ver.get("checked", 0)), verify_dropped=int(ver.get("dropped", 0)),
            info=_NO_INFO if info is None else np.asarray(info, dtype=float),
            dx=_NO_DX if dx is None else np.asarray(dx, dtype=float)[:N_ERR])


def error_fields(x: NominalState, P: np.ndarray, true_nom: NominalState) -> dict:
    """The ``err`` channel's row: estimate minus truth and the filter's 1σ of each, and the NEES."""
    e = error_state(x, true_nom)  # truth ⊖ estimate
    d = np.sqrt(np.diag(P))
    return dict(pos_err_O=-e[IDX_P], att_err_B=-e[IDX_TH], vel_err_O=-e[IDX_V], sigma_pos_O=d[IDX_P],
                sigma_att_B=d[IDX_TH], sigma_vel_O=d[IDX_V], b_a_err=-e[IDX_BA], b_g_err=-e[IDX_BG],
                sigma_b_a=d[IDX_BA], sigma_b_g=d[IDX_BG], nees=nees(e, P))


def _record(rec: Recorder, s: Setup, truth, nav, standoff_m: float) -> None:
    """Log the truth (``standoff_m`` [m] its distance to the as-built surface), the estimate and its
    error at ``truth.t``."""
    t = truth.t
    x = nav.ekf.x
    P = nav.ekf.P
    b_a, b_g = s.imu.b_a, s.imu.b_g
    true_nom = NominalState(t, truth.p_O, truth.v_O, truth.q_OB, b_a, b_g)
    rec.add("truth", t, p_O=truth.p_O, v_O=truth.v_O, q_OB=truth.q_OB, omega_IB_B=truth.omega_IB_B, b_a=b_a,
            b_g=b_g, mass_kg=truth.mass_kg, standoff_m=standoff_m, speed_mps=float(np.linalg.norm(truth.v_O)))
    rec.add("nav", t, p_O=x.p_O, v_O=x.v_O, q_OB=x.q_OB, b_a=x.b_a, b_g=x.b_g, P_diag=np.diag(P), status=nav.status())
    rec.add("err", t, **error_fields(x, P, true_nom))
