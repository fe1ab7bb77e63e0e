"""IMU error model (eq. 1–4): conversions, exact bias bookkeeping, and seeded Monte Carlo statistics
(Allan deviation of the white part, random-walk growth of the biases, initial-bias spread)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evnav.constants import G0
from evnav.messages import ImuSample
from evnav.sensors.imu import NOISE_BLOCK, ImuSimulator, ImuSpec


def _collect(sim, n, dt, w=(0.0, 0.0, 0.0), f=(0.0, 0.0, 0.0)):
    g = np.empty((n, 3))
    a = np.empty((n, 3))
    bg = np.empty((n, 3))
    for k in range(n):
        s = sim.sample((k + 1) * dt, dt, w, f)
        g[k], a[k], bg[k] = s.omega_IB_B, s.f_B, sim.b_g
    return g, a, bg


def _allan_var(y, m):
    """Non-overlapping Allan variance of samples ``y`` (N, 3) for clusters of ``m`` samples."""
    k = y.shape[0] // m
    means = y[: k * m].reshape(k, m, -1).mean(axis=1)
    return 0.5 * np.mean(np.diff(means, axis=0) ** 2, axis=0), k - 1


def test_datasheet_conversions():
    s = ImuSpec.from_datasheet(gyro_arw_deg_rthr=0.1, gyro_bias_instability_deg_hr=1.0, gyro_bias_init_deg_hr=10.0,
                               accel_vrw_mps_rthr=0.06, accel_bias_instability_ug=50.0, accel_bias_init_ug=2000.0,
                               bias_tau_s=100.0, rate_hz=200.0)
    assert s.rate_hz == 200.0
    assert s.sigma_g == pytest.approx(0.1 * math.pi / 180 / 60)  # °/√h -> rad/√s
    assert s.sigma_bg0 == pytest.approx(10.0 * math.pi / 180 / 3600)
    assert s.sigma_a == pytest.approx(0.001)  # 0.06 m/s/√h = 0.001 m/s/√s
    assert s.sigma_ba0 == pytest.approx(2000e-6 * 9.80665)
    # random walk reaches the bias-instability Allan deviation at tau: K sqrt(tau/3) = B
    assert s.sigma_bg * math.sqrt(100.0 / 3.0) == pytest.approx(1.0 * math.pi / 180 / 3600)
    assert s.sigma_ba * math.sqrt(100.0 / 3.0) == pytest.approx(50e-6 * G0)


def test_default_is_the_hg4930():
    s = ImuSpec.default()
    assert "HG4930" in s.name
    assert s.rate_hz == 100.0
    assert s.sigma_g == pytest.approx(1.1636e-5, rel=1e-4)  # 0.04 °/√h
    assert s.sigma_a == pytest.approx(5.0e-4)  # 0.03 m/s/√h
    assert s.sigma_bg0 == pytest.approx(3.3937e-5, rel=1e-4)  # 7 °/h
    assert s.sigma_ba0 == pytest.approx(1.6671e-2, rel=1e-4)  # 1.7 mg
    assert s.sigma_a * 60 <= 0.03 + 1e-12  # tactical grade: VRW ≤ 0.03 m/s/√h


def test_perfect_imu_returns_truth():
    sim = ImuSimulator(ImuSpec(), np.random.default_rng(0))
    s = sim.sample(0.01, 0.01, [0.1, -0.2, 0.3], [1e-3, 2e-3, -3e-3])
    assert isinstance(s, ImuSample) and s.t == 0.01 and s.dt == 0.01
    np.testing.assert_array_equal(s.omega_IB_B, [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(s.f_B, [1e-3, 2e-3, -3e-3])


def test_biases_enter_the_output_exactly():
    spec = ImuSpec(sigma_bg=1e-4, sigma_ba=1e-3)  # random walks only, no white noise
    sim = ImuSimulator(spec, np.random.default_rng(1), b_a0=[1e-3, 0.0, -2e-3], b_g0=[0.0, 5e-5, 0.0])
    w, f = np.array([0.01, 0.02, -0.03]), np.array([0.1, 0.0, 0.05])
    prev = sim.b_g
    np.testing.assert_array_equal(sim.b_a, [1e-3, 0.0, -2e-3])
    for k in range(5):
        s = sim.sample(0.1 * (k + 1), 0.1, w, f)
        np.testing.assert_allclose(s.omega_IB_B, w + sim.b_g, rtol=0, atol=1e-17)
        np.testing.assert_allclose(s.f_B, f + sim.b_a, rtol=0, atol=1e-17)
        assert np.all(sim.b_g != prev)  # the bias walks every step
        prev = sim.b_g


def test_white_noise_allan_deviation():
    """White part: sample std sigma/sqrt(dt) and Allan deviation sigma/sqrt(tau) (IEEE Std 952, annex C)."""
    dt, n = 0.01, 2**16
    spec = ImuSpec(sigma_g=2e-4, sigma_a=3e-3)
    sim = ImuSimulator(spec, np.random.default_rng(2), b_a0=[0.5, -0.5, 0.1], b_g0=[0.01, 0.0, -0.02])
    g, a, _ = _collect(sim, n, dt)
    g -= sim.b_g
    a -= sim.b_a
    tol = 5.0 / math.sqrt(2 * (n * 3 - 1))
    assert np.sqrt(np.mean(g**2)) == pytest.approx(spec.sigma_g / math.sqrt(dt), rel=tol)
    assert np.sqrt(np.mean(a**2)) == pytest.approx(spec.sigma_a / math.sqrt(dt), rel=tol)
    for m in (1, 10, 100):
        tau = m * dt
        for y, sig in ((g, spec.sigma_g), (a, spec.sigma_a)):
            av, dof = _allan_var(y, m)
            # per axis, the variance estimate has relative std sqrt(2/dof) (chi-square); 4.5σ on the mean of 3
            assert np.mean(av) == pytest.approx(sig**2 / tau, rel=4.5 * math.sqrt(2.0 / (3 * dof)))
    assert abs(np.mean(g[1:] * g[:-1])) < 5 * np.mean(g**2) / math.sqrt(3 * n)  # uncorrelated in time


def test_bias_random_walk_growth():
    """Ensemble over independent IMUs: var(b(T) - b(0)) = sigma_b² T for both biases (eq. 3–4)."""
    spec = ImuSpec(sigma_bg=3e-5, sigma_ba=2e-4)
    dt, n, runs = 0.05, 200, 500
    rng = np.random.default_rng(3)
    dbg, dba = np.empty((runs, 3)), np.empty((runs, 3))
    for i in range(runs):
        sim = ImuSimulator(spec, rng, b_a0=np.zeros(3), b_g0=np.zeros(3))
        for k in range(n):
            sim.sample((k + 1) * dt, dt, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        dbg[i], dba[i] = sim.b_g, sim.b_a
    T = n * dt
    tol = 4.0 * math.sqrt(2.0 / (3 * runs))
    assert np.mean(dbg**2) == pytest.approx(spec.sigma_bg**2 * T, rel=tol)
    assert np.mean(dba**2) == pytest.approx(spec.sigma_ba**2 * T, rel=tol)
    assert abs(np.mean(dbg)) < 4 * spec.sigma_bg * math.sqrt(T / (3 * runs))


def test_allan_deviation_of_white_noise_plus_random_walk():
    """One long record: Allan variance = sigma²/tau + K² dt (2m² + 1)/(6m) (white plus discrete random walk;
    the second term tends to K² tau / 3, IEEE Std 952 annex C)."""
    dt, n = 0.01, 60000  # one 600 s mission at 100 Hz
    spec = ImuSpec(sigma_g=1e-4, sigma_bg=4e-5)
    sim = ImuSimulator(spec, np.random.default_rng(4), b_g0=np.zeros(3))
    g, _, _ = _collect(sim, n, dt)
    for m in (1, 30, 1000):
        tau = m * dt
        av, dof = _allan_var(g, m)
        expect = spec.sigma_g**2 / tau + spec.sigma_bg**2 * dt * (2 * m * m + 1) / (6 * m)
        # random-walk differences are correlated with their neighbours: widen the chi-square band
        assert np.mean(av) == pytest.approx(expect, rel=6.0 * math.sqrt(2.0 / (3 * dof)))
    white_only = spec.sigma_g**2 / (1000 * dt)
    assert np.mean(_allan_var(g, 1000)[0]) > 3.0 * white_only  # the random walk dominates at 10 s


def test_initial_bias_spread_and_given_biases():
    spec = ImuSpec.default()
    rng = np.random.default_rng(5)
    sims = [ImuSimulator(spec, rng) for _ in range(4000)]
    ba = np.array([s.b_a for s in sims])
    bg = np.array([s.b_g for s in sims])
    tol = 4.0 / math.sqrt(2 * ba.size)
    assert np.sqrt(np.mean(ba**2)) == pytest.approx(spec.sigma_ba0, rel=tol)
    assert np.sqrt(np.mean(bg**2)) == pytest.approx(spec.sigma_bg0, rel=tol)
    assert abs(np.corrcoef(ba[:, 0], bg[:, 0])[0, 1]) < 0.07
    sim = ImuSimulator(spec, rng, b_a0=[1.0, 2.0, 3.0], b_g0=[4.0, 5.0, 6.0])
    np.testing.assert_array_equal(sim.b_a, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(sim.b_g, [4.0, 5.0, 6.0])


def test_seeded_runs_repeat():
    out = []
    for _ in range(2):
        sim = ImuSimulator(ImuSpec.default(), np.random.default_rng(42))
        out.append(np.array([sim.sample(0.01 * (k + 1), 0.01, (0, 0, 0), (0, 0, 0)).f_B for k in range(10)]))
    np.testing.assert_array_equal(out[0], out[1])


def test_samples_equal_eq_1_to_4_with_twelve_draws_per_sample():
    """The simulator draws its noise blocks ahead; the samples must equal eq. 1–4 evaluated with twelve
    standard normals drawn per sample from the same seed (biases first, eq. 3–4; then the outputs),
    across several blocks and with a dt that changes."""
    spec = ImuSpec.default()
    sim = ImuSimulator(spec, np.random.default_rng(9))
    ref = np.random.default_rng(9)
    d0 = ref.standard_normal(6)
    ba, bg = spec.sigma_ba0 * d0[:3], spec.sigma_bg0 * d0[3:]
    w, f = np.array([0.01, -0.02, 0.03]), np.array([1e-3, 2e-3, -4e-3])
    t = 0.0
    for k in range(2 * NOISE_BLOCK + 37):
        dt = 0.01 if k % 3 else 0.02
        t += dt
        s = sim.sample(t, dt, w, f)
        n = ref.standard_normal(12)
        bg = bg + spec.sigma_bg * math.sqrt(dt) * n[0:3]
        ba = ba + spec.sigma_ba * math.sqrt(dt) * n[3:6]
        np.testing.assert_array_equal(s.omega_IB_B, w + bg + spec.sigma_g / math.sqrt(dt) * n[6:9])
        np.testing.assert_array_equal(s.f_B, f + ba + spec.sigma_a / math.sqrt(dt) * n[9:12])
        np.testing.assert_array_equal(sim.b_g, bg)
        np.testing.assert_array_equal(sim.b_a, ba)


@pytest.mark.parametrize(
    "t, dt, w, f, match",
    [
        (0.02, 0.0, (0, 0, 0), (0, 0, 0), "dt"),
        (0.02, -0.01, (0, 0, 0), (0, 0, 0), "dt"),
        (0.01, 0.01, (0, 0, 0), (0, 0, 0), "forward"),
        (0.005, 0.01, (0, 0, 0), (0, 0, 0), "forward"),
        (float("nan"), 0.01, (0, 0, 0), (0, 0, 0), "finite"),
        (0.02, 0.01, (0, float("nan"), 0), (0, 0, 0), "omega_IB_B_true_mean"),
        (0.02, 0.01, (0, 0, 0), (0, 0), "f_B_true_mean"),
        (0.02, 0.01, (0, 0, 0), (0, float("inf"), 0), "f_B_true_mean"),
    ],
)
def test_sample_rejects_bad_input(t, dt, w, f, match):
    sim = ImuSimulator(ImuSpec.default(), np.random.default_rng(0))
    sim.sample(0.01, 0.01, (0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match=match):
        sim.sample(t, dt, w, f)


def test_spec_rejects_bad_values():
    with pytest.raises(ValueError, match="sigma_g"):
        ImuSpec(sigma_g=-1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        ImuSpec(rate_hz=0.0)
    with pytest.raises(ValueError, match="accel_vrw_mps_rthr"):
        ImuSpec.from_datasheet(accel_vrw_mps_rthr=float("nan"))
    with pytest.raises(ValueError, match="bias_tau_s"):
        ImuSpec.from_datasheet(bias_tau_s=0.0)
    with pytest.raises(ValueError, match="b_g0"):
        ImuSimulator(ImuSpec(), np.random.default_rng(0), b_g0=[0.0, 1.0])
    with pytest.raises(ValueError, match="rng"):
        ImuSimulator(ImuSpec(), 42)
