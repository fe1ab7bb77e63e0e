"""The inspection maps' coordinates (report/inspection.py) and the inspection parts of the HTML pages
(report/inspection_page.py), without a browser (tests/test_report_html.py opens the pages in one)."""

import re

import numpy as np
import pytest

from evnav.report.inspection import map_axes
from evnav.report.inspection_page import campaign_columns, campaign_sections, sections
from evnav.sim.inspection_score import score_inspection
from evnav.sim.pooling import inspection_statistics


def _cylinder(R=1.5, half_rad=0.5, length=1.0, z0=3.0):
    """Cells on a cylinder of radius ``R`` about the line y_T = 0, z_T = z0 - R, its top at z_T = z0
    (facing +z_T), ``half_rad`` either side of it."""
    phi, x = np.meshgrid(np.linspace(-half_rad, half_rad, 201), np.linspace(0.0, length, 41))
    phi, x = phi.ravel(), x.ravel()
    centre = np.column_stack([x, R * np.sin(phi), z0 - R + R * np.cos(phi)])
    normal = np.column_stack([np.zeros_like(x), np.sin(phi), np.cos(phi)])
    return centre, normal, phi


def test_a_cylinder_is_unrolled_along_its_axis_and_around_it():
    centre, normal, phi = _cylinder()
    # a handrail's sides: cells standing off the skin with normals across it (left out of the fit)
    rail = np.column_stack([np.linspace(0, 1, 40), np.full(40, 0.2), np.full(40, 3.05)])
    rail_n = np.tile([0.0, 1.0, 0.0], (40, 1))
    m = map_axes(np.vstack([centre, rail]), np.vstack([normal, rail_n]))
    assert m.kind == "unrolled"
    assert m.labels == ("x_T [m]", "y_T, unrolled about x_T (R 1.50 m) [m]")
    uv = m.uv[: len(centre)]
    assert np.abs(uv[:, 0] - centre[:, 0]).max() < 1e-12  # along the axis: x_T itself
    # around: the arc length R phi, counted from the y_T of the cells' centroid (0 but for the rail's pull)
    off = uv[:, 1] - 1.5 * phi
    assert np.ptp(off) < 1e-9 and abs(off[0]) < 1e-4


def test_a_plane_is_seen_along_its_normal_with_t_axes_or_directions():
    rng = np.random.default_rng(3)
    xy = rng.uniform([-0.4, -0.1], [0.4, 0.1], (500, 2))
    flat = np.column_stack([xy + [1.0, 2.0], np.full(500, 0.7)])
    m = map_axes(flat, np.tile([0.0, 0.0, 1.0], (500, 1)))
    assert m.kind == "view" and m.labels == ("x_T [m]", "y_T [m]")
    assert np.abs(m.uv - flat[:, :2]).max() < 1e-12
    # a plane facing (1, 1, 1): no T axis to name; the map keeps the distances in the plane
    n = np.ones(3) / np.sqrt(3)
    e1 = np.array([1.0, -1.0, 0.0]) / np.sqrt(2)
    e2 = np.cross(n, e1)
    tilted = 5.0 + xy[:, :1] * e1 + xy[:, 1:] * e2
    m = map_axes(tilted, np.tile(n, (500, 1)))
    assert m.kind == "view" and all(lab.startswith("along (") and lab.endswith("_T from the centre [m]") for lab in m.labels)
    i, j = rng.integers(0, 500, (2, 200))
    assert np.allclose(np.linalg.norm(m.uv[i] - m.uv[j], axis=1), np.linalg.norm(tilted[i] - tilted[j], axis=1),
                       atol=1e-12)


def _scores(found: list[bool], area=0.5):
    """A scored inspection of defects of 2, 4, 8, ... mm 1 m apart along x_T, found as ``found`` says,
    with one false alarm far from them."""
    n = len(found)
    truth = {"kind": ["crater"] * n, "x_T_m": list(map(float, range(n))), "y_T_m": [0.0] * n, "z_T_m": [0.0] * n,
             "size_mm": [2.0 * 2**k for k in range(n)], "depth_mm": [0.6] * n}
    det = [{"x_T_m": float(k) + 0.002, "y_T_m": 0.0, "z_T_m": 0.0, "size_mm": 2.0 * 2**k, "depth_mm": 0.7,
            "confidence": 1.0} for k in range(n) if found[k]]
    det.append({"x_T_m": 50.0, "y_T_m": 0.0, "z_T_m": 0.0, "size_mm": 3.0, "depth_mm": 1.0, "confidence": 1.0})
    return {"coverage_pct": 90.0, **score_inspection(det, truth, area)}


def _value(html: str, label: str) -> str:
    m = re.search(re.escape(label) + r"</td><td[^>]*>([^<]*)</td>", html)
    assert m, label
    return m.group(1)


def test_campaign_sections_pool_the_runs_scores():
    runs = [{"inspection": _scores([True, False, True])}, {"inspection": {**_scores([True, True, False, False]),
                                                                         "coverage_pct": 80.0}}]
    pooled = {"inspection": inspection_statistics([r["inspection"] for r in runs])}
    assert [c for c, _, _ in campaign_columns(runs)][:3] == ["coverage [%]", "gaps", "detections"]
    (h1, pooled_html), (h2, pod_html) = campaign_sections(runs, pooled)
    assert h1 == "Inspection, pooled" and h2.startswith("Probability of detection")
    assert _value(pooled_html, "coverage, mean over the runs [%]") == "85"
    assert _value(pooled_html, "coverage, least run [%]") == "80"
    assert _value(pooled_html, "defects of the truth, all runs") == "7"
    assert _value(pooled_html, "true positives") == "4" and _value(pooled_html, "missed") == "3"
    assert float(_value(pooled_html, "false alarms per m², pooled")) == pytest.approx(2 / 1.0)  # 2 alarms over 2 x 0.5 m²
    assert float(_value(pooled_html, "position error RMS, pooled [mm]")) == pytest.approx(2.0)  # every hit 2 mm off
    # 2-3 mm bin: both runs' 2 mm defects, both found; 3-5 mm: the 4 mm ones, one found
    assert '<td class="text">2–3</td><td data-v="2">2</td><td data-v="2">2</td>' in pod_html
    assert '<td class="text">3–5</td><td data-v="2">2</td><td data-v="1">1</td>' in pod_html


def test_the_pages_tell_misses_where_the_product_did_not_test(tmp_path):
    truth = {"kind": ["crater"] * 3, "x_T_m": [0.0, 1.0, 2.0], "y_T_m": [0.0] * 3, "z_T_m": [0.0] * 3,
             "size_mm": [4.0, 4.5, 8.0], "depth_mm": [0.6] * 3}
    det = [{"x_T_m": 2.0, "y_T_m": 0.0, "z_T_m": 0.0, "size_mm": 8.0, "depth_mm": 0.6, "confidence": 1.0}]
    insp = {"coverage_pct": 90.0, **score_inspection(det, truth, 0.5, tested=[True, False, True])}
    html = "".join(body or "" for _, body in sections({"inspection": insp, "control": {}}, tmp_path))
    assert "2 defects of the truth" in html and "1 of them where the product did not test" in html
    assert html.count("no: beside a feature") == 1
    # 3-5 mm: two defects, none found, one of them tested: POD where tested 0 of 1
    assert ('<td class="text">3–5</td><td data-v="2">2</td><td data-v="0">0</td><td data-v="0.0">0</td>'
            '<td data-v="1">1</td><td data-v="0.0">0</td>') in html
    (_, pooled_html), _ = campaign_sections([{"inspection": insp}], {"inspection": inspection_statistics([insp])})
    assert "a90, pooled POD curve, where tested" in pooled_html


def test_no_inspection_no_sections(tmp_path):
    assert sections({"nav": {}, "control": {}}, tmp_path) == []
    assert campaign_sections([{"nav": {}}], {}) == [] and campaign_columns([{"nav": {}}]) == []
    # a score that is not a number is shown as '-', not 'nan'
    s = {"inspection": {"coverage_pct": 50.0, "depth_err_rms_mm": float("nan")}, "control": {"clearance_min_m": 0.45}}
    (_, head), *_ = sections(s, tmp_path)
    assert 'data-key="depth_err_rms_mm"><td class="text">depth error RMS [mm]</td><td>-</td>' in head
    assert 'data-key="control.clearance_min_m"' in head and "was not drawn" in "".join(h or "" for _, h in sections(s, tmp_path))
