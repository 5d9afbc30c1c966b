#!/usr/bin/env python3
"""Where a cold start of the radiance caches spends its time and memory: every sub-step of tracing and pairs.

Renders ``full`` once from a fresh :class:`approx.prc.PRCRenderer` and times, besides the renderer's own
stages (:class:`matedit.core.timing.StageTimer`), each cold sub-step -- the hit-record tracing, the light
samples, the footprints, the records' neighbour pairs and slot data, the screen splat pairs -- by wrapping
those functions for the run (wall time after ``dr.sync_thread``, the Dr.Jit kernels' execution and compile
time inside it, and the resident memory after it). Writes them as JSON, with the memory estimate of
:mod:`approx.budget` next to the measured peak.

Example::

    nice -n 10 .venv/bin/python scripts/profile_cold.py --res 256 --caches 4000 -o out/profile_cold.json
"""
from __future__ import annotations

import argparse
import functools
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _rss_gib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 30


def _peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=str(ROOT / "scenes" / "cornell.xml"))
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--caches", type=int, default=None, help="radiance caches (default: PRCSettings.caches)")
    p.add_argument("--save", default=None, help="also write the full image here (.exr), to compare runs")
    p.add_argument("-o", "--output", default="out/profile_cold.json")
    args = p.parse_args(argv)

    import drjit as dr

    import approx.lumitexel as lumitexel
    import approx.prc as prc
    import approx.splat as splat
    import reference
    from approx import budget
    from approx.settings import PRCSettings
    from matedit.core.imageio import write_exr, write_json
    from matedit.core.provenance import provenance
    from matedit.core.timing import KernelCounter

    variant = reference.use_variant()
    rows: list = []
    depth = [0]

    def timed(name, fn):
        @functools.wraps(fn)
        def wrapper(*a, **k):
            depth[0] += 1
            with KernelCounter() as kc:
                dr.sync_thread()
                t0 = time.perf_counter()
                out = fn(*a, **k)
                dr.sync_thread()
                wall = time.perf_counter() - t0
            depth[0] -= 1
            run = sum((e.get("execution_time") or 0.0) for e in kc.entries) / 1e3
            comp = sum((e.get("codegen_time") or 0.0) + (e.get("backend_time") or 0.0) for e in kc.entries) / 1e3
            rows.append({"step": name, "depth": depth[0], "wall_s": wall, "kernel_run_s": run, "kernel_compile_s": comp,
                         "kernels": len(kc.entries), "rss_gib": _rss_gib(), "peak_gib": _peak_gib()})
            return out
        return wrapper

    # The sub-steps, wrapped where their callers look them up (module globals and class attributes).
    for mod, name in ((lumitexel, "trace_hit_records"), (lumitexel, "light_samples"), (lumitexel, "footprint_variance"),
                      (lumitexel, "neighbour_pairs"), (prc, "build_splat_pairs")):
        setattr(mod, name, timed(name, getattr(mod, name)))
    for cls, name in ((lumitexel.Lumitexels, "_bounce_pairs"), (lumitexel.Lumitexels, "_slot_data"),
                      (splat.CachePairs, "grouped")):
        raw = cls.__dict__[name]
        if isinstance(raw, classmethod):
            setattr(cls, name, classmethod(timed(f"{cls.__name__}.{name}", raw.__func__)))
        else:
            setattr(cls, name, timed(f"{cls.__name__}.{name}", raw))

    if args.caches is None:
        args.caches = PRCSettings.caches
    scene = reference.load_scene(args.scene, res=(args.res, args.res))
    rss0 = _rss_gib()
    r = prc.PRCRenderer(scene, prc=PRCSettings(caches=args.caches))
    t0 = time.perf_counter()
    r.cold_start()
    img = r.render("full").image
    cold = time.perf_counter() - t0
    stages = {k: v["first_s"] for k, v in r.timings().items()}
    est = budget.estimate(r.scene_data, r.prc)
    print(f"cold start to first frame {cold:.2f} s; peak RSS {_peak_gib():.2f} GiB (at load {rss0:.2f}); "
          f"estimate {est.total / 2 ** 30:.2f} GiB")
    for k, v in stages.items():
        print(f"  stage {k:24s} {v:7.2f} s")
    for row in rows:
        print(f"  {'  ' * row['depth']}{row['step']:28s} {row['wall_s']:7.2f} s (kernels {row['kernel_run_s']:6.2f} run"
              f" {row['kernel_compile_s']:5.2f} compile, {row['kernels']}) rss {row['rss_gib']:.2f} GiB")
    if args.save:
        write_exr(args.save, img)
    write_json(args.output, {"scene": Path(args.scene).name, "res": args.res, "caches": args.caches,
                             "cold_start_s": cold, "peak_rss_gib": _peak_gib(), "rss_at_load_gib": rss0,
                             "estimate_gib": est.total / 2 ** 30, "estimate": est.as_dict(), "stages_first_s": stages,
                             "steps": rows, "provenance": provenance(variant)})
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
