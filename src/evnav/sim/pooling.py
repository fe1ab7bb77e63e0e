"""Statistics pooled over the runs of a campaign: does the covariance tell the truth?

- NEES (15 states): the Monte-Carlo mean over the runs at each record time against the two-sided
  interval of ``chi2(15 N) / N`` (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2);
- NIS of the fixes (accepted and gated): the sum over all runs against ``chi2(sum of dof)``, whole and
  in time bins;
- errors over the filter's 1 sigma at the end (biases, thrust scales): per axis the mean square over
  the runs against ``chi2(N) / N``;
- RMS over runs of equal length from each run's RMS;
- the inspection's scores (:func:`inspection_statistics`): detections and false alarms summed, RMS
  from the sums of squares, ``pod_by_size`` bin by bin and the POD curve fitted to the pooled hit/miss
  data (docs/inspection-scoring.md, sec. 4).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from evnav.messages import N_ERR
from evnav.sim.pod import pod_curve


def chi2_interval(dof: float, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided interval that holds a ``chi2(dof)`` sample with probability ``prob``."""
    if not (dof > 0 and 0.0 < prob < 1.0):
        raise ValueError(f"chi-square interval needs dof > 0 and 0 < prob < 1, got dof={dof!r}, prob={prob!r}")
    a = 0.5 * (1.0 - prob)
    return float(chi2.ppf(a, dof)), float(chi2.ppf(1.0 - a, dof))


def mean_interval(dof: int, n: int, prob: float = 0.95) -> tuple[float, float]:
    """Interval of the mean of ``n`` independent ``chi2(dof)`` samples: ``chi2(dof n) / n``."""
    lo, hi = chi2_interval(dof * n, prob)
    return lo / n, hi / n


def common_times(t_runs: list[np.ndarray]) -> np.ndarray:
    """The record times all runs share [s] (the shortest run's), checked to agree within 1 µs."""
    n = min(len(t) for t in t_runs)
    t = np.asarray(t_runs[0][:n], float)
    if any(not np.allclose(np.asarray(ti[:n], float), t, rtol=0.0, atol=1e-6) for ti in t_runs):
        raise ValueError("NEES series of the runs have different record times; runs must share one scenario timing")
    return t


def mc_mean(t_runs: list[np.ndarray], x_runs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(t, mean over the runs of x at each common record time)``."""
    t = common_times(t_runs)
    return t, np.mean([np.asarray(x[: len(t)], float) for x in x_runs], axis=0)


def nees_statistics(t_runs: list[np.ndarray], nees_runs: list[np.ndarray], *, settle_s: float,
                    dof: int = N_ERR, prob: float = 0.95) -> dict:
    """Monte-Carlo mean NEES over the runs at each common record time ``t >= settle_s`` [s]."""
    t, mean = mc_mean(t_runs, nees_runs)
    mean_t = mean[t >= settle_s]
    lo, hi = mean_interval(dof, len(nees_runs), prob)
    avg = float(np.mean(mean_t)) if mean_t.size else float("nan")
    return {"runs": len(nees_runs), "dof": dof, "steps": int(mean_t.size), "interval": [lo, hi],
            "time_average": avg, "time_average_inside": bool(lo <= avg <= hi),
            "fraction_inside": float(np.mean((mean_t >= lo) & (mean_t <= hi))) if mean_t.size else float("nan"),
            "min": float(np.min(mean_t)) if mean_t.size else float("nan"),
            "max": float(np.max(mean_t)) if mean_t.size else float("nan")}


def nis_statistics(nis_sums, dof_sums, prob: float = 0.95) -> dict:
    """Pooled NIS: ``sum NIS`` against ``chi2(sum dof)`` (innovations of a consistent filter are
    independent), with the two-sided p-value."""
    total, dof = float(np.sum(nis_sums)), int(np.sum(dof_sums))
    if dof == 0:
        return {"sum": total, "dof": 0, "interval": [float("nan")] * 2, "per_dof": float("nan"),
                "per_dof_interval": [float("nan")] * 2, "inside": False, "p_value": float("nan")}
    lo, hi = chi2_interval(dof, prob)
    return {"sum": total, "dof": dof, "interval": [lo, hi], "per_dof": total / dof,
            "per_dof_interval": [lo / dof, hi / dof], "inside": bool(lo <= total <= hi),
            "p_value": float(min(1.0, 2.0 * min(chi2.cdf(total, dof), chi2.sf(total, dof))))}


def nis_over_time(t, nis, dof, *, bin_s: float, t_end: float, prob: float = 0.95) -> dict:
    """Pooled NIS per dof in bins of ``bin_s`` [s]: ``t`` [s], ``nis``, ``dof`` of every tested fix of
    every run, concatenated. Each bin's sum against ``chi2(its dof)``, as per-dof values."""
    t, nis, dof = (np.asarray(a, float) for a in (t, nis, dof))
    edges = np.arange(0.0, t_end + bin_s, bin_s)
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 2)
    s = np.bincount(k, nis, minlength=len(edges) - 1)
    d = np.bincount(k, dof, minlength=len(edges) - 1)
    has = d > 0
    lo = np.full(d.shape, np.nan)
    hi = np.full(d.shape, np.nan)
    a = 0.5 * (1.0 - prob)
    lo[has], hi[has] = chi2.ppf(a, d[has]) / d[has], chi2.ppf(1.0 - a, d[has]) / d[has]
    per = np.where(has, s / np.where(has, d, 1.0), np.nan)
    return {"t": (0.5 * (edges[:-1] + edges[1:])).tolist(), "per_dof": per.tolist(), "lo": lo.tolist(),
            "hi": hi.tolist(), "dof": d.astype(int).tolist()}


def ratio_statistics(ratios, prob: float = 0.95) -> dict:
    """Errors over the filter's 1 sigma, ``(runs, axes)``: per axis the mean square over the runs
    against ``chi2(runs) / runs``, and over all axes against ``chi2(runs axes) / (runs axes)``."""
    r = np.asarray(ratios, float)
    n, m = r.shape
    lo, hi = mean_interval(1, n, prob)
    per_axis = np.mean(r**2, axis=0)
    lo_all, hi_all = mean_interval(1, n * m, prob)
    ms = float(np.mean(r**2))
    return {"runs": n, "mean_square_per_axis": per_axis.tolist(), "interval_per_axis": [lo, hi],
            "inside_per_axis": [bool(lo <= v <= hi) for v in per_axis], "mean_square": ms,
            "interval": [lo_all, hi_all], "inside": bool(lo_all <= ms <= hi_all),
            "fraction_within_1sigma": float(np.mean(np.abs(r) <= 1.0)),
            "fraction_within_2sigma": float(np.mean(np.abs(r) <= 2.0))}


def pooled_rms(values) -> float:
    """RMS over runs of equal length from each run's RMS."""
    return float(np.sqrt(np.mean(np.square(values))))


def _num(v) -> float:
    """A summary number read back from JSON (null: NaN)."""
    return float("nan") if v is None else float(v)


def inspection_statistics(inspections: list[dict]) -> dict:
    """The runs' ``inspection`` scores (:func:`evnav.sim.inspection_score.score_inspection`) pooled:
    counts summed, false alarms over the summed area, RMS from the summed squares, ``pod_by_size``
    summed per (bin, depth class), and the POD curve of the pooled hit/miss data of the curve's depth
    class."""
    sums = [x["score_sums"] for x in inspections]
    area = float(sum(_num(s["region_area_m2"]) for s in sums))
    fa = int(sum(s["false_alarms_n"] for s in sums))

    def rms(key, sq=None):
        """From the summed squares ``sq`` (default ``{key}_sq_mm2``) over ``{key}_n``; NaN when nothing was
        summed or a run's sums lack ``sq`` (written before it)."""
        n = sum(s[f"{key}_n"] for s in sums)
        sq = sq or f"{key}_sq_mm2"
        return float(np.sqrt(sum(_num(s.get(sq)) for s in sums) / n)) if n else float("nan")

    with_tested = bool(inspections) and all("tested" in s for s in sums)
    bins: dict[tuple, list[int]] = {}
    for x in inspections:
        for b in x["pod_by_size"]:
            k = (b["d_min_mm"], b["d_max_mm"], b["depth_min_mm"])
            c = bins.setdefault(k, [0, 0, 0, 0])
            c[0] += b["n"]
            c[1] += b["detected"]
            if with_tested:
                c[2] += b["n_tested"]
                c[3] += b["detected_tested"]
    dmin = _num(inspections[0]["pod_curve"]["depth_min_mm"]) if inspections else 0.0
    size = np.array([_num(v) for s in sums for v in s["size_mm"]])
    depth = np.abs(np.array([_num(v) for s in sums for v in s["depth_mm"]]))
    hit = np.array([bool(v) for s in sums for v in s["detected"]], bool)
    deep = np.where(np.isnan(depth), np.inf, depth) >= dmin
    extra = {}
    if with_tested:  # the curve where the product sought damage (inspection_score.defects_tested)
        tested = np.array([bool(v) for s in sums for v in s["tested"]], bool)
        extra["pod_curve_tested"] = {"depth_min_mm": dmin, **pod_curve(size[deep & tested], hit[deep & tested])}
    return {"runs": len(inspections), "defects_n": int(size.size), "true_positives": int(hit.sum()),
            "missed_n": int((~hit).sum()), "false_alarms_n": fa, "region_area_m2": area,
            "false_alarms_per_m2": fa / area if area > 0 else float("nan"), "depth_err_rms_mm": rms("depth"),
            "depth_err_allowance_rms": rms("depth", "depth_allowance_sq"),
            "position_err_rms_mm": rms("position"), "asbuilt_err_rms_mm": rms("asbuilt"),
            "pod_by_size": [{"d_min_mm": k[0], "d_max_mm": k[1], "depth_min_mm": k[2], "n": c[0], "detected": c[1],
                             **({"n_tested": c[2], "detected_tested": c[3]} if with_tested else {})}
                            for k, c in sorted(bins.items(), key=lambda kv: (kv[0][2], kv[0][0]))],
            "pod_curve": {"depth_min_mm": dmin, **pod_curve(size[deep], hit[deep])}, **extra}
