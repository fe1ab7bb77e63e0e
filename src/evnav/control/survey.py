"""Coverage survey of a region: boustrophedon strips spaced from the laser's swath, joined by pivots,
with an approach from the start pose (docs/survey.md).

1. The region (faces in a box whose normals lie in a cone, :func:`evnav.geometry.region.region_faces`,
   clipped to the box) gives a frame: ``u`` its area-weighted mean normal (the side it is seen from),
   ``a`` the strip direction (the longest principal axis of the region across ``u``), ``w = a × u``.
2. Across track the region's height profile along ``w`` (the skin: the lowest surface in 1 cm bins,
   median-filtered over 11 cm) gives its width in arc length ``W``
   (what the stripe must sweep on a curved skin). The swath at the standoff ``r`` is
   ``S = 2 r tan(half-angle of the fan)`` (:meth:`LaserFootprint.swath_m`); strips step by at most
   ``(1 − overlap) S`` over the width with an edge margin ``m`` on each side:
   ``n = ceil((W + 2m − S) / ((1 − overlap) S)) + 1`` strips, their centre lines at arc
   ``S/2 − m + k (W + 2m − S)/(n − 1)`` from the edge, so the outer swaths reach ``m`` past the region's
   edges (the flown pose errs across the track).
3. Each strip is a straight pass along ``±a`` (:func:`evnav.control.guidance.plan_pass`: the surface
   followed at the standoff, lifted or cut for clearance), long enough that the stripe, which lies
   off the body centre along x_B, reaches ``m`` past both edges. The attitude keeps x_R along ``+a`` on
   every strip (the vehicle flies the return strips backwards instead of yawing 180°, which at the
   attitude loop's 0.05 rad/s would cost a minute per turn); z_R looks along the smoothed normal.
4. Strips (and the approach, a pass from over ``start_T`` to the first strip) are joined by pivots
   (:mod:`evnav.control.path`: stop, move straight to the next start while turning on a σ profile),
   and flown on the same speed profile as the multi-leg paths; the whole path's clearance is checked.
5. With ``fill``, the strips' predicted coverage is ray-cast and each uncovered patch larger than the
   gap threshold gets a fill-in pass along the strips with the sensor rolled about the track to look
   under what shades it, kept where it adds coverage (:mod:`evnav.control.fill`); the passes are flown
   after the strips, joined by pivots. The coverage is also cast with the strips shifted alternately
   by ``±cross_track_m`` across the track (even strips one way, odd the other, then the reverse: every
   pair of neighbours drifted apart by twice that) and a cell counts as covered only if it is in all
   three: a surface standing above the skin sees a narrower swath (``S (r − h) / r``), so where two
   swaths meet on it with less overlap than the flown strips' relative error, the fill covers it.
6. With a sortie's time or propellant limited, whole strips are split into sorties, each with its own
   approach (:mod:`evnav.control.sorties`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import median_filter

from evnav.constants import G0
from evnav.control.clearance import REQUIRED_M, Gap, check_chords
from evnav.control.fill import FillPass, Patch, plan_fills
from evnav.control.footprint import CoveragePrediction, LaserFootprint, RegionCells, predict_coverage, region_samples
from evnav.control.guidance import STANDOFF_RANGE_M, fixed_heading, plan_pass
from evnav.control.path import ACCEL_MAX_MPS2, RATE_MAX_RAD_S, LegPath, _speed_profile, leg_path
from evnav.control.sorties import Sortie, SortieError, split_sorties
from evnav.geometry.region import exterior
from evnav.geometry.shape import ShapeModel

# The stripe reaches this far past the region's edges, across the strips (the outer swaths) and along
# them (the strips' ends): the flown pose is off the plan by the navigation and tracking errors, on
# survey-patch 7.8 mm RMS, 24.8 mm at most (seed 1, 1100 s); with the outer swaths ending on the edge
# the flight left 0.5 % of the region uncovered along its first strip's outer edge (docs/survey.md sec. 6).
EDGE_MARGIN_M = 0.025
_PROFILE_BIN_M = 0.01  # bins of the cross-track height profile
_FEATURE_BINS = 11  # the profile's median window (11 cm): narrower features are not skin to sweep
_SAMPLE_M = 0.002  # lattice of the region samples the frame and the profile come from


class SurveyError(ValueError):
    """A survey that cannot be planned; ``field`` names the setting to change (``region``, ``standoff_m``...)."""

    def __init__(self, message: str, field: str):
        super().__init__(message)
        self.field = field


@dataclass
class SurveyPlan:
    """A planned survey: the path (None when it splits into several sorties), ``strips`` flown (of
    ``strips_planned``), the ``swath_m`` and strip ``spacing_m`` [m], the region's area [m²] and frame
    (``strip_axis_T``, ``up_T``), the ``gaps`` left out for clearance, the least ``clearance_m`` [m] and
    the ``sorties`` (:mod:`evnav.control.sorties`; one when no limit splits it; their time and length
    summed in ``time_s``, ``length_m``); the fill-in passes ``fills`` flown after the strips for the
    uncovered ``patches`` the strips alone leave (:mod:`evnav.control.fill`), and what they add to the
    time ``fill_time_s`` [s] and the propellant ``fill_kg`` [kg]; with them the region's ``cells`` and the
    strips' ``base_coverage`` (the path up to the last strip's end, which the fills leave as it was)."""

    path: LegPath
    strips: int
    strips_planned: int
    swath_m: float
    spacing_m: float
    region_area_m2: float
    strip_axis_T: np.ndarray
    up_T: np.ndarray
    clearance_m: float
    gaps: list[Gap] = field(default_factory=list)
    sorties: list[Sortie] = field(default_factory=list)
    fills: list[FillPass] = field(default_factory=list)
    patches: list[Patch] = field(default_factory=list)
    fill_time_s: float = 0.0
    fill_kg: float = 0.0
    cells: RegionCells | None = None
    base_coverage: CoveragePrediction | None = None
    base_duration_s: float = 0.0

    @property
    def time_s(self) -> float:
        return sum(so.time_s for so in self.sorties)

    @property
    def length_m(self) -> float:
        return sum(so.path.length_m for so in self.sorties)


def region_frame(pts: np.ndarray, w: np.ndarray, normals: np.ndarray, up_T=None, strip_axis_T=None):
    """``(origin [m], a, w, u)``: the area-weighted centroid of the region samples ``pts`` (weights
    ``w``), the strip direction ``a``, the cross-track ``w = a × u`` and the outward ``u`` (step 1)."""
    c = w @ pts / w.sum()
    u = np.asarray(up_T, float) if up_T is not None else w @ normals
    if np.linalg.norm(u) < 1e-9:
        raise SurveyError("the region's normals cancel out (it faces every way): give survey.up_T", "up_T")
    u = u / np.linalg.norm(u)
    if strip_axis_T is None:
        d = pts - c
        d -= np.outer(d @ u, u)
        evals, evecs = np.linalg.eigh((d * w[:, None]).T @ d)
        a = evecs[:, -1]
        a = a * np.sign(a[np.argmax(np.abs(a))])
    else:
        a = np.asarray(strip_axis_T, float)
        a = a - (a @ u) * u
        if np.linalg.norm(a) < 1e-6:
            raise SurveyError(f"survey.strip_axis_T {list(strip_axis_T)} is along the region's normal {np.round(u, 3).tolist()}",
                              "strip_axis_T")
    a = a / np.linalg.norm(a)
    return c, a, np.cross(a, u), u


def strip_offsets(c2: np.ndarray, h: np.ndarray, swath_m: float, overlap: float,
                  step_m: float = 0.0, margin_m: float = 0.0) -> tuple[np.ndarray, float, float]:
    """Cross-track offsets of the strips' centre lines (step 2) from the region samples' cross-track
    coordinates ``c2`` and heights ``h`` [m] on a lattice of ``step_m`` [m] (each sample stands for
    ``step_m / 2`` on either side), the outer swaths ``margin_m`` [m] (at most ``swath_m / 2``: the centre
    lines stay over the region) past the edges: ``(offsets, arc width W, spacing along the arc)``."""
    edges = np.arange(c2.min(), c2.max() + _PROFILE_BIN_M, _PROFILE_BIN_M)
    k = np.clip(np.digitize(c2, edges) - 1, 0, len(edges) - 1)
    n = np.bincount(k, minlength=len(edges))
    full = n > 0
    mid = np.bincount(k, weights=c2, minlength=len(edges))[full] / n[full]
    low = np.full(len(edges), np.inf)
    np.minimum.at(low, k, h)  # the skin: features (rails, seams, bolts) stand on it
    hh = median_filter(low[full], size=_FEATURE_BINS, mode="mirror")  # and a recess narrower than 11 cm is not skin
    x = np.concatenate([[c2.min() - 0.5 * step_m], mid, [c2.max() + 0.5 * step_m]])
    y = np.concatenate([[hh[0]], hh, [hh[-1]]])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    W = float(arc[-1])
    if W < swath_m:
        raise SurveyError(f"the region is {W * 1e3:.0f} mm wide across the strips, narrower than the laser's "
                          f"{swath_m * 1e3:.0f} mm swath at the standoff: widen the region box", "region")
    step = (1.0 - overlap) * swath_m
    span = W + 2.0 * margin_m  # the arc the swaths cover, the margins past both edges included
    n = int(math.ceil((span - swath_m) / step - 1e-9)) + 1
    spacing = (span - swath_m) / (n - 1) if n > 1 else 0.0
    centres = 0.5 * swath_m - margin_m + spacing * np.arange(n)
    if n == 1:
        centres = np.array([0.5 * W])
    return np.interp(centres, arc, x), W, spacing


def plan_survey(model: ShapeModel, faces: np.ndarray, box_min_T, box_max_T, footprint: LaserFootprint, *,
                standoff_m: float = 0.6, speed_mps: float = 0.03, overlap: float = 0.2,
                clearance_m: float = REQUIRED_M, standoff_max_m: float = STANDOFF_RANGE_M[1], start_T=None,
                strip_axis_T=None, up_T=None, smooth_m: float = 0.5, reach_m: float | None = None,
                spacing_m: float = 0.01, sortie_max_s: float | None = None, sortie_max_kg: float | None = None,
                kg_of=None, edge_margin_m: float = EDGE_MARGIN_M, overrun_m: float = 0.0,
                fill: dict | None = None) -> SurveyPlan:
    """Boustrophedon survey of the region ``faces`` clipped to the box ``box_min_T``-``box_max_T`` [m]
    (module docstring; the stripe ``edge_margin_m`` [m] past its edges, at most half a swath, and the strips
    ``overrun_m`` [m] further past its ends, so that their turns pass over what lies there), split
    into sorties of at most ``sortie_max_s`` [s] and ``sortie_max_kg`` [kg] (``kg_of(path)`` the
    propellant [kg]; both None: one sortie). ``SurveyError`` for a region without
    area or narrower than the swath, none of whose strips can be flown clear of the structure, or with
    a strip that alone exceeds a sortie's limit.

    ``fill`` (None: none) adds fill-in passes after the strips (:func:`evnav.control.fill.plan_fills`,
    step 5): ``cells`` (the region's :class:`~evnav.control.footprint.RegionCells`), ``min_points``,
    ``laser_rate_hz`` [Hz], ``ray_step`` (as :func:`~evnav.control.footprint.predict_coverage`),
    ``min_area_m2`` [m²] (the patches filled and the least area a pass must add), ``roll_max_rad`` [rad] and
    ``cross_track_m`` [m] (step 5; absent or 0: the strips as planned only)."""
    if len(faces) == 0:
        raise SurveyError("the region selects no face of the model: move or widen its box, or widen its cone",
                          "region")
    if not 0.0 <= overlap < 1.0:
        raise SurveyError(f"overlap {overlap} must be in [0, 1)", "overlap")
    pts, w, fid = region_samples(model, faces, box_min_T, box_max_T, _SAMPLE_M)
    outside = exterior(model, pts, model.face_normals_T[fid])
    pts, w, fid = pts[outside], w[outside], fid[outside]
    if w.sum() <= 0.0:
        raise SurveyError("the region's faces have no area inside its box", "region")
    c, a, wx, u = region_frame(pts, w, model.face_normals_T[fid], up_T, strip_axis_T)
    swath = footprint.swath_m(standoff_m)
    if not 0.0 <= edge_margin_m <= 0.5 * swath:
        raise SurveyError(f"edge margin {edge_margin_m * 1e3:.0f} mm must be in [0, half the {swath * 1e3:.0f} mm "
                          "swath]", "edge_margin_mm")
    offsets, _, spacing = strip_offsets((pts - c) @ wx, (pts - c) @ u, swath, overlap, _SAMPLE_M, edge_margin_m)
    c1 = (pts - c) @ a
    c1_min, c1_max = c1.min() - 0.5 * _SAMPLE_M, c1.max() + 0.5 * _SAMPLE_M
    x_s = float(footprint.stripe_offset_B(standoff_m)[0])  # stripe ahead of the body centre along x_B
    if not 0.0 <= overrun_m:
        raise SurveyError(f"strip overrun {overrun_m * 1e3:.0f} mm must be >= 0", "strip_overrun_mm")
    reach = edge_margin_m + overrun_m  # along the strips: the stripe past the region's ends
    lo, hi = c1_min - x_s - reach, c1_max - x_s + reach
    gaps: list[Gap] = []
    segments = []  # (name, p, tangent, C, cap)
    for k, off in enumerate(offsets):
        s0, s1 = (lo, hi) if k % 2 == 0 else (hi, lo)
        start = c + off * wx + s0 * a
        try:
            strip = plan_pass(model, start, (s1 - s0) * a, up_T=u, length_m=abs(s1 - s0), standoff_m=standoff_m,
                              speed_mps=speed_mps, spacing_m=spacing_m, smooth_m=smooth_m, reach_m=reach_m,
                              clearance_m=clearance_m, standoff_max_m=standoff_max_m)
        except ValueError as e:
            end = c + off * wx + s1 * a
            gaps.append(Gap(f"strip {k}", tuple(map(float, start)), tuple(map(float, end)), abs(s1 - s0), float("nan")))
            if "keeps" not in str(e):
                raise SurveyError(f"strip {k}: {e}", "region") from None
            continue
        gaps += [Gap(f"strip {k}", g.start_T, g.end_T, g.length_m, g.clearance_m) for g in strip.gaps]
        segments.append((f"strip {k}", strip.p_T, strip.tangent_T, fixed_heading(strip.normal_T, a),
                         np.full(len(strip.p_T), speed_mps)))
    if not segments:
        raise SurveyError("no strip of the region can be flown clear of the structure (gaps everywhere)", "region")

    approaches: dict = {}  # by first strip: the split builds many candidate sorties

    def approach(first):
        """The approach from ``start_T`` to under the start of the strip ``first``, or None."""
        if first[0] not in approaches:
            approaches[first[0]] = _approach(first)
        return approaches[first[0]]

    def _approach(first):
        if start_T is None:
            return None
        g0 = np.asarray(start_T, float)
        target = first[1][0] - standoff_m * u  # under the first strip's start
        L = float(np.linalg.norm(target - g0))
        if L <= 0.1:
            return None
        try:
            appr = plan_pass(model, g0, target - g0, up_T=u, length_m=L, standoff_m=standoff_m, speed_mps=speed_mps,
                             spacing_m=spacing_m, smooth_m=smooth_m, reach_m=reach_m, clearance_m=clearance_m,
                             standoff_max_m=standoff_max_m)
        except ValueError as e:
            raise SurveyError(f"approach from survey.start_T {list(start_T)} to {first[0]}: {e}", "start_T") from None
        if appr.gaps:
            raise SurveyError(f"approach from survey.start_T {list(start_T)} to {first[0]} passes too close to the "
                              f"structure ({appr.gaps[0].clearance_m:.3f} m): start elsewhere", "start_T")
        return ("approach", appr.p_T, appr.tangent_T, appr.C_TR, np.full(len(appr.p_T), speed_mps))

    def build(strips):  # one sortie's path: its approach, then its strips joined by pivots
        a0 = approach(strips[0])
        return _assemble(([a0] if a0 is not None else []) + list(strips), speed_mps)

    fills, patches, fill_time, fill_kg = [], [], 0.0, 0.0
    whole = whole_kg = None  # the path of all segments and its propellant, once built
    if fill is not None:
        base = whole = build(segments)
        def predict(path):
            return predict_coverage(model, path, footprint, fill["cells"], min_points=fill["min_points"],
                                    laser_rate_hz=fill["laser_rate_hz"], ray_step=fill["ray_step"])

        cov = predict(base)
        counts = cov.counts
        d = fill.get("cross_track_m", 0.0)
        if d > 0.0:  # step 5: the strips drifted apart, each boundary in turn
            for sgn in (1.0, -1.0):  # even strips (named "strip k" above) one way, odd the other
                moved = [(name, p + sgn * (-1.0) ** int(name.split()[1]) * d * wx, *rest)
                         for name, p, *rest in segments]
                counts = np.minimum(counts, predict(build(moved)).counts)
        fills, patches = plan_fills(
            model, footprint, fill["cells"], counts, (c, a, wx, u), min_points=fill["min_points"],
            min_area_m2=fill["min_area_m2"], roll_max_rad=fill["roll_max_rad"], standoff_m=standoff_m,
            speed_mps=speed_mps, laser_rate_hz=fill["laser_rate_hz"], ray_step=fill["ray_step"], stripe_x_m=x_s,
            margin_m=edge_margin_m, clearance_m=clearance_m, standoff_max_m=standoff_max_m,
            pass_kw={"spacing_m": spacing_m, "smooth_m": smooth_m, "reach_m": reach_m, "clearance_m": clearance_m,
                     "standoff_max_m": standoff_max_m})
        segments = segments + _fill_order(segments[-1][1][-1], fills, speed_mps)
        if fills:
            whole = build(segments)
            fill_time = whole.duration_s - base.duration_s
            whole_kg = kg_of(whole) if kg_of else float("nan")
            fill_kg = whole_kg - kg_of(base) if kg_of else float("nan")

    if sortie_max_s is None and sortie_max_kg is None:
        whole = build(segments) if whole is None else whole
        if whole_kg is None:
            whole_kg = kg_of(whole) if kg_of else float("nan")
        sorties = [Sortie(1, [n for n, *_ in segments], whole, whole_kg)]
    else:
        try:
            sorties = split_sorties(segments, build, kg_of, max_s=sortie_max_s, max_kg=sortie_max_kg)
        except SortieError as e:
            raise SurveyError(str(e), "sortie_max_s" if "sortie_max_s" in str(e) else "propellant_reserve_pct") from None
    for so in sorties:
        names = set(so.strips)
        so.path.gaps = [g for g in gaps if g.where in names]
        so.path.clearance_min_m = check_chords(model, so.path.p_T, clearance_m, so.path.t_s, so.path.pieces)
    whole = sorties[0].path if len(sorties) == 1 else None
    if whole is not None:
        whole.gaps = gaps  # with the strips that could not be flown at all
    area = float(w.sum())
    return SurveyPlan(whole, len(segments) - len(fills), len(offsets), swath, spacing, area, a, u,
                      min(so.path.clearance_min_m for so in sorties), gaps, sorties, fills, patches, fill_time, fill_kg,
                      fill["cells"] if fill is not None else None, cov if fill is not None else None,
                      base.duration_s if fill is not None else 0.0)


def _fill_order(end_T: np.ndarray, fills, speed_mps: float) -> list:
    """The fill-in passes as segments, each flown from its end nearer the previous segment's end."""
    out = []
    for f in fills:
        p, tg = f.p_T, f.tangent_T
        if np.linalg.norm(p[-1] - end_T) < np.linalg.norm(p[0] - end_T):
            p, tg, C = p[::-1], -tg[::-1], f.C_TR[::-1]
        else:
            C = f.C_TR
        out.append((f.name, p, tg, C, np.full(len(p), speed_mps)))
        end_T = p[-1]
    return out


def _assemble(segments, speed_mps: float) -> LegPath:
    """The segments flown in order, each from and to a stop, joined by pivots (:mod:`evnav.control.path`)."""
    ps, Ts, Cs, vs, marks, pivot_at, k0 = [], [], [], [], [], [], 0
    for j, (name, p, tg, C, cap) in enumerate(segments):
        vs.append(_speed_profile(p, tg, C, cap, speed_mps if j == 0 else 0.0, ACCEL_MAX_MPS2, RATE_MAX_RAD_S))
        ps.append(p), Ts.append(tg), Cs.append(C)
        marks.append((name, k0, k0 + len(p) - 1))
        if j:
            marks.append((f"pivot {segments[j - 1][0]}-{name}", k0 - 1, k0))
            pivot_at.append(k0 - 1)
        k0 += len(p)
    p_all, T_all, C_all, v_all = (np.concatenate(x) for x in (ps, Ts, Cs, vs))
    return leg_path(p_all, T_all, C_all, v_all, dict.fromkeys(pivot_at, speed_mps), marks)


def propellant_estimate_kg(path: LegPath, *, mass_kg: float, isp_s: float, rate_kg_s: float) -> float:
    """Propellant [kg] of flying ``path``: ``rate_kg_s`` [kg/s] over its duration (holding the
    reference at speed, measured on the default pass) plus the rocket equation's ``m Δv / (Isp g0)``
    for every stop and start (``|Δv|`` summed along the speed profile) and every pivot's move
    (σ profile: up to 1.875 d/T and back)."""
    v = path.v_mps
    dv = float(np.abs(np.diff(v)).sum())
    for k, (T, *_) in path._pivots.items():
        dv += 2.0 * 1.875 * float(np.linalg.norm(path.p_T[k + 1] - path.p_T[k])) / T
    return rate_kg_s * path.duration_s + mass_kg * dv / (isp_s * G0)
