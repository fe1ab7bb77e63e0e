"""Fix latency (evnav.nav.navigator): a fix that lands match_latency_s after its scan's reference time,
fused by re-propagation. Truth: the same inputs through a navigator with an instant matcher."""

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from evnav import frames
from evnav.control.thrusters import mini_aercam
from evnav.geometry.shape import ShapeModel
from evnav.messages import ImuSample, PoseFix, ThrusterCommand
from evnav.nav.eskf import TEXTBOOK, ErrorStateEKF, ProcessNoise
from evnav.nav.navigator import Navigator
from evnav.nav.strapdown import NominalState, omega_IO_O
from evnav.nav.thrust_model import ThrustModel
from evnav.sensors.laser import LaserRig, simulate_profiles
from evnav.sim.build import sensor_mount
from test_matching import _box

N_ORBIT = 1.13e-3  # [rad/s]
DT = 0.01
V_O = np.array([0.03, 0.0, -0.02])  # along x and toward the plate: the standoff changes 4 mm in 0.2 s
C_OB = frames.exp_so3(np.array([np.pi, 0.0, 0.0]))  # z_B looks down at the plate, x_B along the track


@pytest.fixture(scope="module")
def world():
    """A plate (top at z = 0) with bars across and along the track: every direction is constrained."""
    m = trimesh.util.concatenate([_box((2.0, 1.2, 0.2), (0.4, 0, -0.1)), _box((0.02, 0.8, 0.03), (0.035, 0, 0.015)),
                                  _box((0.02, 0.8, 0.03), (0.065, 0, 0.015)), _box((1.5, 0.02, 0.03), (0.4, 0.03, 0.015))])
    rig = LaserRig.paper()
    return ShapeModel(m.vertices, m.faces), rig, sensor_mount(rig)


def _truth(t):
    return np.array([0.0, 0.0, 0.6]) + V_O * t


class _Naive(Navigator):
    """The naive alternative: a late fix applied as if it had been taken when it lands."""

    def _insert_fix(self, fix, bypass, reset_with=None):
        rep = self.ekf.update_pose(replace(fix, t=self.ekf.t))
        self._record_pose()
        return rep


def _navigator(world, latency, offset=(0.004, -0.003, 0.005), cls=Navigator, sig_p=0.01, sig_th_deg=0.3, sig_v=1e-3,
               **ekf_kw):
    model, rig, T_BS = world
    lay = mini_aercam().layout
    noise = ProcessNoise(sigma_g=1e-5, sigma_a=5e-4, sigma_bg=1e-7, sigma_ba=1e-5, thrust_frac_sigma=0.03)
    P0 = np.diag([sig_p**2] * 3 + [sig_v**2] * 3 + [np.radians(sig_th_deg) ** 2] * 3 + [1e-4**2] * 3 + [1e-6**2] * 3)
    x0 = NominalState.from_arrays(0.0, _truth(0.0) + np.asarray(offset), V_O, frames.dcm_to_quat(C_OB))
    # the textbook filter and the matcher's own defaults, on the plate these tests were derived on
    kw = {**TEXTBOOK, "floor_pos_m": 1e-3, "floor_att_rad": 1e-3, **ekf_kw}
    ekf = ErrorStateEKF(x0, P0, N_ORBIT, noise, prediction="thrust", cov_every=10, **kw)
    return cls(ekf, model, np.eye(4), T_BS, ThrustModel(lay.dirs_B, lay.thrust_N, 4.5, lay.isp_s),
                     match_kwargs={"sigma_m": 5e-4, "view_origin_B": T_BS[:3, 3], "min_eig": 1e-3,
                                   "min_cos_incidence": 0.1}, match_latency_s=latency, assembly_errors=False,
                     max_scan_points=3000, acquire_kwargs={"pin_sigma_m": None})


def _inputs(world, t_end, seed=3):
    """(kind, time, message) in the order the closed loop hands them over: a command at the start of
    each 0.1 s period, an IMU sample every step, the profiles once predicted past."""
    model, rig, T_BS = world
    rng = np.random.default_rng(seed)
    w_B = C_OB.T @ omega_IO_O(N_ORBIT)  # holds the attitude in O
    t_p = np.arange(0.0, t_end, 1.0 / 30.0)
    T_TS = [frames.transform(C_OB, _truth(t)) @ T_BS for t in t_p]
    profiles = simulate_profiles(rig, T_TS, model, 0.05, rng, t_p)
    out, k_p = [], 0
    for k in range(int(round(t_end / DT))):
        if k % 10 == 0:
            out.append(("cmd", ThrusterCommand(t=k * DT, period_s=0.1, on_time_s=rng.uniform(0, 0.004, 12))))
        t = (k + 1) * DT
        out.append(("imu", ImuSample(t=t, dt=DT, omega_IB_B=w_B + 1e-6 * rng.standard_normal(3),
                                     f_B=2e-4 * rng.standard_normal(3))))
        while k_p < len(profiles) and profiles[k_p].t <= t + 1e-12:
            out.append(("prof", profiles[k_p]))
            k_p += 1
    return out


def _feed(nav, item):
    kind, msg = item
    if kind == "cmd":
        nav.on_command(msg)
        return None
    return nav.on_imu(msg) if kind == "imu" else nav.on_profile(msg)


def _state(nav):
    x = nav.ekf.x
    return np.concatenate([x.p_O, x.v_O, x.q_OB, x.b_a, x.b_g]), nav.ekf.P.copy()


@pytest.mark.parametrize("latency", [0.2, 0.37])
def test_delayed_fix_equals_instant_fix(world, latency):
    inputs = _inputs(world, 2.6)
    instant, late, naive = _navigator(world, 0.0), _navigator(world, latency), _navigator(world, latency, cls=_Naive)
    fixes = []
    update = instant.ekf.update_pose
    instant.ekf.update_pose = lambda f, **kw: (fixes.append(f), update(f, **kw))[1]
    reports = []
    for item in inputs:
        for nav in (instant, naive):
            _feed(nav, item)
        rep = _feed(late, item)
        if rep is not None:
            reports.append((late.ekf.t, rep))
    assert [r.accepted for _, r in reports] == [True, True]  # windows closing at 1.0 s and 2.0 s
    for (t_apply, rep), fix in zip(reports, fixes):
        assert rep.t == pytest.approx(fix.t)
        assert rep.extra["lag_s"] == pytest.approx(t_apply - fix.t) and latency - 1e-9 <= rep.extra["lag_s"] < latency + DT
        np.testing.assert_allclose(rep.extra["info"], fix.info)
    # after the second fix (whose scan the late navigator assembled on the re-propagated trajectory)
    (xa, Pa), (xb, Pb) = _state(instant), _state(late)
    np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Pb, Pa, rtol=1e-9, atol=1e-15)
    # the stale fix applied as if taken when it lands is off by about v L in standoff
    err = naive.ekf.x.p_O - instant.ekf.x.p_O
    assert abs(err[2]) > 0.5 * abs(V_O[2]) * latency


def test_status_and_state_follow_the_fix(world):
    """Until the fix lands the navigator has none (degraded); from then on what the controller reads
    has it in (tracking, standoff sigma down to millimetres)."""
    nav = _navigator(world, 0.2)
    seen = []
    for item in _inputs(world, 1.5):
        rep = _feed(nav, item)
        st = nav.state()
        seen.append((nav.ekf.t, st.status, np.sqrt(st.P[2, 2]), rep))
    landed = [(t, r) for t, _, _, r in seen if r is not None]
    assert len(landed) == 1 and landed[0][1].accepted and landed[0][0] == pytest.approx(1.2)
    before = [(s, sd) for t, s, sd, _ in seen if 1.0 < t < 1.2 - 1e-6]
    after = [(s, sd) for t, s, sd, _ in seen if t > 1.2 - 1e-6]
    assert {s for s, _ in before} == {"degraded"} and min(sd for _, sd in before) > 0.005
    assert {s for s, _ in after} == {"tracking"} and max(sd for _, sd in after) < 0.003


def test_external_fix_between_samples_equals_a_split_sample(world):
    """A fix handed in for a past time inside an IMU interval: the same as a navigator whose sample
    was split at that time and which got the fix then."""
    inputs = _inputs(world, 1.4)
    nav, ref = _navigator(world, 50.0), _navigator(world, 50.0)
    t_fix = 1.1234
    fix = None
    for kind, msg in inputs:
        _feed(nav, (kind, msg))
        if kind == "imu" and msg.t - msg.dt < t_fix < msg.t:
            t0 = msg.t - msg.dt
            ref.on_imu(replace(msg, t=t_fix, dt=t_fix - t0))
            x = ref.ekf.x
            fix = replace(_fix_from(x), t=t_fix)
            ref.apply_fix(fix)
            ref.on_imu(replace(msg, dt=msg.t - t_fix))
        else:
            _feed(ref, (kind, msg))
    rep = nav.apply_fix(fix)
    assert rep.accepted and rep.extra["lag_s"] == pytest.approx(1.4 - t_fix)
    (xa, Pa), (xb, Pb) = _state(ref), _state(nav)
    np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Pb, Pa, rtol=1e-9, atol=1e-15)


def _fix_from(x):
    """A pose fix 3 mm above the estimate with standoff and tilt information."""
    info = np.zeros((6, 6))
    info[2, 2], info[3, 3], info[4, 4] = 1e6, 1e4, 1e4
    return PoseFix(t=x.t, p_O=x.p_O + np.array([0.0, 0.0, 0.003]), q_OB=x.q_OB, info=info, n_points=500,
                   rms_m=3e-4, converged=True, observed=3)


def test_bad_fix_times_raise(world):
    nav = _navigator(world, 0.2)
    for item in _inputs(world, 3.5):
        _feed(nav, item)
    fix = _fix_from(nav.ekf.x)
    with pytest.raises(ValueError, match="ahead of the navigation time") as e:
        nav.apply_fix(replace(fix, t=nav.ekf.t + 0.05))
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="older than the") as e:
        nav.apply_fix(replace(fix, t=nav.ekf.t - nav.buffer_s - 1.0))
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="match_latency_s"):
        _navigator(world, -0.1)
    assert nav.apply_fix(replace(fix, t=nav.ekf.t - 0.5)).accepted  # inside the buffer: fine


def test_a_window_the_laser_left_unfinished_is_dropped(world):
    """Profiles stop at 1.5 s and come back at 4.5 s (a dropout): the window opened at 1.0 s is not
    closed by the first profile after the gap, which would put its profiles, 3 s old and placed with
    the oldest pose the history holds, at 4.5 s's reference time. The next fix is the window of
    4.5-5.5 s's."""
    nav = _navigator(world, 0.0)
    fixes = []
    for kind, msg in _inputs(world, 5.6):
        if kind == "prof" and 1.5 <= msg.t < 4.5:
            continue
        rep = _feed(nav, (kind, msg))
        if rep is not None:
            fixes.append(rep)
    assert [round(r.t, 6) for r in fixes] == [1.0, 5.5]  # before: [1.0, 4.5, 5.5]


def _truth_fix(t, shift=(0.0, 0.0, 0.0)):
    """An acquired fix of the true pose (moved by ``shift`` [m]) at ``t``, seeing x, y and z."""
    info = np.diag([1e6, 1e6, 1e6, 0.0, 0.0, 0.0])
    return PoseFix(t=t, p_O=_truth(t) + np.asarray(shift), q_OB=frames.dcm_to_quat(C_OB), info=info, n_points=500,
                   rms_m=3e-4, converged=True, observed=3)


def _lost_run(world, fixes, lost=True):
    """A navigator 36 mm off along the plate with a 2 mm prior and its velocity known to 0.1 mm/s (the
    error is in position alone; lost if ``lost``), flown on IMU samples and commands only, with
    ``fixes`` {t: shift} handed in as acquired fixes; their reports."""
    nav = _navigator(world, 0.0, offset=(0.03, -0.02, 0.0), sig_p=0.002, sig_v=1e-4)
    if lost:
        nav.mark_lost()
    out = []
    for kind, msg in _inputs(world, max(fixes) + 0.05):
        if kind == "prof":
            continue
        _feed(nav, (kind, msg))
        for t, shift in fixes.items():
            if kind == "imu" and abs(msg.t - t) < 1e-9:
                out.append(nav.apply_fix(_truth_fix(t, shift), bypass_guard=True))
    return nav, out


def test_a_lost_navigator_whose_acquisitions_are_gated_resets_and_recovers(world):
    """The filter is 36 mm off with a 2 mm prior, and lost: each acquisition sees the truth and is gated.
    The first is kept as evidence; the second agrees with it, so the covariance is widened by the error
    they show and the fix is fused. Without the reset the navigator stays lost with every acquisition
    gated (flat-panel seed 39 with the sight-line check: lost for 906 s, 1.87 m off at the end)."""
    nav, (first, second, third) = _lost_run(world, {1.0: 0, 2.0: 0, 3.0: 0})
    assert not first.accepted and first.reason.startswith("gated") and first.nis > 100
    assert "evidence" not in first.extra  # kept by the navigator, not reported
    assert second.accepted and second.reason.startswith("accepted after a reset") and second.extra["reset_nis"] > 100
    assert third.accepted and third.reason == "accepted" and nav.status() != "lost"
    err = nav.ekf.x.p_O - _truth(nav.ekf.t)
    assert np.all(np.abs(err) < 1e-3) and np.all(np.abs(err) < 3 * np.sqrt(np.diag(nav.ekf.P)[:3]))


@pytest.mark.parametrize("case", ["tracking", "disagree", "stale"])
def test_no_reset_unless_lost_with_two_agreeing_acquisitions(world, case):
    """Not lost; or lost with the second acquisition 20 mm off the first (one of them is wrong); or with
    the first more than three windows before: the second stays gated."""
    fixes = {"tracking": {1.0: 0, 2.0: 0}, "disagree": {1.0: 0, 2.0: (0.0, 0.02, 0.0)}, "stale": {1.0: 0, 4.5: 0}}
    nav, (first, second) = _lost_run(world, fixes[case], lost=case != "tracking")
    assert not first.accepted and not second.accepted and second.reason.startswith("gated")
