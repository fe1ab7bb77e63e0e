"""The filter's covariance block ``P+ = Phi P Phi^T + Q`` (paper eq. 10) by the sparsity of ``Phi``.

State layout of :class:`evnav.nav.eskf.ErrorStateEKF`: ``a = [dp_O, dv_O, dtheta_B]`` (9), the
biases ``[db_a, db_g]`` (6), the first-order fix-error states ``b`` (6 or none) and the thrust-scale
states ``s`` (one per thruster or none). Only the rows ``a`` of ``Phi`` are dense (``Phi_a``, 9 x n:
the 15-state transition's rows and ``Phi[0:6, s]``); the rest is diagonal: the biases and ``s`` are
random constants or walks (identity), ``b`` is ``rho I`` (docs/navigation.md, sec. 3). With
``D = diag(I, rho I, I)`` on the rows ``r`` after ``a``::

    P+_aa = Phi_a P Phi_a^T,   P+_ar = (Phi_a P)_r D,   P+_rr = D P_rr D,   then + Q

``Q`` lives in the first 15 states and on the diagonal of ``b``. Two (9 x n x n, 9 x n x 9) products
instead of two n x n x n; equal to the dense form to rounding (tests/test_cov_block.py).
"""

from __future__ import annotations

import numpy as np

from evnav.messages import N_ERR

NA = 9  # the dense rows of Phi: dp_O, dv_O, dtheta_B


def propagate(P: np.ndarray, Phi_a: np.ndarray, Q15: np.ndarray, B: slice, rho: float, Qb: np.ndarray) -> np.ndarray:
    """``Phi P Phi^T + Q`` for ``Phi`` with the rows ``Phi_a`` (9 x n) and ``rho I`` on the
    fix-error states ``B`` (an empty slice: none), identity elsewhere; ``Q15`` the first 15 states'
    block of ``Q``, ``Qb`` (len of ``B``) its diagonal on ``B``. ``P`` (n x n, symmetric) is not
    written to; the result is exactly symmetric."""
    Pa = Phi_a @ P  # rows a of Phi P (its rows r are D P_r)
    Paa = Pa @ Phi_a.T
    out = P.copy()
    out[:NA, :NA] = 0.5 * (Paa + Paa.T)
    if B.start != B.stop:
        out[B, NA:] *= rho
        out[NA:, B] *= rho
        Pa[:, B] *= rho
    Par = Pa[:, NA:]
    out[:NA, NA:] = Par
    out[NA:, :NA] = Par.T
    out[:N_ERR, :N_ERR] += Q15
    if B.start != B.stop:
        i = np.arange(B.start, B.stop)
        out[i, i] += Qb
    return out


def propagate_cross(c: np.ndarray, Phi_a: np.ndarray, B: slice, rho: float) -> np.ndarray:
    """``Phi c`` for a cross-covariance ``c`` (n x k) and ``Phi`` as in :func:`propagate`."""
    out = c.copy()
    out[:NA] = Phi_a @ c
    if B.start != B.stop:
        out[B] *= rho
    return out
