"""``run()``: one closed-loop simulation from a config to a complete results folder.

The command line and the scenario tests call this same function. Results are written into a temporary
folder beside the destination and renamed when everything is written, so a failed or interrupted run
leaves nothing half-done and never touches an existing folder.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from datetime import datetime
from importlib import resources
from pathlib import Path

from evnav.atomic import make_temp_dir, nan_to_null, publish
from evnav.config import ConfigError, ScenarioConfig, dump_config, load_config, override, parse_config


@dataclass
class RunResult:
    summary: dict
    out_dir: Path | None
    log: dict


def shipped_scenarios() -> dict[str, ScenarioConfig]:
    """The scenarios in ``evnav/scenarios/*.yaml`` by name."""
    out = {}
    for f in sorted(resources.files("evnav").joinpath("scenarios").iterdir(), key=lambda p: p.name):
        if f.name.endswith(".yaml"):
            with resources.as_file(f) as path:
                cfg = load_config(path)
            out[cfg.name] = cfg
    return out


def resolve_scenario(scenario: str | None, overrides: dict | None = None) -> ScenarioConfig:
    """A scenario YAML path, a shipped scenario's name, or None for the default mission."""
    if scenario is None:
        cfg = parse_config({}, "default scenario")
    elif Path(scenario).suffix in (".yaml", ".yml") or Path(scenario).exists():
        cfg = load_config(Path(scenario))
    else:
        known = shipped_scenarios()
        if scenario not in known:
            raise ConfigError(f"unknown scenario {scenario!r}: not a file, and not one of {', '.join(known)}")
        cfg = known[scenario]
    if overrides:
        cfg = override(cfg, overrides)
    if cfg.target.file is not None and not Path(cfg.target.file).is_file():
        raise ConfigError(f"target.file: no such mesh file {str(cfg.target.file)!r}")
    return cfg


def _default_out(cfg: ScenarioConfig) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{cfg.name}-s{cfg.seed}"


def write_report(folder: Path, log, summary: dict, cfg: ScenarioConfig, product=None) -> Path:
    """``folder/report.html`` of one run or replay with truth (``log`` holds the ``err`` and ``truth``
    channels), judged against ``cfg.bounds``; it embeds the maps of ``product`` (an
    :class:`~evnav.inspection.product.InspectionResult`) from ``folder/inspection``."""
    from evnav.report.html import run_page
    from evnav.report.inspection_page import sections
    from evnav.sim.trace import trace
    from evnav.sim.verdict import limits, violations

    insp = sections(summary, folder / "inspection", product.gaps) if product is not None else []
    return run_page(folder / "report.html", trace(log), summary, limits(cfg.bounds), violations(summary, cfg.bounds), insp)


def run(cfg: ScenarioConfig, out_dir: Path | None = None, *, progress: bool = False, plots: bool = True,
        report: bool = True, write: bool = True) -> RunResult:
    """Fly the scenario in closed loop; write config, time series, PNG plots (``plots``), the HTML page
    (``report``: ``report.html``, judged against the scenario's bounds) and summary to ``out_dir``
    (and ``recording.mcap``, streamed during the flight, with ``cfg.recording.enabled``).

    The results folder is reserved (a temporary folder beside it, :mod:`evnav.atomic`) before the
    flight, so a folder that cannot be written fails at once; it is renamed when complete."""
    if not write:
        return _fly(cfg, progress, None)[0]
    out_dir = Path(out_dir) if out_dir is not None else _default_out(cfg)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ConfigError(f"--out {str(out_dir)!r} exists and is not empty; choose a new folder")
    tmp = make_temp_dir(out_dir)  # before flying: an unwritable folder fails now, not after the run
    try:
        result, outcome, setup = _fly(cfg, progress, tmp)
        log, summary = result.log, result.summary
        (tmp / "config.yaml").write_text(dump_config(cfg))
        outcome.recorder.set_attr("config_yaml", dump_config(cfg))
        outcome.recorder.write(tmp / "timeseries.h5")
        if plots:
            from evnav.report.plots import make_plots

            make_plots(log, tmp)
        if setup.damage:
            from evnav.sim.damage import write_truth

            write_truth(setup.damage, tmp / "inspection" / "damage_truth.csv")
        if outcome.inspection is not None:
            from evnav.report.inspection import write_product

            write_product(outcome.inspection, tmp / "inspection", truth=setup.damage, plots=plots)
            if cfg.survey.sortie is not None:  # a sortie of a split survey: its points, to merge (evnav survey)
                from evnav.inspection.files import write_points_npz

                s_ins = summary["inspection"]
                write_points_npz(tmp / "inspection" / "points.npz", outcome.placed_points, s_ins["profiles_n"],
                                 s_ins["profiles_unplaced"])
        if report:  # after the inspection product: the page embeds its maps
            write_report(tmp, log, summary, cfg, outcome.inspection)
        (tmp / "summary.json").write_text(json.dumps(nan_to_null(summary), indent=2, allow_nan=False) + "\n")
        publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return RunResult(summary, out_dir, log)


def _fly(cfg: ScenarioConfig, progress: bool, tmp: Path | None):
    """Build and fly the scenario, streaming the time series (and the recording, if enabled) into the
    results folder ``tmp`` if given: the result (no folder yet) and the loop's outcome."""
    from evnav.sim.build import build
    from evnav.sim.log import Recorder
    from evnav.sim.loop import closed_loop
    from evnav.sim.summary import summarize

    setup = build(cfg)
    if cfg.smoother.enabled:  # the smoother's record of the filter (changes nothing in the estimate)
        setup.navigator.ekf.record_history(cfg.smoother.epoch_s)
    tap = None
    if tmp is not None and cfg.recording.enabled:
        from evnav.sim.record import SimRecording

        tap = SimRecording(tmp / "recording.mcap", setup, cfg)
    # the time series stream into the results folder as they come: memory stays bounded
    recorder = Recorder(stream_to=tmp / "timeseries.h5") if tmp is not None else None
    inspector = None
    from evnav.inspection.factory import build_inspector, enabled, strip_starts

    if enabled(cfg):
        inspector = build_inspector(cfg.inspection, setup.model, setup.T_OT, setup.navigator.T_BS,
                                    (setup.rig.range_min_m, setup.rig.range_max_m), cfg.survey.region,
                                    strip_starts(getattr(setup.path, "pieces", ())))
    wall0 = time.perf_counter()
    outcome = closed_loop(setup, cfg.duration_s, progress=progress, tap=tap, recorder=recorder, inspector=inspector)
    wall = time.perf_counter() - wall0
    if tap is not None:
        tap.close()
    log = outcome.recorder.to_log()
    summary = summarize(
        log, duration_s=cfg.duration_s, seed=cfg.seed, wall_time_s=wall, scenario=cfg.name,
        propellant_kg=outcome.propellant_kg, delta_v_mps=outcome.delta_v_mps,
        clearance_min_m=outcome.clearance_min_m, keepout_events=len(outcome.keepout_events),
    )
    if cfg.smoother.enabled:
        from evnav.nav.smoother import smooth
        from evnav.sim.smoothed import smoothed_errors

        ekf = setup.navigator.ekf
        ekf.close_history()
        if len(ekf.history.epochs) >= 2:  # a flight shorter than an epoch has nothing to smooth
            track = smooth(ekf.history, cut_at_acquisitions=cfg.smoother.cut_at_acquisitions)
            summary["nav"].update(smoothed_errors(track, log["truth"], duration_s=cfg.duration_s))
    if setup.damage:
        from evnav.sim.damage import damage_summary

        summary["damage"] = damage_summary(setup.damage)
        outcome.recorder.set_attr("damage_defects_n", len(setup.damage))
    if inspector is not None:
        wall1 = time.perf_counter()
        outcome.inspection = inspector.finish()
        if cfg.survey.sortie is not None:  # evnav survey registers the merged sorties' strips itself
            outcome.placed_points = inspector.placer.points()
        summary["inspection"] = dict(outcome.inspection.summary, wall_time_s=time.perf_counter() - wall1)
        ctl = summary["control"]  # what the survey cost and how often it had to back off
        summary["inspection"].update(survey_time_s=float(cfg.duration_s), propellant_kg=ctl["propellant_kg"],
                                     keepout_events=ctl["keepout_events"])
        if setup.damage and summary["inspection"]["region_area_m2"] > 0.0:  # the product judged against the truth
            summary["inspection"].update(score(outcome.inspection, setup.asbuilt, setup.damage))
    return RunResult(summary, None, log), outcome, setup


def score(res, asbuilt, damage) -> dict:
    """The world's scores of an inspection product (:mod:`evnav.sim.inspection_score`): detections
    against the damage truth, the as-built map against the true smooth deviation at covered cells."""
    import numpy as np

    from evnav.sim.inspection_score import asbuilt_truth, defects_tested, score_inspection

    cov = res.map.covered & np.isfinite(res.asbuilt_m)
    true_m = asbuilt_truth(asbuilt, res.grid.centre_T[cov], res.grid.normal_T[cov], damage)
    tested = None if res.tested is None else defects_tested(
        [d.centre_T for d in damage], res.grid.centre_T, res.grid.size_m, res.tested)
    return score_inspection(res.detections, damage, float(res.grid.area_m2.sum()), res.asbuilt_m[cov], true_m,
                            tested=tested)
