"""``report.html``: one self-contained page a person opens from disk, for one run or a campaign.

plotly.js is embedded once, inline (``include_plotlyjs=True`` on the first figure only); the page
loads nothing from the network. Tables sort by any column on a click of its header (a few lines of
inline script; cells carry their raw value in ``data-v``).
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
import plotly.io as pio

from evnav.report import figures
from evnav.sim.campaign_folder import write_atomic
from evnav.sim.campaign_results import verdict_of
from evnav.sim.pooling import mc_mean

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
th, td { border: 1px solid #ddd; padding: 3px 7px; text-align: right; }
th { background: #f4f4f4; } table.sortable th { cursor: pointer; user-select: none; }
table.sortable th[data-order=asc]::after { content: " \\25B2"; } table.sortable th[data-order=desc]::after { content: " \\25BC"; }
td.text, th.text { text-align: left; } .fail { color: #b00; font-weight: bold; } .pass { color: #070; }
.scroll { overflow-x: auto; } p.note { color: #555; font-size: 0.9em; }
"""

_SORT_JS = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("th").forEach(function (th, i) {
    th.addEventListener("click", function () {
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var asc = th.getAttribute("data-order") !== "asc";
      table.querySelectorAll("th").forEach(function (h) { h.removeAttribute("data-order"); });
      th.setAttribute("data-order", asc ? "asc" : "desc");
      function key(r) { var c = r.cells[i], v = c.hasAttribute("data-v") ? c.getAttribute("data-v") : c.textContent;
                        var x = parseFloat(v); return isNaN(x) ? v : x; }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        var c = (typeof x === "number" && typeof y === "number") ? x - y : String(x).localeCompare(String(y));
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def fmt_value(v) -> str:
    """A table cell's text: 4 significant digits for floats, "nan", blank for None."""
    if isinstance(v, bool) or v is None:
        return "" if v is None else str(v)
    if isinstance(v, (float, np.floating)):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def table(columns: list[str], rows: list[list], *, sortable: bool = False, links: dict[int, str] | None = None,
          classes: dict[int, str] | None = None, formats: dict[int, str] | None = None) -> str:
    """An HTML table; ``links[row]`` makes the row's first cell a link, ``classes[row]`` styles the row,
    ``formats[column]`` formats that column's numbers (a format spec, e.g. ``.4f``; default 4 digits)."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for k, row in enumerate(rows):
        cells = []
        for j, v in enumerate(row):
            f = (formats or {}).get(j)
            text = html.escape(format(v, f) if f and isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
                               else fmt_value(v))
            if j == 0 and links and k in links:
                text = f'<a href="{html.escape(links[k])}">{text}</a>'
            num = isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
            attr = f' data-v="{v!r}"' if num else ' class="text"'
            cells.append(f"<td{attr}>{text}</td>")
        cls = f' class="{classes[k]}"' if classes and k in classes else ""
        body.append(f"<tr{cls}>{''.join(cells)}</tr>")
    cls = ' class="sortable"' if sortable else ""
    return f'<div class="scroll"><table{cls}><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table></div>'


def write_page(path: Path, title: str, sections: list[tuple[str, object]]) -> Path:
    """Write ``sections`` (``(heading, HTML text or plotly figure or None)``) as one page, atomically."""
    parts, first = [], True
    for heading, item in sections:
        if item is None:
            continue
        if heading:
            parts.append(f"<h2>{html.escape(heading)}</h2>")
        if isinstance(item, str):
            parts.append(item)
        else:
            parts.append(pio.to_html(item, full_html=False, include_plotlyjs=first,
                                     config={"displaylogo": False, "responsive": True}))
            first = False
    text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>\n" + "\n".join(parts)
            + f"\n<script>{_SORT_JS}</script></body></html>\n")
    path = Path(path)
    write_atomic(path, text)
    return path


def _limits_table(limits: dict, values: dict[str, list[float]]) -> str:
    """Each bound with how many of the runs meet it."""
    rows = []
    for name, (kind, lim) in limits.items():
        v = [x for x in values.get(name, []) if x is not None]
        if not v:
            continue
        ok = sum(1 for x in v if (x <= lim if kind == "max" else x >= lim))
        rows.append([name, f"{'≤' if kind == 'max' else '≥'} {lim:.4g}", f"{ok} of {len(v)}",
                     min(v) if kind == "min" else max(v)])
    return table(["quantity", "bound", "runs meeting it", "worst"], rows)


def run_page(path: Path, trace: dict, summary: dict, limits: dict, failed: list[str],
             inspection: list[tuple[str, str | None]] = ()) -> Path:
    """The page of one run (``evnav simulate``): summary, bounds, the ``inspection`` sections
    (:func:`evnav.report.inspection_page.sections`), errors with σ, NEES, NIS, standoff."""
    nav, ctl = summary["nav"], summary["control"]
    key = [("position error RMS [mm]", nav["pos_err_rms_m"] * 1e3), ("position error max [mm]", nav["pos_err_max_m"] * 1e3),
           ("position error at the end [mm]", nav["pos_err_final_m"] * 1e3),
           ("attitude error RMS [deg]", nav["att_err_rms_deg"]), ("mean NEES", nav["nees_mean"]),
           ("NIS / dof (accepted)", nav["nis_mean_per_dof"]), ("fixes accepted", nav["fixes_accepted"]),
           ("fixes rejected", nav["fixes_rejected"]), ("longest beyond 3σ [s]", nav.get("beyond_3sigma_max_s")),
           ("standoff min [m]", ctl["standoff_min_m"]), ("standoff max [m]", ctl["standoff_max_m"]),
           ("clearance min, every step [m]", ctl.get("clearance_min_m")), ("keep-out events", ctl.get("keepout_events")),
           ("speed max [cm/s]", ctl["speed_max_mps"] * 100), ("propellant [g]", ctl["propellant_kg"] * 1e3),
           ("loop wall time [s]", summary["wall_time_s"])]
    verdict = ('<p class="pass">meets the scenario\'s bounds</p>' if not failed else
               '<p class="fail">outside the bounds: ' + html.escape("; ".join(failed)) + "</p>")
    values = {name: [_get(summary, name)] for name in limits}
    t, ts = trace["t"], trace["t_s"]
    k = slice(None, None, max(1, len(t) // max(1, len(ts))))
    sections = [
        ("", verdict + table(["quantity", "value"], [[a, b] for a, b in key])),
        ("Bounds", _limits_table(limits, values)),
        *inspection,
        ("Position error", figures.error_sigma(ts, trace["pos_err_mm"], trace["pos_sigma_mm"], "mm", "position error (O)")),
        ("Attitude error", figures.error_sigma(ts, trace["att_err_deg"], trace["att_sigma_deg"], "deg",
                                               "attitude error (B)")),
        ("NEES", figures.nees_over_time(t[k], trace["nees"][k], 1)),
        ("NIS", figures.nis_binned(trace["fix_t"], trace["fix_nis"], trace["fix_dof"], summary["duration_s"])),
        ("Standoff", figures.standoff(ts, None, trace["standoff_m"], None, (limits["control.standoff_min_m"][1],
                                                                      limits["control.standoff_max_m"][1]), "standoff")),
    ]
    title = f"evnav run: {summary.get('scenario') or 'scenario'} seed {summary['seed']}, {summary['duration_s']:g} s"
    return write_page(path, title, sections)


def _get(summary: dict, dotted: str):
    sec, key = dotted.split(".", 1)
    v = summary.get(sec, {}).get(key)
    return None if v is None else float(v)


RUN_COLUMNS = [  # (heading, summary path, factor)
    ("pos RMS [mm]", "nav.pos_err_rms_m", 1e3), ("pos max [mm]", "nav.pos_err_max_m", 1e3),
    ("pos end [mm]", "nav.pos_err_final_m", 1e3), ("att RMS [deg]", "nav.att_err_rms_deg", 1.0),
    ("NEES mean", "nav.nees_mean", 1.0), ("NIS/dof", "nav.nis_mean_per_dof", 1.0),
    ("beyond 3σ [s]", "nav.beyond_3sigma_max_s", 1.0), ("fixes acc", "nav.fixes_accepted", 1),
    ("standoff min [m]", "control.standoff_min_m", 1.0), ("standoff max [m]", "control.standoff_max_m", 1.0),
    ("speed max [cm/s]", "control.speed_max_mps", 100.0), ("RTF", "realtime_factor", 1.0),
]


def _col(summary: dict, path: str, f):
    node = summary
    for p in path.split("."):
        node = node.get(p) if isinstance(node, dict) else None
    return None if node is None else node * f


def campaign_page(path: Path, title: str, runs: list[dict], traces: dict[int, dict], pooled: dict,
                  limits: dict, worst: int = 5) -> Path:
    """The campaign's page. ``runs``: one dict per seed with ``seed``, ``status``, ``violations``,
    ``folder`` (relative to the page), ``summary`` (None for a failed run); ``traces`` by seed."""
    from evnav.report.inspection_page import campaign_columns, campaign_sections

    ok = [r for r in runs if r["summary"] is not None]
    s = [r["summary"] for r in ok]
    columns = RUN_COLUMNS + campaign_columns(s)
    rows, links, classes = [], {}, {}
    for k, r in enumerate(runs):
        rows.append([r["seed"], r["status"], verdict_of(r)]
                    + [_col(r["summary"], p, f) if r["summary"] else None for _, p, f in columns])
        links[k] = _link(r)
        if r["status"] != "ok" or r["violations"]:
            classes[k] = "fail"
    run_table = table(["seed", "status", "bounds"] + [c for c, _, _ in columns], rows, sortable=True,
                      links=links, classes=classes)
    bad = sorted(ok, key=lambda r: -r["summary"]["nav"]["pos_err_rms_m"])[:worst]
    worst_rows = [[r["seed"], r["summary"]["nav"]["pos_err_rms_m"] * 1e3, r["summary"]["nav"]["pos_err_final_m"] * 1e3,
                   "; ".join(r["violations"]) or "-"] for r in bad]
    worst_rows += [[r["seed"], None, None, "run raised: see campaign.log"] for r in runs if r["status"] != "ok"]
    worst_html = table(["seed", "pos RMS [mm]", "pos end [mm]", "outside bounds"], worst_rows,
                       links={k: _link(r) for k, r in enumerate(bad + [r for r in runs if r["status"] != "ok"])})
    sections = [("", f'<p class="note">{len(runs)} runs: {len(ok)} flown, {len(runs) - len(ok)} failed; '
                     f"{pooled['bounds']['runs_meeting']} meet every bound; {len(pooled['divergences'])} diverged. "
                     "Every scalar of every summary is in campaign.csv, the pooled figures in campaign.json.</p>"),
                ("Pooled figures", _pooled_table(pooled)),
                ("Bounds", _limits_table(limits, {n: [_get(x, n) for x in s] for n in limits})),
                *campaign_sections(s, pooled)]
    if ok:
        tr = [traces[r["seed"]] for r in ok]
        t, nees = mc_mean([x["t"] for x in tr], [x["nees"] for x in tr])
        k = slice(None, None, max(1, len(t) // max(1, len(tr[0]["t_s"]))))
        sections += [
            ("Errors", figures.histograms([("position RMS [mm]", [x["nav"]["pos_err_rms_m"] * 1e3 for x in s], None),
                                           ("position at the end [mm]", [x["nav"]["pos_err_final_m"] * 1e3 for x in s],
                                            limits["nav.pos_err_final_m"][1] * 1e3),
                                           ("attitude RMS [deg]", [x["nav"]["att_err_rms_deg"] for x in s], None)],
                                          "distributions over the runs")),
            ("", figures.normalized_errors(_ratios(tr, "pos_err_mm", "pos_sigma_mm", pooled["settle_s"]), "position")),
            ("", figures.normalized_errors(_ratios(tr, "att_err_deg", "att_sigma_deg", pooled["settle_s"]), "attitude")),
            ("NEES", figures.nees_over_time(t[k], nees[k], len(tr))),
            ("NIS", figures.nis_binned(np.concatenate([x["fix_t"] for x in tr]), np.concatenate([x["fix_nis"] for x in tr]),
                                       np.concatenate([x["fix_dof"] for x in tr]), max(x["duration_s"] for x in s))),
            ("Standoff and clearance", _standoff_envelope(tr, limits)),
            ("", figures.histograms([("closest approach [m]", [x["control"].get("clearance_min_m", x["control"]["standoff_min_m"])
                                                               for x in s], limits["control.standoff_min_m"][1]),
                                     ("farthest [m]", [x["control"]["standoff_max_m"] for x in s],
                                      limits["control.standoff_max_m"][1])], "clearance: each run's extremes")),
        ]
    sections += [("Worst runs", worst_html), ("Runs (click a heading to sort)", run_table)]
    return write_page(path, title, sections)


def _link(r: dict) -> str:
    return f"{r['folder']}/report.html" if r.get("has_report") else f"{r['folder']}/"


def _ratios(traces, err_key, sig_key, settle_s) -> np.ndarray:
    return np.concatenate([(x[err_key] / x[sig_key])[x["t_s"] >= settle_s] for x in traces])


def _standoff_envelope(traces, limits):
    n = min(len(x["t_s"]) for x in traces)
    a = np.array([x["standoff_m"][:n] for x in traces])
    return figures.standoff(traces[0]["t_s"][:n], a.min(axis=0), np.median(a, axis=0), a.max(axis=0),
                            (limits["control.standoff_min_m"][1], limits["control.standoff_max_m"][1]),
                            "median over the runs")


def _pooled_table(p: dict) -> str:
    iv = lambda a: f"[{a[0]:.4g}, {a[1]:.4g}]"  # noqa: E731
    rows = []
    e = p.get("errors")
    if e:
        rows += [["position error RMS, pooled [mm]", e["pos_rms_pooled_m"] * 1e3, f"max run {e['pos_rms_max_m'] * 1e3:.4g}", ""],
                 ["attitude error RMS, pooled [deg]", e["att_rms_pooled_deg"], f"max run {e['att_rms_max_deg']:.4g}", ""]]
    if p.get("nees"):
        n = p["nees"]
        rows += [["MC mean NEES, time average", n["time_average"], iv(n["interval"]), _yes(n["time_average_inside"])],
                 ["MC mean NEES, record times inside", n["fraction_inside"], "0.95 expected", ""]]
    if p.get("nis"):
        n = p["nis"]
        rows.append(["pooled NIS / dof", n["per_dof"], iv(n["per_dof_interval"]), _yes(n["inside"])])
    for name, label in (("b_g", "gyro bias (err/σ)² at the end"), ("b_a", "accelerometer bias (err/σ)² at the end"),
                        ("thrust_scale", "thrust scale (err/σ)² at the end")):
        b = p.get("bias", {}).get(name)
        if b:
            rows.append([label, b["mean_square"], iv(b["interval"]), _yes(b["inside"])])
    return table(["measure", "value", "χ² interval / note", "inside"], rows)


def _yes(b: bool) -> str:
    return "yes" if b else "no"
