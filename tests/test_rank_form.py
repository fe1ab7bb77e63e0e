"""The accelerometer update (``updates.kalman_update3``: floats for the 3x3 innovation covariance,
rank-3 covariance corrections) against the dense Joseph form and reset.

The truth is written out here from the textbook products (Simon 2006, sec. 7.1, Joseph form with
correlated noise; Solà 2017, eq. 287, reset ``G P G^T``), on random SPD covariances with scales from
micrometres to decimetres, with and without the noise correlation ``M``.
"""

import numpy as np
import pytest

from evnav.frames import skew
from evnav.messages import IDX_BA, IDX_TH, N_ERR
from evnav.nav import strapdown as sd
from evnav.nav.updates import _kalman_update, kalman_update3

N = N_ERR + 6 + 12  # the navigator's filter: 15, six fix-error, twelve thrust-scale states
S_IDX = slice(N_ERR + 6, N)


def _problem(rng, with_m):
    """Random joint covariance of ``[dx; v]`` (so that ``P``, ``M``, ``R`` are consistent), ``H``, ``y``."""
    scales = 10.0 ** rng.uniform(-6, -1, N + 3)
    A = rng.standard_normal((N + 3, N + 3))
    J = (A @ A.T / (N + 3) + 0.1 * np.eye(N + 3)) * np.outer(scales, scales)
    P, M, R = J[:N, :N], J[:N, N:], J[N:, N:]
    H = np.zeros((3, N))
    H[:, IDX_BA] = np.eye(3)
    H[:, S_IDX] = rng.standard_normal((3, 12)) * 1e-3
    M = M if with_m else None
    C = P @ H.T + (0.0 if M is None else M)
    S = H @ C + (0.0 if M is None else (H @ M).T) + R
    y = np.linalg.cholesky(0.5 * (S + S.T)) @ rng.standard_normal(3) * 0.3  # inside the gate
    return P, M, R, H, y


def _dense_truth(P, M, R, H, y):
    """Joseph form with correlation, then the reset, as n x n products."""
    C = P @ H.T + (0.0 if M is None else M)
    S = H @ C + (0.0 if M is None else (H @ M).T) + R
    K = C @ np.linalg.inv(S)
    dx = K @ y
    IKH = np.eye(N) - K @ H
    Pj = IKH @ P @ IKH.T + K @ R @ K.T
    if M is not None:
        Pj = Pj - IKH @ M @ K.T - K @ M.T @ IKH.T
    G = np.eye(N)
    G[IDX_TH, IDX_TH] -= 0.5 * skew(dx[IDX_TH])
    return G @ Pj @ G.T, G @ IKH, dx


@pytest.mark.parametrize("with_m", [False, True])
def test_rank_form_equals_dense_joseph_and_reset(with_m):
    rng = np.random.default_rng(7)
    x0 = sd.NominalState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    worst_p = worst_a = 0.0
    for _ in range(50):
        P, M, R, H, y = _problem(rng, with_m)
        P_true, A_true, dx_true = _dense_truth(P, M, R, H, y)
        P_in = P.copy()
        _, P_r, rep, A_r = kalman_update3(x0, P, y, H, R, 0.9999, np.zeros((N, 3)) if M is None else M)
        _, P_d, _, A_d = _kalman_update(x0, P, y, H, R, 0.9999, M)
        assert rep["accepted"]
        nis_true = float(y @ np.linalg.solve(rep["S"], y))
        assert abs(rep["nis"] - nis_true) < 1e-12 * nis_true
        assert np.array_equal(P, P_in)  # the prior is not written to
        np.testing.assert_allclose(rep["dx"], dx_true, rtol=1e-10, atol=0.0)
        # each element against the scale sqrt(P_ii P_jj) of the prior: the rank form subtracts from P,
        # so its rounding is relative to the prior (against the posterior it is that times the ratio
        # of prior to posterior variance, ~1e-8 on these draws; the Joseph products avoid that)
        d = np.sqrt(np.diag(P))
        for P_x in (P_r, P_d):
            worst_p = max(worst_p, np.max(np.abs(P_x - P_true) / np.outer(d, d)))
        assert np.linalg.norm(P_r - P_true) < 1e-12 * np.linalg.norm(P_true)
        assert np.array_equal(P_r, P_r.T)
        d_post = np.sqrt(np.diag(P_true))
        assert np.all(np.linalg.eigvalsh(P_r / np.outer(d_post, d_post)) > 0.0)
        # A's elements scale as sigma_i / sigma_j (prior): compare them scaled so
        sc = np.outer(d, 1.0 / d)
        worst_a = max(worst_a, np.max(np.abs(A_r - A_true) / sc), np.max(np.abs(A_d - A_true) / sc))
    assert worst_p < 1e-10  # the textbook products themselves err by ~1e-11 here with M
    assert worst_a < 1e-12


def test_update3_refuses_what_the_dense_update_refuses():
    """A non-positive-definite ``S`` raises LinAlgError as ``np.linalg.cholesky`` does; an innovation
    beyond the gate is gated with the NIS of the dense update."""
    rng = np.random.default_rng(11)
    x0 = sd.NominalState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    P, M, R, H, y = _problem(rng, True)
    with pytest.raises(np.linalg.LinAlgError):
        kalman_update3(x0, P, y, H, -10.0 * R - np.eye(3), 0.9999, M)
    _, P_g, rep, A = kalman_update3(x0, P, 100.0 * y / np.sqrt(np.sum(y * y)) * 1e3, H, R, 0.9999, M)
    _, _, rep_d, _ = _kalman_update(x0, P, 100.0 * y / np.sqrt(np.sum(y * y)) * 1e3, H, R, 0.9999, M)
    assert not rep["accepted"] and not rep_d["accepted"] and A is None and P_g is P
    assert abs(rep["nis"] - rep_d["nis"]) < 1e-10 * rep_d["nis"]
