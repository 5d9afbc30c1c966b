#!/usr/bin/env python3
"""Adaptive against uniform cache placement (approx/caches.py): error at equal cache count and at equal time.

For each scene, placement (``poisson`` = uniform Poisson-disk, ``adaptive``) and cache count, one
:class:`approx.prc.PRCRenderer` is built and timed:

``cold_s``       cold start (placement, shadow maps, tracing the lumitexels' hit records, splat pairs, ...);
``placement_s``  its placement step alone;
``warm_s``       median of the warm re-renders after BRDF changes of one glossy object (the first change is a
                 warm-up, compile time excluded, as ``scripts/bench_prc.py``);
``relmse``, ``flip``  the ``full`` stage of the unedited scene against a converged reference
                 (``reference.cache.cached_reference``, the helper of ``scripts/bench_prc.py``'s accuracy
                 section), with the reference's noise floor (``ref_noise_relmse``).

``equal_time`` interpolates (log-log, between measured counts) the uniform placement's error at the warm and at
the cold time of every adaptive run; ``equal_count`` pairs the runs at the same count. A chart (PNG, if
matplotlib is installed) draws error against caches, warm time and cold time. Each run records the load
average before and after it: on a shared machine the times (not the errors) are only as good as that.
``--replot`` redoes the summary and chart of an existing output.

Examples::

    .venv/bin/python scripts/bench_adaptive.py                         # default: 128^2, 500..4000 caches
    .venv/bin/python scripts/bench_adaptive.py --scenes scenes/cornell.xml --caches 1000,4000 --res 128
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

PLACEMENTS = ("poisson", "adaptive")


def default_scenes() -> str:
    names = ["scenes/cornell.xml", "scenes/translucent.xml", "scenes/gallery.xml"]
    return ",".join(n for n in names if (ROOT / n).is_file())


def glossy_object(r) -> str:
    """The object whose BRDF the warm edits change: the floor if there is one, else the first glossy one."""
    names = r.scene_data.names
    if "floor" in names:
        return "floor"
    ks = np.asarray(r.scene_data.materials.base_ks, dtype=np.float64).T.sum(axis=1)
    reflects = r.scene_data.materials.reflects
    glossy = [i for i in range(len(names)) if reflects[i] and ks[i] > 0]
    return names[glossy[0] if glossy else int(np.flatnonzero(reflects)[0])]


def run_one(scene_path: Path, res: int, caches: int, placement: str, ref, *, warm_runs: int, seed: int) -> dict:
    """Cold start, the unedited ``full`` image's error, then timed warm BRDF changes."""
    import drjit as dr
    from bench_prc import load, make_renderer, peak_rss_gib, timed_warm_edits
    from matedit.core.metrics import flip, relmse
    scene = load(scene_path, res)
    r = make_renderer(scene, caches=caches, placement=placement, seed=seed)
    t0 = time.perf_counter()
    r.cold_start()
    dr.sync_thread()
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    img = r.render("full").image
    first = time.perf_counter() - t0
    timings = r.timings()
    out = {"scene": str(scene_path.relative_to(ROOT) if scene_path.is_relative_to(ROOT) else scene_path),
           "res": res, "caches": caches, "placement": placement, "seed": seed,
           "cold_s": cold, "placement_s": timings.get("placement", {}).get("first_s"),
           "first_render_s": first, "cold_breakdown_s": {k: v["first_s"] for k, v in timings.items()},
           "relmse": relmse(img, ref.image), "flip": flip(img, ref.image)[0], "finite": bool(np.isfinite(img).all()),
           "mean_ratio": float(img.mean() / max(ref.image.mean(), 1e-12)), "ref_noise_relmse": ref.noise_relmse}
    caches_set = r.caches()
    counts = np.bincount(caches_set.objects, minlength=len(r.scene_data.names))
    out["caches_per_object"] = {n: int(c) for n, c in zip(r.scene_data.names, counts) if c}
    target = glossy_object(r)
    warm, compiled = timed_warm_edits(r, target, warm_runs)
    out.update(edited_object=target, warm_s=float(np.median(warm)), warm_runs_s=warm, warm_kernels_compiled=compiled,
               stats={k: v for k, v in r.stats().items() if k != "changes"}, peak_rss_gib=peak_rss_gib())
    return out


def interpolate_error(runs: list[dict], key: str, metric: str, t: float):
    """The error of ``runs`` (one placement, several counts) at time ``t``: log-log linear between the two
    measured times around ``t``; None outside the measured range."""
    pts = sorted((r[key], r[metric]) for r in runs if r.get(key) and r.get(metric))
    if len(pts) < 2 or not pts[0][0] <= t <= pts[-1][0]:
        return None
    ts, es = np.log([p[0] for p in pts]), np.log([max(p[1], 1e-12) for p in pts])
    return float(np.exp(np.interp(np.log(t), ts, es)))


def summarise(runs: list[dict]) -> dict:
    """Equal-count ratios and equal-time comparisons per scene."""
    out = {}
    for scene in sorted({r["scene"] for r in runs}):
        by = {p: sorted((r for r in runs if r["scene"] == scene and r["placement"] == p), key=lambda r: r["caches"])
              for p in PLACEMENTS}
        uni, ada = by["poisson"], by["adaptive"]
        count = []
        for a in ada:
            u = next((u for u in uni if u["caches"] == a["caches"]), None)
            if u is not None:
                count.append({"caches": a["caches"], **{f"{m}_{p}": r[m] for m in ("relmse", "flip")
                                                        for p, r in (("uniform", u), ("adaptive", a))},
                              "relmse_ratio": a["relmse"] / max(u["relmse"], 1e-12),
                              "flip_ratio": a["flip"] / max(u["flip"], 1e-12)})
        timed = []
        for key in ("warm_s", "cold_s"):
            for a in ada:
                row = {"time": key, "caches": a["caches"], "s": a[key]}
                for m in ("relmse", "flip"):
                    u = interpolate_error(uni, key, m, a[key])
                    row[f"{m}_adaptive"] = a[m]
                    row[f"{m}_uniform_at_same_time"] = u
                    row[f"{m}_ratio"] = None if u is None else a[m] / max(u, 1e-12)
                timed.append(row)
        out[scene] = {"equal_count": count, "equal_time": timed}
    return out


def chart(runs: list[dict], path: Path) -> str:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed: no chart"
    scenes = sorted({r["scene"] for r in runs})
    fig, axes = plt.subplots(2 * len(scenes), 3, figsize=(13, 6.5 * len(scenes)), squeeze=False)
    for s, scene in enumerate(scenes):
        for m, metric in enumerate(("relmse", "flip")):
            for c, (key, label) in enumerate((("caches", "caches"), ("warm_s", "warm BRDF edit (s)"),
                                               ("cold_s", "cold start (s)"))):
                ax = axes[2 * s + m, c]
                for p, style in (("poisson", "o-"), ("adaptive", "s-")):
                    rs = sorted((r for r in runs if r["scene"] == scene and r["placement"] == p),
                                key=lambda r: r["caches"])          # joined in cache order
                    ax.plot([r[key] for r in rs], [r[metric] for r in rs], style,
                            label="uniform (poisson)" if p == "poisson" else "adaptive")
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_xlabel(label)
                ax.set_ylabel(f"{metric} of full")
                ax.set_title(f"{Path(scene).stem}: {metric} vs {label}", fontsize=9)
                ax.grid(True, which="both", alpha=0.3)
                ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return str(path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "benchmarks" / "adaptive.json"), help="JSON output")
    p.add_argument("--chart", default=None, help="PNG chart (default: the output's name with .png)")
    p.add_argument("--scenes", default=default_scenes(), help="comma-separated scene files")
    p.add_argument("--res", type=int, default=128, help="image size (square)")
    p.add_argument("--caches", default="500,1000,2000,4000", help="comma-separated cache counts")
    p.add_argument("--ref-spp", type=int, default=1024, help="spp of the converged references (cached)")
    p.add_argument("--warm-runs", type=int, default=2, help="timed warm BRDF changes per run (after a warm-up)")
    p.add_argument("--seed", type=int, default=0, help="placement seed")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default $MATEDIT_VARIANT or llvm_ad_rgb)")
    p.add_argument("--replot", action="store_true", help="only redo the summary and chart of the existing output")
    args = p.parse_args(argv)
    out_path = Path(args.output)
    chart_path = Path(args.chart) if args.chart else out_path.with_suffix(".png")
    if args.replot:
        result = json.loads(out_path.read_text())
        result["summary"] = summarise(result["runs"])
        result["chart"] = chart(result["runs"], chart_path)
        out_path.write_text(json.dumps(result, indent=2))
        return 0

    import reference
    reference.use_variant(args.variant)
    from bench_prc import release
    from matedit.core.provenance import provenance
    from reference.cache import cached_reference

    counts = [int(c) for c in args.caches.split(",") if c.strip()]
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    result = {"provenance": provenance(), "args": vars(args), "runs": []}

    def save():
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(result, indent=2,
                                       default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))

    for sc in scenes:
        path = (ROOT / sc) if not Path(sc).is_absolute() else Path(sc)
        print(f"reference: {sc} full {args.res}^2 at {args.ref_spp} spp", file=sys.stderr)
        ref = cached_reference(path, "full", res=(args.res, args.res), spp=args.ref_spp, progress=False)
        for c in counts:
            for placement in PLACEMENTS:
                load_before = os.getloadavg()[0]
                rec = run_one(path, args.res, c, placement, ref, warm_runs=args.warm_runs, seed=args.seed)
                rec["load_average"] = [load_before, os.getloadavg()[0]]   # timings are only as good as these
                print(f"{sc} {placement:8s} {c:6d}: relMSE {rec['relmse']:.5f} FLIP {rec['flip']:.4f} "
                      f"cold {rec['cold_s']:.2f} s (placement {rec['placement_s']:.2f}) warm {rec['warm_s']:.3f} s",
                      file=sys.stderr)
                result["runs"].append(rec)
                release()
                save()
    result["summary"] = summarise(result["runs"])
    result["chart"] = chart(result["runs"], chart_path)
    save()
    print(f"wrote {out_path}; chart: {result['chart']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
