"""The navigator: strapdown prediction, scan assembly, model matching and the EKF, tied together.

Onboard software: it sees IMU samples, laser profiles and the known shape model, never the truth.

- ``on_imu``: eq. 5-6 prediction and covariance propagation (:mod:`evnav.nav.eskf`), driven by the
  accelerometers (the paper) or, with ``prediction="thrust"``, by the commanded thrust.
- ``on_command``: the thruster command just sent; in the thrust prediction the accelerometers over
  the period that ended are fused as a measurement (docs/navigation.md).
- ``on_profile``: the profile is stored; when the scan window is full, its scan becomes a fix or the
  report of why not (:func:`evnav.nav.scan_fix.scan_fix`: assembly with the predicted relative motion,
  matching or acquisition, verification, assembly sensitivity), without touching the filter.

The fix refers to the scan's reference time ``t_ref`` and is ready ``match_latency_s`` later (a
matcher thread); its report comes back from the ``on_imu`` or ``on_profile`` call during which it
lands. It is fused where it belongs by the delayed-fusion buffer (:mod:`evnav.nav.fusion`): the filter
and the thrust model are restored to their state saved before ``t_ref``, updated, and the inputs
received since are replayed up to now, so the estimate is the one a navigator with an instant matcher
would have had for the same inputs (docs/navigation.md, sec. 5). The filter (:attr:`Navigator.ekf`) stays the same object
throughout. :meth:`Navigator.apply_fix` does it for a fix from a matcher outside, for any time in
the buffer. Every input is checked before anything changes: a refused one leaves the navigator as it was.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from evnav import frames
from evnav.messages import (
    IDX_P,
    IMU_CONTINUITY_S,
    FixReport,
    ImuSample,
    LaserProfile,
    NavState,
    PoseFix,
    ThrusterCommand,
)
from evnav.nav.eskf import ErrorStateEKF
from evnav.nav.fusion import EPS_T as _EPS_T
from evnav.nav.fusion import DelayedFusion
from evnav.nav.scan_fix import ScanOutcome, no_fix, pose_prior_T, scan_fix
from evnav.nav.shape import ShapeQueries
from evnav.nav.thrust_model import ThrustModel

# The shipped matcher settings (evnav.config.NavConfig), where they differ from match_scan's and
# acquire's own defaults; a caller's match_kwargs / acquire_kwargs override them key by key.
MATCH_DEFAULTS = {"sigma_m": 5e-4, "min_eig": 0.02, "min_cos_incidence": 0.0}
ACQUIRE_DEFAULTS = {"pin_sigma_m": 0.015}
RESET_WINDOWS = 3  # a lost navigator's gated acquisition may reset the filter with one this many windows older
NO_DATA = "too few points"  # FixReport.reason of a window with no surface in view (not a rejection)


class Navigator:
    """Loosely coupled laser/IMU navigation in the target's orbit frame.

    Parameters are plain values: ``model`` is the known shape model (``closest``, ``cast_rays``),
    ``T_OT`` the station's constant pose in O, ``T_BS`` the laser sensor's mount in B.
    ``match_latency_s`` [s] is the time from a scan's reference time to its fix; ``buffer_s`` [s] how
    far back a fix may refer (default ``max(2, 2 match_latency_s + scan_window_s)``). A scan is
    acquired (:func:`evnav.nav.acquire.acquire`, ``acquire_kwargs``) when the prior standard
    deviation of the scan centroid across the surface exceeds ``acquire_sigma_m`` [m] or the
    navigator is lost. ``verify_sigma_m`` [m] > 0: a tracking match is matched again from starts a
    prior σ away along each direction it claims where the prior σ exceeds this, and keeps only the
    directions where they agree (:func:`evnav.nav.verify.verify_match`); 0 verifies nothing.
    ``verify_pick_m`` [m] > 0: an acquired pick is verified too, from the pick moved by at most this
    (:func:`evnav.nav.scan_fix.scan_fix`); 0: not. ``verify_pick_margin`` [-] > 0: a pick's direction the
    matcher does not pull back along is kept when the acquisition's score of the points worsens by this
    on both sides (a rail's edge; a smooth cylinder's axis does not: docs/survey.md, sec. 8).
    ``sight_share_min`` [-] in [0, 1): a tracking match is refused when fewer of its points lie where the
    sensor's lines of sight at its pose meet the model (:func:`evnav.nav.scan_fix.scan_fix`); 0: not checked
    (the shipped 0.8: docs/navigation.md, sec. 4).
    A lost navigator keeps the evidence of a gated acquisition; when the next acquisition, at most
    :data:`RESET_WINDOWS` windows later, is gated too and agrees with it on the pose error, the filter's
    covariance is widened by that error and the fix fused (:func:`evnav.nav.updates.evidence_agree`;
    docs/navigation.md, sec. 4).
    ``match_kwargs`` go to every :func:`match_scan` on top of :data:`MATCH_DEFAULTS` and the sensor's
    position ``T_BS`` as the view origin. The defaults are the shipped configuration
    (:class:`evnav.config.NavConfig`, built by :func:`evnav.nav.factory.build_navigator`).
    """

    def __init__(
        self,
        ekf: ErrorStateEKF,
        model: ShapeQueries,
        T_OT: np.ndarray,
        T_BS: np.ndarray,
        thrust_model: ThrustModel | None = None,
        *,
        scan_window_s: float = 1.0,
        max_scan_points: int = 250,
        min_scan_points: int = 200,
        match_kwargs: dict | None = None,
        lost_sigma_m: float = 0.10,
        degraded_sigma_m: float = 0.02,
        lost_rejections: int = 5,
        assembly_errors: bool = True,
        match_latency_s: float = 0.2,
        buffer_s: float | None = None,
        acquire_sigma_m: float = 0.015,
        acquire_kwargs: dict | None = None,
        verify_sigma_m: float = 0.003,
        verify_pick_m: float = 0.015,
        verify_pick_margin: float = 0.05,
        sight_share_min: float = 0.8,
    ):
        if ekf.prediction == "thrust" and thrust_model is None:
            raise ValueError("the thrust prediction needs the thrust model of the commands")
        for name, v in (("scan_window_s", scan_window_s), ("acquire_sigma_m", acquire_sigma_m)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"navigator {name} must be > 0, got {v!r}")
        if not (np.isfinite(match_latency_s) and match_latency_s >= 0):
            raise ValueError(f"navigator match_latency_s must be >= 0, got {match_latency_s!r}")
        self.model = model
        self.T_OT = np.asarray(T_OT, float)
        self.T_TO = frames.transform_inv(self.T_OT)
        self.T_BS = np.asarray(T_BS, float)
        self.scan_window_s = float(scan_window_s)
        self.max_scan_points = int(max_scan_points)
        self.min_scan_points = int(min_scan_points)
        self.match_kwargs = {**MATCH_DEFAULTS, "view_origin_B": self.T_BS[:3, 3].copy(), **(match_kwargs or {})}
        self.lost_sigma_m = lost_sigma_m
        self.degraded_sigma_m = degraded_sigma_m
        self.lost_rejections = lost_rejections
        self.assembly_errors = bool(assembly_errors)  # fixes carry their scan-assembly sensitivity
        self.match_latency_s = float(match_latency_s)
        self.buffer_s = float(buffer_s) if buffer_s is not None else max(2.0, 2.0 * match_latency_s + scan_window_s)
        if not (np.isfinite(self.buffer_s) and self.buffer_s >= self.match_latency_s):
            raise ValueError(f"navigator buffer_s={buffer_s!r} must be finite and >= match_latency_s")
        self.acquire_sigma_m = float(acquire_sigma_m)
        self.acquire_kwargs = {**ACQUIRE_DEFAULTS, **(acquire_kwargs or {})}
        if not (np.isfinite(verify_sigma_m) and verify_sigma_m >= 0):
            raise ValueError(f"navigator verify_sigma_m must be >= 0, got {verify_sigma_m!r}")
        self.verify_sigma_m = float(verify_sigma_m)
        if not (np.isfinite(verify_pick_m) and verify_pick_m >= 0):
            raise ValueError(f"navigator verify_pick_m must be >= 0, got {verify_pick_m!r}")
        self.verify_pick_m = float(verify_pick_m)
        if not (np.isfinite(verify_pick_margin) and verify_pick_margin >= 0):
            raise ValueError(f"navigator verify_pick_margin must be >= 0, got {verify_pick_margin!r}")
        self.verify_pick_margin = float(verify_pick_margin)
        if not (np.isfinite(sight_share_min) and 0.0 <= sight_share_min < 1.0):
            raise ValueError(f"navigator sight_share_min must be in [0, 1), got {sight_share_min!r}")
        self.sight_share_min = float(sight_share_min)
        self._fusion = DelayedFusion(ekf, thrust_model, buffer_s=self.buffer_s, checkpoint_every_s=self.scan_window_s,
                                     history_s=2.0 * self.scan_window_s + 1.0)
        self._profiles: list[LaserProfile] = []
        self._due: list[tuple[float, ScanOutcome]] = []  # (due time [s], outcome), by due time
        self._rejections_in_row = 0
        self._last_accept_t = -np.inf
        self._gated_acquisition: dict | None = None  # evidence of the last acquired fix, when it was gated

    @property
    def ekf(self) -> ErrorStateEKF:
        """The filter: the same object for the navigator's life (delayed fixes restore states into it)."""
        return self._fusion.ekf

    @property
    def thrust_model(self) -> ThrustModel | None:
        """The thrust model of the commands (the same object for the navigator's life)."""
        return self._fusion.thrust_model

    # ---------------------------------------------------------------- inputs
    def on_imu(self, imu: ImuSample) -> FixReport | None:
        """Predict over one IMU sample; returns the report of a delayed fix that became ready.
        ``ValueError`` naming the field for a bad sample (:meth:`ImuSample.check`) and for one that
        does not start where the last one ended (the navigation time, to ``IMU_CONTINUITY_S``; a caller
        bridging a gap hands over the sample with ``dt`` spanning it)."""
        t_now = self.ekf.t
        imu.check()
        if not abs(imu.t - imu.dt - t_now) <= IMU_CONTINUITY_S:
            what = "goes back before" if imu.t <= t_now else "does not start at"
            raise ValueError(f"IMU sample (t={imu.t!r} s, dt={imu.dt!r} s) {what} the navigation time {t_now!r} s: "
                             f"samples must follow each other (t - dt of one = t of the previous)")
        self._fusion.predict(imu)
        return self._apply_due()

    def on_command(self, cmd: ThrusterCommand) -> dict | None:
        """The command starting now; returns the accelerometer update of the period that ended.
        ``ValueError`` naming the field, before anything changes, for a bad command
        (:meth:`ThrusterCommand.check`) or one the thrust model refuses."""
        return self._fusion.command(cmd.check())

    def on_profile(self, prof: LaserProfile) -> FixReport | None:
        """Store one profile; returns the report of a fix that became ready (with no latency: the fix
        of the scan window this profile closed). A window that the laser left unfinished (no profile
        for a window's length after its end) is dropped when the profiles come back, not closed with
        them. ``ValueError`` naming the field for a bad profile (:meth:`LaserProfile.check`), one ahead
        of the navigation time or before the previous one."""
        t_now = self.ekf.t
        prof.check()
        if prof.t > t_now + _EPS_T:
            raise ValueError(f"laser profile at t={prof.t:.6f} s is ahead of the navigation time {t_now:.6f} s")
        if self._profiles and prof.t < self._profiles[-1].t:
            raise ValueError(f"laser profile time went backwards: {prof.t:.6f} s after {self._profiles[-1].t:.6f} s")
        if self._profiles and prof.t - self._profiles[0].t >= 2.0 * self.scan_window_s - _EPS_T:
            # the laser went quiet before this window was full (a dropout): a scan closed now would put
            # profiles from before the gap at now's reference time, as if they had just been taken
            self._profiles = []
        elif self._profiles and prof.t - self._profiles[0].t >= self.scan_window_s - _EPS_T:
            self._close_window()
        self._profiles.append(prof)
        return self._apply_due()

    def apply_fix(self, fix: PoseFix, *, bypass_guard: bool = False) -> FixReport:
        """Fuse a fix for its own time ``fix.t`` [s] now (a matcher running outside): the filter is taken
        back to ``fix.t``, updated, and the inputs since are replayed. ``bypass_guard`` lets directions
        through that the filter's ambiguity guard would hold back (for a fix whose ambiguity was ruled
        out, as acquisition does). ``ValueError`` for a fix from the future or older than the buffer."""
        t = float(fix.t)
        if not np.isfinite(t) or t > self.ekf.t + _EPS_T:
            raise ValueError(f"pose fix at t={fix.t!r} s is ahead of the navigation time {self.ekf.t:.6f} s")
        oldest = self._fusion.oldest_t
        if t < oldest - _EPS_T:
            raise ValueError(f"pose fix at t={t:.6f} s is older than the {self.buffer_s:.3g} s buffer "
                             f"(oldest state kept: t={oldest:.6f} s)")
        return self._fuse(fix, bypass_guard, {})

    def mark_lost(self) -> None:
        """Inputs went missing for longer than the filter can bridge (an IMU gap in a recording): the
        navigator reports itself lost, and acquires the next scan, until a fix is accepted."""
        self._rejections_in_row = max(self._rejections_in_row, self.lost_rejections)

    # ---------------------------------------------------------------- outputs
    def state(self) -> NavState:
        return self.ekf.nav_state(self.status())

    def status(self) -> str:
        # sqrt(max(diag P[IDX_P])) on floats: a NaN or a negative variance gives NaN, as np.sqrt(np.max(...)) did
        d = self.ekf.P.diagonal()[IDX_P].tolist()
        m = max(d)
        sig = math.sqrt(m) if m >= 0.0 and not any(map(math.isnan, d)) else math.nan
        if sig > self.lost_sigma_m or self._rejections_in_row >= self.lost_rejections:
            return "lost"
        if sig > self.degraded_sigma_m or self.ekf.t - self._last_accept_t > 5.0 * self.scan_window_s:
            return "degraded"
        return "tracking"

    # ---------------------------------------------------------------- fixes
    def _record_pose(self) -> None:
        self._fusion.record_pose()

    def _insert_fix(self, fix: PoseFix, bypass: bool, reset_with: dict | None = None) -> FixReport:
        """Fuse ``fix`` at ``fix.t`` (:meth:`DelayedFusion.insert_fix`)."""
        return self._fusion.insert_fix(fix, bypass, reset_with)

    def _apply_due(self) -> FixReport | None:
        """Apply the earliest outcome whose time has come; returns its report."""
        if not self._due or self._due[0][0] > self.ekf.t + _EPS_T:
            return None
        o = self._due.pop(0)[1]
        if isinstance(o.out, PoseFix):
            return self._fuse(o.out, o.bypass, o.extra)
        if o.out.reason != NO_DATA:  # a failed match counts as a rejection, an empty window does not
            self._rejections_in_row += 1
        return replace(o.out, extra={**o.out.extra, **o.extra, "lag_s": self.ekf.t - o.out.t})

    def _fuse(self, fix: PoseFix, bypass: bool, extra: dict) -> FixReport:
        # lost, and the last acquisition was gated too, at most RESET_WINDOWS windows ago: if this one agrees
        # with it on the pose error, the filter's covariance is what is wrong (docs/navigation.md, sec. 4)
        g = self._gated_acquisition
        reset_with = g if (bypass and g is not None and self.status() == "lost"
                           and float(fix.t) - g["t"] <= RESET_WINDOWS * self.scan_window_s + _EPS_T) else None
        rep = self._insert_fix(fix, bypass, reset_with)
        rep_extra = dict(rep.extra)
        evidence = rep_extra.pop("evidence", None)
        self._gated_acquisition = evidence if bypass else None
        if rep.accepted:
            self._rejections_in_row = 0
            self._last_accept_t = max(self._last_accept_t, float(fix.t))
        else:
            self._rejections_in_row += 1
        return replace(rep, n_points=int(fix.n_points), observed=int(fix.observed),
                       extra={**rep_extra, **extra, "info": np.array(fix.info), "lag_s": self.ekf.t - float(fix.t)})

    # ---------------------------------------------------------------- scans
    def _close_window(self) -> None:
        """Turn the scan of the window just closed into its outcome (:func:`scan_fix`); schedule it."""
        profiles, self._profiles = self._profiles, []
        x = self.ekf.x
        t_ref, due = x.t, x.t + self.match_latency_s
        self._fusion.checkpoint()
        n_raw = int(sum(p.pts_S.shape[0] for p in profiles))
        if n_raw < self.min_scan_points:  # no surface in view: not a rejection of a fix
            self._schedule(due, ScanOutcome(no_fix(t_ref, NO_DATA, n_raw), {}))
            return
        poses = [self._fusion.pose_at(p.t) for p in profiles]  # the trajectory as re-propagated by the latest fixes
        P_T = pose_prior_T(self.ekf.P, self.T_TO[:3, :3])
        kw = self.ekf.update_kw
        self._schedule(due, scan_fix(
            self.model, profiles, poses, x, P_T, self.T_OT, self.T_BS, lost=self.status() == "lost",
            max_points=self.max_scan_points, match_kwargs=self.match_kwargs, acquire_sigma_m=self.acquire_sigma_m,
            acquire_kwargs=self.acquire_kwargs, verify_sigma_m=self.verify_sigma_m, verify_pick_m=self.verify_pick_m,
            verify_pick_margin=self.verify_pick_margin, sight_share_min=self.sight_share_min,
            info_rot_scale_m=kw["info_rot_scale_m"], info_eig_min=kw["info_eig_min"], assembly_errors=self.assembly_errors))

    def _schedule(self, due: float, outcome: ScanOutcome) -> None:
        self._due.append((due, outcome))
        self._due.sort(key=lambda d: d[0])
