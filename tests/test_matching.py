"""Model matching (evnav.nav.matching): exact recovery, Jacobian, information and degeneracy,
robustness. Truth: known poses of points sampled on the mesh, finite differences, Monte Carlo."""

import numpy as np
import pytest
import trimesh

from evnav import frames
from evnav.geometry.shape import ShapeModel
from evnav.nav.matching import MatchResult, match_scan, point_to_plane, to_pose_fix

SIGMA = 0.0005


def _model(*boxes_or_meshes) -> ShapeModel:
    m = trimesh.util.concatenate(list(boxes_or_meshes))
    return ShapeModel(m.vertices, m.faces)


def _box(extents, centre):
    b = trimesh.creation.box(extents)
    b.apply_translation(centre)
    return b


@pytest.fixture(scope="module")
def featured():
    """A plate (top at z=0) with two perpendicular bars: every direction is constrained."""
    return _model(_box((1.2, 1.2, 0.3), (0, 0, -0.15)), _box((0.12, 0.7, 0.06), (0.1, 0, 0.03)),
                  _box((0.3, 0.12, 0.06), (-0.25, 0.2, 0.03)))


@pytest.fixture(scope="module")
def plate():
    return _model(_box((2.0, 2.0, 0.1), (0, 0, -0.05)))


@pytest.fixture(scope="module")
def cylinder():
    """Radius 0.5 m, axis z_T, 1024 facets: the facet edges barely constrain the roll about the axis."""
    return _model(trimesh.creation.cylinder(radius=0.5, height=2.0, sections=1024))


def _cast(model, origin_T, look_T, n, half_angle, rng):
    """Points where rays from ``origin_T`` within a square cone around ``look_T`` meet the model."""
    look = np.asarray(look_T, float) / np.linalg.norm(look_T)
    a = np.cross(look, [0.0, 0.0, 1.0] if abs(look[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(look, a)
    u = np.tan(half_angle) * rng.uniform(-1, 1, (n, 2))
    d = look + u[:, :1] * a + u[:, 1:] * b
    o = np.broadcast_to(np.asarray(origin_T, float), d.shape).copy()
    t, _, _ = model.cast_rays(o, d)
    ok = np.isfinite(t)
    return o[ok] + t[ok, None] * d[ok] / np.linalg.norm(d[ok], axis=1)[:, None]


def _body_pose(origin_T, rotvec):
    return frames.transform(frames.exp_so3(rotvec), np.asarray(origin_T, float))


def _scan(model, T_TB, rng, n=2500, half_angle=0.6, look_T=(0, 0, -1)):
    pts_T = _cast(model, T_TB[:3, 3], look_T, n, half_angle, rng)
    return frames.apply(frames.transform_inv(T_TB), pts_T)


def _error(T_est, T_true):
    """``[dp_T, dtheta_B]`` with ``p_true = p_est + dp``, ``C_true = C_est exp(dtheta)``."""
    return np.concatenate([T_true[:3, 3] - T_est[:3, 3], frames.log_so3(T_est[:3, :3].T @ T_true[:3, :3])])


def _perturb(T, dp, dth):
    return frames.transform(T[:3, :3] @ frames.exp_so3(dth), T[:3, 3] + np.asarray(dp, float))


T_FEAT = _body_pose((-0.1, -0.1, 0.6), (0.05, -0.08, 0.4))


def test_recovers_known_pose_exactly(featured):
    rng = np.random.default_rng(1)
    pts_B = _scan(featured, T_FEAT, rng)
    for dp, dth in [((0.02, -0.015, 0.01), np.deg2rad((1.0, -1.0, 3.0))),
                    ((-0.01, 0.02, -0.02), np.deg2rad((-1.5, 0.5, -2.0)))]:
        res = match_scan(featured, pts_B, _perturb(T_FEAT, dp, dth))
        assert res.converged, res.reason
        e = _error(res.T_TB, T_FEAT)
        assert np.abs(e[:3]).max() < 1e-6 and np.abs(e[3:]).max() < 1e-6, e
        assert res.rms_m < 1e-6 and res.n_inliers == len(pts_B) and res.observed() == 6


def test_jacobian_matches_finite_differences(featured):
    rng = np.random.default_rng(2)
    pts_B = _scan(featured, T_FEAT, rng, n=400)
    pts_B = pts_B + 0.003 * rng.standard_normal(pts_B.shape)
    T = _perturb(T_FEAT, (0.004, -0.003, 0.002), (0.01, 0.02, -0.015))
    C, p = T[:3, :3], T[:3, 3]
    cp, n, _ = featured.closest(frames.apply(T, pts_B))
    _, J = point_to_plane(pts_B, C, p, cp, n)

    def res(d, requery):
        Cd, pd = C @ frames.exp_so3(d[3:]), p + d[:3]
        q = pts_B @ Cd.T + pd
        c, nn = (featured.closest(q)[:2]) if requery else (cp, n)
        return point_to_plane(pts_B, Cd, pd, c, nn)[0]

    for requery, h, tol in ((False, 1e-6, 1e-8), (True, 1e-4, 2e-3)):
        J_fd = np.empty_like(J)
        for k in range(6):
            d = np.zeros(6)
            d[k] = h
            J_fd[:, k] = (res(d, requery) - res(-d, requery)) / (2 * h)
        if requery:  # the re-queried residual is the plane distance wherever the closest face stays the same
            same = np.ones(len(pts_B), bool)
            for k in range(6):
                d = np.zeros(6)
                d[k] = h
                for s in (1, -1):
                    Cd, pd = C @ frames.exp_so3(s * d[3:]), p + s * d[:3]
                    same &= np.all(featured.closest(pts_B @ Cd.T + pd)[1] == n, axis=1)
            assert same.mean() > 0.8
            J, J_fd = J[same], J_fd[same]
        assert np.abs(J - J_fd).max() < tol


def test_information_rank_shows_degeneracy(plate, cylinder, featured):
    rng = np.random.default_rng(3)
    T_plate = _body_pose((0.1, 0.2, 0.6), (0.2, -0.1, 0.7))
    T_cyl = _body_pose((1.1, 0.05, 0.1), (0.0, -np.pi / 2, 0.0))  # looking along -x_T at the side
    cases = [(plate, T_plate, (0, 0, -1), 0.35, 3), (cylinder, T_cyl, (-1, 0, 0), 0.35, 4),
             (featured, T_FEAT, (0, 0, -1), 0.6, 6)]
    for model, T, look, half_angle, rank in cases:
        pts_B = _scan(model, T, rng, n=2000, half_angle=half_angle, look_T=look)
        T0 = _perturb(T, (0.003, -0.002, 0.002), (0.002, 0.003, -0.002))
        res = match_scan(model, pts_B, T0)
        assert res.converged, res.reason
        assert res.observed() == rank, res.eigvals
        fix = to_pose_fix(res, np.eye(4), 0.0)
        assert fix.observed == rank
        lam, V = np.linalg.eigh(res.info)
        null = V[:, : 6 - rank]
        if model is plate:  # null space: in-plane translation and rotation about the plate normal
            n_B = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
            for v in (np.r_[1.0, 0, 0, 0, 0, 0], np.r_[0, 1.0, 0, 0, 0, 0]):
                assert np.linalg.norm(null @ (null.T @ v)) == pytest.approx(1.0, abs=1e-6)
            # rotation about the plate normal through the body origin moves points in the plane only
            v = np.r_[0, 0, 0, n_B]
            assert np.linalg.norm(null @ (null.T @ v)) == pytest.approx(1.0, abs=1e-6)
        if model is cylinder:  # axial translation is unconstrained
            v = np.r_[0, 0, 1.0, 0, 0, 0]
            assert np.linalg.norm(null @ (null.T @ v)) == pytest.approx(1.0, abs=1e-3)
        # the step never moves along a null direction: unconstrained translations stay at the prediction
        if model is plate:
            assert np.abs(res.T_TB[:2, 3] - T0[:2, 3]).max() < 1e-12
        if model is cylinder:
            assert abs(res.T_TB[2, 3] - T0[2, 3]) < 1e-12


def test_information_matches_monte_carlo_covariance(featured):
    rng = np.random.default_rng(4)
    pts_B = _scan(featured, T_FEAT, rng, n=1500)
    T0 = _perturb(T_FEAT, (0.004, -0.003, 0.002), (0.003, -0.002, 0.004))
    errs, infos = [], []
    for _ in range(150):
        res = match_scan(featured, pts_B + SIGMA * rng.standard_normal(pts_B.shape), T0, sigma_m=SIGMA)
        assert res.converged, res.reason
        errs.append(_error(res.T_TB, T_FEAT))
        infos.append(res.info)
    errs = np.array(errs)
    info = np.mean(infos, axis=0)
    nees = np.einsum("ij,jk,ik->i", errs, info, errs)
    # chi-square with 6 dof: mean 6, sd of the mean sqrt(12 / 150) = 0.28
    assert 6.0 - 1.2 < nees.mean() < 6.0 + 1.2, nees.mean()
    assert np.abs(errs.mean(axis=0) @ np.linalg.cholesky(info)).max() < 4.0 / np.sqrt(150) * 1.5
    # per-axis variances against the inverse information (sd of a variance estimate ~ sqrt(2/150) = 12 %)
    ratio = errs.var(axis=0) / np.diag(np.linalg.inv(info))
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio


def test_far_outliers_are_ignored(featured):
    rng = np.random.default_rng(5)
    noisy = _scan(featured, T_FEAT, rng, n=2500)
    noisy += SIGMA * rng.standard_normal(noisy.shape)
    T0 = _perturb(T_FEAT, (0.01, -0.008, 0.005), (0.01, -0.01, 0.02))
    clean = match_scan(featured, noisy, T0)
    n_out = len(noisy) // 9  # 10 % of the total, 8-30 cm in front of the surface
    far_T = np.column_stack([rng.uniform(-0.5, 0.5, (n_out, 2)), rng.uniform(0.14, 0.36, n_out)])
    res = match_scan(featured, np.vstack([noisy, frames.apply(frames.transform_inv(T_FEAT), far_T)]), T0)
    assert clean.converged and res.converged, (clean.reason, res.reason)
    assert np.abs(_error(res.T_TB, clean.T_TB)).max() < 1e-9
    assert res.n_inliers == clean.n_inliers and res.n_inliers / res.n_points == pytest.approx(0.9, abs=0.002)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_near_outliers_do_not_bias(featured, seed):
    """10 % of the returns replaced by spurious ones 1-4 cm in front of the surface along the line of
    sight: the result equals the match of the remaining 90 % within a fraction of its noise."""
    rng = np.random.default_rng(seed)
    noisy = _scan(featured, T_FEAT, rng, n=2500)
    noisy += SIGMA * rng.standard_normal(noisy.shape)
    T0 = _perturb(T_FEAT, (0.01, -0.008, 0.005), (0.01, -0.01, 0.02))
    bad = rng.choice(len(noisy), len(noisy) // 10, replace=False)
    ref = match_scan(featured, np.delete(noisy, bad, axis=0), T0)
    spurious = noisy.copy()
    shorten = rng.uniform(0.01, 0.04, bad.size) / np.linalg.norm(noisy[bad], axis=1)
    spurious[bad] *= (1.0 - shorten)[:, None]
    res = match_scan(featured, spurious, T0)
    assert ref.converged and res.converged, (ref.reason, res.reason)
    assert ref.n_inliers <= res.n_inliers <= ref.n_inliers + 5
    d = _error(res.T_TB, ref.T_TB)
    assert d @ ref.info @ d < 6.0  # below the noise's own spread (chi-square, 6 dof, mean 6)


def test_to_pose_fix_rotates_into_orbit_frame(featured):
    rng = np.random.default_rng(7)
    pts_B = _scan(featured, T_FEAT, rng, n=1500)
    res = match_scan(featured, pts_B + SIGMA * rng.standard_normal(pts_B.shape), T_FEAT)
    T_OT = frames.transform(frames.exp_so3((0.3, -1.1, 0.4)), (5.0, -2.0, 1.0))
    fix = to_pose_fix(res, T_OT, 12.5)
    T_OB = T_OT @ res.T_TB
    assert fix.t == 12.5 and fix.converged and fix.observed == 6
    np.testing.assert_allclose(fix.p_O, T_OB[:3, 3], atol=1e-12)
    np.testing.assert_allclose(frames.quat_to_dcm(fix.q_OB), T_OB[:3, :3], atol=1e-12)
    # the information of a linear function: a displacement dp_T seen as dp_O = C_OT dp_T has the same cost
    for _ in range(5):
        x_T = rng.standard_normal(6)
        x_O = np.r_[T_OT[:3, :3] @ x_T[:3], x_T[3:]]
        assert x_O @ fix.info @ x_O == pytest.approx(x_T @ res.info @ x_T, rel=1e-10)


def test_bad_input(featured):
    pts = np.zeros((100, 3))
    pts[5, 1] = np.nan
    with pytest.raises(ValueError, match="pts_B"):
        match_scan(featured, pts, np.eye(4))
    with pytest.raises(ValueError, match="pts_B"):
        match_scan(featured, np.zeros((10, 2)), np.eye(4))
    with pytest.raises(ValueError, match="T_TB0"):
        match_scan(featured, np.zeros((100, 3)), np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="T_TB0"):
        match_scan(featured, np.zeros((100, 3)), np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="weights"):
        match_scan(featured, np.zeros((100, 3)), np.eye(4), weights=-np.ones(100))
    with pytest.raises(ValueError, match="max_iter"):
        match_scan(featured, np.zeros((100, 3)), np.eye(4), max_iter=0)
    with pytest.raises(ValueError, match="sigma_m"):
        match_scan(featured, np.zeros((100, 3)), np.eye(4), sigma_m=np.nan)
    few = match_scan(featured, np.zeros((20, 3)), np.eye(4))
    assert isinstance(few, MatchResult) and not few.converged and "too few points" in few.reason
    assert not np.any(few.info) and few.observed() == 0
    assert not to_pose_fix(few, np.eye(4), 0.0).converged


def test_faces_the_sensor_cannot_see_are_not_used():
    """Range noise pushes points near the rim of a box top inside the box, nearer to a side face than
    to the top: those side faces face away from the sensor, so they must not lend the scan in-plane
    information it does not have (a flat top constrains 3 directions)."""
    box = _model(_box((0.4, 0.4, 0.2), (0.0, 0.0, -0.1)))
    rng = np.random.default_rng(8)
    T = _body_pose((0.0, 0.0, 0.6), (0.0, 0.0, 0.3))
    pts_B = _scan(box, T, rng, n=4000, half_angle=0.4)
    pts_B *= 1.0 + SIGMA * rng.standard_normal((len(pts_B), 1)) / np.linalg.norm(pts_B, axis=1, keepdims=True)
    gated = match_scan(box, pts_B, T)
    ungated = match_scan(box, pts_B, T, min_cos_incidence=0.0)
    assert gated.converged and ungated.converged, (gated.reason, ungated.reason)
    assert gated.observed() == 3 and ungated.observed() > 3, (gated.eigvals, ungated.eigvals)
    assert len(pts_B) - 60 < gated.n_inliers <= ungated.n_inliers == len(pts_B)
    with pytest.raises(ValueError, match="view_origin_B"):
        match_scan(box, pts_B, T, view_origin_B=np.zeros((5, 3)))


def test_iteration_limit_with_large_steps_reports_not_converged(featured):
    """Every step above the gate-shrink size until max_iter: a clear reason, never converged."""
    rng = np.random.default_rng(5)
    pts = _scan(featured, T_FEAT, rng, n=800)
    r = match_scan(featured, pts, _perturb(T_FEAT, [0.02, -0.02, 0.01], [0.0, 0.0, 0.03]), max_iter=1)
    assert not r.converged and r.reason.startswith("max_iter 1 reached")


def test_step_exp_so3_equals_frames():
    """The matcher's ``exp_so3`` against evnav.frames' on random rotation vectors, small-angle branch too."""
    from evnav.nav.matching import exp_so3
    rng = np.random.default_rng(9)
    for phi in np.concatenate([rng.standard_normal((200, 3)), 1e-9 * rng.standard_normal((50, 3)), np.zeros((1, 3))]):
        np.testing.assert_allclose(exp_so3(phi), frames.exp_so3(phi), rtol=0, atol=1e-15)
