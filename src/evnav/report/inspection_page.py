"""The "Inspection" part of a run's ``report.html``: the headline figures of ``summary.inspection``
(with ``control.clearance_min_m``), the gaps with their centres, POD by size, the first detections of
``inspection/detections.csv`` and the missed truth, and the two maps embedded as base64 PNG (the page
stays one self-contained file).

Headline cells carry their summary key in ``data-key`` and the raw value in ``data-v``.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

from evnav.inspection.files import read_detections
from evnav.report.html import fmt_value, table

# (label, summary.inspection key, factor); rows whose key the summary lacks are left out
HEADLINE = [
    ("region area [m²]", "region_area_m2", 1.0), ("coverage [%]", "coverage_pct", 1.0),
    ("gaps over 10 cm²", "gaps_n", 1), ("largest gap [cm²]", "gap_area_max_cm2", 1.0),
    ("detections", "detections_n", 1), ("true positives", "true_positives", 1), ("missed", "missed_n", 1),
    ("false alarms", "false_alarms_n", 1), ("false alarms per m²", "false_alarms_per_m2", 1.0),
    ("depth error RMS [mm]", "depth_err_rms_mm", 1.0),
    ("depth error over its allowance max(0.2 mm, 10 %), RMS", "depth_err_allowance_rms", 1.0),
    ("position error RMS [mm]", "position_err_rms_mm", 1.0), ("as-built error RMS [mm]", "asbuilt_err_rms_mm", 1.0),
    ("survey time [s]", "survey_time_s", 1.0),
    ("propellant [g]", "propellant_kg", 1e3), ("keep-out events", "keepout_events", 1),
]
_XYZ = {1: ".4f", 2: ".4f", 3: ".4f"}  # columns of T coordinates [m]: to 0.1 mm
FIRST_ROWS = 20  # detections and missed defects listed on the page


def _num(v, f):
    """``v * f`` as a plain int or float (``f`` an int keeps counts whole); None for a missing or
    non-finite value (summary.json writes those as null)."""
    if v is None or isinstance(v, bool):
        return None
    x = float(v) * f
    if not math.isfinite(x):
        return None
    return int(round(x)) if isinstance(f, int) else x


def _headline(insp: dict, clearance_m) -> str:
    rows = [(label, key, _num(insp[key], f)) for label, key, f in HEADLINE if key in insp]
    curve = insp.get("pod_curve") or {}
    for k, label in (("a90_mm", "a90, POD curve [mm]"), ("a90_95_mm", "a90/95, POD curve [mm]")):
        if k in curve:
            rows.append((f"{label} (defects ≥ {curve.get('depth_min_mm', 0):g} mm deep or high)", f"pod_curve.{k}",
                         _num(curve[k], 1.0)))
    if clearance_m is not None:
        rows.append(("least clearance, every step [m]", "control.clearance_min_m", _num(clearance_m, 1.0)))
    body = "".join(f'<tr data-key="{html.escape(key)}"><td class="text">{html.escape(label)}</td>'
                   + (f'<td data-v="{v!r}">{html.escape(fmt_value(v))}</td>' if v is not None else "<td>-</td>") + "</tr>"
                   for label, key, v in rows)
    return (f'<div class="scroll"><table id="inspection-headline"><thead><tr><th>quantity</th><th>value</th></tr>'
            f"</thead><tbody>{body}</tbody></table></div>")


def _gaps(gaps) -> str:
    if not gaps:
        return '<p class="note">No uncovered patch over 10 cm².</p>'
    rows = [[f"G{k + 1}", *(float(c) for c in g.centre_T), float(g.area_m2) * 1e4] for k, g in enumerate(gaps)]
    return table(["gap", "x_T [m]", "y_T [m]", "z_T [m]", "area [cm²]"], rows, sortable=True, formats=_XYZ)


def _pod(insp: dict) -> str | None:
    bins = insp.get("pod_by_size")
    if not bins:
        return None
    split = all("n_tested" in b for b in bins)  # the defects where the product sought damage
    rows = [[f"≥ {b['depth_min_mm']:g}", f"{b['d_min_mm']:g}–{b['d_max_mm']:g}", b["n"], b["detected"],
             b["detected"] / b["n"] if b["n"] else None]
            + ([b["n_tested"], b["detected_tested"] / b["n_tested"] if b["n_tested"] else None] if split else [])
            for b in bins]
    head = ["depth or height [mm]", "size [mm]", "defects", "detected", "POD"]
    return ('<p class="note">Defects of each size bin found (a defect is found when a detection lies within the '
            "scorer's gate: docs/inspection-scoring.md); the first rows count every defect, the others those at "
            "least as deep or high as their class"
            + ("; tested: the defects whose centre lies where the product sought damage, outside its masks beside "
               "the model's features (pale green on the coverage map)" if split else "") + ".</p>"
            + table(head + (["tested", "POD where tested"] if split else []), rows, sortable=True))


def _detections(folder: Path) -> str | None:
    path = folder / "detections.csv"
    if not path.is_file():
        return None
    det = read_detections(path)
    rows = [[d.x_T_m, d.y_T_m, d.z_T_m, d.size_mm, d.depth_mm, d.confidence, d.n_points] for d in det[:FIRST_ROWS]]
    note = (f'<p class="note">{"The first " + str(FIRST_ROWS) if len(det) > FIRST_ROWS else "All"} of '
            f"{len(det)} detections; every one in <code>inspection/detections.csv</code> (depth negative: a "
            "protrusion's height).</p>")
    return note + table(["x_T [m]", "y_T [m]", "z_T [m]", "size [mm]", "depth [mm]", "confidence", "points"], rows,
                        sortable=True, formats={0: ".4f", 1: ".4f", 2: ".4f", 3: ".1f", 4: ".2f", 5: ".3f"})


def _missed(insp: dict) -> str | None:
    missed = insp.get("missed")
    if missed is None:
        return None
    if not missed:
        return '<p class="note">Every defect of the truth was found.</p>'
    split = all("tested" in m for m in missed)
    rows = [[m["kind"], m["x_T_m"], m["y_T_m"], m["z_T_m"], m["size_mm"], _num(m["depth_mm"], 1.0)]
            + (["yes" if m["tested"] else "no: beside a feature"] if split else []) for m in missed[:FIRST_ROWS]]
    note = (f'<p class="note">{len(missed)} defects of the truth (<code>inspection/damage_truth.csv</code>) '
            f"without a detection{', the first ' + str(FIRST_ROWS) if len(missed) > FIRST_ROWS else ''}"
            + (f"; {sum(not m['tested'] for m in missed)} of them where the product did not test" if split else "")
            + ".</p>")
    return note + table(["kind", "x_T [m]", "y_T [m]", "z_T [m]", "size [mm]", "depth [mm]"]
                        + (["tested"] if split else []), rows, sortable=True, formats={**_XYZ, 4: ".1f", 5: ".2f"})


def _image(folder: Path, name: str, alt: str) -> str:
    path = folder / name
    if not path.is_file():
        return f'<p class="note">{html.escape(name)} was not drawn (a run without plots).</p>'
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img class="map" alt="{html.escape(alt)}" src="data:image/png;base64,{data}" '
            f'style="max-width:100%"><figcaption class="note">inspection/{html.escape(name)}</figcaption></figure>')


def sections(summary: dict, folder: Path, gaps=()) -> list[tuple[str, str | None]]:
    """The page's inspection sections ``(heading, HTML)`` of a run with an inspection (``summary`` its
    summary, ``folder`` its ``inspection/`` folder, ``gaps`` the product's :class:`Gap` list); none
    without one."""
    insp = summary.get("inspection")
    if not insp:
        return []
    folder = Path(folder)
    return [("Inspection", _headline(insp, summary.get("control", {}).get("clearance_min_m"))),
            ("Gaps (uncovered patches over 10 cm², numbered as on the coverage map)", _gaps(gaps)),
            ("Probability of detection by size", _pod(insp)),
            ("Detections", _detections(folder)),
            ("Missed defects", _missed(insp)),
            ("Coverage map", _image(folder, "coverage.png", "coverage map")),
            ("Deviation map", _image(folder, "deviation.png", "deviation map"))]


# campaign report: a column per run (heading, summary path, factor), shown when a run has an inspection
CAMPAIGN_COLUMNS = [("coverage [%]", "inspection.coverage_pct", 1.0), ("gaps", "inspection.gaps_n", 1),
                    ("detections", "inspection.detections_n", 1), ("true pos", "inspection.true_positives", 1),
                    ("missed", "inspection.missed_n", 1), ("FA/m²", "inspection.false_alarms_per_m2", 1.0)]


def campaign_columns(summaries: list[dict]) -> list[tuple[str, str, object]]:
    """:data:`CAMPAIGN_COLUMNS` when any of the runs' summaries has an inspection, else none."""
    return CAMPAIGN_COLUMNS if any(s.get("inspection") for s in summaries) else []


def campaign_sections(summaries: list[dict], pooled: dict) -> list[tuple[str, str | None]]:
    """The campaign page's inspection sections: coverage over the runs and, when the runs were scored
    against a damage truth, the pooled scores (``pooled["inspection"]``, :func:`evnav.sim.pooling.inspection_statistics`)
    with POD by size; none when no run has an inspection."""
    cov = [float(s["inspection"]["coverage_pct"]) for s in summaries if s.get("inspection")]
    if not cov:
        return []
    rows = [["runs with an inspection", len(cov)], ["coverage, mean over the runs [%]", sum(cov) / len(cov)],
            ["coverage, least run [%]", min(cov)]]
    p = pooled.get("inspection")
    if p:
        rows += [["defects of the truth, all runs", p["defects_n"]], ["true positives", p["true_positives"]],
                 ["missed", p["missed_n"]], ["false alarms per m², pooled", _num(p["false_alarms_per_m2"], 1.0)],
                 ["depth error RMS, pooled [mm]", _num(p["depth_err_rms_mm"], 1.0)],
                 ["depth error over its allowance max(0.2 mm, 10 %), RMS, pooled",
                  _num(p.get("depth_err_allowance_rms"), 1.0)],
                 ["position error RMS, pooled [mm]", _num(p["position_err_rms_mm"], 1.0)],
                 ["as-built error RMS, pooled [mm]", _num(p["asbuilt_err_rms_mm"], 1.0)]]
        for key, where in (("pod_curve", ""), ("pod_curve_tested", ", where tested")):
            c = p.get(key) or {}
            for k, label in (("a90_mm", "a90"), ("a90_95_mm", "a90/95")):
                if k in c:
                    rows.append([f"{label}, pooled POD curve{where} (≥ {c.get('depth_min_mm', 0):g} mm deep or high) "
                                 "[mm]", _num(c[k], 1.0)])
    out = [("Inspection, pooled", table(["quantity", "value"], rows))]
    if p:
        out.append(("Probability of detection by size, pooled", _pod(p)))
    return out
