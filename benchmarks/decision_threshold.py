"""A decision threshold on the reported depth (MIL-HDBK-1823A's a-hat_dec), measured on a campaign's files.

World side (reads the truth). Per run folder (``runs/sNNNN`` of ``evnav campaign``: ``inspection/detections.csv``,
``inspection/damage_truth.csv``, ``summary.json``'s ``inspection.region_area_m2``) the detections with
``|depth_mm| >= t`` are kept (a NaN depth, a hole, always) and rescored with
:func:`evnav.sim.inspection_score.score_inspection`, for each threshold ``t`` [mm]. Printed per ``t``, pooled
over the runs: false alarms (n, per m^2), true positives, the POD of the defects >= 0.5 mm deep (the issue's
class) per size bin, and the hits of t = 0 lost among the defects >= 0.5 mm and < 0.5 mm deep.

With ``--ratio``, a second table for a threshold on ``|depth| / size`` instead (a crater's depth-to-diameter
ratio: the population's is drawn from a range, a shallow dip's is small), the depth kept at 0.

Usage: ``python benchmarks/decision_threshold.py /work/wt/runs20/sp10/runs/s00*`` (seconds).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from evnav.sim.inspection_score import DET_COLUMNS, SIZE_EDGES_MM, TRUTH_COLUMNS, read_csv, score_inspection

DEEP_MM = 0.5  # the depth class [mm]
THRESHOLDS_MM = (0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)


def load(run: Path) -> tuple[dict, dict, float]:
    """A run folder's detections and truth columns and its region's area [m^2]."""
    det = read_csv(run / "inspection" / "detections.csv", DET_COLUMNS)
    tru = read_csv(run / "inspection" / "damage_truth.csv", TRUTH_COLUMNS)
    area = float(json.loads((run / "summary.json").read_text())["inspection"]["region_area_m2"])
    return det, tru, area


def kept(det: dict, keep: np.ndarray) -> dict:
    return {k: v[keep] for k, v in det.items()}


def table(runs: list[tuple[dict, dict, float]], keep_fn, values, label: str) -> None:
    """Print one row per threshold value: ``keep_fn(det, value)`` the detections kept."""
    area = sum(a for _, _, a in runs)
    base = [np.asarray(score_inspection(d, t, a)["score_sums"]["detected"], bool) for d, t, a in runs]
    sizes = np.concatenate([t["size_mm"] for _, t, _ in runs])
    depth = np.abs(np.concatenate([t["depth_mm"] for _, t, _ in runs]))
    deep = np.where(np.isnan(depth), np.inf, depth) >= DEEP_MM
    edges = list(zip(SIZE_EDGES_MM[:-1], SIZE_EDGES_MM[1:]))
    bins = [(lo, hi) for lo, hi in edges if np.any(deep & (sizes >= lo) & (sizes < hi))]
    head = " | ".join(f"{lo:g}-{hi:g}" for lo, hi in bins)
    print(f"\n| {label} | false alarms n | per m^2 | hits | POD >= {DEEP_MM} mm deep: {head} "
          f"| hits lost >= {DEEP_MM} mm / < {DEEP_MM} mm deep |")
    print("|---" * (6 + len(bins)) + "|")
    hit0 = np.concatenate(base)
    for v in values:
        fa, hits = 0, []
        for d, t, a in runs:
            s = score_inspection(kept(d, keep_fn(d, v)), t, a)
            fa += s["false_alarms_n"]
            hits.append(np.asarray(s["score_sums"]["detected"], bool))
        hit = np.concatenate(hits)
        pod = " | ".join(f"{int(hit[m].sum())}/{int(m.sum())}" for m in
                         (deep & (sizes >= lo) & (sizes < hi) for lo, hi in bins))
        lost_deep, lost_shallow = int((hit0 & ~hit & deep).sum()), int((hit0 & ~hit & ~deep).sum())
        print(f"| {v:g} | {fa} | {fa / area:.2f} | {int(hit.sum())} | {pod} | {lost_deep} / {lost_shallow} |")
    print(f"\n{len(runs)} runs, {area:.2f} m^2, {hit0.size} defects ({int(deep.sum())} >= {DEEP_MM} mm deep)")


def depth_keep(det: dict, t_mm: float) -> np.ndarray:
    """Detections kept at the threshold ``t_mm`` on |depth| [mm]: a NaN depth (a hole) always."""
    dep = np.abs(det["depth_mm"])
    return np.isnan(dep) | (dep >= t_mm)


def ratio_keep(det: dict, r: float) -> np.ndarray:
    """Detections kept at the threshold ``r`` on |depth| / size [-]: a NaN depth always."""
    dep = np.abs(det["depth_mm"])
    return np.isnan(dep) | (dep >= r * det["size_mm"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--ratio", action="store_true", help="also a threshold on |depth| / size")
    a = ap.parse_args()
    runs = [load(r) for r in a.runs]
    table(runs, depth_keep, THRESHOLDS_MM, "\\|depth\\| >= t [mm]")
    if a.ratio:
        table(runs, ratio_keep, (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08), "\\|depth\\| / size >= r")


if __name__ == "__main__":
    main()
