"""The run state of :class:`evnav.nav.eskf.ErrorStateEKF` (:meth:`~evnav.nav.eskf.ErrorStateEKF.snapshot`,
:meth:`~evnav.nav.eskf.ErrorStateEKF.restore`): what the delayed fusion saves and goes back to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def copied(v):
    """A copy that shares nothing changeable: arrays (memory order kept, as ``copy.deepcopy`` does) and
    lists; the rest is immutable (numbers, strings, None, and nominal states, never changed in place)."""
    if isinstance(v, np.ndarray):
        return v.copy(order="K")
    return list(v) if isinstance(v, list) else v


@dataclass(frozen=True, slots=True)
class FilterState:
    """The run state of an :class:`ErrorStateEKF` at time ``t`` [s] (:meth:`ErrorStateEKF.snapshot`):
    the nominal state, the covariance of all states, the pending covariance block and accelerometer
    block sums, in the order of ``eskf._RUN_STATE``. Restoring it gives the filter back bit for bit."""

    t: float
    values: tuple
    history: tuple | None = None  # FilterHistory.mark() when the filter records its history
