"""The posterior CRB of sim/crb.py against independent truths: the steady-state Riccati solution, the
information form of one fix, the filter's own covariance recursion along a noise-free nominal, fine
sampling of the thruster pulses, the forward attitude step, and a short closed-loop run."""

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from evnav import frames
from evnav.messages import IDX_BA, IDX_P, IDX_TH, ImuSample, PoseFix
from evnav.nav.eskf import ErrorStateEKF, ProcessNoise, error_transition
from evnav.nav.strapdown import NominalState, attitude_step
from evnav.sim.crb import (bound_from_file, bound_from_log, body_increment, commanded_force, compare,
                           interpolate_attitude, posterior_crb, sigma_at)

N = 1.13e-3  # [rad/s] mean motion at 400 km
NOISE = ProcessNoise(sigma_g=1e-4, sigma_a=1e-3, sigma_bg=1e-5, sigma_ba=1e-4)
Z3 = np.zeros(3)


def _H():
    H = np.zeros((6, 15))
    H[0:3, IDX_P] = np.eye(3)
    H[3:6, IDX_TH] = np.eye(3)
    return H


def _spd(rng, n, scale):
    A = rng.standard_normal((n, n))
    return A @ A.T + np.diag(scale)


def _phi_qd(q, T, prediction="imu"):
    dth = body_increment(q, q, N, T)  # a body at rest in O
    return error_transition(NominalState(0.0, Z3, Z3, q, Z3, Z3), ImuSample(T, T, dth / T, Z3), N, NOISE,
                            prediction=prediction)


def test_constant_information_reaches_the_discrete_riccati_solution():
    T, K = 0.5, 600
    q = frames.exp_quat(np.array([0.3, -0.2, 0.5]))
    Lam = _spd(np.random.default_rng(3), 6, [1e6] * 3 + [1e5] * 3)
    t = np.arange(K + 1) * T
    P0 = np.diag([1e-2] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3 + [1e-8] * 3)
    b = posterior_crb(t, np.tile(q, (K + 1, 1)), np.zeros((K, 3)), np.zeros(K), t[1:], np.tile(Lam, (K, 1, 1)),
                      P0, NOISE, N, "imu")
    Phi, Qd = _phi_qd(q, T)
    H, R = _H(), np.linalg.inv(Lam)
    X = solve_discrete_are(Phi.T, H.T, Qd, R)  # steady prior: X = Phi X Phi^T - ... + Qd
    Xp = X - X @ H.T @ np.linalg.solve(H @ X @ H.T + R, H @ X)
    np.testing.assert_allclose(b.P_diag[-1], np.diag(Xp), rtol=1e-9)
    assert b.n_fixes == K


@pytest.mark.parametrize("rank", [3, 6])
def test_one_fix_adds_its_information(rank):
    rng = np.random.default_rng(rank)
    T = 0.1
    q = frames.exp_quat(np.array([-0.4, 0.1, 0.2]))
    P0 = _spd(rng, 15, np.full(15, 1e-3)) * 1e-3
    V = np.linalg.qr(rng.standard_normal((6, 6)))[0][:, :rank]
    Lam = V @ np.diag(10.0 ** rng.uniform(4, 8, rank)) @ V.T
    b = posterior_crb(np.array([0.0, T]), np.tile(q, (2, 1)), np.zeros((1, 3)), np.zeros(1), [T], [Lam], P0,
                      NOISE, N, "imu")
    Phi, Qd = _phi_qd(q, T)
    prior = Phi @ P0 @ Phi.T + Qd
    H = _H()
    post = np.linalg.inv(np.linalg.inv(prior) + H.T @ Lam @ H)  # information form (Tichavsky 1998, eq. 21)
    np.testing.assert_allclose(b.P_diag[1], np.diag(post), rtol=1e-8)
    np.testing.assert_allclose(b.P_diag[0], np.diag(P0), rtol=0)


def test_full_information_fix_gives_the_inverse_information():
    rng = np.random.default_rng(7)
    q = frames.exp_quat(np.array([0.2, 0.2, -0.1]))
    Lam = _spd(rng, 6, np.full(6, 1.0)) * 1e12  # fix far sharper than the prior
    P0 = np.eye(15) * 1e-4
    b = posterior_crb(np.array([0.0, 0.1]), np.tile(q, (2, 1)), np.zeros((1, 3)), np.zeros(1), [0.1], [Lam], P0,
                      NOISE, N, "imu")
    sig = np.sqrt(np.diag(np.linalg.inv(Lam)))
    np.testing.assert_allclose(np.concatenate([b.sigma_pos_O[1], b.sigma_att_B[1]]), sig, rtol=1e-6)


def test_model_prediction_equals_the_filter_recursion_along_its_nominal():
    """Noise-free samples, accelerometers reading the commanded force and fixes at the nominal pose: the
    filter's nominal never moves off its prediction and its P is the bound along that trajectory (the
    filter's correlated-noise accelerometer update against the bound's augmentation)."""
    rng = np.random.default_rng(11)
    dt, per, n_per = 0.01, 10, 120
    P0 = np.diag([4e-4] * 3 + [1e-6] * 3 + [7.6e-5] * 3 + [6e-8] * 3 + [1.5e-12] * 3)
    noise = ProcessNoise(sigma_g=2.9e-5, sigma_a=5e-4, sigma_bg=5e-7, sigma_ba=2.5e-5, q_acc=1e-7)
    x0 = NominalState.from_arrays(0.0, [0.6, 0.1, 0.0], [0.0, 0.0, 0.03], frames.exp_quat(np.array([0.1, 0.5, -0.2])))
    ekf = ErrorStateEKF(x0, P0, N, noise, prediction="model", floor_pos_m=0.0, floor_att_rad=0.0,
                        info_eig_min=1e-6)
    omega = np.array([0.01, -0.03, 0.02])
    q_b, f_mean, f_sq, fix_t, fix_info = [ekf.x.q_OB], [], [], [], []
    for k in range(n_per):
        f = rng.standard_normal(3) * 5e-3 if k % 3 == 0 else Z3
        on = int(rng.integers(1, per + 1))
        for j in range(per):
            fj = f if j < on else Z3
            i = k * per + j + 1
            ekf.predict(ImuSample(i * dt, dt, omega, fj), fj)
        f_mean.append(f * on / per)
        f_sq.append(f @ f * on / per)
        if k % 10 == 9:
            Lam = _spd(rng, 6, [1e7, 1e5, 1e5, 1e4, 1e3, 1e3])
            x = ekf.x
            rep = ekf.update_pose(PoseFix(x.t, x.p_O, x.q_OB, Lam, 1000, 1e-4, True))
            assert rep.accepted and rep.dof == 6
            fix_t.append(x.t)
            fix_info.append(Lam)
        acc = ekf.update_accel()
        assert acc["nis"] < 1e-30
        q_b.append(ekf.x.q_OB)
    t = np.arange(n_per + 1) * per * dt
    b = posterior_crb(t, np.array(q_b), np.array(f_mean), np.array(f_sq), fix_t, fix_info, P0, noise, N, "model")
    np.testing.assert_allclose(b.P_diag[-1], np.diag(ekf.P), rtol=1e-7)
    assert b.n_fixes == len(fix_t) == 12


def test_commanded_force_matches_fine_sampling():
    rng = np.random.default_rng(5)
    dirs = rng.standard_normal((12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    on = np.where(rng.random((4, 12)) < 0.5, 0.0, rng.uniform(0.0, 0.12, (4, 12)))  # some beyond the period
    mass = np.array([4.5, 4.4, 4.3, 4.2])
    f, f_sq = commanded_force(on, dirs, 0.0445, mass, 0.1)
    ts = (np.arange(100000) + 0.5) * 1e-6  # midpoint rule on 1 us
    for k in range(4):
        fk = ((ts[:, None] < on[k]) * 0.0445) @ dirs / mass[k]
        np.testing.assert_allclose(f[k], fk.mean(axis=0), rtol=1e-4, atol=1e-9)
        np.testing.assert_allclose(f_sq[k], np.mean(np.sum(fk**2, axis=1)), rtol=1e-4)


def test_body_increment_inverts_the_attitude_step():
    rng = np.random.default_rng(2)
    for _ in range(5):
        q0 = frames.exp_quat(rng.standard_normal(3))
        dth = rng.standard_normal(3) * 0.01
        _, q1 = attitude_step(tuple(q0), N, 0.1, *dth)
        np.testing.assert_allclose(body_increment(q0, np.array(q1), N, 0.1), dth, atol=1e-13)


def test_attitude_interpolation_between_and_beyond_rows():
    axis = np.array([0.6, 0.0, 0.8])
    t_rows = np.array([0.1, 0.2, 0.3])
    q_rows = np.array([frames.exp_quat(axis * 0.05 * t) for t in t_rows])
    t = np.array([0.0, 0.1, 0.15, 0.3, 0.35])
    q = interpolate_attitude(t_rows, q_rows, t)
    exact = np.array([frames.exp_quat(axis * 0.05 * s) for s in t])
    np.testing.assert_allclose(np.abs(np.sum(q * exact, axis=1)), 1.0, atol=1e-12)  # nlerp error ~(0.005 rad)^3


def test_bound_from_a_short_run_stays_below_the_filter_sigma(tmp_path):
    from evnav.config import parse_config
    from evnav.sim.run import run

    r = run(parse_config({"duration_s": 8, "seed": 1}), tmp_path / "run", plots=False)
    if not np.isfinite(r.log["fix"]["info"]).any():
        pytest.skip("the fix reports carry no matcher information (FixReport.extra['info']) yet")
    b = bound_from_log(r.log)
    np.testing.assert_array_equal(bound_from_file(tmp_path / "run" / "timeseries.h5").P_diag, b.P_diag)
    err = r.log["err"]
    sig = sigma_at(b, err["t"])
    # same prior, process noise and accelerometers, more fix information (no floor, no gate): not wider
    # (the filter's fixes also carry the scan-assembly coupling to the velocity the bound leaves out)
    assert np.all(sig[:, IDX_P] <= err["sigma_pos_O"] * 1.05)
    assert np.all(sig[:, IDX_TH] <= err["sigma_att_B"] * 1.05)
    # the accelerometer bias rests on the accelerometers alone (the record at a boundary precedes the
    # accelerometer update there, the bound follows it: a few per cent in the first second)
    late = err["t"] >= 2.0
    np.testing.assert_allclose(sig[late][:, IDX_BA], err["sigma_b_a"][late], rtol=0.01)
    c = compare(b, r.log)
    assert c["n_fixes"] == int(np.isfinite(r.log["fix"]["info"]).all(axis=(1, 2)).sum())
    assert c["err_pos_rss_m"] == pytest.approx(r.summary["nav"]["pos_err_rms_m"], rel=1e-12)
