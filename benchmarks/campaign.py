"""Seeded Monte Carlo of a scenario: the summary of every seed and their aggregate, as a table and JSON.

Usage:
  python benchmarks/campaign.py [SCENARIO] --seeds 1-5 [--set key=value ...] [--jobs N] [--json FILE]
e.g. ``python benchmarks/campaign.py default --seeds 1-5 --set nav.prediction=imu``.
Each run is the same ``run()`` the command line calls (no files written); ``--jobs`` runs that many
seeds at once in separate processes (the machine's cores are shared: 2 at most). benchmarks/consistency.py
reuses :func:`run_seeds` and the command-line options.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from functools import partial

import numpy as np
import yaml
from rich.console import Console
from rich.table import Table

from evnav.sim.run import resolve_scenario, run

COLUMNS = [
    ("pos RMS mm", lambda s: s["nav"]["pos_err_rms_m"] * 1e3),
    ("pos max mm", lambda s: s["nav"]["pos_err_max_m"] * 1e3),
    ("att RMS deg", lambda s: s["nav"]["att_err_rms_deg"]),
    ("att max deg", lambda s: s["nav"]["att_err_max_deg"]),
    ("vel RMS mm/s", lambda s: s["nav"]["vel_err_rms_mps"] * 1e3),
    ("NEES mean", lambda s: s["nav"]["nees_mean"]),
    ("fixes acc/rej", lambda s: f"{s['nav']['fixes_accepted']}/{s['nav']['fixes_rejected']}"),
    ("standoff min-max m", lambda s: f"{s['control']['standoff_min_m']:.3f}-{s['control']['standoff_max_m']:.3f}"),
    ("speed max cm/s", lambda s: s["control"]["speed_max_mps"] * 100),
    ("RTF", lambda s: s["realtime_factor"]),
]


def parse_seeds(text: str) -> list[int]:
    """``"1-5,8"`` -> ``[1, 2, 3, 4, 5, 8]``."""
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def parse_overrides(items: list[str]) -> dict:
    """``["nav.prediction=imu"]`` -> ``{"nav.prediction": "imu"}`` (values read as YAML)."""
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = yaml.safe_load(value)
    return out


def add_arguments(ap: argparse.ArgumentParser, seeds: str) -> None:
    """The options every campaign script takes: scenario, seeds, overrides, parallel jobs, JSON output."""
    ap.add_argument("scenario", nargs="?", default=None, help="shipped scenario name or YAML file (default mission)")
    ap.add_argument("--seeds", default=seeds, help="e.g. 1-5 or 1,3,7")
    ap.add_argument("--set", action="append", default=[], help="override, e.g. nav.prediction=imu")
    ap.add_argument("--jobs", type=int, default=1, help="seeds run at once in separate processes")
    ap.add_argument("--json", default=None, help="write the results here")


def run_seed(scenario: str | None, overrides: dict, seed: int, extract=None) -> tuple[dict, object]:
    """One seed: ``(summary, extract(log, summary))`` (``None`` without ``extract``)."""
    cfg = resolve_scenario(scenario, {**overrides, "seed": seed})
    r = run(cfg, write=False)
    return r.summary, (extract(r.log, r.summary) if extract is not None else None)


def run_seeds(scenario: str | None, overrides: dict, seeds: list[int], *, jobs: int = 1,
              extract=None) -> list[tuple[dict, object]]:
    """:func:`run_seed` for every seed, in order; ``jobs`` > 1 runs them in that many processes
    (``extract`` must then be a module-level function, so that it pickles)."""
    one = partial(run_seed, scenario, overrides, extract=extract)
    if jobs <= 1 or len(seeds) <= 1:
        return [one(s) for s in seeds]
    with ProcessPoolExecutor(max_workers=min(jobs, len(seeds))) as ex:
        return list(ex.map(one, seeds))


def summary_table(summaries: list[dict], title: str) -> Table:
    table = Table(title=title)
    table.add_column("seed")
    for name, _ in COLUMNS:
        table.add_column(name, justify="right")
    for s in summaries:
        table.add_row(str(s["seed"]), *(f"{f(s):.3f}" if isinstance(f(s), float) else f(s) for _, f in COLUMNS))
    numeric = [(n, f) for n, f in COLUMNS if isinstance(f(summaries[0]), float)]
    table.add_row("mean", *(f"{np.mean([f(s) for s in summaries]):.3f}" if (n, f) in numeric else "" for n, f in COLUMNS))
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, seeds="1-5")
    args = ap.parse_args()
    overrides = parse_overrides(args.set)
    summaries = [s for s, _ in run_seeds(args.scenario, overrides, parse_seeds(args.seeds), jobs=args.jobs)]
    Console().print(summary_table(summaries, f"campaign {args.scenario or 'default'} {overrides or ''}"))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(summaries, fh, indent=1)


if __name__ == "__main__":
    main()
