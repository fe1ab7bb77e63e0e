"""A campaign's results: ``campaign.csv`` (one row per run) and ``campaign.json`` (pooled figures).

The pooling (:mod:`evnav.sim.pooling`) after the summaries' settling time:

- position and attitude error RMS per run and pooled;
- the Monte-Carlo mean NEES against ``chi2(15 N) / N``; the pooled NIS against ``chi2(sum of dof)``;
- gyro, accelerometer bias and thrust-scale errors at the end over the filter's 1 sigma,
  (err/σ)² per axis against ``chi2(N) / N``;
- the scenario's bounds (:mod:`evnav.sim.verdict`), how many runs meet each and all, the runs
  that diverged.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from evnav.sim.campaign_folder import flatten
from evnav.sim.pooling import inspection_statistics, nees_statistics, nis_statistics, pooled_rms, ratio_statistics

SETTLE_S = 30.0  # as summary.py: errors after min(30 s, half the run)
FIRST = ("seed", "status", "bounds", "violations", "folder")


def settle_s(duration_s: float) -> float:
    return min(SETTLE_S, 0.5 * duration_s)


def verdict_of(run: dict) -> str:
    """``pass``/``fail`` against the bounds; empty for a run that raised."""
    if run["status"] != "ok":
        return ""
    return "fail" if run["violations"] else "pass"


# per-defect lists of the inspection scores (sim/inspection_score.py): campaign.json pools them, a
# column per defect would not fit a table
CSV_SKIP = ("inspection.missed.", "inspection.pod_by_size.", "inspection.score_sums.", "inspection.pod_curve.cov.",
            "inspection.pod_curve_tested.cov.")


def csv_text(runs: list[dict]) -> str:
    """One row per run: seed, status (``ok``/``failed``), bounds (``pass``/``fail``), the violated
    bounds, the run folder, then every scalar of its summary by dotted path (lists by index), but the
    per-defect lists of ``CSV_SKIP``."""
    flat = [{k: v for k, v in flatten(r["summary"]).items() if not k.startswith(CSV_SKIP)} if r["summary"] else {}
            for r in runs]
    keys: list[str] = []
    for f in flat:
        keys += [k for k in f if k not in keys and k not in FIRST]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(FIRST) + keys)
    for r, f in zip(runs, flat):
        w.writerow([r["seed"], r["status"], verdict_of(r), "; ".join(r["violations"]), r["folder"]]
                   + [_cell(f.get(k)) for k in keys])
    return buf.getvalue()


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    return str(v)


def pooled(runs: list[dict], traces: dict[int, dict], limits: dict, prob: float = 0.95) -> dict:
    """The pooled figures of the runs that flew (``runs`` as in :func:`csv_text`)."""
    ok = [r for r in runs if r["summary"] is not None]
    out: dict = {"runs": len(runs), "flown": len(ok), "failed": [r["seed"] for r in runs if r["status"] != "ok"],
                 "prob": prob}
    out["bounds"] = _bounds(ok, limits)
    out["divergences"] = [{"seed": r["seed"], "folder": r["folder"], "violations": r["violations"]}
                          for r in ok if r["diverged"]]
    if not ok:
        return out
    s = [r["summary"] for r in ok]
    navs = [x["nav"] for x in s]
    settle = settle_s(min(x["duration_s"] for x in s))
    out["settle_s"] = settle
    pos, att = [v["pos_err_rms_m"] for v in navs], [v["att_err_rms_deg"] for v in navs]
    out["errors"] = {"pos_rms_m": pos, "att_rms_deg": att, "pos_rms_pooled_m": pooled_rms(pos),
                     "att_rms_pooled_deg": pooled_rms(att), "pos_rms_max_m": float(np.max(pos)),
                     "att_rms_max_deg": float(np.max(att)),
                     "pos_final_m": [v["pos_err_final_m"] for v in navs]}
    tr = [traces[r["seed"]] for r in ok]
    out["nees"] = nees_statistics([x["t"] for x in tr], [x["nees"] for x in tr], settle_s=settle, prob=prob)
    out["nis"] = nis_statistics([v["nis_sum"] for v in navs], [v["nis_dof_sum"] for v in navs], prob)
    bias = {"b_g": ratio_statistics([v["b_g_err_over_sigma_final"] for v in navs], prob),
            "b_a": ratio_statistics([v["b_a_err_over_sigma_final"] for v in navs], prob)}
    scale = [np.asarray(v["thrust_scale_err_final"]) / np.asarray(v["thrust_scale_sigma_final"])
             for v in navs if "thrust_scale_err_final" in v]
    if scale and len(scale) == len(navs):
        bias["thrust_scale"] = ratio_statistics(scale, prob)
    out["bias"] = bias
    insp = [x.get("inspection", {}) for x in s]
    if all("score_sums" in x for x in insp):  # scored against the damage truth (sim/inspection_score.py)
        out["inspection"] = inspection_statistics(insp)
    return _finite(out)


def _bounds(ok: list[dict], limits: dict) -> dict:
    per = {}
    for name, (kind, lim) in limits.items():
        sec, key = name.split(".")
        v = [r["summary"][sec][key] for r in ok if key in r["summary"].get(sec, {})]
        if v:
            per[name] = {"bound": lim, "kind": kind, "runs": len(v),
                         "runs_meeting": sum(1 for x in v if (x <= lim if kind == "max" else x >= lim))}
    return {"checks": per, "runs_judged": len(ok), "runs_meeting": sum(1 for r in ok if not r["violations"])}


def _finite(x):
    """NaN and infinities as None: campaign.json is strict JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
