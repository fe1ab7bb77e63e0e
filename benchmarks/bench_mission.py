"""The default mission part by part: CPU time per simulated second of each part against its floor,
the raw library cost of the same work measured in the same process.

Everything runs on one core (Open3D and BLAS limited to one thread, :func:`evnav.threads.limit_threads`), and
times are process CPU time, so the figures hold on a machine shared with other work; each is the
median of ``repeats`` runs. A part's time is exclusive (a fusion inside ``on_imu`` counts as fusion).

Floors (docs/results.md): the laser's rays (fans and camera sight lines, as many as the run cast) at
the per-ray cost of one raw 768-ray Open3D cast; the navigator's closest-point queries (as many
points as the run queried) at the per-point cost of one raw 1000-point query; the prediction at
100 Hz times one raw 15x15 ``Phi P Phi^T``. Control, truth dynamics and the recorder call no library
routine worth a floor: they are shown per simulated second.

Usage: ``python benchmarks/bench_mission.py [seconds] [repeats]`` (default 60 s, 3 runs).
"""

from __future__ import annotations

import contextlib
import resource
import statistics
import subprocess
import sys
import time
from collections import defaultdict

import numpy as np
import open3d as o3d

from evnav.config import parse_config
from evnav.sim import loop
from evnav.sim.build import build
from evnav.sim.log import Recorder
from evnav.threads import limit_threads

_cpu = time.process_time
PARTS = ("laser simulation", "navigator: scan windows", "navigator: fusion and replay", "navigator: prediction",
         "control", "truth dynamics", "IMU simulation", "recorder", "loop and the rest")


@contextlib.contextmanager
def single_thread():
    """Open3D and BLAS on one thread (:func:`evnav.threads.limit_threads`), restored afterwards."""
    limit_threads(1)
    try:
        yield
    finally:
        limit_threads(None)


class _Timer:
    """Exclusive CPU time per part over wrapped callables (a nested part's time leaves its caller)."""

    def __init__(self):
        self.t = defaultdict(float)
        self.stack: list[list] = []

    def wrap(self, part: str, fn):
        def timed(*a, **k):
            frame = [part, _cpu(), 0.0]  # part, start, time of nested parts
            self.stack.append(frame)
            try:
                return fn(*a, **k)
            finally:
                self.stack.pop()
                dt = _cpu() - frame[1]
                self.t[part] += dt - frame[2]
                if self.stack:
                    self.stack[-1][2] += dt
        return timed


def _instrumented_run(seconds: float) -> dict:
    """One closed-loop run with every part timed; rays cast and points queried counted."""
    cfg = parse_config({"duration_s": seconds})
    c0 = _cpu()
    s = build(cfg)
    build_s = _cpu() - c0
    tm, nav, ctl = _Timer(), s.navigator, s.controller
    counts = defaultdict(int)
    cast, closest = s.asbuilt._cast, s.model.closest

    def counted_cast(o, d, length):
        counts["rays"] += len(o)
        return cast(o, d, length)

    def counted_closest(pts):
        counts["points"] += len(pts)
        return closest(pts)

    s.asbuilt._cast, s.model.closest = counted_cast, counted_closest
    s.dynamics.step = tm.wrap("truth dynamics", s.dynamics.step)
    s.imu.sample = tm.wrap("IMU simulation", s.imu.sample)
    nav.on_imu = tm.wrap("navigator: prediction", nav.on_imu)
    nav.on_command = tm.wrap("navigator: prediction", nav.on_command)
    nav.on_profile = tm.wrap("navigator: scan windows", nav.on_profile)
    nav._close_window = tm.wrap("navigator: scan windows", nav._close_window)
    nav._insert_fix = tm.wrap("navigator: fusion and replay", nav._insert_fix)
    nav.state = tm.wrap("control", nav.state)
    ctl.command = tm.wrap("control", ctl.command)
    ctl.reference_in_O = tm.wrap("control", ctl.reference_in_O)
    s.path.reference = tm.wrap("control", s.path.reference)
    s.path.feedforward = tm.wrap("control", s.path.feedforward)
    s.allocator = tm.wrap("control", s.allocator)
    s.modulator.modulate = tm.wrap("control", s.modulator.modulate)
    rec = Recorder()
    rec.add = tm.wrap("recorder", rec.add)
    saved = loop._profiles, loop._record, loop.record_fix
    loop._profiles = tm.wrap("laser simulation", loop._profiles)
    loop._record = tm.wrap("recorder", loop._record)
    loop.record_fix = tm.wrap("recorder", loop.record_fix)
    try:
        c0 = _cpu()
        out = loop.closed_loop(s, seconds, recorder=rec)
        total = _cpu() - c0
    finally:
        loop._profiles, loop._record, loop.record_fix = saved
    parts = dict(tm.t)
    parts["loop and the rest"] = total - sum(parts.values())
    return {"total": total, "build": build_s, "parts": parts, "rays": counts["rays"], "points": counts["points"],
            "profiles": out.n_profiles, "setup": s}


def _median_cpu(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        c0 = _cpu()
        fn()
        ts.append(_cpu() - c0)
    return statistics.median(ts)


def _floors(s) -> dict:
    """Raw Open3D and numpy costs [s]: per ray, per closest point, per 15x15 Phi P Phi^T."""
    from evnav import frames

    tr = s.truth0
    T_TS = frames.transform_inv(s.T_OT) @ frames.transform(frames.quat_to_dcm(tr.q_OB), tr.p_O) @ s.T_BS
    dirs = s.rig._fan_dirs_S @ T_TS[:3, :3].T
    org = np.broadcast_to(T_TS[:3, 3], dirs.shape)
    fan = o3d.core.Tensor(np.hstack([org - s.asbuilt._c_T, dirs]).astype(np.float32))
    per_ray = _median_cpu(lambda: [s.asbuilt._scene.cast_rays(fan, nthreads=1) for _ in range(10)], 15) / 10 / len(dirs)
    t_hit = s.asbuilt._scene.cast_rays(fan, nthreads=1)["t_hit"].numpy().astype(float)
    ok = np.isfinite(t_hit)
    hits = org[ok] + t_hit[ok, None] * dirs[ok]
    rng = np.random.default_rng(0)
    pts = hits[rng.integers(0, len(hits), 1000)] + rng.normal(0.0, 3e-3, (1000, 3))  # a scan's worth, ~mm off
    q = o3d.core.Tensor(np.ascontiguousarray(pts - s.model._c_T, dtype=np.float32))
    per_point = _median_cpu(lambda: s.model._scene.compute_closest_points(q, nthreads=1), 30) / 1000
    P, Phi = np.eye(15), np.eye(15) + 1e-3
    phi_p = _median_cpu(lambda: [Phi @ P @ Phi.T for _ in range(100)], 30) / 100
    return {"ray": per_ray, "point": per_point, "PhiPPhi": phi_p}


def _import_cpu() -> float:
    """CPU time [s] to import what a run needs, in a fresh interpreter."""
    code = ("import time; import evnav.sim.run, evnav.sim.build, evnav.sim.loop, evnav.sim.summary; "
            "print(time.process_time())")
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def run(seconds: float = 60.0, repeats: int = 3) -> dict[str, float]:
    """Median figures over ``repeats`` instrumented runs of the default mission, on one thread: each
    part [ms per simulated second], its floor and the ratio, the total, imports, build, peak RSS."""
    with single_thread():
        runs = [_instrumented_run(seconds) for _ in range(repeats)]
        floors = _floors(runs[-1]["setup"])
    med = statistics.median
    floor_s = {
        "laser simulation": med(r["rays"] for r in runs) / seconds * floors["ray"],
        "navigator: scan windows": med(r["points"] for r in runs) / seconds * floors["point"],
        "navigator: prediction": 100.0 * floors["PhiPPhi"],
    }
    out: dict[str, float] = {}
    onboard = 0.0
    for p in PARTS:
        v = med(r["parts"].get(p, 0.0) for r in runs) / seconds
        out[f"{p} [ms/sim-s]"] = 1e3 * v
        if p in floor_s:
            out[f"{p} floor [ms/sim-s]"] = 1e3 * floor_s[p]
            out[f"{p} / floor"] = v / floor_s[p]
        if p.startswith("navigator") or p == "control":
            onboard += 1e3 * v
    total = med(r["total"] for r in runs) / seconds
    out["total [ms/sim-s]"] = 1e3 * total
    out["realtime factor (one core)"] = 1.0 / total
    out["onboard: navigator + control [ms/sim-s]"] = onboard
    out["rays cast per sim-s"] = med(r["rays"] for r in runs) / seconds
    out["closest points per sim-s"] = med(r["points"] for r in runs) / seconds
    out["raw cast per ray [us]"] = 1e6 * floors["ray"]
    out["raw closest point [us]"] = 1e6 * floors["point"]
    out["raw 15x15 Phi P Phi^T [us]"] = 1e6 * floors["PhiPPhi"]
    out["build [s]"] = med(r["build"] for r in runs)
    out["imports [s]"] = _import_cpu()
    out["peak RSS [MiB]"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


if __name__ == "__main__":
    from rich.console import Console
    from rich.table import Table

    args = sys.argv[1:]
    secs, reps = (float(args[0]) if args else 60.0), (int(args[1]) if len(args) > 1 else 3)
    res = run(secs, reps)
    t = Table(title=f"default mission, {secs:.0f} s, median of {reps} runs, one thread, CPU time")
    for col in ("part", "ms per sim-second", "floor", "ratio"):
        t.add_column(col, justify="left" if col == "part" else "right")
    for p in PARTS:
        f = res.get(f"{p} floor [ms/sim-s]")
        t.add_row(p, f"{res[f'{p} [ms/sim-s]']:.2f}", "—" if f is None else f"{f:.2f}",
                  "—" if f is None else f"{res[f'{p} / floor']:.1f}")
    t.add_row("total", f"{res['total [ms/sim-s]']:.2f}", "", "")
    Console().print(t)
    for k, v in res.items():
        if not k.startswith(PARTS) and not k.startswith("total"):
            print(f"{k}: {v:.4g}")
