"""detect.plane_reference (normal equations from moments) against a per-cell least-squares fit."""

from __future__ import annotations

import numpy as np

from evnav.geometry.shape import ShapeModel
from evnav.inspection.cells import cell_grid
from evnav.inspection.detect import plane_reference, tangent_basis


def test_plane_reference_equals_a_per_cell_weighted_least_squares_fit():
    # a tilted 0.2 m plate far from the origin (the moments are centred; the fit must not lose digits)
    v = np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 0.2, 0], [0, 0.2, 0.0]]) @ np.array(
        [[1, 0, 0], [0, 0.8, 0.6], [0, -0.6, 0.8]]) + [3.0, -2.0, 9.0]
    model = ShapeModel(v, [[0, 1, 2], [0, 2, 3]])
    grid = cell_grid(model, np.arange(2), 0.005)
    rng = np.random.default_rng(2)
    mean = 1e-3 + 2e-3 * (grid.centre_T - grid.centre_T[0]) @ [0.3, -0.2, 0.1] + rng.normal(0, 2e-5, grid.n)
    mean[rng.uniform(size=grid.n) < 0.1] = np.nan
    weight = np.where(rng.uniform(size=grid.n) < 0.2, 0.0, rng.uniform(0.5, 2.0, grid.n))
    r = 0.03
    val, grad, rms = plane_reference(grid, mean, weight, r)
    e1, e2 = tangent_basis(grid.normal_T)
    src = np.flatnonzero((weight > 0) & np.isfinite(mean))
    checked = 0
    for i in np.flatnonzero(np.isfinite(mean))[::7]:
        j = src[np.linalg.norm(grid.centre_T[src] - grid.centre_T[i], axis=1) <= r]
        if len(j) < 6:
            assert np.isnan(val[i])
            continue
        d = grid.centre_T[j] - grid.centre_T[i]
        X = np.column_stack([np.ones(len(j)), d @ e1[i], d @ e2[i]])
        sw = np.sqrt(weight[j])
        x = np.linalg.lstsq(X * sw[:, None], mean[j] * sw, rcond=None)[0]
        e = mean[j] - X @ x
        want_rms = np.sqrt(np.sum(weight[j] * e**2) / np.sum(weight[j]) * len(j) / (len(j) - 3))
        assert abs(val[i] - x[0]) < 1e-12
        np.testing.assert_allclose(grad[i], x[1] * e1[i] + x[2] * e2[i], atol=1e-10)
        assert abs(rms[i] - want_rms) < 1e-9 * max(want_rms, 1e-6) + 1e-12
        checked += 1
    assert checked > 100
