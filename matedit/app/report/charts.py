"""Inline SVG charts of the report: line and scatter plots on log or linear axes, drawn without a library
or a script, so that the page opens offline."""
from __future__ import annotations

import html
import math

import numpy as np

__all__ = ["svg_chart", "format_number"]

_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
_STATUS_COLOUR = {"ok": None, "degraded": "#e69500", "fails": "#d00000"}


def _ticks(lo: float, hi: float, log: bool) -> list[float]:
    if log:
        a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
        ticks = [10.0 ** k for k in range(a, b + 1)]
        inside = [t for t in ticks if lo <= t <= hi]
        if len(inside) < 3:
            ticks = sorted({m * 10.0 ** k for k in range(a, b + 1) for m in (1, 2, 5)})
        return [t for t in ticks if lo * 0.999 <= t <= hi * 1.001]
    raw = (hi - lo) / 5
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return list(np.arange(math.ceil(lo / step) * step, hi + 1e-9 * step, step))


def format_number(v: float) -> str:
    """A number for an axis or a table: ``0``, three significant digits, or ``5e-3`` style far from 1."""
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-2:
        m, e = f"{v:.0e}".split("e")
        return f"{m}e{int(e)}"
    return f"{v:.3g}"


def svg_chart(series: list[dict], *, title: str, xlabel: str, ylabel: str, logx: bool = True, logy: bool = True,
              width: int = 620, height: int = 380, hlines=(), notes=()) -> str:
    """An inline SVG line/scatter chart (no library, no script), log or linear axes.

    Parameters
    ----------
    series : list of dict
        ``x``, ``y`` (sequences), ``label``; optional ``color``, ``line`` (default True), ``dash``,
        ``point_labels`` (text next to each point), ``status`` (per point: ``ok`` / ``degraded`` / ``fails``,
        drawn as coloured rings).
    title, xlabel, ylabel : str
    logx, logy : bool
        Log-10 axes; non-positive values are left out on a log axis.
    hlines : sequence of (y, label)
        Dashed horizontal reference lines (e.g. the reference's noise floor).
    notes : sequence of str
        Lines of text printed in the plot's top-left corner (e.g. the equal-error speedup).

    Returns
    -------
    str
        ``<svg class="chart" ...>`` markup.
    """
    esc = html.escape
    ml, mr, mt, mb = 64, 16, 34, 46 + 16 * ((len(series) + 1) // 2)
    pw, ph = width - ml - mr, height - mt - mb
    xs, ys = [], []
    for s in series:
        x, y = np.asarray(s["x"], dtype=float), np.asarray(s["y"], dtype=float)
        ok = np.isfinite(x) & np.isfinite(y) & ((x > 0) if logx else True) & ((y > 0) if logy else True)
        xs.append(x[ok]), ys.append(y[ok])
    hl = [(float(v), t) for v, t in hlines if np.isfinite(v) and (v > 0 or not logy)]
    allx = np.concatenate(xs) if xs else np.zeros(0)
    ally = np.concatenate(ys + [np.array([v for v, _ in hl])]) if ys or hl else np.zeros(0)
    parts = [f'<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" role="img"><title>{esc(title)}</title>',
             f'<rect x="0" y="0" width="{width}" height="{height}" fill="#fff"/>',
             f'<text x="{width / 2}" y="20" text-anchor="middle" font-size="14" font-weight="bold">{esc(title)}</text>']
    if allx.size == 0 or ally.size == 0:
        parts.append(f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" fill="#888">no data</text></svg>')
        return "".join(parts)

    def rng(v, log):
        lo, hi = float(v.min()), float(v.max())
        if log:
            lo, hi = lo / 1.4, hi * 1.4
        else:
            pad = 0.06 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
            lo, hi = lo - pad, hi + pad
        if hi <= lo:
            hi = lo * 10 if log else lo + 1
        return lo, hi

    (x0, x1), (y0, y1) = rng(allx, logx), rng(ally, logy)
    fx = (lambda v: np.log10(v)) if logx else (lambda v: np.asarray(v, dtype=float))
    fy = (lambda v: np.log10(v)) if logy else (lambda v: np.asarray(v, dtype=float))
    tx = lambda v: ml + (fx(v) - fx(x0)) / (fx(x1) - fx(x0)) * pw          # noqa: E731
    ty = lambda v: mt + ph - (fy(v) - fy(y0)) / (fy(y1) - fy(y0)) * ph     # noqa: E731
    parts.append(f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>')
    for t in _ticks(x0, x1, logx):
        X = float(tx(t))
        parts.append(f'<line x1="{X:.1f}" y1="{mt}" x2="{X:.1f}" y2="{mt + ph}" stroke="#e4e4e4"/>'
                     f'<text x="{X:.1f}" y="{mt + ph + 14}" text-anchor="middle" font-size="11">{format_number(t)}</text>')
    for t in _ticks(y0, y1, logy):
        Y = float(ty(t))
        parts.append(f'<line x1="{ml}" y1="{Y:.1f}" x2="{ml + pw}" y2="{Y:.1f}" stroke="#e4e4e4"/>'
                     f'<text x="{ml - 5}" y="{Y + 4:.1f}" text-anchor="end" font-size="11">{format_number(t)}</text>')
    parts.append(f'<text x="{ml + pw / 2}" y="{mt + ph + 32}" text-anchor="middle" font-size="12">{esc(xlabel)}</text>'
                 f'<text x="14" y="{mt + ph / 2}" text-anchor="middle" font-size="12" '
                 f'transform="rotate(-90 14 {mt + ph / 2})">{esc(ylabel)}</text>')
    for v, label in hl:
        Y = float(ty(v))
        parts.append(f'<line x1="{ml}" y1="{Y:.1f}" x2="{ml + pw}" y2="{Y:.1f}" stroke="#777" stroke-dasharray="5,4"/>'
                     f'<text x="{ml + pw - 4}" y="{Y - 4:.1f}" text-anchor="end" font-size="10" fill="#555">{esc(label)}</text>')
    for i, (s, x, y) in enumerate(zip(series, xs, ys)):
        colour = s.get("color") or _PALETTE[i % len(_PALETTE)]
        if x.size == 0:
            continue
        X, Y = tx(x), ty(y)
        if s.get("line", True) and x.size > 1:
            dash = ' stroke-dasharray="6,3"' if s.get("dash") else ""
            pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(X, Y))
            parts.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-width="1.6"{dash}/>')
        x_all = np.asarray(s["x"], dtype=float)
        y_all = np.asarray(s["y"], dtype=float)
        ok = np.isfinite(x_all) & np.isfinite(y_all) & ((x_all > 0) if logx else True) & ((y_all > 0) if logy else True)
        labels = [l for l, k in zip(s.get("point_labels") or [None] * len(x_all), ok) if k]
        status = [l for l, k in zip(s.get("status") or [None] * len(x_all), ok) if k]
        for j, (a, b) in enumerate(zip(X, Y)):
            st = status[j] if j < len(status) else None
            tip = f"{s.get('label', '')}: x={format_number(float(x[j]))}, y={format_number(float(y[j]))}" + (f" ({st})" if st else "")
            parts.append(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="3.6" fill="{colour}"><title>{esc(tip)}</title></circle>')
            ring = _STATUS_COLOUR.get(st)
            if ring:
                parts.append(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="7" fill="none" stroke="{ring}" stroke-width="2"/>')
            if j < len(labels) and labels[j]:
                parts.append(f'<text x="{a + 6:.1f}" y="{b - 6:.1f}" font-size="10" fill="{colour}">{esc(str(labels[j]))}</text>')
    for k, s in enumerate(series):                               # legend below the plot, two per row
        colour = s.get("color") or _PALETTE[k % len(_PALETTE)]
        lx, ly = ml + (k % 2) * (pw / 2), mt + ph + 50 + 16 * (k // 2)
        parts.append(f'<rect x="{lx:.1f}" y="{ly - 9}" width="12" height="10" fill="{colour}"/>'
                     f'<text x="{lx + 16:.1f}" y="{ly}" font-size="11">{esc(s.get("label", ""))}</text>')
    for k, note in enumerate(notes):
        parts.append(f'<text x="{ml + 8}" y="{mt + 16 + 15 * k}" font-size="12" fill="#000" '
                     f'style="paint-order:stroke" stroke="#fff" stroke-width="3">{esc(note)}</text>')
    parts.append("</svg>")
    return "".join(parts)
