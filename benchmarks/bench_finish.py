"""The inspection product's finish on a saved flight: its time, and whether two builds of it are the same.

``run``: rebuilds the product (:func:`evnav.inspection.product.build_product`, the scenario's settings, as
``evnav simulate`` calls it) on a folder of ``strip_trade.py fly`` (``points.npz``, ``pieces.json``,
``summary.json``) ``--repeats`` times in one process, prints the wall and CPU time of each and their medians,
and with ``--out`` saves what the product gave (summary, detections, strips, gaps, the map's and the as-built
cell arrays, the corrected points' deviations and closest points) to compare. ``compare``: two such files,
every summary key equal (or the relative difference), the detections, strips and gaps identical, the arrays
bit for bit (or their largest difference).

Usage (the same flight with two checkouts' code):
``PYTHONPATH=/work/main/src python benchmarks/bench_finish.py run /work/wt/flights/s1 --repeats 3 --out a.pkl``,
``PYTHONPATH=src python benchmarks/bench_finish.py run /work/wt/flights/s1 --repeats 3 --out b.pkl``, then
``python benchmarks/bench_finish.py compare a.pkl b.pkl``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pickle
import sys
import time
from pathlib import Path

import numpy as np

ARRAYS = ("asbuilt", "mean_dev", "std_dev", "count", "covered", "tested", "dev", "cp")


def run(folder: Path, repeats: int, out: Path | None) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from evnav.inspection.factory import inspection_region
    from evnav.inspection.product import build_product
    from strip_trade import saved_flight

    cfg, setup, pts, n_prof, n_unpl, starts, p = saved_flight(folder)
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = build_product(setup.model, p, inspection_region(cfg.survey.region), pts, n_prof, n_unpl, starts)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        print(f"wall {wall[-1]:.2f} s, cpu {cpu[-1]:.2f} s", flush=True)
    print(f"median of {repeats}: wall {np.median(wall):.2f} s, cpu {np.median(cpu):.2f} s, "
          f"{1e3 * np.median(wall) / n_prof:.3f} ms a profile ({n_prof} profiles, {pts.n} points)")
    if out is not None:
        m = res.map
        arrays = dict(asbuilt=res.asbuilt_m, mean_dev=m.mean_dev, std_dev=m.std_dev, count=m.count, covered=m.covered,
                      tested=res.tested, dev=res.points.dev, cp=res.points.cp_T)
        with Path(out).open("wb") as fh:
            pickle.dump({"summary": res.summary, "detections": res.detections, "strips": res.strips,
                         "gaps": [(g.centre_T, g.area_m2, g.cells) for g in res.gaps], "wall": wall, **arrays}, fh)


def _same(x, y) -> bool:
    return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))


def compare(fa: Path, fb: Path) -> bool:
    a, b = (pickle.loads(Path(f).read_bytes()) for f in (fa, fb))
    ok = set(a["summary"]) == set(b["summary"])
    for k, x in a["summary"].items():
        y = b["summary"].get(k)
        if not _same(x, y):
            ok = False
            rel = abs(x - y) / max(abs(x), 1e-300) if isinstance(x, float) and isinstance(y, float) else float("nan")
            print(f"summary {k}: {x!r} vs {y!r} (relative {rel:.2e})")
    same = {"detections": a["detections"] == b["detections"],
            "strips": len(a["strips"]) == len(b["strips"]) and all(  # NaN steps (the first strip) count as equal
                all(_same(u, v) for u, v in zip(dataclasses.astuple(c), dataclasses.astuple(d)))
                for c, d in zip(a["strips"], b["strips"])),
            "gaps": len(a["gaps"]) == len(b["gaps"]) and all(
                np.array_equal(g[0], h[0]) and g[1] == h[1] and np.array_equal(g[2], h[2]) for g, h in zip(a["gaps"], b["gaps"]))}
    for k in ARRAYS:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        same[k] = x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
        if not same[k] and x.shape == y.shape and x.dtype.kind == "f":
            f = np.isfinite(x) & np.isfinite(y)
            print(f"{k}: largest difference {np.max(np.abs(x[f] - y[f])):.3g}, NaN where the same: "
                  f"{np.array_equal(np.isnan(x), np.isnan(y))}")
    print(f"summary ({len(a['summary'])} keys) equal: {ok}; " + ", ".join(f"{k} {'identical' if v else 'DIFFER'}"
                                                                      for k, v in same.items()))
    print(f"{len(a['detections'])} detections; walls {[round(w, 2) for w in a['wall']]} vs {[round(w, 2) for w in b['wall']]} s")
    return ok and all(same.values())


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("folder", type=Path)
    r.add_argument("--repeats", type=int, default=1)
    r.add_argument("--out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args()
    if args.cmd == "run":
        run(args.folder, args.repeats, args.out)
    else:
        sys.exit(0 if compare(args.a, args.b) else 1)
