#!/usr/bin/env python3
"""Where a warm BRDF edit of the radiance caches spends its time: wall time, stages and Dr.Jit's kernels.

One cold start, one warm-up edit, then ``--edits`` timed edits cycling through the benchmark's bundled edits
(:data:`matedit.app.bench._WARM_EDITS` on :func:`matedit.app.bench._edit_target`, as ``matedit bench``
times them). Per edit: the wall time (after ``dr.sync_thread``), the stage times
(:class:`matedit.core.timing.StageTimer`), the bounce iterations and the kernels grouped by (type, lanes);
printed as the median edit and the mean milliseconds per edit, and written as JSON. The kernel sizes name
the work: ``3 C S^2`` lanes the map-sized passes, the G-buffer sample count the splat, the number of bounce
query slots the bounce shading, ``BatchedGemm`` the convolutions' matrix products. Kernel
``execution_time`` suffers less from a contended machine than wall time.

``--check`` renders a second, cold renderer with the materials of the last edit and reports the relMSE of
the warm image against it (the warm path's error: a warm-started iteration and partial re-shading must land
where a cold start does).

Example::

    .venv/bin/python scripts/profile_prc.py --res 512 --caches 12000 -o out/profile_prc.json
"""
from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_STAGES = ("shade", "reshade_lumitexels", "iterate_bounces", "preconvolve_indirect", "splat_indirect")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=str(ROOT / "scenes" / "cornell.xml"))
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--caches", type=int, default=None, help="radiance caches (default: PRCSettings.caches)")
    p.add_argument("--edits", type=int, default=6, help="timed edits (cycling through the bundled ones)")
    p.add_argument("--check", action="store_true", help="compare the last warm image with a cold renderer's")
    p.add_argument("-o", "--output", default="out/profile_prc.json")
    args = p.parse_args(argv)

    import drjit as dr
    import numpy as np

    import reference
    from approx.prc import PRCRenderer
    from approx.settings import PRCSettings
    from matedit.app.bench import _WARM_EDITS, _edit_target
    from matedit.core.imageio import write_json
    from matedit.core.metrics import relmse
    from matedit.core.provenance import provenance
    from matedit.core.timing import KernelCounter

    variant = reference.use_variant()
    if args.caches is None:
        args.caches = PRCSettings.caches
    prc = PRCSettings(caches=args.caches)
    scene = reference.load_scene(args.scene, res=(args.res, args.res))
    t0 = time.perf_counter()
    r = PRCRenderer(scene, prc=prc)
    r.cold_start()
    r.render("full")
    dr.sync_thread()
    cold_s = time.perf_counter() - t0
    target = _edit_target(r)
    r.set_material(target, **_WARM_EDITS[-1])
    r.render("full")                                       # warm-up edit
    total, count, edits = collections.Counter(), collections.Counter(), []
    image = None
    for i in range(args.edits):
        edit = _WARM_EDITS[i % len(_WARM_EDITS)]
        r.set_material(target, **edit)
        with KernelCounter() as kc:
            dr.sync_thread()
            t1 = time.perf_counter()
            image = r.render("full").image
            dr.sync_thread()
            wall = time.perf_counter() - t1
        kernel_ms = 0.0
        for k in kc.entries:
            key = f"{str(k.get('type')).split('.')[-1]} {k.get('size')}"
            ms = k.get("execution_time") or 0.0
            total[key] += ms / args.edits
            count[key] += 1
            kernel_ms += ms
        st = r.stats()
        edits.append({"edit": {k: v for k, v in edit.items()}, "wall_s": wall, "kernel_ms": kernel_ms,
                      "iterations": st.get("iterations"), "changes": st.get("changes"),
                      "stages_s": {k: v["last_s"] for k, v in r.timings().items() if k in _STAGES}})
    walls = [e["wall_s"] for e in edits]
    kernels = [{"kernel": k, "ms_per_edit": v, "launches_per_edit": count[k] / args.edits}
               for k, v in total.most_common()]
    stages = {s: float(np.median([e["stages_s"].get(s, 0.0) for e in edits])) for s in _STAGES}
    out = {"scene": args.scene, "res": args.res, "caches": args.caches, "target": target, "cold_s": cold_s,
           "warm_median_s": float(np.median(walls)), "warm_s": walls,
           "kernel_ms_median": float(np.median([e["kernel_ms"] for e in edits])),
           "stages_median_s": stages, "edits": edits, "kernels": kernels, "stats": {
               k: v for k, v in r.stats().items() if k != "changes"}}
    print(f"cold {cold_s:.1f} s; warm median {out['warm_median_s']:.3f} s (kernels {out['kernel_ms_median']:.0f} ms); "
          f"iterations {[e['iterations'] for e in edits]}")
    print("stages (median s): " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))
    for row in kernels[:18]:
        print(f"  {row['kernel']:28s} {row['ms_per_edit']:7.1f} ms  x{row['launches_per_edit']:.1f}")
    if args.check:
        current = {k: v for k, v in r.scene_data.materials.describe(target).items() if v != "texture"}
        del r
        cold = PRCRenderer(scene, prc=prc)
        cold.set_material(target, **current)
        ref = cold.render("full").image
        out["warm_vs_cold_relmse"] = float(relmse(np.asarray(image), np.asarray(ref)))
        out["cold_iterations"] = cold.stats().get("iterations")
        print(f"warm vs cold relMSE {out['warm_vs_cold_relmse']:.3g} (cold iterations {out['cold_iterations']})")
    out["provenance"] = provenance(variant)
    write_json(args.output, out)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
