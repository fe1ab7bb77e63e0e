"""The onboard model of the commanded thrust, for the dynamics-driven prediction (docs/navigation.md).

The navigator knows what it commanded: each thruster's on-time from the start of the control period,
its nominal force direction in B and its thrust. From that it computes the mean specific force over
any interval, and the mass it has left (propellant used = Σ F t / (Isp g0)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evnav.constants import G0
from evnav.messages import ThrusterCommand


@dataclass(frozen=True, slots=True)
class ThrustState:
    """The run state of a :class:`ThrustModel` (:meth:`ThrustModel.snapshot`): the mass estimate [kg],
    the propellant left [kg] (inf: not tracked), the command in force (None before the first) and the
    latest end of its firings [s]."""

    mass_kg: float
    propellant_kg: float
    cmd: ThrusterCommand | None
    end_max_s: float


class ThrustModel:
    """Commanded specific force from thruster commands.

    ``dirs_B`` (N, 3) unit force directions on the vehicle, ``thrust_N`` [N] per thruster,
    ``mass_kg`` [kg] wet mass at the start, ``isp_s`` [s] specific impulse, ``propellant_kg`` [kg]
    the propellant on board at the start (part of ``mass_kg``; None: not tracked, the mass estimate
    only has to stay positive). A command that would use more propellant than is left is refused.
    """

    def __init__(self, dirs_B: np.ndarray, thrust_N: float, mass_kg: float, isp_s: float, *,
                 propellant_kg: float | None = None):
        d = np.asarray(dirs_B, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3 or not np.all(np.isfinite(d)):
            raise ValueError(f"thruster dirs_B must be finite (N, 3), got shape {d.shape}")
        for name, v in (("thrust_N", thrust_N), ("mass_kg", mass_kg), ("isp_s", isp_s)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"thrust model {name} must be finite and > 0, got {v!r}")
        self.F_dirs = d.T * float(thrust_N)  # (3, N): force of each thruster when on [N]
        self.thrust_N = float(thrust_N)
        self.isp_s = float(isp_s)
        self.mass_kg = float(mass_kg)
        if propellant_kg is not None and not (np.isfinite(propellant_kg) and 0.0 <= propellant_kg < mass_kg):
            raise ValueError(f"thrust model propellant_kg={propellant_kg!r} must lie in [0, mass_kg={mass_kg!r})")
        self.propellant_kg = np.inf if propellant_kg is None else float(propellant_kg)  # left [kg]
        self._cmd: ThrusterCommand | None = None
        self._end_max = -np.inf  # latest end of a firing of the current command [s]
        # what the general formula gives with every overlap 0 (signed zeros as F_dirs * 0.0); shared, read-only
        self._F_off = self.F_dirs * 0.0
        self._F_off.setflags(write=False)

    def propellant_for(self, cmd: ThrusterCommand) -> float:
        """Propellant [kg] that ``cmd`` uses; ``ValueError`` naming the field for a command this model
        cannot take: wrong thruster count, on-times outside ``[0, period_s]``, time going backwards, or
        more propellant than is left (or than the mass estimate holds)."""
        on = np.asarray(cmd.on_time_s, dtype=float)
        n = self.F_dirs.shape[1]
        vals = on.tolist() if on.ndim == 1 else []  # the checks on floats: a command per control period
        if on.shape != (n,) or not all(0.0 <= v < math.inf for v in vals):  # NaN fails too
            raise ValueError(f"thruster command on_time_s must be {n} finite values >= 0, got {on.tolist()!r}")
        if n and max(vals) > cmd.period_s * (1.0 + 1e-9):
            raise ValueError(f"thruster command on_time_s max {max(vals)!r} s is longer than its "
                             f"period_s={cmd.period_s!r} s")
        if self._cmd is not None and cmd.t < self._cmd.t:
            raise ValueError(f"thruster command time went backwards: {cmd.t} s after {self._cmd.t} s")
        used = self.thrust_N * float(on.sum()) / (self.isp_s * G0)
        if used > self.propellant_kg or not self.mass_kg - used > 0.0:
            left = min(self.propellant_kg, self.mass_kg)
            raise ValueError(f"thruster command at t={cmd.t!r} s would use {used:.6g} kg of propellant; the thrust "
                             f"model has {left:.6g} kg left (mass estimate {self.mass_kg:.6g} kg)")
        return used

    def command(self, cmd: ThrusterCommand, used_kg: float | None = None) -> None:
        """A new command takes over from its start time; its propellant leaves the mass estimate.
        Checked first (:meth:`propellant_for`): a refused command changes nothing. ``used_kg``: what
        :meth:`propellant_for` returned for ``cmd`` in this model's present state (not checked again)."""
        used = self.propellant_for(cmd) if used_kg is None else used_kg
        self._cmd = cmd
        on = cmd.on_time_s
        self._end_max = float(cmd.t + on.max()) if on.size else -np.inf  # = max of cmd.t + on (rounding is monotone)
        self.mass_kg -= used
        self.propellant_kg -= used

    def snapshot(self) -> ThrustState:
        """The run state now, for :meth:`restore`."""
        return ThrustState(self.mass_kg, self.propellant_kg, self._cmd, self._end_max)

    def restore(self, state: ThrustState) -> None:
        """Take this model back to ``state`` (the object stays the same)."""
        if not isinstance(state, ThrustState):
            raise ValueError(f"restore takes a ThrustState from ThrustModel.snapshot, got {type(state).__name__}")
        self.mass_kg, self.propellant_kg, self._cmd, self._end_max = (state.mass_kg, state.propellant_kg, state.cmd,
                                                                       state.end_max_s)

    def thruster_specific_forces(self, t0: float, t1: float) -> np.ndarray:
        """Each thruster's mean commanded specific force [m/s^2] (3, N), B axes, over ``(t0, t1]`` [s].

        An interval in which no thruster fires (most IMU samples) gets one shared read-only array
        without any array arithmetic (the IMU-rate path)."""
        cmd = self._cmd
        if cmd is None or t1 <= t0:
            return np.zeros_like(self.F_dirs)
        a = max(t0, cmd.t)
        if self._end_max <= a or t1 <= a:  # every min(on_end, t1) - a <= 0: every overlap clips to 0
            F = self._F_off
            if F.flags.writeable:  # a deep copy does not keep the flag
                F.setflags(write=False)
            return F
        on_end = cmd.t + np.asarray(cmd.on_time_s)
        overlap = np.clip(np.minimum(on_end, t1) - a, 0.0, None)  # each thruster's on-time in the interval
        return self.F_dirs * (overlap / (self.mass_kg * (t1 - t0)))
