"""Replay: the onboard navigator flown on recordings, with no world behind it.

- A simulated run's recording replayed with its own configuration gives the closed loop's NavState
  at every read point bit for bit, and the same summary; with another scan window it is an open-loop
  re-run of the same data.
- A run SIGKILLed while recording leaves a file whose completed chunks read back with mcap's
  streaming reader; replaying it replays what is complete and says so.
- A ROS 2 bag (Imu + PointCloud2, IMU turned, points in mm, ROS time) written by tests/ros2_bag.py
  replays through ``evnav replay`` and tracks the recorded truth.
- Bad input (out of order, duplicated, NaN, IMU gap, unknown topic, wrong mount) gives one line each.
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.stream_reader import StreamReader

from evnav import frames
from evnav.config import parse_config
from evnav.messages import ImuSample
from evnav.recordings.reader import Recording
from evnav.recordings.writer import RecordingWriter
from evnav.replay import replay, same_state
from evnav.sim.run import run

pytestmark = pytest.mark.slow
HERE = Path(__file__).parent


def evnav(*args, cwd=None, timeout=900):
    return subprocess.run([sys.executable, "-m", "evnav.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """An 8 s default-mission run, recorded."""
    out = tmp_path_factory.mktemp("sim") / "run"
    res = run(parse_config({"duration_s": 8, "seed": 2, "recording": {"enabled": True}}), out_dir=out, plots=False)
    return res, out / "recording.mcap"


def test_replay_with_the_recorded_configuration_is_exact(sim_run, tmp_path):
    res, path = sim_run
    r = replay(path, out_dir=tmp_path / "replay", plots=False)
    assert len(r.states) == len(r.recorded_states) == 2 * 80  # each control step (t = 0 ... 7.9 s) and log record (0.1 ... 8 s)
    bad = [k for k, (a, b) in enumerate(zip(r.states, r.recorded_states)) if not same_state(a, b)]
    assert not bad, f"first differing state: {bad[0]}"
    assert r.warnings == [] and r.summary["seed"] == 2  # the recording's own configuration
    for key in ("pos_err_rms_m", "att_err_rms_deg", "nees_mean", "fixes_accepted", "fixes_rejected", "nis_sum"):
        assert r.summary["nav"][key] == res.summary["nav"][key], key
    assert r.summary["control"]["standoff_min_m"] == res.summary["control"]["standoff_min_m"]
    assert {p.name for p in (tmp_path / "replay").iterdir()} == {"config.yaml", "timeseries.h5", "summary.json", "report.html"}


def test_changed_scan_window_is_an_open_loop_rerun_of_the_same_data(sim_run, tmp_path):
    _, path = sim_run
    r = replay(path, overrides={"nav.scan_window_s": 2}, write=False)
    assert len(r.states) == len(r.recorded_states)
    assert [s.t for s in r.states] == [s.t for s in r.recorded_states]  # the same inputs, the same read points
    assert not same_state(r.states[-1], r.recorded_states[-1])  # another filter
    assert r.summary["nav"]["fixes_accepted"] + r.summary["nav"]["fixes_rejected"] <= 4  # 2 s windows over 8 s
    assert r.summary["nav"]["pos_err_final_m"] < 0.05


def test_cli_replay_prints_the_match_and_writes_the_folder(sim_run, tmp_path):
    _, path = sim_run
    r = evnav("replay", str(path), "--out", str(tmp_path / "o"), "--no-plots")
    assert r.returncode == 0, r.stderr
    assert "equal to the recording's: 160 of 160" in r.stdout
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["replay"]["complete"] and s["replay"]["states_equal_to_recorded"] == 160
    page = (tmp_path / "o" / "report.html").read_text()  # the recording holds truth: the run's page, judged
    assert f'{s["nav"]["pos_err_rms_m"] * 1e3:.4g}' in page and "Position error" in page


def test_killed_recording_keeps_its_completed_chunks(tmp_path):
    scen = tmp_path / "rec.yaml"
    scen.write_text(yaml.safe_dump({"duration_s": 120, "seed": 1, "recording": {"enabled": True, "chunk_kib": 64}}))
    proc = subprocess.Popen([sys.executable, "-m", "evnav.cli", "simulate", str(scen), "--out", str(tmp_path / "run"),
                             "--no-plots"], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        files = []
        while time.monotonic() < deadline:  # wait for a few chunks to be on disk
            files = list(tmp_path.glob(".run.*/recording.mcap"))
            if files and files[0].stat().st_size > 4_000_000:  # past the model scene (one large first chunk)
                break
            assert proc.poll() is None, "the run ended before it was killed"
            time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert files, "no recording appeared"
    path = files[0]
    chunks, error = 0, None
    with open(path, "rb") as f:  # the library's streaming reader, as any tool would read it
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                chunks += type(rec).__name__ == "Chunk"
        except Exception as e:
            error = e
    assert chunks >= 4 and error is not None  # the tail was cut mid-record, and everything before it reads
    rec = Recording(path)
    imu_t = [ev.msg.t for ev in rec.events() if ev.kind == "imu"]
    assert rec.truncated is not None
    assert imu_t == pytest.approx([0.01 * (k + 1) for k in range(len(imu_t))], abs=1e-12) and len(imu_t) > 100
    r = replay(path, write=False)
    assert any("replayed what is complete" in w for w in r.warnings)
    assert r.summary["replay"]["states_equal_to_recorded"] == r.summary["replay"]["states_read"] > 10


def test_ros2_bag_replays_through_the_command_line(tmp_path):
    from ros2_bag import write_bag

    src = tmp_path / "src"
    cfg = {"duration_s": 8, "seed": 3, "nav": {"prediction": "imu"}, "recording": {"enabled": True}}
    run(parse_config(cfg), out_dir=src, plots=False)
    rec = Recording(src / "recording.mcap")
    events = list(rec.events())
    st0 = next(ev.msg for ev in events if ev.kind == "nav_state")
    truth = [ev.msg for ev in events if ev.kind == "truth"]
    C_BI = frames.exp_so3([0.3, -0.2, 1.1])  # the IMU's axes in B
    counts = write_bag(tmp_path / "bag.mcap", src / "recording.mcap", C_IB=C_BI.T, frame_id="laser_link",
                       units_scale=1000.0, extra_topic="/camera/points")
    assert counts["imu"] == 800 and counts["laser"] > 200
    p_T0 = st0.p_O  # T = O here (target.attitude_OT_deg 0)
    scen = {"duration_s": 8, "nav": {"prediction": "imu"},
            "recording": {"laser_frame_id": "laser_link", "laser_units": "mm",
                          "imu_mount": {"rotation_B_deg": np.degrees(frames.log_so3(C_BI)).tolist()},
                          "initial_p_T_m": p_T0.tolist(),
                          "initial_att_TB_deg": np.degrees(frames.log_so3(frames.quat_to_dcm(st0.q_OB))).tolist(),
                          "initial_v_T_mps": st0.v_O.tolist()}}
    (tmp_path / "bag.yaml").write_text(yaml.safe_dump(scen))
    r = evnav("replay", str(tmp_path / "bag.mcap"), str(tmp_path / "bag.yaml"), "--out", str(tmp_path / "out"),
              "--no-plots", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "topics not replayed: /camera/points" in r.stderr  # listed, one line
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["nav"]["fixes_accepted"] >= 3
    assert s["replay"]["messages"]["/imu"] == 801
    assert not (tmp_path / "out" / "report.html").exists()  # no truth in a bag: nothing to judge
    p_end = np.array(s["nav"]["p_O_final_m"])
    true_end = next(m for m in reversed(truth) if abs(m.t - 8.0) < 1e-9)
    assert np.linalg.norm(p_end - true_end.p_O) < 0.01  # tracks the truth the bag never saw


def _rewrite(src, dst, edit):
    """Copy an evnav recording, passing each event through ``edit(kind, msg) -> list of (kind, msg)``."""
    rec = Recording(src)
    with RecordingWriter(dst, T_OT=rec.T_OT(), metadata=rec.evnav, foxglove=False) as w:
        for k, v in rec.metadata.items():
            if k != "evnav":
                w.metadata(k, v)
        fn = {"imu": w.imu, "laser": w.profile, "command": w.command, "nav_state": w.nav_state, "fix": w.fix,
              "mount": w.mount, "truth": w.truth}
        for ev in rec.events():
            for kind, msg in edit(ev.kind, ev.msg):
                fn[kind](msg, ev.log_ns * 1e-9)


def test_bad_inputs_are_dropped_with_a_count_or_refused_in_one_line(sim_run, tmp_path):
    _, path = sim_run
    nan = np.array([np.nan, 0.0, 0.0])

    def edit(kind, m):
        if kind != "imu":
            return [(kind, m)]
        k = round(m.t / 0.01)
        if k == 120:  # duplicated
            return [(kind, m), (kind, m)]
        if k == 200:  # NaN
            return [(kind, ImuSample(m.t, m.dt, nan, m.f_B))]
        if 400 <= k < 450:  # a 0.5 s gap
            return []
        return [(kind, m)]

    _rewrite(path, tmp_path / "bad.mcap", edit)
    r = replay(tmp_path / "bad.mcap", overrides={"recording.max_imu_gap_s": 0.2}, write=False)
    w = r.warnings
    assert any(line.startswith("dropped 1 IMU samples not after the previous one") and "t=1.200" in line for line in w), w
    assert any(line.startswith("dropped 1 IMU samples with non-finite values") for line in w), w
    assert any("IMU gap from t=3.990 s to t=4.500 s" in line and "marked itself lost" in line for line in w), w
    assert all("\n" not in line for line in w)
    after = [s for s in r.states if 4.5 <= s.t < 4.6]
    assert after and all(s.status == "lost" for s in after)
    r2 = replay(tmp_path / "bad.mcap", write=False)  # the default 0.1 s is a gap too; a 0.02 s span is not
    assert sum("IMU gap" in line for line in r2.warnings) == 1

    def shifted_mount(kind, m):
        if kind == "mount" and m.sensor == "laser":
            T = np.array(m.T_B_sensor)
            T[0, 3] += 0.005
            return [(kind, type(m)(m.sensor, m.frame_id, T))]
        return [(kind, m)]

    _rewrite(path, tmp_path / "mount.mcap", shifted_mount)
    out = evnav("replay", str(tmp_path / "mount.mcap"), "--no-plots", "--out", str(tmp_path / "x"), cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "laser mount differs" in out.stderr
    assert not (tmp_path / "x").exists()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    out = evnav("replay", str(junk), "--no-plots", cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "not an MCAP file" in out.stderr
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    out = evnav("replay", str(empty), "--no-plots", cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "the file is empty" in out.stderr
