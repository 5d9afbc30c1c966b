#!/usr/bin/env python3
"""Benchmark of the fast path's first stages (G-buffer, shadow maps, direct light), as JSON.

Measures, on one scene (default ``scenes/cornell.xml``) at one resolution (default 512x512) with the default
:class:`approx.settings.ApproxSettings`:

1. **Ray throughput** of Embree on this machine and scene (primary-ray-like coherent rays, preliminary and
   full intersections): what the tracing stages can reach at best.
2. **First run** of every stage (kernel compilation or its load from Dr.Jit's disk cache included), and
   with ``--cold`` the same in a child process with an empty kernel cache (true compile cost).
3. **Warm timings** over ``--runs`` full re-renders (every cache dropped): G-buffer, shadow maps, light
   samples, shading, resolve to an image, and the total; median and minimum.
4. **BRDF-only re-shade**: ``set_material`` on alternating objects with new values, then the direct image
   (G-buffer, shadow maps and light samples reused); median and maximum time, and the number of kernels
   compiled during all of them (must be 0).
5. **Accuracy** against a converged ``direct`` reference (``reference.cache.cached_reference``, paths of
   length 2, ``--ref-spp``): relMSE over the image and away from shadow edges (pixels whose exact
   visibility is constant, for every light, within a ``(2k+1)^2`` window; ``k`` = 2 at 512 pixels, scaled)
   and also away from geometric edges (``matedit.app.compare.interior_mask``), the fractions masked out, the
   reference's own noise (its noise floor), and the shadow disagreement fraction (pixels whose shadow-map
   visibility differs from exact shadow rays by more than 0.5).

Targets (``TARGETS``; the JSON's ``targets_met`` says which were met): relMSE <= 1e-3 away from shadow
edges; shadow disagreement <= 1 %; G-buffer + shadow maps + direct <= 0.1 s warm; a BRDF-only re-shade
<= 20 ms with no kernel compiled. ``scripts/make_docs.py`` turns the JSON into ``docs/benchmarks.md``.

Usage::

    .venv/bin/python scripts/bench_direct.py [-o out/bench_direct.json] [--res 512x512] [--runs 10] [--cold]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGETS = {"relmse_away_from_shadow_edges": 1e-3, "shadow_disagreement": 0.01, "warm_total_s": 0.1,
           "reshade_s": 0.02, "reshade_compiled": 0}

_COLD_CHILD = r"""
import json, sys, time
import reference
reference.use_variant(sys.argv[3] or None)
from approx.pipeline import ApproxRenderer
scene = reference.load_scene(sys.argv[1], res=tuple(int(v) for v in sys.argv[2].split("x")))
renderer = ApproxRenderer(scene)
t0 = time.perf_counter()
renderer.render("direct")
first = time.perf_counter() - t0
renderer.invalidate()
t0 = time.perf_counter()
renderer.render("direct")
second = time.perf_counter() - t0
print(json.dumps({"first_s": first, "second_s": second, "stages": renderer.timings()}))
"""


def _ray_throughput(mi, dr, scene, width, height, repeats=4):
    """Mrays/s of coherent camera-like rays (4 per pixel), preliminary and full intersections; best of runs."""
    from approx.gbuffer import film_positions

    sensor = scene.sensors()[0]
    out = {}
    for kind in ("preliminary", "full"):
        best = float("inf")
        for _ in range(repeats):
            dr.sync_thread()
            t0 = time.perf_counter()
            pos = film_positions(width, height, 2)
            ray, _ = sensor.sample_ray(0.0, 0.5, pos, dr.zeros(mi.Point2f, dr.width(pos)))
            if kind == "preliminary":
                dr.eval(scene.ray_intersect_preliminary(ray, coherent=True).t)
            else:
                si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True)
                dr.eval(si.p, si.sh_frame.n, si.uv)
            dr.sync_thread()
            best = min(best, time.perf_counter() - t0)
        out[f"{kind}_mrays_per_s"] = width * height * 4 / best / 1e6
    return out


def _stats(values):
    return {"median_s": statistics.median(values), "min_s": min(values), "max_s": max(values), "runs": len(values)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scene", nargs="?", default=str(ROOT / "scenes" / "cornell.xml"), help="scene XML")
    p.add_argument("-o", "--output", default=None, help="JSON output file (default: stdout)")
    p.add_argument("--res", default="512x512", metavar="WxH", help="film size")
    p.add_argument("--runs", type=int, default=10, help="timed warm runs (re-renders and re-shades)")
    p.add_argument("--ref-spp", type=int, default=256, help="spp of the converged direct reference (cached)")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT or llvm_ad_rgb)")
    p.add_argument("--cold", action="store_true", help="also measure compile time with an empty kernel cache")
    p.add_argument("--no-accuracy", action="store_true", help="skip the comparison with the reference")
    args = p.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import reference
    from approx.pipeline import ApproxRenderer
    from matedit.core.timing import KernelCounter
    from matedit.app.compare import (EDGE_RADIUS_AT_512, exact_light_samples, interior_mask, pixel_visibility,
                                 shadow_disagreement, shadow_edge_mask)
    from matedit.core.metrics import relmse
    from matedit.core.provenance import provenance
    from reference.scene import parse_resolution, scene_hash

    variant = reference.use_variant(args.variant)
    res = parse_resolution(args.res)
    width, height = res
    scene = reference.load_scene(args.scene, res=res)
    out = {
        "benchmark": "approx direct (gbuffer + shadow maps + direct)", "scene": str(args.scene),
        "scene_hash": scene_hash(args.scene), "resolution": list(res), "targets": TARGETS,
        "machine": {**provenance(variant), "cpu_count": os.cpu_count(), "drjit_threads": dr.thread_count(),
                    "load_average": list(os.getloadavg())},
    }

    # 1. Ray throughput.
    out["ray_throughput"] = _ray_throughput(mi, dr, scene, width, height)
    print(f"Embree: {out['ray_throughput']['preliminary_mrays_per_s']:.1f} Mrays/s preliminary, "
          f"{out['ray_throughput']['full_mrays_per_s']:.1f} full", file=sys.stderr)

    # 2. First run (compile or disk-cache load included).
    renderer = ApproxRenderer(scene)
    out["settings"] = renderer.settings.asdict()
    t0 = time.perf_counter()
    renderer.render("direct")
    first_total = time.perf_counter() - t0
    out["first_run"] = {"total_s": first_total, "stages": renderer.timings()}
    print(f"first run: {first_total:.3f} s", file=sys.stderr)
    if args.cold:
        with tempfile.TemporaryDirectory() as home:
            env = {**os.environ, "HOME": home, "PYTHONPATH": str(ROOT)}
            proc = subprocess.run([sys.executable, "-c", _COLD_CHILD, str(args.scene), f"{width}x{height}",
                                   variant], capture_output=True, text=True, env=env, check=False)
        if proc.returncode == 0:
            out["cold_compile"] = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"cold: first {out['cold_compile']['first_s']:.2f} s, second {out['cold_compile']['second_s']:.3f} s",
                  file=sys.stderr)
        else:
            out["cold_compile"] = {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}

    # 3. Warm re-renders: every stage from scratch (kernels cached).
    per_stage = {k: [] for k in ("gbuffer", "shadow_maps", "light_samples", "shade")}
    totals, resolves, compiled = [], [], 0
    for _ in range(args.runs):
        renderer.invalidate()
        dr.sync_thread()
        t0 = time.perf_counter()
        renderer.direct_radiance()
        t1 = time.perf_counter()
        renderer.render("direct")            # resolve to an HxWx3 image (coverage is cached)
        t2 = time.perf_counter()
        totals.append(t2 - t0)
        resolves.append(t2 - t1)
        for k in per_stage:
            rec = renderer.timings()[k]
            per_stage[k].append(rec["last_s"])
            compiled += rec["last_compiled"]
    out["warm"] = {**{k: _stats(v) for k, v in per_stage.items()}, "resolve": _stats(resolves),
                   "total": _stats(totals), "kernels_compiled": compiled}
    direct_s = statistics.median(per_stage["light_samples"]) + statistics.median(per_stage["shade"])
    print("warm (median): " + ", ".join(f"{k} {1e3 * statistics.median(v):.1f} ms" for k, v in per_stage.items())
          + f", resolve {1e3 * statistics.median(resolves):.1f} ms, total {1e3 * statistics.median(totals):.1f} ms"
          f" (min {1e3 * min(totals):.1f})", file=sys.stderr)

    # 4. BRDF-only re-shades (the first edit is a warm-up of the table upload path).
    names = renderer.scene_data.names
    objects = [n for n in ("left_wall", "back_wall", "floor", "sphere") if n in names] or names[:1]
    renderer.set_material(objects[0], kd=0.2)
    renderer.render("direct")
    reshade, reshade_image = [], []
    rng = np.random.default_rng(0)
    kernels = KernelCounter().__enter__()
    for i in range(args.runs):
        kd = rng.uniform(0.05, 0.45, 3)
        ks = rng.uniform(0.0, 0.5, 3)
        dr.sync_thread()
        t0 = time.perf_counter()
        renderer.set_material(objects[i % len(objects)], kd=kd, ks=ks, alpha=float(rng.uniform(5, 200)))
        renderer.direct_radiance()
        dr.sync_thread()
        t1 = time.perf_counter()
        renderer.render("direct")
        t2 = time.perf_counter()
        reshade.append(t1 - t0)
        reshade_image.append(t2 - t0)
    kernels.__exit__(None, None, None)
    reshade_compiled, reshade_launched = kernels.compiled, kernels.launched
    gbuffer_runs = renderer.timings()["gbuffer"]["runs"]
    out["reshade"] = {"shade": _stats(reshade), "shade_and_image": _stats(reshade_image),
                      "kernels_compiled": reshade_compiled, "kernels_launched_per_reshade": reshade_launched / args.runs,
                      "objects": objects,
                      "gbuffer_runs_total": gbuffer_runs}
    print(f"re-shade: {1e3 * statistics.median(reshade):.1f} ms median ({1e3 * max(reshade):.1f} max), with the image "
          f"{1e3 * statistics.median(reshade_image):.1f} ms; kernels compiled: {reshade_compiled}", file=sys.stderr)
    renderer.reset_material()

    # 5. Accuracy.
    if not args.no_accuracy:
        from reference.cache import cached_reference
        from reference.render import ReferenceSettings
        ref = cached_reference(args.scene, "direct", res=res, spp=args.ref_spp, variant=variant,
                               settings=ReferenceSettings(max_depth=2), progress=True)
        image = renderer.render("direct").image
        gb = renderer.gbuffer()
        approx_vis, _ = pixel_visibility(gb, renderer.light_samples())
        exact_vis, _ = pixel_visibility(gb, exact_light_samples(renderer))
        dis = shadow_disagreement(approx_vis, exact_vis)
        radius = max(1, round(EDGE_RADIUS_AT_512 * width / 512))
        mask = shadow_edge_mask(exact_vis, radius)
        out["accuracy"] = {
            "reference_spp": ref.spp, "reference_noise_relmse": ref.noise_relmse,
            "relmse": relmse(image, ref.image),
            "relmse_away_from_shadow_edges": relmse(image, ref.image, mask=mask),
            "edge_radius_px": radius, "masked_out_fraction": float(1 - mask.mean()),
            "relmse_away_from_all_edges": relmse(image, ref.image, mask=mask & interior_mask(gb)),
            "all_edges_masked_out_fraction": float(1 - (mask & interior_mask(gb)).mean()),
            "shadow_disagreement": {k: v for k, v in dis.items() if k != "map"},
        }
        a = out["accuracy"]
        print(f"relMSE {a['relmse']:.2e}, away from shadow edges {a['relmse_away_from_shadow_edges']:.2e} "
              f"({100 * a['masked_out_fraction']:.1f} % masked out), away from all edges "
              f"{a['relmse_away_from_all_edges']:.2e} ({100 * a['all_edges_masked_out_fraction']:.1f} % masked out); "
              f"reference noise {ref.noise_relmse:.1e}; "
              f"shadow disagreement {100 * dis['fraction']:.3f} % of lit pixels", file=sys.stderr)

    met = {"warm_total_s": statistics.median(totals) <= TARGETS["warm_total_s"],
           "reshade_s": statistics.median(reshade) <= TARGETS["reshade_s"],
           "reshade_compiled": reshade_compiled == 0}
    if "accuracy" in out:
        met["relmse_away_from_shadow_edges"] = (out["accuracy"]["relmse_away_from_shadow_edges"]
                                                <= TARGETS["relmse_away_from_shadow_edges"])
        met["shadow_disagreement"] = out["accuracy"]["shadow_disagreement"]["fraction"] <= TARGETS["shadow_disagreement"]
    out["targets_met"] = met
    out["warm"]["direct_median_s"] = direct_s
    print("targets met: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in met.items()), file=sys.stderr)

    if args.output:
        from matedit.core.imageio import write_json
        write_json(args.output, out)
    else:
        print(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
