"""Strapdown prediction (eq. 5-6) against independent truth.

- Hill matrix signs, and its exponential against the Clohessy-Wiltshire closed form;
- eq. 5 against nonlinear two-body relative motion in the rotating frame (difference = the second-order
  gravity term, predicted independently), and the rotating frame against inertial two-body motion of
  both bodies with O built from the target's state (a test of omega_IO_O = (0, -n, 0) and of the axes);
- strapdown with perfect IMU samples against an analytic attitude and an inertial nonlinear
  integration of the thrust-driven relative motion;
- the thrust prediction (commanded thrust in eq. 5) against solve_ivp of the Hill system with the same
  piecewise-constant thrust.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from evnav.constants import MU_EARTH
from evnav.frames import (
    dcm_to_quat,
    exp_quat,
    exp_so3,
    log_quat,
    quat_conj,
    quat_mul,
    quat_to_dcm,
    quat_to_dcm_floats,
    rotation_angle,
)
from evnav.messages import ImuSample
from evnav.nav import strapdown as sd

MU = MU_EARTH
R0 = 6378137.0 + 400e3
N = math.sqrt(MU / R0**3)


def test_mean_motion_leo_and_bad_input():
    assert sd.mean_motion(MU, R0) == pytest.approx(1.1314e-3, rel=1e-3)  # 400 km: docs/conventions.md, sec. 3
    with pytest.raises(ValueError, match="r="):
        sd.mean_motion(MU, -1.0)


def test_hill_matrix_is_paper_eq5():
    A = sd.hill_matrix(N)
    n_cross_printed = np.array([[0, 0, -N], [0, 0, 0], [N, 0, 0]])  # the paper's [n x]
    w = sd.omega_IO_O(N)
    assert np.allclose(np.cross(w, [1.0, 2.0, 3.0]), n_cross_printed @ [1.0, 2.0, 3.0], atol=0)
    assert np.array_equal(A[0:3, 0:3], np.zeros((3, 3))) and np.array_equal(A[0:3, 3:6], np.eye(3))
    assert np.array_equal(A[3:6, 0:3], np.diag([3 * N * N, -N * N, 0.0]))
    assert np.allclose(A[3:6, 3:6], -2 * n_cross_printed, atol=0)


def cw_closed_form(x0, t):
    """Clohessy-Wiltshire solution; our axes: x radial, z along-track, y against the orbit normal."""
    x, y, z, vx, vy, vz = x0
    c, s, nt = math.cos(N * t), math.sin(N * t), N * t
    return np.array([
        (4 - 3 * c) * x + s / N * vx + 2 / N * (1 - c) * vz,
        c * y + s / N * vy,
        6 * (s - nt) * x + z - 2 / N * (1 - c) * vx + (4 * s - 3 * nt) / N * vz,
        3 * N * s * x + c * vx + 2 * s * vz,
        -N * s * y + c * vy,
        -6 * N * (1 - c) * x - 2 * s * vx + (4 * c - 3) * vz,
    ])


@pytest.mark.parametrize("t", [0.01, 10.0, 600.0, 5400.0])
def test_hill_exponential_matches_cw_closed_form(t):
    rng = np.random.default_rng(3)
    Phi, Gam = sd.hill_discrete(N, t)
    for _ in range(5):
        x0 = np.concatenate([rng.normal(0, 10, 3), rng.normal(0, 0.01, 3)])
        want = cw_closed_form(x0, t)
        assert np.allclose(Phi @ x0, want, rtol=1e-10, atol=1e-10 * (1 + np.abs(want).max()))


def test_held_input_integral_matches_integration():
    u = np.array([2e-3, -1e-3, 3e-3])
    A = sd.hill_matrix(N)
    Phi, Gam = sd.hill_discrete(N, 50.0)
    sol = solve_ivp(lambda t, x: A @ x + np.concatenate([np.zeros(3), u]), (0, 50.0), np.zeros(6),
                    method="DOP853", rtol=1e-12, atol=1e-15)
    assert np.allclose(Gam @ u, sol.y[:, -1], rtol=1e-9, atol=1e-13)


def rotating_rhs(t, x, w=None):
    """Nonlinear relative motion in O: -2w×v - w×(w×rho) - mu(R+rho)/|R+rho|^3 + mu R/R^3."""
    w = sd.omega_IO_O(N) if w is None else w
    rho, v = x[:3], x[3:]
    return np.concatenate([v, -2 * np.cross(w, v) - np.cross(w, np.cross(w, rho)) + gravity_difference(rho)])


def gravity_difference(rho):
    """-mu (R + rho)/r^3 + mu R/R^3 with r = |R + rho|, R = R0 x, written without cancellation:
    = -mu [rho / r^3 + R (R^3 - r^3) / (r^3 R^3)],  R - r = -(2 R x + |rho|^2) / (R + r)."""
    r = math.sqrt((R0 + rho[0]) ** 2 + rho[1] ** 2 + rho[2] ** 2)
    R_minus_r = -(2 * R0 * rho[0] + rho @ rho) / (R0 + r)
    cubes = R_minus_r * (R0 * R0 + R0 * r + r * r)  # R^3 - r^3
    a = -MU * rho / r**3
    a[0] -= MU * R0 * cubes / (r**3 * R0**3)
    return a


def second_order_gravity(rho):
    """Second-order Taylor term of -mu(R+rho)/|R+rho|^3 (expanded by hand, x radial)."""
    x = rho[0]
    e = np.array([1.0, 0.0, 0.0])
    return (N * N / R0) * (3 * x * rho - (7.5 * x * x - 1.5 * rho @ rho) * e)


X0 = np.array([6.0, -4.0, 7.0, 0.004, 0.003, -0.012])  # ~10 m, cm/s


def test_hill_vs_nonlinear_relative_motion():
    T = 600.0
    A = sd.hill_matrix(N)
    diffs = []
    for scale in (1.0, 2.0):
        x0 = scale * X0
        nl = solve_ivp(rotating_rhs, (0, T), x0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        lin = sd.hill_discrete(N, T)[0] @ x0
        # predicted linearisation error: d' = A d + [0; a2(rho_lin)], d(0) = 0
        pred = solve_ivp(lambda t, z: np.concatenate([A @ z[:6], A @ z[6:] + np.concatenate(
            [np.zeros(3), second_order_gravity(z[:3])])]), (0, T), np.concatenate([x0, np.zeros(6)]),
            method="DOP853", rtol=1e-12, atol=1e-14).y[6:, -1]
        d = nl - lin
        assert np.allclose(d, pred, rtol=0, atol=1e-5 * np.abs(pred).max())  # third order: rho/R ~ 1e-6
        diffs.append(np.linalg.norm(d[:3]))
        # and small, O(n^2 rho^2 / R) t^2 / 2
        rho_max = 2 * np.linalg.norm(x0[:3])
        assert diffs[-1] < 5 * N * N * rho_max**2 / R0 * T**2 / 2
    assert diffs[1] / diffs[0] == pytest.approx(4.0, rel=1e-4)  # quadratic in rho
    # the check discriminates: a flipped Coriolis sign or swapped K misses by metres
    nl = solve_ivp(rotating_rhs, (0, T), X0, method="DOP853", rtol=1e-12, atol=1e-12).y[:3, -1]
    for bad in ("coriolis", "K"):
        Ab = A.copy()
        if bad == "coriolis":
            Ab[3:6, 3:6] *= -1
        else:
            Ab[3, 0], Ab[4, 1] = Ab[4, 1], Ab[3, 0]
        assert np.linalg.norm(expm(Ab * T)[:3] @ X0 - nl) > 1e4 * diffs[0]


def C_IO(t):
    """Orbit frame axes in I from the circular orbit's geometry (orbit in the I x-y plane)."""
    c, s = math.cos(N * t), math.sin(N * t)
    xh = np.array([c, s, 0.0])  # radial, away from Earth
    zh = np.array([-s, c, 0.0])  # along-track (velocity direction)
    return np.column_stack([xh, np.cross(zh, xh), zh])


def Cdot_IO(t):
    c, s = math.cos(N * t), math.sin(N * t)
    return N * np.column_stack([[-s, c, 0.0], [0.0, 0.0, 0.0], [-c, -s, 0.0]])


def inertial_rhs(t, x, C_IB=None, f_B=None):
    """Relative motion of the vehicle in I, target on its circular orbit; optional thrust C_IB(t) f_B."""
    rt = R0 * np.array([math.cos(N * t), math.sin(N * t), 0.0])
    r = rt + x[:3]
    a = -MU * r / np.linalg.norm(r) ** 3 + MU * rt / R0**3
    if f_B is not None:
        a = a + C_IB(t) @ f_B
    return np.concatenate([x[3:], a])


def o_to_i(t, x_O):
    C, Cd = C_IO(t), Cdot_IO(t)
    return np.concatenate([C @ x_O[:3], C @ x_O[3:] + Cd @ x_O[:3]])


def i_to_o(t, x_I):
    C, Cd = C_IO(t), Cdot_IO(t)
    p = C.T @ x_I[:3]
    return np.concatenate([p, C.T @ (x_I[3:] - Cd @ p)])


def two_body(t, x):
    """Both bodies on their own two-body orbits in I: x = [r_t, v_t, r_c, v_c]."""
    out = np.empty(12)
    for i in (0, 6):
        r = x[i:i + 3]
        out[i:i + 3] = x[i + 3:i + 6]
        out[i + 3:i + 6] = -MU * r / np.linalg.norm(r) ** 3
    return out


def orbit_axes(r, v):
    """C_IO from the target's state (x radial, y against the normal, z = x × y) and omega_IO_I = h/r^2."""
    xh = r / np.linalg.norm(r)
    h = np.cross(r, v)
    yh = -h / np.linalg.norm(h)
    return np.column_stack([xh, yh, np.cross(xh, yh)]), h / (r @ r)


def test_rotating_frame_matches_inertial_two_body():
    T = 600.0
    rt0, vt0 = np.array([R0, 0.0, 0.0]), np.array([0.0, R0 * N, 0.0])
    C0, w0 = orbit_axes(rt0, vt0)
    rc0 = rt0 + C0 @ X0[:3]
    vc0 = vt0 + C0 @ X0[3:] + np.cross(w0, C0 @ X0[:3])
    y = solve_ivp(two_body, (0, T), np.concatenate([rt0, vt0, rc0, vc0]), method="DOP853",
                  rtol=1e-13, atol=1e-10).y[:, -1]
    C, w = orbit_axes(y[0:3], y[3:6])
    assert np.allclose(C.T @ w, sd.omega_IO_O(N), rtol=0, atol=1e-12 * N)  # the frame's rate, geometrically
    d = y[6:9] - y[0:3]
    got = np.concatenate([C.T @ d, C.T @ (y[9:12] - y[3:6] - np.cross(w, d))])
    rot = solve_ivp(rotating_rhs, (0, T), X0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    assert np.allclose(got[:3], rot[:3], atol=2e-8)
    assert np.allclose(got[3:], rot[3:], atol=1e-10)
    # with the orbit rate of the other sign the rotating frame misses by metres
    bad = solve_ivp(rotating_rhs, (0, T), X0, args=(-sd.omega_IO_O(N),), method="DOP853", rtol=1e-12).y[:, -1]
    assert np.linalg.norm(bad[:3] - got[:3]) > 1.0


# --- strapdown with perfect IMU samples -------------------------------------------------------

W0 = np.array([0.02, -0.03, 0.05])
WOB = np.array([0.1, 0.2, -0.1])


def q_IB(t):
    """Analytic attitude with a time-varying (coning) body rate, up to ~0.08 rad/s."""
    return quat_mul(quat_mul(dcm_to_quat(np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])), exp_quat(W0 * t)),
                    exp_quat(WOB * math.sin(0.3 * t)))


def q_OB_true(t):
    return dcm_to_quat(C_IO(t).T @ quat_to_dcm(q_IB(t)))


def test_perfect_imu_reproduces_attitude_and_position():
    dt, T = 0.01, 60.0
    f_B = np.array([2e-3, -1e-3, 3e-3])  # constant in body axes [m/s^2]
    x0_O = np.array([0.3, -0.2, 0.6, 0.01, -0.005, 0.02])
    ts = np.arange(0, int(round(T / dt)) + 1) * dt
    ine = solve_ivp(inertial_rhs, (0, T), o_to_i(0.0, x0_O), args=(lambda t: quat_to_dcm(q_IB(t)), f_B),
                    method="DOP853", rtol=1e-12, atol=1e-13, t_eval=ts[::1000])
    state = sd.NominalState.from_arrays(0.0, x0_O[:3], x0_O[3:], q_OB_true(0.0))
    q_prev = q_IB(0.0)
    for k in range(1, len(ts)):
        q_now = q_IB(ts[k])
        gyro = log_quat(quat_mul(quat_conj(q_prev), q_now)) / dt
        state = sd.predict(state, ImuSample(ts[k], dt, gyro, f_B), N)
        q_prev = q_now
        if k % 1000 == 0:
            assert rotation_angle(quat_mul(quat_conj(q_OB_true(ts[k])), state.q_OB)) < 1e-9
            truth = i_to_o(ts[k], ine.y[:, k // 1000])
            assert np.linalg.norm(state.p_O - truth[:3]) < 1e-6, ts[k]
            # midpoint rule for C_OB(t) f_B: a bounded velocity error O(dt^2 |f| |omega|)
            assert np.linalg.norm(state.v_O - truth[3:]) < 5e-8, ts[k]
    assert state.t == ts[-1]
    assert np.linalg.norm(state.p_O - x0_O[:3]) > 1.0  # the thrust moved it


def _state():
    return sd.NominalState.from_arrays(1.0, [0, 0, 0.6], [0, 0, 0], [1, 0, 0, 0])


def test_time_must_move_forward():
    for t in (1.0, 0.5, float("nan")):
        with pytest.raises(ValueError, match="t="):
            sd.predict(_state(), ImuSample(t, 0.01, [0, 0, 0], [0, 0, 0]), N)


def test_nan_sample_names_the_field():
    with pytest.raises(ValueError, match="omega_IB_B"):
        sd.predict(_state(), ImuSample(1.01, 0.01, [0, float("nan"), 0], [0, 0, 0]), N)
    with pytest.raises(ValueError, match="f_B"):
        sd.predict(_state(), ImuSample(1.01, 0.01, [0, 0, 0], [0, 0, float("inf")]), N)
    with pytest.raises(ValueError, match="q_OB"):
        sd.NominalState.from_arrays(0.0, [0, 0, 0], [0, 0, 0], [0, 0, 0, 0])


# --- thrust prediction: eq. 5 driven by the commanded thrust (docs/conventions.md, sec. 10) -----

def _pulses(t):
    """Commanded body specific force [m/s^2] at time t: a 0.2-0.5 s pulse each second, cycling axes."""
    k = int(math.floor(t + 1e-9))
    if not 0.2 <= t - k < 0.5 - 1e-9:
        return np.zeros(3)
    f = np.zeros(3)
    f[k % 3] = 8.9e-3 * (1.0 if (k // 3) % 2 == 0 else -1.0)  # a thruster pair: 2 x 0.02 N / 4.5 kg
    return f


def test_commanded_prediction_reproduces_cw_with_known_thrust():
    """With exact gyro samples and the commanded thrust equal to the true thrust, predict_commanded
    reproduces the linear Hill system integrated by solve_ivp (segment by segment of constant body
    thrust, the body turning at 0.05 rad/s relative to O) to < 1e-6 m over 60 s; the accelerometer
    reading plays no part."""
    dt, T = 0.01, 60.0
    A = sd.hill_matrix(N)
    q0 = exp_quat([0.4, -0.2, 0.9])
    w_OB = np.array([0.03, -0.02, 0.035])  # [rad/s] constant body rate relative to O
    C0 = quat_to_dcm(q0)

    def q_OB(t):
        return quat_mul(q0, exp_quat(w_OB * t))

    def q_IB(t):  # C_IO(t) = exp(omega_IO_O t) (docs/conventions.md, sec. 4)
        return quat_mul(exp_quat(sd.omega_IO_O(N) * t), q_OB(t))

    x = np.array([0.3, -0.2, 0.6, 0.01, -0.005, 0.002])
    edges = sorted({0.0, 10.0, 20.0, 30.0, 40.0, 50.0, T} | {k + d for k in range(60) for d in (0.2, 0.5)})
    truth = {}
    for a, b in zip(edges[:-1], edges[1:]):
        f_B = _pulses(0.5 * (a + b))
        sol = solve_ivp(lambda t, y, f_B=f_B: A @ y + np.concatenate([np.zeros(3), C0 @ exp_so3(w_OB * t) @ f_B]),
                        (a, b), x, method="DOP853", rtol=1e-12, atol=1e-15)
        x = sol.y[:, -1]
        truth[round(b, 6)] = x
    state = sd.NominalState.from_arrays(0.0, [0.3, -0.2, 0.6], [0.01, -0.005, 0.002], q_OB(0.0))
    q_prev = q_IB(0.0)
    for k in range(1, int(round(T / dt)) + 1):
        t = k * dt
        q_now = q_IB(t)
        gyro = log_quat(quat_mul(quat_conj(q_prev), q_now)) / dt
        accel = [1.0, -2.0, 3.0]  # nonsense: the thrust prediction must not read it
        state = sd.predict_commanded(state, ImuSample(t, dt, gyro, accel), N, _pulses(t - 0.5 * dt))
        q_prev = q_now
        if k % 1000 == 0:
            want = truth[round(t, 6)]
            assert np.linalg.norm(state.p_O - want[:3]) < 1e-6, t
            assert np.linalg.norm(state.v_O - want[3:]) < 5e-8, t
            assert rotation_angle(quat_mul(quat_conj(q_OB(t)), state.q_OB)) < 1e-9
    # the thrust really moved it: without it the vehicle ends 13 cm elsewhere
    free = sd.hill_discrete(N, T)[0] @ np.array([0.3, -0.2, 0.6, 0.01, -0.005, 0.002])
    assert np.linalg.norm(free[:3] - state.p_O) > 0.05


def test_commanded_force_is_checked():
    imu = ImuSample(1.01, 0.01, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="f_cmd_B"):
        sd.predict_commanded(_state(), imu, N, [0.0, float("nan"), 0.0])
    with pytest.raises(ValueError, match="f_cmd_B"):
        sd.predict_commanded(_state(), imu, N, [0.0, 1.0])
    with pytest.raises(ValueError, match="f_B"):  # the accelerometer sample is still checked
        sd.predict_commanded(_state(), ImuSample(1.01, 0.01, [0, 0, 0], [0, float("nan"), 0]), N, [0, 0, 0])
    # zero command and zero bias: the same step as the accelerometer prediction with zero reading
    a = sd.predict_commanded(_state(), imu, N, np.zeros(3))
    b = sd.predict(_state(), imu, N)
    assert np.array_equal(a.p_O, b.p_O) and np.array_equal(a.v_O, b.v_O) and np.array_equal(a.q_OB, b.q_OB)


def test_float_translation_step_equals_the_matrix_product():
    """``propagate`` writes eq. 5 out on the non-zeros of ``[Phi | Gamma]``; the truth is the 6x9
    matrix product of the held-input transition (:func:`hill_discrete`) on ``[p; v; C_m f]``, with the
    mid-interval attitude of :func:`attitude_step`, for random states, inputs, rates and steps."""
    rng = np.random.default_rng(21)
    for _ in range(200):
        n = float(rng.choice([0.0, 1.13e-3, 10.0 ** rng.uniform(-4, -1)]))
        dt = float(rng.choice([0.01, 0.1, rng.uniform(1e-4, 2.0)]))
        q = rng.standard_normal(4)
        x = sd.NominalState.from_arrays(0.0, rng.uniform(-2, 2, 3), rng.uniform(-0.05, 0.05, 3), q)
        th = rng.standard_normal(3) * 1e-3
        f = rng.standard_normal(3) * 1e-2
        got = sd.propagate(x, dt, dt, n, *th, *f)
        qm, qe = sd.attitude_step(x.q_OB.tolist(), n, dt, *th)
        Cm = np.array(quat_to_dcm_floats(*qm)).reshape(3, 3)
        Phi, Gam = sd.hill_discrete(n, dt)
        want = Phi @ np.concatenate([x.p_O, x.v_O]) + Gam @ (Cm @ f)
        scale = np.abs(Phi) @ np.abs(np.concatenate([x.p_O, x.v_O])) + np.abs(Gam) @ np.abs(Cm @ f)
        assert np.all(np.abs(np.concatenate([got.p_O, got.v_O]) - want) <= 1e-15 * scale + 1e-300)
        assert np.array_equal(got.q_OB, np.array(qe)) and got.t == dt


def test_attitude_step_is_the_quaternion_composition():
    """``attitude_step`` written out against eq. 6 in evnav.frames: ``q_end = exp_quat((0, n dt, 0)) ⊗ q
    ⊗ exp_quat(dtheta)`` (normalised, w >= 0) and ``q_mid`` the same over ``dt/2`` and ``dtheta/2``;
    increments down to 1e-10 rad (the small-angle branch)."""
    from evnav.frames import exp_quat, quat_mul, quat_normalize
    rng = np.random.default_rng(22)
    for k in range(300):
        n, dt = float(10.0 ** rng.uniform(-4, -1)), float(rng.uniform(1e-3, 1.0))
        q = quat_normalize(rng.standard_normal(4))
        th = rng.standard_normal(3) * (1e-10 if k % 3 == 0 else 1e-2)
        qm, qe = sd.attitude_step(q.tolist(), n, dt, *th)
        want_e = quat_normalize(quat_mul(quat_mul(exp_quat([0.0, n * dt, 0.0]), q), exp_quat(th)))
        want_m = quat_mul(quat_mul(exp_quat([0.0, 0.5 * n * dt, 0.0]), q), exp_quat(0.5 * th))
        np.testing.assert_allclose(qe, want_e, rtol=0, atol=1e-15)
        np.testing.assert_allclose(qm, want_m, rtol=0, atol=1e-15)
