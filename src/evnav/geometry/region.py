"""A region of a shape model: the faces inside a box in T whose outward normals lie within a cone
of a direction ("the top of this module between these two rings", on any mesh).

Shared by the world (damage populations), the planner (surveys) and the inspection product
(coverage of the region), so all three mean the same faces by the same words; :func:`exterior`
tells the surface a sensor can reach from the faces inside another shell, for the planner's
predicted coverage and the inspection's measured one alike.
"""

from __future__ import annotations

import math

import numpy as np

from evnav.geometry.shape import ShapeModel

EMBEDDED_M = 0.02  # a region face with another face this close above it lies inside a shell (not surface)


def region_faces(model: ShapeModel, box_min_T, box_max_T, normal_T=None, cone_deg: float = 90.0) -> np.ndarray:
    """Ids of the faces whose bounding box overlaps the box ``box_min_T``-``box_max_T`` [m] and, with a
    ``normal_T``, whose outward normal is within ``cone_deg`` [deg] of it (sorted, ``int64``)."""
    lo, hi = np.asarray(box_min_T, dtype=float), np.asarray(box_max_T, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"region box corners must be finite 3-vectors, got {lo.tolist()} and {hi.tolist()}")
    if not (lo < hi).all():
        raise ValueError(f"region box_min_T {lo.tolist()} must be below box_max_T {hi.tolist()} on every axis")
    if not (math.isfinite(cone_deg) and 0.0 < cone_deg <= 180.0):
        raise ValueError(f"region cone_deg must be in (0, 180], got {cone_deg}")
    fv = model.vertices_T[model.faces]
    keep = (fv.min(axis=1) <= hi).all(axis=1) & (fv.max(axis=1) >= lo).all(axis=1)
    if normal_T is not None:
        n = np.asarray(normal_T, dtype=float)
        norm = float(np.linalg.norm(n))
        if n.shape != (3,) or not (math.isfinite(norm) and norm > 0.0):
            raise ValueError(f"region normal_T must be a non-zero finite 3-vector, got {n.tolist()}")
        keep &= model.face_normals_T @ (n / norm) >= math.cos(math.radians(cone_deg)) - 1e-12
    return np.flatnonzero(keep)


def exterior(model: ShapeModel, pts_T: np.ndarray, normals_T: np.ndarray, depth_m: float = EMBEDDED_M) -> np.ndarray:
    """Mask of surface samples on the outside of the structure: no face within ``depth_m`` [m] along
    their outward normal. A model built as overlapping closed shells (a seam strip or a handrail's
    foot on the hull) has faces inside another shell that no sensor can see; they are not surface."""
    if not len(pts_T):
        return np.zeros(0, bool)
    t, _, _ = model.cast_rays(pts_T + 1e-4 * normals_T, normals_T)
    return t > depth_m
