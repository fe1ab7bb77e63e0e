"""The inspection product: placed profiles -> surface map, coverage and gaps, as-built map, detections.

:class:`Inspector` is fed the navigator's states and the laser profiles as the onboard side sees them
(the closed loop's and the replay's hooks) and :meth:`Inspector.finish` builds the product. It reads
the shape model and the navigator's outputs only, never the truth.

Region: the faces given (``survey.region``), else the faces the profiles hit, cut to the box the points
span (one cell around it), so a single pass is judged over the strip it flew, not over the whole module.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel
from evnav.inspection.cells import SAMPLES_PER_CELL, CellGrid, cell_grid, pack, sample_faces, voxel_keys
from evnav.inspection.detect import CREASE_DEG, Detection, detect, merge, near, plane_reference, smooth_cells, step_cells
from evnav.inspection.near import NearWindow, register_near_features
from evnav.inspection.placement import PlacedPoints, ProfilePlacer
from evnav.inspection.relief import context_cells, drop_relief_bumps
from evnav.inspection.strips import StripCorrection, label_ranges, register_strips, step_rms, strip_labels
from evnav.inspection.surface_map import CellMap, Gap, cell_map, dev_stats, gaps, good_points, point_cells
from evnav.messages import LaserProfile, NavState


@dataclass(frozen=True)
class Region:
    """The surface to inspect: the faces of :func:`evnav.geometry.region.region_faces`, cut to the box [m]."""

    box_min_T: tuple
    box_max_T: tuple
    normal_T: tuple | None = None
    cone_deg: float = 90.0


@dataclass(frozen=True)
class InspectionParams:
    """Plain settings (:class:`evnav.config.InspectionConfig` in SI units)."""

    cell_m: float = 0.005
    min_density_per_mm2: float = 0.5
    max_incidence_deg: float = 60.0
    range_m: tuple[float, float] = (0.431, 0.879)
    gap_min_m2: float = 10e-4
    asbuilt_radius_m: float = 0.1
    neighbourhood_m: float = 0.06
    bin_m: float = 0.001
    feature_clear_m: float = 0.02
    max_pose_sigma_m: float = 0.005
    registration_m: float = 0.0
    z_min: float = 5.0
    min_bins: int = 3
    batch_profiles: int = 64
    point_stride: int = 2
    anchor_stride: int = 16
    ray_cast: bool = False
    register_strips: bool = True
    strip_knot_s: float = 20.0
    strip_sigma_offset_m: float = 0.002
    strip_sigma_tilt_rad: float = 1e-4
    step_min_m: float = 0.001
    step_clear_m: float = 0.01
    detect_per_strip: bool = True
    features_all_faces: bool = True
    strip_merge_m: float = 0.015
    near_register: bool = False
    near_window_s: float = 4.0
    near_clear_m: float = 0.005
    near_max_shift_m: float = 0.035
    near_min_edge_m: float = 0.02
    reference_leverage: bool = False
    relief_reach_m: float = 0.05
    relief_frac: float = 0.7
    report_depth_min_m: float = 3e-4


@dataclass
class InspectionResult:
    """What :meth:`Inspector.finish` returns: the grid and map, the as-built map [m] per cell, the gaps,
    the detections, the points with their cells, and the summary numbers (no truth in any)."""

    grid: CellGrid
    map: CellMap
    asbuilt_m: np.ndarray
    gaps: list[Gap]
    detections: list[Detection]
    points: PlacedPoints
    summary: dict = field(default_factory=dict)
    strips: list[StripCorrection] = field(default_factory=list)
    near_windows: list[NearWindow] = field(default_factory=list)
    tested: np.ndarray | None = None  # per cell: damage was sought there (outside the masks of find_damage)
    # per point: residual_m, s_ref_pt_m (NaN: untested), idx, good, sure; per cell: smooth (diagnostics)
    detail: dict = field(default_factory=dict)


class Inspector:
    """Onboard inspection: ``on_state``/``on_profile`` during the flight, ``finish()`` after it.

    ``region`` the region (None: the faces the profiles hit); ``strip_starts_s`` the plan's strip start
    times [s] (:mod:`evnav.inspection.strips`; None: the points are not registered strip to strip)."""

    def __init__(self, model: ShapeModel, T_OT, T_BS, params: InspectionParams = InspectionParams(),
                 region: Region | None = None, strip_starts_s=None):
        self.model = model
        self.p = params
        self.region = region
        self.strip_starts_s = None if strip_starts_s is None else tuple(float(t) for t in strip_starts_s)
        if region is not None and not region_faces(model, region.box_min_T, region.box_max_T, region.normal_T,
                                                   region.cone_deg).size:
            raise ValueError(f"inspection region (survey.region: box {list(region.box_min_T)} to "
                             f"{list(region.box_max_T)}, normal {region.normal_T}, cone {region.cone_deg} deg) "
                             f"selects no face of the model {model.name!r}")
        self.placer = ProfilePlacer(model, T_OT, T_BS, batch_profiles=params.batch_profiles,
                                    point_stride=params.point_stride, anchor_stride=params.anchor_stride,
                                    ray_cast=params.ray_cast)

    def on_state(self, st: NavState) -> None:
        self.placer.on_state(st)

    def on_profile(self, prof: LaserProfile) -> None:
        self.placer.on_profile(prof)

    def finish(self) -> InspectionResult:
        return build_product(self.model, self.p, self.region, self.placer.points(), self.placer.n_profiles,
                             self.placer.unplaced, self.strip_starts_s)


def region_grid(model: ShapeModel, p: InspectionParams, region: Region | None, pts: PlacedPoints) -> CellGrid:
    """The cells judged: of ``region``'s faces in its box, else of the faces the points ``pts`` hit."""
    c = p.cell_m
    if region is not None:
        lo, hi = np.asarray(region.box_min_T, float), np.asarray(region.box_max_T, float)
        return cell_grid(model, region_faces(model, lo, hi, region.normal_T, region.cone_deg), c, box_T=(lo, hi))
    if pts.n == 0:
        return cell_grid(model, np.zeros(0, np.int64), c)
    lo, hi = pts.cp_T.min(axis=0) - c, pts.cp_T.max(axis=0) + c
    return _faces_hit(model, region_faces(model, lo, hi), np.unique(pack(voxel_keys(pts.cp_T, c))), c, (lo, hi))


def build_product(model: ShapeModel, p: InspectionParams, region: Region | None, pts: PlacedPoints,
                  profiles_n: int, profiles_unplaced: int, strip_starts_s=None, *,
                  keep_detail: bool = False) -> InspectionResult:
    """The product of the placed points ``pts`` (one flight's, or several sorties' together:
    :func:`concat_points`): map, coverage, gaps, as-built map, detections and the summary numbers; with
    ``strip_starts_s`` [s] (and ``p.register_strips``) each strip registered to those before it first;
    ``keep_detail``: the result's ``detail`` holds the detection's per-point residuals (diagnostics)."""
    grid = region_grid(model, p, region, pts)
    idx = point_cells(grid, pts)
    good = good_points(pts, p.max_incidence_deg, p.range_m)
    feats = context_features(model, grid, p) if p.features_all_faces else None
    smooth = smooth_cells(grid, p.feature_clear_m, features_T=feats)
    steps = step_cells(grid, p.step_min_m) if p.step_clear_m > 0 else None
    if steps is not None:  # the model's own steps, moved by the pose error, are not damage
        smooth &= ~near(grid, steps, p.step_clear_m)
    labels = None
    if strip_starts_s is not None and len(strip_starts_s) > 1:
        labels = strip_labels(pts.t, strip_starts_s)
    near_ok = reg_pt = None
    windows: list[NearWindow] = []
    if p.near_register and pts.n:  # the points near the features registered to them (near.py)
        near_pt = (idx < 0) | ~smooth[np.maximum(idx, 0)]
        pts, reg_pt, windows = register_near_features(
            model, pts, good, np.zeros(pts.n, np.int64) if labels is None else labels, near_pt,
            window_s=p.near_window_s, max_shift_m=p.near_max_shift_m, min_edge_m=p.near_min_edge_m)
        idx = point_cells(grid, pts)
        # where registered, the mask need only cover what the registration leaves along the surface
        near_ok = smooth_cells(grid, p.near_clear_m, features_T=feats) & ~raised_cells(model, grid)
        if steps is not None:
            near_ok &= ~near(grid, steps, min(p.near_clear_m, p.step_clear_m))
    strips: list[StripCorrection] = []
    if p.register_strips and strip_starts_s is not None and len(strip_starts_s) > 1 and pts.n:
        pts, strips = register_strips(grid, pts, idx, good, labels, smooth,
                                      starts_s=sorted(strip_starts_s), knot_s=p.strip_knot_s,
                                      sigma_offset_m=p.strip_sigma_offset_m, sigma_tilt_rad=p.strip_sigma_tilt_rad)
        idx = point_cells(grid, pts)
    cm = cell_map(grid, pts, idx, good, p.min_density_per_mm2)
    # damage is sought with the points placed well enough along the normal (not a converging start)
    sure = good & (pts.sigma_n <= p.max_pose_sigma_m)
    relief_dropped: list[Detection] = []
    veto = None
    if p.relief_reach_m > 0 and grid.n:  # a raised feature moved by the pose error (relief.py)
        ctx = context_cells(model, grid, p.relief_reach_m + grid.size_m)

        def veto(cands: list[Detection]) -> list[Detection]:
            kept, dropped = drop_relief_bumps(cands, grid, ctx, p.relief_reach_m, p.relief_frac)
            relief_dropped.extend(dropped)
            return kept
    found, info = find_damage(grid, pts, idx, sure, smooth, p, labels if p.detect_per_strip else None,
                              near_ok, reg_pt, veto, keep_points=keep_detail)
    found, below = decide(found, p.report_depth_min_m)
    # as-built: a local plane of the cell means over asbuilt_radius (a low-pass without the bias a
    # plain mean has at a swath's edge on a sloping field), the damaged cells left out
    w = (np.isfinite(cm.mean_dev) & (cm.good >= 5)).astype(float)
    w[info.pop("damaged_mask")] = 0.0
    asb = plane_reference(grid, cm.mean_dev, w, p.asbuilt_radius_m)[0]
    holes = gaps(grid, cm.covered, p.gap_min_m2)
    area = float(grid.area_m2.sum())
    tested = info.pop("tested_cells")
    summary = {
        "region_area_m2": area,
        "coverage_pct": 100.0 * float(grid.area_m2[cm.covered].sum()) / area if area > 0 else 0.0,
        "gaps_n": len(holes),
        "gap_area_max_cm2": holes[0].area_m2 * 1e4 if holes else 0.0,
        "detections_n": len(found),
        "points_n": pts.n,
        "profiles_n": profiles_n,
        "profiles_unplaced": profiles_unplaced,
        "reference_sigma_mm": info["sigma_ref_m"] * 1e3,
        "point_sigma_mm": info.get("sigma_point_m", float("nan")) * 1e3,
        "tested_area_m2": float(grid.area_m2[tested].sum()),
    }
    if p.relief_reach_m > 0:
        summary["relief_dropped_n"] = len(relief_dropped)
    if p.report_depth_min_m > 0:
        summary["below_decision_n"] = len(below)
    if p.near_register:
        summary.update(near_windows_n=len(windows), near_registered_n=int(sum(w.observed > 0 for w in windows)))
    if strips:
        summary.update(strips_n=len(strips), strips_registered_n=int(sum(c.overlap_cells > 0 and c.offset_mm != 0.0
                                                                         for c in strips)),
                       strip_step_before_rms_mm=step_rms(strips, after=False), strip_step_rms_mm=step_rms(strips))
    detail = {}
    if keep_detail:  # two floats a point more (200 MB on a survey's 12 million points): diagnostics only
        detail = {k: info[k] for k in ("residual_m", "s_ref_pt_m")}
        detail.update(idx=idx, good=good, sure=sure, smooth=smooth)
    return InspectionResult(grid, cm, asb, holes, found, pts, summary, strips, windows, tested, detail)


def decide(found: list[Detection], depth_min_m: float) -> tuple[list[Detection], list[Detection]]:
    """The detections reported and those dropped by the decision threshold (MIL-HDBK-1823A's a-hat_dec): a
    dip or bump shallower than ``depth_min_m`` [m] is not reported; a NaN depth (a hole: nothing below) is
    (docs/inspection.md sec. 5 step 7). ``depth_min_m`` 0: all reported."""
    if depth_min_m <= 0:
        return found, []
    t_mm = depth_min_m * 1e3
    below = [d for d in found if abs(d.depth_mm) < t_mm]  # False for NaN
    return [d for d in found if not abs(d.depth_mm) < t_mm], below


def context_features(model: ShapeModel, grid: CellGrid, p: InspectionParams) -> np.ndarray:
    """Centres [m] of the cells where the model's normals turn by more than 10 degrees (an edge, a bolt, a
    handrail's bar or foot, a seam), over every face near the region, not only the region's own: the
    region's cone leaves out a feature's walls, so its own cells show no crease where a bar's top, a foot or
    a bolt head meets them (docs/inspection.md sec. 5)."""
    if grid.n == 0:
        return np.zeros((0, 3))
    ctx = context_cells(model, grid, p.feature_clear_m + grid.size_m)
    return ctx.centre_T[ctx.crease_deg > CREASE_DEG]


def raised_cells(model: ShapeModel, grid: CellGrid, height_m: float = 0.005, depth_m: float = 0.15) -> np.ndarray:
    """Cells standing on a feature: a ray from the cell's centre into the model along its normal meets
    another face between ``height_m`` and ``depth_m`` [m] below it (the model is a union of closed shells:
    under a handrail's top its bar's bottom, 25 mm; under a bolt's head the seam strip's top, 6 mm; under a
    seam strip's top the skin, 3 mm, is lower than ``height_m``; under the skin the far hull, metres).
    Their deviation differs from the skin's around them by the pose's tilt times their height (0.3 deg x
    0.1 m = 0.5 mm), so a reference over both is wrong there: they stay masked whatever the registration."""
    if grid.n == 0:
        return np.zeros(0, bool)
    eps = 1e-5
    t = model.cast_rays(grid.centre_T - eps * grid.normal_T, -grid.normal_T)[0] + eps
    return (t > height_m) & (t < depth_m)


def find_damage(grid: CellGrid, pts: PlacedPoints, idx: np.ndarray, sure: np.ndarray, smooth: np.ndarray,
                p: InspectionParams, labels: np.ndarray | None = None, near_ok: np.ndarray | None = None,
                registered: np.ndarray | None = None, veto=None, *,
                keep_points: bool = True) -> tuple[list[Detection], dict]:
    """Detections and :func:`detect`'s map-level numbers over the points ``sure``; with ``labels`` (each
    point's strip) each strip is tested against its own reference (its own pose error: the step between
    strips, which the registration leaves at 0.2-0.3 mm, never enters a plane or a bin) and the strips'
    detections are merged where their footprints overlap (:func:`evnav.inspection.detect.merge`). With
    ``near_ok`` (cells clear of the features by the registered mask) and ``registered`` (per point: placed
    relative to the features, :mod:`evnav.inspection.near`), a group's cells of ``near_ok`` whose points of
    it are all registered are tested too; ``info["tested_cells"]`` the cells any group tested; ``veto``
    :func:`evnav.inspection.detect.detect`'s (each group's candidates before its merge); ``keep_points``
    False: per strip no ``residual_m``, ``s_ref_pt_m`` over every point (two floats a point, diagnostics)."""
    def tested(m: np.ndarray, idx: np.ndarray, registered: np.ndarray | None) -> np.ndarray:
        """The cells the points ``m`` are tested in."""
        if near_ok is None:
            return smooth
        sel = m & (idx >= 0)
        n_all = np.bincount(idx[sel], minlength=grid.n)
        n_reg = np.bincount(idx[sel & registered], minlength=grid.n)
        return smooth | (near_ok & (n_all > 0) & (n_reg == n_all))

    def detect_over(m: np.ndarray, a: int = 0, b: int | None = None) -> tuple[list[Detection], dict]:
        """The points ``m`` of the span ``[a, b)`` of the points against their own reference."""
        span = slice(a, b)
        sub = PlacedPoints(**{k: getattr(pts, k)[span] for k in PlacedPoints.__dataclass_fields__})
        n, mean, std = dev_stats(grid, sub, idx[span], m)[:3]
        sm = tested(m, idx[span], None if registered is None else registered[span])
        f, inf = detect(grid, sub, idx[span], m, mean, std, n, radius_m=p.neighbourhood_m,
                        bin_m=p.bin_m, reg_m=p.registration_m, z_min=p.z_min, min_bins=p.min_bins, smooth=sm,
                        leverage=p.reference_leverage, veto=veto)
        inf["tested_cells"] = sm
        return f, inf

    if labels is None:  # one reference over all the points
        return detect_over(sure)
    found, info = [], {"damaged_mask": np.zeros(grid.n, bool), "tested_cells": smooth.copy()}
    if keep_points:
        info.update(residual_m=np.full(pts.n, np.nan), s_ref_pt_m=np.full(pts.n, np.nan))
    s_ref, s_pt, w = [], [], []
    for k, a, b in label_ranges(labels):  # each strip over its span of the points (the same points, in order)
        f, inf = detect_over(sure[a:b] & (labels[a:b] == k), a, b)
        info["tested_cells"] |= inf["tested_cells"]
        found.append(f)
        info["damaged_mask"] |= inf["damaged_mask"]
        t = np.isfinite(inf["residual_m"])
        if keep_points:
            info["residual_m"][a:b][t], info["s_ref_pt_m"][a:b][t] = inf["residual_m"][t], inf["s_ref_pt_m"][t]
        if np.isfinite(inf["sigma_ref_m"]) and t.any():
            s_ref.append(inf["sigma_ref_m"])
            s_pt.append(inf.get("sigma_point_m", np.nan))
            w.append(float(t.sum()))
    # the groups' own scatters pooled, weighted by their tested points
    ok = bool(w) and np.all(np.isfinite(s_pt))
    info["sigma_ref_m"] = float(np.sqrt(np.average(np.square(s_ref), weights=w))) if ok else float("nan")
    info["sigma_point_m"] = float(np.sqrt(np.average(np.square(s_pt), weights=w))) if ok else float("nan")
    return merge(merge_strips(found, p.strip_merge_m)), info


def merge_strips(per_strip: list[list[Detection]], reach_m: float) -> list[Detection]:
    """One list of the strips' detections: deepest first, one of the same sign from another strip whose
    centre lies within ``reach_m`` [m] (or their half-sizes) of a deeper one is the same defect, placed by
    another strip's pose (the registration corrects the strips along the normal, not along the surface: two
    strips' placements of one crater in their overlap lie 10-12 mm apart on survey-patch) and is merged into
    it (centre point-weighted, the deeper one's depth)."""
    tagged = sorted(((k, d) for k, ds in enumerate(per_strip) for d in ds), key=lambda kd: -abs(kd[1].depth_mm))
    kept: list[tuple[set, Detection]] = []
    for k, d in tagged:
        for i, (ks, e) in enumerate(kept):
            dist = float(np.linalg.norm(e.centre_T - d.centre_T))
            if k not in ks and np.sign(e.depth_mm) == np.sign(d.depth_mm) and \
                    dist < max(reach_m, 0.5e-3 * (e.size_mm + d.size_mm)):
                n = e.n_points + d.n_points
                c = (e.n_points * e.centre_T + d.n_points * d.centre_T) / n
                kept[i] = (ks | {k}, replace(e, **dict(zip(("x_T_m", "y_T_m", "z_T_m"), map(float, c))), n_points=n,
                                             n_bins=e.n_bins + d.n_bins, confidence=max(e.confidence, d.confidence)))
                break
        else:
            kept.append(({k}, d))
    return [d for _, d in kept]


def concat_points(parts: list[PlacedPoints]) -> PlacedPoints:
    """The points of several flights as one set (their times as they are given)."""
    names = PlacedPoints.__dataclass_fields__
    return PlacedPoints(**{k: np.concatenate([getattr(q, k) for q in parts]) for k in names})


def _faces_hit(model: ShapeModel, faces: np.ndarray, hit_keys: np.ndarray, cell_m: float, box_T) -> CellGrid:
    """The grid of those ``faces`` that have a sample inside ``box_T`` in a cell a point fell in."""
    sp, _, sf = sample_faces(model, faces, cell_m / SAMPLES_PER_CELL, box_T)
    inb = np.all((sp >= box_T[0]) & (sp <= box_T[1]), axis=1)
    k = pack(voxel_keys(sp[inb], cell_m))
    j = np.minimum(np.searchsorted(hit_keys, k), len(hit_keys) - 1)
    return cell_grid(model, np.unique(sf[inb][hit_keys[j] == k]), cell_m, box_T=box_T)
