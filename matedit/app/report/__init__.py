"""``matedit report SCENE... -o DIR``: one self-contained HTML accuracy report.

``DIR/index.html`` opens offline, from disk too (no network, no JavaScript library; the images' linear data
and their EXRs lie in ``DIR/img/`` and are referenced relatively, shown by the page's image viewer,
:mod:`.viewer`; the charts are matplotlib figures inlined as SVG). It holds:

1. **Stages** (DESIGN.md section 4, :mod:`.stages`): per scene, every stage it supports against its ground
   truth, with error maps, an approx/reference wipe, relMSE, FLIP, SSIM, each beside its noise floor (the
   metric between the reference's two halves, :func:`matedit.core.metrics.noise_floor`), against a reference
   converged by the 10x rule where one is cached or ``--ref-budget`` allows, else with the time converging
   would take (:mod:`.converge`).
2. **Speed against accuracy** (:mod:`.speed`): FLIP and relMSE against time for the fast path at several
   settings and for Mitsuba path tracing at rising spp, measured in the same run; the equal-error speedup.
3. **Stability** (:mod:`.stability`): error against alpha, cache count, lumitexel size, shadow-map size
   and a light close to a surface, computed at a small size and/or read from benchmark JSON; regimes where
   the approximation fails are marked and explained.
4. **Edits** (:mod:`.edits`): each bundled paint of a scene, before, paint, after, Mitsuba re-render and
   ΔE2000 maps, with before/after and paint/re-render wipes.

**Incremental.** Every section is cached in ``DIR/.cache/`` under a hash of its inputs and of the code that
computes it (:mod:`.cache`). A re-run recomputes only what changed and rewrites ``index.html``; references
are cached on disk by :mod:`reference.cache` as well. ``--recompute`` ignores the section cache (not the
reference cache).

The modules: :mod:`.settings` (what a report depends on), :mod:`.cache` (section cache), :mod:`.stages`,
:mod:`.speed`, :mod:`.stability`, :mod:`.edits` (the sections: computing and rendering each),
:mod:`.converge` (the 10x rule, the spp ladder, time estimates), :mod:`.charts` (matplotlib, inline SVG),
:mod:`.viewer` (the images' data and the viewer's script), :mod:`.html` (page, CSS, figure and table
helpers), :mod:`.build`
(the driver) and :mod:`.command` (the command line). The driver imports the sections; the sections import
the cache, the settings and the page helpers; none of those imports a section.
"""
from __future__ import annotations

from .build import build_report
from .charts import svg_chart
from .command import add_parser, parse_sweeps, run
from .edits import bundled_paints, paint_mode, paint_reach
from .settings import SWEEPS, ReportSettings
from .stability import stability_point
from .stages import STAGE_ORDER

__all__ = ["ReportSettings", "STAGE_ORDER", "SWEEPS", "svg_chart", "stability_point", "bundled_paints",
           "paint_mode", "paint_reach", "parse_sweeps", "build_report", "add_parser", "run"]
