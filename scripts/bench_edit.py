#!/usr/bin/env python
"""Benchmark: warm paint -> solved edit -> updated preview latency (DESIGN.md section 2 timing rules).

Opens scenes/cornell.xml at --res with --caches radius caches, warms up with one edit, then times
--repeats edits of the left-wall stroke (scenes/paint/cornell_left_wall_red.json, scaled to --res) with
refine=0: solve + map + re-shade (quick preview: direct + re-splat) and the full preview (lumitexels
re-shaded and iterated). Writes JSON (-o, default out/bench_edit.json).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--res", type=int, default=256, help="render width = height")
    ap.add_argument("--caches", type=int, default=12000, help="PRC caches (0 = direct only)")
    ap.add_argument("--repeats", type=int, default=3, help="timed edits")
    ap.add_argument("-o", "--output", default="out/bench_edit.json", help="JSON output")
    args = ap.parse_args()
    import drjit as dr
    import reference
    from edit.paint import paint_from_arrays, rasterize_strokes
    from edit.session import EditSession
    from matedit.provenance import provenance

    variant = reference.use_variant()
    root = Path(__file__).resolve().parents[1]
    strokes = json.loads((root / "scenes/paint/cornell_left_wall_red.json").read_text())
    sc = args.res / 256
    for s in strokes:
        s["points"] = [[x * sc, y * sc] for x, y in s["points"]]
        s["radius"] *= sc
    mask, srgb = rasterize_strokes(strokes, args.res, args.res)
    t = time.perf_counter()
    session = EditSession(root / "scenes/cornell.xml", res=(args.res, args.res), caches=args.caches)
    session.render()
    cold = time.perf_counter() - t
    out = {"res": args.res, "caches": args.caches, "cold_s": cold, "runs": []}
    for k in range(args.repeats + 1):
        # a slightly different colour each time: a real new solve
        col = np.clip(srgb + 0.01 * k * mask[..., None], 0, 1)
        paint = paint_from_arrays(mask, col)
        for full in (False, True):
            session.reset()
            session.render()
            h0 = len(dr.kernel_history())
            t = time.perf_counter()
            r = session.apply_paint(paint, refine=0, full_preview=full)
            wall = time.perf_counter() - t - r.timings["before_render_s"]
            compiled = sum(1 for h in dr.kernel_history() if h.get("cache_hit") is False)
            if k > 0:
                out["runs"].append({"preview": "full" if full else "quick", "edit_s": wall,
                                    "timings": r.timings, "approx_delta_e": r.painted_delta_e,
                                    "kernels_compiled": compiled})
    for kind in ("quick", "full"):
        v = [r["edit_s"] for r in out["runs"] if r["preview"] == kind]
        out[f"{kind}_median_s"] = float(np.median(v))
    out["provenance"] = provenance(variant)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(out, indent=2, default=float))
    print(json.dumps({k: out[k] for k in ("res", "caches", "cold_s", "quick_median_s", "full_median_s")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
