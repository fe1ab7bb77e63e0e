"""A POD study from a campaign's run folders: the pooled POD over the region and where the product looked.

World side (reads the truth). Per run folder (``runs/sNNNN`` of ``evnav campaign``): ``inspection/detections.csv``
(the detections with ``|depth_mm| >= --decision-mm`` kept, a NaN depth always: the onboard decision threshold
applied after the fact, the same filter as ``inspection.report_depth_min_mm``), ``inspection/damage_truth.csv``,
and ``summary.json``'s ``inspection.region_area_m2`` and ``score_sums.tested`` (per defect: its centre in a cell
the product tested, in the truth file's order). Each run rescored with
:func:`evnav.sim.inspection_score.score_inspection`, pooled with :func:`evnav.sim.pooling.inspection_statistics`.

Printed: defects, hits, false alarms (n, per m^2), the deep class's POD per size bin over the region and over
the tested cells, and both hit/miss curves (a50, a90, a90/95: docs/inspection-scoring.md sec. 3). Pooled runs
must draw their own defects (``--set damage.populations.0.seed=run``, docs/damage.md sec. 1) for the bounds to
mean what they say; ``--check-independent`` refuses runs whose defects have the same sizes.

Usage: ``python benchmarks/pod_study.py DIR/runs/s00* [--decision-mm 0.3]`` (seconds).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from decision_threshold import depth_keep, kept, load
from evnav.sim.inspection_score import TRUTH_COLUMNS, read_csv, score_inspection
from evnav.sim.pooling import inspection_statistics


def rescore(run: Path, decision_mm: float) -> dict:
    """One run's scores with the decision threshold ``decision_mm`` [mm] and its tested flags."""
    det, tru, area = load(run)
    tested = json.loads((run / "summary.json").read_text())["inspection"]["score_sums"].get("tested")
    if tested is None:
        raise SystemExit(f"{run}: summary.json has no tested flags (flown before they were scored)")
    return score_inspection(kept(det, depth_keep(det, decision_mm)), tru, area, tested=tested)


def _curve(c: dict) -> str:
    f = (lambda k: "-" if c.get(k) is None else f"{c[k]:.1f}")  # noqa: E731
    return f"n {c['n']}, hits {c['hits']}: a50 {f('a50_mm')} mm, a90 {f('a90_mm')} mm, a90/95 {f('a90_95_mm')} mm"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--decision-mm", type=float, default=0.3, help="keep detections at least this deep or high [mm]")
    ap.add_argument("--check-independent", action="store_true",
                    help="refuse runs whose defects have the same sizes (one population; the as-built field moves them)")
    a = ap.parse_args()
    if a.check_independent:
        seen = {}
        for r in a.runs:
            sizes = read_csv(r / "inspection" / "damage_truth.csv", TRUTH_COLUMNS)["size_mm"]
            key = tuple(np.round(np.sort(sizes), 6))
            if key in seen:
                raise SystemExit(f"{r}: the same defects as {seen[key]} (a population with a fixed seed)")
            seen[key] = r
    p = inspection_statistics([rescore(r, a.decision_mm) for r in a.runs])
    print(f"{p['runs']} runs, {p['region_area_m2']:.2f} m^2, decision threshold {a.decision_mm:g} mm: "
          f"{p['defects_n']} defects, {p['true_positives']} hits, {p['false_alarms_n']} false alarms "
          f"({p['false_alarms_per_m2']:.2f} per m^2); depth error RMS {p['depth_err_rms_mm']:.2f} mm, position error "
          f"RMS {p['position_err_rms_mm']:.1f} mm")
    dmin = p["pod_curve"]["depth_min_mm"]
    print(f"\n| size [mm], >= {dmin:g} mm deep | found / defects | tested | found where tested |\n|---|---|---|---|")
    for b in p["pod_by_size"]:
        if b["depth_min_mm"] == dmin:
            print(f"| {b['d_min_mm']:g}-{b['d_max_mm']:g} | {b['detected']}/{b['n']} | {b['n_tested']}/{b['n']} "
                  f"| {b['detected_tested']}/{b['n_tested']} |")
    print(f"\nPOD curve over the region: {_curve(p['pod_curve'])}")
    print(f"POD curve where tested:    {_curve(p['pod_curve_tested'])}")


if __name__ == "__main__":
    main()
