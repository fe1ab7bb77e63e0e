"""Where a survey's navigation error lies, from a flown run's logs alone (docs/results.md sec. 15.9).

For each run folder (``timeseries.h5``, ``inspection/strips.csv``): every pose axis's stretches beyond
3σ longer than 5 s with the strip they start on, and per strip (the approach first) the mean error and
mean σ of roll, pitch, yaw (B) and the normal x_O, and the mean error along the direction in which each
accepted fix measures the roll (its information's eigenvector of the largest roll share, in
``[dp, L dθ]`` with L = 0.5 m: on the cylinder it is the roll less the cross-track shift over 2.7 m).

    python benchmarks/survey_nav_diagnosis.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import h5py
import numpy as np

L_ROT = 0.5  # [m] rotation -> length of the fix information (updates.INFO_ROT_SCALE_M)


def stretches(t: np.ndarray, bad: np.ndarray) -> list[tuple[float, float]]:
    """``(t_start, t_end)`` [s] of each run of True in ``bad``."""
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0]))
    return [(t[a], t[b - 1]) for a, b in zip(edges[::2], edges[1::2])]


def roll_direction_error(f: h5py.File) -> tuple[np.ndarray, np.ndarray]:
    """``(t, e)``: per accepted fix its time [s] and the true error along its roll direction [m]."""
    ft, info, acc = f["fix/t"][:], f["fix/info"][:], f["fix/accepted"][:]
    et, ep, ea = f["err/t"][:], f["err/pos_err_O"][:], f["err/att_err_B"][:]
    d = np.array([1.0, 1.0, 1.0, L_ROT, L_ROT, L_ROT])
    ts, es = [], []
    for i in np.flatnonzero(acc):
        if not np.isfinite(info[i]).all():
            continue
        lam, V = np.linalg.eigh(info[i] / np.outer(d, d))
        strong = np.flatnonzero(lam > 1e4)
        if strong.size == 0:
            continue
        v = V[:, strong[np.argmax(np.abs(V[3, strong]))]]
        if abs(v[3]) < 0.8:
            continue
        j = min(np.searchsorted(et, ft[i]), et.size - 1)
        ts.append(ft[i])
        es.append(np.sign(v[3]) * v @ np.r_[ep[j], L_ROT * ea[j]])
    return np.array(ts), np.array(es)


def main(dirs: list[str]) -> None:
    for run in map(Path, dirs):
        with h5py.File(run / "timeseries.h5", "r") as f:
            t = f["err/t"][:]
            ea, sa = np.degrees(f["err/att_err_B"][:]), np.degrees(f["err/sigma_att_B"][:])
            ep, sp = f["err/pos_err_O"][:] * 1e3, f["err/sigma_pos_O"][:] * 1e3
            tr, er = roll_direction_error(f)
        with open(run / "inspection" / "strips.csv", newline="") as fh:
            starts = np.array([float(r["start_s"]) for r in csv.DictReader(fh)])
        print(f"=== {run}")
        for name, e, s, unit in (("pos", ep, sp, "mm"), ("att", ea, sa, "deg")):
            for k in range(3):
                for a, b in stretches(t, np.abs(e[:, k]) > 3.0 * s[:, k]):
                    if b - a < 5.0:
                        continue
                    m = (t >= a) & (t <= b)
                    i = np.argmax(np.abs(e[m, k]) / s[m, k])
                    print(f"  {name}{k} beyond 3σ t = {a:.1f}-{b:.1f} s ({b - a:.1f} s), worst {e[m, k][i]:+.3f} {unit} "
                          f"at σ {s[m, k][i]:.3f}, from strip {np.searchsorted(starts, a) - 1}")
        edges = np.r_[0.0, starts, np.inf]
        rows = {"roll [deg]": (ea[:, 0], sa[:, 0]), "pitch [deg]": (ea[:, 1], sa[:, 1]),
                "yaw [deg]": (ea[:, 2], sa[:, 2]), "x_O [mm]": (ep[:, 0], sp[:, 0])}
        print("  per strip (approach first), mean error / mean σ:")
        for name, (e, s) in rows.items():
            cells = [f"{e[m].mean():+.2f}/{s[m].mean():.2f}" for a, b in zip(edges[:-1], edges[1:])
                     if (m := (t >= a) & (t < b)).sum() > 10]
            print(f"    {name:12s}", " ".join(cells))
        cells = [f"{1e3 * er[m].mean():+.1f}" for a, b in zip(edges[:-1], edges[1:]) if (m := (tr >= a) & (tr < b)).sum() > 5]
        print(f"    {'roll dir [mm]':12s}", " ".join(cells))


if __name__ == "__main__":
    main(sys.argv[1:])
