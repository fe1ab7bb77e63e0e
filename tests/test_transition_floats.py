"""``transition._transition`` builds its 3x3 blocks from float products; the truth here is the block
formula of :func:`transition.error_transition`'s docstring (docs/conventions.md, sec. 7 and 10) written
with numpy matrices, on random states, increments and forces, in both predictions."""

import numpy as np
import pytest

from evnav.frames import exp_so3, quat_to_dcm, skew
from evnav.nav import strapdown as sd
from evnav.nav.transition import ProcessNoise, _model_constants, _transition, _transition_constants


def _jr(a):
    """Right Jacobian of SO(3) (Solà 2017, eq. 143), as a matrix."""
    t = np.linalg.norm(a)
    K = skew(a)
    return np.eye(3) - (1 - np.cos(t)) / t**2 * K + (t - np.sin(t)) / t**3 * K @ K


@pytest.mark.parametrize("thrust", [False, True])
def test_float_blocks_equal_the_matrix_formula(thrust):
    rng = np.random.default_rng(9)
    noise = ProcessNoise(sigma_g=1e-4, sigma_a=1e-3, sigma_bg=1e-6, sigma_ba=1e-5, q_acc=1e-5)
    n = 1.13e-3
    for _ in range(100):
        dt = float(rng.choice([0.01, 0.1, 0.37]))
        x = sd.NominalState.from_arrays(0.0, rng.uniform(-1, 1, 3), np.zeros(3), rng.standard_normal(4))
        th = rng.standard_normal(3) * 10.0 ** rng.uniform(-2, -0.5)  # the closed-form Jr below cancels at smaller angles
        f = rng.standard_normal(3) * 1e-2
        q2 = 1e-8 if thrust else None
        Phi, Qd, Gam, Cm = _transition(x, n, dt, *th, *f, noise, q2)
        qm, _ = sd.attitude_step(x.q_OB.tolist(), n, dt, *th)
        C = quat_to_dcm(np.array(qm))
        M = -C @ skew(f)
        Phi0, G, Q0, X = (_model_constants if thrust else _transition_constants)(n, dt, noise)
        want = Phi0.copy()
        want[0:6, 6:9] = G @ M @ exp_so3(0.5 * th).T
        want[0:6, 9:12] = 0.0 if thrust else -G @ C
        want[0:6, 12:15] = -G @ M * (0.5 * dt) @ _jr(0.5 * th)
        want[6:9, 6:9] = exp_so3(th).T
        want[6:9, 12:15] = -dt * _jr(th)
        np.testing.assert_allclose(Phi, want, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(Cm, C, rtol=0, atol=1e-15)
        assert Gam is G
        if thrust:
            np.testing.assert_array_equal(Qd[0:6, 0:6], q2 * X)
        else:
            np.testing.assert_allclose(Qd[0:6, 9:12], X @ C, rtol=1e-12, atol=1e-30)
