"""``evnav campaign`` end to end on this machine: a killed campaign resumes, the local cluster listens on
the loopback only, a scheduler started by hand gives the same campaign.csv, and bad input (seeds, an
unreachable scheduler, a folder holding another campaign, a run that raises) is one line each."""

import csv
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from browser import needs_chromium, open_page, plot_count
from conftest import CAMPAIGN_ARGS, evnav_cmd
from evnav.sim.campaign_folder import CampaignFolder
from evnav.sim.run import resolve_scenario

TIMING = ("wall_time_s", "realtime_factor")  # the only columns that differ from one run of a seed to the next


def _rows(out: Path) -> list[dict]:
    with open(out / "campaign.csv") as fh:
        return list(csv.DictReader(fh))


def _one_line(r, needle):
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("evnav: ") and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_killed_campaign_restarts_and_flies_only_the_rest(short_campaign):
    c, out = short_campaign, short_campaign["out"]
    assert c["again"].returncode == 0, c["again"].stderr
    killed = c["killed"]
    assert "s0001" in killed and len(killed) < 3
    log = (out / "campaign.log").read_text()
    # the second command found the runs complete at the kill and flew only the others
    assert f"3 seeds 1..3, {len(killed)} complete, {3 - len(killed)} to fly" in log
    for name, inode in killed.items():
        assert (out / "runs" / name).stat().st_ino == inode  # not flown again
        assert f"({name})" not in log.split(f"{len(killed)} complete")[1]
    rows = _rows(out)
    assert [r["seed"] for r in rows] == ["1", "2", "3"] and {r["status"] for r in rows} == {"ok"}
    assert not [p for p in (out / "runs").iterdir() if p.name.startswith(".")]  # no unfinished folder left
    pooled = json.loads((out / "campaign.json").read_text())
    assert pooled["flown"] == 3 and pooled["timing"]["flown"] == 3 - len(killed)
    # a third time: everything complete, no cluster, the same table
    third = subprocess.run(c["cmd"], capture_output=True, text=True, timeout=300)
    assert third.returncode == 0 and "3 seeds 1..3, 3 complete, 0 to fly" in (out / "campaign.log").read_text()
    assert [{k: v for k, v in r.items() if k not in TIMING} for r in _rows(out)] == [
        {k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.mark.slow
def test_local_cluster_listens_on_the_loopback_only(short_campaign):
    addrs = short_campaign["listening"]
    assert addrs, "no listening socket seen while the campaign ran"
    assert all(a.rsplit(":", 1)[0] == "127.0.0.1" for a in addrs), addrs  # scheduler, nanny, worker; no 0.0.0.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_scheduler_started_by_hand_gives_the_same_csv(short_campaign, tmp_path):
    port = _free_port()
    dask = str(Path(sys.executable).parent / "dask")
    address = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--nworkers", "1", "--host", "127.0.0.1",
                               "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        out = tmp_path / "remote"
        r = subprocess.run(evnav_cmd("campaign", *CAMPAIGN_ARGS, "--scheduler", address, "--out", str(out)),
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
    finally:
        for p in (worker, sched):
            p.terminate()
        for p in (worker, sched):
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
    local, remote = _rows(short_campaign["out"]), _rows(out)
    assert len(remote) == 3
    for a, b in zip(local, remote):
        assert {k: v for k, v in a.items() if k not in TIMING} == {k: v for k, v in b.items() if k not in TIMING}
    assert f"on {address}" in (out / "campaign.log").read_text()


@pytest.mark.parametrize("command", [["campaign", "default", "--seeds", "1-2"], ["survey", "survey-node2"]])
def test_unreachable_scheduler_is_one_line(command, tmp_path):
    port = _free_port()  # nothing listens there
    t0 = time.monotonic()
    r = subprocess.run(evnav_cmd(*command, "--set", "duration_s=3", "--scheduler",
                                 f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "c")),
                       capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert r.returncode == 2
    _one_line(r, "cannot reach the Dask scheduler")
    assert not (tmp_path / "c").exists(), took  # refused before the campaign folder is made


def test_scheduler_probe_refuses_a_closed_port_and_passes_a_listening_one():
    from evnav.cli import _scheduler_answers

    port = _free_port()
    with pytest.raises(ValueError, match=f"cannot reach the Dask scheduler .*127.0.0.1:{port}"):
        _scheduler_answers(f"tcp://127.0.0.1:{port}")
    with pytest.raises(ValueError, match="cannot reach"):
        _scheduler_answers(f"127.0.0.1:{port}")  # a bare host:port is tcp
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        _scheduler_answers(f"tls://127.0.0.1:{srv.getsockname()[1]}")  # something listens: Dask judges the rest
    for other in ("inproc://x", "tcp://127.0.0.1", "tcp://127.0.0.1:notaport"):
        _scheduler_answers(other)  # not a TCP address the probe can test: left to Dask


@pytest.mark.parametrize("args, needle", [
    (["--seeds", "5-1"], "runs backwards"),
    (["--seeds", "1-x"], "not a seed"),
    (["--set", "duration_s"], "expected KEY=VALUE"),
    (["--set", "nav.gate_prob=7"], "gate_prob"),
    (["--set", "seed=4"], "given with --seeds"),
    (["--workers", "0"], "at least one worker"),
])
def test_bad_campaign_input_is_one_line(args, needle, tmp_path):
    r = subprocess.run(evnav_cmd("campaign", "default", "--out", str(tmp_path / "c"), *args), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    _one_line(r, needle)


def test_folder_holding_another_campaign_is_refused(tmp_path):
    out = tmp_path / "c"
    with CampaignFolder(out).locked() as f:
        f.claim(resolve_scenario("default", {"duration_s": 3.0}))
    before = sorted(p.name for p in out.iterdir())
    r = subprocess.run(evnav_cmd("campaign", "default", "--seeds", "1", "--set", "duration_s=4", "--out", str(out)),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    _one_line(r, "holds another campaign: duration_s is 3.0 there, 4.0 here")
    assert sorted(p.name for p in out.iterdir()) == before


@pytest.mark.slow
def test_a_run_that_raises_does_not_stop_the_campaign(tmp_path):
    out = tmp_path / "c"
    with CampaignFolder(out).locked() as f:  # the campaign's folder, as a first command leaves it
        f.claim(resolve_scenario("default", {"duration_s": 3}))
    # seed 2's folder name is taken by a dangling link: its run flies, then cannot be renamed into place
    os.symlink(tmp_path / "nowhere", out / "runs" / "s0002")
    r = subprocess.run(evnav_cmd("campaign", "default", "--seeds", "1-2", "--set", "duration_s=3", "--no-run-reports",
                                 "--workers", "1", "--out", str(out)), capture_output=True, text=True, timeout=600)
    assert r.returncode == 1
    assert "1 run(s) raised (seeds 2)" in r.stderr and "campaign.log" in r.stderr
    rows = _rows(out)
    assert [(x["seed"], x["status"]) for x in rows] == [("1", "ok"), ("2", "failed")]
    assert rows[1]["nav.pos_err_rms_m"] == "" and rows[0]["nav.pos_err_rms_m"] != ""
    log = (out / "campaign.log").read_text()
    assert "seed 2: FAILED" in log and "Traceback (most recent call last)" in log and "NotADirectoryError" in log
    assert json.loads((out / "campaign.json").read_text())["failed"] == [2]
    assert (out / "report.html").is_file()


@pytest.mark.slow
@needs_chromium
def test_campaign_page_renders_offline_and_sorts(browser, short_campaign, tmp_path):
    page, errors, requests = open_page(browser, short_campaign["out"] / "report.html")
    assert errors == [] and requests == []
    assert plot_count(page) >= 6
    table = page.locator("table.sortable")
    heads = table.locator("th").all_inner_texts()
    col = heads.index("pos RMS [mm]")

    def column():
        return [float(x) for x in table.locator(f"tbody tr td:nth-child({col + 1})").all_inner_texts()]

    table.locator("th").nth(col).click()
    up = column()
    assert up == sorted(up) and len(up) == 3
    table.locator("th").nth(col).click()
    assert column() == sorted(up, reverse=True)
    # the worst runs link to their folders
    href = page.locator("h2:has-text('Worst runs') + div a").first.get_attribute("href")
    assert href.startswith("runs/s000") and (short_campaign["out"] / href).exists()
    page.screenshot(path=str(tmp_path / "campaign.png"), full_page=True)
    page.close()
