"""The report's charts: matplotlib figures written as inline SVG (no script, no library in the page).

Text stays text (``svg.fonttype = 'none'``: every label is an SVG ``<text>``, selectable and searchable), the
figures are drawn without a display (matplotlib's object API with the Agg canvas for measuring text and the
SVG canvas for writing, never ``pyplot``) and the SVG is deterministic (fixed ``svg.hashsalt``, no date), so a
section's cached markup does not change between runs.

Point labels are placed with collision avoidance (:func:`place_point_labels`): for each label in turn, the
first of a ring of offsets around its point whose box (measured by the renderer) overlaps neither the labels
already placed nor any data point nor leaves the axes; each label's SVG group has an id starting with
``point-label`` (``Text.set_gid``), so a browser test can check the boxes as drawn.
"""
from __future__ import annotations

import hashlib
import html
import io
import itertools
import re

import numpy as np
from matplotlib import rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from matplotlib.transforms import Bbox

__all__ = ["svg_chart", "chart_figure", "place_point_labels", "format_number", "POINT_LABEL_GID"]

_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
_STATUS_COLOUR = {"ok": None, "degraded": "#e69500", "fails": "#d00000"}
#: The id prefix of every point label's SVG group (``<g id="point-label-...">``).
POINT_LABEL_GID = "point-label"
#: Candidate label offsets from the point (typographic points), tried in order: near ones first, all around.
_OFFSETS = [(dx * r, dy * r) for r in (1.0, 1.8, 2.6, 3.6, 5.0)
            for dx, dy in ((5, 4), (5, -12), (-5, 4), (-5, -12), (0, 6), (0, -16), (8, -4), (-8, -4),
                           (7, 10), (-7, 10), (7, -18), (-7, -18))]
_RC = {"svg.fonttype": "none", "svg.hashsalt": "matedit-report", "font.family": ["DejaVu Sans", "sans-serif"],
       "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8}


def format_number(v: float) -> str:
    """A number for an axis or a table: ``0``, three significant digits, or ``5e-3`` style far from 1."""
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-2:
        m, e = f"{v:.0e}".split("e")
        return f"{m}e{int(e)}"
    return f"{v:.3g}"


def _finite(s: dict, logx: bool, logy: bool):
    x, y = np.asarray(s.get("x", []), dtype=float), np.asarray(s.get("y", []), dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if logx:
        ok &= x > 0
    if logy:
        ok &= y > 0
    return ok, x, y


def place_point_labels(ax, labels, renderer, *, avoid=(), pad: float = 2.0, gid: str = POINT_LABEL_GID) -> list:
    """Place ``labels`` (``(x, y, text, colour)`` in data coordinates) on ``ax`` without overlaps.

    Each label is a text offset from its point; of the offsets :data:`_OFFSETS` the first whose box (from
    ``renderer``, grown by ``pad`` pixels each side, for fonts that differ a little in a browser) intersects
    no box placed before it, no box of ``avoid`` (display-space :class:`~matplotlib.transforms.Bbox`: the
    data points, the notes) and lies inside the axes is taken; if none is free, the one overlapping least.
    A label farther than the nearest ring is joined to its point by a thin leader line (drawn apart from the
    label, so the label's SVG group holds its text only). Returns the texts, their gids ``<gid>-<k>``."""
    placed: list[Bbox] = []
    out = []
    axes_box = ax.get_window_extent(renderer)
    to_px = renderer.points_to_pixels(1.0)
    for k, (x, y, text, colour) in enumerate(labels):
        px, py = ax.transData.transform((x, y))
        best = None
        for dx, dy in _OFFSETS:
            t = ax.text(px + dx * to_px, py + dy * to_px, text, transform=None, color=colour, fontsize=8,
                        ha="left" if dx > 0 else "right" if dx < 0 else "center", va="bottom")
            box = t.get_window_extent(renderer).padded(pad)
            overlap = sum(_area(box, b) for b in itertools.chain(placed, avoid))
            outside = box.width * box.height - _area(box, axes_box)
            cost = overlap + 4 * outside
            if best is None or cost < best[0]:
                if best is not None:
                    best[1].remove()
                best = (cost, t, box, (dx, dy))
            else:
                t.remove()
            if cost == 0:
                break
        _, t, box, (dx, dy) = best
        t.remove()                                   # re-made in data coordinates, so it moves with the axes
        lx, ly = ax.transData.inverted().transform((px + dx * to_px, py + dy * to_px))
        t = ax.text(lx, ly, text, color=colour, fontsize=8, ha=t.get_ha(), va="bottom", gid=f"{gid}-{k}")
        if abs(dx) > 6 or abs(dy) > 12:                                   # beyond the nearest ring: a leader
            ex = box.x0 if dx > 0 else box.x1 if dx < 0 else (box.x0 + box.x1) / 2
            ey = box.y0 + pad if dy > 0 else box.y1 - pad
            ex, ey = ax.transData.inverted().transform((ex, ey))
            ax.plot([x, ex], [y, ey], color=colour, lw=0.5, alpha=0.6, zorder=1.5)
        placed.append(box)
        out.append(t)
    return out


def _area(a: Bbox, b: Bbox) -> float:
    """Area of the intersection of two boxes (0 if they do not meet)."""
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return float(w * h) if w > 0 and h > 0 else 0.0


def chart_figure(series: list[dict], *, title: str, xlabel: str, ylabel: str, logx: bool = True, logy: bool = True,
                 width: int = 620, height: int = 400, hlines=(), bands=(), notes=(), notes_at: str = "upper left"):
    """The chart of :func:`svg_chart` as a matplotlib :class:`~matplotlib.figure.Figure` (with an Agg canvas),
    and its point labels (for tests that measure them). Arguments as :func:`svg_chart`."""
    with rc_context(_RC):
        return _chart_figure(series, title=title, xlabel=xlabel, ylabel=ylabel, logx=logx, logy=logy, width=width,
                             height=height, hlines=hlines, bands=bands, notes=notes, notes_at=notes_at)


def _chart_figure(series, *, title, xlabel, ylabel, logx, logy, width, height, hlines, bands, notes, notes_at):
    chart = hashlib.sha256(title.encode()).hexdigest()[:8]       # ids unique per chart on one page
    fig = Figure(figsize=(width / 100, height / 100), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    for log, axis, set_scale in ((logx, ax.xaxis, ax.set_xscale), (logy, ax.yaxis, ax.set_yscale)):
        if log:
            set_scale("log")
            axis.set_major_formatter(FuncFormatter(lambda v, _: format_number(v)))
            axis.set_minor_formatter(FuncFormatter(lambda v, _, axis=axis: _minor_label(v, axis)))
    ax.grid(True, which="major", color="#e4e4e4", lw=0.6)
    ax.grid(True, which="minor", color="#f2f2f2", lw=0.4)
    ax.set_axisbelow(True)
    data = [(s, *_finite(s, logx, logy)) for s in series]
    if not any(ok.any() for _, ok, _, _ in data):
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="#888")
        return fig, []
    pending = []
    for i, (s, ok, x, y) in enumerate(data):
        colour = s.get("color") or _PALETTE[i % len(_PALETTE)]
        if not ok.any():
            ax.plot([], [], color=colour, label=s.get("label", ""))     # still in the legend
            continue
        style = "--" if s.get("dash") else "-" if s.get("line", True) else "none"
        (line,) = ax.plot(x[ok], y[ok], ls=style, marker="o", ms=4.5, lw=1.4, color=colour, label=s.get("label", ""))
        line.set_gid(f"series-{chart}-{i}")
        status = np.asarray(s.get("status") or [None] * len(x), dtype=object)
        for st, ring in _STATUS_COLOUR.items():
            sel = ok & (status == st)
            if ring and sel.any():
                ax.plot(x[sel], y[sel], ls="none", marker="o", ms=10, mfc="none", mec=ring, mew=1.6,
                        label=f"{st} (ring)")
        texts = s.get("point_labels") or []
        pending += [(float(a), float(b), str(t), colour) for a, b, t, k in zip(x, y, texts, ok) if k and t]
    for lo, hi, label, *rest in bands:
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo and (lo > 0 or not logy):
            ax.axhspan(lo, hi, color=rest[0] if rest else "#888888", alpha=0.15, lw=0, label=label)
    for v, label, *rest in hlines:
        if np.isfinite(v) and (v > 0 or not logy):
            ax.axhline(v, color=rest[0] if rest else "#666666", ls="--", lw=1.0, label=label)
    nx, ny = (0.985 if "right" in notes_at else 0.015), (0.02 if "lower" in notes_at else 0.98)
    note = (ax.text(nx, ny, "\n".join(notes), transform=ax.transAxes, va="bottom" if "lower" in notes_at else "top",
                    ha="right" if "right" in notes_at else "left", fontsize=8,
                    bbox={"facecolor": "white", "edgecolor": "#cccccc", "alpha": 0.85, "pad": 2}) if notes else None)
    handles, names = ax.get_legend_handles_labels()
    keep = dict(zip(names, handles))                         # one entry per label
    fig.legend(list(keep.values()), list(keep.keys()), loc="outside lower center", ncol=2 if len(keep) > 2 else 1,
               frameon=False)
    fig.draw_without_rendering()                 # the layout, then freeze it: labels go where they are measured
    fig.set_layout_engine("none")
    renderer = fig.canvas.get_renderer()
    labels = []
    if pending:
        marks = [ax.transData.transform((a, b)) for s, ok, x, y in data for a, b in zip(x[ok], y[ok])]
        r = 3.5
        avoid = [Bbox.from_extents(px - r, py - r, px + r, py + r) for px, py in marks]
        if note is not None:
            avoid.append(note.get_window_extent(renderer).padded(2))
        labels = place_point_labels(ax, pending, renderer, avoid=avoid, gid=f"{POINT_LABEL_GID}-{chart}")
    return fig, labels


def _minor_label(v: float, axis) -> str:
    """Minor ticks of a log axis spanning less than about two decades are labelled at 2 and 5 times a power of
    ten (so that a short axis has numbers), others not."""
    lo, hi = axis.get_view_interval()
    lead = round(v / 10 ** np.floor(np.log10(v)), 6) if v > 0 else 0
    return format_number(v) if lo > 0 and hi / lo < 120 and lead in (2, 5) else ""


def svg_chart(series: list[dict], *, title: str, xlabel: str, ylabel: str, logx: bool = True, logy: bool = True,
              width: int = 620, height: int = 400, hlines=(), bands=(), notes=(), notes_at: str = "upper left") -> str:
    """An inline SVG line/scatter chart drawn by matplotlib, log or linear axes.

    Parameters
    ----------
    series : list of dict
        ``x``, ``y`` (sequences), ``label``; optional ``color``, ``line`` (default True: joined), ``dash``,
        ``point_labels`` (text beside each point, placed without overlaps), ``status`` (per point: ``ok`` /
        ``degraded`` / ``fails``, drawn as coloured rings).
    title, xlabel, ylabel : str
    logx, logy : bool
        Log-10 axes; non-positive and non-finite values are left out.
    hlines : sequence of (y, label[, colour])
        Dashed horizontal lines (e.g. a noise floor), in the legend.
    bands : sequence of (low, high, label[, colour])
        Shaded horizontal bands (e.g. "within 2x of the noise floor"), in the legend.
    notes : sequence of str
        Lines printed in a corner of the plot (e.g. the equal-error speedup).
    notes_at : str
        That corner: ``upper left`` (default), ``lower left``, ``upper right`` or ``lower right``.
    width, height : int
        Size in CSS pixels.

    Returns
    -------
    str
        ``<svg class="chart" ...>`` markup, every label a ``<text>``; point labels in groups with ids
        ``point-label-<chart>-<k>``, each series' marks in ``series-<chart>-<i>`` (``<chart>``: 8 hex digits of
        the title's hash, so that ids stay unique on a page of charts).
    """
    with rc_context(_RC):
        fig, _ = chart_figure(series, title=title, xlabel=xlabel, ylabel=ylabel, logx=logx, logy=logy, width=width,
                              height=height, hlines=hlines, bands=bands, notes=notes, notes_at=notes_at)
        buf = io.StringIO()
        FigureCanvasSVG(fig).print_svg(buf, metadata={"Date": None, "Creator": None})
    text = buf.getvalue()
    text = text[text.index("<svg"):]
    text = re.sub(r'<svg [^>]*?width="[^"]*" height="[^"]*"',
                  f'<svg class="chart" role="img" aria-label="{html.escape(title)}" width="{width}" height="{height}"',
                  text, count=1)
    return re.sub(r"<metadata>.*?</metadata>", "", text, flags=re.S).strip()
