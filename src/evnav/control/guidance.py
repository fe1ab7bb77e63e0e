"""Inspection-path guidance: a straight pass over the target surface, computed from the model.

The path is found on any mesh the same way:

1. A guide line ``G(s) = start + s·h``, ``s ∈ [0, length]``, with an outward direction ``u ⟂ h``
   (the side the surface is seen from) and the cross-track axis ``w = h × u``.
2. Five parallel lines at cross-track offsets ``o_k ∈ [-smooth/2, +smooth/2]`` cast rays along
   ``-u`` from outside the model's bounding box; the hits give the surface height ``ζ_k(s)``
   above the guide line (along ``u``).
3. Each line is median-filtered over ``smooth_m`` (removes handrails, bolts, seams: anything
   narrower than half the window). Across track a Theil–Sen line through the five heights gives
   the cross slope ``tan α = ∂ζ/∂w`` (then Gaussian-smoothed, σ = smooth_m/4) robust to one line
   sitting on a longitudinal handrail. The height ``ζ(s)`` is the centre line's, or the Theil–Sen
   intercept where the two differ by more than 2 cm (a longitudinal feature under the centre
   line; the intercept alone would sit κ o²/2 low on curved skin, 4 mm on a 2.1 m radius).
4. Along track the path height is the grey-scale dilation of ``ζ`` by a disc of radius
   ``ρ = standoff · cos α``, ``H(s) = max_s' ζ(s') + sqrt(ρ² − (s − s')²)``: points at the standoff
   from the smoothed surface, without the loops a normal offset makes over concave dips (the
   necks between modules). ``H`` is Gaussian-smoothed (σ = smooth_m/2) to bound the curvature.
   Across track the offset follows the normal: ``P(s) = G(s) + H(s) u − standoff sin α · w``,
   and the normal is ``n ∝ u − (dH/ds) h − tan α · w`` (the surface normal where it is smooth).
5. ``P`` is resampled uniformly in arc length and flown at constant speed.

The reference body attitude R has ``z_R = −n`` (the sensor looks at the surface), ``x_R`` along
track, ``y_R = z_R × x_R``; ``C_TR`` takes R components to T.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter1d, median_filter
from scipy.spatial.transform import Rotation

from evnav.control.clearance import REQUIRED_M, clear_stretch
from evnav.frames import exp_so3
from evnav.geometry.shape import ShapeModel

MAX_SPEED_MPS = 0.076  # AERCam Sprint's flight limit (0.25 ft/s)
STANDOFF_RANGE_M = (0.4, 0.9)  # the vehicle's working range over the surface
_N_LINES = 5
_FEATURE_TOL_M = 0.02  # centre-line height this far from the robust fit: a feature under it


class GuideLineMisses(ValueError):
    """A height ray of the guide line misses the surface: the line leaves the model ``s_m`` [m] along
    a pass of ``length_m`` [m], ``offset_m`` [m] across track."""

    def __init__(self, message: str, s_m: float, offset_m: float, length_m: float):
        super().__init__(message)
        self.s_m, self.offset_m, self.length_m = s_m, offset_m, length_m


def _unit(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}")
    n = np.linalg.norm(a)
    if n < 1e-9:
        raise ValueError(f"{name} has no direction: {v!r}")
    return a / n


def _positive(name: str, x: float, allow_zero: bool = False) -> float:
    x = float(x)
    if not math.isfinite(x) or x < 0.0 or (x == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0, got {x}")
    return x


def unit_rows(a: np.ndarray) -> np.ndarray:
    """Each row of ``a`` (N, 3) scaled to unit length."""
    return a / np.linalg.norm(a, axis=1, keepdims=True)


class InspectionPath:
    """A reference trajectory flown at constant speed along a sampled curve in T.

    Built from samples uniform in arc length ``s_m`` (N,) [m]: path points ``p_T`` (N, 3) [m],
    smoothed outward surface normals ``normal_T`` (N, 3), and the smoothed surface points
    ``surface_T`` (N, 3) [m] under the path. Derived: ``tangent_T``, ``C_TR`` (N, 3, 3),
    ``curvature_1pm`` (N,) [1/m], ``omega_TR_R`` (N, 3) [rad/s] (rate of R relative to T in R
    axes, at ``speed_mps``) and ``a_T`` (N, 3) [m/s²] (centripetal acceleration of the reference).
    """

    def __init__(self, s_m, p_T, normal_T, surface_T, speed_mps: float, standoff_m: float):
        s = np.asarray(s_m, dtype=float)
        p = np.asarray(p_T, dtype=float)
        if s.ndim != 1 or len(s) < 3 or p.shape != (len(s), 3):
            raise ValueError(f"path needs >= 3 samples with p_T of shape (N, 3), got s {s.shape}, p_T {p.shape}")
        ds = np.diff(s)
        if not np.allclose(ds, ds[0], rtol=1e-6) or ds[0] <= 0.0:
            raise ValueError("path samples must be uniform and increasing in arc length")
        speed = _positive("speed_mps", speed_mps)
        if speed > MAX_SPEED_MPS:
            raise ValueError(f"speed_mps = {speed} exceeds the vehicle limit {MAX_SPEED_MPS} m/s")
        self.s_m, self.p_T = s - s[0], p
        self.surface_T = np.asarray(surface_T, dtype=float)
        self.speed_mps, self.standoff_m = speed, float(standoff_m)
        self._ds = float(ds[0])
        self.gaps: list = []  # stretches left out for clearance (evnav.control.clearance.Gap)
        self.lift_max_m = 0.0  # largest local lift of the standoff for clearance [m]
        self.tangent_T = unit_rows(np.gradient(p, self._ds, axis=0))
        dT = np.gradient(self.tangent_T, self._ds, axis=0)
        self.curvature_1pm = np.linalg.norm(dT, axis=1)
        self.a_T = speed**2 * dT
        z = -unit_rows(np.asarray(normal_T, dtype=float))
        x = unit_rows(self.tangent_T - np.einsum("ij,ij->i", self.tangent_T, z)[:, None] * z)
        self.normal_T = -z
        self.C_TR = np.stack([x, np.cross(z, x), z], axis=2)
        rel = np.einsum("nji,njk->nik", self.C_TR[:-1], self.C_TR[1:])  # C_RiRi+1
        self._rotvec = Rotation.from_matrix(rel).as_rotvec()  # per segment [rad]
        w_seg = self._rotvec * (speed / self._ds)
        self.omega_TR_R = np.vstack([w_seg[:1], 0.5 * (w_seg[:-1] + w_seg[1:]), w_seg[-1:]])

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def sliced(self, a: int, b: int) -> InspectionPath:
        """The pass from sample ``a`` to sample ``b`` (inclusive), its gaps and lift kept."""
        out = InspectionPath(self.s_m[a:b + 1], self.p_T[a:b + 1], self.normal_T[a:b + 1], self.surface_T[a:b + 1],
                             self.speed_mps, self.standoff_m)
        out.gaps, out.lift_max_m = list(self.gaps), self.lift_max_m
        return out

    @property
    def duration_s(self) -> float:
        return self.length_m / self.speed_mps

    def _locate(self, t: float) -> tuple[int, float, bool]:
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"reference time must be finite, got {t}")
        moving = 0.0 <= t <= self.duration_s
        x = min(max(self.speed_mps * t, 0.0), self.length_m) / self._ds
        i = min(int(x), len(self.s_m) - 2)
        return i, x - i, moving

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired ``(p_T [m], v_T [m/s], C_TR)`` at time ``t`` [s] from the start of the pass.

        Before ``t = 0`` the reference holds the start, after ``duration_s`` the end (v = 0).
        """
        i, f, moving = self._locate(t)
        p = self.p_T[i] + f * (self.p_T[i + 1] - self.p_T[i])
        if moving:
            v = self.tangent_T[i] + f * (self.tangent_T[i + 1] - self.tangent_T[i])
            v *= self.speed_mps / np.linalg.norm(v)
        else:
            v = np.zeros(3)
        C = self.C_TR[i] @ exp_so3(f * self._rotvec[i])
        return p, v, C

    def feedforward(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference acceleration ``a_T`` [m/s²] and rate ``omega_TR_R`` [rad/s] at ``t`` [s]
        (zero while the reference holds)."""
        i, f, moving = self._locate(t)
        if not moving:
            return np.zeros(3), np.zeros(3)
        a = self.a_T[i] + f * (self.a_T[i + 1] - self.a_T[i])
        w = self.omega_TR_R[i] + f * (self.omega_TR_R[i + 1] - self.omega_TR_R[i])
        return a, w


def fixed_heading(normal_T: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``C_TR`` (N, 3, 3) with z_R = −normal and x_R along ``a`` (projected across z_R), whichever way the
    pass runs (a survey's strips and fill-in passes: the return strips are flown backwards)."""
    z = -unit_rows(normal_T)
    x = unit_rows(a[None] - (z @ a)[:, None] * z)
    return np.stack([x, np.cross(z, x), z], axis=2)


def principal_axes(model: ShapeModel) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted centroid [m] and principal axes (rows, longest first) of the model surface
    (PCA of triangle centroids weighted by area, so tessellation density does not bias it)."""
    tri = model.vertices_T[model.faces]
    cen = tri.mean(axis=1)
    w = model.face_areas_m2 / model.face_areas_m2.sum()
    c = w @ cen
    d = cen - c
    _, evecs = np.linalg.eigh((d * w[:, None]).T @ d)
    return c, evecs[:, ::-1].T


def _default_up(h: np.ndarray) -> np.ndarray:
    for e in np.eye(3):  # +x_T first, the side the pass is flown over by default
        u = e - (e @ h) * h
        if np.linalg.norm(u) > 0.3:
            return u / np.linalg.norm(u)
    raise AssertionError("unreachable: some axis is always far from h")


def _guide_frame(model: ShapeModel, start_T, heading_T, up_T, L: float):
    """Guide-line start [m], heading h, outward u ⟂ h and cross-track w = h × u (see plan_pass)."""
    c, axes = principal_axes(model)
    if heading_T is None:
        h = axes[0] * np.sign(axes[0][np.argmax(np.abs(axes[0]))])
    else:
        h = _unit("heading_T", heading_T)
    if up_T is None:
        u = _default_up(h)
    else:
        u = _unit("up_T", up_T)
        u = u - (u @ h) * h
        if np.linalg.norm(u) < 0.1:
            raise ValueError(f"up_T {up_T!r} is nearly parallel to the heading {h}")
        u /= np.linalg.norm(u)
    if start_T is None:
        s_v = (model.vertices_T - c) @ h
        extent = float(s_v.max() - s_v.min())
        if L > extent:
            raise ValueError(f"length_m = {L} exceeds the extent {extent:.3f} m of {model.name!r} along the heading")
        start = c + (0.5 * (s_v.max() + s_v.min()) - 0.5 * L) * h
    else:
        start = np.asarray(start_T, dtype=float)
        if start.shape != (3,) or not np.isfinite(start).all():
            raise ValueError(f"start_T must be a finite 3-vector, got {start_T!r}")
    return start, h, u, np.cross(h, u)


def _surface_profile(model: ShapeModel, G, u, w, smooth: float, ds: float,
                     reach: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Steps 2–3: robust surface height ζ(s) above the guide points ``G`` (along u) [m] and the
    smoothed cross slope tan α (s). Rays start ``reach`` [m] above ``G`` along u (None: clear of
    the bounding box, so the first surface seen from outside is the one followed)."""
    offs = np.linspace(-0.5 * smooth, 0.5 * smooth, _N_LINES) if smooth > 0 else np.zeros(1)
    if reach is None:
        corners = np.array(np.meshgrid(*model.bounds_T.T, indexing="ij")).reshape(3, -1).T
        D = max(0.0, float(((corners - G[0]) @ u).max())) + 1.0  # ray origins clear of the bounding box
    else:
        D = reach
    origins = G[None] + offs[:, None, None] * w + D * u
    t, _, _ = model.cast_rays(origins.reshape(-1, 3), np.broadcast_to(-u, (origins.size // 3, 3)))
    t = t.reshape(len(offs), len(G))
    if not np.isfinite(t).all():
        k, j = np.argwhere(~np.isfinite(t))[0]
        length = (len(G) - 1) * ds
        raise GuideLineMisses(
            f"guide line leaves the surface of {model.name!r}: the height ray at s = {j * ds:.3f} m of "
            f"{length:.3f} m, cross-track {offs[k]:+.3f} m, misses it; move the line's start or heading, or "
            "shorten it", float(j * ds), float(offs[k]), float(length))
    zeta = D - t
    n_med = int(round(smooth / ds)) | 1
    if n_med > 1:
        zeta = median_filter(zeta, size=(1, n_med), mode="nearest")
    if len(offs) == 1:
        return zeta[0], np.zeros(len(G))
    i, j = np.triu_indices(len(offs), 1)  # Theil–Sen: median pairwise slope, median intercept
    slope = np.median((zeta[j] - zeta[i]) / (offs[j] - offs[i])[:, None], axis=0)
    robust = np.median(zeta - slope[None] * offs[:, None], axis=0)
    centre = zeta[len(offs) // 2]  # unbiased on curved skin, unless a feature sits under it
    height = np.where(np.abs(centre - robust) > _FEATURE_TOL_M, robust, centre)
    return height, gaussian_filter1d(slope, 0.25 * smooth / ds, mode="nearest")


def _dilate(height: np.ndarray, rho: np.ndarray, ds: float) -> np.ndarray:
    """Grey-scale dilation by discs of radius ``rho`` (N,) [m]:
    ``H_i = max_j height_j + sqrt(rho_j² − (s_i − s_j)²)`` over ``|s_i − s_j| <= rho_j``."""
    H = height + rho
    for k in range(1, int(np.ceil(rho.max() / ds)) + 1):
        arm = np.sqrt(np.maximum(rho**2 - (k * ds) ** 2, 0.0)) + height  # reach of sample j at j ± k
        arm[rho < k * ds] = -np.inf
        H[k:] = np.maximum(H[k:], arm[:-k])
        H[:-k] = np.maximum(H[:-k], arm[k:])
    return H


def plan_pass(model: ShapeModel, start_T=None, heading_T=None, *, length_m: float, standoff_m: float = 0.6,
              speed_mps: float = 0.03, spacing_m: float = 0.01, smooth_m: float = 0.5, up_T=None,
              reach_m: float | None = None, extend_m: float = 0.0, clearance_m: float = REQUIRED_M,
              standoff_max_m: float = STANDOFF_RANGE_M[1]) -> InspectionPath:
    """Straight inspection pass of ``length_m`` [m] at ``standoff_m`` [m] over ``model``.

    ``start_T`` [m] and ``heading_T`` define the guide line (only its position across track
    matters: heights come from the surface); ``up_T`` the side it is flown over. Defaults: the
    model's longest principal axis (sign: its largest component positive), the side facing
    +x_T, and a pass centred on the model's extent along the heading. ``spacing_m`` [m] is the
    sample spacing, ``smooth_m`` [m] the feature-smoothing scale (0: none); ``reach_m``, ``extend_m``
    as in :func:`surface_curve`. Raises ``ValueError`` if a guide ray misses the surface. See the
    module docstring for the method.

    Clearance (:mod:`evnav.control.clearance`): where the pass comes closer than ``clearance_m`` [m]
    to a face it is lifted locally, up to ``standoff_max_m`` [m]; what that does not clear is left
    out (the longest clear stretch is flown) and listed in the path's ``gaps``. ``ValueError`` if
    no stretch of it is clear.
    """
    speed = _positive("speed_mps", speed_mps)
    if speed > MAX_SPEED_MPS:
        raise ValueError(f"speed_mps = {speed} exceeds the vehicle limit {MAX_SPEED_MPS} m/s")
    s, p, normal, surface = surface_curve(model, start_T, heading_T, up_T, length_m=length_m, standoff_m=standoff_m,
                                          spacing_m=spacing_m, smooth_m=smooth_m, reach_m=reach_m, extend_m=extend_m)
    lifted, (a, b), lift, gaps, d = clear_stretch(model, p, normal, standoff_m, required_m=clearance_m,
                                                  standoff_max_m=standoff_max_m, where="pass")
    if lifted is None:
        k = int(np.argmin(d))
        raise ValueError(f"no stretch of the pass keeps {clearance_m:.3f} m from {model.name!r} within a "
                         f"standoff of {standoff_max_m} m: {d[k]:.3f} m at p_T = {np.round(p[a + k], 3).tolist()}")
    if lift.any() or gaps:
        s, p, normal, surface = _uniform(lifted, normal[a:b + 1], surface[a:b + 1], spacing_m)
    path = InspectionPath(s, p, normal, surface, speed, float(standoff_m))
    path.gaps, path.lift_max_m = gaps, float(lift.max())
    return path


def _uniform(p: np.ndarray, normal: np.ndarray, surface: np.ndarray, spacing: float):
    """``(s, p, normal, surface)`` resampled uniformly in the arc length of ``p`` [m]."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    s = np.linspace(0.0, arc[-1], max(3, int(round(arc[-1] / spacing)) + 1))
    out = [np.column_stack([np.interp(s, arc, a[:, k]) for k in range(3)]) for a in (p, normal, surface)]
    return s, out[0], unit_rows(out[1]), out[2]


def surface_curve(model: ShapeModel, start_T, heading_T, up_T, *, length_m: float, standoff_m: float,
                  spacing_m: float = 0.01, smooth_m: float = 0.5, reach_m: float | None = None,
                  extend_m: float = 0.0):
    """Steps 1–5 of the module docstring for one guide line (arguments as :func:`plan_pass`).

    ``reach_m`` [m]: cast the height rays from this far above the guide line along ``up_T``
    instead of from outside the bounding box (for a surface under an overhang, e.g. the hull
    below the radiator; the guide line must then lie within ``reach_m`` of the surface).
    ``extend_m`` [m]: follow the surface this far beyond both ends and keep only the guide line's
    span, so that the smoothing sees the surface past the ends (curved along track, the ends'
    heights and normals are otherwise flattened toward the end values). Returns ``(s [m], p_T [m], normal_T, surface_T [m])``
    sampled uniformly in arc length.
    """
    L = _positive("length_m", length_m)
    standoff = float(standoff_m)
    if not STANDOFF_RANGE_M[0] <= standoff <= STANDOFF_RANGE_M[1]:
        raise ValueError(f"standoff_m = {standoff_m} outside the working range {STANDOFF_RANGE_M} m")
    spacing = _positive("spacing_m", spacing_m)
    if spacing > L / 2:
        raise ValueError(f"spacing_m = {spacing} too coarse for length_m = {L}")
    smooth = _positive("smooth_m", smooth_m, allow_zero=True)
    reach = None if reach_m is None else _positive("reach_m", reach_m)
    n_ext = int(round(_positive("extend_m", extend_m, allow_zero=True) / spacing))

    start, h, u, w = _guide_frame(model, start_T, heading_T, up_T, L)
    s = np.linspace(0.0, L, int(round(L / spacing)) + 1)
    ds = s[1] - s[0]
    if n_ext:
        s = np.concatenate([-ds * np.arange(n_ext, 0, -1), s, L + ds * np.arange(1, n_ext + 1)])
    G = start + s[:, None] * h
    height, slope = _surface_profile(model, G, u, w, smooth, ds, reach)
    # step 4: dilation by r cos α along track, offset -r sin α along w across track
    cos_a = 1.0 / np.sqrt(1.0 + slope**2)
    H = _dilate(height, standoff * cos_a, ds)
    if smooth > 0:
        H = gaussian_filter1d(H, 0.5 * smooth / ds, mode="nearest")
    normal = unit_rows(u[None] - np.gradient(H, ds)[:, None] * h - slope[:, None] * w)
    P = G + H[:, None] * u - (standoff * slope * cos_a)[:, None] * w
    span = slice(n_ext, len(s) - n_ext)
    P, normal, G, height = P[span], normal[span], G[span], height[span]

    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])  # step 5
    s_u = np.linspace(0.0, arc[-1], max(3, int(round(arc[-1] / spacing)) + 1))

    def resample(a: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(s_u, arc, a[:, k]) for k in range(3)])

    return s_u, resample(P), resample(normal), resample(G + height[:, None] * u)
