"""Command line: ``evnav simulate``, ``evnav plan``, ``evnav campaign``, ``evnav replay``, ``evnav scenarios``,
``evnav sensor ...``.

The CLI only parses arguments and calls the pipeline; every error from bad input becomes one line on
stderr and a non-zero exit (``main``), never a traceback.
"""

from __future__ import annotations

import importlib
import signal
import socket
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlsplit

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from evnav.sensor_cli import app as sensor_app

try:  # typer >= 0.22 carries its own copy of click; older typer raises click's exceptions
    from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError
except ImportError:  # pragma: no cover
    from click.exceptions import ClickException, UsageError

    class NoArgsIsHelpError(UsageError):  # click < 8.2 prints the help and exits 0 itself
        pass

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="evnav: navigation and control of a free-flying inspection vehicle over a large spacecraft.",
)
app.add_typer(sensor_app, name="sensor", help="Line-laser rig: synthesize, calibrate and evaluate from images.")


@contextmanager
def interrupts_deferred():
    """Hold a Ctrl-C back until the block ends, then raise it (KeyboardInterrupt).

    A Ctrl-C during an import is not safe to raise: trimesh wraps every optional import in
    ``except BaseException`` (54 places in 4.x), so the interrupt is swallowed and the run goes on or
    fails later on the wrapped KeyboardInterrupt, and Open3D's module init turns it into
    ``ImportError: initialization failed``. A Python-level handler that only notes the signal lets
    the imports finish; the interrupt is raised after them. Main thread only (``signal.signal``)."""
    hit: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: hit.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if hit:
        raise KeyboardInterrupt


def _import_deferred(*modules: str) -> None:
    """Import the libraries a flying command needs, and its own ``modules``, with Ctrl-C held back
    (:func:`interrupts_deferred`): 2-4 s of imports that a Ctrl-C must not break."""
    with interrupts_deferred():
        for name in ("open3d", "trimesh", "scipy.spatial", "h5py", *modules):
            importlib.import_module(name)


SCHEDULER_PROBE_S = 5.0  # TCP connects to --scheduler before the imports: unreachable is one line within ~6 s


def _scheduler_answers(address: str) -> None:
    """Raise ValueError (one line) when nothing accepts a TCP connection at a ``tcp://`` or ``tls://``
    scheduler address (``host:port`` reads as tcp). Checked before the 2-4 s of imports a campaign
    needs; Dask's own connect (``evnav.sim.campaign.dask_client``) still judges everything else
    (the handshake, TLS, the workers' evnav version). Other schemes are left to Dask."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:  # a port that is not a number
        host, port = None, None
    if parts.scheme not in ("tcp", "tls") or not host or port is None:
        return
    deadline = time.monotonic() + SCHEDULER_PROBE_S
    while True:  # retried until the deadline, as Dask's connect is: a scheduler may be starting
        try:
            socket.create_connection((host, port), timeout=max(0.1, deadline - time.monotonic())).close()
            return
        except OSError as e:
            if time.monotonic() + 0.2 >= deadline:
                why = e.strerror or type(e).__name__
                raise ValueError(f"--scheduler {address!r}: cannot reach the Dask scheduler within "
                                 f"{SCHEDULER_PROBE_S:g} s (nothing accepts a connection at {host}:{port}: {why})") from None
            time.sleep(0.2)


def _dask_command_ready(scheduler: str | None, *modules: str) -> None:
    """Before a command that runs on Dask (campaign, survey): an unreachable ``scheduler`` is one line
    (:func:`_scheduler_answers`), then the campaign machinery and ``modules`` are imported (:func:`_import_deferred`)."""
    if scheduler is not None:
        _scheduler_answers(scheduler)
    _import_deferred("evnav.sim.campaign", *modules)


@app.command()
def simulate(
    scenario: str | None = typer.Argument(None, help="scenario YAML file or the name of a shipped scenario"),
    duration: float | None = typer.Option(None, "--duration", help="simulated time [s]"),
    seed: int | None = typer.Option(None, "--seed", help="random seed of the run"),
    target: Path | None = typer.Option(None, "--target", help="mesh file (STL, OBJ, PLY, GLB) instead of the built-in station"),
    units: str | None = typer.Option(None, "--units", help="units of the mesh file: m, cm, mm, in, ft"),
    scale: float | None = typer.Option(None, "--scale", help="model scale (a 1:100 model: 100)"),
    out: Path | None = typer.Option(None, "--out", help="results folder (default: runs/<time>-<scenario>-s<seed>)"),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="write PNG plots"),
    record: bool = typer.Option(False, "--record", help="also write recording.mcap (open it in Foxglove; evnav replay)"),
    report: bool = typer.Option(True, "--report/--no-report", help="write report.html (interactive, self-contained)"),
    settings: list[str] | None = typer.Option(
        None, "--set", help="section.key=value, repeatable; the value read as YAML (docs/config.md), "
                            "e.g. --set nav.prediction=imu --set laser.dropouts_s=[[1,2]]"),
):
    """Fly an inspection pass in closed loop and write config, time series, plots, report.html and a summary."""
    _import_deferred("evnav.sim.build", "evnav.sim.run")
    from evnav.config import ConfigError, parse_sets
    from evnav.sim.run import resolve_scenario, run

    overrides = {}
    if duration is not None:
        overrides["duration_s"] = duration
    if seed is not None:
        overrides["seed"] = seed
    if target is not None:
        overrides["target.file"] = str(target)
    if units is not None:
        overrides["target.units"] = units
    if scale is not None:
        overrides["target.scale"] = scale
    if record:
        overrides["recording.enabled"] = True
    if (units is not None or scale is not None) and target is None:
        raise ValueError("--units and --scale describe a mesh file: give it with --target FILE")
    for key, value in parse_sets(settings or []).items():
        if key in overrides:
            raise ConfigError(f"--set {key} repeats an option given on its own (--duration, --seed, --target, ...)")
        overrides[key] = value
    cfg = resolve_scenario(scenario, overrides)
    result = run(cfg, out_dir=out, progress=True, plots=plots, report=report)
    _print_summary(result.summary, result.out_dir)


@app.command()
def plan(
    scenario: str | None = typer.Argument(None, help="scenario YAML file or the name of a shipped scenario"),
    out: Path | None = typer.Option(None, "--out", help="results folder (default: runs/<time>-<scenario>-plan)"),
    settings: list[str] | None = typer.Option(
        None, "--set", help="section.key=value, repeatable; the value read as YAML (docs/config.md)"),
):
    """Plan the scenario's path without flying: plan.json (time, length, strips, expected coverage, gaps,
    clearance), path.csv and, for a survey, coverage.png."""
    _import_deferred("evnav.sim.build", "evnav.sim.plan")
    from datetime import datetime

    from evnav.config import parse_sets
    from evnav.sim.plan import write_plan
    from evnav.sim.run import resolve_scenario

    cfg = resolve_scenario(scenario, parse_sets(settings or []))
    dest = out if out is not None else Path("runs") / f"{datetime.now().strftime('%Y%m%d-%H%M%S')}-{cfg.name}-plan"
    s = write_plan(cfg, dest).summary
    table = Table(title=f"evnav plan: {cfg.name} ({s['kind']})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [("time [s] / length [m]", f"{s['time_s']:.0f} / {s['length_m']:.2f}"),
            ("clearance min / required [m]", f"{s['clearance_min_m']:.3f} / {s['clearance_required_m']:.3f}"),
            ("propellant, estimated [g]", f"{s['propellant_kg'] * 1e3:.1f}"),
            *([("sorties", str(s["sorties_n"]))] if "sorties_n" in s else []),
            ("gaps", str(s["gaps_n"]))]
    if "strips" in s:
        rows += [("strips / swath / spacing [mm]", f"{s['strips']} / {s['swath_m'] * 1e3:.0f} / "
                                                   f"{s['strip_spacing_m'] * 1e3:.0f}"),
                 ("region [m2] / expected coverage [%]", f"{s['region_area_m2']:.3f} / {s['expected_coverage_pct']:.2f}"),
                 ("coverage gaps >= 10 cm2", str(s["coverage_gaps_n"])),
                 ("fill-in passes / time [s] / propellant [g]",
                  f"{len(s['fill']['passes'])} / {s['fill']['time_s']:.0f} / {s['fill']['propellant_kg'] * 1e3:.1f}")]
    for so in s.get("sorties", []) if s.get("sorties_n", 1) > 1 else []:
        strips = so["strips"]
        rows.append((f"sortie {so['sortie']}: time [s] / propellant [g] / strips",
                     f"{so['time_s']:.0f} / {so['propellant_kg'] * 1e3:.1f} / {strips[0].split()[-1]}-"
                     f"{strips[-1].split()[-1]} ({len(strips)})"))
    rows.append(("wall time [s]", f"{s['wall_time_s']:.1f}"))
    for k, v in rows:
        table.add_row(escape(k), escape(v))
    Console().print(table)
    if "note" in s:
        print(f"evnav: note: {s['note']}", file=sys.stderr)
    Console().print(f"results in {dest}")


@app.command()
def replay(
    recording: Path = typer.Argument(..., help="MCAP file: an evnav recording or a ROS 2 bag"),
    scenario: str | None = typer.Argument(None, help="scenario YAML or shipped name (default: the recording's own)"),
    sets: list[str] = typer.Option([], "--set", help="section.key=value, repeatable, the value read as YAML "
                                                    "(e.g. nav.scan_window_s=2; docs/config.md)"),
    out: Path | None = typer.Option(None, "--out", help="results folder (default: runs/replay-<name>-<time>)"),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="write PNG plots"),
    report: bool = typer.Option(True, "--report/--no-report", help="write report.html (where the recording holds truth)"),
):
    """Fly the onboard navigator on a recording and write its estimate, fixes, plots and a summary."""
    _import_deferred("evnav.replay")
    from evnav.config import parse_sets
    from evnav.replay import replay as run_replay

    result = run_replay(recording, scenario, parse_sets(sets), out, plots=plots, report=report)
    for line in result.warnings:
        print(f"evnav: warning: {line}", file=sys.stderr)
    s = result.summary
    if "pos_err_rms_m" in s["nav"]:
        _print_summary(s, result.out_dir)
    else:
        n = s["nav"]
        Console().print(f"replayed {s['duration_s']:.1f} s: {n['fixes_accepted']} fixes accepted, "
                        f"{n['fixes_rejected']} rejected, final status {n['status_final']}, "
                        f"position 1-sigma {max(n['sigma_pos_final_m']) * 1e3:.2f} mm")
        Console().print(f"results in {result.out_dir}")
    eq = s["replay"]["states_equal_to_recorded"]
    if eq is not None:
        Console().print(f"navigation states equal to the recording's: {eq} of {s['replay']['states_read']}")


@app.command()
def campaign(
    scenario: str | None = typer.Argument(None, help="scenario YAML file or the name of a shipped scenario"),
    seeds: str = typer.Option("1-20", "--seeds", help="seeds to fly, e.g. 1-100 or 1-5,8"),
    sets: list[str] = typer.Option([], "--set", help="override a setting, e.g. --set duration_s=60 (repeatable)"),
    workers: int | None = typer.Option(None, "--workers", help="local cluster: worker processes (default: one per core)"),
    scheduler: str | None = typer.Option(None, "--scheduler", help="address of an existing Dask scheduler, e.g. tls://host:8786"),
    out: Path | None = typer.Option(None, "--out", help="campaign folder (default: campaigns/<scenario>)"),
    plots: bool = typer.Option(False, "--plots/--no-plots", help="PNG plots in every run's folder"),
    run_reports: bool = typer.Option(True, "--run-reports/--no-run-reports", help="report.html in every run's folder"),
):
    """Fly many seeds as tasks on a Dask cluster; resumable; writes campaign.csv, campaign.json, report.html."""
    _dask_command_ready(scheduler)
    from evnav.config import parse_sets
    from evnav.sim.campaign import parse_seeds, run_campaign

    try:
        r = run_campaign(scenario, parse_seeds(seeds), parse_sets(sets), out=out, workers=workers, scheduler=scheduler,
                         plots=plots, run_reports=run_reports)
    except KeyboardInterrupt:
        print("evnav: interrupted; complete runs are kept: the same command flies the rest", file=sys.stderr)
        raise typer.Exit(130) from None
    _print_campaign(r)
    if r.pooled["failed"]:
        print(f"evnav: {len(r.pooled['failed'])} run(s) raised (seeds {', '.join(map(str, r.pooled['failed']))}): "
              f"tracebacks in {r.out_dir / 'campaign.log'}", file=sys.stderr)
        raise typer.Exit(1)


@app.command()
def survey(
    scenario: str | None = typer.Argument(None, help="scenario YAML file or the name of a shipped scenario (with survey.region)"),
    sets: list[str] = typer.Option([], "--set", help="override a setting, e.g. --set survey.sortie_max_s=600 (repeatable)"),
    workers: int | None = typer.Option(None, "--workers", help="local cluster: worker processes (default: one per core)"),
    scheduler: str | None = typer.Option(None, "--scheduler", help="address of an existing Dask scheduler, e.g. tls://host:8786"),
    out: Path | None = typer.Option(None, "--out", help="survey folder (default: surveys/<scenario>)"),
    plots: bool = typer.Option(False, "--plots/--no-plots", help="PNG plots in every sortie's folder and the merged product's"),
    run_reports: bool = typer.Option(True, "--run-reports/--no-run-reports", help="report.html in every sortie's folder"),
):
    """Fly a survey split into sorties (survey.sortie_max_s, vehicle.propellant_kg), each a task on a Dask
    cluster; resumable; merges their inspection products into one (survey.json, inspection/)."""
    _dask_command_ready(scheduler, "evnav.sim.sorties", "evnav.sim.build", "evnav.sim.plan")
    from evnav.config import parse_sets
    from evnav.sim.sorties import fly_survey

    try:
        r = fly_survey(scenario, parse_sets(sets), out=out, workers=workers, scheduler=scheduler, plots=plots,
                       run_reports=run_reports)
    except KeyboardInterrupt:
        print("evnav: interrupted; complete sorties are kept: the same command flies the rest", file=sys.stderr)
        raise typer.Exit(130) from None
    s = r.summary
    table = Table(title=f"evnav survey: {s['scenario']}, {s['sorties_n']} sorties ({len(r.skipped)} complete before)")
    for name, justify in (("sortie", "right"), ("time [s]", "right"), ("propellant [g]", "right"), ("strips", "left"),
                          ("pos. RMS [mm]", "right"), ("coverage [%]", "right"), ("status", "left")):
        table.add_column(escape(name), justify=justify)
    for row in s["sorties"]:
        ok = row["status"] == "ok"
        table.add_row(str(row["sortie"]), f"{row['time_s']:.0f}" if ok else "-",
                      f"{row['propellant_kg'] * 1e3:.1f}" if ok else "-",
                      escape(f"{row['strips'][0].split()[-1]}-{row['strips'][-1].split()[-1]}"),
                      f"{row['pos_err_rms_m'] * 1e3:.1f}" if ok else "-",
                      f"{row['coverage_pct']:.1f}" if ok and row["coverage_pct"] is not None else "-", row["status"])
    Console().print(table)
    if "inspection" in s:
        i = s["inspection"]
        Console().print(f"merged: coverage {i['coverage_pct']:.2f} % of {i['region_area_m2']:.3f} m2, {i['gaps_n']} gaps, "
                        f"{i['detections_n']} detections; {i['survey_time_s']:.0f} s, {i['propellant_kg'] * 1e3:.1f} g")
    Console().print(f"results in {r.out_dir}")
    if r.failed:
        print(f"evnav: sortie(s) {', '.join(map(str, r.failed))} raised: tracebacks in {r.out_dir / 'campaign.log'}; "
              "nothing merged", file=sys.stderr)
        raise typer.Exit(1)


def _print_campaign(r) -> None:
    p = r.pooled
    table = Table(title=f"evnav campaign: {p['scenario']}, {p['runs']} seeds ({len(r.skipped)} complete before)")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [("runs flown / failed", f"{p['flown']} / {len(p['failed'])}"),
            ("runs meeting the bounds", f"{p['bounds']['runs_meeting']} of {p['bounds']['runs_judged']}"),
            ("diverged", ", ".join(str(d["seed"]) for d in p["divergences"]) or "none")]
    if "errors" in p:
        e, n, s = p["errors"], p["nees"], p["nis"]
        g = lambda v, spec=".3g", k=1.0: "-" if v is None else format(v * k, spec)  # noqa: E731  (None: NaN)
        rows += [("position / attitude RMS pooled", f"{g(e['pos_rms_pooled_m'], '.2f', 1e3)} mm / "
                                                    f"{g(e['att_rms_pooled_deg'], '.3f')} deg"),
                 ("MC mean NEES [95 % interval]", f"{g(n['time_average'])} [{g(n['interval'][0])}, {g(n['interval'][1])}]"),
                 ("pooled NIS / dof [95 % interval]",
                  f"{g(s['per_dof'])} [{g(s['per_dof_interval'][0])}, {g(s['per_dof_interval'][1])}]")]
    rows.append(("wall time [s]", f"{r.wall_time_s:.1f}"))
    for k, v in rows:
        table.add_row(escape(k), escape(v))
    Console().print(table)
    Console().print(f"results in {r.out_dir} (campaign.csv, campaign.json, report.html)")


@app.command()
def scenarios():
    """List the scenarios shipped with evnav."""
    from evnav.sim.run import shipped_scenarios

    table = Table(title="evnav scenarios")
    table.add_column("name")
    table.add_column("description")
    for name, cfg in shipped_scenarios().items():
        table.add_row(name, cfg.description)
    Console().print(table)


def _print_summary(s: dict, out_dir: Path) -> None:
    table = Table(title=f"evnav simulate: {s.get('scenario', '')} seed {s['seed']}, {s['duration_s']:.0f} s")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    nav, ctl = s["nav"], s["control"]
    rows = [
        ("position error RMS / max [mm]", f"{nav['pos_err_rms_m'] * 1e3:.2f} / {nav['pos_err_max_m'] * 1e3:.2f}"),
        ("attitude error RMS / max [deg]", f"{nav['att_err_rms_deg']:.4f} / {nav['att_err_max_deg']:.4f}"),
        ("velocity error RMS [mm/s]", f"{nav['vel_err_rms_mps'] * 1e3:.3f}"),
        ("fixes accepted / rejected", f"{nav['fixes_accepted']} / {nav['fixes_rejected']}"),
        ("standoff min / mean / max [m]",
         f"{ctl['standoff_min_m']:.3f} / {ctl['standoff_mean_m']:.3f} / {ctl['standoff_max_m']:.3f}"),
        ("speed max [cm/s]", f"{ctl['speed_max_mps'] * 100:.2f}"),
        ("clearance min, every step [m] / keep-out events",
         f"{ctl.get('clearance_min_m', float('nan')):.3f} / {ctl.get('keepout_events', 0)}"),
        ("delta-v [m/s] / propellant [g]", f"{ctl['delta_v_mps']:.4f} / {ctl['propellant_kg'] * 1e3:.2f}"),
        ("wall time [s] / realtime factor", f"{s['wall_time_s']:.1f} / {s['realtime_factor']:.1f}"),
    ]
    for extra in ("nees_mean", "nis_mean", "pos_err_final_m"):
        if extra in nav:
            rows.append((f"nav.{extra}", f"{nav[extra]:.4g}"))
    for k, v in rows:
        table.add_row(escape(k), v)
    Console().print(table)
    Console().print(f"results in {out_dir}")


INTERRUPTED = "evnav: interrupted (Ctrl-C); unfinished results discarded"


def main() -> None:
    """Entry point: bad input becomes one line ``evnav: ...`` and exit code 2; Ctrl-C one line and 130.

    Typer runs without its standalone mode so that its errors reach this handler: it would print a
    usage box for a bad option and turn Ctrl-C into a silent exit 130 (it returns 130 here instead)."""
    try:
        rc = app(standalone_mode=False)
    except NoArgsIsHelpError as e:  # bare ``evnav``: the help, as typer would
        e.show()
        sys.exit(e.exit_code)
    except ClickException as e:  # bad option or argument (UsageError, BadParameter, ...)
        msg = "; ".join(ln.strip() for ln in e.format_message().splitlines() if ln.strip())
        ctx = getattr(e, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        print(f"evnav: {msg}{hint}", file=sys.stderr)
        sys.exit(2 if isinstance(e, UsageError) else e.exit_code)
    except typer.Abort:  # end of input at a prompt; Ctrl-C in typer before 0.22
        print(INTERRUPTED, file=sys.stderr)
        sys.exit(130)
    except (ValueError, OSError, KeyError) as e:  # ConfigError is a ValueError
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"evnav: {msg}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:  # outside a command (typer turns one inside into 130)
        rc = 130
    if rc == 130:
        print(INTERRUPTED, file=sys.stderr)
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":
    main()
