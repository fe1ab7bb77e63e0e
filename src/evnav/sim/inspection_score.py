"""World side of the inspection: detections scored against the damage truth (docs/inspection-scoring.md).

Inputs are plain data, so the same scoring reads the inspection product in memory or its files:
detections with ``x_T_m, y_T_m, z_T_m, size_mm, depth_mm`` (negative: a protrusion's height) and
``confidence``; the truth list (:class:`evnav.sim.defects.Defect` or ``damage_truth.csv``:
``kind, x_T_m, y_T_m, z_T_m, size_mm, depth_mm``); the region's area; the as-built deviation at the
covered cells, estimated and true.

- **Matching** (sec. 1): a detection may match a defect whose centre lies within the gate
  ``max(gate_size_frac size, gate_min_mm)`` of it (a crater's lip reaches one diameter out; the floor
  covers the navigation error of the placement) and whose sign agrees (a bump does not find a crater,
  nor a dip a protrusion; a hole's NaN depth agrees with either); one to one, the assignment that
  minimises the sum of the gated distances over the gate (:func:`scipy.optimize.linear_sum_assignment`).
- **Errors** over the matched pairs: centre distance, depth or height (holes, without a depth, left
  out), and the depth error over the issue's allowance ``max(0.2 mm, 10 %)`` of the true depth; the
  as-built deviation over the covered cells, its truth from the as-built mesh (:func:`asbuilt_truth`).
- **POD** per size bin and depth class (``pod_by_size``), and the hit/miss curve of :mod:`evnav.sim.pod`
  with a90 and a90/95 for the defects of the class ``>= depth_class_mm`` deep or high.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from evnav.sim.pod import pod_curve

DET_COLUMNS = ("x_T_m", "y_T_m", "z_T_m", "size_mm", "depth_mm", "confidence")
TRUTH_COLUMNS = ("kind", "x_T_m", "y_T_m", "z_T_m", "size_mm", "depth_mm")
SIZE_EDGES_MM = (1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0, 1000.0)  # pod_by_size bins [mm]
DEPTH_CLASSES_MM = (0.0, 0.5)  # depth_min_mm of each class: every defect, and those >= 0.5 mm deep or high
GATE_SIZE_FRAC = 1.0  # gate radius: this share of the defect's size ...
GATE_MIN_MM = 15.0  # ... but at least this (3 sigma of a 5 mm placement error) [mm]
DEPTH_ALLOW_MM, DEPTH_ALLOW_FRAC = 0.2, 0.1  # a depth error's allowance: max(0.2 mm, 10 % of the depth)


def _columns(records, names: tuple[str, ...], what: str) -> dict[str, np.ndarray]:
    """Columns of ``records``: a mapping of columns, a sequence of mappings, or of objects with these
    attributes. ``ValueError`` naming the record and field for a missing or non-numeric value."""
    if isinstance(records, dict):
        cols = {k: np.asarray(records[k]) for k in names if k in records}
        missing = [k for k in names if k not in records]
        if missing:
            raise ValueError(f"{what}: no column {missing[0]!r}")
        rows = None
    else:
        rows = list(records)
        cols = {}
        for k in names:
            vals = []
            for i, r in enumerate(rows):
                v = r.get(k) if isinstance(r, dict) else getattr(r, k, None)
                if v is None:
                    raise ValueError(f"{what}[{i}]: no field {k!r}")
                vals.append(v)
            cols[k] = np.asarray(vals)
    for k in names:
        if k == "kind":
            cols[k] = cols[k].astype(str) if cols[k].size else np.zeros(0, str)
            continue
        try:
            cols[k] = cols[k].astype(float)
        except ValueError:
            raise ValueError(f"{what}: field {k!r} holds a value that is not a number") from None
        bad = ~np.isfinite(cols[k])  # a depth may be NaN or inf (a hole: nothing below)
        if k in ("x_T_m", "y_T_m", "z_T_m", "size_mm", "confidence") and bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{what}[{i}]: {k}={cols[k][i]!r} is not finite")
    return cols


def read_csv(path, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The columns ``names`` of a CSV file with a header (detections.csv, damage_truth.csv)."""
    path = Path(path)
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    try:
        return _columns({k: [r[k] for r in rows] for k in names} if rows else {k: [] for k in names}, names,
                        str(path))
    except KeyError as e:
        raise ValueError(f"{path}: no column {e.args[0]!r}") from None


def truth_from_defects(defects) -> dict[str, np.ndarray]:
    """The truth columns of a list of :class:`evnav.sim.defects.Defect` (SI units there, mm here)."""
    return {"kind": np.array([d.kind for d in defects], dtype=str),
            "x_T_m": np.array([d.centre_T[0] for d in defects], float),
            "y_T_m": np.array([d.centre_T[1] for d in defects], float),
            "z_T_m": np.array([d.centre_T[2] for d in defects], float),
            "size_mm": np.array([d.size_m * 1e3 for d in defects], float),
            "depth_mm": np.array([d.depth_m * 1e3 for d in defects], float)}


def asbuilt_truth(asbuilt, centres_T, normals_T, defects=(), *, reach_m: float = 0.05) -> np.ndarray:
    """The true smooth as-built deviation [m] at map cells: the signed distance along each cell's unit
    model normal ``normals_T`` (M, 3) from its centre on the model ``centres_T`` (M, 3) [m] to the
    as-built surface (a :class:`evnav.geometry.shape.ShapeModel`), cast from ``reach_m`` [m] outside
    (positive outward; NaN where nothing is hit within ``2 reach_m``). Cells on a defect's footprint
    (within its ``radius_m`` of its centre, ``defects`` a list of :class:`Defect`) are NaN: damage, not
    the smooth deviation the as-built map recovers."""
    c = np.asarray(centres_T, float).reshape(-1, 3)
    n = np.asarray(normals_T, float).reshape(-1, 3)
    if c.shape != n.shape:
        raise ValueError(f"asbuilt_truth: centres_T {c.shape} and normals_T {n.shape} differ in shape")
    if not c.shape[0]:
        return np.zeros(0)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    t, _, _ = asbuilt.cast_rays(c + reach_m * n, -n)
    dev = np.where(t <= 2.0 * reach_m, reach_m - t, np.nan)
    for d in defects:
        dev[np.linalg.norm(c - np.asarray(d.centre_T, float), axis=1) < d.radius_m] = np.nan
    return dev


def match(det_T: np.ndarray, truth_T: np.ndarray, truth_size_mm: np.ndarray, *, gate_size_frac: float = GATE_SIZE_FRAC,
          gate_min_mm: float = GATE_MIN_MM, det_depth_mm=None, truth_depth_mm=None) -> list[tuple[int, int]]:
    """One-to-one pairs ``(detection, truth)`` of centres ``det_T`` (M, 3) and ``truth_T`` (N, 3) [m]
    within each defect's gate ``max(gate_size_frac size, gate_min_mm)`` [mm], minimising the sum of
    distance over gate; with the depths ``det_depth_mm`` (M,) and ``truth_depth_mm`` (N,) (negative: a
    height) only pairs whose signs agree (a NaN, a hole, agrees with either)."""
    if not det_T.shape[0] or not truth_T.shape[0]:
        return []
    d = np.linalg.norm(det_T[:, None, :] - truth_T[None, :, :], axis=2)
    gate = np.maximum(gate_size_frac * truth_size_mm, gate_min_mm) * 1e-3
    c = d / gate[None, :]
    if det_depth_mm is not None and truth_depth_mm is not None:  # NaN signs compare as 0: no veto
        sd = np.nan_to_num(np.sign(np.asarray(det_depth_mm, float)))
        st = np.nan_to_num(np.sign(np.asarray(truth_depth_mm, float)))
        c = np.where(sd[:, None] * st[None, :] < 0.0, np.inf, c)
    big = 1e6
    cost = np.where(c <= 1.0, c, big)
    r, k = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(r, k) if cost[i, j] < big]


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def pod_by_size(size_mm, depth_mm, detected, tested=None, *, edges=SIZE_EDGES_MM,
                classes=DEPTH_CLASSES_MM) -> list[dict]:
    """``[{d_min_mm, d_max_mm, depth_min_mm, n, detected}]``: for each depth class (``|depth| >=
    depth_min_mm``; a hole counts as deep) the size bins ``[d_min, d_max)`` holding defects; with
    ``tested`` (a flag per defect: :func:`defects_tested`) also ``n_tested, detected_tested``, the
    defects of the bin whose centre lies where the product sought damage."""
    size, depth, hit = np.asarray(size_mm, float), np.abs(np.asarray(depth_mm, float)), np.asarray(detected, bool)
    deep = np.where(np.isnan(depth), np.inf, depth)
    out = []
    for dmin in classes:
        cls = deep >= dmin
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = cls & (size >= lo) & (size < hi)
            if m.any():
                b = {"d_min_mm": float(lo), "d_max_mm": float(hi), "depth_min_mm": float(dmin),
                     "n": int(m.sum()), "detected": int(hit[m].sum())}
                if tested is not None:
                    mt = m & np.asarray(tested, bool)
                    b.update(n_tested=int(mt.sum()), detected_tested=int(hit[mt].sum()))
                out.append(b)
    return out


def defects_tested(centres_T, cell_centres_T, cell_m: float, tested_cells) -> np.ndarray:
    """Per defect centre ``centres_T`` (N, 3) [m]: whether the nearest of the product's cells (centres
    ``cell_centres_T`` (M, 3) [m], edge ``cell_m`` [m]) lies within a cell edge and was tested
    (``tested_cells`` (M,): outside the product's masks around the model's features and steps)."""
    c = np.asarray(centres_T, float).reshape(-1, 3)
    cells = np.asarray(cell_centres_T, float).reshape(-1, 3)
    if not c.shape[0] or not cells.shape[0]:
        return np.zeros(c.shape[0], bool)
    d, i = cKDTree(cells).query(c, distance_upper_bound=cell_m)
    ok = np.isfinite(d)
    out = np.zeros(c.shape[0], bool)
    out[ok] = np.asarray(tested_cells, bool)[i[ok]]
    return out


def score_inspection(detections, truth, region_area_m2: float, asbuilt_est_m=None, asbuilt_true_m=None, *,
                     tested=None, gate_size_frac: float = GATE_SIZE_FRAC, gate_min_mm: float = GATE_MIN_MM,
                     depth_class_mm: float = DEPTH_CLASSES_MM[1]) -> dict:
    """The summary's ``inspection`` scoring keys (docs/inspection-scoring.md):
    ``true_positives``, ``missed`` (the missed defects listed: kind, centre, size, depth),
    ``false_alarms_n``, ``false_alarms_per_m2``, ``depth_err_rms_mm``, ``position_err_rms_mm``,
    ``asbuilt_err_rms_mm``, ``pod_by_size``, ``pod_curve`` (:func:`pod.pod_curve` of the defects
    ``>= depth_class_mm`` deep or high) and ``score_sums`` (what :mod:`evnav.sim.pooling` pools: sums
    of squares and counts, the hit/miss data).

    ``detections``, ``truth``: see :func:`_columns` (``truth`` may be a list of ``Defect``);
    ``region_area_m2`` [m^2] > 0; ``asbuilt_est_m``, ``asbuilt_true_m`` [m]: the deviation at the
    covered cells (equal shapes; NaN cells skipped; None: no as-built score); ``tested``: a flag per
    defect, its centre where the product sought damage (:func:`defects_tested`), which ``missed``,
    ``pod_by_size`` and ``score_sums`` then carry, with ``pod_curve_tested`` the curve of the tested
    defects of the class (None: left out)."""
    if not (isinstance(region_area_m2, (int, float)) and math.isfinite(region_area_m2) and region_area_m2 > 0.0):
        raise ValueError(f"inspection score: region_area_m2={region_area_m2!r} must be positive")
    if not isinstance(truth, dict) and len(truth) and hasattr(truth[0], "centre_T"):
        truth = truth_from_defects(truth)
    det = _columns(detections, DET_COLUMNS, "detections")
    tru = _columns(truth, TRUTH_COLUMNS, "truth")
    det_T = np.column_stack([det["x_T_m"], det["y_T_m"], det["z_T_m"]]) if det["x_T_m"].size else np.zeros((0, 3))
    tru_T = np.column_stack([tru["x_T_m"], tru["y_T_m"], tru["z_T_m"]]) if tru["x_T_m"].size else np.zeros((0, 3))
    pairs = match(det_T, tru_T, tru["size_mm"], gate_size_frac=gate_size_frac, gate_min_mm=gate_min_mm,
                  det_depth_mm=det["depth_mm"], truth_depth_mm=tru["depth_mm"])
    hit = np.zeros(tru_T.shape[0], bool)
    di = np.array([p[0] for p in pairs], int)
    ti = np.array([p[1] for p in pairs], int)
    hit[ti] = True
    pos_err = np.linalg.norm(det_T[di] - tru_T[ti], axis=1) * 1e3 if pairs else np.zeros(0)
    dd = det["depth_mm"][di] - tru["depth_mm"][ti] if pairs else np.zeros(0)
    allow = np.maximum(DEPTH_ALLOW_MM, DEPTH_ALLOW_FRAC * np.abs(tru["depth_mm"][ti])) if pairs else np.zeros(0)
    fin = np.isfinite(dd)  # holes: no true depth
    dd, dr = dd[fin], dd[fin] / allow[fin]
    if asbuilt_est_m is None or asbuilt_true_m is None:
        ab = np.zeros(0)
    else:
        e, t = np.asarray(asbuilt_est_m, float), np.asarray(asbuilt_true_m, float)
        if e.shape != t.shape:
            raise ValueError(f"inspection score: as-built estimate {e.shape} and truth {t.shape} differ in shape")
        ab = (e - t).ravel() * 1e3
        ab = ab[np.isfinite(ab)]
    n_fa = int(det_T.shape[0] - len(pairs))
    missed = [{"kind": str(tru["kind"][j]), "x_T_m": float(tru["x_T_m"][j]), "y_T_m": float(tru["y_T_m"][j]),
               "z_T_m": float(tru["z_T_m"][j]), "size_mm": float(tru["size_mm"][j]),
               "depth_mm": float(tru["depth_mm"][j])} for j in np.flatnonzero(~hit)]
    if tested is not None:
        tested = np.asarray(tested, bool).reshape(-1)
        if tested.shape != hit.shape:
            raise ValueError(f"inspection score: {tested.size} tested flags for {hit.size} defects")
        for m, j in zip(missed, np.flatnonzero(~hit)):
            m["tested"] = bool(tested[j])
    deep = np.abs(np.where(np.isnan(tru["depth_mm"]), np.inf, tru["depth_mm"])) >= depth_class_mm
    return {
        "true_positives": int(hit.sum()),
        "missed_n": int((~hit).sum()),
        "missed": missed,
        "false_alarms_n": n_fa,
        "false_alarms_per_m2": n_fa / float(region_area_m2),
        "depth_err_rms_mm": _rms(dd),
        "depth_err_allowance_rms": _rms(dr),
        "position_err_rms_mm": _rms(pos_err),
        "asbuilt_err_rms_mm": _rms(ab),
        "pod_by_size": pod_by_size(tru["size_mm"], tru["depth_mm"], hit, tested),
        "pod_curve": {"depth_min_mm": float(depth_class_mm), **pod_curve(tru["size_mm"][deep], hit[deep])},
        **({} if tested is None else {"pod_curve_tested": {"depth_min_mm": float(depth_class_mm), **pod_curve(
            tru["size_mm"][deep & tested], hit[deep & tested])}}),
        "score_sums": {"region_area_m2": float(region_area_m2), "false_alarms_n": n_fa,
                       "depth_sq_mm2": float(np.sum(dd**2)), "depth_n": int(dd.size),
                       "depth_allowance_sq": float(np.sum(dr**2)),
                       "position_sq_mm2": float(np.sum(pos_err**2)), "position_n": int(pos_err.size),
                       "asbuilt_sq_mm2": float(np.sum(ab**2)), "asbuilt_n": int(ab.size),
                       "size_mm": tru["size_mm"].tolist(), "depth_mm": tru["depth_mm"].tolist(),
                       "detected": hit.tolist(), **({} if tested is None else {"tested": tested.tolist()})},
    }
