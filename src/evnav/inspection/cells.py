"""Cells over the model's surface: a 3-D voxel hash of surface points, on any mesh.

Why voxels and not a 2-D grid per face: a face-wise grid breaks at every edge and is useless on fine or
irregular meshes (a cylinder's long facets, a refined patch, a bolt's hundreds of small faces), while a
voxel of the cell size holds a patch of surface about that size whatever the triangles are, the keys
of neighbouring patches are neighbouring integers (connected components, neighbourhoods), and a point
finds its cell by ``floor(cp / cell)`` of its closest model point, in O(1).

The region's surface is sampled on a regular lattice in each face's plane (spacing ``cell / 4``, the
lattice points inside the face, weighted so that each face's samples add up to its exact area; a face
smaller than one lattice step is its centroid with its whole area). Samples inside another shell of
the model (the hull under a seam strip, a handrail's foot or a bolt head:
:func:`evnav.geometry.region.exterior`) are not surface and are dropped, as the planner's predicted
coverage drops them (docs/survey.md sec. 6): on survey-patch they are 5.2 % of the region's faces, which
no sensor can see. A cell's area is the sum of its samples' weights, its centre and normal their
area-weighted means.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evnav.geometry.region import exterior
from evnav.geometry.shape import ShapeModel

SAMPLES_PER_CELL = 4  # lattice steps per cell edge
_MAX_SAMPLES = 20_000_000  # ~0.8 GB of samples: a region this large needs a coarser cell


def voxel_keys(pts: np.ndarray, size_m: float) -> np.ndarray:
    """``(N, 3)`` int64 voxel indices ``floor(p / size)``."""
    return np.floor(np.asarray(pts, float) / size_m).astype(np.int64)


def pack(keys: np.ndarray) -> np.ndarray:
    """Voxel indices ``(N, 3)`` as one int64 each (21 bits a component: ±1e6 cells, 5 km at 5 mm)."""
    k = keys + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def sample_faces(model: ShapeModel, faces: np.ndarray, step_m: float, box_T=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lattice samples of ``faces``: ``(pts_T (N, 3) [m], area_m2 (N,), face id (N,))``; with ``box_T =
    (lo, hi)`` only the lattice over the box's shadow on each face (a 12 m facet cut to a 1 m box)."""
    faces = np.asarray(faces, dtype=np.int64)
    fv = model.vertices_T[model.faces[faces]]
    e = fv[:, [1, 2, 0]] - fv  # edges 0->1, 1->2, 2->0
    est = float(np.sum(model.face_areas_m2[faces]) / step_m**2 + len(faces))
    if est > _MAX_SAMPLES:
        raise ValueError(f"inspection region of {np.sum(model.face_areas_m2[faces]):.3g} m^2 would take {est:.3g} "
                         f"samples at {step_m * 1e3:.3g} mm (at most {_MAX_SAMPLES:.0e}): raise inspection.cell_mm")
    out_p, out_a, out_f = [], [], []
    if box_T is not None:
        lo_b, hi_b = np.asarray(box_T[0], float), np.asarray(box_T[1], float)
        corners = np.array([[x, y, z] for x in (lo_b[0], hi_b[0]) for y in (lo_b[1], hi_b[1]) for z in (lo_b[2], hi_b[2])])
    for k, fid in enumerate(faces):
        v0 = fv[k, 0]
        a, b = e[k, 0], -e[k, 2]  # v1 - v0, v2 - v0
        ex = a / np.linalg.norm(a)
        nrm = np.cross(a, b)
        ey = np.cross(nrm / np.linalg.norm(nrm), ex)
        # triangle in its plane: (0, 0), (|a|, 0), (b.ex, b.ey)
        bx, by, ax = b @ ex, b @ ey, np.linalg.norm(a)
        lo, hi = min(0.0, bx), max(ax, bx)
        xs = np.arange(lo + 0.5 * step_m, hi, step_m)
        ys = np.arange(0.5 * step_m, abs(by), step_m) * np.sign(by)
        clipped = False
        if box_T is not None:  # the lattice points whose plane coordinates the box's corners can reach
            cx, cy = (corners - v0) @ ex, (corners - v0) @ ey
            n0 = xs.size * ys.size
            xs = xs[(xs >= cx.min() - step_m) & (xs <= cx.max() + step_m)]
            ys = ys[(ys >= cy.min() - step_m) & (ys <= cy.max() + step_m)]
            clipped = xs.size * ys.size < n0
            if clipped and not (xs.size and ys.size):
                continue  # the face's part in the box is thinner than a lattice step
        area = model.face_areas_m2[fid]
        if xs.size and ys.size:
            X, Y = np.meshgrid(xs, ys, indexing="ij")
            X, Y = X.ravel(), Y.ravel()
            # barycentric coordinates of (X, Y): p = s a + r b
            det = ax * by
            r = Y / by
            s = (X - r * bx) / ax
            inside = (s >= 0) & (r >= 0) & (s + r <= 1)
            if det != 0 and inside.any():
                X, Y = X[inside], Y[inside]
                out_p.append(v0 + X[:, None] * ex + Y[:, None] * ey)
                # a whole face: its exact area over its points; a cut one: a lattice step's square each
                out_a.append(np.full(X.size, step_m**2 if clipped else area / X.size))
                out_f.append(np.full(X.size, fid))
                continue
        out_p.append(fv[k].mean(axis=0)[None])
        out_a.append(np.array([area]))
        out_f.append(np.array([fid]))
    if not out_p:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(out_p), np.concatenate(out_a), np.concatenate(out_f)


@dataclass(frozen=True)
class CellGrid:
    """The region's cells: ``key`` ``(M,)`` packed voxel index (sorted), ``ijk`` ``(M, 3)``, ``centre_T``
    ``(M, 3)`` [m], ``normal_T`` ``(M, 3)`` (unit), ``area_m2`` ``(M,)``, ``crease_deg`` ``(M,)`` the
    largest angle between a sample's face normal and the cell's [deg] (an edge or a small feature of the
    model in the cell); ``size_m`` the cell edge [m]."""

    key: np.ndarray
    ijk: np.ndarray
    centre_T: np.ndarray
    normal_T: np.ndarray
    area_m2: np.ndarray
    crease_deg: np.ndarray
    size_m: float

    @property
    def n(self) -> int:
        return len(self.key)

    def index(self, keys: np.ndarray) -> np.ndarray:
        """Cell index of each packed key, -1 where it is not a cell of the grid."""
        i = np.searchsorted(self.key, keys)
        i = np.minimum(i, max(self.n - 1, 0))
        ok = (self.n > 0) & (self.key[i] == keys) if self.n else np.zeros(len(keys), bool)
        return np.where(ok, i, -1)


def cell_grid(model: ShapeModel, faces: np.ndarray, size_m: float, box_T=None) -> CellGrid:
    """The cells of ``faces`` at edge ``size_m`` [m], of their samples outside every other shell of the
    model (module docstring); with ``box_T = (lo, hi)`` only samples inside it."""
    p, a, f = sample_faces(model, faces, size_m / SAMPLES_PER_CELL, box_T)
    if box_T is not None:
        inb = np.all((p >= box_T[0]) & (p <= box_T[1]), axis=1)
        p, a, f = p[inb], a[inb], f[inb]
    out = exterior(model, p, model.face_normals_T[f])
    p, a, f = p[out], a[out], f[out]
    ijk = voxel_keys(p, size_m)
    key, inv = np.unique(pack(ijk), return_inverse=True)
    m = len(key)
    area = np.bincount(inv, a, m)
    centre = np.stack([np.bincount(inv, a * p[:, k], m) for k in range(3)], axis=1) / np.maximum(area, 1e-300)[:, None]
    n = model.face_normals_T[f]
    normal = np.stack([np.bincount(inv, a * n[:, k], m) for k in range(3)], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    mindot = np.ones(m)
    np.minimum.at(mindot, inv, np.einsum("ij,ij->i", n, normal[inv]))
    first = np.zeros(m, np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    return CellGrid(key, ijk[first], centre, normal, area, np.degrees(np.arccos(np.clip(mindot, -1, 1))), float(size_m))


def neighbours_26(ijk: np.ndarray, key_sorted: np.ndarray, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(i, j)`` of indices into ``key_sorted`` among ``members`` whose voxels touch (26-neighbourhood)."""
    mem = np.zeros(len(key_sorted), bool)
    mem[members] = True
    rows, cols = [], []
    for d in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(3, -1).T:
        if not d.any():
            continue
        kk = pack(ijk[members] + d)
        j = np.searchsorted(key_sorted, kk)
        j = np.minimum(j, len(key_sorted) - 1)
        ok = (key_sorted[j] == kk) & mem[j]
        rows.append(members[ok])
        cols.append(j[ok])
    return np.concatenate(rows), np.concatenate(cols)


def components(n: int, members: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> list[np.ndarray]:
    """Connected components (index arrays) of ``members`` under the pairs ``(rows, cols)``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(members) == 0:
        return []
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    lab = lab[members]
    order = np.argsort(lab, kind="stable")
    lab_s = lab[order]
    cuts = np.flatnonzero(np.diff(lab_s)) + 1
    return np.split(members[order], cuts)
