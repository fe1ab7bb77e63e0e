"""From a scenario to its planned path, without flying: the survey of ``survey.region`` (or the
guidance section's pass or legs), its clearance, its ends, the predicted coverage, and the results
folder of ``evnav plan`` (``plan.json``, ``path.csv``, ``coverage.png``).

The checks that need the model run here, before anything flies, each a one-line
:class:`~evnav.config.ConfigError` naming the setting: a region that selects no face, one narrower
than the swath, a strip that alone needs more than one sortie's time (``survey.sortie_max_s``) or
propellant (``vehicle.propellant_kg`` less ``survey.propellant_reserve_pct``). A survey that exceeds
them splits into sorties (:mod:`evnav.control.sorties`); ``plan.json`` lists them.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evnav.atomic import make_temp_dir, nan_to_null, publish
from evnav.config import ConfigError, ScenarioConfig
from evnav.control.clearance import chord_clearance
from evnav.control.fill import uncovered_patches
from evnav.control.footprint import (
    CoveragePrediction,
    LaserFootprint,
    add_coverage,
    cell_centres,
    covered_share,
    lit_points,
    predict_coverage,
    reference_poses,
    region_cells,
    sensor_poses,
)
from evnav.control.survey import SurveyError, SurveyPlan, plan_survey, propellant_estimate_kg
from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel

SEEN_SHARE = 0.5  # a pose sees the surface when at least this share of the fan's rays give points


def clearance_m(cfg: ScenarioConfig) -> float:
    """The clearance every path keeps [m]: ``control.keepout_m + guidance.nav_margin_m``."""
    return cfg.control.keepout_m + cfg.guidance.nav_margin_m


def survey_from_config(cfg: ScenarioConfig, model: ShapeModel, footprint: LaserFootprint) -> SurveyPlan:
    """The survey of ``cfg.survey`` over ``model``, split into sorties when one would exceed
    ``survey.sortie_max_s`` or the propellant less the reserve (:func:`sortie_budget_kg`); with
    ``survey.sortie`` set, ``path`` is that sortie's. Bad input a one-line ``ConfigError``."""
    s, r = cfg.survey, cfg.survey.region
    faces = region_faces(model, r.box_min_T, r.box_max_T, r.normal_T, r.cone_deg)
    standoff_max = min(0.9, footprint.range_m[1])  # lifted no higher than the stripe still measures
    fill = None
    if s.fill:
        cells = region_cells(model, faces, r.box_min_T, r.box_max_T, s.coverage_cell_mm * 1e-3)
        fill = {"cells": cells, "min_points": s.coverage_min_points, "laser_rate_hz": cfg.laser.rate_hz,
                "ray_step": s.coverage_ray_step, "min_area_m2": s.fill_gap_min_cm2 * 1e-4,
                "roll_max_rad": math.radians(s.fill_roll_max_deg), "cross_track_m": s.fill_cross_track_mm * 1e-3}
    try:
        plan = plan_survey(model, faces, r.box_min_T, r.box_max_T, footprint, standoff_m=s.standoff_m,
                           speed_mps=s.speed_mps, overlap=s.overlap, clearance_m=clearance_m(cfg),
                           standoff_max_m=max(standoff_max, s.standoff_m), start_T=s.start_T,
                           strip_axis_T=s.strip_axis_T, up_T=s.up_T, smooth_m=s.smooth_m, reach_m=s.reach_m,
                           sortie_max_s=s.sortie_max_s, sortie_max_kg=sortie_budget_kg(cfg),
                           kg_of=lambda path: propellant_kg(cfg, path), edge_margin_m=s.edge_margin_mm * 1e-3,
                           overrun_m=s.strip_overrun_mm * 1e-3, fill=fill)
    except SurveyError as e:
        where = f"survey.{e.field}"
        if e.field == "region":
            where += f" (box {list(r.box_min_T)}-{list(r.box_max_T)}, normal_T {r.normal_T}, cone_deg {r.cone_deg:g})"
        raise ConfigError(f"{where}: {e}") from None
    except ValueError as e:
        raise ConfigError(f"survey: {e}") from None
    if s.sortie is not None:
        if s.sortie > len(plan.sorties):
            raise ConfigError(f"survey.sortie = {s.sortie}: the survey has {len(plan.sorties)} sortie(s)")
        plan.path = plan.sorties[s.sortie - 1].path
    return plan


def sortie_budget_kg(cfg: ScenarioConfig) -> float:
    """The propellant one sortie may plan to use [kg]: ``vehicle.propellant_kg`` less
    ``survey.propellant_reserve_pct``."""
    return cfg.vehicle.propellant_kg * (1.0 - cfg.survey.propellant_reserve_pct * 1e-2)


def propellant_kg(cfg: ScenarioConfig, path) -> float:
    """Estimated propellant of flying ``path`` [kg] (:func:`evnav.control.survey.propellant_estimate_kg`)."""
    return propellant_estimate_kg(path, mass_kg=cfg.vehicle.mass_kg, isp_s=cfg.vehicle.isp_s,
                                  rate_kg_s=cfg.survey.propellant_rate_g_per_min * 1e-3 / 60.0)


def seen_share(model: ShapeModel, footprint: LaserFootprint, p_T: np.ndarray, C_TB: np.ndarray) -> np.ndarray:
    """Share of the fan's rays that give a point from each body pose ``(p_T (K, 3), C_TB (K, 3, 3))``."""
    k, _, _ = lit_points(model, footprint, sensor_poses(footprint, p_T, C_TB))
    return np.bincount(k, minlength=len(p_T)) / len(footprint.fan_dirs_S)


def ends_seen(model: ShapeModel, footprint: LaserFootprint, path) -> dict:
    """Share of the fan's rays with a point at the path's start and at its end (where it holds)."""
    p, C = reference_poses(path, np.array([0.0, path.duration_s]))
    share = seen_share(model, footprint, p, C)
    return {"start": float(share[0]), "end": float(share[1])}


@dataclass
class Plan:
    """A scenario's planned path and what is known of it before flight."""

    path: object
    survey: SurveyPlan | None
    coverage: CoveragePrediction | None
    summary: dict


def plan_scenario(cfg: ScenarioConfig, model: ShapeModel, path, footprint: LaserFootprint,
                  survey: SurveyPlan | None) -> Plan:
    """Clearance, ends, propellant and (for a survey) the predicted coverage of ``path``, or, for a
    survey split into sorties (``path`` None), of all its sorties together (times, lengths and
    propellant summed, each sortie listed)."""
    paths = [path] if path is not None else [so.path for so in survey.sorties]
    clear = [float(chord_clearance(model, p.p_T)[0].min()) for p in paths]
    kgs = [propellant_kg(cfg, p) if hasattr(p, "v_mps") else
           cfg.survey.propellant_rate_g_per_min * 1e-3 / 60.0 * p.duration_s for p in paths]
    out = {"scenario": cfg.name, "kind": "survey" if survey else ("legs" if cfg.guidance.legs else "pass"),
           "time_s": float(sum(p.duration_s for p in paths)), "length_m": float(sum(p.length_m for p in paths)),
           "clearance_min_m": min(clear), "clearance_required_m": clearance_m(cfg), "propellant_kg": float(sum(kgs)),
           "gaps": [g.as_dict() for g in (getattr(path, "gaps", []) if path is not None else survey.gaps)],
           "ends_seen_share": ends_seen(model, footprint, paths[0])}
    out["gaps_n"] = len(out["gaps"])
    coverage = None
    if survey is not None:
        s, r = cfg.survey, cfg.survey.region
        cells = survey.cells if survey.cells is not None else region_cells(
            model, region_faces(model, r.box_min_T, r.box_max_T, r.normal_T, r.cone_deg), r.box_min_T, r.box_max_T,
            s.coverage_cell_mm * 1e-3)
        coverage = _coverage(model, paths, footprint, cells, cfg, survey)
        holes = uncovered_patches(cells, coverage.counts >= s.coverage_min_points, s.fill_gap_min_cm2 * 1e-4)
        out["coverage_gaps"] = [{"centre_T": [round(float(x), 4) for x in h.centre_T],
                                 "area_cm2": round(h.area_m2 * 1e4, 2)} for h in holes]
        out["coverage_gaps_n"] = len(holes)
        out["fill"] = {"enabled": s.fill, "passes": [f.as_dict() for f in survey.fills],
                       "time_s": survey.fill_time_s, "propellant_kg": survey.fill_kg,
                       "patches_before": [{"centre_T": [round(float(x), 4) for x in h.centre_T],
                                           "area_cm2": round(h.area_m2 * 1e4, 2)} for h in survey.patches]}
        out.update({"strips": survey.strips, "strips_planned": survey.strips_planned, "swath_m": survey.swath_m,
                    "strip_spacing_m": survey.spacing_m, "region_area_m2": float(cells.area_m2.sum()),
                    "expected_coverage_pct": 100.0 * coverage.share, "strip_axis_T": survey.strip_axis_T.tolist(),
                    "up_T": survey.up_T.tolist()})
        out["sortie_budget"] = {"time_s": s.sortie_max_s, "propellant_kg": sortie_budget_kg(cfg),
                                "reserve_pct": s.propellant_reserve_pct}
        flown = survey.sorties if path is None else [so for so in survey.sorties if so.path is path]
        out["sorties_n"] = len(survey.sorties)
        out["sorties"] = [{"sortie": so.index, "time_s": so.time_s, "length_m": so.path.length_m,
                           "propellant_kg": propellant_kg(cfg, so.path), "strips": so.strips,
                           "start_T": so.path.p_T[0].tolist(), "clearance_min_m": so.path.clearance_min_m,
                           "ends_seen_share": ends_seen(model, footprint, so.path) if path is None else out["ends_seen_share"]}
                          for so in flown]
    if cfg.duration_s < max(p.duration_s for p in paths):
        what = "the path" if path is not None else "the longest sortie"
        out["note"] = (f"duration_s = {cfg.duration_s:g} s ends the flight before {what} "
                       f"({max(p.duration_s for p in paths):.0f} s)")
    return Plan(path, survey, coverage, out)


def _coverage(model, paths, footprint, cells, cfg, survey=None) -> CoveragePrediction:
    """The predicted coverage of flying every one of ``paths`` (the points of all, counted together); a
    survey's path whose strips the planner predicted (``survey.base_coverage``) adds the rest's."""
    s = cfg.survey
    base = survey.base_coverage if survey is not None else None
    # the strips were predicted by the planner: only the rest (the fill-in passes and their pivots)
    if len(paths) == 1 and base is not None and len(survey.sorties) == 1 and survey.path is paths[0]:
        rest = predict_coverage(model, paths[0], footprint, cells, min_points=s.coverage_min_points,
                                laser_rate_hz=cfg.laser.rate_hz, ray_step=s.coverage_ray_step,
                                t_from_s=survey.base_duration_s)
        return add_coverage(base, rest)
    each = [predict_coverage(model, p, footprint, cells, min_points=s.coverage_min_points,
                             laser_rate_hz=cfg.laser.rate_hz, ray_step=s.coverage_ray_step) for p in paths]
    if len(each) == 1:
        return each[0]
    pts = np.vstack([c.points_T for c in each])
    share, counts = covered_share(pts, each[0].weight, cells, s.coverage_min_points)
    return CoveragePrediction(share, counts, cells, pts, each[0].weight, sum(c.poses for c in each), s.coverage_min_points)


def write_plan(cfg: ScenarioConfig, out_dir: Path) -> Plan:
    """``evnav plan``: the scenario's path and predictions into the results folder ``out_dir``
    (written to a temporary folder and renamed when complete)."""
    from evnav.sim.build import laser_footprint, laser_rig, planned_path, sensor_mount, target_model

    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ConfigError(f"--out {str(out_dir)!r} exists and is not empty; choose a new folder")
    tmp = make_temp_dir(out_dir)
    try:
        wall0 = time.perf_counter()
        model, builtin = target_model(cfg)
        rig = laser_rig(cfg)
        fp = laser_footprint(rig, sensor_mount(rig))
        if cfg.survey.region is not None:  # a survey of several sorties too
            survey = survey_from_config(cfg, model, fp)
            path = survey.path
        else:
            path, survey = planned_path(cfg, model, builtin, fp)
        plan = plan_scenario(cfg, model, path, fp, survey)
        plan.summary["wall_time_s"] = time.perf_counter() - wall0
        if path is not None:
            _write_path_csv(path, tmp / "path.csv")
        else:
            for so in survey.sorties:
                _write_path_csv(so.path, tmp / f"path-sortie{so.index}.csv")
        if plan.coverage is not None:
            _coverage_png(plan, tmp / "coverage.png")
        (tmp / "plan.json").write_text(json.dumps(nan_to_null(plan.summary), indent=2, allow_nan=False) + "\n")
        publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return plan


def _write_path_csv(path, dest: Path, step_s: float = 1.0) -> None:
    """The reference every ``step_s`` [s]: time, position in T, velocity, attitude (rotation vector)."""
    from scipy.spatial.transform import Rotation

    t = np.append(np.arange(0.0, path.duration_s, step_s), path.duration_s)
    rows = []
    for x in t:
        p, v, C = path.reference(x)
        rows.append([x, *p, *v, *np.degrees(Rotation.from_matrix(C).as_rotvec())])
    header = "t_s,x_T_m,y_T_m,z_T_m,vx_T_mps,vy_T_mps,vz_T_mps,rotvec_TR_x_deg,rotvec_TR_y_deg,rotvec_TR_z_deg"
    np.savetxt(dest, np.array(rows), delimiter=",", header=header, comments="", fmt="%.6f")


def _coverage_png(plan: Plan, dest: Path) -> None:
    """The region's cells, covered or not, in the survey's frame (across vs along the strips)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cov, s = plan.coverage, plan.survey
    c = cell_centres(cov.cells.codes, cov.cells.cell_m)
    o = c.mean(axis=0)
    across = np.cross(s.strip_axis_T, s.up_T)
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    ok = cov.counts >= cov.min_points
    ax.scatter((c[ok] - o) @ across, (c[ok] - o) @ s.strip_axis_T, s=1, c="tab:green", marker="s", linewidths=0,
               label="covered")
    ax.scatter((c[~ok] - o) @ across, (c[~ok] - o) @ s.strip_axis_T, s=2, c="tab:red", marker="s", linewidths=0,
               label="not covered")
    for k, so in enumerate([plan.path] if plan.path is not None else [so.path for so in s.sorties]):
        p = so.p_T
        ax.plot((p - o) @ across, (p - o) @ s.strip_axis_T, "-", c="k" if plan.path is not None else f"C{k % 10}",
                lw=0.5, label="path (body centre)" if plan.path is not None else f"sortie {k + 1}")
    for g in plan.survey.gaps:
        ends = (np.array([g.start_T, g.end_T]) - o)
        ax.plot(ends @ across, ends @ s.strip_axis_T, "r-", lw=2)
    ax.set_aspect("equal")
    ax.set_xlabel("across the strips [m]")
    ax.set_ylabel("along the strips [m]")
    ax.set_title(f"{plan.summary['scenario']}: predicted coverage {plan.summary['expected_coverage_pct']:.1f} % "
                 f"({s.strips} strips, {plan.summary['time_s']:.0f} s, {len(s.sorties)} sortie(s), {len(s.gaps)} gaps)")
    ax.legend(loc="upper right", markerscale=6, fontsize=8)
    fig.tight_layout()
    fig.savefig(dest)
    plt.close(fig)
