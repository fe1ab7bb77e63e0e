"""``evnav survey``: a survey split into sorties, each a campaign task, merged into one product
(docs/survey.md, sec. 9).

- The plan (:func:`evnav.sim.plan.survey_from_config`) splits the survey's strips into sorties within
  ``survey.sortie_max_s`` and the propellant less the reserve. Sortie K is the scenario with
  ``survey.sortie = K`` and ``duration_s`` its planned time (at most the scenario's ``duration_s``,
  which so caps every sortie: a short test flight), the scenario's seed for all: one world (as-built
  surface, damage) flown K times, each sortie from its own start.
- Each sortie is :func:`evnav.sim.campaign.fly` on Dask, into ``OUT/runs/k0001`` ..., as a campaign's
  seeds are (:mod:`evnav.sim.campaign_folder`: resumable, a different config in the folder refused).
  A sortie's run also writes ``inspection/points.npz``, its placed points.
- Merge, as if flown by one vehicle: the placed points of all sorties (times shifted by the sorties
  flown before) into one :func:`evnav.inspection.product.build_product` over the survey region: one
  coverage map, gap list, detection list and summary in ``OUT/inspection/`` and ``OUT/survey.json``.
  The navigator's poses stay per sortie (each run's own folder).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from evnav.config import ScenarioConfig, override
from evnav.sim.campaign import CampaignError, fly_all
from evnav.sim.campaign_folder import CampaignFolder, write_atomic
from evnav.sim.run import resolve_scenario


@dataclass
class SurveyResult:
    out_dir: Path
    summary: dict  # survey.json: the sorties and the merged inspection
    skipped: list[int]  # sorties complete before
    failed: list[int]
    wall_time_s: float
    product: object = None  # the merged evnav.inspection.product.InspectionResult (None if a sortie failed)


def sortie_configs(base: ScenarioConfig, model=None) -> tuple[dict[int, ScenarioConfig], dict[int, dict]]:
    """The config of every sortie of ``base``'s survey and what the plan says of each (time, propellant,
    strips); ``model`` the shape model (None: loaded from ``base``)."""
    from evnav.inspection.factory import strip_times
    from evnav.sim.build import laser_footprint, laser_rig, sensor_mount, target_model
    from evnav.sim.plan import propellant_kg, survey_from_config

    if model is None:
        model, _ = target_model(base)
    rig = laser_rig(base)
    plan = survey_from_config(base, model, laser_footprint(rig, sensor_mount(rig)))
    cfgs, planned = {}, {}
    for so in plan.sorties:
        flown_s = min(float(base.duration_s), float(math.ceil(so.time_s)))
        cfgs[so.index] = override(base, {"survey.sortie": so.index, "duration_s": flown_s})
        planned[so.index] = {"time_s": so.time_s, "propellant_kg": propellant_kg(base, so.path), "strips": so.strips,
                             "start_T": so.path.p_T[0].tolist(), "clearance_min_m": so.path.clearance_min_m,
                             "strip_starts_s": strip_times(so.path.pieces)}
    return cfgs, planned


def fly_survey(scenario: str | None, overrides: dict | None = None, *, out: Path | None = None,
               workers: int | None = None, scheduler: str | None = None, plots: bool = False,
               run_reports: bool = True, progress: bool = True) -> SurveyResult:
    """Fly every sortie of ``scenario``'s survey as Dask tasks into ``out`` (default ``surveys/<scenario>``),
    skipping complete ones, and merge their inspection products (module docstring)."""
    wall0 = time.perf_counter()
    if scheduler is not None and workers is not None:
        raise CampaignError("--workers sizes the local cluster; an existing scheduler has its own workers")
    if workers is not None and workers < 1:
        raise CampaignError(f"--workers {workers}: needs at least one worker")
    base = resolve_scenario(scenario, overrides)
    if base.survey.region is None:
        raise CampaignError(f"scenario {base.name!r} has no survey.region to split into sorties")
    if base.survey.sortie is not None:
        raise CampaignError("--set survey.sortie: evnav survey flies every sortie (evnav simulate flies one)")
    if base.inspection.enabled is False:
        raise CampaignError("--set inspection.enabled=false: evnav survey merges the sorties' inspection products")
    if base.target.file is not None:  # workers may run elsewhere: an absolute path
        base = override(base, {"target.file": str(Path(base.target.file).resolve())})
    from evnav.sim.build import random_streams, world_target

    model, surface, _, damage = world_target(base, random_streams(base.seed)[0])
    cfgs, planned = sortie_configs(base, model)
    folder = CampaignFolder(out if out is not None else Path("surveys") / base.name, prefix="k")
    with folder.locked():
        folder.claim(base)
        stale = folder.clean_stale()
        done = {k: folder.completed(c, key=k) for k, c in cfgs.items()}
        todo = [k for k in cfgs if done[k] is None]
        folder.log(f"survey {base.name}: {len(cfgs)} sorties, {len(cfgs) - len(todo)} complete, {len(todo)} to fly "
                   f"on {scheduler or 'a local cluster'}" + (f"; removed unfinished {', '.join(stale)}" if stale else ""))
        results = fly_all(folder, {k: cfgs[k] for k in todo}, scheduler, workers, plots, run_reports, progress,
                           what="sortie")
        summaries = {k: done[k] if done[k] is not None else results[k].get("summary") for k in cfgs}
        failed = [k for k in cfgs if summaries[k] is None]
        rows = [_row(k, folder, planned[k], summaries[k]) for k in cfgs]
        out_summary = {"scenario": base.name, "seed": base.seed, "sorties_n": len(cfgs), "sorties": rows,
                       "failed": failed}
        product = None
        if not failed:
            product = merge_sorties(base, model, [folder.run_dir(k) for k in cfgs],
                                    [float(summaries[k]["duration_s"]) for k in cfgs],
                                    [planned[k]["strip_starts_s"] for k in cfgs])
            ins = dict(product.summary)
            ins.update(survey_time_s=sum(float(summaries[k]["duration_s"]) for k in cfgs),
                       propellant_kg=sum(summaries[k]["control"]["propellant_kg"] for k in cfgs),
                       keepout_events=sum(summaries[k]["control"]["keepout_events"] for k in cfgs))
            if damage and ins["region_area_m2"] > 0.0:  # the merged product judged against the world's damage
                from evnav.sim.run import score

                ins.update(score(product, surface, damage))
            out_summary["inspection"] = ins
            _write_product(folder.out / "inspection", product, damage, plots)
        write_atomic(folder.out / "survey.json", json.dumps(_plain(out_summary), indent=1) + "\n")
        wall = time.perf_counter() - wall0
        folder.log(f"survey {base.name}: {len(cfgs) - len(failed)} of {len(cfgs)} sorties complete"
                   + (f", merged: coverage {out_summary['inspection']['coverage_pct']:.2f} %" if product else
                      f"; not merged (sorties {', '.join(map(str, failed))} failed)") + f"; {wall:.1f} s")
    return SurveyResult(folder.out, out_summary, [k for k in cfgs if done[k] is not None], failed, wall, product)


def merge_sorties(cfg: ScenarioConfig, model, run_dirs: list[Path], durations_s: list[float],
                  strip_starts_s: list[list[float]] | None = None):
    """One inspection product of the sorties' placed points (``run_dirs``' ``inspection/points.npz``,
    before strip registration), each sortie's times shifted by the ``durations_s`` [s] of those before it.
    With ``strip_starts_s`` (each sortie's strip start times [s], its own clock) every strip is registered
    to those before it, across sorties too, as if one vehicle had flown them all (:func:`merged_strip_starts`)."""
    from dataclasses import replace

    from evnav.inspection.factory import inspection_params, inspection_region
    from evnav.inspection.files import read_points_npz
    from evnav.inspection.product import build_product, concat_points
    from evnav.sim.build import laser_rig

    parts, n_prof, n_unpl, t0 = [], 0, 0, 0.0
    for d, dur in zip(run_dirs, durations_s, strict=True):
        pts, n, u = read_points_npz(Path(d) / "inspection" / "points.npz")
        parts.append(replace(pts, t=pts.t + t0))
        n_prof, n_unpl, t0 = n_prof + n, n_unpl + u, t0 + dur
    rig = laser_rig(cfg)
    params = inspection_params(cfg.inspection, (rig.range_min_m, rig.range_max_m))
    starts = None if strip_starts_s is None else merged_strip_starts(strip_starts_s, durations_s)
    return build_product(model, params, inspection_region(cfg.survey.region), concat_points(parts), n_prof, n_unpl,
                         starts)


def merged_strip_starts(strip_starts_s: list[list[float]], durations_s: list[float]) -> list[float] | None:
    """The strip start times [s] on the merged clock (each sortie's shifted by the ``durations_s`` [s] of
    those before it); a later sortie's first strip starts at the sortie's start, so its approach goes with
    its first strip, as in its own flight (:func:`evnav.inspection.strips.strip_labels`), not with the
    sortie before. None with fewer than two strips."""
    out, t0 = [], 0.0
    for k, (starts, dur) in enumerate(zip(strip_starts_s, durations_s, strict=True)):
        s = sorted(float(a) for a in starts)
        if s and k > 0:
            s[0] = 0.0
        out += [t0 + a for a in s if a < dur]  # a strip the capped sortie never reached has no points
        t0 += dur
    return out if len(out) > 1 else None


def _row(k: int, folder: CampaignFolder, planned: dict, summary: dict | None) -> dict:
    row = {"sortie": k, "folder": str(folder.run_dir(k).relative_to(folder.out)), "status": "failed",
           "planned_time_s": planned["time_s"], "planned_propellant_kg": planned["propellant_kg"],
           "strips": planned["strips"], "start_T": planned["start_T"]}
    if summary is not None:
        c, n, i = summary["control"], summary["nav"], summary.get("inspection", {})
        row.update(status="ok", time_s=summary["duration_s"], propellant_kg=c["propellant_kg"],
                   clearance_min_m=c.get("clearance_min_m"), keepout_events=c["keepout_events"],
                   pos_err_rms_m=n["pos_err_rms_m"], coverage_pct=i.get("coverage_pct"))
    return row


def _write_product(dest: Path, product, damage, plots: bool) -> None:
    """The merged product's files into ``dest``, replacing an earlier merge only once complete."""
    from evnav.report.inspection import write_product

    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        write_product(product, tmp, truth=damage, plots=plots)
        if dest.exists():
            shutil.rmtree(dest)
        tmp.rename(dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _plain(x):
    """NaN and infinities as null (strict JSON)."""
    from evnav.atomic import nan_to_null

    return nan_to_null(x)
