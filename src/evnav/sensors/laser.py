"""Line-laser triangulation sensor: geometry (paper §2.2, Fig. 2, eq. 7b) and the geometric profile model.

Frame S (docs/sensor.md): origin at the laser end A, +z_S the central laser ray, laser plane
``x_S = 0`` (the fan spreads along y_S), camera on the +x_S side. The camera centre O sits at
``C = (d0 sinθ, 0, s - d0 cosθ)`` and its optical axis points at the REF point ``O' = (0, 0, s)``,
so ``|OO'| = d0`` and θ is the angle between the beam and OO'. Camera axes in S:
``x_C = (-cosθ, 0, -sinθ)``, ``y_C = (0, -1, 0)``, ``z_C = (-sinθ, 0, cosθ)``; pixel
``u = cu + f x_c / (z_c p)``, ``v = cv + f y_c / (z_c p)``.

A point of the central ray at ``z_S = s - Δ`` (Δ > 0 toward the sensor) images at
``δ = (u - cu) p = f sinθ Δ / (d0 - Δ cosθ) = a Δ / (1 - b Δ)`` with ``a = f sinθ / d0`` and
``b = cosθ / d0``, which inverts to eq. 7b: ``Δ = d0 / (f sinθ / δ + cosθ) = δ / (a + b δ)``.
A plate perpendicular to the beam images as a straight column (δ independent of y_S).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from evnav.messages import LaserProfile

# The paper's rig (§3): f = 15.3 mm, 1024x768 at 3.2 µm, a = 0.0052, b = 0.0016 /mm, s = 601.56 mm.
PAPER_A = 0.0052
PAPER_B_PER_MM = 0.0016
PAPER_FOCAL_M = 15.3e-3
PAPER_PIXEL_M = 3.2e-6
PAPER_S_M = 0.60156
PAPER_RANGE_M = (0.431, 0.879)
EDGE_MARGIN_PX = 8.0  # stripe half-width kept clear of the sensor edges for a derived working range


@dataclass(frozen=True)
class LaserRig:
    """Direct-type line-laser triangulation rig (SI units; pixel coordinates in px).

    ``focal_m`` [m], ``pixel_m`` pixel pitch [m] (square), ``n_u`` pixels along the triangulation
    axis (image columns), ``n_v`` pixels along the stripe (image rows), ``theta_rad`` [rad] angle
    between beam and OO', ``d0_m`` [m] = |OO'|, ``s_m`` [m] distance of REF from the laser end A,
    ``range_min_m``/``range_max_m`` [m] working range as distance from A along z_S, ``cu``/``cv``
    [px] principal point, which is also the image of REF.
    """

    focal_m: float
    pixel_m: float
    n_u: int
    n_v: int
    theta_rad: float
    d0_m: float
    s_m: float
    range_min_m: float
    range_max_m: float
    cu: float
    cv: float

    def __post_init__(self):
        for k in ("focal_m", "pixel_m", "theta_rad", "d0_m", "s_m", "range_min_m", "range_max_m", "cu", "cv"):
            v = getattr(self, k)
            if not np.isfinite(v):
                raise ValueError(f"LaserRig.{k} must be finite, got {v!r}")
        for k in ("focal_m", "pixel_m", "d0_m", "s_m", "range_min_m"):
            if getattr(self, k) <= 0:
                raise ValueError(f"LaserRig.{k} must be > 0, got {getattr(self, k)!r}")
        if self.n_u < 2 or self.n_v < 2:
            raise ValueError(f"LaserRig sensor must be at least 2x2 px, got {self.n_u}x{self.n_v}")
        if not 0.0 < self.theta_rad < 0.5 * np.pi:
            raise ValueError(f"LaserRig.theta_rad must be in (0, 90 deg), got {np.degrees(self.theta_rad):.3f} deg")
        if not self.range_min_m < self.range_max_m:
            raise ValueError(
                f"LaserRig working range {self.range_min_m * 1e3:.1f}-{self.range_max_m * 1e3:.1f} mm is empty"
            )
        pole = self.s_m - 1.0 / self.b  # eq. 7b: δ -> ∞ as Δ -> 1/b (a point level with the camera)
        if self.range_min_m <= pole:
            raise ValueError(
                f"LaserRig working range starts at {self.range_min_m * 1e3:.1f} mm, at or behind the camera "
                f"({pole * 1e3:.1f} mm from A)"
            )
        u = self.u_from_distance(np.array([self.range_min_m, self.range_max_m]))
        if not (0.0 <= u.min() and u.max() <= self.n_u - 1):
            raise ValueError(
                f"LaserRig working range {self.range_min_m * 1e3:.1f}-{self.range_max_m * 1e3:.1f} mm images at "
                f"u = {u[1]:.1f}..{u[0]:.1f} px, outside the sensor 0..{self.n_u - 1} px "
                f"(theta {np.degrees(self.theta_rad):.2f} deg, d0 {self.d0_m * 1e3:.1f} mm)"
            )

    # ---- construction -------------------------------------------------------------------------
    @classmethod
    def from_a_b(cls, a: float, b: float, focal_m: float, **kw) -> LaserRig:
        """Rig from the calibration constants: ``a`` [-] = f sinθ/d0, ``b`` [1/m] = cosθ/d0 (SI; the
        paper's 0.0016 /mm is b = 1.6 /m). θ and d0 by eq. 9-10."""
        theta, d0 = theta_d0_from_a_b(a, b, focal_m)
        return cls.from_theta_d0(theta, d0, focal_m=focal_m, **kw)

    @classmethod
    def from_theta_d0(
        cls,
        theta_rad: float,
        d0_m: float,
        focal_m: float = PAPER_FOCAL_M,
        pixel_m: float = PAPER_PIXEL_M,
        n_u: int = 1024,
        n_v: int = 768,
        s_m: float | None = None,
        range_min_m: float | None = None,
        range_max_m: float | None = None,
        cu: float | None = None,
        cv: float | None = None,
    ) -> LaserRig:
        """Rig from θ [rad] and d0 [m]. Defaults: principal point at the sensor centre, ``s = d0 cosθ``
        (camera centre level with the laser end), working range = every distance whose stripe images
        at least ``EDGE_MARGIN_PX`` inside the sensor."""
        if not (np.isfinite(theta_rad) and 0.0 < theta_rad < 0.5 * np.pi):
            raise ValueError(f"LaserRig theta must be in (0, 90 deg), got {np.degrees(theta_rad):.3f} deg")
        if not (np.isfinite(d0_m) and d0_m > 0):
            raise ValueError(f"LaserRig d0 must be > 0, got {d0_m!r} m")
        cu = 0.5 * (n_u - 1) if cu is None else cu
        cv = 0.5 * (n_v - 1) if cv is None else cv
        s = d0_m * np.cos(theta_rad) if s_m is None else s_m
        if range_min_m is None or range_max_m is None:
            lo, hi = measurable_range(theta_rad, d0_m, focal_m, pixel_m, n_u, s, cu, EDGE_MARGIN_PX)
            range_min_m = lo if range_min_m is None else range_min_m
            range_max_m = hi if range_max_m is None else range_max_m
        return cls(focal_m, pixel_m, int(n_u), int(n_v), float(theta_rad), float(d0_m), float(s),
                   float(range_min_m), float(range_max_m), float(cu), float(cv))

    @classmethod
    def paper(cls) -> LaserRig:
        """The paper's rig (§3): θ = 11.99°, d0 = 611.4 mm from a = 0.0052, b = 0.0016 /mm, f = 15.3 mm;
        REF at 601.56 mm from A images at the sensor centre; working range 431-879 mm."""
        return cls.from_a_b(PAPER_A, PAPER_B_PER_MM * 1e3, PAPER_FOCAL_M, s_m=PAPER_S_M,
                            range_min_m=PAPER_RANGE_M[0], range_max_m=PAPER_RANGE_M[1])

    # ---- constants ----------------------------------------------------------------------------
    @property
    def a(self) -> float:
        """``a = f sinθ / d0`` [-] (eq. 8; dimensionless, the same in mm and SI)."""
        return self.focal_m * np.sin(self.theta_rad) / self.d0_m

    @property
    def b(self) -> float:
        """``b = cosθ / d0`` [1/m] (SI; eq. 8)."""
        return np.cos(self.theta_rad) / self.d0_m

    @property
    def b_per_mm(self) -> float:
        """``b`` in the paper's units [1/mm] (0.0016 for the paper's rig)."""
        return self.b * 1e-3

    @property
    def measurable_range_m(self) -> tuple[float, float]:
        """Distances from A [m] whose stripe images ``EDGE_MARGIN_PX`` or more inside the sensor."""
        return measurable_range(self.theta_rad, self.d0_m, self.focal_m, self.pixel_m, self.n_u, self.s_m,
                                self.cu, EDGE_MARGIN_PX)

    @cached_property
    def camera_centre_S(self) -> np.ndarray:
        """Lens centre O in S [m]."""
        st, ct = np.sin(self.theta_rad), np.cos(self.theta_rad)
        return np.array([self.d0_m * st, 0.0, self.s_m - self.d0_m * ct])

    @cached_property
    def C_SC(self) -> np.ndarray:
        """Rotation taking camera components to S (columns x_C, y_C, z_C in S)."""
        st, ct = np.sin(self.theta_rad), np.cos(self.theta_rad)
        return np.array([[-ct, 0.0, -st], [0.0, -1.0, 0.0], [-st, 0.0, ct]])

    @property
    def T_SC(self) -> np.ndarray:
        """4x4 camera pose in S (takes C points to S)."""
        T = np.eye(4)
        T[:3, :3] = self.C_SC
        T[:3, 3] = self.camera_centre_S
        return T

    @property
    def f_px(self) -> float:
        """Focal length in pixels."""
        return self.focal_m / self.pixel_m

    # ---- eq. 7b --------------------------------------------------------------------------------
    def delta_from_range(self, Delta_m):
        """Image displacement δ [m] on the sensor of a central-ray point Δ [m] from REF (toward the
        sensor): ``δ = a Δ / (1 - b Δ)`` (eq. 7b inverted)."""
        D = np.asarray(Delta_m, dtype=float)
        return self.a * D / (1.0 - self.b * D)

    def range_from_delta(self, delta_m):
        """Eq. 7b: Δ [m] from REF (positive toward the sensor) of the image displacement δ [m]:
        ``Δ = d0 / (f sinθ / δ + cosθ) = δ / (a + b δ)``."""
        d = np.asarray(delta_m, dtype=float)
        return d / (self.a + self.b * d)

    def u_from_distance(self, z_m):
        """Image column [px] of the central-ray point at distance ``z_m`` [m] from A."""
        return self.cu + self.delta_from_range(self.s_m - np.asarray(z_m, dtype=float)) / self.pixel_m

    def distance_from_u(self, u):
        """Distance from A [m] of the central-ray point imaged at column ``u`` [px] (eq. 7b)."""
        return self.s_m - self.range_from_delta((np.asarray(u, dtype=float) - self.cu) * self.pixel_m)

    # ---- pinhole camera and laser plane -------------------------------------------------------
    def project(self, pts_S):
        """Pixel coordinates ``(u, v)`` [px] of ``(N, 3)`` points in S (NaN behind the camera)."""
        p = np.asarray(pts_S, dtype=float).reshape(-1, 3)
        q = np.empty_like(p)
        for j in range(3):  # p - O, column by column (cheaper than the (N, 3) broadcast, the same bits)
            np.subtract(p[:, j], self.camera_centre_S[j], out=q[:, j])
        pc = q @ self.C_SC  # rows: C components
        z = pc[:, 2]
        front = z > 0
        inv = self.f_px / z if front.all() else np.divide(self.f_px, z, out=np.full(len(z), np.nan), where=front)
        return self.cu + pc[:, 0] * inv, self.cv + pc[:, 1] * inv

    def triangulate(self, u, v):
        """``(N, 3)`` points in S [m]: the camera ray of pixel (u, v) cut by the laser plane x_S = 0.
        On the central line (v = cv) this is eq. 7b (tests/test_laser.py). NaN where the ray misses."""
        u = np.asarray(u, dtype=float).ravel()
        v = np.asarray(v, dtype=float).ravel()
        R = self.C_SC
        xc = (u - self.cu) / self.f_px
        yc = (v - self.cv) / self.f_px
        dx = R[0, 0] * xc + R[0, 2]  # R[0, 1] == 0
        dy = R[1, 1] * yc
        dz = R[2, 0] * xc + R[2, 2]
        c = self.camera_centre_S
        cut = dx < 0
        t = -c[0] / dx if cut.all() else np.divide(-c[0], dx, out=np.full(u.size, np.nan), where=cut)
        out = np.empty((u.size, 3))
        out[:, 0] = 0.0
        np.multiply(t, dy, out=out[:, 1])
        np.add(c[2], t * dz, out=out[:, 2])
        miss = np.isnan(t)
        if miss.any():
            out[miss] = np.nan
        return out

    @cached_property
    def _fan_dirs_S(self) -> np.ndarray:
        # Ray j images on row j at the REF distance: a point (0, y, s) has z_c = d0 and y_c = -y.
        rows = np.arange(self.n_v, dtype=float)
        y = -(rows - self.cv) * self.d0_m / self.f_px
        d = np.column_stack([np.zeros(self.n_v), y, np.full(self.n_v, self.s_m)])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d.setflags(write=False)
        return d

    def laser_rays_S(self) -> tuple[np.ndarray, np.ndarray]:
        """``(origins (n_v, 3), unit dirs (n_v, 3))`` in S: one ray of the fan per image row."""
        return np.zeros((self.n_v, 3)), self._fan_dirs_S.copy()

    def in_range(self, pts_S) -> np.ndarray:
        """Mask of points whose distance from A along z_S lies inside the working range."""
        z = np.asarray(pts_S, dtype=float).reshape(-1, 3)[:, 2]
        return (z >= self.range_min_m) & (z <= self.range_max_m)


def theta_d0_from_a_b(a: float, b: float, focal_m: float) -> tuple[float, float]:
    """Eq. 9-10: ``θ = arctan(a / (f b))`` [rad], ``d0 = cosθ / b`` [m] (a [-], b [1/m], f [m])."""
    if not (np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0):
        raise ValueError(f"calibration constants must be positive and finite, got a={a!r}, b={b!r} /m")
    if not (np.isfinite(focal_m) and focal_m > 0):
        raise ValueError(f"focal length must be positive, got {focal_m!r} m")
    theta = float(np.arctan(a / (focal_m * b)))
    return theta, float(np.cos(theta) / b)


def measurable_range(theta_rad, d0_m, focal_m, pixel_m, n_u, s_m, cu, margin_px) -> tuple[float, float]:
    """Distances from A [m] whose central-ray image lies within ``[margin, n_u - 1 - margin]`` px."""
    a = focal_m * np.sin(theta_rad) / d0_m
    b = np.cos(theta_rad) / d0_m
    d_hi = (n_u - 1 - margin_px - cu) * pixel_m  # largest δ: nearest point
    d_lo = (margin_px - cu) * pixel_m  # smallest δ: farthest point (none if δ <= -a/b)
    near = s_m - d_hi / (a + b * d_hi) if a + b * d_hi > 0 else s_m - 1.0 / b
    far = s_m - d_lo / (a + b * d_lo) if a + b * d_lo > 0 else np.inf
    return float(max(near, 1e-3)), float(far)


def simulate_profile(rig: LaserRig, T_TS, scene, stripe_noise_px: float, rng: np.random.Generator,
                     t: float) -> LaserProfile:
    """The geometric line-laser sensor: one profile at time ``t`` [s] with the sensor at ``T_TS``.

    Casts the fan (one ray per row) at ``scene`` (duck type: ``cast_rays(origins_T, dirs_T) ->
    (t_hit, normals_T, tri_id)`` and ``visible(origins_T, targets_T) -> mask``), keeps hits that face
    both laser and camera and that the camera sees, projects them, adds N(0, stripe_noise_px) to u,
    keeps points on the sensor and triangulates them back (so range noise grows with range as on the
    real sensor, eq. 7b), then keeps the working range. Quality is 1.
    """
    return simulate_profiles(rig, [T_TS], scene, stripe_noise_px, rng, [t])[0]


def simulate_profiles(rig: LaserRig, T_TS_list, scene, stripe_noise_px: float, rng: np.random.Generator,
                      times) -> list[LaserProfile]:
    """:func:`simulate_profile` for several sensor poses at once (one ray cast for all of them).

    Rows are gathered with ``take``/``compress`` and the per-point arithmetic runs column by column:
    numpy's fancy indexing and its ``(N, 3)`` broadcasts cost several times more at these sizes, and
    elementwise operations give the same bits in either layout (the ray norms and the projection keep
    their ``einsum`` and ``@``, whose summation order differs from a column sum)."""
    if not np.isfinite(stripe_noise_px) or stripe_noise_px < 0:
        raise ValueError(f"stripe_noise_px must be >= 0, got {stripe_noise_px!r}")
    k_of, _, p_S, _ = _hits(rig, T_TS_list, scene, with_normals=False)
    u, v = rig.project(p_S)
    if stripe_noise_px > 0 and u.size:
        u = u + stripe_noise_px * rng.standard_normal(u.size)
    ok = np.flatnonzero((u >= 0) & (u <= rig.n_u - 1) & (v >= 0) & (v <= rig.n_v - 1))
    k_of, u, v = k_of.take(ok), u.take(ok), v.take(ok)
    pts = rig.triangulate(u, v)
    keep = np.flatnonzero((pts[:, 2] >= rig.range_min_m) & (pts[:, 2] <= rig.range_max_m))  # rig.in_range
    k_of, pts, v = k_of.take(keep), pts.take(keep, axis=0), v.take(keep)
    bounds = np.searchsorted(k_of, np.arange(len(times) + 1)).tolist()
    ones = np.ones(len(v))
    return [LaserProfile(t=float(t), pts_S=pts[a:b], quality=ones[a:b], pixel_v=v[a:b])
            for t, a, b in zip(times, bounds[:-1], bounds[1:])]


# The cross-hair rig (docs/sensor.md, "A second line"): a second laser plane through the same laser end A,
# turned 90° about the look axis z_S. Its frame S2 is S turned +90° about z_S (columns: S2's axes in S), so
# its plane x_S2 = 0 is y_S = 0, its fan spreads along x_S and its own camera sits on the +y_S side.
C_S_S2 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
T_S_S2 = np.eye(4)
T_S_S2[:3, :3] = C_S_S2
for _a in (C_S_S2, T_S_S2):
    _a.setflags(write=False)


def cross_profile(first: LaserProfile, second: LaserProfile) -> LaserProfile:
    """One cross-hair profile in S: the first line's points, then the second line's (measured in S2,
    turned into S). ``pixel_v`` is the first camera's row, NaN on the second line (another camera's)."""
    if first.t != second.t:
        raise ValueError(f"cross_profile: the lines' times differ ({first.t!r} and {second.t!r} s)")
    pts2 = second.pts_S @ C_S_S2.T
    return LaserProfile(t=first.t, pts_S=np.concatenate([first.pts_S, pts2]),
                        quality=np.concatenate([first.quality, second.quality]),
                        pixel_v=np.concatenate([first.pixel_v, np.full(len(pts2), np.nan)]))


def simulate_cross_profiles(rig: LaserRig, rig2: LaserRig, T_TS_list, scene, stripe_noise_px: float,
                            rng: np.random.Generator, times) -> list[LaserProfile]:
    """:func:`simulate_profiles` of the cross-hair rig: ``rig`` the first line (plane x_S = 0), ``rig2``
    the second (plane x_S2 = 0 in S2 = S turned by ``T_S_S2``), merged by :func:`cross_profile`. Two
    lines of one rig's optics are cast together (one ray cast for both)."""
    T1 = [np.asarray(T, dtype=float) for T in T_TS_list]
    T2 = [T @ T_S_S2 for T in T1]
    K, times = len(T1), list(times)
    if rig2 == rig:
        both = simulate_profiles(rig, T1 + T2, scene, stripe_noise_px, rng, times + times)
        first, second = both[:K], both[K:]
    else:
        first = simulate_profiles(rig, T1, scene, stripe_noise_px, rng, times)
        second = simulate_profiles(rig2, T2, scene, stripe_noise_px, rng, times)
    return [cross_profile(a, b) for a, b in zip(first, second)]


def surface_hits(rig: LaserRig, T_TS, scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fan rays that hit a surface lit by the laser and seen by the camera:
    ``(rows, pts_S (N, 3), normals_S (N, 3))``, in fan order.

    A hit counts when the surface faces the laser (``n · -d > 0``) and the camera
    (``n · (O - p) > 0``) and the line of sight from the lens centre O is clear."""
    _, rows, p_S, n_S = _hits(rig, [T_TS], scene)
    return rows, p_S, n_S


def _hits(rig: LaserRig, T_TS_list, scene, with_normals: bool = True):
    """Visible lit hits of the fans at all poses: ``(pose index, row, pts_S, normals_S)``, sorted by pose
    (``normals_S`` None unless ``with_normals``)."""
    Ts = np.asarray(T_TS_list, dtype=float)
    if Ts.ndim != 3 or Ts.shape[1:] != (4, 4) or not np.isfinite(Ts).all():
        raise ValueError(f"T_TS must be finite 4x4 transforms, got shape {Ts.shape[1:]}")
    dirs_S = rig._fan_dirs_S
    m = len(dirs_S)
    R, p = Ts[:, :3, :3], Ts[:, :3, 3]
    dirs_T = (dirs_S @ R.transpose(0, 2, 1)).reshape(-1, 3)  # (k, n, 3): fan of each pose in T
    idx, th, n = _first_hits(scene, np.repeat(p, m, axis=0), dirs_T)
    front = th > 0
    if not front.all():
        front = np.flatnonzero(front)
        idx, th, n = idx.take(front), th.take(front), n.take(front, axis=0)
    k_of = idx // m
    cam_T = (R @ rig.camera_centre_S + p).take(k_of, axis=0)  # lens centre of each hit's pose
    d = dirs_T.take(idx, axis=0)
    p_k = p.take(k_of, axis=0)
    p_T = np.empty_like(d)
    for j in range(3):  # p_T = p + t d, column by column
        np.add(p_k[:, j], th * d[:, j], out=p_T[:, j])
    n0, n1, n2 = n[:, 0], n[:, 1], n[:, 2]
    e = cam_T - p_T
    # faces the laser (n . d < 0) and the camera (n . (O - p) > 0), the sums in (n*d).sum(axis=1)'s order
    face = np.flatnonzero((n0 * d[:, 0] + n1 * d[:, 1] + n2 * d[:, 2] < 0)
                          & (n0 * e[:, 0] + n1 * e[:, 1] + n2 * e[:, 2] > 0))
    if face.size:
        vis = np.asarray(scene.visible(cam_T.take(face, axis=0), p_T.take(face, axis=0)), dtype=bool)
        face = face.compress(vis)
    idx, k_of = idx.take(face), k_of.take(face)
    rows = idx - k_of * m
    n_S = None
    if with_normals:  # normals back to S, pose by pose
        n = n.take(face, axis=0)
        n_S = np.empty((len(idx), 3))
        for k in range(len(Ts)):
            sel = k_of == k
            n_S[sel] = n[sel] @ R[k]
    p_S = dirs_S.take(rows, axis=0)
    th = th.take(face)
    for j in range(3):  # t * dirs_S, column by column
        np.multiply(th, p_S[:, j], out=p_S[:, j])
    return k_of, rows, p_S, n_S


def _first_hits(scene, origins_T, dirs_T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, t_hit, normals_T)`` of the rays that hit: the scene's ``first_hits`` where it has one
    (:class:`evnav.geometry.shape.ShapeModel`), else from its ``cast_rays``."""
    if hasattr(scene, "first_hits"):
        return scene.first_hits(origins_T, dirs_T)
    t_hit, normals_T, _ = scene.cast_rays(origins_T, dirs_T)
    t_hit = np.asarray(t_hit, dtype=float)
    rows = np.flatnonzero(np.isfinite(t_hit))
    return rows, t_hit.take(rows), np.asarray(normals_T, dtype=float).take(rows, axis=0)
