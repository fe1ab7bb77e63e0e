"""Test-session settings: pinned thread counts, the numerics-perturbation switch, and one short
campaign shared by the campaign tests.

Threads. BLAS and OpenMP run one thread unless the environment says otherwise (set here, before
numpy loads): a kernel split over the machine's cores sums in a core-count-dependent order, and the
closed loop amplifies such differences. The filter's matrices (15–30 states) are below OpenBLAS's
threading threshold anyway, and Open3D's ray casts are per ray, so this changes no result here; it
keeps the suite's numbers independent of the machine's core count and its load on a shared machine.

``EVNAV_TEST_PERTURB=1e-12`` moves the initial truth of every closed-loop run (each component of
``truth0``'s position [m] and velocity [m/s] by that amount) by wrapping ``evnav.sim.build.build``.
Different CPUs give a closed loop differences of that order (summation order in BLAS and ray-casting
kernels), which it amplifies; a test whose assertion survives ``±1e-12`` survives them too. Only test
code knows of it. ``tests/test_closed_loop.py`` checks that the switch really moves the start.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dataclasses  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import psutil  # noqa: E402
import pytest  # noqa: E402

PERTURB_ENV = "EVNAV_TEST_PERTURB"
_EPS = pytest.StashKey[float]()
_UNDO = pytest.StashKey[pytest.MonkeyPatch]()
_MARGINS: list[tuple[str, str, float, str, float]] = []  # (test, quantity, value, op, bound)


def perturbation() -> float:
    """The initial-state move [m, m/s] asked for by ``EVNAV_TEST_PERTURB`` (0 when unset)."""
    raw = os.environ.get(PERTURB_ENV, "").strip()
    if not raw:
        return 0.0
    try:
        eps = float(raw)
    except ValueError:
        raise pytest.UsageError(f"{PERTURB_ENV} must be a number such as 1e-12, got {raw!r}") from None
    if not abs(eps) < 1e-3:  # also refuses NaN and inf
        raise pytest.UsageError(f"{PERTURB_ENV} must be a small finite number (|value| < 1e-3), got {raw!r}")
    return eps


def pytest_configure(config):
    eps = perturbation()
    config.stash[_EPS] = eps
    if eps == 0.0:
        return
    import evnav.sim.build as build_module

    original = build_module.build

    def build(cfg):
        setup = original(cfg)
        t0 = setup.truth0
        setup.truth0 = dataclasses.replace(t0, p_O=t0.p_O + eps, v_O=t0.v_O + eps)
        return setup

    mp = pytest.MonkeyPatch()
    mp.setattr(build_module, "build", build)
    config.stash[_UNDO] = mp


def pytest_unconfigure(config):
    mp = config.stash.get(_UNDO, None)
    if mp is not None:
        mp.undo()


def pytest_report_header(config):
    threads = ", ".join(f"{v}={os.environ.get(v)}" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"))
    return f"evnav: {PERTURB_ENV}={config.stash.get(_EPS, 0.0):g}, {threads}"


@pytest.fixture(scope="session")
def initial_perturbation(pytestconfig) -> float:
    """The move ``EVNAV_TEST_PERTURB`` applies to every closed-loop start [m, m/s]."""
    return pytestconfig.stash[_EPS]


@pytest.fixture
def margin(request):
    """``margin(quantity, value, "<", bound)``: assert ``value < bound`` (or ``<=``, ``>``, ``>=``) and
    record it. With ``-v`` (or a perturbation set) the session ends with a table of every recorded
    value against its bound: how close each closed-loop statistic came on this machine."""

    def check(quantity: str, value: float, op: str, bound: float) -> None:
        ok = {"<": value < bound, "<=": value <= bound, ">": value > bound, ">=": value >= bound}[op]
        _MARGINS.append((request.node.name, quantity, float(value), op, float(bound)))
        assert ok, f"{quantity}: {value:.6g} not {op} {bound:.6g}"

    return check


def pytest_terminal_summary(terminalreporter, config):
    if not _MARGINS:
        return
    tr = terminalreporter
    if config.option.verbose <= 0 and config.stash.get(_EPS, 0.0) == 0.0:
        tr.write_line(f"evnav: {len(_MARGINS)} closed-loop statistics checked against their bounds (-v lists them)")
        return
    tr.section("closed-loop statistics against their bounds")
    for test, quantity, value, op, bound in _MARGINS:
        tr.write_line(f"{test:38.38s} {quantity:42.42s} {value:10.4g} {op:2s} {bound:<10.4g}")


@pytest.fixture(scope="session")
def browser():
    """Debian's Chromium through playwright (``tests/browser.py``), one per test process."""
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright (a test extra) is not installed")
    from browser import launch

    with playwright.sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


CAMPAIGN_ARGS = ["default", "--seeds", "1-3", "--set", "duration_s=3", "--no-run-reports"]


def evnav_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "evnav.cli", *args]


def _listening(pid: int) -> set[str]:
    """Listening TCP addresses of ``pid`` and its descendants, as ``ip:port``."""
    out = set()
    try:
        procs = [psutil.Process(pid)]
        procs += procs[0].children(recursive=True)
    except psutil.NoSuchProcess:
        return out
    for p in procs:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN:
                    out.add(f"{c.laddr.ip}:{c.laddr.port}")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return out


@pytest.fixture(scope="session")
def short_campaign(tmp_path_factory):
    """``evnav campaign default --seeds 1-3`` of 3 s runs on one worker, SIGKILLed (with its whole
    process group) once the first run's folder exists, then the same command again. Yields the folder,
    the run folders complete at the kill (name -> inode), the addresses the cluster listened on, and
    the second command's result."""
    out = tmp_path_factory.mktemp("campaign") / "c"
    cmd = evnav_cmd("campaign", *CAMPAIGN_ARGS, "--workers", "1", "--out", str(out))
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    listening: set[str] = set()
    deadline = time.monotonic() + 500
    try:
        while not (out / "runs" / "s0001").is_dir():
            assert p.poll() is None, "the campaign ended before its first run was complete"
            assert time.monotonic() < deadline, "no run complete after 500 s"
            listening |= _listening(p.pid)
            time.sleep(0.2)
    finally:
        os.killpg(p.pid, signal.SIGKILL)  # the campaign and its cluster, at whatever instant it is
        p.wait(30)
    killed = {d.name: d.stat().st_ino for d in (out / "runs").iterdir() if not d.name.startswith(".")}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    yield {"out": out, "killed": killed, "listening": listening, "again": again, "cmd": cmd}
