"""report.html: the run report for a person, beside report.json (which stays the record).

A self-contained page (inline CSS, pictures by relative name): parameters, how ε_max was chosen,
the checks as a table (passed, value, limit), counts, timings, the pictures, the layers to open in
QGIS. A small script marks ``<body data-images="loaded/total">`` once the pictures have loaded, so
a headless browser can tell a complete page from one with a broken picture.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

_PICTURES = [
    ("relief", "Shaded relief of the integrated model (LR green, transition blue, HR yellow), heights exaggerated "
               "x3: a height step between faces would show as a dark line, a gap as magenta; the object's own walls "
               "are dark lines too"),
    ("view", "Plan view of the integrated model in the paper's colours"),
    ("d_n_map", "Normalised distance d_n on the transition surface: 1 at the inner border (HR), 0 at the outer border (LR)"),
    ("density", "Mean triangle size against d_n: it falls towards the object"),
    ("simplification_curve", "Simplification curve: triangles left against ε_max, with the chosen ε_max"),
]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: .5em 0; } td, th { border: 1px solid #ccc; padding: .25em .6em; text-align: left; }
th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.fail td { background: #fde0dc; } .pass { color: #1a7f37; font-weight: bold; } .fail { color: #c62828; font-weight: bold; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; } figcaption { color: #555; font-size: .9em; }
code { background: #f3f3f3; padding: 0 .2em; }
"""


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v, default=str)
    return "" if v is None else str(v)


def _table(rows: list[tuple[str, Any]], head: tuple[str, str] = ("", "")) -> str:
    out = ["<table>"]
    if any(head):
        out.append(f"<tr><th>{html.escape(head[0])}</th><th>{html.escape(head[1])}</th></tr>")
    for k, v in rows:
        cls = ' class="num"' if isinstance(v, (int, float)) else ""
        out.append(f"<tr><td>{html.escape(str(k))}</td><td{cls}>{html.escape(_fmt(v))}</td></tr>")
    return "\n".join(out + ["</table>"])


def _checks(checks: list[dict]) -> str:
    out = ["<table>", "<tr><th>check</th><th>passed</th><th>value</th><th>limit</th><th>details</th></tr>"]
    for c in checks:
        passed = c.get("passed")
        mark = '<span class="pass">pass</span>' if passed is True else ('<span class="fail">FAIL</span>' if passed is False else "—")
        details = {k: v for k, v in c.items() if k not in ("name", "passed", "value", "limit")}
        out.append(f'<tr{" class=fail" if passed is False else ""}><td>{html.escape(str(c.get("name")))}</td>'
                   f'<td>{mark}</td><td class="num">{html.escape(_fmt(c.get("value")))}</td>'
                   f'<td class="num">{html.escape(_fmt(c.get("limit")))}</td>'
                   f'<td>{html.escape(_fmt(details)) if details else ""}</td></tr>')
    return "\n".join(out + ["</table>"])


def render(report: dict) -> str:
    """The page for one run's report dict (as written to report.json)."""
    run = report.get("run_id")
    checks = report.get("checks", [])
    n_fail = sum(1 for c in checks if c.get("passed") is False)
    verdict = ('<p class="pass">All checks passed.</p>' if not n_fail
               else f'<p class="fail">{n_fail} check(s) FAILED.</p>')
    eps = report.get("epsilon") or {}
    files = report.get("files", {})
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>collar run {html.escape(str(run))}</title><style>{_CSS}</style></head><body>",
        f"<h1>collar run {html.escape(str(run))}</h1>",
        "<p>Transition surface between a high-resolution mesh and a terrain TIN (Agugiaro &amp; Kolbe 2012).</p>",
        verdict,
        "<h2>Inputs and parameters</h2>",
        _table(list((report.get("inputs") or {}).items()) + list((report.get("params") or {}).items()), ("parameter", "value")),
        "<h2>ε<sub>max</sub></h2>",
        _table([("value (m)", eps.get("value")), ("strategy", eps.get("strategy")), ("reason", eps.get("reason"))]),
        "<h2>Checks</h2>", _checks(checks),
        "<h2>Pictures</h2>",
    ]
    for key, caption in _PICTURES:
        if key in files:
            src = html.escape(files[key])
            parts.append(f'<figure><img src="{src}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>')
    parts += ["<h2>Counts</h2>", _table(sorted((report.get("counts") or {}).items()), ("count", "value"))]
    if report.get("integrated"):
        parts += ["<h2>Integrated model</h2>", _table(list(report["integrated"].items()), ("faces", "number"))]
    if report.get("simplification"):
        parts += ["<h2>Simplification</h2>", _table(list(report["simplification"].items()))]
    if report.get("layers"):
        parts += ["<h2>Layers in the database</h2><p>Open them in QGIS (styled) or copy them with "
                  "<code>ogr2ogr -f GPKG run.gpkg PG:... LAYER</code>; <code>collar qgis "
                  f"{html.escape(str(run))} -o run.qgz</code> writes a project with all of them.</p>",
                  "<ul>" + "".join(f"<li><code>{html.escape(n)}</code></li>" for n in report["layers"]) + "</ul>"]
    timings = {**(report.get("timings") or {}), **(report.get("command_timings") or {})}
    parts += ["<h2>Timings (s)</h2>", _table(sorted(timings.items()), ("step", "seconds"))]
    parts += ["""<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute('data-images', ok + '/' + imgs.length);
});
</script>""", "</body></html>"]
    return "\n".join(parts)


def write_report_html(out_dir: Path, report: dict) -> Path:
    path = Path(out_dir) / "report.html"
    path.write_text(render(report), encoding="utf-8")
    return path
