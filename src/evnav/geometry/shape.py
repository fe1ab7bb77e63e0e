"""The target's shape model: a triangle mesh in the structure frame T with ray casting and
exact closest points (Open3D ``RaycastingScene``, an Embree BVH built once).

Open3D works in float32. To keep float32 rounding at the micrometre level on a 20 m structure
the mesh is stored relative to the centre of its bounding box (``_c_T``) before the cast to
float32; every query is shifted the same way in float64, so answers come back in float64 T
coordinates. Face normals are computed in float64 from the vertices (never Open3D's float32 ones).

Small queries (one laser profile, ~768 rays) run single-threaded: on a busy 2-core machine the
thread hand-off costs more than the work; large ones on :func:`set_max_threads` threads (all cores
unless set; :func:`evnav.threads.limit_threads` sets it with BLAS's).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

_MISS_ID = np.iinfo(np.uint32).max  # Open3D's INVALID_ID
# Queries below this size run on one thread (measured crossover on 2 cores: 768 points are faster on
# one thread, 1500 points take half the closest-point time on two).
_SMALL_BATCH = 700
_VISIBLE_TOL_M = 1e-3  # a hit this close to the target still counts as reaching it


def check_points(name: str, a) -> np.ndarray:
    """``a`` as a float ``(N, 3)`` array of finite points; ``ValueError`` naming ``name`` otherwise."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains non-finite values (first bad row {np.argwhere(~np.isfinite(a))[0, 0]})")
    return a


_max_threads = 0  # for large queries; 0: all cores (Open3D's default)


def set_max_threads(n: int) -> None:
    """Threads of the large queries in this process [count] (0: all cores): a campaign worker that
    owns one core sets 1, so that runs side by side do not spin threads against each other. The
    results do not depend on it (each ray and each point is answered on its own)."""
    global _max_threads
    if not (isinstance(n, int) and n >= 0):
        raise ValueError(f"max threads must be an integer >= 0, got {n!r}")
    _max_threads = n


def _threads(n: int) -> int:
    return 1 if n < _SMALL_BATCH else _max_threads


def _rays(origins_T, dirs_T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked ray origins and directions (float64) and the directions' lengths [m]: one-line errors for a
    bad array, a shape mismatch or a zero direction."""
    o = check_points("origins_T", origins_T)
    d = check_points("dirs_T", dirs_T)
    if o.shape != d.shape:
        raise ValueError(f"origins_T {o.shape} and dirs_T {d.shape} differ in shape")
    n = np.sqrt(np.einsum("ij,ij->i", d, d))
    if (n <= 0.0).any():
        raise ValueError(f"dirs_T has a zero direction (row {int(np.argmin(n))})")
    return o, d, n


class ShapeModel:
    """Triangle mesh in frame T [m] with ray casting and closest-point queries.

    ``vertices_T`` ``(V, 3)`` [m], ``faces`` ``(F, 3)`` vertex indices. Zero-area faces are dropped
    (their normal is undefined); ``faces``, ``face_normals_T`` and every returned triangle id refer
    to the kept faces. The arrays are read-only: a model never changes after construction.
    """

    def __init__(self, vertices_T, faces, name: str = ""):
        label = f"mesh {name!r}" if name else "mesh"
        v = np.array(vertices_T, dtype=float)
        f = np.array(faces)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
            raise ValueError(f"{label}: vertices must have shape (V>=3, 3), got {v.shape}")
        if not np.isfinite(v).all():
            raise ValueError(f"{label}: vertices contain non-finite values")
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
            raise ValueError(f"{label}: faces must have shape (F>=1, 3), got {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"{label}: faces must be integer vertex indices, got dtype {f.dtype}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"{label}: face index out of range [0, {len(v) - 1}] (min {f.min()}, max {f.max()})")
        f = f.astype(np.int64)
        cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        dbl_area = np.linalg.norm(cross, axis=1)
        keep = dbl_area > 1e-14 * max(1.0, float(np.ptp(v, axis=0).max())) ** 2
        if not keep.any():
            raise ValueError(f"{label}: every face has zero area")
        f, cross, dbl_area = f[keep], cross[keep], dbl_area[keep]

        self.name = name
        self.vertices_T = v
        self.faces = f
        self.face_normals_T = cross / dbl_area[:, None]
        self.face_areas_m2 = 0.5 * dbl_area
        self.bounds_T = np.array([v.min(axis=0), v.max(axis=0)])
        for a in (self.vertices_T, self.faces, self.face_normals_T, self.face_areas_m2, self.bounds_T):
            a.setflags(write=False)
        self.mesh = trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)

        self._c_T = 0.5 * (self.bounds_T[0] + self.bounds_T[1])
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(v - self._c_T, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)),
        )
        # Embree builds the BVH lazily at the first query; do it now so the first caller in a
        # timed loop does not pay for it.
        self._scene.cast_rays(o3d.core.Tensor(np.array([[0, 0, 0, 1, 0, 0]], dtype=np.float32)), nthreads=1)

    @property
    def n_triangles(self) -> int:
        return len(self.faces)

    @property
    def extent_m(self) -> np.ndarray:
        """Bounding-box edge lengths along x_T, y_T, z_T [m]."""
        return self.bounds_T[1] - self.bounds_T[0]

    def __repr__(self) -> str:
        e = self.extent_m
        size = f"{e[0]:.2f} x {e[1]:.2f} x {e[2]:.2f} m"
        return f"ShapeModel({self.name!r}, {self.n_triangles} triangles, extent {size})"

    def cast_rays(self, origins_T, dirs_T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of each ray ``origin + t * dir/|dir|``.

        Returns ``t_hit`` ``(N,)`` [m] along the NORMALISED direction (``inf`` for a miss),
        ``normals_T`` ``(N, 3)`` unit face normals of the hit triangles (as wound, so outward for
        a consistently wound closed shell; NaN for a miss) and ``tri_id`` ``(N,)`` (-1 for a miss).
        """
        ans = self._cast(*_rays(origins_T, dirs_T))
        t = ans["t_hit"].numpy().astype(float)
        ids = ans["primitive_ids"].numpy()
        miss = ids == _MISS_ID
        tri = ids.astype(np.int64)
        tri[miss] = 0
        normals = self.face_normals_T.take(tri, axis=0)  # (take: several times cheaper than fancy indexing)
        normals[miss] = np.nan
        tri[miss] = -1
        t[miss] = np.inf
        return t, normals, tri

    def first_hits(self, origins_T, dirs_T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rays of :meth:`cast_rays` that hit, without the misses' rows: ``(rows (M,), t_hit (M,) [m],
        normals_T (M, 3))``, rows ascending; the same values as :meth:`cast_rays` gives for those rows."""
        ans = self._cast(*_rays(origins_T, dirs_T))
        ids = ans["primitive_ids"].numpy()
        rows = np.flatnonzero(ids != _MISS_ID)
        t = ans["t_hit"].numpy().take(rows).astype(float)
        return rows, t, self.face_normals_T.take(ids.take(rows), axis=0)

    def _cast(self, o: np.ndarray, d: np.ndarray, length: np.ndarray) -> dict:
        """Open3D's first hits of the rays from ``o`` along ``d / length`` (float64 arrays; the rays are
        rounded to float32 after shifting and dividing in float64)."""
        rays = np.empty((len(o), 6), dtype=np.float32)
        for j in range(3):  # column by column: an (N, 3) broadcast into float32 costs several times more
            np.subtract(o[:, j], self._c_T[j], out=rays[:, j], casting="unsafe")
            np.divide(d[:, j], length, out=rays[:, 3 + j], casting="unsafe")
        return self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=_threads(len(o)))

    def closest(self, pts_T, *, with_ids: bool = False) -> tuple[np.ndarray, ...]:
        """Exact closest surface point of each query point.

        Returns ``cp_T`` ``(N, 3)`` [m], ``normals_T`` ``(N, 3)`` unit face normal of the closest
        triangle, ``dist`` ``(N,)`` [m] (unsigned Euclidean distance), and with ``with_ids`` that
        triangle's id ``(N,)``.
        """
        p = check_points("pts_T", pts_T)
        q = np.ascontiguousarray(p - self._c_T, dtype=np.float32)
        ans = self._scene.compute_closest_points(o3d.core.Tensor.from_numpy(q), nthreads=_threads(len(p)))
        cp = ans["points"].numpy() + self._c_T  # float32 + float64: float64, as astype(float) first
        d = p - cp
        dist = np.sqrt(np.add.reduce(d * d, axis=1))  # np.linalg.norm(d, axis=1) without its copies
        ids = ans["primitive_ids"].numpy().astype(np.int64)
        return (cp, self.face_normals_T[ids], dist) + ((ids,) if with_ids else ())

    def visible(self, origins_T, targets_T) -> np.ndarray:
        """``(N,)`` bool: the segment origin → target meets no surface before the target.

        A hit within 1 mm of the target counts as reaching it (the target may lie on the surface).
        A zero-length segment is visible.
        """
        o = check_points("origins_T", origins_T)
        g = check_points("targets_T", targets_T)
        if o.shape != g.shape:
            raise ValueError(f"origins_T {o.shape} and targets_T {g.shape} differ in shape")
        d = g - o
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        m = length > _VISIBLE_TOL_M
        if len(o) and m.all():  # the usual case (a sensor well off the surface): no subsets to gather
            return self._cast(o, d, length)["t_hit"].numpy() >= length - _VISIBLE_TOL_M  # a miss is t_hit = inf
        out = np.ones(len(o), dtype=bool)
        if m.any():
            ans = self._cast(o[m], d[m], length[m])
            out[m] = ans["t_hit"].numpy() >= length[m] - _VISIBLE_TOL_M
        return out
