"""``evnav campaign``: every seed of a scenario a task on a Dask cluster, resumable, with pooled results.

- The cluster: by default a ``LocalCluster`` of one single-threaded worker process per core, every
  socket of it (scheduler, nannies, workers) on 127.0.0.1 and no dashboard; or an existing scheduler
  by its address (``tcp://`` or ``tls://``, Dask's security settings from its config: docs/campaigns.md).
  A scheduler runs whatever pickled code it is sent: reaching a remote one is the user's choice.
- One thread each: a worker process runs one run at a time on one core, BLAS and OpenMP limited to one
  thread (set before the worker starts) and Open3D's queries to one thread (set in the task).
- Each run is :func:`evnav.sim.run.run`, as ``evnav simulate`` flies it, into ``OUT/runs/s<seed>``
  (written to a temporary folder and renamed when complete). Started again with the same command, a
  campaign skips the complete runs (:mod:`evnav.sim.campaign_folder`) and flies the rest.
- A run that raises is a failed row; its traceback goes to ``OUT/campaign.log``.
- Then ``campaign.csv``, ``campaign.json`` (:mod:`evnav.sim.campaign_results`) and ``report.html``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from evnav.config import ScenarioConfig, override, parse_config
from evnav.sim.campaign_folder import CampaignFolder, write_atomic
from evnav.sim.run import resolve_scenario
from evnav.sim.verdict import diverged, limits, violations

CONNECT_TIMEOUT_S = 5.0  # an unreachable scheduler is one line within 10 s (with the imports)
ONE_THREAD = {"OMP_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1, "MKL_NUM_THREADS": 1}
_SEEDS = re.compile(r"\d+(-\d+)?")


class CampaignError(ValueError):
    """Bad campaign input (seeds, scheduler, workers): the message is one line."""


@dataclass
class CampaignResult:
    out_dir: Path
    runs: list[dict]  # seed, status, violations, diverged, folder, summary, has_report
    pooled: dict
    skipped: list[int]
    wall_time_s: float


def parse_seeds(text: str) -> list[int]:
    """``"1-5,8"`` -> ``[1, 2, 3, 4, 5, 8]``; anything else is one line naming the bad part."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not _SEEDS.fullmatch(part):
            raise CampaignError(f"--seeds {text!r}: {part!r} is not a seed or a range like 1-100")
        a, _, b = part.partition("-")
        lo, hi = int(a), int(b or a)
        if hi < lo:
            raise CampaignError(f"--seeds {text!r}: range {part!r} runs backwards")
        if hi - lo >= 100_000:
            raise CampaignError(f"--seeds {text!r}: range {part!r} holds more than 100000 seeds")
        seeds += range(lo, hi + 1)
    seen: set[int] = set()
    for s in seeds:
        if s in seen:
            raise CampaignError(f"--seeds {text!r}: seed {s} given twice")
        seen.add(s)
    return seeds


def fly(cfg_data: dict, run_dir: str, plots: bool, report: bool) -> dict:
    """The task: one run into ``run_dir``; never raises (a failure comes back with its traceback)."""
    t0 = time.perf_counter()
    try:
        from evnav.geometry import shape
        from evnav.sim.run import run
        from evnav.sim.trace import trace

        shape.set_max_threads(1)  # one core per worker: Open3D's large queries too
        cfg = parse_config(cfg_data, f"campaign run {run_dir}")
        r = run(cfg, out_dir=Path(run_dir), plots=plots, report=report)
        return {"ok": True, "summary": r.summary, "trace": trace(r.log), "task_s": time.perf_counter() - t0}
    except Exception:
        return {"ok": False, "error": traceback.format_exc(), "task_s": time.perf_counter() - t0}


def _evnav_version() -> str:
    from importlib.metadata import version

    return version("evnav")


@contextmanager
def dask_client(scheduler: str | None, workers: int | None, n_tasks: int):
    """A ``distributed.Client``: of a new loopback-only ``LocalCluster`` (``workers`` single-threaded
    processes, default one per core, at most one per task), or connected to ``scheduler``."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise CampaignError(f"--scheduler {scheduler!r}: cannot reach the Dask scheduler ({why})") from None
        try:
            versions = set(client.run(_evnav_version).values())
            if versions and versions != {_evnav_version()}:
                raise CampaignError(f"--scheduler {scheduler!r}: workers run evnav {sorted(versions)}, "
                                    f"this is {_evnav_version()}")
            yield client
        finally:
            client.close()
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = workers if workers is not None else cores
    env = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **ONE_THREAD}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
        cluster = LocalCluster(n_workers=max(1, min(n, n_tasks)), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, scheduler_port=0,
                               silence_logs=logging.ERROR)
    try:
        with Client(cluster, set_as_default=False) as client:
            yield client
    finally:
        cluster.close()


def run_campaign(scenario: str | None, seeds: list[int], overrides: dict | None = None, *, out: Path | None = None,
                 workers: int | None = None, scheduler: str | None = None, plots: bool = False,
                 run_reports: bool = True, progress: bool = True) -> CampaignResult:
    """Fly ``seeds`` of ``scenario`` (with ``overrides``) as Dask tasks into ``out`` (default
    ``campaigns/<scenario>``), skipping complete runs; write campaign.csv, campaign.json, report.html."""
    wall0 = time.perf_counter()
    if not seeds:
        raise CampaignError("--seeds: no seeds given")
    if scheduler is not None and workers is not None:
        raise CampaignError("--workers sizes the local cluster; an existing scheduler has its own workers")
    if workers is not None and workers < 1:
        raise CampaignError(f"--workers {workers}: needs at least one worker")
    if "seed" in (overrides or {}):
        raise CampaignError("--set seed: a campaign's seeds are given with --seeds")
    base = resolve_scenario(scenario, overrides)
    if base.target.file is not None:  # workers may run elsewhere: an absolute path
        base = override(base, {"target.file": str(Path(base.target.file).resolve())})
    cfgs = {s: override(base, {"seed": s}) for s in seeds}
    folder = CampaignFolder(out if out is not None else Path("campaigns") / base.name)
    lim = limits(base.bounds)
    with folder.locked():
        folder.claim(base)
        stale = folder.clean_stale()
        done = {s: folder.completed(cfgs[s]) for s in seeds}
        todo = [s for s in seeds if done[s] is None]
        folder.log(f"campaign {base.name}: {len(seeds)} seeds {seeds[0]}..{seeds[-1]}, {len(seeds) - len(todo)} "
                   f"complete, {len(todo)} to fly on {scheduler or 'a local cluster'}"
                   + (f"; removed unfinished {', '.join(stale)}" if stale else ""))
        results = fly_all(folder, {s: cfgs[s] for s in todo}, scheduler, workers, plots, run_reports, progress)
        from evnav.sim.campaign_results import csv_text, pooled  # scipy: after the scheduler answered

        runs, traces = _collect(folder, seeds, done, results, base)
        pool = pooled(runs, traces, lim)
        wall = time.perf_counter() - wall0
        task_s = {s: r["task_s"] for s, r in results.items()}
        pool["timing"] = {"wall_time_s": wall, "flown": len(todo), "task_s": task_s,
                          "task_s_sum": sum(v for v in task_s.values() if v is not None), "scheduler": scheduler or "local"}
        pool = {"scenario": base.name, "seeds": seeds, **pool}
        write_atomic(folder.out / "campaign.csv", csv_text(runs))
        write_atomic(folder.out / "campaign.json", json.dumps(pool, indent=1) + "\n")
        _report(folder, base, runs, traces, pool, lim)
        folder.log(f"campaign {base.name}: {len(runs) - len(pool['failed'])} runs complete, {len(pool['failed'])} "
                   f"failed, {pool['bounds']['runs_meeting']} meet the bounds; {wall:.1f} s")
    return CampaignResult(folder.out, runs, pool, [s for s in seeds if done[s] is not None], wall)


def fly_all(folder: CampaignFolder, cfgs: dict[int, ScenarioConfig], scheduler, workers, plots, run_reports,
             progress, what: str = "seed") -> dict[int, dict]:
    """Submit every run (keyed by seed, or by sortie: ``what``); gather as they finish, logging each;
    Ctrl-C cancels what is still queued."""
    if not cfgs:
        return {}
    from distributed import as_completed

    results: dict[int, dict] = {}
    with dask_client(scheduler, workers, len(cfgs)) as client, _bar(progress, len(cfgs)) as bar:
        futures = {client.submit(fly, cfg.model_dump(mode="json"), str(folder.run_dir(s)), plots, run_reports,
                                 key=f"evnav-run-{folder.prefix}{s}-{time.time_ns()}", pure=False): s
                   for s, cfg in cfgs.items()}
        failed = 0
        try:
            for fut in as_completed(futures, loop=client.loop):
                s = futures[fut]
                try:
                    r = fut.result()
                except Exception:  # the worker itself died (memory, a crash): the run failed
                    r = {"ok": False, "error": traceback.format_exc(), "task_s": None}
                results[s] = r
                if r["ok"]:
                    folder.log(f"{what} {s}: done in {r['task_s']:.1f} s ({folder.run_dir(s).name})")
                else:
                    failed += 1
                    took = "" if r["task_s"] is None else f" after {r['task_s']:.1f} s"
                    folder.log(f"{what} {s}: FAILED{took}\n{r['error']}")
                bar(failed)
        except BaseException:
            client.cancel(list(futures))
            raise
    return results


@contextmanager
def _bar(show: bool, total: int):
    """A Rich progress bar of runs done, failed and the time left; yields ``advance(failed)``."""
    if not show:
        yield lambda failed: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(), TextColumn("runs, {task.fields[failed]} failed"),
                  TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn()) as p:
        task = p.add_task("campaign", total=total, failed=0)
        yield lambda failed: p.update(task, advance=1, failed=failed)


def _collect(folder, seeds, done, results, base):
    """One row per seed (complete before, flown now, or failed) and the traces of those that flew."""
    from evnav.sim.trace import trace_of_folder

    runs, traces = [], {}
    for s in seeds:
        d = folder.run_dir(s)
        row = {"seed": s, "folder": str(d.relative_to(folder.out)), "summary": None, "violations": [],
               "diverged": False, "status": "failed", "has_report": False}
        if done[s] is not None:
            row["summary"], traces[s] = done[s], trace_of_folder(d)
        elif results[s]["ok"]:
            row["summary"], traces[s] = results[s]["summary"], results[s]["trace"]
        if row["summary"] is not None:
            row["status"] = "ok"
            row["violations"] = violations(row["summary"], base.bounds)
            row["diverged"] = diverged(row["violations"])
            row["has_report"] = (d / "report.html").is_file()
        runs.append(row)
    return runs, traces


def _report(folder, base, runs, traces, pool, lim) -> None:
    from evnav.report.html import campaign_page

    title = f"evnav campaign: {base.name}, {len(runs)} seeds, {base.duration_s:g} s"
    campaign_page(folder.out / "report.html", title, runs, traces, pool, lim)

