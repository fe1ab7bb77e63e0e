"""The feature mask's budget on a survey region: what it costs the POD, and what the pose error needs of it.

World side (reads the truth). The product tests no cell within ``feature_clear_mm`` of a model feature or
``step_clear_mm`` of a model step (docs/inspection.md sec. 5 step 4), because the navigator's pose moves the
points along the surface and a feature moved onto the skin beside it reads as damage. So, for a mask of half
width ``w`` (both masks at ``w``, and the shipped 20 / 10 mm):

- **tested share**: the region's area outside the mask (the model and the region only: no flight);
- **POD ceiling**: the share of drawn defects (``--draws`` populations of the scenario's first population,
  each with its own seed, placed as a run places them: on one smooth surface, apart from one another) of
  the class ``>= --depth-min-mm`` deep and ``--size-mm`` wide whose centre lies in a tested cell: the most a
  detector that finds every tested defect and nothing else can reach;
- **moved beyond**: with a saved flight (``strip_trade.py fly``: ``points.npz``, ``poses.npz``), the share of
  placed points whose placement error along the surface (navigator's pose against the truth, the point moved
  as :func:`detect_diagnosis.true_points` moves it, projected on the model's tangent plane there) exceeds ``w``:
  where a feature is read beside itself, outside the mask.

Usage: ``python benchmarks/mask_budget.py [--scenario survey-patch] [--draws 100] [--flight DIR ...]``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import strip_trade as st

WIDTHS_MM = (0.0, 2.5, 5.0, 7.5, 10.0, 15.0, 20.0, 30.0, 40.0)


def masks(model, grid, params, w_feature_m: float, w_step_m: float, step_reach_m: float | None = None) -> np.ndarray:
    """The cells the product leaves untested for masks of ``w_feature_m`` and ``w_step_m`` [m] (sec. 5 step 4);
    ``step_reach_m`` how far a step cell reaches (:func:`evnav.inspection.detect.step_cells`; None: two cells)."""
    from evnav.inspection.detect import near, smooth_cells, step_cells
    from evnav.inspection.product import context_features

    feats = context_features(model, grid, replace(params, feature_clear_m=max(w_feature_m, 0.04)))
    smooth = smooth_cells(grid, w_feature_m, features_T=feats)
    smooth &= ~near(grid, step_cells(grid, params.step_min_m, step_reach_m), w_step_m)
    return ~smooth


def drawn_defects(model, pcfg, draws: int) -> list:
    """``draws`` populations of ``pcfg`` (a :class:`evnav.config.PopulationConfig`), seeds 1..draws, placed."""
    from evnav.sim.damage import population_draw, population_from_config, population_place

    out = []
    for s in range(1, draws + 1):
        region, D, depth = population_draw(model, population_from_config(pcfg, s, "draw"))
        out += population_place(region, D, depth, [])
    return out


def along_surface_error(folder: Path, n_sample: int = 400_000) -> np.ndarray:
    """Per sampled placed point of a saved flight, its placement error along the model's tangent plane [m]."""
    import detect_diagnosis as dd
    from evnav.inspection.files import read_points_npz

    pts = read_points_npz(folder / "points.npz")[0]
    poses = dict(np.load(folder / "poses.npz"))
    sel = np.random.default_rng(0).choice(pts.n, size=min(n_sample, pts.n), replace=False)
    sel.sort()
    x_true = dd.true_points(pts.pts_T[sel], pts.t[sel], poses)
    e = x_true - pts.pts_T[sel]
    n = pts.normal_T[sel]
    return np.linalg.norm(e - np.einsum("ij,ij->i", e, n)[:, None] * n, axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="survey-patch")
    ap.add_argument("--draws", type=int, default=100)
    ap.add_argument("--depth-min-mm", type=float, default=0.5)
    ap.add_argument("--size-mm", type=float, nargs=2, default=(3.0, 5.0))
    ap.add_argument("--flight", type=Path, nargs="*", default=[])
    ap.add_argument("--step-reach-mm", type=float, default=None, help="a step cell's reach (default two cells)")
    a = ap.parse_args()

    from evnav.inspection.factory import inspection_params, inspection_region
    from evnav.inspection.placement import PlacedPoints
    from evnav.inspection.product import region_grid
    from evnav.sensors.laser import LaserRig
    from evnav.sim.build import target_model

    cfg = st._config(a.scenario, 1, {})
    model, _ = target_model(cfg)
    rig = LaserRig.paper()
    params = inspection_params(cfg.inspection, (rig.range_min_m, rig.range_max_m))
    empty = PlacedPoints(*(np.zeros((0, 3)),) * 3, *(np.zeros(0),) * 5)
    grid = region_grid(model, params, inspection_region(cfg.survey.region), empty)
    area = grid.area_m2.sum()

    defects = drawn_defects(model, cfg.damage.populations[0], a.draws)
    lo, hi = a.size_mm
    cls = [d for d in defects if lo * 1e-3 <= d.size_m < hi * 1e-3 and abs(d.depth_m) >= a.depth_min_mm * 1e-3]
    c = np.array([d.centre_T for d in cls]).reshape(-1, 3)
    dist, cell = cKDTree(grid.centre_T).query(c, distance_upper_bound=grid.size_m)
    inside = np.isfinite(dist)
    print(f"{a.scenario}: region {area:.3f} m2 in {grid.n} cells; {len(defects)} defects drawn in {a.draws} "
          f"populations, {len(cls)} of {lo:g}-{hi:g} mm and >= {a.depth_min_mm:g} mm deep ({inside.sum()} in the grid)")
    reach = None if a.step_reach_mm is None else a.step_reach_mm * 1e-3
    marked = masks(model, grid, params, 0.0, 0.0, reach)  # the feature and step cells themselves
    d_feat = cKDTree(grid.centre_T[marked]).query(c)[0]
    q = (0.05, 0.1, 0.2, 0.3, 0.5)
    print("the class's centres from the nearest feature or step cell's centre [mm], quantiles "
          + ", ".join(f"{100 * k:g} %: {1e3 * v:.1f}" for k, v in zip(q, np.quantile(d_feat, q))))
    errs = [along_surface_error(f) for f in a.flight]
    for f, e in zip(a.flight, errs):
        print(f"{f}: placement error along the surface, {e.size} points: RMS {1e3 * np.sqrt(np.mean(e**2)):.1f} mm, "
              f"median {1e3 * np.median(e):.1f}, 95 % {1e3 * np.quantile(e, 0.95):.1f}, "
              f"99.7 % {1e3 * np.quantile(e, 0.997):.1f} mm")
    head = "| mask w (feature / step) [mm] | tested share of the region | POD ceiling |"
    head += "".join(f" points moved beyond w, {f.name} |" for f in a.flight)
    print(head)
    print("|" + "---|" * (3 + len(a.flight)))
    rows = [(w, w) for w in WIDTHS_MM] + [(params.feature_clear_m * 1e3, params.step_clear_m * 1e3)]
    for wf, ws in rows:
        untested = masks(model, grid, params, wf * 1e-3, ws * 1e-3, reach)
        tested_share = grid.area_m2[~untested].sum() / area
        ok = np.zeros(len(c), bool)
        ok[inside] = ~untested[cell[inside]]
        line = f"| {wf:g} / {ws:g} | {100 * tested_share:.1f} % | {ok.mean():.3f} ({ok.sum()}/{len(c)}) |"
        line += "".join(f" {100 * np.mean(e > max(wf, ws) * 1e-3):.1f} % |" for e in errs)
        print(line, flush=True)


if __name__ == "__main__":
    main()
