"""Where a survey's false alarms lie, from a campaign's result folders (world side: reads the truth).

Per run folder (``runs/sNNNN`` of ``evnav campaign``: ``inspection/detections.csv``, ``damage_truth.csv``,
``points.ply``, ``strips.csv``, ``summary.json``, ``timeseries.h5``) every detection the scorer does not match
to a defect is listed with: its distance to the nearest model feature cell (a crease of any face near the
region, as the product's mask finds them) and step cell, to the region box's edge (in y_T and z_T), the
strips its points come from (within its half-size of its centre, at least 3 mm), the time of its points from
their strip's start and to its end, the navigator's true position error and 1 sigma there (``timeseries.h5``
``err``), its depth over the bins' level of detection, its size, points and bins, and the nearest defect.
Then a cause per false alarm, the first of (numbers in ``classify``): ``feature`` (within 40 mm of a feature
or step cell), ``edge`` (within 30 mm of the region box's edge), ``strip end`` (its points within 5 s of
their strip's start or end, or on a pivot), ``seam`` (points from two strips), ``other``.

With ``--relief-reach-mm`` (50, 0.7 of the height: ``--relief-frac``), how many false alarms and true positives
:mod:`evnav.inspection.relief`'s rule drops (a filter on the detections: the same as in the product).

Usage: ``python benchmarks/falarm_classify.py /work/wt/runs19/sp10/runs/s00*``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import strip_trade as st

FEATURE_MM, EDGE_MM, END_S = 40.0, 30.0, 5.0


def read_ply_points(path: Path) -> dict[str, np.ndarray]:
    """``points.ply``'s vertex fields (x, y, z, t, deviation_mm) as arrays (memory-mapped)."""
    with path.open("rb") as fh:
        head = b""
        while not head.endswith(b"end_header\n"):
            head += fh.readline()
    props = [ln.split()[1:] for ln in head.decode().splitlines() if ln.startswith("property")]
    dt = np.dtype([(n, {"double": "<f8", "float": "<f4"}[t]) for t, n in props])
    return np.memmap(path, dtype=dt, mode="r", offset=len(head))


def classify(r: dict) -> str:
    if min(r["feature_mm"], r["step_mm"]) <= FEATURE_MM:
        return "feature"
    if r["edge_mm"] <= EDGE_MM:
        return "edge"
    if r["on_pivot"] or min(r["from_start_s"], r["to_end_s"]) <= END_S:
        return "strip end"
    if r["strips_n"] >= 2:
        return "seam"
    return "other"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--relief-reach-mm", type=float, default=50.0, help="relief.py's rule on every detection")
    ap.add_argument("--relief-frac", type=float, default=0.7)
    a = ap.parse_args()
    import h5py

    from evnav.inspection.detect import CREASE_DEG, Detection, step_cells
    from evnav.inspection.factory import inspection_params, inspection_region
    from evnav.inspection.placement import PlacedPoints
    from evnav.inspection.product import context_features, region_grid
    from evnav.inspection.relief import context_cells, drop_relief_bumps
    from evnav.sim.build import build
    from evnav.sim.inspection_score import DET_COLUMNS, TRUTH_COLUMNS, match, read_csv

    cfg = st._config("survey-patch", 1, {})
    setup = build(cfg)  # the model, the region and the plan's pieces are the same for every seed
    p = inspection_params(cfg.inspection, (setup.rig.range_min_m, setup.rig.range_max_m))
    reg = inspection_region(cfg.survey.region)
    empty = PlacedPoints(**{k: np.zeros((0, 3) if k.endswith("_T") else 0) for k in PlacedPoints.__dataclass_fields__})
    g = region_grid(setup.model, p, reg, empty)
    feat_tree = cKDTree(np.vstack([g.centre_T[g.crease_deg > CREASE_DEG], context_features(setup.model, g, p)]))
    step_tree = cKDTree(g.centre_T[step_cells(g, p.step_min_m)])
    lo, hi = np.array(reg.box_min_T), np.array(reg.box_max_T)
    reach = a.relief_reach_mm * 1e-3
    ctx = context_cells(setup.model, g, reach + g.size_m)
    relief_tp = relief_fa = n_tp = 0
    pieces = setup.path.pieces
    strips = [(a_, b_) for n, a_, b_ in pieces if n.startswith("strip ")]
    starts = np.array([s for s, _ in strips])
    rows = []
    for run in a.runs:
        ins = run / "inspection"
        det = read_csv(ins / "detections.csv", DET_COLUMNS + ("n_points", "n_bins"))
        tru = read_csv(ins / "damage_truth.csv", TRUTH_COLUMNS)
        dT = np.column_stack([det[k] for k in ("x_T_m", "y_T_m", "z_T_m")])
        tT = np.column_stack([tru[k] for k in ("x_T_m", "y_T_m", "z_T_m")])
        matched = {i for i, _ in match(dT, tT, tru["size_mm"])}
        fa = [i for i in range(len(dT)) if i not in matched]
        # relief.py's rule on this run's detections (a filter after detection: the same as in the product)
        found = [Detection(*dT[i], det["size_mm"][i], det["depth_mm"][i], det["confidence"][i],
                           int(det["n_points"][i]), int(det["n_bins"][i])) for i in range(len(dT))]
        _, dropped = drop_relief_bumps(found, g, ctx, reach, a.relief_frac)
        gone = {i for i, d in enumerate(found) if d in dropped}
        relief_tp += len(gone & matched)
        relief_fa += len(gone - matched)
        n_tp += len(matched)
        summ = json.loads((run / "summary.json").read_text())
        si = summ["inspection"]
        lod_mm = 1.96 * math.sqrt(si["point_sigma_mm"] ** 2 / 3 + si["reference_sigma_mm"] ** 2)
        with h5py.File(run / "timeseries.h5") as h:
            et, pe, ps = h["err/t"][:], h["err/pos_err_O"][:], h["err/sigma_pos_O"][:]
        pts = read_ply_points(ins / "points.ply") if fa else None
        xyz = np.column_stack([pts["x"], pts["y"], pts["z"]]) if fa else None
        for i in fa:
            c = dT[i]
            rad = max(0.5e-3 * det["size_mm"][i], 0.003)
            box = np.all(np.abs(xyz - c) <= rad, axis=1)
            near = np.flatnonzero(box)
            near = near[np.linalg.norm(xyz[near] - c, axis=1) <= rad]
            t = np.asarray(pts["t"][near], float)
            k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
            lab, cnt = np.unique(k, return_counts=True)
            main = lab[np.argmax(cnt)] if len(lab) else 0
            tm = t[k == main]
            s0, s1 = strips[main]
            on_pivot = bool(np.any(tm > s1))  # the pivot after a strip goes with it
            j = np.clip(np.searchsorted(et, np.median(t) if len(t) else 0.0), 0, len(et) - 1)
            r = {"run": run.name, "det": int(i), "x_T": [round(float(x), 3) for x in c],
                 "depth_mm": round(float(det["depth_mm"][i]), 2), "size_mm": round(float(det["size_mm"][i]), 1),
                 "depth_over_lod": round(abs(float(det["depth_mm"][i])) / lod_mm, 1),
                 "n_points": int(det["n_points"][i]), "n_bins": int(det["n_bins"][i]),
                 "feature_mm": round(float(feat_tree.query(c)[0]) * 1e3, 1),
                 "step_mm": round(float(step_tree.query(c)[0]) * 1e3, 1),
                 "edge_mm": round(float(min(c[1] - lo[1], hi[1] - c[1], c[2] - lo[2], hi[2] - c[2])) * 1e3, 1),
                 "strips": {int(b): int(n) for b, n in zip(lab, cnt)}, "strips_n": int(np.sum(cnt >= 0.1 * cnt.sum())),
                 "from_start_s": round(float(tm.min() - s0), 1) if len(tm) else math.nan,
                 "to_end_s": round(float(s1 - tm.max()), 1) if len(tm) else math.nan,
                 "on_pivot": on_pivot,
                 "pos_err_mm": round(float(np.linalg.norm(pe[j])) * 1e3, 1),
                 "sigma_mm": round(float(np.linalg.norm(ps[j])) * 1e3, 1),
                 "truth_mm": round(float(np.min(np.linalg.norm(tT - c, axis=1))) * 1e3, 1)}
            r["relief_dropped"] = i in gone
            r["cause"] = classify(r)
            rows.append(r)
            print(json.dumps(r), flush=True)
    print(f"\n# relief rule ({a.relief_reach_mm:g} mm, {a.relief_frac:g}): drops {relief_fa} of {len(rows)} false "
          f"alarms and {relief_tp} of {n_tp} true positives")
    causes = {}
    for r in rows:
        causes.setdefault(r["cause"], []).append(r)
    print(f"\n# {len(rows)} false alarms by cause (first that holds)")
    for k, rs in sorted(causes.items(), key=lambda kv: -len(kv[1])):
        d = np.array([abs(r["depth_mm"]) for r in rs])
        print(f"{k}: {len(rs)}; runs {sorted({r['run'] for r in rs})}; |depth| median {np.median(d):.2f} mm; "
              f"size median {np.median([r['size_mm'] for r in rs]):.1f} mm; "
              f"depth/LoD median {np.median([r['depth_over_lod'] for r in rs]):.1f}; "
              f"points median {np.median([r['n_points'] for r in rs]):.0f}; "
              f"relief drops {sum(r['relief_dropped'] for r in rs)}")
    for name, f in (("feature/step <= 40 mm", lambda r: min(r["feature_mm"], r["step_mm"]) <= FEATURE_MM),
                    ("edge <= 30 mm", lambda r: r["edge_mm"] <= EDGE_MM),
                    ("strip end <= 5 s or pivot", lambda r: r["on_pivot"] or min(r["from_start_s"], r["to_end_s"]) <= END_S),
                    ("two strips", lambda r: r["strips_n"] >= 2),
                    ("truth within 40 mm", lambda r: r["truth_mm"] <= 40)):
        print(f"  holds (any order): {name}: {sum(bool(f(r)) for r in rows)}")


if __name__ == "__main__":
    main()
