#!/usr/bin/env python
"""Benchmark: warm paint -> solved edit -> updated preview latency, split into editor and renderer parts.

Opens ``scenes/cornell.xml`` at ``--res`` with ``--caches`` radiance caches (cold start timed apart), runs one
edit as warm-up (its kernel compiles and compile time reported apart: DESIGN.md section 2), then times
``--repeats`` edits per preview kind with a slightly different colour each (a real new solve every time),
one after the other on the same session as a user would paint (``--from-reset``: each from the unedited
scene instead, ``EditSession.reset`` and a re-render before the clock starts; the first map write after a
reset also copies the point sets' BRDF arrays):

- ``full`` preview: solve, interpolate the change over the surface, write the map into the G-buffer and the
  lumitexel hit records, re-render (lumitexels re-shaded and iterated, pre-convolved, splatted);
- ``quick`` preview: the same edit, previewed with new direct light and the previous lumitexels re-splatted
  with the new BRDF (the reflections of the edited surface elsewhere lag one render behind).

Each run reports ``edit_s`` (wall time, paint in -> preview image out), ``renderer_s`` (the approx
re-render, approx/), ``editor_s`` (the rest, edit/) and the editor's steps (``factors``, ``solve``,
``interpolate``, ``map_write``, ``resolve``, ``metrics``; :meth:`edit.session.EditSession.clock`), the
renderer's own stages (``approx.prc.PRCRenderer.timings``, last run) and the kernels compiled (0 when warm).

Usage::

    PYTHONPATH=. .venv/bin/python scripts/bench_edit.py -o out/bench_edit.json    # direct, 256 px, default caches
    PYTHONPATH=. .venv/bin/python scripts/bench_edit.py --mode indirect --res 128 --caches 3000
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

import reference
from edit.paint import paint_from_arrays, rasterize_strokes
from edit.session import EditSession
from edit.settings import REACHES, EditSettings
from matedit.core.imageio import write_json
from matedit.core.provenance import provenance
from matedit.core.timing import KernelCounter

ROOT = Path(__file__).resolve().parents[1]
PAINTS = {"direct": ROOT / "scenes/paint/cornell_left_wall_red.json",
          "indirect": ROOT / "scenes/paint/cornell_back_wall_reflection_red.json"}
RENDERER_STAGES = ("shade", "reshade_lumitexels", "iterate_bounces", "preconvolve_indirect", "splat_indirect")


def _strokes(path: Path, res: int) -> list:
    """The stroke file (made at 256 px) scaled to ``res``."""
    k = res / 256
    return [{**s, "points": [[x * k, y * k] for x, y in s["points"]], "radius": s["radius"] * k}
            for s in json.loads(path.read_text())]


def _run(session, paint, *, mode: str, reach: str, refine: int, full: bool, reset: bool) -> dict:
    """One timed edit (after a reset and a re-render, not timed, when ``reset``)."""
    if reset:
        session.reset()
    session.render()
    with KernelCounter() as kernels, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = session.apply_paint(paint, mode=mode, reach=reach, refine=refine, full_preview=full)
    stages = session.renderer.timings()
    return {"preview": "full" if full else "quick", "edit_s": r.timings["edit_s"],
            "renderer_s": r.timings["renderer_s"], "editor_s": r.timings["editor_s"],
            "steps_s": r.timings["steps_s"], "before_render_s": r.timings["before_render_s"],
            "renderer_stages_last_s": {k: stages[k]["last_s"] for k in RENDERER_STAGES if k in stages},
            "approx_delta_e": r.painted_delta_e, "kernels_compiled": kernels.compiled,
            "kernels_launched": kernels.launched}


def main() -> int:
    d = EditSettings()
    ap = argparse.ArgumentParser(formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=256, help="render width = height")
    ap.add_argument("--caches", type=int, default=d.caches, help="PRC caches (0 = direct light only)")
    ap.add_argument("--mode", choices=tuple(PAINTS), default=d.mode,
                    help="edit: the left wall painted red (direct) or its reflection in the back wall (indirect)")
    ap.add_argument("--reach", choices=REACHES, default="object",
                    help="reach of the stroke (object: the Figure 2 whole-wall edit of the record)")
    ap.add_argument("--refine", type=int, default=0, help="refinement rounds per edit (0: the interactive path)")
    ap.add_argument("--repeats", type=int, default=3, help="timed edits per preview kind")
    ap.add_argument("--from-reset", action="store_true", help="time every edit from the unedited scene")
    ap.add_argument("--seed", type=int, default=d.seed, help="seed of the session (cache placement, subsets)")
    ap.add_argument("-o", "--output", default="out/bench_edit.json", help="JSON output")
    args = ap.parse_args()
    variant = reference.use_variant()
    mask, srgb = rasterize_strokes(_strokes(PAINTS[args.mode], args.res), args.res, args.res)
    t = time.perf_counter()
    with KernelCounter() as cold_kernels:
        session = EditSession(ROOT / "scenes/cornell.xml", EditSettings(caches=args.caches, seed=args.seed),
                              res=(args.res, args.res))
        session.render()
    out = {"scene": "scenes/cornell.xml", "paint": str(PAINTS[args.mode].relative_to(ROOT)),
           "mode": args.mode, "reach": args.reach,
           "res": args.res, "caches": args.caches, "refine": args.refine, "repeats": args.repeats,
           "from_reset": args.from_reset,
           "seed": args.seed, "cold_s": time.perf_counter() - t, "cold_kernels_compiled": cold_kernels.compiled,
           "target_s": 0.5}
    # Warm-up: the first edits compile the editor's and the re-render's kernels (reported, not timed): from
    # the unedited scene (map writes copy) and on top of an edit (map writes in place), both previews.
    warm = [_run(session, paint_from_arrays(mask, srgb), mode=args.mode, reach=args.reach, refine=args.refine, full=f,
                 reset=r)
            for r in (True, False) for f in (False, True)]
    out["warmup"] = [{k: w[k] for k in ("preview", "edit_s", "kernels_compiled")} for w in warm]
    out["load_average_1min"] = os.getloadavg()[0]           # the machine is shared: say how busy it was
    runs = []
    for k in range(args.repeats):
        paint = paint_from_arrays(mask, np.clip(srgb + 0.01 * (k + 1) * mask[..., None], 0.0, 1.0))
        for full in (False, True):
            runs.append(_run(session, paint, mode=args.mode, reach=args.reach, refine=args.refine, full=full,
                             reset=args.from_reset))
    out["runs"] = runs
    for kind in ("quick", "full"):
        sel = [r for r in runs if r["preview"] == kind]
        med = lambda key: float(np.median([r[key] for r in sel]))
        steps = sorted({s for r in sel for s in r["steps_s"]})
        out[kind] = {"edit_median_s": med("edit_s"), "renderer_median_s": med("renderer_s"),
                     "editor_median_s": med("editor_s"),
                     "editor_steps_median_s": {s: float(np.median([r["steps_s"].get(s, 0.0) for r in sel]))
                                               for s in steps if s != "renderer"},
                     "renderer_stages_median_s": {s: float(np.median([r["renderer_stages_last_s"].get(s, 0.0)
                                                                      for r in sel]))
                                                  for s in RENDERER_STAGES},
                     "kernels_compiled_max": max(r["kernels_compiled"] for r in sel)}
    out["provenance"] = provenance(variant)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.output, out)
    print(json.dumps({k: out[k] for k in ("mode", "res", "caches", "cold_s", "quick", "full")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
