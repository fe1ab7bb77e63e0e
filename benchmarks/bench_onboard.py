"""The onboard half alone: CPU time per simulated second of each input the navigator takes, on the
default mission's own inputs, and a check that another version of the code gives the same states.

The closed loop (seed 1) is flown once with a tap that keeps every message the onboard side receives
and every point where it reads the navigator's state (as ``evnav replay`` does); then a fresh
navigator is fed those inputs ``repeats`` times and each kind is timed (process CPU, one thread):
``on_imu`` (the prediction, and the fusion of a fix that lands during the sample), ``on_command``
(the accelerometer update), ``on_profile`` (the scan windows), ``state()`` (the controller's reads).
``--save FILE`` writes the states read (``.npz``); ``--check FILE`` compares them bit for bit with
a file written by another version of the code (run that version with its ``src`` on ``PYTHONPATH``).

``--profile KIND`` (``imu``, ``cmd``, ``prof``, ``state`` or ``all``) profiles one more run of the
navigator alone under cProfile, only inside the calls of that kind, and prints the 40 costliest
functions by their own time. ``--parts`` times the filter's pieces alone on a filter taken at
mid-run (:func:`parts`: one prediction step, one covariance block, one accelerometer update).

Usage: ``python benchmarks/bench_onboard.py [seconds] [repeats] [--save FILE | --check FILE]
[--profile KIND] [--parts] [--set section.key=value ...]`` (default 60 s, 3 runs; ``--set`` as on the command
line, e.g. ``--set nav.max_scan_points=1000``).
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from evnav.config import override, parse_config, parse_sets
from evnav.sim import loop
from evnav.sim.build import build
from evnav.threads import limit_threads

FIELDS = ("t", "p_O", "v_O", "q_OB", "b_a", "b_g", "omega_OB_B", "P")


class _Tap:
    """The onboard inputs of a closed loop in order, and where the loop reads the state."""

    def __init__(self):
        self.events: list[tuple[str, object]] = []

    def command(self, t, est, cmd):
        self.events += [("state", None), ("cmd", cmd)]

    def imu(self, imu):
        self.events.append(("imu", imu))

    def profile(self, prof, t):
        self.events.append(("prof", prof))

    def fix(self, report, t):
        pass

    def record(self, truth, nav, standoff_m):
        self.events.append(("state", None))


def _fly(cfg, events) -> tuple[dict[str, float], list]:
    nav = build(cfg).navigator
    calls = {"imu": nav.on_imu, "cmd": nav.on_command, "prof": nav.on_profile, "state": lambda _: nav.state()}
    cpu, t, states = time.process_time, dict.fromkeys(calls, 0.0), []
    for kind, msg in events:
        c0 = cpu()
        out = calls[kind](msg)
        t[kind] += cpu() - c0
        if kind == "state":
            states.append(out)
    return t, states


def profile(cfg, events, kind: str) -> None:
    """cProfile of one more run of the navigator on ``events``, inside the calls of ``kind`` only
    (``all``: every call); the 40 costliest functions by own time to stdout."""
    import cProfile
    import pstats

    nav = build(cfg).navigator
    calls = {"imu": nav.on_imu, "cmd": nav.on_command, "prof": nav.on_profile, "state": lambda _: nav.state()}
    pr = cProfile.Profile()
    for k, msg in events:
        if kind in ("all", k):
            pr.enable()
            calls[k](msg)
            pr.disable()
        else:
            calls[k](msg)
    pstats.Stats(pr).sort_stats("tottime").print_stats(40)


def parts(cfg, events, repeats: int = 1000) -> dict[str, float]:
    """CPU µs of the filter's pieces alone (minimum of ``repeats``; the minimum is the least disturbed
    by other processes): the navigator is fed ``events`` up to the first command past the middle, its
    filter saved, and then restored and fed the next ten IMU samples (with the thrust model's forces
    of each, computed once) again and again: ``predict`` per sample (nine, no covariance block), the
    covariance block that the tenth closes, the accelerometer update after it, and the restore."""
    nav = build(cfg).navigator
    calls = {"imu": nav.on_imu, "cmd": nav.on_command, "prof": nav.on_profile, "state": lambda _: nav.state()}
    i = 0
    while True:
        kind, msg = events[i]
        calls[kind](msg)
        i += 1
        if kind == "cmd" and i > len(events) // 2:
            break
    ekf, tm = nav.ekf, nav.thrust_model
    imus = [m for k, m in events[i:i + 40] if k == "imu"][:10]
    forces = [tm.thruster_specific_forces(m.t - m.dt, m.t) for m in imus]
    saved = ekf.snapshot()

    def fly(n: int, accel: bool = False) -> None:
        ekf.restore(saved)
        for imu, F in zip(imus[:n], forces[:n]):
            ekf.predict(imu, f_thr_B=F, checked=True)
        if accel:
            ekf.update_accel()

    def best(n: int, accel: bool = False) -> float:
        cpu, out = time.process_time, []
        for _ in range(repeats):
            c0 = cpu()
            fly(n, accel)
            out.append(cpu() - c0)
        return 1e6 * min(out)

    t0, t9, t10, t10a = best(0), best(9), best(10), best(10, True)
    step = (t9 - t0) / 9
    return {"restore [us]": t0, "predict per sample [us]": step, "covariance block [us]": t10 - t9 - step,
            "accelerometer update [us]": t10a - t10}


NAMES = {"imu": "on_imu (prediction, landing fixes)", "cmd": "on_command (accelerometer update)",
         "prof": "on_profile (scan windows)", "state": "state() reads"}


def measure(seconds: float = 60.0, repeats: int = 3, sets: tuple[str, ...] = (),
            profile_kind: str | None = None, with_parts: bool = False) -> tuple[dict[str, float], list]:
    """``({input: CPU ms per simulated second (median of repeats)}, the states of the last run)``;
    ``sets`` settings ``section.key=value`` on top of the default mission; ``profile_kind``: then
    :func:`profile` of that kind of call; ``with_parts``: then :func:`parts`, printed."""
    limit_threads(1)
    cfg = parse_config({"duration_s": seconds, "seed": 1})
    cfg = override(cfg, parse_sets(list(sets))) if sets else cfg
    tap = _Tap()
    loop.closed_loop(build(cfg), seconds, tap=tap)
    runs = [_fly(cfg, tap.events) for _ in range(repeats)]
    med = {k: 1e3 * statistics.median(r[0][k] for r in runs) / seconds for k in runs[0][0]}
    if profile_kind:
        profile(cfg, tap.events, profile_kind)
    if with_parts:
        for k, v in parts(cfg, tap.events).items():
            print(f"{k:38s} {v:8.1f}")
    return med, runs[-1][1]


def run(seconds: float = 60.0, repeats: int = 3) -> dict[str, float]:
    """CPU ms per simulated second of each input, the navigator's total and its multiple of real time."""
    med, _ = measure(seconds, repeats)
    out = {f"{NAMES[k]} [ms/sim-s]": v for k, v in med.items()}
    out["navigator total [ms/sim-s]"] = sum(med.values())
    out["navigator realtime factor (one core)"] = 1e3 / sum(med.values())
    return out


def _arrays(states) -> dict[str, np.ndarray]:
    out = {f: np.array([np.asarray(getattr(s, f), float) for s in states]) for f in FIELDS}
    out["status"] = np.array([s.status for s in states])
    return out


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    opts, sets = {}, []
    for flag in ("--save", "--check", "--profile"):
        if flag in sys.argv:
            opts[flag] = sys.argv[sys.argv.index(flag) + 1]
            args.remove(opts[flag])
    for i, a in enumerate(sys.argv):
        if a == "--set":
            sets.append(sys.argv[i + 1])
            args.remove(sys.argv[i + 1])
    secs, reps = (float(args[0]) if args else 60.0), (int(args[1]) if len(args) > 1 else 3)
    kind = opts.get("--profile")
    if kind not in (None, "imu", "cmd", "prof", "state", "all"):
        sys.exit(f"bench_onboard: --profile {kind!r} is not one of imu, cmd, prof, state, all")
    with_parts = "--parts" in sys.argv
    med, states = measure(secs, reps, tuple(sets), kind, with_parts)
    for k, v in med.items():
        print(f"{NAMES[k]:38s} {v:8.2f} ms/sim-s")
    total = sum(med.values())
    print(f"{'navigator total':38s} {total:8.2f} ms/sim-s ({1e3 / total:.0f}x real time)")
    if "--save" in opts:
        np.savez(opts["--save"], **_arrays(states))
    if "--check" in opts:
        ref, new = np.load(opts["--check"]), _arrays(states)
        diff = [k for k in new if ref[k].shape != new[k].shape or not np.array_equal(ref[k], new[k])]
        print(f"{len(states)} states: " + ("identical, bit for bit" if not diff else f"DIFFER in {diff}"))
