"""Closed-loop scenarios through the same run() the command line calls.

A closed loop amplifies the last-bit differences between CPUs (summation order in BLAS and ray
casting) into a different run, so no assertion here reads one value at one instant: each is a
statistic over a window of the run (a fraction of the time, an RMS, a time-averaged NEES, a count),
with a bound set from the spread measured over seeds and over perturbed starts. Each bound's comment
gives that spread ("seen") and a regression it catches. The spread was measured with the initial truth
moved by EVNAV_TEST_PERTURB = 0, ±1e-12, ±1e-9, ±1e-6 and ±1e-5 (tests/conftest.py) and with
OPENBLAS_CORETYPE=Sandybridge (another CPU's BLAS kernels): at 1e-12 and with the other kernels the
default mission and the Node 2 pass stay on one branch (their statistics agree to 3 digits), the
bad start takes another branch of its acquisition from ±1e-9 on (±1e-12 from 30 s on). The
regressions were made in a scratch copy: fix errors modelled at half their sigma (``fix_error_pos_mm``
1.0, ``fix_error_att_deg`` 0.15: overconfident), every fix moved 3 mm along x_O (corrupted),
acquisition switched off (``Navigator.acquire_sigma_m`` = 1e9)."""

import numpy as np
import pytest

from evnav.config import parse_config
from evnav.sim.run import resolve_scenario, run

SETTLE_S = 10.0  # statistics over t >= 10 s: after the first fixes have pulled in the initial error


def _within_3sigma(err, sigma, t, after_s=SETTLE_S):
    """Per axis, the fraction of the records after ``after_s`` whose error is inside 3 sigma."""
    keep = t >= after_s
    return np.mean(np.abs(err[keep]) <= 3.0 * sigma[keep], axis=0)


def _check_common(r, duration_s, margin, pos_inside, att_inside):
    """Limits every scenario keeps, and the covariance covering the pose error per axis for at least
    the given fractions of the time after SETTLE_S."""
    s, e = r.summary, r.log["err"]
    c = s["control"]
    assert e["t"][-1] == pytest.approx(duration_s, abs=0.11)
    assert c["propellant_kg"] > 0.0 and c["delta_v_mps"] > 0.0
    margin("standoff min [m]", c["standoff_min_m"], ">=", 0.4)
    margin("clearance min, every step [m]", c["clearance_min_m"], ">=", 0.4)
    assert c["clearance_min_m"] <= c["standoff_min_m"] + 1e-6  # every step includes the recorded ones
    margin("standoff max [m]", c["standoff_max_m"], "<=", 0.9)
    margin("speed max [m/s]", c["speed_max_mps"], "<=", 0.076)
    for err, sig, need in (("pos_err_O", "sigma_pos_O", pos_inside), ("att_err_B", "sigma_att_B", att_inside)):
        frac = _within_3sigma(e[err], e[sig], e["t"])
        for axis, (f, n) in enumerate(zip(frac, need)):
            margin(f"{err}[{axis}] fraction inside 3 sigma", f, ">=", n)
    return s


@pytest.mark.slow
def test_default_mission_short(margin):
    r = run(parse_config({"duration_s": 60, "seed": 2}), write=False)
    # Seeds 1-8 (and seed 2 perturbed) keep every axis inside 3 sigma all the time after 10 s, except
    # along the track (z_O) and in pitch (y_B), seen only at feature crossings: an acquisition at a
    # crossing can keep a wrong along-track prior for a while (docs/navigation.md, sec. 6). Seen on
    # seed 2: z_O 0.884-1.0 and y_B 0.862-1.0 (1e-6 and 1e-5 branches), hence 0.75 there. The normal
    # direction x_O, seen by every fix, is the sensitive one: half-sigma fix errors give 0.669,
    # 3 mm corrupted fixes 0.639.
    s = _check_common(r, 60, margin, pos_inside=(0.95, 0.95, 0.75), att_inside=(0.95, 0.75, 0.95))
    nav = s["nav"]
    # time-averaged NEES over 30-60 s: seen 9.4-19.3 on seeds 1-8, 19.3-24.2 on seed 2 perturbed
    # (quarter-sigma fix errors: 39.3)
    margin("NEES mean over 30-60 s", nav["nees_mean"], "<", 30.0)
    margin("fixes accepted", nav["fixes_accepted"], ">=", 50)  # seen 56-59 of 59 windows
    # crossings are checked and some directions removed: seen dropped 3-40 of verified 15-50
    assert 0 < nav["fix_directions_dropped"] < nav["fix_directions_verified"]
    # the normal direction is observed by every fix: millimetres there, whatever the lateral error
    # (seen 0.35-3.06 mm on seeds 1-8 and seed 2 perturbed; 3 mm corrupted fixes: 5.69 mm)
    e = r.log["err"]
    margin("normal (x_O) error RMS after 10 s [m]", np.sqrt(np.mean(e["pos_err_O"][e["t"] > SETTLE_S, 0] ** 2)), "<",
           0.005)
    assert set(r.log["nav"]["status"]) <= {"tracking", "degraded", "lost"}


@pytest.mark.slow
def test_cross_hair_rig_observes_the_pitch(margin):
    """``laser.lines: 2`` (docs/sensor.md, the cross-hair rig): the second line, along the track, measures the
    pitch in every profile, which one line sees only over the scan window's travel."""
    r = run(parse_config({"duration_s": 60, "seed": 2, "laser": {"lines": 2}}), write=False)
    s = _check_common(r, 60, margin, pos_inside=(0.95, 0.95, 0.75), att_inside=(0.95, 0.75, 0.95))
    margin("NEES mean over 30-60 s", s["nav"]["nees_mean"], "<", 30.0)  # seen 8.97-13.93 on seeds 1-4
    e = r.log["err"]
    # the filter's pitch (y_B) sigma over 10-60 s: seen 0.303-0.317 deg with two lines on seeds 1-4,
    # 0.475-0.483 with one (the regression: the second line lost)
    margin("pitch sigma mean after 10 s [deg]", np.degrees(np.mean(e["sigma_att_B"][e["t"] > SETTLE_S, 1])), "<", 0.40)


@pytest.mark.slow
def test_iss_node2_pass_short(margin):
    cfg = parse_config({"duration_s": 40, "seed": 1,
                        "target": {"file": "src/evnav/data/iss/node2_harmony.stl", "units": "mm", "scale": 100}})
    r = run(cfg, write=False)
    # Node 2's skin gives along-track fixes from features that can be matched a few cm off while the
    # along-track prior is that wide. Seen on seeds 1-3 and seed 1 perturbed up to 1e-6: every axis
    # inside 3 sigma all the time after 10 s; half-sigma fix errors: x_O 0.439 inside.
    s = _check_common(r, 40, margin, pos_inside=(0.90,) * 3, att_inside=(0.90,) * 3)
    # NEES over 20-40 s: seen 10.3-13.1 (half-sigma fix errors 20.5, quarter-sigma 40.7)
    margin("NEES mean over 20-40 s", s["nav"]["nees_mean"], "<", 30.0)
    margin("fixes accepted", s["nav"]["fixes_accepted"], ">=", 25)  # seen 35-39 of 39 windows


def test_summary_counts_failed_matches_as_rejected_and_empty_windows_as_no_data():
    from evnav.sim.summary import summarize

    n = 20
    t = np.arange(n) * 0.1
    z3 = np.zeros((n, 3))
    log = {
        "err": {"t": t, "pos_err_O": z3, "att_err_B": z3, "vel_err_O": z3, "nees": np.full(n, 15.0),
                "b_a_err": z3, "sigma_b_a": z3 + 1, "b_g_err": z3, "sigma_b_g": z3 + 1, "sigma_pos_O": z3 + 1,
                "sigma_att_B": z3 + 1},
        "truth": {"standoff_m": np.full(n, 0.6), "speed_mps": np.full(n, 0.03)},
        "nav": {"status": np.array(["tracking"] * n)},
        "fix": {"t": np.array([1.0, 2.0, 3.0, 4.0]), "accepted": np.array([True, False, False, False]),
                "dof": np.array([3, 0, 2, 0]), "nis": np.array([2.0, np.nan, 90.0, np.nan]),
                "reason": np.array(["accepted", "match: too few inliers", "gated: NIS 90", "too few points"])},
    }
    s = summarize(log, duration_s=2.0, seed=1, wall_time_s=1.0, propellant_kg=0.0, delta_v_mps=0.0)
    assert (s["nav"]["fixes_accepted"], s["nav"]["fixes_rejected"], s["nav"]["fixes_without_data"]) == (1, 2, 1)


@pytest.mark.slow
def test_bad_start_is_reacquired(margin):
    """15 cm and 5 deg of initial error: outside the tracking matcher's basin, so the first scans are
    acquired from guesses spanning the prior. Over 10-30 s the navigator is never lost, its error is a
    few cm and its covariance has not collapsed onto a wrong hypothesis. Which crossings it resolves
    when differs from run to run (the acquisition is a choice among guesses; the same seed takes
    another branch when its start moves by 1e-9 m), so the bounds cover the spread seen over seeds
    1-16 and seed 1 perturbed by ±1e-12, ±1e-9 and ±1e-6 (later feature crossings take the rest:
    1.1-4.0 mm at 600 s on 15 of 16 seeds, docs/navigation.md, sec. 6)."""
    r = run(resolve_scenario("bad-start", {"duration_s": 30, "seed": 1}), write=False)
    s, e = r.summary, r.log["err"]
    c = s["control"]
    margin("standoff min [m]", c["standoff_min_m"], ">=", 0.4)  # seen 0.451-0.478
    margin("standoff max [m]", c["standoff_max_m"], "<=", 0.9)  # seen 0.478-0.510
    assert np.linalg.norm(e["pos_err_O"][0]) > 0.14  # the start really is 15 cm off
    # The keep-out monitor: 3 sigma along the normal is 0.26 m at the start (87 mm per axis) while the
    # pass starts 0.47 m off the rail row, so an event starts at once: the path's clock stops, the
    # reference backs off along the normal and holds until the acquisition has shrunk sigma, then the
    # path resumes. Seen on seeds 1-4 (and seed 1 moved by 1e-12): one event, ending at 2.2-5.4 s,
    # backed off 21-53 mm, none after 10 s; clearance 0.466-0.471 m.
    ev, ko = r.log["keepout_events"], r.log["keepout"]
    assert ev["t"][0] == 0.0 and c["keepout_events"] == len(ev["t"])
    margin("first keep-out event's end [s]", ev["t_end_s"][0], "<", 10.0)  # resumed (NaN: never)
    margin("first event's back-off [m]", ev["offset_max_m"][0], ">", 0.005)
    margin("clearance min, every step [m]", c["clearance_min_m"], ">=", 0.4)
    margin("share of 10-30 s in a keep-out event", np.mean(ko["active"][ko["t"] >= SETTLE_S]), "<=", 0.1)
    keep = e["t"] >= SETTLE_S
    # seen 10.7-57.2 mm; without acquisition 145 mm
    margin("position error RMS over 10-30 s [m]", np.sqrt(np.mean(np.sum(e["pos_err_O"][keep] ** 2, axis=1))), "<",
           0.09)
    status = np.asarray(r.log["nav"]["status"])[keep]
    margin("time lost over 10-30 s [share]", np.mean(status == "lost"), "<=", 0.0)  # seen 0; without acquisition 0.05
    margin("fixes accepted", s["nav"]["fixes_accepted"], ">=", 20)  # seen 25-29 of 29; without acquisition 15
    # time-averaged NEES over 10-30 s: seen 8.5-57.2 (seed 5, which diverges later, is the 57.2); with
    # fixes fused as exact (no fix-error states, no floors) 1061
    margin("NEES mean over 10-30 s", np.mean(e["nees"][keep]), "<", 80.0)


def test_the_perturbation_switch_moves_the_start(initial_perturbation):
    """EVNAV_TEST_PERTURB moves the initial truth by exactly that much; unset, the truth starts on the
    reference path (sim/build.py), as the closed-loop tests above rely on."""
    from evnav.sim import build as build_module

    cfg = parse_config({"duration_s": 1, "seed": 1})
    setup = build_module.build(cfg)
    p_T, v_T, _ = setup.path.reference(0.0)
    C_OT = setup.T_OT[:3, :3]
    np.testing.assert_allclose(setup.truth0.p_O - (C_OT @ p_T + setup.T_OT[:3, 3]), initial_perturbation, rtol=0,
                               atol=1e-14)
    np.testing.assert_allclose(setup.truth0.v_O - C_OT @ v_T, initial_perturbation, rtol=0, atol=1e-15)


@pytest.mark.slow
def test_iss_node2_300s_keeps_clear(margin):
    """A 300 s pass over ISS Node 2: the true distance to the as-built surface, every step, stays
    above the keep-out (seen 0.434 and 0.433 m on seeds 1 and 2, seed 1 moved by 1e-12 the same,
    where the pass crosses the module's end ring at 120-135 s; the monitor's 3-sigma distance stays
    0.427 m or more, so it never acts)."""
    cfg = parse_config({"duration_s": 300, "seed": 1,
                        "target": {"file": "src/evnav/data/iss/node2_harmony.stl", "units": "mm", "scale": 100}})
    c = run(cfg, write=False).summary["control"]
    margin("clearance min, every step [m]", c["clearance_min_m"], ">=", 0.4)
    margin("standoff max [m]", c["standoff_max_m"], "<=", 0.9)


@pytest.mark.slow
def test_a_pass_commanded_too_low_is_lifted_and_flown_clear(margin):
    """The default pass at a 0.5 m standoff from the smoothed skin would fly 0.365-0.396 m from the
    rail row beside it (seed 1, without the clearance rule). The planner lifts it to keep
    control.keepout_m + guidance.nav_margin_m (0.43 m) from every face, so the true distance stays
    above the keep-out every step; the monitor still sees the start's 3-sigma inside the keep-out and
    backs off once. Seen (60 s): seed 1 clearance 0.4279 m, one event; seed 2 0.4321 m, one event."""
    r = run(parse_config({"duration_s": 60, "seed": 1, "guidance": {"standoff_m": 0.5}}), write=False)
    c = r.summary["control"]
    margin("true clearance, every step [m]", c["clearance_min_m"], ">=", 0.4)
    margin("keep-out events", c["keepout_events"], "<=", 3)


@pytest.mark.slow
def test_bad_start_seed5_keeps_its_along_track_velocity(margin):
    """Issue 13: `bad-start` seed 5 diverged (428 mm at 600 s). Wrong acquisitions at t = 3-4 s (their
    search conditioned on a feature the surface fit caught from the wrong start) made the filter sure
    of a wrong along-track place; the right fix at t = 14 s then stepped the along-track velocity by
    -2.8 mm/s and the along-track error left 3 sigma from t ≈ 25 s (docs/navigation.md, sec. 4).
    Over 10-40 s, with both conditionings searched: seen z_O inside 3 sigma 1.0, along-track RMS
    17.2 mm, never lost (with the surface part only, an intermediate step: 1.0 and 17.47 mm at 0 and
    ±1e-12); before (76c289f) 0.495 inside and 42.75 mm RMS at 0 and ±1e-12."""
    r = run(resolve_scenario("bad-start", {"duration_s": 40, "seed": 5}), write=False)
    e = r.log["err"]
    keep = e["t"] >= SETTLE_S
    inside = np.mean(np.abs(e["pos_err_O"][keep]) <= 3.0 * e["sigma_pos_O"][keep], axis=0)
    margin("z_O fraction inside 3 sigma over 10-40 s", inside[2], ">=", 0.9)
    # Two branches, set by the first acquisition (t = 1 s, the prior 87 mm and 2.9 deg per axis): its best fits
    # 89-94 % of the points within 3 mm (90 % needed) as its inputs move by 1e-9 m (docs/results.md sec. 15.18).
    # Without that pick the along-track error stays ~80 mm at a sigma of 87 mm until the feature at t = 19 s.
    # On 04e27e9 over 13 starts (0, +-1e-12 ... +-1e-5): 38.6-44.7 mm on 8 (0 and +-1e-12 among them on a
    # 2-core AVX-512 Xeon), 7.6-27.6 mm on 5; 17.2 mm where first measured. The divergence this test guards
    # against (428 mm, 285 s lost) fails the 3-sigma and lost checks whichever branch the first acquisition takes.
    margin("along-track (z_O) error RMS over 10-40 s [m]", np.sqrt(np.mean(e["pos_err_O"][keep, 2] ** 2)), "<",
           0.06)
    margin("time lost over 10-40 s [share]", np.mean(np.asarray(r.log["nav"]["status"])[keep] == "lost"), "<=", 0.0)


@pytest.mark.slow
def test_bad_start_pitch_sigma_not_taken_by_an_acquisition_pin(margin):
    """Issue 13: `bad-start` seeds 23 and 38 left their pitch 3 sigma at t = 15-18 s (104.9 and 19.0 s
    beyond it at 120 s on 5f0019a). The acquired fixes of t = 14-15 s carried an assembly sensitivity
    computed with the acquisition's pins in their information (15 mm directions the points do not pull
    along): Lambda^+ amplified the scan's assembly error along them to 10-96 mm of predicted fix shift,
    which the innovation (1-3 mm) contradicted, and the filter read it as a measurement of pitch (sigma
    2.2 -> 1.2 deg, 1.9 -> 0.9 deg, the error 2.6-3.3 deg unchanged). The sensitivity now comes from the
    pick's own match (docs/navigation.md, sec. 4). Seen over 0-20 s: max |pitch error| / sigma 1.70
    (23) and 1.75 (38), at +1e-12 1.70 and 1.69; before (5f0019a) 3.54 and 3.04, seed 23 at -1e-12 3.47."""
    for seed in (23, 38):
        e = run(resolve_scenario("bad-start", {"duration_s": 20, "seed": seed}), write=False).log["err"]
        ratio = np.abs(e["att_err_B"][:, 1]) / e["sigma_att_B"][:, 1]
        margin(f"seed {seed}: max pitch error / sigma over 0-20 s", float(ratio.max()), "<", 2.5)


@pytest.mark.slow
def test_laser_dropout_seed31_along_track(margin):
    """Issue 13: a `laser-dropout` seed outside 1-20 (31; the dropout is at 270 s, so 120 s is the
    default mission) took a wrong along-track acquisition at t = 71 s (its search conditioned on a
    feature the surface fit caught) and on 76c289f ended 61.9 mm off at 120 s, 48.9 s beyond 3 sigma,
    along-track RMS over 30-120 s 44.5 mm. With both conditionings searched (docs/navigation.md,
    sec. 4): seen 0 s beyond 3 sigma, 18.0 mm RMS (one start; not yet measured perturbed). Issue 13's
    rule: never beyond 3 sigma for more than 10 s."""
    r = run(resolve_scenario("laser-dropout", {"duration_s": 120, "seed": 31}), write=False)
    margin("longest stretch beyond 3 sigma [s]", r.summary["nav"]["beyond_3sigma_max_s"], "<=", 10.0)
    margin("along-track (z_O) error RMS over 30-120 s [m]",
           np.sqrt(np.mean(r.log["err"]["pos_err_O"][r.log["err"]["t"] >= 30.0, 2] ** 2)), "<", 0.03)


@pytest.mark.slow
def test_laser_dropout_the_first_fix_after_the_gap_keeps_the_pitch_sigma(margin):
    """Issue 13 (results.md sec. 11.3): the scan window open when the laser went quiet was closed by
    the first profile after the gap, its profiles put at the new reference time (60 s old, placed with
    the oldest pose in the history), and its assembly sensitivity (tau = -60 s) took 60 % off the pitch
    sigma without moving the pitch; on 100 seeds of `laser-dropout` pitch was beyond 3 sigma 8.8 % of
    the time. Now the unfinished window is dropped. A 60 s dropout at 40-100 s, seed 4, 130 s: pitch
    sigma 5 s after the gap over 0.5 s before it, seen 0.9993-0.9996 (the start moved by 0, +-1e-12,
    1e-9 and +-1e-6; 1.00 on seeds 1-6; 0.38-0.40 before); the largest |pitch error| / sigma after the
    gap, seen 0.90-0.94 (0.73-1.32 on seeds 1-6; 2.99 before)."""
    r = run(resolve_scenario("laser-dropout", {"duration_s": 130, "seed": 4, "laser": {"dropouts_s": [[40, 100]]}}),
            write=False)
    e = r.log["err"]
    t, err, sig = e["t"], e["att_err_B"][:, 1], e["sigma_att_B"][:, 1]
    before, after = np.interp(99.5, t, sig), np.interp(105.0, t, sig)
    margin("pitch sigma 5 s after the gap / before its end", after / before, ">=", 0.8)
    margin("max |pitch error| / sigma after the gap", float(np.max(np.abs(err[t > 100]) / sig[t > 100])), "<", 2.0)


def test_paper_scenario_flies_the_accelerometer_prediction_with_the_hg9900():
    cfg = resolve_scenario("paper")
    assert cfg.nav.prediction == "imu" and cfg.duration_s == 600
    # Honeywell HG9900 brochure N61-1638-000-000 (scenarios/paper.yaml): gyro 0.002 deg/sqrt(h) and
    # 0.0035 deg/h, accelerometer bias 25 ug; the VRW (not on the brochure) is the assumed 0.002 m/s/sqrt(h)
    imu = cfg.imu
    assert (imu.gyro_arw_deg_rthr, imu.gyro_bias_instability_deg_hr, imu.gyro_bias_init_deg_hr) == (0.002, 0.0035, 0.0035)
    assert (imu.accel_vrw_mps_rthr, imu.accel_bias_instability_ug, imu.accel_bias_init_ug) == (0.002, 25.0, 25.0)
    assert imu.accel_vrw_mps_rthr < parse_config({}).imu.accel_vrw_mps_rthr / 10  # against the default HG4930


@pytest.mark.slow
def test_paper_scenario_short(margin):
    """The paper's accelerometer-driven prediction over the first 60 s of the `paper` scenario.
    Seen on seed 1 (this 60 s run): every axis inside 3 sigma all the time after 10 s, position RMS over
    10-60 s 15.6 mm, NEES over 30-60 s 11.6, never lost; the first 60 s of the 300 s runs of seeds 1-2
    (docs/results.md sec. 6.13): 12.8-14.8 mm, NEES 9.5-11.8, inside 3 sigma throughout."""
    r = run(resolve_scenario("paper", {"duration_s": 60, "seed": 1}), write=False)
    s = _check_common(r, 60, margin, pos_inside=(0.95,) * 3, att_inside=(0.95,) * 3)
    e = r.log["err"]
    keep = e["t"] >= SETTLE_S
    # On seed 1 the filter starts 62.7 ug off in the accelerometer bias along the track (x_B), against the
    # HG9900's 25 ug (2.5 sigma), so the along-track error is 2.8 sigma at t = 14 s, after a rail has blocked
    # the camera's view of the stripe for 1 s; whether the next fixes carry the axis sets the branch. On 04e27e9
    # over 13 starts (0, +-1e-12 ... +-1e-5): 12.8-15.3 mm on the 8 that reach this check, 91.9-92.4 mm on 0 and
    # +-1e-12 on a 2-core AVX-512 Xeon (no fix carries the axis from 14 s to 32 s, 241 mm at a sigma of 113 mm);
    # 15.6 mm where first measured. At +3e-6 and +1e-5 the fraction inside 3 sigma along the track is 0.940 and
    # 0.942, below the 0.95 asked (docs/results.md sec. 15.18).
    margin("position error RMS over 10-60 s [m]", np.sqrt(np.mean(np.sum(e["pos_err_O"][keep] ** 2, axis=1))), "<",
           0.12)
    margin("NEES mean over 30-60 s", np.mean(e["nees"][e["t"] >= 30.0]), "<", 30.0)
    margin("longest stretch beyond 3 sigma [s]", s["nav"]["beyond_3sigma_max_s"], "<=", 10.0)
    # 0-2 s over the 13 starts (t = 14-16 s: the blocked window, then an acquisition that finds only the skin
    # below the rail the stripe is on)
    margin("time lost [s]", s["nav"]["time_in_state_s"]["lost"], "<=", 3.0)
