"""Profiles placed in T with the navigator's poses, and each point's deviation from the shape model.

A profile at ``t`` goes through the navigator's pose interpolated between the two states that bracket
it (:func:`evnav.nav.scan.interpolate_pose`, here row by row over a batch: :mod:`evnav.inspection.poses`)
and the sensor mount as the navigator knows it, with the scan window's product (eq. S1-S2 of
:func:`evnav.nav.scan.assemble_scan` with T as the reference frame: ``pts_T = C_TO (p_O + C_OB (C_BS
pts_S + p_BS)) + t_TO``). The costly part, each point's deviation from the model, runs on batches of
profiles: the exact closest points of every ``anchor_stride``-th point and the others in certified closed
form (:class:`evnav.inspection.certified.CertifiedClosest`, exact to 1e-9 m), or every point queried
(``anchor_stride = 0``), or, with ``ray_cast``, each point's own laser ray (:func:`ray_deviation`; closest
points only where the ray's hit face does not hold the point's projection); ``benchmarks/bench_inspection.py``.

Per point: ``dev`` [m] the signed distance along the model normal of the closest point (positive out of
the surface: a bump; negative: a crater), ``cos_inc`` the cosine of the angle between the laser ray and
that normal, ``range`` [m] the distance from the laser end along z_S (the rig's calibrated range).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evnav import frames
from evnav.geometry.shape import ShapeModel
from evnav.inspection.certified import CertifiedClosest
from evnav.inspection.poses import interpolate_poses, quat_to_dcm_batch
from evnav.messages import IDX_P, LaserProfile, NavState


@dataclass(frozen=True)
class PlacedPoints:
    """Every placed point: ``pts_T``, ``cp_T`` (closest model point) ``(N, 3)`` [m], ``normal_T`` ``(N, 3)``
    model normal there, ``t`` ``(N,)`` [s] profile time, ``dev`` [m], ``cos_inc`` [-], ``range`` [m],
    ``sigma_n`` [m] the navigator's 1σ position error along that normal (its covariance at the profile)."""

    pts_T: np.ndarray
    cp_T: np.ndarray
    normal_T: np.ndarray
    t: np.ndarray
    dev: np.ndarray
    cos_inc: np.ndarray
    range: np.ndarray
    sigma_n: np.ndarray

    @property
    def n(self) -> int:
        return len(self.t)


def face_duals(model: ShapeModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per face ``v0``, the dual basis ``g1, g2`` ``(F, 3)`` of its edges ``e1 = v1 - v0, e2 = v2 - v0``
    (``g_i . e_j = δ_ij``: a point ``x`` of the face's plane has barycentric coordinates ``b1 = (x - v0).g1``,
    ``b2 = (x - v0).g2``, ``b0 = 1 - b1 - b2``) and ``1/|g0|, 1/|g1|, 1/|g2|`` ``(F, 3)`` [m] (``g0 = -g1 - g2``;
    ``b_i / |g_i|`` is the distance to the edge opposite vertex i). A degenerate face gets NaN (never inside)."""
    v = model.vertices_T[model.faces]
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    d11, d12, d22 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    det = d11 * d22 - d12 * d12
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(det > 0.0, 1.0 / det, np.nan)[:, None]
        g1, g2 = (d22[:, None] * e1 - d12[:, None] * e2) * inv, (d11[:, None] * e2 - d12[:, None] * e1) * inv
        h = 1.0 / np.linalg.norm(np.stack([g1 + g2, g1, g2], axis=1), axis=2)
    return v[:, 0].copy(), g1, g2, h


def ray_deviation(model: ShapeModel, o_T: np.ndarray, pts_T: np.ndarray, duals=None, *, max_gap_m: float = 0.05):
    """Each point's closest model point, normal and signed deviation from its own laser ray.

    The ray from the laser end ``o_T`` through the point ``pts_T`` (both ``(N, 3)`` [m]) hits the model on
    a face of unit normal ``n``; on that face's plane the closest point is ``cp = p - dev n`` with
    ``dev = (p - h).n = (p - v0).n`` [m] (``h`` the hit, ``v0`` the face's first vertex: exact in float64),
    and it is the closest point of the mesh when it lies inside that triangle at least ``|dev|`` from its
    edges (barycentric coordinates from ``duals`` = :func:`face_duals`): then the ball of radius ``|dev|``
    about ``p`` meets no neighbouring face (only a separate part of the mesh floating within ``|dev|`` of
    the face could be closer). One ray cast instead of a closest-point query (about 4x cheaper in Open3D
    here). Where the ray misses, ``cp`` comes closer than ``|dev|`` to the hit triangle's edges (an edge, a
    crease, a small feature) or ``|dev| > max_gap_m`` (the ray met another surface first), the exact
    closest point is taken. Returns ``cp_T``, ``normal_T``, ``dev`` and the unit
    ray ``u_T``."""
    v0, g1, g2, h = face_duals(model) if duals is None else duals
    ray = pts_T - o_T
    u = ray / np.sqrt(np.einsum("ij,ij->i", ray, ray))[:, None]
    _, nrm, tri = model.cast_rays(o_T, u)
    hit = tri >= 0
    tri = np.maximum(tri, 0)
    nrm = np.where(hit[:, None], nrm, 0.0)
    # (p - h).n with h anywhere on the face's plane: its vertex v0 in float64, not the float32 hit
    w = pts_T - v0[tri]
    dev = np.einsum("ij,ij->i", w, nrm)
    cp = pts_T - dev[:, None] * nrm
    w -= dev[:, None] * nrm
    b1, b2 = np.einsum("ij,ij->i", w, g1[tri]), np.einsum("ij,ij->i", w, g2[tri])
    # distance of cp from the triangle's edges: the ball of radius |dev| about p stays over the face
    edge = np.min(np.column_stack([1.0 - b1 - b2, b1, b2]) * h[tri], axis=1)
    redo = ~(hit & (edge >= np.abs(dev)) & (np.abs(dev) <= max_gap_m))
    if redo.any():
        c, n_c, _ = model.closest(pts_T[redo])
        cp[redo], nrm[redo] = c, n_c
        dev[redo] = np.einsum("ij,ij->i", pts_T[redo] - c, n_c)
    return cp, nrm, dev, u


class ProfilePlacer:
    """Feed it :class:`NavState` s and :class:`LaserProfile` s in the order the onboard side sees them;
    :meth:`points` returns all placed points. A profile waits for the first state at or after its time;
    profiles after the last state are left out (counted in ``unplaced``).

    ``T_OT`` the station's pose in O, ``T_BS`` the laser mount in B; ``batch_profiles`` profiles share one
    closest-point query; ``point_stride`` keeps every k-th point of a profile (memory on long runs);
    ``anchor_stride`` queries every k-th kept point exactly and the others in certified closed form
    (:class:`evnav.inspection.certified.CertifiedClosest`; 0: every point queried); ``ray_cast`` takes
    each point's deviation from its own laser ray (:func:`ray_deviation`) instead of the exact closest point.
    """

    def __init__(self, model: ShapeModel, T_OT, T_BS, *, batch_profiles: int = 64, point_stride: int = 1,
                 anchor_stride: int = 0, ray_cast: bool = False):
        if batch_profiles < 1 or point_stride < 1 or anchor_stride < 0:
            raise ValueError(f"batch_profiles={batch_profiles!r} and point_stride={point_stride!r} must be >= 1, "
                             f"anchor_stride={anchor_stride!r} >= 0")
        self.model = model
        self.T_OT = np.asarray(T_OT, float)
        self.T_BS = np.asarray(T_BS, float)
        self._T_TO = frames.transform_inv(self.T_OT)
        self._duals = face_duals(model) if ray_cast or anchor_stride else None  # the hit-face tests
        self.certified = (CertifiedClosest(model, self._duals, stride=anchor_stride)
                          if anchor_stride and not ray_cast else None)
        self._C_TO = self._T_TO[:3, :3].copy()
        self.batch_profiles = batch_profiles
        self.stride = point_stride
        self._prev: NavState | None = None
        self._last: NavState | None = None
        self._waiting: list[LaserProfile] = []
        self._batch: list[tuple] = []  # (pts_T, o_T, t, range) per placed profile, closest points pending
        self._done: list[tuple] = []
        self.unplaced = 0
        self.n_profiles = 0

    def on_state(self, st: NavState) -> None:
        """A navigation state (the navigator's estimate at ``st.t``): places the profiles it brackets."""
        if self._last is not None and st.t <= self._last.t:
            return  # the same instant read twice (control and log): the first one stands
        self._prev, self._last = self._last, st
        if self._prev is None:
            return
        keep = []
        for prof in self._waiting:
            if prof.t <= st.t:
                self._place(prof)
            else:
                keep.append(prof)
        self._waiting = keep

    def on_profile(self, prof: LaserProfile) -> None:
        """A laser profile as the navigator received it."""
        self.n_profiles += 1
        if prof.pts_S.shape[0] == 0:
            return
        if self._prev is not None and self._prev.t <= prof.t <= self._last.t:
            self._place(prof)
        elif self._last is not None and prof.t < self._last.t:
            self.unplaced += 1  # before the first state: no pose to place it with
        else:
            self._waiting.append(prof)

    def _place(self, prof: LaserProfile) -> None:
        a, b = self._prev, self._last
        if prof.t < a.t:
            self.unplaced += 1
            return
        k = self.stride
        good = prof.quality[::k] > 0
        pts = prof.pts_S[::k]
        self._batch.append((prof.t, pts if good.all() else pts[good], a, b))
        if len(self._batch) >= self.batch_profiles:
            self._flush()

    def _flush(self) -> None:
        if not self._batch:
            return
        tp, pts_S, sa, sb = zip(*self._batch)
        self._batch = []
        n_of = np.array([len(p) for p in pts_S])
        pts_S = np.concatenate(pts_S)
        if not np.isfinite(pts_S).all():
            bad = int(np.searchsorted(np.cumsum(n_of), np.flatnonzero(~np.isfinite(pts_S).all(axis=1))[0], "right"))
            raise ValueError(f"inspection: laser profile at t={tp[bad]!r} s has non-finite points")
        tp = np.array(tp)
        p_O, q_OB = interpolate_poses(tp, np.array([a.t for a in sa]), np.array([a.p_O for a in sa]),
                                      np.array([a.q_OB for a in sa]), np.array([b.t for b in sb]),
                                      np.array([b.p_O for b in sb]), np.array([b.q_OB for b in sb]))
        # eq. S1-S2 with T as the reference frame: pts_T = C_TO (p_O + C_OB (C_BS pts_S + p_BS)) + t_TO
        C_TB = self._C_TO @ quat_to_dcm_batch(q_OB)
        R = C_TB @ self.T_BS[:3, :3]
        o_T = p_O @ self._C_TO.T + C_TB @ self.T_BS[:3, 3] + self._T_TO[:3, 3]  # laser end A: the rays' origin
        o = np.repeat(o_T, n_of, axis=0)
        pts = np.einsum("nij,nj->ni", np.repeat(R, n_of, axis=0), pts_S) + o
        t = np.repeat(tp, n_of)
        rng = pts_S[:, 2]
        # the later state's position covariance in T: the covariance after the profile
        P_T = self._C_TO @ np.array([b.P[IDX_P, IDX_P] for b in sb]) @ self._C_TO.T
        if self.certified is not None:
            cp, nrm, dev, _ = self.certified.closest(pts, n_of)
            u = pts - o
            u /= np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]
        elif self._duals is not None:
            cp, nrm, dev, u = ray_deviation(self.model, o, pts, self._duals)
        else:
            cp, nrm, _ = self.model.closest(pts)
            dev = np.einsum("ij,ij->i", pts - cp, nrm)
            u = pts - o
            u /= np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]
        # n.P.n term by term in einsum's order (the same bits), without a (N, 3, 3) copy of each profile's P
        s2 = np.zeros(len(pts))
        for i in range(3):
            for j in range(3):
                s2 += nrm[:, i] * np.repeat(P_T[:, i, j], n_of) * nrm[:, j]
        sig_n = np.sqrt(s2)
        cos_inc = -np.einsum("ij,ij->i", u, nrm)
        self._done.append((pts, cp, nrm, t, dev, cos_inc, rng, sig_n))

    def points(self) -> PlacedPoints:
        """Every point placed so far (the pending batch is processed first)."""
        self._flush()
        if not self._done:
            z3, z = np.zeros((0, 3)), np.zeros(0)
            return PlacedPoints(z3, z3, z3, z, z, z, z, z)
        cols = [np.concatenate([d[k] for d in self._done]) for k in range(8)]
        self._done = [tuple(cols)]
        return PlacedPoints(*cols)
