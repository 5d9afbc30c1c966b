"""The report page's building blocks: CSS, the slider script, figures, tables, numbers and the page frame.

The page is self-contained (no network, no JavaScript library): images are referenced relative to the
report folder, charts are inline SVG (:mod:`matedit.app.report.charts`) and a few lines of inline script
drive the approx/reference sliders. The sections render their own parts with these helpers.
"""
from __future__ import annotations

import html
import json

from .charts import format_number

__all__ = ["img", "slider", "table", "num", "page"]

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1400px;padding:0 1em;color:#222}
h2{border-bottom:2px solid #ccc;padding-bottom:.2em;margin-top:2em}
.row{display:flex;flex-wrap:wrap;gap:10px;align-items:flex-start}
figure{margin:0}figcaption{font-size:12px;color:#555;text-align:center}
img.px{width:240px;height:auto;image-rendering:pixelated;display:block}
table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #ddd;padding:2px 8px;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.cmp{position:relative;width:240px;display:inline-block;cursor:ew-resize}
.cmp img{width:240px;image-rendering:pixelated;display:block}
.cmp img.top{position:absolute;left:0;top:0;clip-path:inset(0 50% 0 0)}
.cmp input{width:240px;display:block}
.note{font-size:13px;color:#444;max-width:1000px}.warn{color:#a00}
.fails{color:#d00000;font-weight:bold}.degraded{color:#b07000}.ok{color:#2a7d2a}
nav a{margin-right:1em}
"""

_JS = """
document.querySelectorAll('.cmp').forEach(function(c){
  var top=c.querySelector('img.top'), r=c.querySelector('input');
  function set(v){top.style.clipPath='inset(0 '+(100-v)+'% 0 0)';}
  r.addEventListener('input',function(){set(r.value);});
  c.querySelector('button').addEventListener('click',function(){
    r.value=(Number(r.value)>50)?0:100; set(r.value);});
  set(r.value);
});
"""


def img(src: str, caption: str) -> str:
    """A captioned image (pixelated when scaled up)."""
    return (f'<figure><img class="px" src="{html.escape(src)}" alt="{html.escape(caption)}">'
            f'<figcaption>{html.escape(caption)}</figcaption></figure>')


def slider(a: str, b: str) -> str:
    """Image ``a`` over image ``b`` with a slider (and a flip button) between them."""
    return ('<figure><div class="cmp"><img src="{b}" alt="reference"><img class="top" src="{a}" alt="approx">'
            '<input type="range" min="0" max="100" value="50" aria-label="approx | reference">'
            '<button type="button">flip</button></div><figcaption>left of the line: approx, right: reference '
            '(drag, or flip)</figcaption></figure>').format(a=html.escape(a), b=html.escape(b))


def table(rows: list[list], header: list[str]) -> str:
    """A table; the first column left-aligned. Cells are markup (escape text before)."""
    head = "".join(f'<th class="{"l" if i == 0 else ""}">{html.escape(h)}</th>' for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i == 0 else ""}">{c}</td>' for i, c in enumerate(r)) + "</tr>"
                   for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def num(v, digits=3) -> str:
    """A table cell's value: a number to ``digits`` significant digits, yes/no, a dash for None."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return format_number(float(v)) if abs(v) < 1e-2 or abs(v) >= 1e4 else f"{v:.{digits}g}"
    return html.escape(str(v))


def page(toc: list[str], body: list[str], *, prov: dict, cache: dict, total_s: float, settings: dict) -> str:
    """The whole page: heading, table of contents, the sections' ``body`` and the provenance section."""
    toc = [*toc, '<a href="#provenance">provenance</a>']
    settings_json = html.escape(json.dumps(settings, indent=1))
    body = [*body, f'<h2 id="provenance">Provenance</h2>'
            + table([[html.escape(k), html.escape(str(v))] for k, v in prov.items()], ["key", "value"])
            + f'<p class="note">{cache["hits"]} sections re-used from <code>.cache/</code>, '
              f'{cache["misses"]} computed in this run ({total_s:.0f} s).</p>'
              f'<details><summary>settings</summary><pre>{settings_json}</pre></details>']
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>matedit accuracy report</title>"
            f"<style>{_CSS}</style></head><body><h1>matedit accuracy report</h1>"
            f'<p class="note">Commit {html.escape(str(prov.get("git_commit", ""))[:12])}'
            f'{" (dirty)" if prov.get("git_dirty") else ""}, {html.escape(str(prov.get("variant")))} on '
            f'{html.escape(str(prov.get("device")))}, {html.escape(str(prov.get("timestamp")))}.</p>'
            f'<nav>{"".join(toc)}</nav>{"".join(body)}<script>{_JS}</script></body></html>')
