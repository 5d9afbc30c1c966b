#!/usr/bin/env python3
"""Where a warm BRDF edit of the radiance caches spends its time: Dr.Jit's kernel history, per kernel size.

One cold start, one warm-up edit, then ``--edits`` timed edits of the floor's kd; prints the stage times
(:class:`matedit.core.timing.StageTimer`) and the kernels grouped by (type, lanes), mean milliseconds per edit,
and writes them as JSON. The kernel sizes name the work: ``3 C S^2`` lanes the map-sized passes, the G-buffer
sample count the splat, the number of bounce query slots the bounce shading, ``BatchedGemm`` the
convolutions' matrix products.

Example::

    .venv/bin/python scripts/profile_prc.py --res 512 --caches 12000 -o out/profile_prc.json
"""
from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=str(ROOT / "scenes" / "cornell.xml"))
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--caches", type=int, default=None, help="radiance caches (default: PRCSettings.caches)")
    p.add_argument("--edits", type=int, default=3)
    p.add_argument("-o", "--output", default="out/profile_prc.json")
    args = p.parse_args(argv)

    import drjit as dr

    import reference
    from approx.prc import PRCRenderer
    from approx.settings import PRCSettings
    from matedit.core.imageio import write_json
    from matedit.core.provenance import provenance
    from matedit.core.timing import KernelCounter

    variant = reference.use_variant()
    if args.caches is None:
        args.caches = PRCSettings.caches
    r = PRCRenderer(reference.load_scene(args.scene, res=(args.res, args.res)), prc=PRCSettings(caches=args.caches))
    r.cold_start()
    r.render("full")
    r.set_material("floor", kd=[0.2, 0.3, 0.4])
    r.render("full")                                       # warm-up edit
    total, count, iterations = collections.Counter(), collections.Counter(), []
    for i in range(args.edits):
        r.set_material("floor", kd=[0.25 + 0.05 * i, 0.3, 0.4])
        with KernelCounter() as kc:
            r.render("full")
            dr.sync_thread()
        iterations.append(r.stats().get("iterations"))
        for k in kc.entries:
            key = f"{str(k.get('type')).split('.')[-1]} {k.get('size')}"
            total[key] += (k.get("execution_time") or 0.0) / args.edits
            count[key] += 1
    stages = {k: v["last_s"] for k, v in r.timings().items()
              if k in ("shade", "reshade_lumitexels", "iterate_bounces", "preconvolve_indirect", "splat_indirect")}
    kernels = [{"kernel": k, "ms_per_edit": v, "launches_per_edit": count[k] / args.edits}
               for k, v in total.most_common()]
    print(f"kernels: {sum(total.values()):.1f} ms per edit; bounce iterations {iterations}; stages (s) {stages}")
    for row in kernels[:16]:
        print(f"  {row['kernel']:28s} {row['ms_per_edit']:7.1f} ms  x{row['launches_per_edit']:.0f}")
    write_json(args.output, {"res": args.res, "caches": args.caches, "iterations": iterations,
                             "stages_last_s": stages, "kernels": kernels, "provenance": provenance(variant)})
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
