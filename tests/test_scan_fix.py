"""The scan stage (evnav.nav.scan_fix): a tracking match the sensor could not have seen is refused."""

import numpy as np
import pytest
import trimesh

from evnav import frames
from evnav.geometry.shape import ShapeModel
from evnav.messages import PoseFix
from evnav.nav.scan_fix import scan_fix
from evnav.nav.strapdown import NominalState
from evnav.sensors.laser import simulate_profiles
from test_acquire import KW, RIG, T_BS, _plate_pose


def _plate_with_rail(y0, w=0.025, h=0.025, z0=0.1):
    """A plate (top z = 0) and a 25 mm square rail along x, 0.1 m off it, from y = ``y0`` [m] to y0 + w:
    the laser stripe (±38 mm at the rail's top) ends on the rail, 8 mm past its near edge."""
    plate = trimesh.creation.box((2.0, 1.0, 0.1))
    plate.apply_translation((0.0, 0.0, -0.05))
    rail = trimesh.creation.box((2.0, w, h))
    rail.apply_translation((0.0, y0 + 0.5 * w, z0 + 0.5 * h))
    m = trimesh.util.concatenate([plate, rail])
    return ShapeModel(m.vertices, m.faces)


def _outcome(model, dy, **kw):
    """``scan_fix`` of a 1 s scan along x with the prediction ``dy`` [m] off across the track (y)."""
    ts = np.arange(0.0, 1.0 + 1e-9, 1.0 / 30.0)[1:]
    poses = [_plate_pose(t) for t in ts]
    profiles = simulate_profiles(RIG, [T @ T_BS for T in poses], model, 0.05, np.random.default_rng(0), ts)
    shift = np.array([0.0, dy, 0.0])
    pred = [(T[:3, 3] + shift, frames.dcm_to_quat(T[:3, :3])) for T in poses]
    T = _plate_pose(1.0)
    x = NominalState(1.0, T[:3, 3] + shift, np.array([0.03, 0.0, 0.0]), frames.dcm_to_quat(T[:3, :3]), np.zeros(3),
                     np.zeros(3))
    P_T = np.diag([0.002**2] * 3 + [np.radians(0.1) ** 2] * 3)
    return scan_fix(model, profiles, pred, x, P_T, np.eye(4), T_BS, lost=False, max_points=1000, match_kwargs=KW,
                    acquire_sigma_m=1.0, acquire_kwargs={}, verify_sigma_m=0.0, info_rot_scale_m=0.5,
                    info_eig_min=100.0, assembly_errors=False, **kw)


def test_a_match_whose_points_the_sensor_could_not_see_is_refused():
    """The stripe ends 8 mm onto the rail's top. With the prediction 17 mm across the track toward the
    rail's far edge, the points on its top still lie on its top and the skin points beside it lie on
    the skin under it, where the sensor cannot see: the match converges there (flat-panel's last leg,
    docs/results.md sec. 11.5). Along the sensor's lines of sight 77 % of the points are where the
    model puts the first surface (100 % at the true pose): refused with ``sight_share_min`` 0.8,
    accepted with the check off (the default), and the match from the true prediction is accepted with it on."""
    model = _plate_with_rail(0.03)
    good = _outcome(model, 0.0, sight_share_min=0.8)
    assert isinstance(good.out, PoseFix)
    np.testing.assert_allclose(good.out.p_O, _plate_pose(1.0)[:3, 3], atol=1e-4)
    wrong = _outcome(model, 0.017, sight_share_min=0.8)
    assert not isinstance(wrong.out, PoseFix) and wrong.out.reason.startswith("sight lines: 77%")
    assert "\n" not in wrong.out.reason
    off = _outcome(model, 0.017)  # scan_fix's own default (0; the navigator ships 0.8): not checked
    assert isinstance(off.out, PoseFix) and off.out.p_O[1] == pytest.approx(0.017, abs=1e-3)
