"""The report page's building blocks: CSS, the image viewer, figures, tables, numbers and the page frame.

The page is self-contained (no network, no JavaScript library, nothing a CDN serves): the charts are inline
SVG (:mod:`matedit.app.report.charts`), the images are shown by the viewer of :mod:`.viewer` (its CSS and
script are inlined here; :func:`viewer` and the ``*_view`` helpers make its markup), and everything it
loads lies in the report folder, referenced relatively, so the folder can be moved and opened from disk.

**The images' format (why).** Each image ships as its linear data -- IEEE half floats (OpenEXR's HALF,
per channel, byte-shuffled and zlib-compressed), 8 bits for display images -- inside a small script
``img/<key>/<name>.js`` that the viewer loads with a ``<script>`` tag when the image comes near the screen,
plus a float32 EXR of every radiance image, linked under its view. A script because the report must work
opened from disk: under ``file://`` Chromium treats every file as its own origin, so ``fetch`` of a ``.bin``
fails and a PNG drawn into a canvas taints it (its pixels cannot be read back, so an RGBE-in-PNG could not be
decoded either), while a classic script loads and its bytes decode exactly. Half floats because the page
applies the exposure (in stops) and the error scale itself and reads values back on hover: per-channel
precision of 2^-11, where RGBE's shared exponent leaves a dim channel of a bright pixel a few bits. The error
maps are colour-mapped in the page against a scale shared by a scene's stages (see :mod:`.viewer`).
"""
from __future__ import annotations

import html
import json

from .viewer import VIEWER_CSS, VIEWER_JS, display_view, error_view, radiance_view, viewer

__all__ = ["viewer", "radiance_view", "error_view", "display_view", "table", "num", "page"]

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1400px;padding:0 1em;color:#222}
h2{border-bottom:2px solid #ccc;padding-bottom:.2em;margin-top:2em}
.row{display:flex;flex-wrap:wrap;gap:10px;align-items:flex-start}
figure{margin:0}figcaption{font-size:12px;color:#555;text-align:center}
table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #ddd;padding:2px 8px;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.note{font-size:13px;color:#444;max-width:1000px}.warn{color:#a00}
.fails{color:#d00000;font-weight:bold}.degraded{color:#b07000}.ok{color:#2a7d2a}
nav a{margin-right:1em}
"""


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
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v == 0:
            return "0"
        if abs(v) < 1e-2 or abs(v) >= 1e4:                    # 1.13e-3: as many digits as a reviewer compares
            m, e = f"{v:.{digits - 1}e}".split("e")
            return f"{m}e{int(e)}"
        return f"{v:.{digits}g}"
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
            f"<style>{_CSS}{VIEWER_CSS}</style></head><body><h1>matedit accuracy report</h1>"
            f'<p class="note">Commit {html.escape(str(prov.get("git_commit", ""))[:12])}'
            f'{" (dirty)" if prov.get("git_dirty") else ""}, {html.escape(str(prov.get("variant")))} on '
            f'{html.escape(str(prov.get("device")))}, {html.escape(str(prov.get("timestamp")))}.</p>'
            f'<nav>{"".join(toc)}</nav>{"".join(body)}<script>{VIEWER_JS}</script></body></html>')
