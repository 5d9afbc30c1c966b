#!/usr/bin/env python3
"""Benchmark of pre-convolved radiance caching (approx/prc.py): speed, accuracy, and where it fails.

Sections (each can be skipped; all write into one JSON, ``-o``):

``speed``      cold start (placement, tracing the lumitexels' hit records, splat pairs) and the warm
               re-render after a BRDF change (re-shade, iterate, re-convolve, re-splat, + direct), at the
               given resolution and cache counts; kernels compiled during the warm re-renders; peak memory.
``accuracy``   ``full`` (and ``indirect1``, ``indirect``) against a converged reference
               (``reference.cache``, 4096 spp), FLIP and relMSE, with the reference's noise floor.
``speedup``    the time Mitsuba's ``path`` integrator (same machine, same variant) needs to reach the same
               relMSE and the same FLIP, over the approx's warm re-render time (per edit) and over its cold
               start plus first render (a first frame), all measured in this run.
``compare``    placement (poisson vs view) and splat weight (gaussian vs gautron) at equal cache count.
``sweeps``     error against alpha (1 -> 10,000), cache count (500 -> 60,000) and lumitexel size
               (8 -> 64), at ``--sweep-res``; the curves go into the JSON.

Examples::

    .venv/bin/python scripts/bench_prc.py -o bench_prc.json                      # everything (long)
    .venv/bin/python scripts/bench_prc.py --sections speed --res 128 --caches 2000 -o quick.json
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SECTIONS = ("speed", "accuracy", "speedup", "compare", "sweeps")


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def kernels_compiled(history) -> int:
    import drjit as dr
    return sum(1 for k in history if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit"))


def release() -> None:
    """Free what the last renderer held (Dr.Jit keeps freed blocks in its allocator cache)."""
    import gc

    import drjit as dr
    gc.collect()
    dr.flush_malloc_cache()


def load(scene_path, res):
    import reference
    return reference.load_scene(scene_path, res=(res, res))


def make_renderer(scene, **prc):
    from approx.prc import PRCRenderer
    from approx.settings import PRCSettings
    return PRCRenderer(scene, prc=PRCSettings(**prc))


#: The BRDF changes the warm re-renders cycle through (each changes something, so nothing is cached).
WARM_EDITS = (dict(kd=[0.2, 0.3, 0.4]), dict(alpha=120.0), dict(kd=[0.3, 0.3, 0.3], alpha=40.0),
              dict(ks=[0.3, 0.3, 0.3]))


def timed_warm_edits(r, target, warm_runs: int):
    """``warm_runs`` + 1 BRDF changes of ``target`` (:data:`WARM_EDITS`), each followed by a timed ``full``
    re-render; the first is a warm-up of the edit path and is not kept. Returns (seconds, kernels compiled)
    per kept re-render."""
    import drjit as dr
    warm, compiled = [], []
    for i in range(warm_runs + 1):
        r.set_material(target, **WARM_EDITS[i % len(WARM_EDITS)])
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        dr.sync_thread()
        t0 = time.perf_counter()
        r.render("full")
        dr.sync_thread()
        dt = time.perf_counter() - t0
        hist = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        if i > 0:
            warm.append(dt)
            compiled.append(kernels_compiled(hist))
    return warm, compiled


def cold_and_warm(scene_path, res, caches, *, warm_runs=3, **prc):
    """Cold start, first render, then ``warm_runs`` BRDF changes each followed by a full re-render."""
    import drjit as dr
    out = {"scene": str(scene_path), "res": res, "caches": caches, "settings": prc}
    scene = load(scene_path, res)
    r = make_renderer(scene, caches=caches, **prc)
    t0 = time.perf_counter()
    r.cold_start()
    dr.sync_thread()
    out["cold_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    img = r.render("full").image
    out["first_render_s"] = time.perf_counter() - t0          # includes compiling every kernel
    cold = r.timings()
    out["cold_breakdown_s"] = {k: v["first_s"] for k, v in cold.items()}
    names = r.scene_data.names
    glossy = "floor" if "floor" in names else names[0]
    warm, compiled = timed_warm_edits(r, glossy, warm_runs)
    t = r.timings()
    out["warm_s"] = warm
    out["warm_median_s"] = float(np.median(warm))
    out["warm_kernels_compiled"] = compiled
    out["warm_breakdown_s"] = {k: v["last_s"] for k, v in t.items()
                               if k in ("shade", "reshade_lumitexels", "iterate_bounces", "preconvolve_indirect",
                                        "splat_indirect")}
    out["stats"] = {k: v for k, v in r.stats().items() if k != "changes"}
    out["peak_rss_gib"] = peak_rss_gib()
    r.reset_material()
    return out


def accuracy(scene_path, res, caches, ref_spp, **prc):
    from matedit.core.metrics import flip, relmse
    from reference.cache import cached_reference
    scene = load(scene_path, res)
    r = make_renderer(scene, caches=caches, **prc)
    out = {"scene": str(scene_path), "res": res, "caches": caches, "ref_spp": ref_spp}
    t0 = time.perf_counter()
    # A scene with media has its volpath reference of ``full`` only (no depth split of the stages).
    from reference.media import has_media
    for stage in ("full",) if has_media(scene) else ("indirect1", "indirect", "full"):
        ref = cached_reference(scene_path, stage, res=(res, res), spp=ref_spp)
        img = r.render(stage).image
        out[stage] = {"relmse": relmse(img, ref.image), "flip": flip(img, ref.image)[0],
                      "mean_ratio": float(img.mean() / max(ref.image.mean(), 1e-12)),
                      "ref_noise_relmse": ref.noise_relmse,
                      "converged": bool(ref.noise_relmse < 0.1 * relmse(img, ref.image))}
    out["total_s"] = time.perf_counter() - t0
    return out


def speedup(scene_path, res, approx: dict, *, ref_spp=4096, max_s=600.0):
    """Mitsuba path tracing until it is as good as the approx (relMSE and FLIP) or ``max_s`` is spent, and the
    equal-error speedups per edit and for a first frame (:func:`matedit.app.bench.speedups`, the one home of
    both). ``approx``: ``warm_s``, ``cold_s`` (cold start plus first render), ``relmse``, ``flip``."""
    from matedit.app.bench import measure_path_tracing, speedups
    from reference.cache import cached_reference
    ref = cached_reference(scene_path, "full", res=(res, res), spp=ref_spp).image
    spp_list = [2 ** k for k in range(int(np.log2(ref_spp)) + 1)]
    curve = measure_path_tracing(scene_path, res=(res, res), reference_image=ref, spp_list=spp_list, max_total_s=max_s,
                                 stop_below={m: approx[m] for m in ("relmse", "flip")})
    return {"approx": approx, "path_curve": curve, **speedups(curve, approx)}


def scene_with_alpha(scene_path: Path, alpha: float) -> Path:
    """A copy of the scene with every glossy (ks > 0) Phong exponent replaced by ``alpha``
    (:func:`reference.variants.scene_variant`, the report's stability sweeps use the same)."""
    from reference.variants import scene_variant
    return scene_variant(scene_path, ROOT / ".cache" / "sweeps", alpha=alpha)


def sweep_error(scene_path, res, ref_spp, **prc):
    from matedit.core.metrics import flip, relmse
    from reference.cache import cached_reference
    ref = cached_reference(scene_path, "full", res=(res, res), spp=ref_spp, progress=False)
    scene = load(scene_path, res)
    r = make_renderer(scene, **prc)
    t0 = time.perf_counter()
    img = r.render("full").image
    dt = time.perf_counter() - t0
    surface = r.base.gbuffer().resolve(r.base.gbuffer().points.valid) > 0.5
    del r
    release()
    return {"relmse": relmse(img, ref.image), "flip": flip(img, ref.image)[0], "finite": bool(np.isfinite(img).all()),
            "black_surface_fraction": float((img.sum(axis=-1)[surface] <= 0).mean()), "ref_noise": ref.noise_relmse,
            "render_s": dt,
            **{k: v for k, v in prc.items()}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("-o", "--output", default="bench_prc.json", help="JSON output")
    p.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    p.add_argument("--res", type=int, default=512, help="image size (square) of speed/accuracy/speedup")
    p.add_argument("--caches", default="12000,60000", help="cache counts of the speed section")
    p.add_argument("--speed-scenes", default="scenes/cornell.xml,scenes/gallery.xml",
                   help="scenes of the speed section (the speedup section uses the first; gallery: the complex scene)")
    p.add_argument("--scenes", default="scenes/cornell.xml,scenes/bunny.xml,scenes/gallery.xml",
                   help="accuracy scenes (gallery: the complex scene)")
    p.add_argument("--ref-spp", type=int, default=4096, help="spp of the converged references")
    p.add_argument("--sweep-res", type=int, default=128, help="image size of the sweeps")
    p.add_argument("--sweep-spp", type=int, default=2048, help="reference spp of the sweeps")
    p.add_argument("--sweeps", default="alpha,caches,lumitexel_size", help="which sweeps to run")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default $MATEDIT_VARIANT or llvm_ad_rgb)")
    args = p.parse_args(argv)

    import reference
    from approx.settings import PRCSettings
    reference.use_variant(args.variant)
    from matedit.core.provenance import provenance

    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    result = {"provenance": provenance(), "args": vars(args)}
    out_path = Path(args.output)

    def save():
        out_path.write_text(json.dumps(result, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))

    cornell = ROOT / "scenes" / "cornell.xml"
    counts = [int(c) for c in args.caches.split(",") if c]
    first = None                     # the speed record of the first cache count (the speedup's approx times)
    speed_scenes = [ROOT / sc for sc in args.speed_scenes.split(",") if sc]
    if "speed" in sections:
        result["speed"] = []
        for sc in speed_scenes:
            for c in counts:
                print(f"speed: {sc.name}, {c} caches at {args.res}", file=sys.stderr)
                rec = cold_and_warm(sc, args.res, c)
                release()
                result["speed"].append(rec)
                if sc == speed_scenes[0]:
                    first = first or rec
                save()
    if "accuracy" in sections:
        result["accuracy"] = []
        for sc in args.scenes.split(","):
            print(f"accuracy: {sc}", file=sys.stderr)
            result["accuracy"].append(accuracy(ROOT / sc, args.res, counts[0], args.ref_spp))
            release()
            save()
    if "speedup" in sections:
        acc = next((a for a in result.get("accuracy", []) if a["scene"].endswith("cornell.xml")), None)
        if acc is None:
            acc = accuracy(cornell, args.res, counts[0], args.ref_spp)
        if first is None:
            first = cold_and_warm(cornell, args.res, counts[0], warm_runs=2)
            release()
        print("speedup", file=sys.stderr)
        approx = {"warm_s": first["warm_median_s"], "cold_s": first["cold_s"] + first["first_render_s"],
                  "relmse": acc["full"]["relmse"], "flip": acc["full"]["flip"]}
        result["speedup"] = speedup(cornell, args.res, approx, ref_spp=args.ref_spp)
        save()
    if "compare" in sections:
        result["compare"] = []
        for placement in ("poisson", "view"):
            for weight in ("gaussian", "gautron"):
                print(f"compare: {placement} {weight}", file=sys.stderr)
                result["compare"].append(sweep_error(cornell, args.res, args.ref_spp, caches=counts[0],
                                                     placement=placement, weight=weight))
                save()
    if "sweeps" in sections:
        res, spp = args.sweep_res, args.sweep_spp
        sw = {"res": res, "ref_spp": spp, "alpha": [], "caches": [], "lumitexel_size": []}
        result["sweeps"] = sw
        which = args.sweeps.split(",")
        for alpha in ((1, 10, 100, 1000, 10000) if "alpha" in which else ()):
            path = scene_with_alpha(cornell, alpha)
            print(f"sweep alpha {alpha}", file=sys.stderr)
            sw["alpha"].append({"alpha": alpha, **sweep_error(path, res, spp, caches=4000)})
            save()
        for c in ((500, 2000, 6000, 12000, 30000, 60000) if "caches" in which else ()):
            print(f"sweep caches {c}", file=sys.stderr)
            sw["caches"].append(sweep_error(cornell, res, spp, caches=c))
            save()
        for n in ((8, 16, 32, 64) if "lumitexel_size" in which else ()):
            print(f"sweep lumitexel {n}", file=sys.stderr)
            bounce = PRCSettings().with_lumitexel_size(n).bounce_size
            sw["lumitexel_size"].append(sweep_error(cornell, res, spp, caches=4000, lumitexel_size=n,
                                                    bounce_size=bounce))
            save()
    save()
    print(f"wrote {out_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
