"""The inspection product's folder: the onboard files (:mod:`evnav.inspection.files`) and two maps a
person reads at a glance, ``coverage.png`` and ``deviation.png``.

The maps are the region's cells in 2-D: unrolled (along the axis, around the circumference) where the
region's normals turn about one axis by more than ~15° (a cylinder), otherwise an orthographic view
along the mean normal. A map direction within 10° of an axis of T is named and counted as that axis
(``z_T [m]``: the cells' T coordinate; around a cylinder: the arc, counted from the T coordinate of the
region's centre along the axis the arc runs along there), any other as its direction in T from the
region's centre. A long strip is cut into rows. Detections
are circled (black), the defects the scorer (:mod:`evnav.sim.inspection_score`) counts as missed are
crossed (red) where they lie on the map, and gaps are numbered with their area (``G1 373 cm²``, as the
report's gap table lists them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evnav.inspection.files import write_coverage_ply, write_detections, write_gaps, write_points_ply, write_strips

_NAMED_COS = np.cos(np.radians(10.0))  # a map direction this close to a T axis is named after it


@dataclass(frozen=True)
class MapAxes:
    """The cells' map coordinates ``uv`` ``(M, 2)`` [m], the kind of map (``unrolled`` or ``view``) and
    the two axis labels (with units)."""

    uv: np.ndarray
    kind: str
    labels: tuple[str, str]


def _named(d: np.ndarray) -> tuple[int | None, float]:
    """``(k, sign)`` when the unit direction ``d`` lies within 10° of the T axis ``k`` (``sign`` the
    way it points along it), else ``(None, 1.0)``."""
    k = int(np.argmax(np.abs(d)))
    if abs(d[k]) >= _NAMED_COS:
        return k, float(np.sign(d[k]))
    return None, 1.0


def _coordinate(centre_T: np.ndarray, P: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, str]:
    """A map coordinate [m] of the cells and its label: along a named T axis the cells' T coordinate
    itself, along another unit direction ``d`` the offsets ``P`` from the region's centre."""
    k, _ = _named(d)
    if k is not None:
        return centre_T[:, k].copy(), f"{'xyz'[k]}_T [m]"
    return P @ d, f"along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f})_T from the centre [m]"


def _axis_fit(p: np.ndarray, n: np.ndarray) -> tuple[float, float, float]:
    """Centre ``(cx, cy)`` and radius [m] of a cylinder's section from points ``p`` ``(M, 2)`` [m] and
    their outward normals ``n`` ``(M, 2)`` (the cells facing the region's way): least squares of
    ``p = c + R n`` (linear in c and R), once more without the cells off by more than three times the
    median residual (handrails, feet)."""
    keep = np.ones(len(p), bool)
    for _ in range(2):
        k = np.flatnonzero(keep)
        A = np.zeros((2 * len(k), 3))
        A[0::2, 0], A[1::2, 1] = 1.0, 1.0
        A[0::2, 2], A[1::2, 2] = n[k, 0], n[k, 1]
        sol, *_ = np.linalg.lstsq(A, p[k].reshape(-1), rcond=None)
        res = np.linalg.norm(p - sol[:2] - sol[2] * n, axis=1)
        keep &= res <= 3.0 * np.median(res[k]) + 1e-9
    return float(sol[0]), float(sol[1]), abs(float(sol[2]))


def map_axes(centre_T: np.ndarray, normal_T: np.ndarray) -> MapAxes:
    """Map coordinates and labels of the cells (centres and unit normals in T [m])."""
    nbar = normal_T.mean(axis=0)
    smooth = normal_T @ (nbar / np.linalg.norm(nbar)) > np.cos(np.radians(45.0))  # not the sides of features
    ns = normal_T[smooth] if smooth.sum() >= 3 else normal_T
    w, V = np.linalg.eigh(ns.T @ ns / len(ns))
    c0 = centre_T.mean(axis=0)
    P = centre_T - c0
    if w[1] > 0.02:  # normals spread about the axis V[:, 0]: unroll (sin^2 15 deg / 2 ~ 0.03)
        a = V[:, 0]
        ka, sa = _named(a)
        a = a * sa
        e1 = np.cross(a, V[:, 2])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        x, y = P @ e1, P @ e2
        cx, cy, R = _axis_fit(np.column_stack([x, y])[smooth], np.column_stack([normal_T @ e1, normal_T @ e2])[smooth])
        order = np.argsort(x)
        phi = np.empty_like(x)
        phi[order] = np.unwrap(np.arctan2(y - cy, x - cx)[order])
        pm = phi.mean()
        tangent = -np.sin(pm) * e1 + np.cos(pm) * e2  # d(position)/d(phi) at the region's centre, unit
        arc = R * (phi - pm)
        along, xlabel = _coordinate(centre_T, P, a)
        kt, st = _named(tangent)
        about = f"{'xyz'[ka]}_T" if ka is not None else "the axis"
        if kt is not None:  # counted as the T axis the arc runs along at the centre
            v = st * arc + c0[kt]
            ylabel = f"{'xyz'[kt]}_T, unrolled about {about} (R {R:.2f} m) [m]"
        else:
            v = arc
            ylabel = f"arc about {about} (R {R:.2f} m) from the centre [m]"
        return MapAxes(np.column_stack([along, v]), "unrolled", (xlabel, ylabel))
    n = ns.mean(axis=0)
    n /= np.linalg.norm(n)
    Q = P - np.outer(P @ n, n)
    _, _, vt = np.linalg.svd(Q, full_matrices=False)
    u, xlabel = _coordinate(centre_T, Q, vt[0])
    v, ylabel = _coordinate(centre_T, Q, vt[1])
    return MapAxes(np.column_stack([u, v]), "view", (xlabel, ylabel))


def _rows(uv: np.ndarray, cell: float) -> int:
    ext = np.ptp(uv, axis=0) + cell
    return int(max(1, min(8, np.ceil(np.sqrt(ext[0] / max(ext[1], cell) / 6.0)))))


def _squares(uv, cell):
    """Each cell a square about its map position, a quarter larger than its edge: voxels cut by a
    curved surface do not sit on a regular grid once unrolled, and squares of the bare edge leave slits."""
    h = 0.625 * cell
    return np.stack([uv + [-h, -h], uv + [h, -h], uv + [h, h], uv + [-h, h]], axis=1)


def _nearest(result, pts_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest cell of each point and its distance [m] (the map is piecewise that cell's)."""
    from scipy.spatial import cKDTree

    if len(pts_T) == 0:
        return np.zeros(0), np.zeros(0, int)
    return cKDTree(result.grid.centre_T).query(pts_T)


def missed_truth(result, truth) -> np.ndarray:
    """Centres in T [m] ``(K, 3)`` of the truth defects (:class:`evnav.sim.defects.Defect` list) the
    scorer counts as missed by the result's detections (its gate and one-to-one assignment)."""
    from evnav.sim.inspection_score import score_inspection

    if not truth or result.grid.n == 0:
        return np.zeros((0, 3))
    missed = score_inspection(result.detections, truth, float(result.grid.area_m2.sum()))["missed"]
    return np.array([[m["x_T_m"], m["y_T_m"], m["z_T_m"]] for m in missed]).reshape(-1, 3)


def _halo(width: float = 3.0):
    import matplotlib.patheffects as pe

    return [pe.withStroke(linewidth=width, foreground="white")]


def _draw(path, result, layers, missed_T, title):
    """One figure: a map per layer ``(label, values, cmap, vmin, vmax, colour bar label)``, stacked, a
    long strip cut in rows; ``missed_T`` the missed truth centres, None without a truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.lines import Line2D

    g = result.grid
    m = map_axes(g.centre_T, g.normal_T)
    uv, cell = m.uv, g.size_m
    rows = _rows(uv, cell)
    lo, hi = uv[:, 0].min() - cell, uv[:, 0].max() + cell
    seg = (hi - lo) / rows
    vlo, vhi = uv[:, 1].min() - cell, uv[:, 1].max() + cell
    _, j = _nearest(result, np.array([d.centre_T for d in result.detections]).reshape(-1, 3))
    duv = uv[j]
    off = 0
    muv = np.zeros((0, 2))
    if missed_T is not None:
        dist, j = _nearest(result, missed_T)
        on = dist <= max(2.0 * cell, 0.01)  # on the mapped cells; the others lie outside the region
        muv, off = uv[j[on]], int((~on).sum())
    n_panels = rows * len(layers)
    width_in, plot_in = 13.0, 10.6  # figure, and the maps' share of it beside the colour bars [in]
    panel_in = max(0.6, plot_in * (vhi - vlo) / seg)
    fig, axes = plt.subplots(n_panels, 1, figsize=(width_in, 1.2 + n_panels * (panel_in + 0.55)), squeeze=False,
                             layout="constrained")
    sq = _squares(uv, cell)
    for li, (label, values, cmap, vmin, vmax, bar_label) in enumerate(layers):
        ok = np.isfinite(values)
        for r in range(rows):
            ax = axes[li * rows + r, 0]
            im = PolyCollection(sq[ok], array=values[ok], cmap=cmap, edgecolors="none")
            im.set_clim(vmin, vmax)
            ax.add_collection(im)
            a, b = lo + r * seg, lo + (r + 1) * seg
            ax.set_xlim(a, b)
            ax.set_ylim(vlo, vhi)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=8)
            ax.set_ylabel(m.labels[1] if r == rows // 2 else "", fontsize=8)
            if len(duv):
                ax.scatter(duv[:, 0], duv[:, 1], s=90, facecolors="none", edgecolors="k", linewidths=1.4,
                           path_effects=_halo(), zorder=3)
            if len(muv):
                ax.scatter(muv[:, 0], muv[:, 1], s=70, marker="x", c="#d00000", linewidths=1.8,
                           path_effects=_halo(), zorder=4)
            if li == 0:
                for k, gp in enumerate(result.gaps):
                    _, jg = _nearest(result, gp.centre_T[None])
                    q = uv[jg[0]]
                    if a <= q[0] < b:
                        ax.plot(*q, "+", color="#0030c0", ms=8, zorder=3)
                        ax.annotate(f"G{k + 1} {gp.area_m2 * 1e4:.0f} cm²", q, xytext=(4, 3), textcoords="offset points",
                                    fontsize=8, color="#0030c0", annotation_clip=True, zorder=5,
                                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))
            if r == 0:
                ax.set_title(label, fontsize=9, loc="left")
        cat = bar_label == "coverage"
        bar = fig.colorbar(im, ax=axes[li * rows:(li + 1) * rows, 0].tolist(), shrink=0.45 if cat else 0.9, pad=0.01,
                           aspect=8 if cat else 14)
        bar.ax.tick_params(labelsize=8)
        if cat:
            bar.set_ticks([0, 1, 2, 3], labels=["unseen", "sparse", "covered,\nnot tested", "covered,\ntested"])
        else:
            bar.set_label(bar_label, fontsize=8)
    axes[-1, 0].set_xlabel(m.labels[0], fontsize=8)
    handles = [Line2D([], [], ls="none", marker="o", mfc="none", mec="k", ms=9, label=f"detection ({len(duv)})")]
    if missed_T is not None:
        handles.append(Line2D([], [], ls="none", marker="x", mec="#d00000", mew=1.8, ms=8,
                              label=f"missed truth ({len(muv)} on the map" + (f", {off} outside it)" if off else ")")))
    if result.gaps and layers[0][5] == "coverage":
        handles.append(Line2D([], [], ls="none", marker="+", mec="#0030c0", ms=8, label=f"gap ({len(result.gaps)})"))
    view = ("unrolled" if m.kind == "unrolled" else "seen along the region's mean normal")
    fig.suptitle(f"{title}: {view}", fontsize=10)
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False)
    fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.08)
    plt.close(fig)
    return Path(path)


def write_product(result, folder, truth=None, plots: bool = True) -> None:
    """coverage.ply, points.ply, detections.csv, gaps.csv and (``plots``) coverage.png, deviation.png in ``folder``;
    ``truth`` (:class:`evnav.sim.defects.Defect` list, the world's) only marks missed defects on the maps."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_coverage_ply(folder / "coverage.ply", result)
    write_points_ply(folder / "points.ply", result.points)
    write_detections(folder / "detections.csv", result.detections)
    write_gaps(folder / "gaps.csv", result.gaps)
    if result.strips:
        write_strips(folder / "strips.csv", result.strips)
    if not plots or result.grid.n == 0:
        return
    missed = missed_truth(result, truth) if truth else None
    m = result.map
    tested = np.ones(result.grid.n, bool) if result.tested is None else result.tested
    state = np.where(m.covered, np.where(tested, 3.0, 2.0), np.where(m.good > 0, 1.0, 0.0))
    from matplotlib.colors import ListedColormap

    cov = ListedColormap(["#969696", "#f0961e", "#a6dba0", "#1b7837"])
    s = result.summary
    dens = m.density_per_mm2
    tested_pct = 100.0 * float(result.grid.area_m2[m.covered & tested].sum()) / max(s["region_area_m2"], 1e-12)
    _draw(folder / "coverage.png", result,
          [(f"coverage: grey unseen, orange too sparse, green covered ({s['coverage_pct']:.1f} % of "
            f"{s['region_area_m2']:.3g} m², {s['gaps_n']} gaps); dark green tested for damage ({tested_pct:.1f} %), "
            f"pale green not (beside the model's features)", state, cov, -0.5, 3.5, "coverage"),
           ("point density of the usable points", dens, "viridis", 0.0,
            max(1.0, float(np.nanpercentile(dens, 99)) if np.isfinite(dens).any() else 1.0), "density [points/mm²]")],
          missed, "coverage")
    dev = m.mean_dev * 1e3
    lim = float(np.nanpercentile(np.abs(dev), 99)) if np.isfinite(dev).any() else 1.0
    rel = (m.mean_dev - result.asbuilt_m) * 1e3
    rl = max(0.1, float(np.nanpercentile(np.abs(rel), 99.5))) if np.isfinite(rel).any() else 1.0
    _draw(folder / "deviation.png", result,
          [("deviation from the model along its normal (cell means)", dev, "RdBu_r", -lim, lim, "deviation [mm]"),
           ("as-built map (local plane of the cell means)", result.asbuilt_m * 1e3, "RdBu_r", -lim, lim,
            "as-built [mm]"),
           ("deviation relative to the as-built map: damage", rel, "RdBu_r", -rl, rl, "relative deviation [mm]")],
          missed, "deviation")
