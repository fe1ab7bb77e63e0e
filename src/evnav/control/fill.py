"""Fill-in passes: after the strips, a pass along each predicted coverage gap with the sensor rolled
about the track, so the fan looks under what shades the gap (docs/survey.md sec. 6).

A fan looking along the normal cannot see under a bar standing off the skin: a bar ``w`` wide at
``h`` off the skin hides from every ray within the fan's half-angle α the band ``|x| < w/2 − h tan α``
under its middle. A ray tilted by θ from the normal reaches under the bar from one side to
``x = w/2 − h tan θ``; rolled by φ about the track with its centre ray on the band's middle, the
fan's rays at the band's far edge ``−b`` lean by about ``φ + b/r`` (r the standoff), so one side sees the
whole band once ``tan φ ≥ (w/2 + b)/h − b/r`` (the station's handrail, w = 25 mm, h = 0.1 m,
b = 4.35 mm: φ ≥ 9.2°), and half of it from each side once ``tan φ ≥ w/(2h)`` (7.1°).

The planner does not assume that shape: for each uncovered patch of the predicted coverage larger
than ``min_area_m2`` (:func:`uncovered_patches`) it lays a guide line along the strips through the
patch's centre over its extent (the stripe's offset along x_B and the edge margin as the strips),
follows the surface (:func:`evnav.control.guidance.plan_pass`), turns each pose about the line where
its look axis meets the surface (``C_TR Rx(φ)``: the look point and the range stay), and ray-casts
the candidates φ = ±step, ±2 step, … ±``roll_max`` (ranked on every 4th profile). The roll whose pass
covers the most new area is kept if it covers at least ``min_area_m2`` of it, then the other side is tried on what is still
uncovered. A kept pass is lifted along its rolled look axis where it comes within ``clearance_m``
of the model (:func:`evnav.control.clearance.clear_stretch`, exact closest points at 5 mm) and
dropped if no stretch is clear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evnav.control.clearance import clear_stretch
from evnav.control.footprint import LaserFootprint, RegionCells, cell_centres, lit_points, sensor_poses
from evnav.control.guidance import fixed_heading, plan_pass, unit_rows
from evnav.geometry.shape import ShapeModel
from evnav.inspection.cells import components, neighbours_26

ROLL_STEP_DEG = 2.0  # candidate rolls: every this many degrees up to the limit
_SEARCH_THIN = 4  # the candidates are ranked on every 4th profile (4 mm apart), the kept pass counted on all


@dataclass(frozen=True)
class Patch:
    """An uncovered patch of the region: ``centre_T`` [m] (area-weighted), ``area_m2`` [m²] and its cell
    indices ``cells`` into :class:`RegionCells`."""

    centre_T: np.ndarray
    area_m2: float
    cells: np.ndarray


@dataclass
class FillPass:
    """A kept fill-in pass: its samples ``p_T`` [m], unit ``tangent_T``, attitude ``C_TR`` (N, 3, 3),
    the ``roll_deg`` [deg] about x_R, the ``side`` (+1 / −1: the body on the +w / −w side of the patch),
    the area it adds ``gain_m2`` [m²] and the ``patch`` it was laid for."""

    name: str
    p_T: np.ndarray
    tangent_T: np.ndarray
    C_TR: np.ndarray
    roll_deg: float
    side: int
    gain_m2: float
    patch: Patch

    def as_dict(self) -> dict:
        return {"name": self.name, "patch_centre_T": [round(float(x), 4) for x in self.patch.centre_T],
                "patch_area_cm2": round(self.patch.area_m2 * 1e4, 2), "roll_deg": round(self.roll_deg, 2),
                "side": self.side, "gain_cm2": round(self.gain_m2 * 1e4, 2),
                "start_T": [round(float(x), 4) for x in self.p_T[0]],
                "end_T": [round(float(x), 4) for x in self.p_T[-1]]}


def uncovered_patches(cells: RegionCells, covered: np.ndarray, min_area_m2: float) -> list[Patch]:
    """Connected patches (touching cells, 26-neighbourhood) of the cells not ``covered`` of at least
    ``min_area_m2`` [m²], largest first (the inspection product's gap rule on the planner's cells)."""
    members = np.flatnonzero(~np.asarray(covered, bool))
    if not len(members):
        return []
    codes = cells.codes  # pack()'s codes (footprint.cell_codes): the voxel indices back from them
    mask = (1 << 21) - 1
    ijk = np.column_stack([codes >> 42, (codes >> 21) & mask, codes & mask]) - (1 << 20)
    rows, cols = neighbours_26(ijk, codes, members)
    out = []
    centres = cell_centres(codes, cells.cell_m)
    for comp in components(len(codes), members, rows, cols):
        a = float(cells.area_m2[comp].sum())
        if a >= min_area_m2:
            out.append(Patch((cells.area_m2[comp, None] * centres[comp]).sum(axis=0) / a, a, comp))
    out.sort(key=lambda p: -p.area_m2)
    return out


def pass_counts(model: ShapeModel, footprint: LaserFootprint, cells: RegionCells, p_T: np.ndarray,
                C_TR: np.ndarray, *, step_m: float, ray_step: int) -> np.ndarray:
    """Predicted points per cell (C,) of flying the samples ``p_T``, ``C_TR`` with a profile every
    ``step_m`` [m] of arc (speed / laser rate), every ``ray_step``-th fan ray counting ``ray_step``."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_T, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1] + 1e-12, step_m)
    p = np.column_stack([np.interp(s, arc, p_T[:, k]) for k in range(3)])
    C = C_TR[np.clip(np.searchsorted(arc, s), 0, len(arc) - 1)]
    _, pts, _ = lit_points(model, footprint, sensor_poses(footprint, p, C), ray_step)
    k = cells.cell_of(pts)
    return np.bincount(k[k >= 0], minlength=len(cells.codes)) * float(ray_step)


def rolled(p_T: np.ndarray, C_TR: np.ndarray, roll_rad: float, range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The poses turned by ``roll_rad`` about x_R through the point ``range_m`` [m] along each pose's
    look axis z_R: ``(p_T, C_TR Rx(roll))`` (the look point stays where it was)."""
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    C = C_TR @ Rx
    look = p_T + range_m * C_TR[:, :, 2]
    return look - range_m * C[:, :, 2], C


def plan_fills(model: ShapeModel, footprint: LaserFootprint, cells: RegionCells, counts: np.ndarray, frame, *,
               min_points: float, min_area_m2: float, roll_max_rad: float, standoff_m: float, speed_mps: float,
               laser_rate_hz: float, ray_step: int, stripe_x_m: float, margin_m: float, clearance_m: float,
               standoff_max_m: float, pass_kw: dict, roll_step_rad: float = math.radians(ROLL_STEP_DEG)):
    """Fill-in passes for the uncovered patches of ``counts`` (points per cell of the strips) in the
    region ``frame = (c, a, w, u)`` (module docstring): ``(passes [FillPass], patches [Patch])``, the
    passes in the order found (largest patch first, then its second side)."""
    c, a, w, u = frame
    covered = counts >= min_points
    patches = uncovered_patches(cells, covered, min_area_m2)
    counts = counts.astype(float).copy()
    centres = cell_centres(cells.codes, cells.cell_m)
    rolls = np.arange(roll_step_rad, roll_max_rad + 1e-9, roll_step_rad)
    passes: list[FillPass] = []
    for patch in patches:
        c1 = (centres[patch.cells] - c) @ a
        s0 = c1.min() - 0.5 * cells.cell_m - stripe_x_m - margin_m
        s1 = c1.max() + 0.5 * cells.cell_m - stripe_x_m + margin_m
        off = float((patch.centre_T - c) @ w)
        if s1 - s0 < 0.1:  # a pass shorter than 10 cm: the stops would cost more than it sees
            mid = 0.5 * (s0 + s1)
            s0, s1 = mid - 0.05, mid + 0.05
        try:
            base = plan_pass(model, c + off * w + s0 * a, (s1 - s0) * a, up_T=u, length_m=s1 - s0,
                             standoff_m=standoff_m, speed_mps=speed_mps, **pass_kw)
        except ValueError:
            continue
        C0 = fixed_heading(base.normal_T, a)
        tried: set[int] = set()
        for _ in range(2):  # one side, then the other on what is left
            best = None
            for roll in [r * sgn for r in rolls for sgn in (1.0, -1.0)]:
                p, C = rolled(base.p_T, C0, roll, standoff_m)
                side = int(np.sign((p[len(p) // 2] - base.p_T[len(p) // 2]) @ w))
                if side in tried:
                    continue
                n = pass_counts(model, footprint, cells, p, C, step_m=_SEARCH_THIN * speed_mps / laser_rate_hz,
                                ray_step=ray_step) * _SEARCH_THIN
                gain = float(cells.area_m2[~covered & (counts + n >= min_points)].sum())
                if best is None or gain > best[0] + 1e-12:
                    best = (gain, roll, side, p, C)
            if best is None or best[0] < min_area_m2:
                break
            gain, roll, side, p, C = best
            tried.add(side)
            kept = _clear(model, p, C, standoff_m, clearance_m, standoff_max_m)
            if kept is None:
                continue
            p, C = kept
            n = pass_counts(model, footprint, cells, p, C, step_m=speed_mps / laser_rate_hz, ray_step=ray_step)
            gain = float(cells.area_m2[~covered & (counts + n >= min_points)].sum())
            if gain < min_area_m2:
                continue
            counts += n
            covered = counts >= min_points
            passes.append(FillPass(f"fill {len(passes)}", p, unit_rows(np.gradient(p, axis=0)), C,
                                   math.degrees(roll), side, gain, patch))
            if float(cells.area_m2[patch.cells][~covered[patch.cells]].sum()) < min_area_m2:
                break
    return passes, patches


def _clear(model, p, C, standoff_m, clearance_m, standoff_max_m):
    """The longest stretch of the rolled pass that keeps ``clearance_m``, lifted along its look axis
    where needed: ``(p_T, C_TR)`` or None."""
    lifted, (i, j), _, _, _ = clear_stretch(model, p, -C[:, :, 2], standoff_m, required_m=clearance_m,
                                            standoff_max_m=standoff_max_m, where="fill")
    if lifted is None or len(lifted) < 3:
        return None
    return lifted, C[i:j + 1]
