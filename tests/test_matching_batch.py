"""Matches of one scan from several starts in lockstep (evnav.nav.matching.match_scans): each result
equals the match from its start alone, bit for bit, and the batch asks the model once per iteration."""

import numpy as np
import pytest
import trimesh

from evnav import frames
from evnav.geometry.shape import ShapeModel
from evnav.nav.matching import match_scan, match_scans


class CountingModel:
    """A shape model that counts the closest-point queries it answers and their points."""

    def __init__(self, model):
        self.model, self.calls, self.points = model, 0, 0

    def closest(self, pts_T):
        self.calls += 1
        self.points += len(pts_T)
        return self.model.closest(pts_T)


@pytest.fixture(scope="module")
def featured():
    """A plate with two perpendicular bars: every direction is constrained."""
    boxes = []
    for ext, c in (((1.2, 1.2, 0.3), (0, 0, -0.15)), ((0.12, 0.7, 0.06), (0.1, 0, 0.03)),
                   ((0.3, 0.12, 0.06), (-0.25, 0.2, 0.03))):
        b = trimesh.creation.box(ext)
        b.apply_translation(c)
        boxes.append(b)
    m = trimesh.util.concatenate(boxes)
    return ShapeModel(m.vertices, m.faces)


T_TRUE = frames.transform(frames.exp_so3([0.05, -0.08, 0.4]), [-0.1, -0.1, 0.6])


def _scan(model, rng, n=600):
    """Body points of rays from the true pose straight down within +-0.6 rad, with 0.5 mm noise."""
    d = np.column_stack([np.tan(0.6) * rng.uniform(-1, 1, (n, 2)), -np.ones(n)])
    o = np.broadcast_to(T_TRUE[:3, 3], d.shape).copy()
    t = model.cast_rays(o, d)[0]
    ok = np.isfinite(t)
    pts_T = o[ok] + t[ok, None] * d[ok] / np.linalg.norm(d[ok], axis=1)[:, None]
    pts_T += 0.0005 * rng.standard_normal(pts_T.shape)
    return frames.apply(frames.transform_inv(T_TRUE), pts_T)


def _start(dp, dth):
    return frames.transform(T_TRUE[:3, :3] @ frames.exp_so3(dth), T_TRUE[:3, 3] + np.asarray(dp, float))


def test_batched_matches_equal_each_match_alone(featured):
    rng = np.random.default_rng(3)
    pts = _scan(featured, rng)
    starts = [_start((0.01, -0.008, 0.004), (0.01, -0.02, 0.03)),   # converges in a few iterations
              _start((-0.02, 0.015, -0.01), (-0.02, 0.01, -0.04)),  # converges in more
              _start((0.0, 0.0, 0.4), (0.0, 0.0, 0.0)),             # nothing within the gate: fails at once
              _start((0.003, 0.002, 0.0), (0.0, 0.0, 0.005))]
    kw = {"sigma_m": 0.0005, "max_iter": 20}
    batch = match_scans(featured, pts, starts, **kw)
    alone = [match_scan(featured, pts, T, **kw) for T in starts]
    assert [r.converged for r in batch] == [True, True, False, True], [r.reason for r in batch]
    assert len({r.iterations for r in batch}) >= 3  # the matches stop at different iterations
    for b, a in zip(batch, alone):
        assert (b.reason, b.iterations, b.n_inliers, b.n_points) == (a.reason, a.iterations, a.n_inliers, a.n_points)
        for f in ("T_TB", "info", "eigvals"):
            assert np.array_equal(getattr(b, f), getattr(a, f)), f
        assert np.array_equal([b.rms_m, b.gate_m], [a.rms_m, a.gate_m], equal_nan=True)


def test_one_closest_point_query_per_iteration(featured):
    rng = np.random.default_rng(4)
    pts = _scan(featured, rng, n=400)
    starts = [_start((0.01 * k, -0.005 * k, 0.002), (0.0, 0.01, -0.01 * k)) for k in range(4)]
    counted = CountingModel(featured)
    res = match_scans(counted, pts, starts)
    assert all(r.converged for r in res), [r.reason for r in res]
    assert counted.calls == max(r.iterations for r in res)  # not their sum
    assert counted.points == len(pts) * sum(r.iterations for r in res)


def test_no_starts_and_bad_starts(featured):
    pts = np.zeros((100, 3))
    assert match_scans(featured, pts, []) == []
    with pytest.raises(ValueError, match="T_TB0"):
        match_scans(featured, pts, [np.eye(4), np.full((4, 4), np.nan)])
    few = match_scans(featured, np.zeros((20, 3)), [np.eye(4), np.eye(4)])
    assert all(not r.converged and "too few points" in r.reason for r in few)
