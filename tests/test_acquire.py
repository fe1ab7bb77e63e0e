"""Re-acquisition (evnav.nav.acquire): a scan matched from guesses spanning a wide prior.
Truth: the known pose of simulated scans; a repeated feature against the same scene with one copy."""

import numpy as np
import pytest
import trimesh

from evnav import frames
from evnav.geometry.shape import ShapeModel
from evnav.nav.acquire import _D, acquire, sight_offsets, standoff_guesses
from evnav.nav.matching import match_scan
from evnav.nav.scan import assemble_scan
from evnav.sensors.laser import LaserRig, simulate_profiles
from evnav.sim.build import sensor_mount
from evnav.sim.station import builtin_station

RIG = LaserRig.paper()
T_BS = sensor_mount(RIG)
KW = {"sigma_m": 5e-4, "view_origin_B": T_BS[:3, 3], "min_eig": 0.02, "min_cos_incidence": 0.0}
SIG_P, SIG_TH = 0.0866, np.radians(2.887)  # the bad-start prior per axis
COV = np.diag([SIG_P**2] * 3 + [SIG_TH**2] * 3)


def _scan(model, pose, t_end=1.0, rate=30.0, seed=0):
    """A 1 s scan along x_B, assembled with the true poses: (pts_B, T_TB at the end)."""
    ts = np.arange(t_end - 1.0, t_end + 1e-9, 1.0 / rate)[1:]
    poses = [pose(t) for t in ts]
    profs = simulate_profiles(RIG, [T @ T_BS for T in poses], model, 0.05, np.random.default_rng(seed), ts)
    T_ref = pose(t_end)
    pts, _ = assemble_scan(profs, [(T[:3, 3], frames.dcm_to_quat(T[:3, :3])) for T in poses], t_end, T_ref[:3, 3],
                           frames.dcm_to_quat(T_ref[:3, :3]), T_BS, max_points=1000)
    return pts, T_ref


def _observed_error(result, T_true):
    """Error of the pick [z units: m, rad x 0.1 m] along each direction its information constrains."""
    z = _D * np.concatenate([T_true[:3, 3] - result.T_TB[:3, 3],
                             frames.log_so3(result.T_TB[:3, :3].T @ T_true[:3, :3])])
    lam, V = np.linalg.eigh(result.info / np.outer(_D, _D))
    return V[:, lam > 1e-9 * lam.max()].T @ z


def _perturb(T, dp_B, dth_B):
    return frames.transform(T[:3, :3] @ frames.exp_so3(np.asarray(dth_B)), T[:3, 3] + T[:3, :3] @ np.asarray(dp_B))


@pytest.fixture(scope="module")
def station():
    return builtin_station()


def _station_pose(z_end):
    """0.6 m over module A, 75 mm beside the top line (the first rail row in the stripe), along z_T."""
    C = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # x_B = z_T, z_B = -x_T
    return lambda t: frames.transform(C, np.array([2.7, 0.075, z_end - 0.03 * (1.0 - t)]))


def test_recovers_a_known_offset_on_a_station_patch(station):
    """The laser line (6.35 cm behind the body centre) crosses a seam (z = 2.14-2.16 m) with a rail
    in view; the prior is off by 15 cm and 5 deg in magnitude."""
    pts, T_true = _scan(station, _station_pose(2.228))
    T0 = _perturb(T_true, [-0.06, 0.05, 0.07], np.radians([2.0, -1.5, 2.0]))
    assert not match_scan(station, pts, T0, **KW).converged  # the tracking matcher alone cannot
    acq = acquire(station, pts, T0, COV, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    assert acq.resolved >= 3  # standoff and roll from the skin, and the features' directions
    assert np.abs(_observed_error(acq.result, T_true)).max() < 1.5e-3
    # where the scan lies on the station (its centroid): across, along and above the skin, to 2 mm
    c = pts.mean(axis=0)
    foot = frames.apply(acq.result.T_TB, c[None])[0] - frames.apply(T_true, c[None])[0]
    assert np.abs(foot).max() < 2e-3, foot


def _plate(bars_x):
    """A plate (top z = 0) with 20 mm bars across the track (along y) at ``bars_x``."""
    parts = [trimesh.creation.box((2.0, 1.0, 0.1))]
    parts[0].apply_translation((0.0, 0.0, -0.05))
    for x in bars_x:
        b = trimesh.creation.box((0.02, 1.0, 0.004))
        b.apply_translation((x, 0.0, 0.002))
        parts.append(b)
    m = trimesh.util.concatenate(parts)
    return ShapeModel(m.vertices, m.faces)


def _plate_pose(t):
    C = np.column_stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # z_B down, x_B along x
    return frames.transform(C, np.array([0.03 * t - 0.01, 0.0, 0.6]))


@pytest.mark.parametrize("bars_x, unique", [((-0.055,), True), ((-0.055, 0.045), False)])
def test_a_repeated_feature_is_not_resolved(bars_x, unique):
    """The scan sees one strip across the track. With one strip in the model the along-track position
    is resolved; with two identical strips 0.1 m apart (inside the prior) it must not be: the pick
    keeps only what both solutions agree on (standoff, tilts)."""
    model = _plate(bars_x)
    pts, T_true = _scan(model, _plate_pose)
    T0 = _perturb(T_true, [0.03, 0.02, 0.05], np.radians([1.0, 1.0, 1.0]))
    acq = acquire(model, pts, T0, COV, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    # the along-track position of the scan's centroid c (what the strip fixes, pitch and x together):
    # its change for z = [dp, L dtheta] is g·z, g = [e_x, -e_xᵀ C [c]x / L]
    C, c = acq.result.T_TB[:3, :3], pts.mean(axis=0)
    g = np.concatenate([[1.0, 0.0, 0.0], -(C @ frames.skew(c))[0] / _D[3]])
    sigma = _sigma_of(acq.result.info / np.outer(_D, _D), g)
    if unique:
        assert sigma < 1e-3 and "ambiguous" not in acq.reason
        assert abs(_observed_error(acq.result, T_true)).max() < 2e-3
    else:
        assert sigma == np.inf and "ambiguous" in acq.reason and len(acq.candidates) >= 2
        # the two solutions are the two strips
        def dx(r):
            return np.concatenate([r.T_TB[:3, 3] - T_true[:3, 3], frames.log_so3(T_true[:3, :3].T @ r.T_TB[:3, :3])])

        foot = sorted(g @ (_D * dx(cand.result)) for cand in acq.candidates[:2])
        assert foot[1] - foot[0] == pytest.approx(0.1, abs=0.005)
    assert abs(_observed_error(acq.result, T_true)).max() < 2e-3


def _sigma_of(info_z, g):
    """Standard deviation of ``g·z`` from the information ``info_z`` with everything else free: infinite
    unless ``g`` lies in the directions the information constrains."""
    lam, V = np.linalg.eigh(info_z)
    keep = lam > 1e-9 * lam.max()
    Vk = V[:, keep]
    if np.linalg.norm(g - Vk @ (Vk.T @ g)) > 0.2 * np.linalg.norm(g):
        return np.inf
    return float(np.sqrt(g @ Vk @ np.diag(1.0 / lam[keep]) @ Vk.T @ g))


def test_pure_cylinder_resolves_only_the_surface():
    """On a bare cylinder the scan fixes standoff and the tilt across the axis; along the axis and
    around it nothing is claimed."""
    m = trimesh.creation.cylinder(radius=2.1, height=4.0, sections=720)
    model = ShapeModel(m.vertices, m.faces)
    C = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pts, T_true = _scan(model, lambda t: frames.transform(C, np.array([2.7, 0.0, 0.03 * t])))
    T0 = _perturb(T_true, [0.08, -0.06, 0.06], np.radians([2.0, 2.0, -2.0]))
    acq = acquire(model, pts, T0, COV, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    info_z = acq.result.info / np.outer(_D, _D)
    axis = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # along z_T
    # about the axis, at the pick (the search spans the prior around the axis, so the pick may sit
    # centimetres round it from the truth: nothing there tells them apart)
    T = acq.result.T_TB
    turn = np.concatenate([np.cross([0.0, 0.0, 1.0], T[:3, 3]), _D[3:] * (T[:3, :3].T @ [0.0, 0.0, 1.0])])
    for v in (axis, turn / np.linalg.norm(turn)):
        assert v @ info_z @ v < 1e-6 * np.trace(info_z)
    assert abs(_observed_error(acq.result, T_true)).max() < 1e-3


def test_standoff_guesses_and_sight_offsets():
    d = np.concatenate([np.full(700, 0.031), np.full(300, 0.156), [np.inf] * 5])
    assert standoff_guesses(d, len(d)) == pytest.approx([0.031, 0.156])
    assert standoff_guesses(d, len(d), min_share=0.5) == pytest.approx([0.031])
    model = _plate(())
    T = _plate_pose(1.0)
    off = sight_offsets(model, np.array([[0.0, 0.0, 0.55], [0.1, 0.0, 0.6]]), [T], T_BS[:3, 3])
    # the first point is 5 cm short of the plate along its line of sight from the sensor
    ray = np.array([0.0, 0.0, 0.55]) - T_BS[:3, 3]
    assert off[0, 0] == pytest.approx(0.05 * np.linalg.norm(ray) / ray[2], rel=1e-5)
    assert off[0, 1] == pytest.approx(0.0, abs=1e-6)


def test_bad_input():
    model = _plate(())
    with pytest.raises(ValueError, match="pts_B"):
        acquire(model, np.zeros((5, 2)), np.eye(4), COV)
    with pytest.raises(ValueError, match="cov_T"):
        acquire(model, np.zeros((5, 3)), np.eye(4), -COV)
    with pytest.raises(ValueError, match="step_m"):
        acquire(model, np.zeros((5, 3)), np.eye(4), COV, step_m=0.0)


def _plate_with(bars, across_m=1.0):
    """A plate (top z = 0, 2 m along x, ``across_m`` along y) with bars across the track: ``bars`` of (x [m],
    width [m], height [m]) on the plate, or (x, width, height, bottom [m]) standing off it with nothing
    beneath (a rail, posts left out)."""
    parts = [trimesh.creation.box((2.0, across_m, 0.1))]
    parts[0].apply_translation((0.0, 0.0, -0.05))
    for x, w, h, *z0 in bars:
        b = trimesh.creation.box((w, 1.0, h))
        b.apply_translation((x, 0.0, (z0[0] if z0 else 0.0) + 0.5 * h))
        parts.append(b)
    m = trimesh.util.concatenate(parts)
    return ShapeModel(m.vertices, m.faces)


def test_a_feature_caught_from_a_wrong_start_does_not_narrow_the_search():
    """The scan sees a 4 mm bar; 80 mm further along the model has a 2 mm bar of the same width, and
    the prior starts over it. The surface fit from there catches the low bar and observes the
    along-track position; conditioning the search on that left a grid of a millimetre around the
    wrong bar (bad-start seed 5: 45 mm off along the track at 6 mm sigma, docs/navigation.md, sec. 4).
    The search must span the prior along the surface and find the bar the scan saw (the low bar
    fits 2 mm worse on the bar's points: no rival)."""
    model = _plate_with([(-0.055, 0.02, 0.004), (0.025, 0.02, 0.002)])
    pts, T_true = _scan(model, _plate_pose)
    T0 = _perturb(T_true, [0.08, 0.01, 0.0], np.radians([0.5, -0.5, 0.5]))
    acq = acquire(model, pts, T0, COV, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    C, c = acq.result.T_TB[:3, :3], pts.mean(axis=0)
    g = np.concatenate([[1.0, 0.0, 0.0], -(C @ frames.skew(c))[0] / _D[3]])  # the centroid along x
    assert _sigma_of(acq.result.info / np.outer(_D, _D), g) < 1e-3  # the along-track position is claimed
    foot = frames.apply(acq.result.T_TB, c[None])[0] - frames.apply(T_true, c[None])[0]
    assert abs(foot[0]) < 2e-3, foot  # and it is the true bar's, not the low bar's 80 mm away
    assert np.abs(_observed_error(acq.result, T_true)).max() < 2e-3


def test_points_the_prior_puts_under_a_rail_still_give_a_standoff_guess():
    """The scan sees the bare plate; the prior, 70 mm along the track from it (its standoff known to
    3 mm), puts the stripe under a rail 0.125 m up, so every line of sight at the prior ends on the rail
    125 mm before its point (survey-patch's strip ends, docs/survey.md sec. 12). The standoff guesses
    come from the surfaces behind the rail: the plate is found where the scan saw it."""
    model = _plate_with([(0.01, 0.04, 0.025, 0.1)])  # a rail's top 0.125 m up
    pts, T_true = _scan(model, _plate_pose)
    T0 = T_true.copy()
    T0[0, 3] += 0.07
    cov = np.diag([0.05**2, 0.05**2, 0.003**2] + [np.radians(1.0) ** 2] * 3)
    d0 = sight_offsets(model, pts, [T0], KW["view_origin_B"])[0]
    assert np.all(np.abs(d0 + 0.125) < 2e-3)  # the rail's top, 125 mm before every point
    acq = acquire(model, pts, T0, cov, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    assert acq.resolved >= 2  # standoff and the tilt across the track, from the plate
    assert np.abs(_observed_error(acq.result, T_true)).max() < 1e-3


def test_points_on_a_rail_the_prior_has_moved_away_are_found_on_it():
    """The scan sees a rail's top, 0.125 m above the plate; the prior, 70 mm along the track (its standoff
    known to 3 mm), has no rail under the stripe, so every line of sight ends on the plate 125 mm beyond its
    point (bad-start seeds 4, 7 and 33 at t = 14-17 s). The plate fits the tilts, the search runs at the
    prior's standoff and finds the rail; a solution slid down onto the plate (the standoff 125 mm off) is
    not a pick."""
    model = _plate_with([(-0.06, 0.1, 0.025, 0.1)])
    pts, T_true = _scan(model, _plate_pose)
    T0 = T_true.copy()
    T0[0, 3] += 0.07
    cov = np.diag([0.05**2, 0.05**2, 0.003**2] + [np.radians(1.0) ** 2] * 3)
    d0 = sight_offsets(model, pts, [T0], KW["view_origin_B"])[0]
    assert np.all(np.abs(d0 - 0.125) < 2e-3)  # the plate, 125 mm beyond every point
    acq = acquire(model, pts, T0, cov, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    assert acq.resolved >= 2
    assert np.abs(_observed_error(acq.result, T_true)).max() < 1e-3
    assert abs(acq.result.T_TB[2, 3] - T_true[2, 3]) < 2e-3  # on the rail: the standoff the prior had
    # a prior that rules the rail out (70 mm off at sigma 10 mm along the track): no pick, not the plate
    tight = np.diag([0.01**2, 0.05**2, 0.003**2] + [np.radians(1.0) ** 2] * 3)
    acq = acquire(model, pts, T0, tight, match_kwargs=KW)
    assert acq.result is None or abs(acq.result.T_TB[2, 3] - T_true[2, 3]) < 2e-3, acq.reason


def test_a_surface_seen_aslant_widens_the_standoff_window():
    """The stripe meets a plate at 67° (Node 2 seed 50 after its pass: 75°, the estimate 28 mm off at σ
    15 mm and every line of sight 86 mm short of its point). The prior is 35 mm nearer the plate, along
    its normal, at σ 10 mm there, and so along the look axis too: the window of ±(2.5σ + 40 mm) misses the
    offsets, 35 mm / cos 65-75° = 84-135 mm, and there was no standoff guess. The window from the offsets' own
    σ (10 mm / cos 67°) holds them, and the plate is found where the scan saw it."""
    model = _plate_with([], across_m=3.0)  # the stripe meets it 0.5-0.75 m across the track
    tilt = frames.exp_so3(np.radians([70.0, 0.0, 0.0]))

    def pose(t):
        T = _plate_pose(t)
        T[:3, :3] = T[:3, :3] @ tilt
        T[2, 3] = 0.2
        return T

    pts, T_true = _scan(model, pose)
    T0 = T_true.copy()
    T0[2, 3] -= 0.035  # nearer: every line meets the plate before its point
    cov = np.diag([0.01**2, 0.01**2, 0.01**2] + [np.radians(0.3) ** 2] * 3)
    a0 = T0[:3, 2]
    d0 = sight_offsets(model, pts, [T0], KW["view_origin_B"])[0]
    assert np.all(np.isfinite(d0)) and np.all((d0 < -0.08) & (d0 > -0.14))  # 35 mm / cos 65-75° short
    assert 2.5 * np.sqrt(a0 @ cov[:3, :3] @ a0) + 0.04 < 0.067  # the look axis's window
    acq = acquire(model, pts, T0, cov, match_kwargs=KW)
    assert acq.result is not None, acq.reason
    assert np.abs(_observed_error(acq.result, T_true)).max() < 1e-3
    assert abs(acq.result.T_TB[2, 3] - T_true[2, 3]) < 2e-3
