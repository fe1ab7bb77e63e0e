"""The inspection product with and without the strip registration and the step-edge mask, on saved flights.

``fly``: flies a scenario (default ``survey-patch``) at a seed once and saves what the product needs in a
folder: every placed point (``points.npz``), the plan's pieces (``pieces.json``) and the run's summary.
``product``: rebuilds only the product on a saved folder for each variant (``key=value,...`` of
:class:`evnav.inspection.product.InspectionParams`; ``-`` the scenario's settings) and prints the
strip steps and the world's scores (the scenario's world is rebuilt from its seed for the truth).

Usage: ``python benchmarks/strip_trade.py fly --seed 1 --out runs/strips-s1`` (1100 s: 6-15 min here),
then ``python benchmarks/strip_trade.py product runs/strips-s1 - register_strips=0,step_clear_m=0``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from evnav.config import load_config, override

SCENARIOS = Path(__file__).resolve().parents[1] / "src" / "evnav" / "scenarios"
KEYS = ("strip_step_before_rms_mm", "strip_step_rms_mm", "detections_n", "true_positives", "false_alarms_n",
        "false_alarms_per_m2", "depth_err_rms_mm", "position_err_rms_mm", "asbuilt_err_rms_mm", "coverage_pct",
        "tested_area_m2")


def _config(scenario: str, seed: int, sets: dict):
    return override(load_config(SCENARIOS / f"{scenario}.yaml"), {"seed": seed, **sets})


def fly(scenario: str, seed: int, out: Path) -> None:
    from evnav.atomic import nan_to_null
    from evnav.inspection.files import write_points_npz
    from evnav.sim.run import _fly

    out.mkdir(parents=True, exist_ok=True)
    # the points as placed: the product's own corrections are applied again by `product`
    cfg = _config(scenario, seed, {"inspection.register_strips": False, "inspection.step_clear_mm": 0.0})
    res, outcome, setup = _fly(cfg, False, None)
    ins = outcome.inspection
    write_points_npz(out / "points.npz", ins.points, ins.summary["profiles_n"], ins.summary["profiles_unplaced"])
    (out / "pieces.json").write_text(json.dumps(getattr(setup.path, "pieces", [])))
    (out / "summary.json").write_text(json.dumps(nan_to_null({"scenario": scenario, **res.summary}), indent=1))
    # the true and estimated poses at every step (the pose jitter along the normal: benchmarks/detect_physics.py)
    log = outcome.recorder.to_log()
    np.savez_compressed(out / "poses.npz", T_OT=setup.T_OT, T_BS=setup.navigator.T_BS,
                        **{f"{k}_{f}": log[k][f] for k in ("truth", "nav") for f in ("t", "p_O", "q_OB")})


def _variant(base, text: str):
    if text == "-":
        return base
    kw = {}
    for item in text.split(","):
        k, v = item.split("=")
        old = getattr(base, k)
        kw[k] = bool(int(v)) if isinstance(old, bool) else type(old)(float(v))
    return replace(base, **kw)


def saved_flight(folder: Path):
    """What the product of a folder written by ``fly`` needs: the scenario's config and world rebuilt from its
    seed, the placed points with the profile counts, the plan's strip starts and the inspection settings."""
    from evnav.inspection.factory import inspection_params, strip_starts
    from evnav.inspection.files import read_points_npz
    from evnav.sim.build import build

    saved = json.loads((folder / "summary.json").read_text())
    cfg = _config(saved.get("scenario", "survey-patch"), saved["seed"], {})
    setup = build(cfg)
    pts, n_prof, n_unpl = read_points_npz(folder / "points.npz")
    starts = strip_starts(json.loads((folder / "pieces.json").read_text()))
    return cfg, setup, pts, n_prof, n_unpl, starts, inspection_params(cfg.inspection, (setup.rig.range_min_m,
                                                                                       setup.rig.range_max_m))


def product(folder: Path, variants: list[str], show_strips: bool) -> None:
    from evnav.inspection.factory import inspection_region
    from evnav.inspection.product import build_product
    from evnav.sim.run import score

    cfg, setup, pts, n_prof, n_unpl, starts, base = saved_flight(folder)
    for text in variants:
        t0 = time.perf_counter()
        res = build_product(setup.model, _variant(base, text), inspection_region(cfg.survey.region), pts, n_prof,
                            n_unpl, starts)
        s = {**res.summary, **score(res, setup.asbuilt, setup.damage)}
        pod = {f"{b['d_min_mm']:g}-{b['d_max_mm']:g}": f"{b['detected']}/{b['n']}" for b in s["pod_by_size"]
               if b["depth_min_mm"] > 0}
        print(f"{text} ({time.perf_counter() - t0:.0f} s):", json.dumps({k: s[k] for k in KEYS if k in s}),
              "POD >= 0.5 mm deep:", pod, "a90", s["pod_curve"].get("a90_mm"), flush=True)
        if show_strips:
            for c in res.strips:
                print("   ", c)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fly")
    f.add_argument("--scenario", default="survey-patch")
    f.add_argument("--seed", type=int, default=1)
    f.add_argument("--out", type=Path, required=True)
    p = sub.add_parser("product")
    p.add_argument("folder", type=Path)
    p.add_argument("variants", nargs="*", default=["-"])
    p.add_argument("--strips", action="store_true", help="print each strip's correction")
    a = ap.parse_args()
    if a.cmd == "fly":
        fly(a.scenario, a.seed, a.out)
    else:
        product(a.folder, a.variants, a.strips)


if __name__ == "__main__":
    main()
