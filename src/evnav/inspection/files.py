"""The product's files: ``coverage.ply`` (the region's cells as small squares with coverage, density and
deviation), ``points.ply`` (the cloud in T with time and deviation), ``detections.csv``, ``gaps.csv`` (the uncovered
patches), ``strips.csv``
(each survey strip's registration, :mod:`evnav.inspection.strips`), and for a sortie of a split survey
``points.npz`` (every placed point's fields, lossless, to merge the sorties).

Binary little-endian PLY (Turk 1994): CloudCompare, MeshLab, Open3D and trimesh read it; the extra
per-vertex properties are kept by CloudCompare and MeshLab as scalar fields.
"""

from __future__ import annotations

import csv
import zipfile
from pathlib import Path

import numpy as np

from evnav.inspection.detect import Detection, tangent_basis

DETECTION_COLUMNS = ("x_T_m", "y_T_m", "z_T_m", "size_mm", "depth_mm", "confidence", "n_points", "n_bins")
_PLY_TYPES = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int", "u4": "uint"}


def _write_ply(path: Path, vertex: np.ndarray, faces: np.ndarray | None = None) -> Path:
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertex)}"]
    head += [f"property {_PLY_TYPES[vertex.dtype[k].str[1:]]} {k}" for k in vertex.dtype.names]
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    with Path(path).open("wb") as fh:
        fh.write(("\n".join(head) + "\n").encode("ascii"))
        fh.write(vertex.astype(vertex.dtype.newbyteorder("<")).tobytes())
        if faces is not None:
            rec = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
            rec["n"], rec["v"] = 3, faces
            fh.write(rec.tobytes())
    return Path(path)


def coverage_colours(covered: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Green covered, orange seen but too sparse, grey unseen (uint8 RGB)."""
    c = np.tile(np.array([150, 150, 150], np.uint8), (len(covered), 1))
    c[good > 0] = (240, 150, 30)
    c[covered] = (40, 170, 60)
    return c


def write_coverage_ply(path, result) -> Path:
    """Each cell a square of the cell's edge in its tangent plane (two triangles, four vertices carrying
    the cell's ``covered``, ``tested`` (damage sought there: outside the masks around the model's features),
    ``density_per_mm2``, ``deviation_mm``, ``asbuilt_mm``, ``count``)."""
    g, m = result.grid, result.map
    e1, e2 = tangent_basis(g.normal_T)
    h = 0.5 * g.size_m
    corners = np.stack([g.centre_T + h * (a * e1 + b * e2) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))], 1)
    dt = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"), ("red", "u1"),
          ("green", "u1"), ("blue", "u1"), ("covered", "u1"), ("tested", "u1"), ("density_per_mm2", "f4"), ("deviation_mm", "f4"),
          ("asbuilt_mm", "f4"), ("count", "i4")]
    v = np.zeros((g.n, 4), dtype=dt)
    for k, name in enumerate("xyz"):
        v[name] = corners[..., k]
        v["n" + name] = g.normal_T[:, None, k]
    rgb = coverage_colours(m.covered, m.good)
    for k, name in enumerate(("red", "green", "blue")):
        v[name] = rgb[:, None, k]
    v["covered"] = m.covered[:, None]
    v["tested"] = (np.zeros(g.n, bool) if result.tested is None else result.tested)[:, None]
    v["density_per_mm2"] = m.density_per_mm2[:, None]
    v["deviation_mm"] = np.nan_to_num(m.mean_dev * 1e3, nan=0.0)[:, None]
    v["asbuilt_mm"] = np.nan_to_num(result.asbuilt_m * 1e3, nan=0.0)[:, None]
    v["count"] = m.count[:, None]
    base = 4 * np.arange(g.n)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return _write_ply(path, v.reshape(-1), faces)


def write_points_ply(path, pts) -> Path:
    """The measured cloud in T [m] with each point's profile time ``t`` [s] and ``deviation_mm``."""
    v = np.zeros(pts.n, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("t", "f8"), ("deviation_mm", "f4")])
    v["x"], v["y"], v["z"] = pts.pts_T.T
    v["t"], v["deviation_mm"] = pts.t, pts.dev * 1e3
    return _write_ply(path, v)


def write_detections(path, detections: list[Detection]) -> Path:
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(DETECTION_COLUMNS)
        for d in detections:
            w.writerow([f"{d.x_T_m:.6f}", f"{d.y_T_m:.6f}", f"{d.z_T_m:.6f}", f"{d.size_mm:.3f}", f"{d.depth_mm:.4f}",
                        f"{d.confidence:.4f}", d.n_points, d.n_bins])
    return Path(path)


GAP_COLUMNS = ("gap", "x_T_m", "y_T_m", "z_T_m", "area_cm2")


def write_gaps(path, gaps) -> Path:
    """``gaps.csv``: a row per uncovered patch (:class:`evnav.inspection.surface_map.Gap`), numbered ``G1``,
    ``G2``, ... as the maps and the report number them: its centre in T [m] and its area [cm²]."""
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(GAP_COLUMNS)
        for k, g in enumerate(gaps, 1):
            w.writerow([f"G{k}", *(f"{v:.6f}" for v in g.centre_T), f"{g.area_m2 * 1e4:.2f}"])
    return Path(path)


def write_strips(path, strips) -> Path:
    """``strips.csv``: a row per :class:`evnav.inspection.strips.StripCorrection`, its fields as columns."""
    from dataclasses import asdict, fields

    from evnav.inspection.strips import StripCorrection

    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f.name for f in fields(StripCorrection)])
        for c in strips:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in asdict(c).values()])
    return Path(path)


def read_detections(path) -> list[Detection]:
    """``detections.csv`` back as :class:`Detection` records (what a world-side scorer reads)."""
    with Path(path).open(newline="") as fh:
        return [Detection(float(r["x_T_m"]), float(r["y_T_m"]), float(r["z_T_m"]), float(r["size_mm"]),
                          float(r["depth_mm"]), float(r["confidence"]), int(r["n_points"]), int(r["n_bins"]))
                for r in csv.DictReader(fh)]


def write_points_npz(path, pts, profiles_n: int, profiles_unplaced: int) -> Path:
    """Every field of the placed points ``pts`` (:class:`evnav.inspection.placement.PlacedPoints`) and the
    profile counts, lossless (float64), for :func:`read_points_npz`."""
    from dataclasses import asdict

    with Path(path).open("wb") as fh:
        np.savez(fh, profiles_n=profiles_n, profiles_unplaced=profiles_unplaced, **asdict(pts))
    return Path(path)


def read_points_npz(path):
    """``(PlacedPoints, profiles_n, profiles_unplaced)`` from :func:`write_points_npz`'s file; a file
    without a field is a one-line ``ValueError`` naming it."""
    from evnav.inspection.placement import PlacedPoints

    names = list(PlacedPoints.__dataclass_fields__)
    try:
        with np.load(path) as z:
            missing = [k for k in names + ["profiles_n", "profiles_unplaced"] if k not in z.files]
            if missing:
                raise ValueError(f"{path}: not a placed-points file (no {missing[0]!r})")
            return PlacedPoints(**{k: z[k] for k in names}), int(z["profiles_n"]), int(z["profiles_unplaced"])
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: unreadable placed-points file ({e})") from None
