"""The sparse covariance block (nav/cov_block.py) against the dense textbook ``Phi P Phi^T + Q``.

The truth is the dense product with the whole ``Phi`` and ``Q`` written out (rows ``a`` random, ``rho I``
on the fix-error states, identity elsewhere), on random SPD covariances with scales from micrometres
to decimetres; and the filter's block against the same dense product of its own ``Phi``.
"""

import math

import numpy as np
import pytest

from evnav.messages import N_ERR, ImuSample
from evnav.nav import cov_block as cb
from evnav.nav import strapdown as sd
from evnav.nav.eskf import ErrorStateEKF, ProcessNoise
from evnav.nav.transition import _transition

N = N_ERR + 6 + 12  # the navigator's filter: 15, six fix-error, twelve thrust-scale states
B = slice(N_ERR, N_ERR + 6)


def _spd(rng, n, lo=-6, hi=-1):
    scales = 10.0 ** rng.uniform(lo, hi, n)
    A = rng.standard_normal((n, n))
    return (A @ A.T / n + 0.1 * np.eye(n)) * np.outer(scales, scales)


def _dense(P, Phi_a, Q15, B, rho, Qb):
    n = P.shape[0]
    Phi, Q = np.eye(n), np.zeros((n, n))
    Phi[:9] = Phi_a
    Q[:N_ERR, :N_ERR] = Q15
    if B.start != B.stop:
        i = np.arange(B.start, B.stop)
        Phi[i, i] = rho
        Q[i, i] = Qb
    return Phi @ P @ Phi.T + Q, Phi


@pytest.mark.parametrize("n, fix", [(N, True), (N_ERR + 6, True), (N_ERR + 12, False), (N_ERR, False)])
def test_sparse_block_equals_dense_product(n, fix):
    rng = np.random.default_rng(3)
    Bs = B if fix else slice(N_ERR, N_ERR)
    for _ in range(50):
        P = _spd(rng, n)
        P = 0.5 * (P + P.T)
        Phi_a = rng.standard_normal((9, n)) * 10.0 ** rng.uniform(-3, 0, (9, n))
        Phi_a[:, :9] += np.eye(9)
        Q15 = _spd(rng, N_ERR, -9, -4)
        Q15 = 0.5 * (Q15 + Q15.T)
        rho = math.exp(-rng.uniform(0.0, 0.5))
        Qb = (1.0 - rho * rho) * 10.0 ** rng.uniform(-6, -4, 6)
        P_in = P.copy()
        got = cb.propagate(P, Phi_a, Q15, Bs, rho, Qb)
        want, Phi = _dense(P, Phi_a, Q15, Bs, rho, Qb)
        assert np.array_equal(P, P_in)  # the prior is not written to
        assert np.array_equal(got, got.T)
        d = np.sqrt(np.diag(want))
        assert np.max(np.abs(got - want) / np.outer(d, d)) < 1e-12
        c = rng.standard_normal((n, 3)) * 1e-4
        np.testing.assert_allclose(cb.propagate_cross(c, Phi_a, Bs, rho), Phi @ c, rtol=1e-12, atol=1e-20)


def test_filter_block_equals_dense_product_of_its_transition():
    """One block of the navigator's filter (33 states, thrust prediction) against the dense
    ``Phi P Phi^T + Q`` built from :func:`_transition` and the first-order fix-error transition."""
    rng = np.random.default_rng(5)
    n_thr, dt, n = 12, 0.01, 1.1e-3
    noise = ProcessNoise(sigma_g=1e-4, sigma_a=1e-3, sigma_bg=1e-6, sigma_ba=1e-5, q_acc=1e-5)
    x0 = sd.NominalState.from_arrays(0.0, [0.5, -0.2, 0.3], [1e-3, 2e-3, -1e-3], [0.9, 0.1, -0.3, 0.2],
                                     [1e-4, 0.0, -2e-4], [1e-5, -1e-5, 2e-5])
    P15 = _spd(rng, N_ERR, -5, -2)
    ekf = ErrorStateEKF(x0, 0.5 * (P15 + P15.T), n, noise, n_thrusters=n_thr)
    P0 = ekf._P.copy()
    F = rng.uniform(0.0, 0.02, (3, n_thr))  # every thruster firing a little
    omega, f_m = np.array([0.01, -0.02, 0.015]), np.array([0.0, 0.01, 0.0])
    for i in range(10):
        ekf.predict(ImuSample(t=(i + 1) * dt, dt=dt, omega_IB_B=omega, f_B=f_m), f_thr_B=F)
    # the dense truth: the block's mean rate and force, the state at its start (ErrorStateEKF.predict)
    T = 10 * dt
    th = (omega - x0.b_g) * T
    f_cmd = F.sum(axis=1)
    f_sq = float(np.sum(F * F))
    qs2 = noise.sensed_psd(f_sq)
    Phi15, Qd, Gam, Cm = _transition(x0, n, T, *th, *f_cmd, noise, noise.q_acc**2 + qs2)
    Phi, Q = np.eye(ekf._nx), np.zeros((ekf._nx, ekf._nx))
    Phi[:N_ERR, :N_ERR], Q[:N_ERR, :N_ERR] = Phi15, Qd
    rho = math.exp(-np.linalg.norm(ekf.x.p_O - x0.p_O) / 0.5)
    i = np.arange(N_ERR, N_ERR + 6)
    Phi[i, i] = rho
    Q[i, i] = (1.0 - rho * rho) * ekf._fix_var
    Phi[0:6, N_ERR + 6:] = Gam @ Cm @ F
    want = Phi @ P0 @ Phi.T + Q
    got = ekf._P
    d = np.sqrt(np.diag(want))
    assert np.max(np.abs(got - want) / np.outer(d, d)) < 1e-10
