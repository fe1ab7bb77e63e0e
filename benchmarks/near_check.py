"""How well the along-surface registration to the features (evnav.inspection.near) places each window, on a
flight saved by ``strip_trade.py fly``: per window the shift applied against the truth's along-surface error
there (the mean over the window's feature points of ``x_true - x_placed``, its tangential part), in the
directions the window corrected.

Usage: ``python benchmarks/near_check.py runs/s1 [variant]`` (world side: reads the true poses).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import strip_trade as st
from detect_diagnosis import true_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("variant", nargs="?", default="near_register=1")
    ap.add_argument("-v", action="store_true", help="list the windows not corrected too")
    a = ap.parse_args()
    from evnav.inspection.detect import near, smooth_cells, step_cells
    from evnav.inspection.factory import inspection_params, inspection_region, strip_starts
    from evnav.inspection.files import read_points_npz
    from evnav.inspection.near import register_near_features
    from evnav.inspection.product import context_features, region_grid
    from evnav.inspection.strips import strip_labels
    from evnav.inspection.surface_map import good_points, point_cells
    from evnav.sim.build import build

    saved = json.loads((a.folder / "summary.json").read_text())
    cfg = st._config(saved.get("scenario", "survey-patch"), saved["seed"], {})
    setup = build(cfg)
    pts = read_points_npz(a.folder / "points.npz")[0]
    starts = strip_starts(json.loads((a.folder / "pieces.json").read_text()))
    p = st._variant(inspection_params(cfg.inspection, (setup.rig.range_min_m, setup.rig.range_max_m)), a.variant)
    grid = region_grid(setup.model, p, inspection_region(cfg.survey.region), pts)
    idx = point_cells(grid, pts)
    good = good_points(pts, p.max_incidence_deg, p.range_m)
    smooth = smooth_cells(grid, p.feature_clear_m, features_T=context_features(setup.model, grid, p))
    smooth &= ~near(grid, step_cells(grid, p.step_min_m), p.step_clear_m)
    labels = strip_labels(pts.t, starts)
    near_pt = (idx < 0) | ~smooth[np.maximum(idx, 0)]
    out, reg, wins = register_near_features(setup.model, pts, good, labels, near_pt, window_s=p.near_window_s,
                                            max_shift_m=p.near_max_shift_m, min_edge_m=p.near_min_edge_m)
    with np.load(a.folder / "poses.npz") as z:
        poses = {k: z[k] for k in z.files}
    moved = out.pts_T - pts.pts_T
    # the as-built displacement at the model's vertices (the as-built mesh keeps them first, moved by the
    # smooth field): the registration aligns the points with the as-built features, which lie there
    nv = len(setup.model.vertices_T)
    disp = setup.asbuilt.vertices_T[:nv] - setup.model.vertices_T
    from scipy.spatial import cKDTree
    vtree = cKDTree(setup.model.vertices_T)
    print("as-built displacement at the model's vertices, RMS per axis [mm]:", np.round(np.sqrt(np.mean(disp**2, 0)) * 1e3, 2))
    errs, rows = [], []
    for w in wins:
        if w.observed == 0:
            if "-v" in __import__("sys").argv:
                print("  not corrected:", w.strip, round(w.t0_s), w.pixels_n, w.shift_mm, round(w.edge_min_mm, 1),
                      round(w.rms_mm, 2))
            continue
        sel = reg & (labels == w.strip) & (pts.t >= w.t0_s) & (pts.t < w.t0_s + p.near_window_s) & near_pt
        sel = np.flatnonzero(sel)[::20]
        if sel.size == 0:
            continue
        err = (true_points(pts.pts_T[sel], pts.t[sel], poses) - pts.pts_T[sel]).mean(axis=0)
        n0 = pts.normal_T[sel].mean(axis=0)
        n0 /= np.linalg.norm(n0)
        err = err - disp[vtree.query(pts.pts_T[sel])[1]].mean(axis=0)  # to the as-built feature, not the model's
        err_t = err - (err @ n0) * n0
        app = moved[sel].mean(axis=0)
        # compare in the applied directions only (the others keep the navigator's pose by design)
        if w.observed == 2:
            left = err_t - app
        else:
            d = app / max(np.linalg.norm(app), 1e-12)
            left = (err_t @ d - app @ d) * d
        errs.append((np.linalg.norm(left), w.placed))
        rows.append((w.strip, round(w.t0_s), w.observed, w.placed, round(w.edge_min_mm, 1), round(w.rms_mm, 2),
                     np.round(app * 1e3, 2),
                     np.round(err_t * 1e3, 2), round(float(np.linalg.norm(left)) * 1e3, 2)))
    for r in rows:
        print(*r)
    for name, pick in (("corrected", lambda q: True), ("placed", lambda q: q)):
        e = np.array([x for x, q in errs if pick(q)]) * 1e3
        if e.size:
            print(f"{name} windows {e.size} of {len(wins)}: left after the correction (the truth's error to the "
                  f"as-built features less the shift, in its directions) [mm]: median {np.median(e):.2f}, "
                  f"RMS {np.sqrt(np.mean(e**2)):.2f}, 90 % {np.percentile(e, 90):.2f}, max {e.max():.2f}")
    print(f"points placed {reg.mean():.3f}")


if __name__ == "__main__":
    main()
