"""Open a ``report.html`` in Debian's Chromium driven by playwright (no browser download): the
helpers of the browser tests (``test_report_html.py``, ``test_campaign.py``); the ``browser`` fixture
is in ``conftest.py``."""

import shutil
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

needs_chromium = pytest.mark.skipif(
    not Path(CHROMIUM).is_file() or shutil.which("chromium") is None,
    reason="Debian's chromium is not installed (make test installs it with apt-get when run as root): "
           "the report.html browser test needs /usr/bin/chromium")


def launch(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, args=ARGS)


def open_page(browser, path: Path):
    """Open ``path``; returns (page, console errors, non-file requests)."""
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    errors, requests = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))

    def route(r):
        if r.request.url.startswith("file:"):
            r.continue_()
        else:
            requests.append(r.request.url)
            r.abort()

    page.route("**/*", route)
    page.goto(path.resolve().as_uri(), wait_until="load")
    page.wait_for_function("document.querySelectorAll('.js-plotly-plot .main-svg').length > 0", timeout=30000)
    page.wait_for_timeout(500)
    return page, errors, requests


def plot_count(page) -> int:
    return page.locator(".js-plotly-plot").count()
