"""Line-laser geometry (eq. 7b) and the geometric profile model, against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from evnav.frames import exp_so3, transform
from evnav.sensors.laser import LaserRig, simulate_profile, simulate_profiles, theta_d0_from_a_b


class PlaneScene:
    """Analytic one-sided plane ``n · p = c`` in T (normal n facing the sensor)."""

    def __init__(self, n, c, visible=True):
        self.n = np.asarray(n, float) / np.linalg.norm(n)
        self.c = float(c)
        self.vis = visible

    def cast_rays(self, origins_T, dirs_T):
        nd = dirs_T @ self.n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.c - origins_T @ self.n) / nd
        t = np.where((np.abs(nd) > 1e-12) & (t > 0), t, np.inf)
        return t, np.tile(self.n, (len(t), 1)), np.zeros(len(t), int)

    def visible(self, origins_T, targets_T):
        return np.full(len(targets_T), self.vis)


def central_delta(rig, Delta):
    """Independent pinhole: image x-coordinate [m] of (0, 0, s - Δ) through T_SC."""
    T_CS = np.linalg.inv(rig.T_SC)
    p = T_CS @ np.array([0.0, 0.0, rig.s_m - Delta, 1.0])
    return rig.focal_m * p[0] / p[2]


def test_paper_constants_reconcile():
    rig = LaserRig.paper()
    assert np.degrees(rig.theta_rad) == pytest.approx(11.99, abs=0.01)  # eq. 9
    assert rig.d0_m == pytest.approx(0.6114, abs=2e-4)  # eq. 10
    assert rig.a == pytest.approx(0.0052, rel=1e-12)
    assert rig.b_per_mm == pytest.approx(0.0016, rel=1e-12)
    assert rig.b == pytest.approx(1.6, rel=1e-12)
    # the paper's d = 128.32 mm is the perpendicular baseline d0 sinθ; camera ~3.5 mm ahead of A
    assert rig.camera_centre_S[0] == pytest.approx(0.127, abs=1e-3)
    assert rig.camera_centre_S[2] == pytest.approx(0.0035, abs=2e-4)
    u = rig.u_from_distance(np.array([0.431, 0.879]))
    assert u[0] - u[1] == pytest.approx(693.4, abs=0.5)
    assert rig.u_from_distance(rig.s_m) == pytest.approx(rig.cu)


@pytest.mark.parametrize("Delta", [-0.277, -0.1, 0.0, 0.05, 0.17])
def test_eq7b_matches_independent_pinhole(Delta):
    rig = LaserRig.paper()
    delta = central_delta(rig, Delta)
    assert rig.delta_from_range(Delta) == pytest.approx(delta, rel=1e-12, abs=1e-15)
    st, ct = np.sin(rig.theta_rad), np.cos(rig.theta_rad)
    if Delta != 0.0:  # eq. 7b as printed
        assert rig.d0_m / (rig.focal_m * st / delta + ct) == pytest.approx(Delta, rel=1e-12)
    assert rig.range_from_delta(delta) == pytest.approx(Delta, rel=1e-12, abs=1e-15)


def test_triangulate_central_line_is_eq7b():
    rig = LaserRig.paper()
    u = np.linspace(0, rig.n_u - 1, 57)
    pts = rig.triangulate(u, np.full_like(u, rig.cv))
    delta = (u - rig.cu) * rig.pixel_m
    st, ct = np.sin(rig.theta_rad), np.cos(rig.theta_rad)
    with np.errstate(divide="ignore"):
        Delta = np.where(delta != 0, rig.d0_m / (rig.focal_m * st / delta + ct), 0.0)  # eq. 7b
    np.testing.assert_allclose(pts[:, 2], rig.s_m - Delta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pts[:, :2], 0.0, atol=1e-15)


def test_triangulate_inverts_project_in_laser_plane():
    rig = LaserRig.from_theta_d0(np.radians(14.0), 0.55)
    rng = np.random.default_rng(1)
    z = rng.uniform(rig.range_min_m, rig.range_max_m, 200)
    y = rng.uniform(-0.1, 0.1, 200) * z
    pts = np.column_stack([np.zeros_like(z), y, z])
    u, v = rig.project(pts)
    np.testing.assert_allclose(rig.triangulate(u, v), pts, atol=1e-12)


def test_perpendicular_plate_images_as_a_column():
    rig = LaserRig.paper()
    y = np.linspace(-0.2, 0.2, 9)
    pts = np.column_stack([np.zeros(9), y, np.full(9, 0.5)])
    u, _ = rig.project(pts)
    np.testing.assert_allclose(u, rig.u_from_distance(0.5), atol=1e-9)


def test_from_a_b_round_trip_and_eq9_10():
    rig = LaserRig.from_a_b(0.0061, 1.9, 0.016, s_m=0.5, range_min_m=0.4, range_max_m=0.7)
    assert rig.a == pytest.approx(0.0061, rel=1e-12)
    assert rig.b == pytest.approx(1.9, rel=1e-12)
    th, d0 = theta_d0_from_a_b(0.0061, 1.9, 0.016)
    assert np.tan(th) == pytest.approx(0.0061 / (0.016 * 1.9), rel=1e-12)
    assert d0 == pytest.approx(np.cos(th) / 1.9, rel=1e-12)


def test_laser_fan_in_plane_and_rows_at_ref():
    rig = LaserRig.paper()
    o, d = rig.laser_rays_S()
    assert o.shape == d.shape == (rig.n_v, 3)
    np.testing.assert_allclose(d[:, 0], 0.0)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    at_ref = d * (rig.s_m / d[:, 2:3])
    u, v = rig.project(at_ref)
    np.testing.assert_allclose(v, np.arange(rig.n_v), atol=1e-9)
    np.testing.assert_allclose(u, rig.cu, atol=1e-9)


@pytest.mark.parametrize(
    "kw, word",
    [
        (dict(theta_rad=0.0), "theta"),
        (dict(theta_rad=np.radians(95)), "theta"),
        (dict(d0_m=-0.1), "d0_m"),
        (dict(range_min_m=0.2), "outside the sensor"),
        (dict(range_max_m=5.0), "outside the sensor"),
        (dict(range_min_m=0.9, range_max_m=0.5), "empty"),
        (dict(focal_m=np.nan), "focal_m"),
    ],
)
def test_validation(kw, word):
    base = dict(vars(LaserRig.paper()))
    base.update(kw)
    with pytest.raises(ValueError, match=word):
        LaserRig(**base)


def _tilted_T_TS(tilt_rad, height):
    """Sensor looking down -z_T at a plane z_T = 0 from ``height``, tilted about x_S."""
    C_TS = exp_so3(np.array([np.pi + tilt_rad, 0.0, 0.0]))
    return transform(C_TS, np.array([0.0, 0.0, height]))


def test_simulate_profile_noise_free_on_the_surface():
    rig = LaserRig.paper()
    T = _tilted_T_TS(0.2, 0.6)
    prof = simulate_profile(rig, T, PlaneScene([0, 0, 1], 0.0), 0.0, np.random.default_rng(0), 1.5)
    assert prof.t == 1.5 and len(prof.pts_S) > 600
    p_T = prof.pts_S @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(p_T[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(prof.pts_S[:, 0], 0.0, atol=1e-15)
    assert np.all(rig.in_range(prof.pts_S)) and np.all(prof.quality == 1.0)
    u, v = rig.project(prof.pts_S)
    np.testing.assert_allclose(v, prof.pixel_v, atol=1e-9)


def test_simulate_profile_range_noise_grows_as_eq7b():
    rig = LaserRig.paper()
    sigma = 0.2
    rng = np.random.default_rng(3)
    for z in (0.45, 0.85):
        T = _tilted_T_TS(0.0, z)
        errs = np.concatenate([
            simulate_profile(rig, T, PlaneScene([0, 0, 1], 0.0), sigma, rng, 0.0).pts_S[:, 2] - z
            for _ in range(20)
        ])
        Delta = rig.s_m - z
        dz_du = rig.pixel_m * rig.a / (rig.a + rig.b * rig.delta_from_range(Delta)) ** 2  # d(eq. 7b)/dδ
        # on the central line; off-centre rows see the plate slightly farther (factor ~1.01)
        assert np.std(errs) == pytest.approx(sigma * dz_du, rel=0.06)


def test_simulate_profile_rejects_backfacing_hidden_and_out_of_range():
    rig = LaserRig.paper()
    rng = np.random.default_rng(0)
    T = _tilted_T_TS(0.0, 0.6)
    assert len(simulate_profile(rig, T, PlaneScene([0, 0, -1], 0.0), 0.0, rng, 0).pts_S) == 0
    assert len(simulate_profile(rig, T, PlaneScene([0, 0, 1], 0.0, visible=False), 0.0, rng, 0).pts_S) == 0
    far = _tilted_T_TS(0.0, 1.0)  # beyond 879 mm
    assert len(simulate_profile(rig, far, PlaneScene([0, 0, 1], 0.0), 0.0, rng, 0).pts_S) == 0
    with pytest.raises(ValueError, match="stripe_noise_px"):
        simulate_profile(rig, T, PlaneScene([0, 0, 1], 0.0), -1.0, rng, 0)
    with pytest.raises(ValueError, match="T_TS"):
        simulate_profile(rig, np.eye(3), PlaneScene([0, 0, 1], 0.0), 0.0, rng, 0)


def _box_scene():
    """Floor with a block on it, as the target package's ShapeModel (or an open3d stand-in)."""
    trimesh = pytest.importorskip("trimesh")
    floor = trimesh.creation.box(extents=(2.0, 2.0, 0.02))
    floor.apply_translation((0, 0, -0.01))
    block = trimesh.creation.box(extents=(0.2, 0.1, 0.15))
    block.apply_translation((0, 0.08, 0.075))
    mesh = trimesh.util.concatenate([floor, block])
    try:
        from evnav.geometry.shape import ShapeModel
    except ImportError:
        ShapeModel = None
    if ShapeModel is not None:
        return ShapeModel(mesh.vertices, mesh.faces, "floor+block")
    o3d = pytest.importorskip("open3d")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices, o3d.core.float32),
                        o3d.core.Tensor(mesh.faces, o3d.core.uint32))
    face_n = mesh.face_normals

    class O3dScene:
        def cast_rays(self, o, d):
            r = scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]), o3d.core.float32))
            t = r["t_hit"].numpy().astype(float)
            tri = r["primitive_ids"].numpy().astype(np.int64)
            n = np.where(np.isfinite(t)[:, None], face_n[np.where(np.isfinite(t), tri, 0)], 0.0)
            return t, n, tri

        def visible(self, o, p):
            d = p - o
            L = np.linalg.norm(d, axis=1)
            t, _, _ = self.cast_rays(o, d / L[:, None])
            return t >= L - 1e-3

    return O3dScene()


def test_simulate_profile_on_a_raycast_box():
    """A block on a floor seen through a real ray caster: points lie on the block or the floor."""
    T = _tilted_T_TS(0.0, 0.7)
    prof = simulate_profile(LaserRig.paper(), T, _box_scene(), 0.0, np.random.default_rng(0), 0.0)
    p_T = prof.pts_S @ T[:3, :3].T + T[:3, 3]
    on_top = np.abs(p_T[:, 2] - 0.15) < 1e-5
    on_floor = np.abs(p_T[:, 2]) < 1e-5
    on_side = np.abs(p_T[:, 1] - 0.03) < 1e-5  # the block face turned toward the fan's centre
    assert np.all(on_top | on_floor | on_side)
    assert on_top.sum() > 100 and on_floor.sum() > 100
    np.testing.assert_allclose(p_T[:, 0], 0.0, atol=1e-6)  # laser plane x_S = 0 is x_T = 0
    # laser shadow: floor just beyond the block's far edge (y 0.13 .. 0.13 * 0.7 / 0.55) is unlit
    shadow = on_floor & (p_T[:, 1] > 0.131) & (p_T[:, 1] < 0.13 * 0.7 / 0.55 - 1e-3)
    assert not shadow.any()


def test_shape_model_fast_path_equals_the_duck_typed_scene():
    """simulate_profiles on a ShapeModel (its ``first_hits``) gives the same bits as on a scene that only
    offers ``cast_rays`` and ``visible`` (the same model behind them), several poses at once, with noise;
    and ``first_hits`` is ``cast_rays`` without the misses."""
    from evnav.geometry.shape import ShapeModel

    model = _box_scene()
    if not isinstance(model, ShapeModel):
        pytest.skip("needs evnav.geometry.shape.ShapeModel")

    class Duck:  # cast_rays and visible only: the fallback path of the laser
        cast_rays, visible = model.cast_rays, model.visible

    rig = LaserRig.paper()
    poses = [_tilted_T_TS(a, z) for a, z in ((0.0, 0.7), (0.2, 0.6), (-0.3, 0.8))]
    times = [0.0, 0.1, 0.2]
    fast = simulate_profiles(rig, poses, model, 0.3, np.random.default_rng(7), times)
    duck = simulate_profiles(rig, poses, Duck(), 0.3, np.random.default_rng(7), times)
    assert sum(len(p.pts_S) for p in fast) > 1000
    for a, b in zip(fast, duck, strict=True):
        assert a.t == b.t
        np.testing.assert_array_equal(a.pts_S, b.pts_S)
        np.testing.assert_array_equal(a.pixel_v, b.pixel_v)
    T = poses[1]
    o, d = np.tile(T[:3, 3], (rig.n_v, 1)), rig._fan_dirs_S @ T[:3, :3].T
    rows, t, n = model.first_hits(o, d)
    t_all, n_all, _ = model.cast_rays(o, d)
    np.testing.assert_array_equal(rows, np.flatnonzero(np.isfinite(t_all)))
    np.testing.assert_array_equal(t, t_all[rows])
    np.testing.assert_array_equal(n, n_all[rows])


def _pitched_T_TS(pitch_rad, height):
    """Sensor looking down -z_T at a plane z_T = 0 from ``height``, tilted about y_S."""
    C_TS = exp_so3(np.array([np.pi, 0.0, 0.0])) @ exp_so3(np.array([0.0, pitch_rad, 0.0]))
    return transform(C_TS, np.array([0.0, 0.0, height]))


def test_cross_rig_second_line_is_the_first_turned_about_the_look_axis():
    """The cross-hair rig's second line lies in y_S = 0 and is the single-line profile of the sensor turned
    +90° about z_S (bit for bit, noise-free), after the first line's points; both on the surface."""
    from evnav.sensors.laser import C_S_S2, T_S_S2, simulate_cross_profiles

    rig = LaserRig.paper()
    T = _tilted_T_TS(0.2, 0.6)
    plane = PlaneScene([0, 0, 1], 0.0)
    (prof,) = simulate_cross_profiles(rig, rig, [T], plane, 0.0, np.random.default_rng(0), [1.5])
    one = simulate_profile(rig, T, plane, 0.0, np.random.default_rng(0), 1.5)
    two = simulate_profile(rig, T @ T_S_S2, plane, 0.0, np.random.default_rng(0), 1.5)
    n1 = len(one.pts_S)
    assert prof.t == 1.5 and n1 > 600 and len(two.pts_S) > 600 and len(prof.pts_S) == n1 + len(two.pts_S)
    np.testing.assert_array_equal(prof.pts_S[:n1], one.pts_S)
    np.testing.assert_array_equal(prof.pts_S[n1:], two.pts_S @ C_S_S2.T)
    np.testing.assert_array_equal(prof.pixel_v[:n1], one.pixel_v)
    assert np.isnan(prof.pixel_v[n1:]).all() and np.all(prof.quality == 1.0)
    np.testing.assert_allclose(prof.pts_S[n1:, 1], 0.0, atol=1e-15)  # the second plane, y_S = 0
    assert np.ptp(prof.pts_S[n1:, 0]) > 0.08  # fanning along x_S
    p_T = prof.pts_S @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(p_T[:, 2], 0.0, atol=1e-12)


def test_cross_rig_sees_the_pitch_the_single_line_cannot():
    """A plate pitched about y_S: the first line (along y_S) reads one range, blind to the pitch; the
    second reads the slope along x_S, tan(pitch). A second rig of its own calibration triangulates its
    line with its own constants (separate casts), on the surface too."""
    from evnav.sensors.laser import simulate_cross_profiles

    rig = LaserRig.paper()
    rig2 = LaserRig.from_theta_d0(rig.theta_rad * 1.05, rig.d0_m * 0.98, focal_m=rig.focal_m)
    pitch = np.radians(3.0)
    T = _pitched_T_TS(pitch, 0.6)
    plane = PlaneScene([0, 0, 1], 0.0)
    for r2 in (rig, rig2):
        (prof,) = simulate_cross_profiles(rig, r2, [T], plane, 0.0, np.random.default_rng(0), [0.0])
        on2 = np.isnan(prof.pixel_v)
        first, second = prof.pts_S[~on2], prof.pts_S[on2]
        assert len(first) > 600 and len(second) > 600
        # first line: z_S varies with y_S only through the fan's obliquity, not with the pitch
        slope1 = np.polyfit(first[:, 1], first[:, 2], 1)[0]
        slope2 = np.polyfit(second[:, 0], second[:, 2], 1)[0]
        assert abs(slope1) < 1e-9
        assert abs(slope2) == pytest.approx(np.tan(pitch), rel=1e-6)
        p_T = prof.pts_S @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(p_T[:, 2], 0.0, atol=1e-12)
