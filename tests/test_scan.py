"""Scan assembly (evnav.nav.scan): profiles taken along a known motion come back in the reference body
frame exactly; pose interpolation against the closed form of constant-rate motion; the window."""

import numpy as np
import pytest

from evnav import frames
from evnav.messages import LaserProfile
from evnav.nav.scan import assemble_scan, interpolate_pose

V_O = np.array([0.03, -0.02, 0.05])  # [m/s]
W_B = np.array([0.02, -0.05, 0.08])  # body rate relative to O [rad/s]
P0 = np.array([0.4, -0.3, 2.0])
Q0 = frames.exp_quat([0.3, -0.2, 1.1])
T_BS = frames.transform(frames.exp_so3([0.05, -0.1, 0.02]), [0.02, -0.01, 0.08])


def truth(t):
    """Constant velocity and constant body rate: p = p0 + v t, C_OB = C_OB0 exp(w t)."""
    return P0 + V_O * t, frames.quat_mul(Q0, frames.exp_quat(W_B * t))


def make_profiles(pts_O_list, times):
    """Sensor-frame points of fixed O points seen at each time (the inverse of eq. S1)."""
    out = []
    T_SB = frames.transform_inv(T_BS)
    for pts_O, t in zip(pts_O_list, times):
        p, q = truth(t)
        pts_B = (pts_O - p) @ frames.quat_to_dcm(q)  # C_BO (pts_O − p) row-wise
        out.append(LaserProfile(t=t, pts_S=frames.apply(T_SB, pts_B), quality=np.full(len(pts_O), 0.8),
                                pixel_v=np.arange(len(pts_O), dtype=float)))
    return out


def test_known_motion_reproduces_reference_frame():
    rng = np.random.default_rng(0)
    times = np.arange(30) / 30.0
    pts_O = [rng.uniform(-1, 1, (50, 3)) + [0, 0, 2.6] for _ in times]
    profiles = make_profiles(pts_O, times)
    poses = [truth(t) for t in times]
    t_ref = 0.55
    p_ref, q_ref = truth(t_ref)
    pts_B, w = assemble_scan(profiles, poses, t_ref, p_ref, q_ref, T_BS)
    expect = (np.concatenate(pts_O) - p_ref) @ frames.quat_to_dcm(q_ref)
    np.testing.assert_allclose(pts_B, expect, atol=1e-12)
    np.testing.assert_allclose(w, 0.8)


def test_interpolated_poses_are_exact_for_constant_rates():
    a, b = (0.2, *truth(0.2)), (0.3, *truth(0.3))
    for t in (0.2, 0.237, 0.3):
        p, q = interpolate_pose(t, a, b)
        p_t, q_t = truth(t)
        np.testing.assert_allclose(p, p_t, atol=1e-14)
        assert frames.rotation_angle(frames.quat_mul(frames.quat_conj(q_t), q)) < 1e-12
    # the shorter arc even when the second quaternion has the other sign
    p, q = interpolate_pose(0.25, a, (b[0], b[1], -b[2]))
    assert frames.rotation_angle(frames.quat_mul(frames.quat_conj(truth(0.25)[1]), q)) < 1e-12
    with pytest.raises(ValueError, match="outside"):
        interpolate_pose(0.5, a, b)


def test_downsampling_is_uniform_over_the_scan():
    rng = np.random.default_rng(1)
    times = np.arange(30) / 30.0
    profiles = make_profiles([rng.uniform(-1, 1, (700, 3)) + [0, 0, 2.6] for _ in times], times)
    poses = [truth(t) for t in times]
    full, _ = assemble_scan(profiles, poses, 1.0, *truth(1.0), T_BS)
    sub, w = assemble_scan(profiles, poses, 1.0, *truth(1.0), T_BS, max_points=3000)
    assert sub.shape == (3000, 3) and w.shape == (3000,)
    idx = [int(np.argmin(np.linalg.norm(full - s, axis=1))) for s in sub[::50]]
    assert np.allclose(full[idx], sub[::50], atol=1e-12)  # a subset of the assembled points
    per_profile = np.bincount(np.array(idx) // 700, minlength=30)
    assert per_profile.min() >= 1  # every profile is represented
    vox, _ = assemble_scan(profiles, poses, 1.0, *truth(1.0), T_BS, voxel_m=0.2)
    keys = np.floor(vox / 0.2).astype(int)
    assert len(np.unique(keys, axis=0)) == len(vox) < len(full)


def test_zero_quality_points_dropped_and_empty_scan():
    p = LaserProfile(t=0.0, pts_S=np.ones((4, 3)), quality=np.array([1.0, 0.0, 0.5, 0.0]),
                     pixel_v=np.zeros(4))
    pts, w = assemble_scan([p], [truth(0.0)], 0.0, *truth(0.0), np.eye(4))
    assert pts.shape == (2, 3) and list(w) == [1.0, 0.5]
    pts, w = assemble_scan([], [], 0.0, *truth(0.0), np.eye(4))
    assert pts.shape == (0, 3) and w.shape == (0,)


def test_bad_input():
    good = LaserProfile(t=0.0, pts_S=np.ones((3, 3)), quality=np.ones(3), pixel_v=np.zeros(3))
    nan = LaserProfile(t=0.1, pts_S=np.array([[0.0, 0.0, np.nan]]), quality=np.ones(1), pixel_v=np.zeros(1))
    early = LaserProfile(t=-0.1, pts_S=np.ones((3, 3)), quality=np.ones(3), pixel_v=np.zeros(3))
    ref = truth(0.0)
    with pytest.raises(ValueError, match="non-finite"):
        assemble_scan([good, nan], [ref, ref], 0.0, *ref, np.eye(4))
    with pytest.raises(ValueError, match="2 profiles but 1 poses"):
        assemble_scan([good, good], [ref], 0.0, *ref, np.eye(4))
    with pytest.raises(ValueError, match="before the previous"):
        assemble_scan([good, early], [ref, ref], 0.0, *ref, np.eye(4))
    with pytest.raises(ValueError, match="unit quaternion"):
        assemble_scan([good], [(ref[0], 2 * ref[1])], 0.0, *ref, np.eye(4))
    with pytest.raises(ValueError, match="T_BS"):
        assemble_scan([good], [ref], 0.0, *ref, np.eye(3))
    with pytest.raises(ValueError, match="max_points"):
        assemble_scan([good], [ref], 0.0, *ref, np.eye(4), max_points=0)


def test_subset_picked_before_the_transform_is_the_strided_subset_of_the_whole_scan():
    """``max_points`` alone picks indices ``(k n) // max_points`` of the whole scan's points (zero
    quality dropped) before transforming only those: the same points, weights and times as
    transforming every point by eq. S1-S2 and striding afterwards."""
    rng = np.random.default_rng(2)
    times = np.arange(12) / 12.0
    profiles = []
    for p in make_profiles([rng.uniform(-1, 1, (97, 3)) + [0, 0, 2.6] for _ in times], times):
        q = p.quality.copy()
        q[rng.random(q.size) < 0.2] = 0.0  # some points of every profile dropped
        profiles.append(LaserProfile(t=p.t, pts_S=p.pts_S, quality=q, pixel_v=p.pixel_v))
    poses = [truth(t) for t in times]
    p_ref, q_ref = truth(0.4)
    C_BO = frames.quat_to_dcm(q_ref).T
    whole, w_whole, t_whole = [], [], []
    for prof, (p, q) in zip(profiles, poses):  # eq. S1-S2 point by point
        good = prof.quality > 0
        pts_O = p + (prof.pts_S[good] @ T_BS[:3, :3].T + T_BS[:3, 3]) @ frames.quat_to_dcm(q).T
        whole.append((pts_O - p_ref) @ C_BO.T)
        w_whole.append(prof.quality[good])
        t_whole.append(np.full(good.sum(), prof.t))
    whole, w_whole, t_whole = np.concatenate(whole), np.concatenate(w_whole), np.concatenate(t_whole)
    n = len(whole)
    for m in (1, 250, n - 1, n, n + 5):
        pts, w, t = assemble_scan(profiles, poses, 0.4, p_ref, q_ref, T_BS, max_points=m, with_times=True)
        idx = (np.arange(min(m, n)) * n) // min(m, n)
        np.testing.assert_allclose(pts, whole[idx], rtol=0, atol=1e-12)
        assert np.array_equal(w, w_whole[idx]) and np.array_equal(t, t_whole[idx])


def _random_unit(rng, k):
    q = rng.standard_normal((k, 4))
    return q / np.linalg.norm(q, axis=1)[:, None]


def test_slerp_floats_equals_the_frames_composition():
    """``slerp_floats`` against ``q0 ⊗ exp_quat(s log_quat(q0* ⊗ q1))`` in evnav.frames, for random
    pairs: far apart, on opposite hemispheres (the shorter arc), and 1e-10 apart (log_quat's and
    exp_quat's small-angle branches)."""
    from evnav.nav.scan import slerp_floats
    rng = np.random.default_rng(5)
    q0s = _random_unit(rng, 300)
    far = _random_unit(rng, 100)
    near = q0s[200:] + 1e-10 * rng.standard_normal((100, 4))
    q1s = np.concatenate([far, -q0s[100:200] + 0.3 * rng.standard_normal((100, 4)), near])
    q1s /= np.linalg.norm(q1s, axis=1)[:, None]
    worst = 0.0
    for q0, q1, s in zip(q0s, q1s, rng.uniform(0, 1, 300)):
        want = frames.quat_mul(q0, frames.exp_quat(s * frames.log_quat(frames.quat_mul(frames.quat_conj(q0), q1))))
        worst = max(worst, float(np.abs(np.array(slerp_floats(*q0, *q1, s)) - want).max()))
    assert worst <= 1e-15
    with pytest.raises(ValueError, match="no direction"):
        slerp_floats(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5)


def test_dcm_batch_is_quat_to_dcm_row_by_row():
    from evnav.nav.scan import dcm_batch
    q = _random_unit(np.random.default_rng(6), 200) * np.random.default_rng(7).uniform(0.5, 2.0, (200, 1))
    C = dcm_batch(q)
    assert C.shape == (200, 3, 3) and all(np.array_equal(C[k], frames.quat_to_dcm(q[k])) for k in range(200))


def test_empty_and_dropped_profiles_with_and_without_voxels_are_eq_s1_s2_point_by_point():
    """Profiles with no points and profiles whose every point has zero quality, among others: the
    assembled points, weights and times are eq. S1-S2 point by point on the points of quality > 0,
    in order (no subset), and the voxel filter keeps the first point of each voxel of those."""
    rng = np.random.default_rng(8)
    times = np.arange(9) / 9.0
    profiles = []
    for k, p in enumerate(make_profiles([rng.uniform(-1, 1, (0 if k in (2, 5) else 23, 3)) + [0, 0, 2.6]
                                         for k in range(len(times))], times)):
        q = rng.uniform(0.0, 1.0, p.quality.size) * (k != 6)  # profile 6: every point dropped
        q[rng.random(q.size) < 0.3] = 0.0
        profiles.append(LaserProfile(t=p.t, pts_S=p.pts_S, quality=q, pixel_v=p.pixel_v))
    poses = [truth(t) for t in times]
    p_ref, q_ref = truth(0.5)
    C_BO = frames.quat_to_dcm(q_ref).T
    want, w_want, t_want = [], [], []
    for prof, (p, q) in zip(profiles, poses):
        for x_S, w in zip(prof.pts_S, prof.quality):
            if w > 0:
                want.append(C_BO @ (p + frames.quat_to_dcm(q) @ (T_BS[:3, :3] @ x_S + T_BS[:3, 3]) - p_ref))
                w_want.append(w)
                t_want.append(prof.t)
    want = np.array(want)
    pts, w, t = assemble_scan(profiles, poses, 0.5, p_ref, q_ref, T_BS, with_times=True)
    np.testing.assert_allclose(pts, want, rtol=0, atol=1e-12)
    assert np.array_equal(w, w_want) and np.array_equal(t, t_want)
    vox = 0.4
    keys = [tuple(k) for k in np.floor(pts / vox).astype(int)]
    first = sorted({k: i for i, k in reversed(list(enumerate(keys)))}.values())
    pv, wv = assemble_scan(profiles, poses, 0.5, p_ref, q_ref, T_BS, voxel_m=vox)
    assert np.array_equal(pv, pts[first]) and np.array_equal(wv, w[first])


def test_the_first_bad_profile_is_named():
    """The stacked checks defer to the profile-by-profile ones: the error names the first profile at fault."""
    ref = truth(0.0)
    good = LaserProfile(t=0.0, pts_S=np.ones((3, 3)), quality=np.ones(3), pixel_v=np.zeros(3))
    nan = LaserProfile(t=0.1, pts_S=np.array([[0.0, 0.0, np.nan]]), quality=np.ones(1), pixel_v=np.zeros(1))
    early = LaserProfile(t=0.05, pts_S=np.ones((3, 3)), quality=np.ones(3), pixel_v=np.zeros(3))
    with pytest.raises(ValueError, match="profile 1 .* non-finite"):
        assemble_scan([good, nan, early], [ref] * 3, 0.0, *ref, np.eye(4))
    with pytest.raises(ValueError, match="pose of profile 1: q_OB"):
        assemble_scan([good, good, nan], [ref, (ref[0], 2 * ref[1]), ref], 0.0, *ref, np.eye(4))
    with pytest.raises(ValueError, match="pose of profile 0: position"):
        assemble_scan([good], [(np.ones(2), ref[1])], 0.0, *ref, np.eye(4))
