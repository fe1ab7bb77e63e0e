"""``evnav replay``: the onboard navigator flown on a recording, with no world behind it.

The recording's onboard messages (evnav's own topics, or a ROS 2 bag's ``sensor_msgs/msg/Imu`` and
``sensor_msgs/msg/PointCloud2``, docs/recordings.md) go to a :class:`~evnav.nav.navigator.Navigator`
built from the scenario in the order they were received. The navigator's state is read wherever the
recording holds a ``NavState`` (where the closed loop read it: each control step and each log
record), otherwise at the control rate. With the recording's own configuration the replay is exact:
the same states, bit for bit, as the closed loop (reading the state brings the covariance up to
date, so it is read at the same points). With a changed navigator setting it is an open-loop re-run
on the same data.

Where the recording holds the simulation's truth, the results folder has the same time series,
plots and summary as ``evnav simulate``; where not, the estimate, its covariance and the fixes.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from evnav import frames
from evnav.atomic import make_temp_dir, nan_to_null, publish
from evnav.config import ConfigError, MountConfig, ScenarioConfig, dump_config, override, parse_config
from evnav.messages import NavState
from evnav.nav.strapdown import NominalState
from evnav.recordings.checks import InputGuard
from evnav.recordings.reader import Recording
from evnav.recordings.ros2 import Ros2Sensors
from evnav.recordings.schema import Truth
from evnav.sim.log import Recorder

POINTS_EVERY_PROFILES = 6  # profiles kept for the 3-D plot (as the closed loop keeps them)
POINTS_STRIDE = 16


@dataclass
class ReplayResult:
    summary: dict
    out_dir: Path | None
    log: dict
    states: list[NavState]  # the navigator's state at every read point, in order
    recorded_states: list[NavState]  # the recording's states at the same points (own recordings)
    warnings: list[str] = field(default_factory=list)


def mount_transform(m: MountConfig) -> np.ndarray:
    """``T_B<sensor>`` (4x4) of a mount in the config."""
    return frames.transform(frames.exp_so3(np.radians(m.rotation_B_deg)), np.array(m.position_B_m, float))


def ros2_sensors(cfg: ScenarioConfig) -> Ros2Sensors:
    r = cfg.recording
    return Ros2Sensors(imu_topic=r.imu_topic, laser_topic=r.laser_topic, C_BI=mount_transform(r.imu_mount)[:3, :3],
                       laser_frame_id=r.laser_frame_id, laser_units=r.laser_units)


def replay_config(rec: Recording, scenario: str | None, overrides: dict | None) -> ScenarioConfig:
    """The scenario given, else the configuration the recording was made with, else the default;
    then the overrides (``--set``)."""
    from evnav.sim.run import resolve_scenario

    if scenario is not None:
        cfg = resolve_scenario(scenario)
    elif "config_yaml" in rec.evnav:
        cfg = parse_config(yaml.safe_load(rec.evnav["config_yaml"]), f"{rec.path} (its configuration)")
    else:
        cfg = parse_config({}, "default scenario")
    return override(cfg, overrides) if overrides else cfg


class _Onboard:
    """What the replay builds from the scenario: the shape model, the mounts, the navigator factory."""

    def __init__(self, cfg: ScenarioConfig, rec: Recording):
        from evnav.sim.build import laser_rig, sensor_mount
        from evnav.sim.station import builtin_station

        t = cfg.target
        if t.file is None:
            self.model = builtin_station()
        else:
            from evnav.geometry.loading import load_mesh

            self.model = load_mesh(t.file, units=t.units, scale=t.scale)
        self.T_OT = frames.transform(frames.exp_so3(np.radians(t.attitude_OT_deg)), np.zeros(3))
        T_rec = rec.T_OT()
        if T_rec is not None and not np.allclose(T_rec, self.T_OT, atol=1e-9):
            raise ConfigError(f"{rec.path}: the recording's station attitude T_OT differs from the scenario's "
                              f"target.attitude_OT_deg={list(t.attitude_OT_deg)}")
        lm = cfg.recording.laser_mount
        self.T_BS = mount_transform(lm) if lm is not None else sensor_mount(laser_rig(cfg))
        self.cfg = cfg

    def initial_state(self, st: NavState | None) -> NominalState:
        """The estimate to start from: the recording's first state, else the scenario's initial pose."""
        r = self.cfg.recording
        if st is not None:
            NominalState.from_arrays(st.t, st.p_O, st.v_O, st.q_OB, st.b_a, st.b_g)  # checks
            return NominalState(float(st.t), np.array(st.p_O), np.array(st.v_O), np.array(st.q_OB), np.array(st.b_a),
                                np.array(st.b_g))  # as recorded, bit for bit (from_arrays renormalises q)
        if r.initial_p_T_m is None:
            raise ConfigError("the recording holds no navigation state to start from: give "
                              "recording.initial_p_T_m and recording.initial_att_TB_deg in the scenario")
        C_OT, p_OT = self.T_OT[:3, :3], self.T_OT[:3, 3]
        C_TB = frames.exp_so3(np.radians(r.initial_att_TB_deg))
        return NominalState.from_arrays(0.0, C_OT @ np.array(r.initial_p_T_m) + p_OT, C_OT @ np.array(r.initial_v_T_mps),
                                        frames.dcm_to_quat(C_OT @ C_TB))

    def navigator(self, nominal: NominalState):
        """The navigator of the scenario's nav section, built by the factory :func:`evnav.sim.build.build` uses."""
        from evnav.control.factory import vehicle_spec
        from evnav.nav.factory import build_navigator, imu_spec
        from evnav.nav.thrust_model import ThrustModel
        from evnav.sim.dynamics import orbit

        cfg = self.cfg
        vehicle = vehicle_spec(cfg.vehicle)
        lay = vehicle.layout
        return build_navigator(cfg.nav, nominal, imu=imu_spec(cfg.imu), model=self.model, T_OT=self.T_OT,
                               T_BS=self.T_BS, n_rad_s=orbit(cfg.orbit.altitude_km * 1e3)[1],
                               thrust_model=ThrustModel(lay.dirs_B, lay.thrust_N, vehicle.mass_kg, lay.isp_s),
                               control_period_s=1.0 / cfg.control.rate_hz)


def planned_strip_starts(cfg: ScenarioConfig, model) -> list[float] | None:
    """The survey strip start times [s] of the scenario's plan, as :func:`evnav.sim.run.run` gives the
    inspector: the plan is deterministic from the configuration (control is onboard), so the replay's
    strips are registered as the flight's were. None without strip registration or strips."""
    if not cfg.inspection.register_strips:
        return None
    from evnav.inspection.factory import strip_starts
    from evnav.sim.build import laser_footprint, laser_rig, planned_path, sensor_mount

    rig = laser_rig(cfg)
    path, _ = planned_path(cfg, model, cfg.target.file is None, laser_footprint(rig, sensor_mount(rig)))
    return strip_starts(getattr(path, "pieces", ()))


def replay(path, scenario: str | None = None, overrides: dict | None = None, out_dir: Path | None = None, *,
           write: bool = True, plots: bool = True, report: bool = True) -> ReplayResult:
    """Replay the recording at ``path``; write config, time series, plots and summary to ``out_dir``,
    and (``report``, where the recording holds truth) ``report.html`` as ``evnav simulate`` does."""
    from evnav.sim.loop import error_fields, record_fix

    path = Path(path)
    rec = Recording(path)
    cfg = replay_config(rec, scenario, overrides)
    rec.use_ros2(ros2_sensors(cfg))
    if write:
        out_dir = Path(out_dir) if out_dir is not None else Path("runs") / f"replay-{path.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
        if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
            raise ConfigError(f"--out {str(out_dir)!r} exists and is not empty; choose a new folder")
    onboard = _Onboard(cfg, rec)
    guard = InputGuard(cfg.recording.max_imu_gap_s)
    log = Recorder()
    log.set_attr("T_OT", onboard.T_OT.tolist())
    stride = max(1, onboard.model.vertices_T.shape[0] // 20000)
    log.add_points("model_vertices_T", onboard.model.vertices_T[::stride])
    truth_meta = rec.metadata.get("evnav.truth", {})
    thrust_model_cmds = cfg.nav.prediction != "imu"
    T_TO = frames.transform_inv(onboard.T_OT)

    nav = None
    states: list[NavState] = []
    recorded: list[NavState] = []
    held: list = []  # profiles ahead of the navigator, waiting for the IMU to pass them
    has_states = False
    last_truth: Truth | None = None
    n_cmd = n_prof = 0
    out_every = 1.0 / cfg.control.rate_hz
    next_out = 0.0
    mount_checked = False
    last_nav_t = -math.inf
    wall0 = time.perf_counter()

    inspector = None
    from evnav.inspection.factory import build_inspector, enabled

    if enabled(cfg):
        from evnav.sim.build import laser_rig

        rig = laser_rig(cfg)
        inspector = build_inspector(cfg.inspection, onboard.model, onboard.T_OT, onboard.T_BS,
                                    (rig.range_min_m, rig.range_max_m), cfg.survey.region,
                                    planned_strip_starts(cfg, onboard.model))

    def read_state() -> NavState:
        st = nav.state()
        states.append(st)
        return st

    def log_nav(st: NavState) -> None:
        log.add("nav", st.t, p_O=st.p_O, v_O=st.v_O, q_OB=st.q_OB, b_a=st.b_a, b_g=st.b_g, P_diag=np.diag(st.P),
                status=st.status)

    def fix(report, t) -> None:
        if report is not None:
            record_fix(log, report, None, t)

    def start(st0: NavState | None) -> None:
        nonlocal nav
        if thrust_model_cmds and n_cmd == 0 and st0 is None:
            raise ConfigError(f"{path}: no thruster commands before the first IMU sample, and nav.prediction="
                              f"{cfg.nav.prediction!r} predicts from them: replay with --set nav.prediction=imu")
        nav = onboard.navigator(onboard.initial_state(st0))

    for ev in rec.events():
        k, msg = ev.kind, ev.msg
        t_log = ev.log_ns * 1e-9
        if k == "nav_state":
            has_states = True
            if nav is None:
                start(msg)
            recorded.append(msg)
            st = read_state()
            if st.t > last_nav_t:  # the control read and the log record at one instant: one row
                log_nav(st)
                last_nav_t = st.t
        elif k == "imu":
            if nav is None:
                start(None)
            n_gaps = len(guard.gaps)
            s = guard.imu(msg, nav.ekf.t)
            if s is None:
                continue
            fix(nav.on_imu(s), s.t)
            if len(guard.gaps) > n_gaps:
                nav.mark_lost()
            while held and held[0].t <= nav.ekf.t + 1e-9:
                fix(nav.on_profile(held.pop(0)), s.t)
            if not has_states and s.t >= next_out - 1e-9:
                log_nav(read_state())
                if inspector is not None:
                    inspector.on_state(states[-1])
                next_out = (math.floor(s.t / out_every + 1e-6) + 1) * out_every
        elif k == "laser":
            p = guard.laser(msg)
            if p is None or nav is None:
                continue
            n_prof += 1
            if n_prof % POINTS_EVERY_PROFILES == 0 and p.pts_S.shape[0]:
                x = nav.ekf.x
                T_TS = T_TO @ frames.transform(frames.quat_to_dcm(x.q_OB), x.p_O) @ onboard.T_BS
                log.add_points("laser_pts_T", frames.apply(T_TS, p.pts_S[::POINTS_STRIDE]))
            if inspector is not None:
                inspector.on_profile(p)
            if p.t > nav.ekf.t + 1e-9:
                held.append(p)
            else:
                fix(nav.on_profile(p), t_log)
        elif k == "command":
            n_cmd += 1
            if nav is None:
                continue
            if inspector is not None and has_states and states:
                inspector.on_state(states[-1])  # the state the controller read for this command, as in the loop
            acc = nav.on_command(msg)
            if acc is not None:
                log.add("accel", msg.t, accepted=acc["accepted"], nis=acc["nis"])
            log.add("thrusters", msg.t, on_time_s=np.asarray(msg.on_time_s, float),
                    propellant_kg=last_truth.propellant_kg if last_truth is not None else math.nan)
        elif k == "truth":
            last_truth = msg
            if states and abs(states[-1].t - msg.t) < 1e-9:
                st = states[-1]
                true_nom = NominalState(msg.t, msg.p_O, msg.v_O, msg.q_OB, msg.b_a, msg.b_g)
                x = NominalState(st.t, st.p_O, st.v_O, st.q_OB, st.b_a, st.b_g)
                log.add("truth", msg.t, p_O=msg.p_O, v_O=msg.v_O, q_OB=msg.q_OB, omega_IB_B=msg.omega_IB_B, b_a=msg.b_a,
                        b_g=msg.b_g, mass_kg=msg.mass_kg, standoff_m=msg.standoff_m, speed_mps=msg.speed_mps)
                log.add("err", msg.t, **error_fields(x, st.P, true_nom))
        elif k == "mount" and msg.sensor == "laser" and not mount_checked:
            mount_checked = True
            d = np.abs(np.asarray(msg.T_B_sensor) - onboard.T_BS).max()
            if d > 1e-9:
                raise ConfigError(f"{path}: the recorded laser mount differs from the scenario's by {d * 1e3:.3g} mm "
                                  "(or that much rotation): set recording.laser_mount to the recorded one")
    wall = time.perf_counter() - wall0
    if nav is None:
        raise ConfigError(f"{path}: no IMU samples to replay (topics: {dict(rec.counts) or 'none'})")

    warnings = _warnings(rec, guard)
    duration = float(nav.ekf.t)
    ekf = nav.ekf
    if "thrust_scale_true" in truth_meta:
        log.set_attr("thrust_scale_true", json.loads(truth_meta["thrust_scale_true"]))
        log.set_attr("thrust_scale_est", ekf.thrust_scale.tolist())
        log.set_attr("thrust_scale_sigma", np.sqrt(np.diag(ekf.P_thrust_scale)).tolist())
    table = log.to_log()
    inputs = {"recording": str(path), "complete": rec.truncated is None, "truncated": rec.truncated,
              "messages": dict(rec.counts), "dropped": dict(guard.dropped), "imu_gaps": len(guard.gaps),
              "unknown_topics": dict(rec.unknown), "states_read": len(states),
              "states_equal_to_recorded": _n_equal(states, recorded) if recorded else None}
    if "truth" in table and "err" in table:
        from evnav.sim.summary import summarize

        summary = summarize(table, duration_s=duration, seed=cfg.seed, wall_time_s=wall, scenario=cfg.name,
                            propellant_kg=last_truth.propellant_kg, delta_v_mps=last_truth.delta_v_mps)
    else:
        summary = _nav_summary(table, duration, wall, cfg)
    summary["replay"] = inputs
    product = None
    if inspector is not None:
        product = inspector.finish()
        summary["inspection"] = product.summary
    if not write:
        return ReplayResult(summary, None, table, states, recorded, warnings)
    tmp = make_temp_dir(out_dir)
    try:
        (tmp / "config.yaml").write_text(dump_config(cfg))
        log.set_attr("config_yaml", dump_config(cfg))
        log.write(tmp / "timeseries.h5")
        if plots:
            from evnav.report.plots import make_plots

            make_plots(table, tmp)
        if product is not None:
            from evnav.report.inspection import write_product

            write_product(product, tmp / "inspection", plots=plots)
        if report and "truth" in table and "err" in table:
            from evnav.sim.run import write_report

            write_report(tmp, table, summary, cfg, product)
        (tmp / "summary.json").write_text(json.dumps(nan_to_null(summary), indent=2, allow_nan=False) + "\n")
        publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ReplayResult(summary, out_dir, table, states, recorded, warnings)


def _n_equal(a: list[NavState], b: list[NavState]) -> int:
    """How many states are the same bit for bit (in order)."""
    return sum(same_state(x, y) for x, y in zip(a, b))


def same_state(x: NavState, y: NavState) -> bool:
    return (x.t == y.t and x.status == y.status
            and all(np.array_equal(getattr(x, k), getattr(y, k)) for k in ("p_O", "v_O", "q_OB", "b_a", "b_g",
                                                                           "omega_OB_B", "P")))


def _warnings(rec: Recording, guard: InputGuard) -> list[str]:
    out = []
    if rec.truncated is not None:
        out.append(f"{rec.path}: {rec.truncated}; replayed what is complete")
    if rec.early_profiles:
        out.append(f"dropped {rec.early_profiles} laser profiles before the first IMU sample (no clock yet)")
    out += guard.lines()
    if rec.unknown:
        listed = ", ".join(f"{t} ({n})" for t, n in sorted(rec.unknown.items()))
        out.append(f"topics not replayed: {listed}")
    return out


def _nav_summary(log: dict, duration: float, wall: float, cfg: ScenarioConfig) -> dict:
    """Without truth: the estimate at the end, its 1σ, the fixes and the time in each status."""
    from evnav.nav.navigator import NO_DATA

    nav = log["nav"]
    fix = log["fix"] if "fix" in log else None
    status = np.asarray(nav["status"])
    dt = float(np.median(np.diff(nav["t"]))) if nav["t"].size > 1 else 0.0
    acc = np.asarray(fix["accepted"], bool) if fix is not None else np.zeros(0, bool)
    with_data = np.asarray(fix["reason"]) != NO_DATA if fix is not None else np.zeros(0, bool)
    sig = np.sqrt(nav["P_diag"][-1])
    return {
        "scenario": cfg.name, "duration_s": duration, "seed": cfg.seed, "wall_time_s": wall,
        "realtime_factor": duration / wall if wall > 0 else float("inf"),
        "nav": {"fixes_accepted": int(acc.sum()), "fixes_rejected": int(np.sum(~acc & with_data)),
                "fixes_without_data": int(np.sum(~with_data)),
                "time_in_state_s": {s: float(np.sum(status == s) * dt) for s in ("tracking", "degraded", "lost")},
                "p_O_final_m": nav["p_O"][-1].tolist(), "sigma_pos_final_m": sig[0:3].tolist(),
                "sigma_att_final_deg": np.degrees(sig[6:9]).tolist(), "status_final": str(status[-1])},
    }
