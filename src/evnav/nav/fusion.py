"""Delayed fusion: a fix for a past time, fused where it belongs by re-processing the inputs since.

The buffer keeps the inputs of the last ``buffer_s`` seconds (IMU samples, thruster commands, pose
fixes) and, every so often, a :class:`Checkpoint`: the filter's and the thrust model's run state
before one of them. A fix for time ``t`` goes into the input sequence at ``t`` (an IMU sample spanning
``t`` is split there); the filter is restored to the last checkpoint before it and the inputs from
there are replayed, so the estimate is the one a navigator with an instant matcher would have had for
the same inputs (re-processing, the exact treatment of out-of-sequence measurements; Astrobee
registers each image's capture time for the same reason: Coltin et al., "Localization from Visual
Landmarks on a Free-flying Robot", IROS 2016; docs/navigation.md, sec. 5). The filter and the
thrust model stay the same objects throughout: their state is restored into them
(:meth:`ErrorStateEKF.restore`, :meth:`ThrustModel.restore`), so outside references stay valid.

The buffer also keeps the nominal pose after each input (re-propagated by every replay): the
trajectory scans are assembled on (:meth:`DelayedFusion.pose_at`).
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from dataclasses import dataclass, replace
from operator import itemgetter
from typing import NamedTuple

import numpy as np

from evnav.messages import FixReport, ImuSample, PoseFix, ThrusterCommand
from evnav.nav.eskf import ErrorStateEKF, FilterState
from evnav.nav.scan import interpolate_pose
from evnav.nav.thrust_model import ThrustModel, ThrustState

EPS_T = 1e-9  # [s] times this close are the same instant

_time = itemgetter(0)  # of a pose-history entry (t, p_O, q_OB)


class Event(NamedTuple):
    """One input in the buffer: ``kind`` "imu" (``msg`` an ImuSample), "cmd" (a ThrusterCommand) or
    "fix" (a PoseFix; ``bypass``: past the filter's ambiguity guard; ``reset_with``: the evidence of
    an earlier gated fix, :meth:`ErrorStateEKF.update_pose`); ``t`` [s] its time."""

    kind: str
    t: float
    msg: ImuSample | ThrusterCommand | PoseFix
    bypass: bool = False
    reset_with: dict | None = None


@dataclass(frozen=True, slots=True)
class Checkpoint:
    """The run state at ``t`` [s], before the input ``event_index`` of the buffer."""

    t: float
    event_index: int
    filter_state: FilterState
    thrust_state: ThrustState | None


def predict(ekf: ErrorStateEKF, thrust_model: ThrustModel | None, imu: ImuSample) -> None:
    """One prediction step; in the model prediction driven by the commanded thrust over the sample.
    ``imu`` passed :meth:`ImuSample.check` (every sample in the buffer came through the navigator's door)."""
    if ekf.prediction == "thrust":
        ekf.predict(imu, f_thr_B=thrust_model.thruster_specific_forces(imu.t - imu.dt, imu.t), checked=True)
    else:
        ekf.predict(imu, checked=True)


def command(ekf: ErrorStateEKF, thrust_model: ThrustModel | None, cmd: ThrusterCommand) -> dict | None:
    """A command starts: the model prediction first fuses the accelerometers over the period that
    ended; returns that update's report (None without one). The command is checked before anything
    changes."""
    used_kg = None if thrust_model is None else thrust_model.propellant_for(cmd)
    rep = None
    if ekf.prediction == "thrust" and ekf.accel_block_s > 0.0:
        rep = ekf.update_accel()  # the thrust model's state is untouched: used_kg still holds
    if thrust_model is not None:
        thrust_model.command(cmd, used_kg)
    return rep


class DelayedFusion:
    """The filter, the thrust model and the inputs of the last ``buffer_s`` [s] (see the module).

    A checkpoint is saved ``checkpoint_every_s`` [s] apart (and when :meth:`checkpoint` is called);
    the pose history reaches ``history_s`` [s] back, or to the oldest checkpoint if that is older.
    """

    def __init__(self, ekf: ErrorStateEKF, thrust_model: ThrustModel | None, *, buffer_s: float,
                 checkpoint_every_s: float, history_s: float):
        self.ekf = ekf
        self.thrust_model = thrust_model
        self.buffer_s = float(buffer_s)
        self.checkpoint_every_s = float(checkpoint_every_s)
        self.history_s = float(history_s)
        self._events: list[Event] = []
        self._ckpts: list[Checkpoint] = []
        self._hist: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, p_O, q_OB) after each input
        self.record_pose()
        self.checkpoint()

    @property
    def oldest_t(self) -> float:
        """Time [s] of the oldest state kept: a fix may refer back to it."""
        return self._ckpts[0].t

    # ---------------------------------------------------------------- inputs
    def predict(self, imu: ImuSample) -> None:
        """Predict over ``imu``, checked by the caller (:meth:`ImuSample.check`), and buffer it."""
        predict(self.ekf, self.thrust_model, imu)
        self._events.append(Event("imu", float(imu.t), imu))
        self.record_pose()
        if self.ekf.t - self._ckpts[-1].t >= self.checkpoint_every_s - EPS_T:
            self.checkpoint()

    def command(self, cmd: ThrusterCommand) -> dict | None:
        rep = command(self.ekf, self.thrust_model, cmd)
        self._events.append(Event("cmd", float(cmd.t), cmd))
        self.record_pose()
        return rep

    def insert_fix(self, fix: PoseFix, bypass: bool, reset_with: dict | None = None) -> FixReport:
        """Fuse ``fix`` at ``fix.t``: restore the last state saved before it, replay the inputs up to
        ``fix.t`` (splitting the IMU sample that spans it), update, replay the rest; the states saved
        after ``fix.t`` and the pose history are rewritten on the way. The caller checks that
        ``fix.t`` lies in ``[oldest_t, ekf.t]``. ``bypass`` and ``reset_with`` go to
        :meth:`ErrorStateEKF.update_pose`, at every replay too."""
        t = float(fix.t)
        ev = self._events
        pos = len(ev)  # the fix goes after the IMU samples ending by t and before commands from t on
        while pos > 0 and ((ev[pos - 1].kind != "cmd" and ev[pos - 1].t > t + EPS_T)
                           or (ev[pos - 1].kind == "cmd" and ev[pos - 1].t >= t - EPS_T)):
            pos -= 1
        if pos == len(ev):  # nothing after it: update the live filter
            ev.append(Event("fix", t, fix, bypass, reset_with))
            rep = self.ekf.update_pose(fix, guard=not bypass, reset_with=reset_with)
            self.record_pose()
            return rep
        if ev[pos].kind == "imu" and ev[pos].msg.t - ev[pos].msg.dt < t - EPS_T:  # the sample spans t: split it
            imu = ev[pos].msg
            t0 = imu.t - imu.dt
            ev[pos:pos + 1] = [Event("imu", t, ImuSample(t=t, dt=t - t0, omega_IB_B=imu.omega_IB_B, f_B=imu.f_B)),
                               Event("imu", imu.t, ImuSample(t=imu.t, dt=imu.t - t, omega_IB_B=imu.omega_IB_B,
                                                             f_B=imu.f_B))]
            self._shift_after(pos, 1)
            pos += 1
        ev.insert(pos, Event("fix", t, fix, bypass, reset_with))
        self._shift_after(pos, 1)
        k = max(i for i, c in enumerate(self._ckpts) if c.event_index <= pos)
        start = self._ckpts[k]
        self._restore(start)
        del self._hist[bisect_left(self._hist, start.t - EPS_T, key=_time):]  # times never decrease
        self.record_pose()
        later: dict[int, list[int]] = {}  # event index -> the checkpoints after k saved there, rewritten on the way
        for j in range(k + 1, len(self._ckpts)):
            later.setdefault(self._ckpts[j].event_index, []).append(j)
        rep = None
        for i in range(start.event_index, len(ev)):
            e = ev[i]
            if e.kind == "imu":
                predict(self.ekf, self.thrust_model, e.msg)
            elif e.kind == "cmd":
                command(self.ekf, self.thrust_model, e.msg)
            else:
                r = self.ekf.update_pose(e.msg, guard=not e.bypass, reset_with=e.reset_with)
                rep = r if i == pos else rep
            self.record_pose()
            for j in later.get(i + 1, ()):
                self._ckpts[j] = self._saved(self._ckpts[j].t, i + 1)
        return rep

    # ---------------------------------------------------------------- states
    def checkpoint(self) -> None:
        """Save the filter and the thrust model now; forget what the buffer no longer needs."""
        self._ckpts.append(self._saved(self.ekf.t, len(self._events)))
        horizon = self.ekf.t - self.buffer_s
        while len(self._ckpts) > 1 and self._ckpts[1].t <= horizon + EPS_T:
            self._ckpts.pop(0)
        drop = self._ckpts[0].event_index
        if drop:
            del self._events[:drop]
            self._ckpts = [replace(c, event_index=c.event_index - drop) for c in self._ckpts]
        keep_t = min(self._ckpts[0].t, self.ekf.t - self.history_s)
        i = bisect_left(self._hist, keep_t, key=_time) - 1  # the last entry before keep_t
        if i > 0:
            del self._hist[:i]

    def _saved(self, t: float, event_index: int) -> Checkpoint:
        tm = self.thrust_model
        return Checkpoint(t, event_index, self.ekf.snapshot(), None if tm is None else tm.snapshot())

    def _restore(self, c: Checkpoint) -> None:
        self.ekf.restore(c.filter_state)
        if self.thrust_model is not None:
            self.thrust_model.restore(c.thrust_state)

    def _shift_after(self, pos: int, by: int) -> None:
        """Input ``pos`` was inserted: checkpoints before later inputs move along."""
        self._ckpts = [replace(c, event_index=c.event_index + by) if c.event_index > pos else c for c in self._ckpts]

    # ---------------------------------------------------------------- pose history
    def record_pose(self) -> None:
        """Keep the nominal pose now (an update at the same instant replaces the prediction's)."""
        x = self.ekf.x
        if self._hist and self._hist[-1][0] >= x.t - EPS_T:
            self._hist[-1] = (x.t, x.p_O, x.q_OB)
        else:
            self._hist.append((x.t, x.p_O, x.q_OB))  # nominal arrays are never modified in place

    def pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Nominal ``(p_O, q_OB)`` at ``t`` [s], interpolated in the history (held beyond its ends)."""
        h = self._hist
        if t <= h[0][0]:
            return h[0][1], h[0][2]
        if len(h) == 1:
            return h[-1][1], h[-1][2]
        # the last i with h[i - 1].t <= t (times never decrease), at most the last interval
        i = min(bisect_right(h, t, key=_time), len(h) - 1)
        return interpolate_pose(t, h[i - 1], h[i])
