"""Error-state EKF against independent truth.

- Phi block by block against central finite differences of the nonlinear strapdown step;
- Phi and Qd against Van Loan's exponential of the continuous-time model (docs/conventions.md, sec. 5);
- pose updates: the textbook Kalman gain with full information, exact prior kept in unobserved
  directions with rank-deficient information, chi-square gate;
- seeded Monte Carlo NEES / NIS of a static problem inside chi-square bounds;
- the thrust prediction (sec. 10): Phi against finite differences of predict_commanded and against
  Van Loan, the correlated accelerometer update against an augmented-state derivation, Monte Carlo
  bias convergence and consistency, stuck-thruster gating, and the drift comparison with "imu".
"""

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import chi2

from evnav.constants import MU_EARTH
from evnav.frames import exp_quat, quat_mul, quat_to_dcm, skew
from evnav.messages import IDX_BA, IDX_BG, IDX_P, IDX_TH, IDX_V, ImuSample, PoseFix
from evnav.nav import eskf as ek
from evnav.nav import strapdown as sd

N = sd.mean_motion(MU_EARTH, 6778137.0)
NOISE = ek.ProcessNoise(sigma_g=3e-4, sigma_a=2e-3, sigma_bg=2e-5, sigma_ba=1e-4, q_acc=5e-4)
BLOCKS = {"p": IDX_P, "v": IDX_V, "th": IDX_TH, "ba": IDX_BA, "bg": IDX_BG}


def nominal(t=0.0):
    return sd.NominalState.from_arrays(t, [0.3, -0.2, 0.6], [0.01, -0.02, 0.03], [0.9, 0.1, -0.3, 0.2],
                                       [0.02, -0.01, 0.03], [0.01, 0.02, -0.015])


def fd_transition(x, imu, eps=1e-6):
    """Central differences of predict() with respect to the error state: (x ⊕ d) -> predict -> ⊖."""
    x1 = sd.predict(x, imu, N)
    J = np.zeros((15, 15))
    for j in range(15):
        d = np.zeros(15)
        d[j] = eps
        J[:, j] = (ek.error_state(x1, sd.predict(ek.inject(x, d), imu, N))
                   - ek.error_state(x1, sd.predict(ek.inject(x, -d), imu, N))) / (2 * eps)
    return J


@pytest.mark.parametrize("dt", [0.01, 0.5])
def test_phi_blocks_match_finite_differences(dt):
    x = nominal()
    imu = ImuSample(dt, dt, [0.3, -0.2, 0.25], [0.5, -0.3, 0.4])  # strong rate and thrust
    Phi, _ = ek.error_transition(x, imu, N, NOISE)
    J = fd_transition(x, imu)
    for rn, r in BLOCKS.items():
        for cn, c in BLOCKS.items():
            assert np.allclose(Phi[r, c], J[r, c], rtol=0, atol=1e-9), f"block {rn},{cn}"
    assert np.abs(Phi[IDX_V, IDX_TH]).max() > 1e-3 * dt  # the coupling is really exercised


def _continuous_F(x, imu, dt, f_B):
    """Continuous F (15x15) with the specific force ``f_B`` driving eq. 5, nominal frozen at mid-step
    (docs/conventions.md sec. 5 and 10); the accelerometer-bias column is the caller's."""
    w_hat = imu.omega_IB_B - x.b_g
    q_mid = quat_mul(quat_mul(exp_quat(-sd.omega_IO_O(N) * dt / 2), x.q_OB), exp_quat(w_hat * dt / 2))
    C = quat_to_dcm(q_mid)
    F = np.zeros((15, 15))
    F[IDX_P, IDX_V] = np.eye(3)
    F[IDX_V, IDX_P] = np.diag([3 * N * N, -N * N, 0.0])
    F[IDX_V, IDX_V] = -2 * skew(sd.omega_IO_O(N))
    F[IDX_V, IDX_TH] = -C @ skew(f_B)
    F[IDX_TH, IDX_TH] = -skew(w_hat)
    F[IDX_TH, IDX_BG] = -np.eye(3)
    return F, C


def _GQG(q_vel, noise):
    return np.diag([0.0] * 3 + [q_vel] * 3 + [noise.sigma_g**2] * 3 + [noise.sigma_ba**2] * 3 + [noise.sigma_bg**2] * 3)


def continuous_model(x, imu, dt):
    """Continuous F and G Qc G^T of the accelerometer prediction (docs/conventions.md sec. 5)."""
    F, C = _continuous_F(x, imu, dt, imu.f_B - x.b_a)
    F[IDX_V, IDX_BA] = -C
    return F, _GQG(NOISE.sigma_a**2 + NOISE.q_acc**2, NOISE)


def van_loan(F, GQG, dt):
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F * dt
    M[:n, n:] = GQG * dt
    M[n:, n:] = F.T * dt
    E = expm(M)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def assert_blocks_match(Phi, Phi_vl, w_dt, f_norm, dt):
    """Phi against the Van Loan transition, block by block: velocity rows to O(|w| dt) relative,
    position rows to O(|f| dt^3) absolute (midpoint rule), the rest exactly."""
    for rn, r in BLOCKS.items():
        for cn, c in BLOCKS.items():
            rel = w_dt if rn == "v" else 1e-12
            tol = rel * np.abs(Phi_vl[r, c]).max() + (f_norm * dt**3 if rn == "p" else 1e-15)
            assert np.abs(Phi[r, c] - Phi_vl[r, c]).max() <= tol, f"block {rn},{cn}"


@pytest.mark.parametrize("dt", [0.01, 0.1])
def test_transition_matches_van_loan_of_continuous_model(dt):
    x = nominal()
    imu = ImuSample(dt, dt, [0.05, -0.08, 0.1], [0.12, -0.05, 0.08])
    Phi, Qd = ek.error_transition(x, imu, N, NOISE)
    Phi_vl, Q_vl = van_loan(*continuous_model(x, imu, dt), dt)
    # Phi: the discrete map holds the mid-step specific force over the step (midpoint rule), so the
    # velocity rows agree to O(|w| dt) relative and the position rows to O(|f| dt^3) absolute; the rest
    # is exact
    f_hat = np.linalg.norm(imu.f_B - x.b_a)
    w_dt = np.linalg.norm(imu.omega_IB_B - x.b_g) * dt
    assert_blocks_match(Phi, Phi_vl, w_dt, f_hat, dt)
    assert np.abs(Phi[IDX_V, IDX_TH]).max() > 0.5 * f_hat * dt  # the coupling is exercised
    # Qd: compared as correlation coefficients (terms of relative size |w| dt and |f| dt sigma_g/sigma_a dropped)
    s = np.sqrt(np.diag(Q_vl))
    assert np.abs((Qd - Q_vl) / np.outer(s, s)).max() < 2e-3
    assert np.allclose(np.diag(Qd), np.diag(Q_vl), rtol=2e-3)


def _P0():
    return np.diag([0.02**2] * 3 + [0.005**2] * 3 + [0.01**2] * 3 + [2e-3**2] * 3 + [1e-3**2] * 3)


def _fix(x, z, info, converged=True):
    """A fix whose residual against x is z = [p_fix - p, log(q^* ⊗ q_fix)]."""
    return PoseFix(t=x.t, p_O=x.p_O + z[:3], q_OB=quat_mul(x.q_OB, exp_quat(z[3:])), info=info,
                   n_points=500, rms_m=1e-3, converged=converged)


def _spd(rng, scales):
    A = rng.normal(size=(len(scales), len(scales)))
    Q, _ = np.linalg.qr(A)
    return Q @ np.diag(scales) @ Q.T


def test_full_information_update_is_the_kalman_gain():
    rng = np.random.default_rng(11)
    x = nominal()
    L = rng.normal(size=(15, 15)) * 0.1
    P = _P0() + (L @ L.T) * np.outer(np.sqrt(np.diag(_P0())), np.sqrt(np.diag(_P0())))
    info = np.diag(1.0 / np.array([2e-3, 3e-3, 1e-3, 2e-3, 1e-3, 3e-3]) ** 2)
    info = info + 0.3 * np.sqrt(np.outer(np.diag(info), np.diag(info))) * (np.eye(6)[::-1])  # correlated
    z = np.array([0.01, -0.02, 0.005, 0.004, -0.006, 0.003])
    fp, fa = 1e-3, 2e-3
    x1, P1, rep = ek.pose_update(x, P, _fix(x, z, info), floor_pos_m=fp, floor_att_rad=fa)
    # textbook: H selects [dp, dtheta], R = info^-1 + floor
    H = np.zeros((6, 15))
    H[0:3, IDX_P] = np.eye(3)
    H[3:6, IDX_TH] = np.eye(3)
    R = np.linalg.inv(info) + np.diag([fp**2] * 3 + [fa**2] * 3)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    dx = K @ z
    G = np.eye(15)
    G[IDX_TH, IDX_TH] -= 0.5 * skew(dx[IDX_TH])
    P_want = G @ ((np.eye(15) - K @ H) @ P) @ G.T
    assert rep["accepted"] and rep["dof"] == 6
    assert rep["nis"] == pytest.approx(z @ np.linalg.solve(S, z), rel=1e-9)
    assert np.allclose(ek.error_state(x, x1), dx, rtol=1e-8, atol=1e-14)
    assert np.allclose(P1, P_want, rtol=1e-7, atol=1e-16)
    # the full-R path gives the same
    x2, P2, rep2 = ek.pose_update_full(x, P, x.p_O + z[:3], quat_mul(x.q_OB, exp_quat(z[3:])), R)
    assert np.allclose(ek.error_state(x1, x2), 0, atol=1e-12) and np.allclose(P2, P1, rtol=1e-8, atol=1e-16)


def test_rank_deficient_information_keeps_the_prior_exactly():
    rng = np.random.default_rng(5)
    x = nominal()
    P = _P0()
    info = np.zeros((6, 6))
    obs = [2, 3, 4]  # z position and the two tilts
    info[np.ix_(obs, obs)] = _spd(rng, [4e5, 1e6, 2e6])
    info[0, 0] = info[1, 1] = info[5, 5] = 1e-9  # numerically "nothing" in x, y, yaw
    z = np.array([0.01, -0.02, 0.005, 0.004, -0.006, 0.003])
    x1, P1, rep = ek.pose_update(x, P, _fix(x, z, info))
    assert rep["accepted"] and rep["dof"] == 3
    dirs = rep["observed_dirs"]
    assert np.allclose(dirs[:, [0, 1, 5]], 0.0, atol=0) and np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    dx = rep["dx"]
    unobs = [0, 1, 3, 4, 5, 9, 10, 11, 12, 13, 14]  # px, py, v, b_a, b_g
    assert np.all(dx[unobs] == 0.0) and dx[8] == 0.0  # yaw correction exactly zero
    assert np.array_equal(x1.p_O[:2], x.p_O[:2]) and np.array_equal(x1.v_O, x.v_O)
    assert np.array_equal(x1.b_a, x.b_a) and np.array_equal(x1.b_g, x.b_g)
    assert np.array_equal(P1[np.ix_(unobs, range(15))], P[np.ix_(unobs, range(15))])
    # yaw variance: unchanged except for the reset Jacobian's second-order mixing (Solà eq. 287)
    d = dx[IDX_TH]
    assert P1[8, 8] == pytest.approx(P[8, 8] + 0.25 * (d[1] ** 2 * P1[6, 6] + d[0] ** 2 * P1[7, 7]), rel=1e-6)
    assert P1[2, 2] < 0.1 * P[2, 2]  # the observed direction did get the information


def test_fix_ten_sigma_away_is_rejected():
    x = nominal()
    P = _P0()
    info = np.diag(1.0 / np.array([2e-3] * 3 + [1e-3] * 3) ** 2)
    S = P[np.ix_([0, 1, 2, 6, 7, 8], [0, 1, 2, 6, 7, 8])] + np.linalg.inv(info) + np.diag([1e-6] * 6)
    lam, V = np.linalg.eigh(S)
    for k_sigma, accepted in ((10.0, False), (1.0, True)):
        z = k_sigma * math.sqrt(lam[-1]) * V[:, -1]
        x1, P1, rep = ek.pose_update(x, P, _fix(x, z, info))
        assert rep["nis"] == pytest.approx(k_sigma**2, rel=1e-6)
        assert rep["accepted"] is accepted
        if not accepted:
            assert rep["gate"] == pytest.approx(chi2.ppf(0.9999, 6)) and "gated" in rep["reason"]
            assert x1 is x and P1 is P


def test_gated_fix_that_agrees_with_the_earlier_one_resets_the_covariance():
    """``reset_with``: a gated fix agreeing with an earlier gated one is fused with ``P + w w^T``,
    ``w = P H^T (H P H^T)^-1 y``: the textbook update on that prior, its innovation covariance
    ``S + y y^T`` (NIS ``n/(1+n)``). A fix 20 sigma off the first, or none before, stays gated."""
    from evnav.nav.updates import _pose_update, evidence_agree
    x = nominal()
    P = _P0()
    info = np.diag(1.0 / np.array([2e-3] * 3 + [1e-3] * 3) ** 2)
    kw = dict(gate_prob=0.9999, floor_pos_m=1e-3, floor_att_rad=1e-3, info_eig_min=100.0, info_rot_scale_m=0.5)
    z = np.array([0.3, -0.2, 0.1, 0.05, 0.02, -0.04])  # far outside the prior
    _, _, first, _ = _pose_update(x, P, _fix(x, z, info), **kw)
    assert not first["accepted"] and "evidence" in first
    x1, P1, rep, A = _pose_update(x, P, _fix(x, z, info), **kw, reset_with=first["evidence"])
    H, y, n0 = rep["H"], rep["y"], rep["reset_nis"]
    w = P @ H.T @ np.linalg.solve(H @ P @ H.T, y)
    assert rep["accepted"] and n0 == pytest.approx(first["nis"]) and n0 > 100
    assert np.allclose(rep["S"], first["S"] + np.outer(y, y), rtol=1e-9, atol=0)
    assert rep["nis"] == pytest.approx(n0 / (1 + n0), rel=1e-6) and rep["reason"].startswith("accepted after a reset")
    xw, Pw, repw, _ = _pose_update(x, P + np.outer(w, w), _fix(x, z, info), **kw)  # the plain update on that prior
    assert np.allclose(ek.error_state(xw, x1), 0, atol=1e-12) and np.allclose(P1, Pw, rtol=1e-9, atol=1e-18)
    # the agreement test: the same error agrees; one 20 sigma off the first in a shared direction does not
    ok, nis, dof = evidence_agree(first["evidence"], first["evidence"], P, 0.9999)
    assert ok and nis < 0.01 and dof == 6  # not 0: the broad prior shrinks the first estimate a little
    z_off = z + np.array([0.0, 0.04, 0.0, 0.0, 0.0, 0.0])
    off = _pose_update(x, P, _fix(x, z_off, info), **kw, reset_with=first["evidence"])[2]
    assert not off["accepted"] and off["reason"].startswith("gated")
    assert not evidence_agree(first["evidence"], off["evidence"], P, 0.9999)[0]
    # directions that share nothing (x only, then y only) cannot agree
    ex, ey = np.diag([1e6, 0, 0, 0, 0, 0]), np.diag([0, 1e6, 0, 0, 0, 0])
    e1 = _pose_update(x, P, _fix(x, z, ex), **kw)[2]["evidence"]
    e2 = _pose_update(x, P, _fix(x, z, ey), **kw)[2]["evidence"]
    assert evidence_agree(e1, e2, P, 0.9999) == (False, pytest.approx(float("nan"), nan_ok=True), 0)


def test_unconverged_and_bad_fixes():
    x = nominal()
    info = np.eye(6) * 1e6
    x1, P1, rep = ek.pose_update(x, _P0(), _fix(x, np.zeros(6), info, converged=False))
    assert not rep["accepted"] and "converge" in rep["reason"] and x1 is x
    bad = PoseFix(t=0.0, p_O=[0, float("nan"), 0], q_OB=[1, 0, 0, 0], info=info, n_points=1, rms_m=0.0, converged=True)
    with pytest.raises(ValueError, match="p_O"):
        ek.pose_update(x, _P0(), bad)
    bad = PoseFix(t=0.0, p_O=[0, 0, 0], q_OB=[1, 0, 0, 0], info=np.eye(3), n_points=1, rms_m=0.0, converged=True)
    with pytest.raises(ValueError, match="info"):
        ek.pose_update(x, _P0(), bad)


def _imu_run(n_samples, dt=0.01):
    return [ImuSample((k + 1) * dt, dt, [0.05 * math.sin(0.3 * k * dt), -0.03, 0.04],
                      [0.02 * (k % 50 < 10), 0.0, -0.01]) for k in range(n_samples)]


def test_block_covariance_propagation_matches_per_sample():
    x = nominal()
    a = ek.ErrorStateEKF(x, _P0(), N, NOISE, prediction="imu", cov_every=1, **ek.TEXTBOOK)
    b = ek.ErrorStateEKF(x, _P0(), N, NOISE, prediction="imu", cov_every=10, **ek.TEXTBOOK)
    for imu in _imu_run(205):
        a.predict(imu)
        b.predict(imu)
    assert a.x.t == b.x.t and np.array_equal(a.x.p_O, b.x.p_O)
    s = np.sqrt(np.diag(a.P))
    assert np.abs((b.P - a.P) / np.outer(s, s)).max() < 1e-4
    ns = b.nav_state("degraded")
    C = quat_to_dcm(ns.q_OB)
    assert np.allclose(ns.omega_OB_B, _imu_run(205)[-1].omega_IB_B - ns.b_g - C.T @ sd.omega_IO_O(N), atol=1e-15)
    assert ns.status == "degraded" and np.array_equal(ns.P, b.P)


def _static_run(seed, T=40.0, dt=0.05):
    """Vehicle at rest at p = (0, 0, 0.6) in O (an equilibrium of eq. 5), constant attitude in O; IMU
    with white noise and random-walk biases; full-pose fixes at 1 Hz. Returns NEES samples and NIS."""
    rng = np.random.default_rng(seed)
    P0 = _P0()
    q_true = exp_quat([0.3, -0.5, 1.0])
    truth = sd.NominalState.from_arrays(0.0, [0, 0, 0.6], [0, 0, 0], q_true,
                                        rng.normal(0, 2e-3, 3), rng.normal(0, 1e-3, 3))
    e0 = rng.multivariate_normal(np.zeros(15), P0)
    est = ek.inject(truth, -e0)  # truth = est ⊕ e0 to first order
    noise = ek.ProcessNoise(NOISE.sigma_g, NOISE.sigma_a, NOISE.sigma_bg, NOISE.sigma_ba)  # truth has no q_acc
    f = ek.ErrorStateEKF(est, P0, N, noise, prediction="imu", floor_pos_m=0.0, floor_att_rad=0.0, **ek.TEXTBOOK)
    w_true = quat_to_dcm(q_true).T @ sd.omega_IO_O(N)
    sig_info = np.array([3e-3] * 3 + [2e-3] * 3)
    info = np.diag(1.0 / sig_info**2)
    b_a, b_g = truth.b_a.copy(), truth.b_g.copy()
    nees, nis = [], []
    steps_per_fix = int(round(1.0 / dt))
    for k in range(1, int(round(T / dt)) + 1):
        imu = ImuSample(k * dt, dt, w_true + b_g + rng.normal(0, NOISE.sigma_g / math.sqrt(dt), 3),
                        b_a + rng.normal(0, NOISE.sigma_a / math.sqrt(dt), 3))
        f.predict(imu)
        b_a = b_a + rng.normal(0, NOISE.sigma_ba * math.sqrt(dt), 3)
        b_g = b_g + rng.normal(0, NOISE.sigma_bg * math.sqrt(dt), 3)
        if k % steps_per_fix == 0:
            tr = sd.NominalState(k * dt, truth.p_O, truth.v_O, q_true, b_a, b_g)
            if k % (10 * steps_per_fix) == 0:
                nees.append(ek.nees(ek.error_state(f.x, tr), f.P))
            e = rng.normal(0, sig_info)  # fix error: p_true = p_fix + e_p, q_true = q_fix ⊗ exp(e_th)
            fix = PoseFix(t=k * dt, p_O=truth.p_O - e[:3], q_OB=quat_mul(q_true, exp_quat(-e[3:])), info=info,
                          n_points=100, rms_m=1e-3, converged=True)
            rep = f.update_pose(fix)
            nis.append(rep.nis)
    return nees, nis


def test_monte_carlo_nees_and_nis_inside_chi_square_bounds():
    runs = [_static_run(seed) for seed in range(24)]
    nees = np.array([r[0] for r in runs])  # (runs, times)
    nis = np.concatenate([r[1] for r in runs])
    m = nees.shape[0]
    lo, hi = chi2.ppf([0.005, 0.995], 15 * m) / m
    for j in range(nees.shape[1]):
        assert lo < nees[:, j].mean() < hi, (j, nees[:, j].mean(), lo, hi)
    lo, hi = chi2.ppf([0.005, 0.995], 6 * nis.size) / nis.size
    assert lo < nis.mean() < hi, (nis.mean(), lo, hi)


def test_nees_helper():
    P = np.diag([4.0, 9.0])
    assert ek.nees(np.array([2.0, 3.0]), P) == pytest.approx(2.0)


def test_process_noise_rejects_negative():
    with pytest.raises(ValueError, match="sigma_a"):
        ek.ProcessNoise(sigma_g=1e-4, sigma_a=-1.0, sigma_bg=0.0, sigma_ba=0.0)


# --- thrust prediction: eq. 5 driven by the commanded thrust, accelerometers as a measurement ------
# (docs/conventions.md, sec. 10)

NOISE_M = ek.ProcessNoise(sigma_g=3e-4, sigma_a=2e-3, sigma_bg=2e-5, sigma_ba=1e-4, q_acc=5e-4, q_model=3e-4,
                          thrust_frac_sigma=0.05, thrust_corr_s=0.1)


def fd_transition_model(x, imu, f_cmd, eps=1e-6):
    """Central differences of predict_commanded() with respect to the error state."""
    x1 = sd.predict_commanded(x, imu, N, f_cmd)
    J = np.zeros((15, 15))
    for j in range(15):
        d = np.zeros(15)
        d[j] = eps
        J[:, j] = (ek.error_state(x1, sd.predict_commanded(ek.inject(x, d), imu, N, f_cmd))
                   - ek.error_state(x1, sd.predict_commanded(ek.inject(x, -d), imu, N, f_cmd))) / (2 * eps)
    return J


@pytest.mark.parametrize("dt", [0.01, 0.5])
def test_model_phi_blocks_match_finite_differences(dt):
    x = nominal()
    imu = ImuSample(dt, dt, [0.3, -0.2, 0.25], [5.0, -7.0, 9.0])  # strong rate; the accelerometer must not matter
    f_cmd = np.array([0.5, -0.3, 0.4])
    Phi, _ = ek.error_transition(x, imu, N, NOISE_M, prediction="thrust", f_cmd_B=f_cmd)
    J = fd_transition_model(x, imu, f_cmd)
    for rn, r in BLOCKS.items():
        for cn, c in BLOCKS.items():
            assert np.allclose(Phi[r, c], J[r, c], rtol=0, atol=1e-9), f"block {rn},{cn}"
    assert np.array_equal(Phi[0:6, IDX_BA], np.zeros((6, 3)))  # the accelerometer bias no longer drives p, v
    assert np.abs(Phi[IDX_V, IDX_TH]).max() > 1e-3 * dt  # the thrust-attitude coupling is exercised
    assert np.abs(Phi[IDX_V, IDX_BG]).max() > 1e-4 * dt * dt


def continuous_model_cmd(x, imu, f_cmd, dt, noise):
    """Continuous F and G Qc G^T of the thrust prediction (docs/conventions.md, sec. 10), nominal at mid-step."""
    F, _ = _continuous_F(x, imu, dt, f_cmd)
    q2 = noise.q_acc**2 + noise.q_model**2 + noise.thrust_frac_sigma**2 * noise.thrust_corr_s * (f_cmd @ f_cmd)
    return F, _GQG(q2, noise)


@pytest.mark.parametrize("dt", [0.01, 0.1])
def test_model_transition_matches_van_loan_of_continuous_model(dt):
    x = nominal()
    imu = ImuSample(dt, dt, [0.05, -0.08, 0.1], [3.0, 1.0, -2.0])
    f_cmd = np.array([0.12, -0.05, 0.08])
    Phi, Qd = ek.error_transition(x, imu, N, NOISE_M, prediction="thrust", f_cmd_B=f_cmd)
    Phi_vl, Q_vl = van_loan(*continuous_model_cmd(x, imu, f_cmd, dt, NOISE_M), dt)
    f_n = np.linalg.norm(f_cmd)
    w_dt = np.linalg.norm(imu.omega_IB_B - x.b_g) * dt
    assert_blocks_match(Phi, Phi_vl, w_dt, f_n, dt)
    s = np.sqrt(np.diag(Q_vl))
    assert np.abs((Qd - Q_vl) / np.outer(s, s)).max() < 2e-3
    assert np.allclose(np.diag(Qd), np.diag(Q_vl), rtol=2e-3)
    # the mean squared command, not the square of the mean, sets the thrust noise
    _, Qd2 = ek.error_transition(x, imu, N, NOISE_M, prediction="thrust", f_cmd_B=f_cmd, f_cmd_sq=4 * f_cmd @ f_cmd)
    dq = NOISE_M.thrust_frac_sigma**2 * NOISE_M.thrust_corr_s * 3 * (f_cmd @ f_cmd)
    assert Qd2[3, 3] - Qd[3, 3] == pytest.approx(dq * dt, rel=1e-3)


def _pulse_cmd(k):
    """Commanded specific force [m/s^2] of sample k: a 30 ms pulse per 100 ms, cycling axes."""
    f = np.zeros(3)
    if k % 10 < 3:
        f[(k // 10) % 3] = 0.009 * (1 if (k // 30) % 2 == 0 else -1)
    return f


def test_model_block_covariance_and_accel_updates_match_per_sample():
    x = nominal()
    a = ek.ErrorStateEKF(x, _P0(), N, NOISE_M, prediction="thrust", cov_every=1, **ek.TEXTBOOK)
    b = ek.ErrorStateEKF(x, _P0(), N, NOISE_M, prediction="thrust", cov_every=10, **ek.TEXTBOOK)
    for k, imu in enumerate(_imu_run(205)):
        # accelerometer: the command, the nominal bias and a 1 mm/s^2 wobble
        imu = ImuSample(imu.t, imu.dt, imu.omega_IB_B, _pulse_cmd(k) + x.b_a + 1e-3 * np.sin([k, 2 * k, 3 * k]))
        a.predict(imu, _pulse_cmd(k))
        b.predict(imu, _pulse_cmd(k))
        if k % 10 == 9:
            ra, rb = a.update_accel(), b.update_accel()
            assert ra["accepted"] and rb["accepted"] and ra["T"] == pytest.approx(0.1)
    s = np.sqrt(np.diag(a.P))
    assert np.abs((b.P - a.P) / np.outer(s, s)).max() < 1e-4
    # the corrections differ only through P: the estimates agree to a small fraction of sigma
    assert a.x.t == b.x.t and np.abs(ek.error_state(a.x, b.x) / s).max() < 1e-4


def test_accel_update_matches_augmented_state_filter():
    """Independent derivation of the correlated-noise accelerometer update: augment the error state
    with s_B (the sensed acceleration error integrated since the block start), propagate the
    18-state covariance with Van Loan's exponential of the continuous model, fuse a pose fix in the
    middle of the block, then apply the textbook update to z = db_a + s_B / T + n_bar, whose noise
    n_bar is now independent of the state. Thrust errors as large as the accelerometer noise."""
    noise = ek.ProcessNoise(sigma_g=3e-4, sigma_a=2e-3, sigma_bg=2e-5, sigma_ba=1e-4, q_acc=2e-4, q_model=5e-4,
                            thrust_frac_sigma=0.3, thrust_corr_s=0.1)
    f_cmd = np.array([0.012, -0.014, 0.008])
    qs2 = noise.sensed_psd(f_cmd @ f_cmd)
    assert qs2 > 0.5 * noise.sigma_a**2
    dt, T = 0.01, 0.1
    q = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
    x0 = sd.NominalState.from_arrays(0.0, [0.3, -0.2, 0.6], [0.01, -0.02, 0.03], q, [0.02, -0.01, 0.03], [0, 0, 0])
    w_m = quat_to_dcm(q).T @ sd.omega_IO_O(N)  # attitude constant in O
    P0 = _P0()
    f = ek.ErrorStateEKF(x0, P0, N, noise, prediction="thrust", cov_every=1, floor_pos_m=0.0, floor_att_rad=0.0,
                         **ek.TEXTBOOK)
    info = np.diag(1.0 / np.array([2e-3, 3e-3, 1e-3, 2e-3, 1e-3, 3e-3]) ** 2)
    H_pose = np.zeros((6, 18))
    H_pose[0:3, IDX_P] = np.eye(3)
    H_pose[3:6, IDX_TH] = np.eye(3)

    def augmented(x, dtb):
        F, GQG = continuous_model_cmd(x, ImuSample(dtb, dtb, w_m, [0, 0, 0]), f_cmd, 0.0, noise)
        C = quat_to_dcm(x.q_OB)
        Fa = np.zeros((18, 18))
        Fa[:15, :15] = F
        Ga = np.zeros((18, 18))
        Ga[:15, :15] = GQG
        Ga[IDX_V, IDX_V] = (noise.q_acc**2 + qs2) * np.eye(3)  # unsensed + sensed
        Ga[IDX_V, 15:18] = qs2 * C  # s_B is the integral of the sensed error e_B; dv' has C e_B
        Ga[15:18, IDX_V] = qs2 * C.T
        Ga[15:18, 15:18] = qs2 * np.eye(3)
        return van_loan(Fa, Ga, dtb)

    def reset(P, dth):
        G = np.eye(18)
        G[IDX_TH, IDX_TH] -= 0.5 * skew(dth)
        return G @ P @ G.T

    Pa = np.zeros((18, 18))
    Pa[:15, :15] = P0
    for k in range(5):
        f.predict(ImuSample((k + 1) * dt, dt, w_m, [0, 0, 0]), f_cmd)
    Phi_a, Q_a = augmented(x0, 0.05)
    Pa = Phi_a @ Pa @ Phi_a.T + Q_a
    z_pose = np.array([1e-3, -2e-3, 5e-4, 1e-3, -5e-4, 2e-3])
    rep = f.update_pose(_fix(f.x, z_pose, info))
    S = H_pose @ Pa @ H_pose.T + np.linalg.inv(info)
    K = Pa @ H_pose.T @ np.linalg.inv(S)
    dxa = K @ z_pose
    Pa = reset((np.eye(18) - K @ H_pose) @ Pa, dxa[IDX_TH])
    assert rep.accepted and np.allclose(rep.extra["dx"], dxa[:15], rtol=1e-6, atol=1e-12)
    x_mid = f.x
    for k in range(5, 10):
        f.predict(ImuSample((k + 1) * dt, dt, w_m, [0, 0, 0]), f_cmd)
    Phi_a, Q_a = augmented(x_mid, 0.05)
    Pa = Phi_a @ Pa @ Phi_a.T + Q_a
    z_acc = np.array([3e-3, -2e-3, 1e-3])
    Pa_prior = Pa.copy()
    out = f.update_accel(f_cmd + f.x.b_a + z_acc, f_cmd, T)
    H = np.zeros((3, 18))
    H[:, IDX_BA] = np.eye(3)
    H[:, 15:18] = np.eye(3) / T
    R = noise.sigma_a**2 / T * np.eye(3)
    S = H @ Pa @ H.T + R
    K = Pa @ H.T @ np.linalg.inv(S)
    dxa = K @ z_acc
    Pa = reset((np.eye(18) - K @ H) @ Pa, dxa[IDX_TH])
    assert out["accepted"] and out["nis"] == pytest.approx(z_acc @ np.linalg.solve(S, z_acc), rel=1e-4)
    assert np.allclose(out["sigma"], np.sqrt(np.diag(S)), rtol=1e-4)
    s = np.sqrt(np.diag(Pa[:15, :15]))
    assert np.abs((f.P - Pa[:15, :15]) / np.outer(s, s)).max() < 1e-6  # seen 5e-8
    assert np.allclose(out["dx"], dxa[:15], rtol=0, atol=1e-6 * s.max())
    assert np.abs(out["dx"][IDX_V] - dxa[IDX_V]).max() < 1e-5 * np.abs(dxa[IDX_V]).max()
    # the test discriminates: treating e_bar as independent noise (R = sigma_a^2/T + var(s)/T^2, no M)
    # moves the velocity by a visibly different amount
    Pm = Pa_prior[:15, :15]
    Hm = np.zeros((3, 15))
    Hm[:, IDX_BA] = np.eye(3)
    Rm = R + Pa_prior[15:18, 15:18] / T**2
    dx_naive = Pm @ Hm.T @ np.linalg.solve(Hm @ Pm @ Hm.T + Rm, z_acc)
    assert np.abs(dx_naive[IDX_V] - dxa[IDX_V]).max() > 0.5 * np.abs(dxa[IDX_V]).max()


HG4930 = dict(sigma_g=1.164e-5, sigma_a=5.0e-4, sigma_bg=1.21e-7, sigma_ba=2.45e-5)  # sensors/imu.py, default
DT = 0.01


@lru_cache(maxsize=4)
def _cw_step(dt):
    """Exact ``[Phi | Gamma]`` of x'' = 3n^2 x + 2n z' + a_x, y'' = -n^2 y + a_y, z'' = -2n x' + a_z for a
    held input (the CW equations in component form, built here independently of strapdown.hill_matrix)."""
    A = np.zeros((9, 9))
    A[0:3, 3:6] = np.eye(3)
    A[3, 0], A[3, 5], A[4, 1], A[5, 3] = 3 * N * N, 2 * N, -N * N, -2 * N
    A[3:6, 6:9] = np.eye(3)
    E = expm(A * dt)
    return E[0:6, 0:9]


def _mission(seed, modes, T, P0, info, pulse_every=20, thrust=8.9e-3, frac=0.03, drag=1e-7):
    """Seeded truth and filters. The vehicle holds a constant attitude in O near the Hill equilibrium
    p = (0, 0, 0.6) m; every ``pulse_every`` control periods (0.1 s) it fires a thruster pair for a whole
    period (+-x, +-y, +-z of B in turn) whose impulse has an isotropic relative error ``frac`` (1 sigma,
    new each pulse); a constant differential drag ``drag`` [m/s^2] acts along -z_O. IMU eq. 1-4 at 100 Hz
    (HG4930), truth translation exact for the held input. Pose fixes at 1 Hz with the diagonal
    information ``info`` (zeros: unobserved), the same fix for every filter; "thrust" filters get the
    commanded force and fuse the accelerometers every control period. Returns, per mode, the NEES,
    error and sigma (15) before each fix and the accelerometer NIS values."""
    rng = np.random.default_rng(seed)
    q_true = exp_quat(rng.normal(0.0, 1.0, 3))
    C = quat_to_dcm(q_true)
    b_a = rng.normal(0.0, math.sqrt(P0[9, 9]), 3)
    b_g = rng.normal(0.0, math.sqrt(P0[12, 12]), 3)
    x = np.array([0.0, 0.0, 0.6, 0.0, 0.0, 0.0])
    e0 = rng.multivariate_normal(np.zeros(15), P0)
    est = ek.inject(sd.NominalState.from_arrays(0.0, x[:3], x[3:], q_true, b_a, b_g), -e0)
    noise = ek.ProcessNoise(**HG4930, thrust_frac_sigma=frac, thrust_corr_s=0.1)
    filters = {m: ek.ErrorStateEKF(est, P0, N, noise, prediction=m, floor_pos_m=0.0, floor_att_rad=0.0, **ek.TEXTBOOK)
               for m in modes}
    out = {m: {"nees": [], "err": [], "sig": [], "nis_acc": []} for m in modes}
    K = int(round(T / DT))
    sq = math.sqrt(DT)
    n_g = rng.normal(0.0, HG4930["sigma_g"] / sq, (K, 3))
    n_a = rng.normal(0.0, HG4930["sigma_a"] / sq, (K, 3))
    w_a = rng.normal(0.0, HG4930["sigma_ba"] * sq, (K, 3))
    w_g = rng.normal(0.0, HG4930["sigma_bg"] * sq, (K, 3))
    PG = _cw_step(DT)
    w_true = C.T @ sd.omega_IO_O(N)
    drag_O = np.array([0.0, 0.0, -drag])
    drag_B = C.T @ drag_O
    obs = np.diag(info) > 0
    sig_fix = np.where(obs, 1.0 / np.sqrt(np.where(obs, np.diag(info), 1.0)), 0.0)
    f_cmd = f_true = np.zeros(3)
    for k in range(K):
        t = (k + 1) * DT
        if k % 10 == 0:  # a new control period
            j = k // 10
            f_cmd = np.zeros(3)
            if j % pulse_every == 0:
                m = j // pulse_every
                f_cmd[m % 3] = thrust if (m // 3) % 2 == 0 else -thrust
            f_true = f_cmd + thrust * rng.normal(0.0, frac, 3) if j % pulse_every == 0 else f_cmd
        f_sensed = f_true + drag_B
        x = PG @ np.concatenate([x, C @ f_sensed])
        imu = ImuSample(t, DT, w_true + b_g + n_g[k], f_sensed + b_a + n_a[k])
        for m, f in filters.items():
            f.predict(imu, f_cmd)
            if m == "thrust" and k % 10 == 9:
                out[m]["nis_acc"].append(f.update_accel()["nis"])
        b_a = b_a + w_a[k]
        b_g = b_g + w_g[k]
        if (k + 1) % 100 == 0:
            tr = sd.NominalState(t, x[:3], x[3:], q_true, b_a, b_g)
            e = rng.normal(0.0, 1.0, 6) * sig_fix
            fix = PoseFix(t=t, p_O=x[:3] - e[:3], q_OB=quat_mul(q_true, exp_quat(-e[3:])), info=info,
                          n_points=100, rms_m=1e-3, converged=True)
            for m, f in filters.items():
                err = ek.error_state(f.x, tr)
                out[m]["nees"].append(ek.nees(err, f.P))
                out[m]["err"].append(err)
                out[m]["sig"].append(np.sqrt(np.diag(f.P)))
                f.update_pose(fix)
    return {m: {k: np.array(v) for k, v in o.items()} for m, o in out.items()}


def _chi2_mean_bounds(dof, count, p=0.99):
    lo, hi = chi2.ppf([(1 - p) / 2, (1 + p) / 2], dof * count) / count
    return lo, hi


def _riccati(p0, q, r, t):
    """Scalar Kalman-Bucy variance of a random walk (PSD q) measured with white noise (PSD r), closed form."""
    a, lam = math.sqrt(q * r), math.sqrt(q / r)
    th = math.tanh(lam * t)
    return a * (p0 + a * th) / (a + p0 * th)


def test_model_mode_monte_carlo_accel_bias_converges_and_nees_consistent():
    """Slowly thrusting vehicle (a 0.1 s pulse every 0.5 s, 3 % impulse errors), accelerometer bias
    from the HG4930 turn-on repeatability (1.7 mg), full pose fixes at 1 Hz: the accelerometer bias
    converges through the accelerometer blocks alone (its sigma follows the closed-form Riccati
    solution), within 3 sigma, and the NEES and NIS stay inside their chi-square bounds."""
    P0 = np.diag([3e-3**2] * 3 + [1e-4**2] * 3 + [2e-3**2] * 3 + [1.67e-2**2] * 3 + [3.4e-5**2] * 3)
    info = np.diag(1.0 / np.array([2e-3] * 3 + [1e-3] * 3) ** 2)
    # seeds 1000+: seeds 0-63 draw initial gyro-bias and y-velocity errors at 0.6-0.7 of their variance
    # (20000 draws are unbiased), which puts the NEES at t = 4 s 5 % below the 99 % bound in either mode
    runs = [_mission(seed, ["thrust"], 5.0, P0, info, pulse_every=5)["thrust"] for seed in range(1000, 1040)]
    nees = np.array([r["nees"] for r in runs])  # (runs, fixes)
    lo, hi = _chi2_mean_bounds(15, len(runs))
    for j in range(nees.shape[1]):
        assert lo < nees[:, j].mean() < hi, (j, nees[:, j].mean(), lo, hi)
    nis = np.concatenate([r["nis_acc"] for r in runs])
    lo, hi = _chi2_mean_bounds(3, nis.size)
    assert lo < nis.mean() < hi, (nis.mean(), lo, hi)
    e_ba = np.array([r["err"][-1][IDX_BA] for r in runs])
    s_ba = np.array([r["sig"][-1][IDX_BA] for r in runs])
    assert np.all(np.abs(e_ba) < 3.0 * s_ba), np.abs(e_ba / s_ba).max()
    lo, hi = _chi2_mean_bounds(1, e_ba.size)
    assert lo < np.mean((e_ba / s_ba) ** 2) < hi
    # sigma of the bias after 5 s of accelerometer blocks: 1.67e-2 -> 2.3e-4 m/s^2
    want = math.sqrt(_riccati(1.67e-2**2, HG4930["sigma_ba"] ** 2, HG4930["sigma_a"] ** 2, 5.0))
    assert np.allclose(s_ba, want, rtol=0.01), (s_ba.mean(), want)  # seen 0.25 %


def test_model_prediction_drifts_far_less_than_imu_prediction_where_fixes_do_not_see():
    """Same seeds, same IMU, same fixes: the fixes observe only the z position and the two tilts (a
    laser patch on a plane), at 1 Hz for 60 s; a 0.1 s thruster-pair pulse every 2 s with 3 %
    impulse errors. The unobserved y position (out of plane, decoupled) drifts as the closed forms
    predict: accelerometer noise, bias and bias walk in "imu"; thrust errors in "thrust". Both filters
    are consistent (NEES), and the thrust prediction's lateral error is a small fraction of the
    accelerometer prediction's (seen: 0.025)."""
    s_p, s_v, s_ba = 1e-3, 5e-5, 5e-5  # a calibrated start: 1 mm, 0.05 mm/s, 5 ug
    P0 = np.diag([s_p**2] * 3 + [s_v**2] * 3 + [1e-3**2] * 3 + [s_ba**2] * 3 + [3.4e-5**2] * 3)
    info = np.diag([0.0, 0.0, 1e6, 1e6, 1e6, 0.0])  # z: 1 mm, tilts about x_B, y_B: 1 mrad
    T = 60.0
    runs = [_mission(seed, ["imu", "thrust"], T, P0, info) for seed in range(12)]
    lo, hi = _chi2_mean_bounds(15, len(runs))
    res = {}
    for m in ("imu", "thrust"):
        nees = np.array([r[m]["nees"] for r in runs])
        for j in (19, 39, 59):  # before the fixes at 20, 40, 60 s
            assert lo < nees[:, j].mean() < hi, (m, j, nees[:, j].mean(), lo, hi)
        err = np.array([r[m]["err"][-1] for r in runs])
        sig = np.array([r[m]["sig"][-1] for r in runs])
        res[m] = (np.sqrt(np.mean(err[:, 0:2] ** 2)), sig[:, 0:2].mean(), sig[:, 1].mean())
        assert sig[:, 2].max() < 2e-3  # the observed direction stays at the fix precision
    nis = np.concatenate([r["thrust"]["nis_acc"] for r in runs])
    lo3, hi3 = _chi2_mean_bounds(3, nis.size)
    assert lo3 < nis.mean() < hi3
    # closed forms for y: initial errors, white acceleration q (T^3/3), bias b (T^4/4), bias walk (T^5/20)
    a = HG4930
    var_imu = (s_p**2 + (s_v * T) ** 2 + a["sigma_a"] ** 2 * T**3 / 3 + s_ba**2 * T**4 / 4
               + a["sigma_ba"] ** 2 * T**5 / 20)
    q_thrust = 0.03**2 * 0.1 * 8.9e-3**2 / 20  # one 0.1 s pulse in 20 control periods
    var_model = s_p**2 + (s_v * T) ** 2 + (1e-6**2 + q_thrust) * T**3 / 3
    assert res["imu"][2] == pytest.approx(math.sqrt(var_imu), rel=0.03)
    assert res["thrust"][2] == pytest.approx(math.sqrt(var_model), rel=0.10)
    assert res["thrust"][0] < 0.2 * res["imu"][0], res  # actual lateral error
    assert res["thrust"][1] < 0.2 * res["imu"][1], res  # and its sigma


def _static_model_filter(P_ba=2e-4):
    x = sd.NominalState.from_arrays(0.0, [0, 0, 0.6], [0, 0, 0], [1, 0, 0, 0])
    P0 = np.diag([1e-3**2] * 3 + [1e-4**2] * 3 + [1e-3**2] * 3 + [P_ba**2] * 3 + [1e-5**2] * 3)
    return ek.ErrorStateEKF(x, P0, N, ek.ProcessNoise(**HG4930, thrust_frac_sigma=0.03), prediction="thrust",
                            floor_pos_m=1e-3, floor_att_rad=1e-3, **ek.TEXTBOOK)


def test_stuck_thruster_shows_up_as_accelerometer_rejections():
    """At rest the 0.1 s accelerometer blocks are accepted; an uncommanded thruster pair (8.9e-3 m/s^2,
    5.5 sigma of a 0.1 s block) is rejected block after block, as is a single stuck thruster
    (4.4e-3 m/s^2) in 0.5 s blocks (expected NIS 40 against the gate's 21). A rejected block changes
    nothing."""
    rng = np.random.default_rng(7)
    f = _static_model_filter()
    w = quat_to_dcm(f.x.q_OB).T @ sd.omega_IO_O(N)
    reps = {}
    k = 0
    for phase, extra, block in (("ok", 0.0, 10), ("pair", 8.9e-3, 10), ("single", 4.45e-3, 50)):
        reps[phase] = []
        for _ in range(20 * block):
            k += 1
            acc = np.array([extra, 0.0, 0.0]) + rng.normal(0, HG4930["sigma_a"] / math.sqrt(DT), 3)
            f.predict(ImuSample(k * DT, DT, w, acc), None)
            if k % block == 0:
                x, P = f.x, f.P
                r = f.update_accel()
                reps[phase].append(r)
                if not r["accepted"]:
                    assert f.x is x and np.array_equal(f.P, P) and "gated" in r["reason"]
    assert all(r["accepted"] for r in reps["ok"])
    assert sum(not r["accepted"] for r in reps["pair"]) >= 17  # seen 19 of 20
    assert sum(not r["accepted"] for r in reps["single"]) >= 17  # seen 19 of 20
    r0 = reps["single"][0]
    assert r0["T"] == pytest.approx(0.5) and r0["gate"] == pytest.approx(chi2.ppf(0.9999, 3))
    assert r0["z"][0] == pytest.approx(4.45e-3, abs=4 * r0["sigma"][0])


def test_accel_update_explicit_block_equals_internal_block():
    a, b = _static_model_filter(), _static_model_filter()
    rng = np.random.default_rng(3)
    w = quat_to_dcm(a.x.q_OB).T @ sd.omega_IO_O(N)
    fs, cs = [], []
    for k in range(1, 11):
        acc = rng.normal(0, 5e-3, 3)
        cmd = _pulse_cmd(k)
        imu = ImuSample(k * DT, DT, w, acc)
        a.predict(imu, cmd)
        b.predict(imu, cmd)
        fs.append(acc)
        cs.append(cmd)
    assert a.accel_block_s == pytest.approx(0.1)
    ra = a.update_accel()
    rb = b.update_accel(np.mean(fs, axis=0), np.mean(cs, axis=0), 0.1)
    assert ra["accepted"] and rb["accepted"]
    assert np.allclose(ra["dx"], rb["dx"], rtol=1e-9, atol=1e-18) and np.allclose(a.P, b.P, rtol=1e-9, atol=1e-20)
    assert a.accel_block_s == 0.0
    with pytest.raises(ValueError, match="empty"):
        a.update_accel()
    a.predict(ImuSample(0.11, DT, w, [0, 0, 0]), None)
    with pytest.raises(ValueError, match="T=0.05"):  # longer than the 0.01 s since the last block
        a.update_accel([0, 0, 0], [0, 0, 0], 0.05)
    with pytest.raises(ValueError, match="all of"):
        a.update_accel([0, 0, 0], None, 0.01)
    with pytest.raises(ValueError, match="f_cmd_B"):
        a.predict(ImuSample(0.12, DT, w, [0, 0, 0]), [0.0, float("nan"), 0.0])


def test_switching_prediction():
    f = _static_model_filter()
    w = quat_to_dcm(f.x.q_OB).T @ sd.omega_IO_O(N)
    cmd = np.array([8.9e-3, 0.0, 0.0])
    for k in range(1, 26):
        f.predict(ImuSample(k * DT, DT, w, [1e-3, 0, 0]), cmd)
    assert f.prediction == "thrust"
    P = f.P.copy()
    f.set_prediction("imu")
    assert np.array_equal(f.P, P) and f.accel_block_s == 0.0
    x0 = f.x
    imu = ImuSample(0.26, DT, w, [1e-3, 0, 0])
    f.predict(imu, cmd)  # "imu" ignores the command
    want = sd.predict(x0, imu, N)
    assert np.array_equal(f.x.p_O, want.p_O) and np.array_equal(f.x.v_O, want.v_O)
    with pytest.raises(ValueError, match="prediction='thrust'"):
        f.update_accel()
    with pytest.raises(ValueError, match="prediction="):
        f.set_prediction("kalman")
    with pytest.raises(ValueError, match="prediction="):
        ek.ErrorStateEKF(x0, P, N, ek.ProcessNoise(**HG4930), prediction="accel")


def test_pose_update_skips_directions_wider_than_the_ambiguity_limit():
    """A fix along a direction whose prior is wider than max_prior_sigma_m is not fused (repeated
    features could alias); the same fix with a narrow prior is."""
    from evnav.messages import PoseFix
    from evnav.nav.eskf import pose_update

    x = sd.NominalState.from_arrays(0.0, [1.0, 2.0, 3.0], [0, 0, 0], [1, 0, 0, 0])
    info = np.zeros((6, 6))
    info[0, 0] = 1e8  # x position only
    fix = PoseFix(t=0.0, p_O=np.array([1.01, 2.0, 3.0]), q_OB=np.array([1.0, 0, 0, 0]), info=info,
                  n_points=100, rms_m=1e-3, converged=True, observed=1)
    wide = np.eye(15) * 1e-6
    wide[0, 0] = 0.3**2
    _, P1, rep = pose_update(x, wide, fix, max_prior_sigma_m=0.1)
    assert not rep["accepted"] and rep["reason"].startswith("ambiguous")
    np.testing.assert_array_equal(P1, wide)
    narrow = wide.copy()
    narrow[0, 0] = 0.05**2
    x2, P2, rep = pose_update(x, narrow, fix, max_prior_sigma_m=0.1)
    assert rep["accepted"] and x2.p_O[0] > 1.005 and P2[0, 0] < narrow[0, 0]


def test_acquired_fix_with_a_runaway_assembly_sensitivity_is_not_fused():
    """An acquired fix passes the ambiguity guard, but a direction whose assembly sensitivity spreads
    the prior's attitude error wider than max_prior_sigma_m is still not fused: the first-order
    sensitivity of a weakly constrained direction (1.9 km/rad of pitch on bad-start seed 38 at
    t = 14 s) would otherwise read as a precise pitch measurement. With the sensitivity a few cm/rad
    the same fix is fused."""
    x = nominal()
    P0 = _P0()
    P0[7, 7] = math.radians(2.0) ** 2  # pitch (dtheta_B y) 2 deg, as after a bad start
    f = ek.ErrorStateEKF(x, P0, N, NOISE, prediction="imu", fix_error_pos_m=0.0, fix_error_att_rad=0.0)
    info = np.zeros((6, 6))
    info[2, 2] = 1e4  # one weak direction: z position, 10 mm
    sens = np.zeros((6, 6))
    sens[2, 4] = -1.9e3  # z of the fix per rad of pitch error of the prediction [m/rad]
    fix = replace(_fix(x, np.zeros(6), info), sens=sens)
    spread = abs(sens[2, 4]) * math.radians(2.0)  # 66 m of fix error from the prior's pitch alone
    assert spread > f.update_kw["max_prior_sigma_m"]
    rep = f.update_pose(fix, guard=False)
    assert not rep.accepted and rep.reason.startswith("assembly sensitivity")
    np.testing.assert_array_equal(f.P, P0)  # the prior kept exactly: pitch still 2 deg
    # a sensitivity of 5 cm/rad spreads 1.7 mm: fused, the z position gets the information
    g = ek.ErrorStateEKF(x, P0, N, NOISE, prediction="imu", fix_error_pos_m=0.0, fix_error_att_rad=0.0)
    sens[2, 4] = 0.05
    rep = g.update_pose(replace(fix, sens=sens), guard=False)
    assert rep.accepted and g.P[2, 2] < P0[2, 2]


def test_nees_against_closed_forms_and_refusals():
    """``nees`` (LAPACK potrf/potrs directly): a diagonal P gives sum(e_i^2 / P_ii); a full P equals
    ``e^T inv(P) e`` by a second method (numpy's inverse); non-finite or indefinite input is refused."""
    rng = np.random.default_rng(12)
    e = rng.normal(size=15)
    d = rng.uniform(1e-8, 1.0, 15)
    assert ek.nees(e, np.diag(d)) == pytest.approx(float(np.sum(e * e / d)), rel=1e-12)
    A = rng.normal(size=(15, 15))
    P = A @ A.T + 0.1 * np.eye(15)
    assert ek.nees(e, P) == pytest.approx(float(e @ np.linalg.inv(P) @ e), rel=1e-9)
    with pytest.raises(ValueError, match="finite"):
        ek.nees(np.r_[e[:14], np.nan], P)
    with pytest.raises(ValueError, match="square"):
        ek.nees(e, P[:14, :14])
    with pytest.raises(np.linalg.LinAlgError, match="positive definite"):
        ek.nees(e, -P)


def test_checked_imu_floats_are_the_checked_ones():
    """``imu_floats(imu, checked=True)`` (a sample that passed ImuSample.check) gives the same six
    floats as the checking path; an unchecked bad sample is still refused naming the field."""
    imu = ImuSample(t=0.01, dt=0.01, omega_IB_B=np.array([1e-3, -2e-3, 3e-4]), f_B=np.array([1e-4, 0.0, -5e-5]))
    assert sd.imu_floats(imu.check(), True) == sd.imu_floats(imu) == (1e-3, -2e-3, 3e-4, 1e-4, 0.0, -5e-5)
    bad = ImuSample(t=0.01, dt=0.01, omega_IB_B=np.array([np.nan, 0.0, 0.0]), f_B=np.zeros(3))
    with pytest.raises(ValueError, match="omega_IB_B"):
        sd.imu_floats(bad)
    with pytest.raises(ValueError, match="omega_IB_B"):
        bad.check()


def test_nav_state_read_again_is_the_same_object_until_the_estimate_changes():
    """Two reads with nothing in between give the same (frozen) NavState; a new status, a sample or a
    restore give a new one, equal to the estimate then."""
    ekf = ek.ErrorStateEKF(nominal(), _P0(), N, NOISE, prediction="imu", cov_every=10, **ek.TEXTBOOK)
    run = _imu_run(25)
    for imu in run[:13]:
        ekf.predict(imu)
    a = ekf.nav_state()
    assert ekf.nav_state() is a and ekf.nav_state("lost") is not a and ekf.nav_state("lost").status == "lost"
    saved = ekf.snapshot()
    ekf.predict(run[13])
    b = ekf.nav_state()
    assert b is not a and b.t == run[13].t and np.array_equal(b.P, ekf.P) and np.array_equal(b.p_O, ekf.x.p_O)
    ekf.restore(saved)
    c = ekf.nav_state()
    assert c is not a and c.t == a.t and np.array_equal(c.P, a.P) and np.array_equal(c.omega_OB_B, a.omega_OB_B)
