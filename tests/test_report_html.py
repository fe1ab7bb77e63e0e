"""report.html in a real headless browser: Debian's Chromium driven by playwright (no browser download).

Each page opens from disk, renders its plots with no console error and makes no network request (every
request that is not a file is routed, recorded and aborted). The campaign's page is tested in
``test_campaign.py``, beside the campaign it shows (computed once per test worker).
"""

import pytest

from browser import needs_chromium, open_page, plot_count
from evnav.config import parse_config
from evnav.sim.run import run

pytestmark = needs_chromium


def test_run_page_renders_offline(browser, tmp_path):
    out = tmp_path / "run"
    run(parse_config({"duration_s": 4, "seed": 2}), out_dir=out, plots=False)
    html = (out / "report.html").read_text()
    assert html.count("* plotly.js v") == 1 and "<script src" not in html  # embedded once, nothing loaded
    page, errors, requests = open_page(browser, out / "report.html")
    assert errors == [] and requests == []
    assert plot_count(page) >= 4  # position, attitude, NEES, standoff (NIS where fixes were tested)
    assert page.locator("h1").inner_text().startswith("evnav run: default seed 2")
    assert "Inspection" not in page.locator("h2").all_inner_texts() and page.locator("img").count() == 0
    page.close()


def _cells(page, heading: str, col: int) -> list[str]:
    """The texts of column ``col`` (from 0) of the first table after the ``h2`` starting with ``heading``."""
    return page.locator(f"xpath=//h2[starts-with(normalize-space(.), '{heading}')]/following-sibling::div[1]"
                        f"//tbody/tr/td[{col + 1}]").all_inner_texts()


@pytest.mark.slow
def test_run_page_shows_the_inspection(browser, tmp_path):
    """damage-demo's first 12 s: the Inspection section's numbers read back from the DOM equal summary.json's,
    its tables the files' rows, its maps the PNG files, offline and without a console error."""
    import base64
    import csv
    import json

    from evnav.report.inspection_page import FIRST_ROWS, HEADLINE
    from evnav.sim.run import resolve_scenario

    out = tmp_path / "run"
    run(resolve_scenario("damage-demo", {"duration_s": 12.0}), out_dir=out)
    summary = json.loads((out / "summary.json").read_text())
    insp = summary["inspection"]
    page, errors, requests = open_page(browser, out / "report.html")
    assert errors == [] and requests == []
    heads = page.locator("h2").all_inner_texts()
    assert "Inspection" in heads and heads.index("Inspection") < heads.index("Position error")
    shown = {}
    for row in page.locator("#inspection-headline tbody tr").all():
        v = row.locator("td").nth(1).get_attribute("data-v")
        shown[row.get_attribute("data-key")] = None if v is None else float(v)
    for _, key, f in HEADLINE:
        want = insp[key]
        assert shown[key] == (None if want is None else pytest.approx(want * f, rel=1e-12)), key
    assert shown["control.clearance_min_m"] == pytest.approx(summary["control"]["clearance_min_m"], rel=1e-12)
    assert insp["detections_n"] > 0 and insp["true_positives"] > 0  # the protrusion lies in the first 12 s
    with (out / "inspection" / "detections.csv").open() as fh:
        det = list(csv.DictReader(fh))
    x = _cells(page, "Detections", 0)
    assert len(x) == min(FIRST_ROWS, len(det)) and [float(v) for v in x] == [pytest.approx(float(r["x_T_m"]), abs=1e-4)
                                                                             for r in det[:len(x)]]
    assert len(_cells(page, "Gaps", 0)) == insp["gaps_n"]
    if insp["gaps_n"]:
        assert max(float(v) for v in _cells(page, "Gaps", 4)) == pytest.approx(insp["gap_area_max_cm2"], rel=1e-3)
    # every defect of the truth file in one size bin of the first depth class
    with (out / "inspection" / "damage_truth.csv").open() as fh:
        n_truth = sum(1 for _ in csv.DictReader(fh))
    depth, n = _cells(page, "Probability", 0), _cells(page, "Probability", 2)
    assert sum(int(k) for d, k in zip(depth, n) if d == "≥ 0") == n_truth and len(n) == len(insp["pod_by_size"])
    assert len(_cells(page, "Missed", 0)) == min(FIRST_ROWS, insp["missed_n"])
    maps = page.locator("img.map")
    assert maps.count() == 2
    for k, name in enumerate(("coverage.png", "deviation.png")):
        src = maps.nth(k).get_attribute("src")
        assert base64.b64decode(src.split(",", 1)[1]) == (out / "inspection" / name).read_bytes()
        assert maps.nth(k).evaluate("e => e.complete && e.naturalWidth") > 500  # decoded by the browser
    page.close()
