"""Error-state EKF for the nominal state of :mod:`evnav.nav.strapdown` (paper eq. 7-13).

Error state (15, layout ``messages.IDX_*``): ``dx = [dp_O, dv_O, dtheta_B, db_a, db_g]`` with
``p = p^ + dp``, ``v = v^ + dv``, ``q = q^ ⊗ exp(dtheta)``, ``b = b^ + db`` (truth ⊖ estimate).
The derivation of every block is in docs/conventions.md, sec. 6-10. Vocabulary as in filterpy:
``x`` (nominal), ``P``, ``F``/``Phi``, ``Q``, ``H``, ``R``, ``K``, ``y``, ``S``.

- :func:`pose_update` (:mod:`evnav.nav.updates`) fuses a :class:`messages.PoseFix` through its
  information matrix, keeping the prior in directions the fix does not constrain (projected update),
  with a chi-square gate;
- :class:`ErrorStateEKF` holds ``x`` and ``P``, propagates ``P`` with :mod:`evnav.nav.transition`
  over blocks of samples, and may carry six (or twelve) more states: the fix error that the shape
  model's as-built deviation causes, a Gauss-Markov process over the distance flown
  (docs/navigation.md, sec. 3); with ``prediction="thrust"`` eq. 5 is driven by
  the commanded thrust and the accelerometers are a measurement (:meth:`ErrorStateEKF.update_accel`,
  correlated-noise update; docs/conventions.md, sec. 10).
- :meth:`ErrorStateEKF.record_history` keeps what the RTS smoother needs after the pass
  (:mod:`evnav.nav.smoother`, docs/navigation.md, sec. 7); the estimate is the same with or without it.
"""

from __future__ import annotations

import math

import numpy as np

from evnav import frames
from evnav.messages import IDX_BA, N_ERR, FixReport, ImuSample, NavState, PoseFix
from evnav.nav import strapdown as sd
from evnav.nav.eskf_checks import check_fix_error, check_nominal, check_P0, check_settings, check_thrust_states
from evnav.nav.eskf_state import FilterState, copied
from evnav.nav.smoother import FilterHistory
from evnav.nav.transition import (  # noqa: F401  (error_transition, ProcessNoise: part of this module's API)
    ProcessNoise,
    _check_prediction,
    _transition,
    error_transition,
    fix_error_prior,
    fix_error_transition,
    predict_cov,
)
from evnav.nav.updates import (  # noqa: F401  (the update functions: part of this module's API)
    IDX_FIX,
    INFO_ROT_SCALE_M,
    _eye,
    _kalman_update,
    _pose_update,
    chi2_gate,
    error_state,
    inject,
    kalman_update3,
    nees,
    pose_residual,
    pose_update,
    pose_update_full,
)

_I3 = np.eye(3)
# What ErrorStateEKF changes as it runs (everything else is fixed at construction): snapshot/restore.
_RUN_STATE = ("x", "_P", "_b", "_s", "_last_omega_m", "_start", "_pending", "_sum", "_sum_thr", "_prediction",
              "_thrust_pred", "_acc_t0", "_acc", "_acc_thr", "_cxs")


THRUST_SCALE_SIGMA = 0.02  # prior 1-sigma of each thruster's thrust-scale error (nav.assumed_thrust_scale_error_pct)
# The textbook filter, for derivations and comparisons (``ErrorStateEKF(..., **TEXTBOOK)``): a fix
# keeps its full point information, no share of the prior, no ambiguity guard, no fix-error states.
TEXTBOOK = {"info_scale": 1.0, "prior_frac": 0.0, "max_prior_sigma_m": math.inf, "fix_error_pos_m": 0.0,
            "fix_error_att_rad": 0.0}


class ErrorStateEKF:
    """Nominal state ``x`` and covariance ``P`` of the error state, driven by IMU samples and pose fixes.

    ``n`` [rad/s] mean motion; ``noise`` the noise densities. ``prediction``: ``"imu"`` (the paper:
    eq. 5 driven by the accelerometers) or ``"thrust"`` (eq. 5 driven by the commanded specific force
    given to :meth:`predict`, the accelerometers fused by :meth:`update_accel`; docs/conventions.md,
    sec. 10). ``cov_every`` > 1 propagates ``P`` once per block of that many samples, with the block's
    mean rate and specific force and the state at its start (the nominal state is still propagated
    every sample); ``P`` is brought up to date before every update and whenever it is read (``P``,
    ``nav_state``), so reading it every sample makes the blocks single samples. The default 10 keeps
    100 Hz prediction at about a quarter of the per-sample cost, within 1e-5 (correlation units) of it.
    ``gate_prob`` gates pose fixes and accelerometer blocks; ``floor_*`` are white fix-error floors,
    remaining keywords: :func:`pose_update`.

    ``fix_error_pos_m`` [m], ``fix_error_att_rad`` [rad] (1σ per axis, either non-zero) and
    ``fix_error_length_m`` [m] add the fix error as states ``IDX_FIX`` (``b = [p_O; theta_B]``): the
    error the shape model's as-built deviation puts into every fix, alike for fixes taken close
    together. It decorrelates with the distance flown ``|dp|`` per block
    (:func:`transition.fix_error_transition`): ``fix_error_order`` 1 a first-order Gauss-Markov
    process (six states), 2 a smooth second-order one with the rates ``b'`` per metre (twelve states,
    ``[b; b']``); a fix measures ``pose + b`` (Bryson and Henrikson 1968; Bar-Shalom et al. 2001,
    sec. 8.3). ``P`` is the 15x15 marginal either way.

    ``n_thrusters`` and ``thrust_scale_sigma`` > 0 ("thrust" only) add one state per thruster after
    them: its thrust-scale error ``s_j`` (true thrust = nominal (1 + s_j)), a random constant of that
    1σ, estimated from the accelerometers and the fixes when :meth:`predict` gets each thruster's
    force (docs/conventions.md, sec. 11; :attr:`thrust_scale`, :attr:`P_thrust_scale`).
    ``thrust_scale_sigma`` None: 0.02 where the states apply (``n_thrusters`` > 0, "thrust"), else 0.

    The defaults are the shipped configuration (:class:`evnav.config.NavConfig`, which
    :func:`evnav.nav.factory.build_ekf` unpacks): the thrust prediction, floors 0.5 mm and 0.3°, fix
    error 2 mm and 0.3° over 0.5 m, 4 % of the point information (of 250 points), 30 % of the prior, the 0.1 m
    ambiguity guard. ``info_eig_min`` [1/m^2] and ``info_rot_scale_m`` [m] are no settings: they define
    which directions of a fix count as measured (100 m^-2: a 0.1 m sigma) in the matcher's units. The
    pure functions (:func:`pose_update`) keep the textbook defaults (full information, no prior
    share, no guard) that their tests derive against.
    """

    def __init__(self, nominal: sd.NominalState, P0: np.ndarray, n: float, noise: ProcessNoise, *,
                 prediction: str = "thrust", cov_every: int = 10, gate_prob: float = 0.9999,
                 floor_pos_m: float = 5e-4, floor_att_rad: float = math.radians(0.3), info_eig_min: float = 100.0,
                 info_rot_scale_m: float = INFO_ROT_SCALE_M,
                 max_prior_sigma_m: float = 0.1, fix_error_pos_m: float = 2e-3,
                 fix_error_att_rad: float = math.radians(0.3), fix_error_length_m: float = 0.5, fix_error_order: int = 1,
                 info_scale: float = 0.04, prior_frac: float = 0.3, n_thrusters: int = 0,
                 thrust_scale_sigma: float | None = None):
        check_nominal(nominal)
        P0 = np.array(P0, dtype=float)
        check_P0(P0)
        check_settings(n, noise, cov_every, gate_prob, {"floor_pos_m": floor_pos_m, "floor_att_rad": floor_att_rad},
                        {"info_eig_min": info_eig_min, "info_rot_scale_m": info_rot_scale_m, "info_scale": info_scale},
                        max_prior_sigma_m, prior_frac)
        _check_prediction(prediction)
        check_fix_error(fix_error_pos_m, fix_error_att_rad, fix_error_length_m, fix_error_order)
        if thrust_scale_sigma is None:  # the shipped 2 % wherever the states apply
            thrust_scale_sigma = THRUST_SCALE_SIGMA if n_thrusters and prediction == "thrust" else 0.0
        check_thrust_states(thrust_scale_sigma, n_thrusters, prediction)
        self.x = nominal
        self._fix_var = np.array([fix_error_pos_m**2] * 3 + [fix_error_att_rad**2] * 3)
        self._fix_length = float(fix_error_length_m)
        self._fix_order = int(fix_error_order)
        nb = 6 * self._fix_order if self._fix_var.any() else 0
        ns = int(n_thrusters) if thrust_scale_sigma > 0.0 else 0
        self._nx = N_ERR + nb + ns
        self._B = slice(N_ERR, N_ERR + nb)  # all fix-error states (IDX_FIX, the errors a fix measures, first)
        self._S = slice(N_ERR + nb, self._nx)  # thrust-scale errors, one per thruster
        self._P = np.zeros((self._nx, self._nx))
        self._P[:N_ERR, :N_ERR] = 0.5 * (P0 + P0.T)
        if nb:
            self._P[self._B, self._B] = fix_error_prior(self._fix_var, self._fix_length, self._fix_order)
        self._P[self._S, self._S] = thrust_scale_sigma**2 * np.eye(ns)
        self._H_acc = np.zeros((3, self._nx))  # the accelerometer update's H without the thrust-scale columns
        self._H_acc[:, IDX_BA] = np.eye(3)
        self._diagB = slice(N_ERR * (self._nx + 1), (N_ERR + nb) * (self._nx + 1), self._nx + 1)  # fix-error diagonal, flat
        self._b = np.zeros(nb)  # estimate of the fix-error states
        self._s = np.zeros(ns)  # estimate of the thrust-scale errors
        self.n = float(n)
        self.noise = noise
        self.cov_every = int(cov_every)
        self.update_kw = dict(gate_prob=gate_prob, floor_pos_m=floor_pos_m, floor_att_rad=floor_att_rad,
                              info_eig_min=info_eig_min, info_rot_scale_m=info_rot_scale_m,
                              max_prior_sigma_m=max_prior_sigma_m, info_scale=info_scale, prior_frac=prior_frac)
        self._omega_IO_O = sd.omega_IO_O(self.n)
        self._last_omega_m = np.zeros(3)
        self._start = nominal  # state at the start of the pending covariance block
        self._pending = 0
        # block sums: omega_m dt (3), driving force dt (3: f_m or f_cmd), |f_cmd|^2 dt; per thruster f dt
        self._sum = [0.0] * 7
        self._sum_thr = np.zeros((3, self._s.size))
        self._prediction = prediction
        self._thrust_pred = prediction == "thrust"
        self._F_idle = (None, None)  # (read-only f_thr_B of no firing, its (f_cmd_B, f_sq)) last seen
        self._history: FilterHistory | None = None  # the smoother's record (record_history)
        self._state_read = None  # (x, _P, _last_omega_m, NavState) of the last nav_state read
        self._reset_accel_block()

    @property
    def t(self) -> float:
        """Time [s] of the estimate."""
        return self.x.t

    @property
    def P(self) -> np.ndarray:
        """Error-state covariance at ``x.t`` (15x15; the marginal of all states with fix errors)."""
        self._flush()
        return self._P[:N_ERR, :N_ERR]

    @property
    def fix_error(self) -> tuple[float, float, float, int]:
        """The fix-error model ``(sigma_pos [m], sigma_att [rad], length [m], order)`` (zero sigmas: no
        such states)."""
        return float(np.sqrt(self._fix_var[0])), float(np.sqrt(self._fix_var[3])), self._fix_length, self._fix_order

    @property
    def b_fix(self) -> np.ndarray:
        """Estimate of the fix error ``[p_O; theta_B]`` (6,; zeros without the fix-error states)."""
        return self._b[:6].copy() if self._b.size else np.zeros(6)

    @property
    def P_fix(self) -> np.ndarray:
        """Covariance of the fix-error estimate ``b_fix`` (6x6; zeros without the fix-error states)."""
        self._flush()
        return self._P[IDX_FIX, IDX_FIX].copy() if self._b.size else np.zeros((6, 6))

    @property
    def thrust_scale(self) -> np.ndarray:
        """Estimate of each thruster's thrust-scale error ``s`` (true thrust = nominal (1 + s)); empty
        without the thrust-scale states."""
        return self._s.copy()

    @property
    def P_thrust_scale(self) -> np.ndarray:
        """Covariance of :attr:`thrust_scale` (NxN; 0x0 without the states)."""
        self._flush()
        return self._P[self._S, self._S].copy()

    @property
    def prediction(self) -> str:
        """``"imu"`` or ``"thrust"`` (see the class docstring)."""
        return self._prediction

    @property
    def accel_block_s(self) -> float:
        """Time [s] since the last accelerometer update (or the start, or the last mode change): the
        longest block :meth:`update_accel` may average."""
        return self.x.t - self._acc_t0

    def snapshot(self) -> FilterState:
        """A copy of the run state now (nothing is brought up to date first: restoring it continues the
        pending covariance block exactly)."""
        h = self._history
        return FilterState(self.x.t, tuple(copied(getattr(self, k)) for k in _RUN_STATE),
                           None if h is None else h.mark())

    @property
    def history(self) -> FilterHistory | None:
        """The smoother's record of this filter (:meth:`record_history`), None if it keeps none."""
        return self._history

    def record_history(self, epoch_s: float = 1.0) -> FilterHistory:
        """Keep, from now on, what :func:`evnav.nav.smoother.smooth` needs (epochs at least ``epoch_s``
        [s] apart where no accelerometer block is open). Recording changes nothing in the estimate.
        Call it before the first sample."""
        if self._pending or self._cxs is not None:
            raise ValueError("record_history must be called before the first IMU sample")
        self._history = FilterHistory(epoch_s)
        self._history.epoch(self.x, np.concatenate([self._b, self._s]), self._P)
        return self._history

    def close_history(self) -> None:
        """An epoch at the current time, the last of the history (before :func:`smoother.smooth`)."""
        h = self._history
        if h is not None:
            self._flush()
            if not h.epochs or self.x.t > h.epochs[-1].t:
                h.epoch(self.x, np.concatenate([self._b, self._s]), self._P)

    def _epoch_if_due(self) -> None:
        """Take an epoch when one is due and no accelerometer block is open (its noise would correlate
        the epoch's error with a later update's: smoother.py)."""
        h = self._history
        if h is not None and self._cxs is None and self._pending == 0 and h.due(self.x.t):
            h.epoch(self.x, np.concatenate([self._b, self._s]), self._P)

    def restore(self, state: FilterState) -> None:
        """Take this filter back to ``state`` (from :meth:`snapshot` of this filter or one built alike);
        the object stays the same, so references to it see the restored estimate."""
        if not isinstance(state, FilterState) or len(state.values) != len(_RUN_STATE):
            raise ValueError(f"restore takes a FilterState from ErrorStateEKF.snapshot, got {type(state).__name__}")
        if state.values[1].shape != self._P.shape:
            raise ValueError(f"filter state has {state.values[1].shape[0]} states, this filter {self._nx}")
        for k, v in zip(_RUN_STATE, state.values):
            setattr(self, k, copied(v))
        if self._history is not None and state.history is not None:
            self._history.rewind(state.history)

    def set_prediction(self, prediction: str) -> None:
        """Switch the prediction (e.g. to ``"imu"`` when accelerometer blocks keep failing the gate).
        ``P`` is brought up to date first and a new accelerometer block starts."""
        _check_prediction(prediction)
        self._flush()
        self._prediction = prediction
        self._thrust_pred = prediction == "thrust"
        self._reset_accel_block()

    def _reset_accel_block(self) -> None:
        self._acc_t0 = self.x.t
        self._acc = [0.0] * 7  # sums over the accelerometer block: f_m dt (3), f_cmd dt (3), |f_cmd|^2 dt
        self._acc_thr = np.zeros((3, self._s.size))  # per-thruster commanded specific force dt
        self._cxs = None  # E[dx s_B^T] (nx3), s_B the sensed acceleration error integrated over the block

    def predict(self, imu: ImuSample, f_cmd_B=None, f_thr_B=None, *, checked: bool = False) -> None:
        """Propagate the nominal state with one IMU sample (eq. 5-6) and, per block, ``P`` (eq. 10).

        ``f_cmd_B`` [m/s^2] (3,): mean commanded specific force over the sample interval in B (thruster
        on-times x nominal thrust directions / estimated mass), zero if None; used by the "thrust"
        prediction only (ignored by "imu"). Instead of it, ``f_thr_B`` (3, N): each thruster's share
        (:meth:`ThrustModel.thruster_specific_forces`); the prediction then uses
        ``f_thr_B (1 + s^)`` with the estimated thrust-scale errors, and the thrust-scale states (if
        any) learn from the sample (docs/conventions.md, sec. 11). ``checked``: ``imu`` passed
        :meth:`ImuSample.check` (the navigator's door), its vectors are not checked again.
        """
        x0 = self.x
        dt = sd.step_dt(x0.t, imu)
        wx, wy, wz, fx, fy, fz = sd.imu_floats(imu, checked)
        gx, gy, gz = x0.b_g.tolist()
        tx, ty, tz = (wx - gx) * dt, (wy - gy) * dt, (wz - gz) * dt
        idle = None  # (cx, cy, cz, f_sq) of a read-only f_thr_B seen before with no thruster fired
        if f_thr_B is not None and self._thrust_pred and f_thr_B is self._F_idle[0] and f_cmd_B is None:
            idle = self._F_idle[1]
        elif f_thr_B is not None and self._thrust_pred:
            if f_cmd_B is not None:
                raise ValueError("predict takes f_cmd_B or f_thr_B, not both")
            F = np.asarray(f_thr_B, dtype=float)
            n_thr = self._s.size or (F.shape[1] if F.ndim == 2 else -1)
            if F.shape != (3, n_thr) or not np.all(np.isfinite(F)):
                raise ValueError(f"f_thr_B must be a finite (3, N) array, N the thruster count of the "
                                 f"thrust-scale states ({self._s.size}), got shape {F.shape}")
            fired = F.any()
            if self._s.size and fired:
                Fdt = F * dt
                self._sum_thr += Fdt
                self._acc_thr += Fdt
                f_cmd_B = F @ (1.0 + self._s)
            else:
                f_cmd_B = F.sum(axis=1)
            f_sq = float(np.einsum("ij,ij->", F, F)) if fired else 0.0  # each thruster errs on its own
            if not fired and F is f_thr_B and not F.flags.writeable:  # cache what it gave: it cannot change
                self._F_idle = (F, sd.force_floats(f_cmd_B) + (f_sq,))
        if self._thrust_pred:
            if idle is not None:
                cx, cy, cz, f_sq = idle
            else:
                cx, cy, cz = (0.0, 0.0, 0.0) if f_cmd_B is None else sd.force_floats(f_cmd_B)
            self.x = sd.propagate(x0, float(imu.t), dt, self.n, tx, ty, tz, cx, cy, cz)
            fsq = (cx * cx + cy * cy + cz * cz if f_thr_B is None else f_sq) * dt
            a0, a1, a2, a3, a4, a5, a6 = self._acc
            self._acc = [a0 + fx * dt, a1 + fy * dt, a2 + fz * dt, a3 + cx * dt, a4 + cy * dt, a5 + cz * dt,
                         a6 + fsq]
        else:
            ax, ay, az = x0.b_a.tolist()
            self.x = sd.propagate(x0, float(imu.t), dt, self.n, tx, ty, tz, fx - ax, fy - ay, fz - az)
            cx, cy, cz, fsq = fx, fy, fz, 0.0
        if self._pending == 0:
            self._start = x0
        s0, s1, s2, s3, s4, s5, s6 = self._sum
        self._sum = [s0 + wx * dt, s1 + wy * dt, s2 + wz * dt, s3 + cx * dt, s4 + cy * dt, s5 + cz * dt, s6 + fsq]
        self._pending += 1
        self._last_omega_m = imu.omega_IB_B
        if self._pending >= self.cov_every:
            self._flush()

    def _flush(self) -> None:
        if self._pending == 0:
            return
        x0 = self._start
        T = sd.round_dt(self.x.t - x0.t)
        s0, s1, s2, s3, s4, s5, s6 = self._sum
        k = 1.0 / T
        gx, gy, gz = x0.b_g.tolist()
        tx, ty, tz = s0 - gx * T, s1 - gy * T, s2 - gz * T  # (mean omega_m - b_g) T
        noise = self.noise
        if self._thrust_pred:
            qs2 = noise.sensed_psd(s6 * k)
            Phi, Qd, Gam, Cm = _transition(x0, self.n, T, tx, ty, tz, s3 * k, s4 * k, s5 * k, noise,
                                           noise.q_acc**2 + qs2)
        else:
            ax, ay, az = x0.b_a.tolist()
            Phi, Qd, _, _ = _transition(x0, self.n, T, tx, ty, tz, s3 * k - ax, s4 * k - ay, s5 * k - az, noise)
        if self._nx > N_ERR:
            Phi_x, Q_x = _eye(self._nx).copy(), np.zeros((self._nx, self._nx))
            Phi_x[:N_ERR, :N_ERR], Q_x[:N_ERR, :N_ERR] = Phi, Qd
            if self._b.size:  # fix error: over the distance flown in the block
                dist = math.dist(self.x.p_O.tolist(), x0.p_O.tolist())
                if self._fix_order == 1:  # fix_error_transition's rho I and (1 - rho^2) diag(var), on the diagonal
                    rho = math.exp(-dist / self._fix_length)
                    Phi_x.reshape(-1)[self._diagB] = rho
                    Q_x.reshape(-1)[self._diagB] = (1.0 - rho * rho) * self._fix_var
                    self._b = rho * self._b  # = (rho I) @ b, exactly
                else:
                    Fb, Qb = fix_error_transition(dist, self._fix_var, self._fix_length, self._fix_order)
                    Phi_x[self._B, self._B], Q_x[self._B, self._B] = Fb, Qb
                    self._b = Fb @ self._b
            if self._s.size:  # sec. 11: dv' = C_OB F_thr ds, held over the block like the other forces
                Phi_x[0:6, self._S] = Gam @ (Cm @ (self._sum_thr * k))
                self._sum_thr.fill(0.0)  # owned by the filter: snapshots and restores copy it
            Phi = Phi_x
            self._P = predict_cov(self._P, Phi_x, Q_x)
        else:
            self._P = predict_cov(self._P, Phi, Qd)
        if self._history is not None:
            self._history.propagate(Phi, self.x)
        if self._thrust_pred:
            # sec. 10: E[dx s_B^T] <- Phi E[dx s_B^T] + [Gamma C_m; 0] q_s^2
            c = np.zeros((self._nx, 3)) if self._cxs is None else Phi @ self._cxs
            c[0:6] += qs2 * (Gam @ Cm)
            self._cxs = c
        self._pending = 0
        self._sum = [0.0] * 7
        if not self._thrust_pred:
            self._epoch_if_due()

    def update_pose(self, fix: PoseFix, *, guard: bool = True, reset_with: dict | None = None) -> FixReport:
        """Fuse a pose fix at the current time (the caller propagates to ``fix.t`` first);
        ``guard=False`` skips the ambiguity guard (a fix whose ambiguity was resolved by acquisition).
        ``reset_with``: the ``evidence`` of an earlier gated fix (in its report's ``extra``); a gated fix
        that agrees with it widens ``P`` and is fused (:func:`evnav.nav.updates._pose_update`)."""
        self._flush()
        kw = self.update_kw if guard else {**self.update_kw, "max_prior_sigma_m": np.inf}
        self.x, self._P, rep, A = _pose_update(self.x, self._P, fix, **kw, b_fix=self.b_fix if self._b.size else None,
                                               max_sens_sigma_m=self.update_kw["max_prior_sigma_m"],  # kept when bypassed
                                               reset_with=reset_with)
        if A is not None:
            self._b = self._b + rep["dx"][self._B]
            self._s = self._s + rep["dx"][self._S]
            if self._cxs is not None:
                self._cxs = A @ self._cxs
            if self._history is not None:
                self._history.update(A, rep["H"], rep["y"], rep["S"], rep["dx"], self.x, acquired=not guard)
                self._epoch_if_due()
        extra = {k: rep[k] for k in ("gate", "info_eigs", "observed_dirs")}
        extra["lag_s"] = self.x.t - fix.t
        for k in ("dx", "evidence", "reset_nis"):
            if k in rep:
                extra[k] = rep[k]
        return FixReport(t=fix.t, accepted=rep["accepted"], reason=rep["reason"], nis=rep["nis"],
                         dof=rep["dof"], n_points=fix.n_points, observed=rep["dof"], extra=extra)

    def update_accel(self, f_mean_B=None, f_cmd_mean_B=None, T: float | None = None) -> dict:
        """Fuse the accelerometers over a block ending now ("thrust" prediction; docs/conventions.md, sec. 10).

        ``f_mean_B`` [m/s^2] mean measured specific force, ``f_cmd_mean_B`` [m/s^2] mean commanded
        specific force, both in B over the last ``T`` [s]; all three omitted: the means over the samples
        since the previous accelerometer update (``T = accel_block_s``), which the filter keeps itself.
        ``z = f_mean - f_cmd_mean - b_a^ = db_a + e_bar + n_bar``, ``H`` selects ``db_a``,
        ``R = (sigma_a^2 + q_s^2) / T`` with ``q_s^2`` the block's mean sensed error PSD, and the
        correlation ``M = E[dx e_bar^T]`` of the thrust error with the prediction error is used
        (correlated-noise update). Chi-square gate with 3 dof at ``gate_prob``: a stuck thruster or a
        collision shows up as rejections. A new block starts either way.

        Returns ``{"t", "T", "accepted", "reason", "nis", "dof", "gate", "z" (3,), "sigma" (3,) =
        sqrt(diag S)}`` and, when accepted, ``"dx"``. ``ValueError`` in "imu" mode, for an empty block,
        for a ``T`` longer than ``accel_block_s`` (blocks must not overlap) or for bad arrays.
        """
        if not self._thrust_pred:
            raise ValueError(f"update_accel needs prediction='thrust'; this filter predicts with {self._prediction!r}")
        self._flush()
        E = self.x.t - self._acc_t0
        if not E > 0.0:
            raise ValueError(f"accelerometer block is empty: no IMU sample since t={self._acc_t0!r}")
        a = self._acc
        given = [v is not None for v in (f_mean_B, f_cmd_mean_B, T)]
        if not any(given):
            T = E
            fm = (a[0] / E, a[1] / E, a[2] / E)  # the block means, on floats
            fc = (a[3] / E, a[4] / E, a[5] / E)
        elif all(given):
            T = float(T)
            if not (math.isfinite(T) and T > 0.0):
                raise ValueError(f"accelerometer block T={T!r} s must be positive")
            if T > E + 1e-6:
                raise ValueError(f"accelerometer block T={T!r} s is longer than the {E:.6g} s since the previous "
                                 "accelerometer update (blocks must not overlap)")
            fm = sd.force_floats(f_mean_B)
            fc = sd.force_floats(f_cmd_mean_B)
        else:
            raise ValueError("update_accel takes all of f_mean_B, f_cmd_mean_B, T or none of them")
        noise = self.noise
        # variance of each component of s_B over the filter's block E; a window T < E gets its share
        var_s = noise.q_model**2 * E + noise.thrust_frac_sigma**2 * noise.thrust_corr_s * a[6]
        R = ((noise.sigma_a**2 + var_s / E) / T) * _I3
        M = self._cxs / E  # sec. 10: E[dx nu^T], nu = e_bar + n_bar
        H = self._H_acc.copy()
        if self._s.size:  # sec. 11: the sensed force also carries the thrust-scale errors
            if given[0]:
                raise ValueError("with thrust-scale states update_accel takes no arguments (the filter's own block)")
            H[:, self._S] = self._acc_thr / E
        x = self.x
        bx, by, bz = x.b_a.tolist()
        z = np.array([fm[0] - fc[0] - bx, fm[1] - fc[1] - by, fm[2] - fc[2] - bz])
        self.x, self._P, rep, A = kalman_update3(x, self._P, z, H, R, self.update_kw["gate_prob"], M,
                                                 want_A=self._history is not None)
        if rep["accepted"]:
            self._b = self._b + rep["dx"][self._B]
            self._s = self._s + rep["dx"][self._S]
            if self._history is not None:
                self._history.update(A, H, z, rep["S"], rep["dx"], self.x)
        self._reset_accel_block()
        self._epoch_if_due()
        out = {"t": x.t, "T": T, "accepted": rep["accepted"], "reason": rep["reason"], "nis": rep["nis"],
               "dof": 3, "gate": rep["gate"], "z": z, "sigma": np.sqrt(np.diag(rep["S"]))}
        if "dx" in rep:
            out["dx"] = rep["dx"]
        return out

    def nav_state(self, status: str = "tracking") -> NavState:
        """The estimate at ``x.t``; ``omega_OB_B = omega_m - b_g - C_BO omega_IO_O`` of the last sample."""
        if status not in ("tracking", "degraded", "lost"):
            raise ValueError(f"navigator status {status!r} is not one of tracking, degraded, lost")
        self._flush()
        x, P, w = self.x, self._P, self._last_omega_m
        c = self._state_read
        # the same estimate read again (the loop reads it for the record and for the next command):
        # the same object; x, P and the last sample are replaced on every change, never written in place
        if c is not None and c[0] is x and c[1] is P and c[2] is w and c[3].status == status:
            return c[3]
        C_OB = frames.quat_to_dcm(x.q_OB)
        omega = w - x.b_g - C_OB.T @ self._omega_IO_O
        s = NavState(t=x.t, p_O=x.p_O, v_O=x.v_O, q_OB=x.q_OB, b_a=x.b_a, b_g=x.b_g,
                     omega_OB_B=omega, P=P[:N_ERR, :N_ERR], status=status)
        self._state_read = (x, P, w, s)
        return s
