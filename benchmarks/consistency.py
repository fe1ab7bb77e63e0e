"""Does the covariance tell the truth? A campaign's pooled figures and the posterior CRB along each run.

Usage:
  python benchmarks/consistency.py [SCENARIO] [--seeds 1-20] [--workers 2] [--set key=value ...] [--out DIR] [--json FILE]
e.g. ``python benchmarks/consistency.py --seeds 1-4 --set duration_s=120``.

The seeds fly as ``evnav campaign`` flies them (:func:`evnav.sim.campaign.run_campaign`, into ``--out``,
default ``campaigns/consistency-<scenario>``; complete runs there are not flown again), which pools
(campaign.json): the Monte-Carlo mean NEES against ``chi2(15 N) / N``, the NIS of the fixes against
``chi2(sum of dof)``, the position and attitude error RMS (here against the targets of 3 mm and
0.05 deg, docs/results.md, sec. 1), the bias and thrust-scale (err/σ)² at the end. This script adds,
from each run's ``timeseries.h5``:

- the posterior CRB (src/evnav/sim/crb.py) along each run next to the achieved error, per axis and
  of the norm, twice: from the fixes' point noise only (``crb_*``) and with the shape-model error as
  the filter models it (Gauss-Markov fix-error states, ``crb_shape_*``); along the pass every second
  (RMS over the runs) under ``crb.over_time``;
- whether the scenario's end-error bound is within reach (``end``): how many runs an estimator at the
  bound with the shape-model error would end within it, against how many did.
Writes everything, with the per-seed summaries, to ``--json`` (default ``consistency-<scenario>.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from evnav.config import parse_sets
from evnav.messages import IDX_P, IDX_TH
from evnav.sim.campaign import parse_seeds, run_campaign
from evnav.sim.crb import bound_from_log, compare, sigma_at
from evnav.sim.log import read_log
from evnav.sim.pooling import pooled_rms

POS_RMS_MAX_M = 3e-3  # target position error RMS (docs/results.md, sec. 1)
ATT_RMS_MAX_DEG = 0.05  # target attitude error RMS (docs/results.md, sec. 1)
DEG = 180.0 / np.pi


def extract(log, summary) -> dict:
    """What the bounds need of one run's log (read from its timeseries.h5): the NEES, pose errors and
    the sigma of both bounds (point noise only; with the shape-model error) at the record times, and
    the bounds against the achieved error."""
    err = log["err"]
    b, bs = bound_from_log(log), bound_from_log(log, shape_model=True)
    sig, sig_s = sigma_at(b, err["t"]), sigma_at(bs, err["t"])
    return {"t": err["t"], "nees": err["nees"], "pos_err_O": err["pos_err_O"], "att_err_B": err["att_err_B"],
            "crb_pos_O": sig[:, IDX_P], "crb_att_B": sig[:, IDX_TH], "crb_shape_pos_O": sig_s[:, IDX_P],
            "crb_shape_att_B": sig_s[:, IDX_TH], "crb": compare(b, log, shape=bs),
            "end_crb_shape_pos_var": bs.P_diag[-1][IDX_P], "end_err_m": summary["nav"]["pos_err_final_m"]}


def end_reach(extras: list[dict], radius_m: float, samples: int = 100_000) -> dict:
    """Whether the end-error bound is within reach: for each run, the chance that an estimator at the
    bound with the shape-model error (Gaussian, its per-axis variances at the end) ends within
    ``radius_m`` [m] (Monte Carlo, seeded), summed over the runs; next to the runs that did, and the
    end position error RMS of the bound and achieved."""
    rng = np.random.default_rng(0)
    z = rng.standard_normal((samples, 3))
    var = np.array([x["end_crb_shape_pos_var"] for x in extras])
    p = np.array([np.mean(np.linalg.norm(z * np.sqrt(v), axis=1) <= radius_m) for v in var])
    err = np.array([x["end_err_m"] for x in extras])  # the run summary's, as the campaign's bound judges it
    return {"radius_m": radius_m, "expected_within_at_bound": float(p.sum()), "p_min": float(p.min()),
            "p_max": float(p.max()), "p_all": float(np.prod(p)), "achieved_within": int(np.sum(err <= radius_m)),
            "crb_shape_end_rms_m": float(np.sqrt(np.mean(var.sum(axis=1)))),
            "err_end_rms_m": float(np.sqrt(np.mean(err**2))), "runs": len(extras)}


def over_time(extras: list[dict], every_s: float = 1.0) -> dict:
    """Per axis, every ``every_s`` [s]: the bounds' sigma (the shape-model one where the runs carry it)
    and the achieved error, each the RMS over the runs (position [m] in O, attitude [deg] in B), for
    plotting the bounds along the pass."""
    n = min(len(x["t"]) for x in extras)
    t = np.asarray(extras[0]["t"][:n], float)
    step = max(1, int(round(every_s / float(np.median(np.diff(t)))))) if n > 1 else 1
    sel = slice(step - 1, n, step)
    out = {"t": t[sel].tolist()}
    for key, scale in (("crb_pos_O", 1.0), ("crb_shape_pos_O", 1.0), ("pos_err_O", 1.0), ("crb_att_B", DEG),
                       ("crb_shape_att_B", DEG), ("att_err_B", DEG)):
        if key not in extras[0]:
            continue
        a = np.array([np.asarray(x[key][:n], float)[sel] for x in extras]) * scale
        out[key] = np.sqrt(np.mean(a**2, axis=0)).tolist()
    return out


def crb_pooled(extras: list[dict]) -> dict:
    """The bounds of every run pooled: RSS and per-axis RMS over the runs, and the achieved error over
    each bound."""
    crbs = [x["crb"] for x in extras]
    c = {"per_run": crbs, "settle_s": crbs[0]["settle_s"], "over_time": over_time(extras)}
    for key in ("crb_pos_rss_m", "crb_shape_pos_rss_m", "err_pos_rss_m", "crb_att_rss_deg", "crb_shape_att_rss_deg",
                "err_att_rss_deg"):
        c[key] = pooled_rms([r[key] for r in crbs])
    for key in ("crb_pos_rms_m", "crb_shape_pos_rms_m", "err_pos_rms_m", "filter_pos_sigma_rms_m", "crb_att_rms_deg",
                "crb_shape_att_rms_deg", "err_att_rms_deg", "filter_att_sigma_rms_deg", "crb_shape_fix_pos_sigma_rms_m",
                "crb_shape_fix_att_sigma_rms_deg"):
        c[key] = np.sqrt(np.mean(np.square([r[key] for r in crbs]), axis=0)).tolist()
    for name, unit in (("pos", "m"), ("att", "deg")):
        for pre, suf in (("crb", ""), ("crb_shape", "_shape")):
            c[f"{name}_rss_ratio{suf}"] = c[f"err_{name}_rss_{unit}"] / c[f"{pre}_{name}_rss_{unit}"]
            c[f"{name}_rms_ratio{suf}"] = (np.array(c[f"err_{name}_rms_{unit}"])
                                           / np.array(c[f"{pre}_{name}_rms_{unit}"])).tolist()
    return c


def _fmt(v, spec=".3g") -> str:
    return format(v, spec) if isinstance(v, (float, int)) else str(v)


def _runs_table(summaries, crbs) -> Table:
    table = Table(title="per seed")
    cols = ["seed", "pos RMS mm", "att RMS deg", "NEES mean", "NIS/dof", "b_g err/σ x y z", "b_a err/σ x y z",
            "CRB pos mm pt|shape", "CRB att deg pt|shape", "pos/CRB pt|shape", "att/CRB pt|shape", "RTF"]
    for c in cols:
        table.add_column(c, justify="right")
    for s, c in zip(summaries, crbs):
        v = s["nav"]
        nis = v["nis_sum"] / v["nis_dof_sum"] if v["nis_dof_sum"] else float("nan")
        table.add_row(str(s["seed"]), _fmt(v["pos_err_rms_m"] * 1e3), _fmt(v["att_err_rms_deg"]),
                      _fmt(v["nees_mean"]), _fmt(nis), " ".join(f"{r:+.2f}" for r in v["b_g_err_over_sigma_final"]),
                      " ".join(f"{r:+.2f}" for r in v["b_a_err_over_sigma_final"]),
                      f"{_fmt(c['crb_pos_rss_m'] * 1e3)} | {_fmt(c['crb_shape_pos_rss_m'] * 1e3)}",
                      f"{_fmt(c['crb_att_rss_deg'])} | {_fmt(c['crb_shape_att_rss_deg'])}",
                      f"{_fmt(c['pos_rss_ratio'])} | {_fmt(c['pos_rss_ratio_shape'])}",
                      f"{_fmt(c['att_rss_ratio'])} | {_fmt(c['att_rss_ratio_shape'])}",
                      _fmt(s["realtime_factor"], ".1f"))
    return table


def _checks_table(a: dict, prob: float) -> Table:
    table = Table(title=f"pooled over {a['nees']['runs']} runs (two-sided {prob:.0%} intervals)")
    for c in ("measure", "value", "interval / target", "pass"):
        table.add_column(c, justify="right")
    ne, ni, er, bi, cr = a["nees"], a["nis"], a["errors"], a["bias"], a["crb"]
    iv = lambda p: f"[{p[0]:.4g}, {p[1]:.4g}]"  # noqa: E731
    table.add_row("MC mean NEES, time average", _fmt(ne["time_average"], ".4g"), iv(ne["interval"]),
                  str(ne["time_average_inside"]))
    table.add_row("MC mean NEES, steps inside", f"{ne['fraction_inside']:.1%}", f"{prob:.0%} expected", "")
    table.add_row("pooled NIS / dof", _fmt(ni["per_dof"], ".4g"), iv(ni["per_dof_interval"]), str(ni["inside"]))
    table.add_row("pos RMS pooled mm (max run)", f"{er['pos_rms_pooled_m'] * 1e3:.3g} ({er['pos_rms_max_m'] * 1e3:.3g})",
                  f"target <= {POS_RMS_MAX_M * 1e3:g}", str(er["pos_rms_pooled_m"] <= POS_RMS_MAX_M))
    table.add_row("att RMS pooled deg (max run)", f"{er['att_rms_pooled_deg']:.3g} ({er['att_rms_max_deg']:.3g})",
                  f"target <= {ATT_RMS_MAX_DEG:g}", str(er["att_rms_pooled_deg"] <= ATT_RMS_MAX_DEG))
    for name in ("b_g", "b_a", "thrust_scale"):
        if name not in bi:
            continue
        b = bi[name]
        table.add_row(f"{name} (err/σ)² per axis", " ".join(f"{v:.3g}" for v in b["mean_square_per_axis"]),
                      iv(b["interval_per_axis"]), str(all(b["inside_per_axis"])))
    n_used = sum(r["n_fixes"] for r in cr["per_run"])
    table.add_row("fixes with information in the bound", str(n_used),
                  "none: no fix.info in the log" if n_used == 0 else "", "")
    for pre, suf, label in (("crb", "", "point noise only"), ("crb_shape", "_shape", "with shape-model error")):
        table.add_row(f"CRB pos RSS mm / achieved ({label})",
                      f"{cr[f'{pre}_pos_rss_m'] * 1e3:.3g} / {cr['err_pos_rss_m'] * 1e3:.3g}",
                      f"ratio {cr[f'pos_rss_ratio{suf}']:.3g}", "")
        table.add_row(f"CRB pos x y z mm ({label})", " ".join(f"{v * 1e3:.3g}" for v in cr[f"{pre}_pos_rms_m"]),
                      "achieved " + " ".join(f"{v * 1e3:.3g}" for v in cr["err_pos_rms_m"]), "")
        table.add_row(f"CRB att RSS deg / achieved ({label})",
                      f"{cr[f'{pre}_att_rss_deg']:.3g} / {cr['err_att_rss_deg']:.3g}",
                      f"ratio {cr[f'att_rss_ratio{suf}']:.3g}", "")
        table.add_row(f"CRB att x y z deg ({label})", " ".join(f"{v:.3g}" for v in cr[f"{pre}_att_rms_deg"]),
                      "achieved " + " ".join(f"{v:.3g}" for v in cr["err_att_rms_deg"]), "")
    if "end" in a:
        e = a["end"]
        table.add_row(f"runs ending within {e['radius_m'] * 1e3:g} mm: at the bound (shape) / achieved",
                      f"{e['expected_within_at_bound']:.1f} / {e['achieved_within']} of {e['runs']}",
                      f"per run {e['p_min']:.2f}-{e['p_max']:.2f}, all {e['p_all']:.2g}", "")
        table.add_row("end position error RMS mm: bound (shape) / achieved",
                      f"{e['crb_shape_end_rms_m'] * 1e3:.3g} / {e['err_end_rms_m'] * 1e3:.3g}", "", "")
    table.add_row("fix error σ in the bound, pos x y z mm", " ".join(
        f"{v * 1e3:.3g}" for v in cr["crb_shape_fix_pos_sigma_rms_m"]), "prior: nav.fix_error_pos_mm", "")
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=None, help="shipped scenario name or YAML file (default mission)")
    ap.add_argument("--seeds", default="1-20", help="e.g. 1-20 or 1,3,7")
    ap.add_argument("--set", action="append", default=[], help="override, e.g. nav.prediction=imu")
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (default: one per core)")
    ap.add_argument("--scheduler", default=None, help="an existing Dask scheduler's address instead")
    ap.add_argument("--out", type=Path, default=None, help="campaign folder (default campaigns/consistency-<scenario>)")
    ap.add_argument("--json", default=None, help="write the results here (default consistency-<scenario>.json)")
    args = ap.parse_args()
    overrides = parse_sets(args.set)
    name = Path(args.scenario).stem if args.scenario else "default"
    out = args.out or Path("campaigns") / f"consistency-{name}"
    r = run_campaign(args.scenario, parse_seeds(args.seeds), overrides, out=out, workers=args.workers,
                     scheduler=args.scheduler, run_reports=False)
    ok = [x for x in r.runs if x["summary"] is not None]
    extras = [extract(read_log(r.out_dir / x["folder"] / "timeseries.h5"), x["summary"]) for x in ok]
    a = {**r.pooled, "crb": crb_pooled(extras)}
    end_bound = r.pooled.get("bounds", {}).get("checks", {}).get("nav.pos_err_final_m", {}).get("bound")
    if end_bound is not None:
        a["end"] = end_reach(extras, float(end_bound))
    summaries = [x["summary"] for x in ok]
    console = Console(width=170)
    console.print(_runs_table(summaries, a["crb"]["per_run"]))
    console.print(_checks_table(a, a["prob"]))
    console.print(f"{len(summaries)} runs ({len(r.skipped)} complete before) in {r.wall_time_s:.0f} s wall; "
                  f"campaign in {r.out_dir}")
    path = args.json or f"consistency-{name}.json"
    with open(path, "w") as fh:
        json.dump({"overrides": overrides, **a, "summaries": summaries}, fh, indent=1)
    console.print(f"wrote {path}")


if __name__ == "__main__":
    main()
