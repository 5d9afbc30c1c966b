#!/usr/bin/env python3
"""Benchmark of distributed reference renders and reports (issue #16; DESIGN.md section 10), as JSON.

Writes ``docs/benchmarks/distributed.json`` (``-o``) with:

1. **Strong scaling**: one ``full`` reference of ``--scene`` (default cornell) at ``--res`` (256x256) and
   ``--spp`` in passes of ``--pass-spp``, rendered (a) in-process with Mitsuba's own thread pool (every core),
   (b) on a local cluster of 1 single-threaded worker, (c) on 2 single-threaded workers. Each is warmed up
   first (a 2-pass render of the same scene: kernels compiled or loaded from Dr.Jit's disk cache, the scene
   loaded on the workers) and then timed once; the images are checked bitwise equal. Ratios: 1 worker /
   2 workers (the issue's target >= 1.7x on 2 cores) and in-process / 2 workers.
2. **Overhead**: a 4-pass render on 1 worker against in-process with Dr.Jit's pool set to 1 thread (the
   same compute, so the difference is the task round trips, scene transfer and merge) and with all threads.
3. **Simulated scale-out**: the task graph of ``matedit report`` of every bundled scene at ``--report-res``
   (512x512) with the report's defaults: task counts per kind, bytes sent and returned per task (scene
   bundles measured; pass results are ``stages x W x H x 3 x 4`` bytes), the critical path, and the
   projected wall time on 1, 2, 16 and 64 workers by list scheduling (longest task first) of the measured
   task times, with the report's barriers as implemented (each reference render, then each scene's
   sections). Task times are measured here on one worker at ``--probe-res``: a reference pass is scaled by
   pixel count to the report's size (path tracing scales with pixels); a stage section is not (its cost is
   mostly the radiance caches' lumitexels and kernel compilation, on a worker's first section: a lower
   bound). The projection for 1 and 2 workers stands beside the measured 1- and
   2-worker runs of part 1, which check the model on this machine.

Timings on a shared machine are contended: the ``machine`` block records the load average before and after.

Usage::

    nice -n 10 scripts/bench_distributed.py [-o docs/benchmarks/distributed.json] [--spp 2048]
"""
from __future__ import annotations

import argparse
import heapq
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import drjit as dr  # noqa: E402
import numpy as np  # noqa: E402

import reference  # noqa: E402
from approx.prc import PRCRenderer  # noqa: E402
from matedit.app.report.settings import SWEEPS, ReportSettings  # noqa: E402
from matedit.app.report.stages import supported_stages  # noqa: E402
from matedit.app.report.stability import stability_point  # noqa: E402
from matedit.app.report.edits import bundled_paints  # noqa: E402
from matedit.core.cluster import ClusterSettings, open_cluster  # noqa: E402
from matedit.core.imageio import write_json  # noqa: E402
from matedit.core.provenance import provenance  # noqa: E402
from matedit.core.stages import reference_image_stages  # noqa: E402
from reference.distributed import bundle_scene, render_reference_stages_on  # noqa: E402
from reference.render import ReferenceSettings, render_reference_stages  # noqa: E402
from reference.scene import describe_scene, parse_resolution  # noqa: E402

SCENES = sorted((ROOT / "scenes").glob("*.xml"))


def _timed_in_process(scene_path, res, settings, threads=None):
    old = dr.thread_count()
    if threads:
        dr.set_thread_count(threads)
    try:
        scene = reference.load_scene(scene_path, res=res)
        warm = ReferenceSettings(spp=2 * settings.pass_spp, pass_spp=settings.pass_spp, seed=99)
        render_reference_stages(scene, ["full"], warm, progress=False)
        t0 = time.perf_counter()
        r = render_reference_stages(scene, ["full"], settings, progress=False)["full"]
        return time.perf_counter() - t0, r
    finally:
        dr.set_thread_count(old)


def _timed_cluster(cluster, scene_path, res, settings):
    warm = ReferenceSettings(spp=2 * settings.pass_spp * len(cluster.workers), pass_spp=settings.pass_spp, seed=99)
    render_reference_stages_on(cluster, scene_path, ["full"], warm, res=res, progress=False)
    t0 = time.perf_counter()
    r = render_reference_stages_on(cluster, scene_path, ["full"], settings, res=res, progress=False)["full"]
    return time.perf_counter() - t0, r


def _makespan(durations, workers: int) -> float:
    """List scheduling, longest task first, of independent tasks on ``workers`` workers."""
    loads = [0.0] * workers
    heapq.heapify(loads)
    for d in sorted(durations, reverse=True):
        heapq.heappush(loads, heapq.heappop(loads) + d)
    return max(loads) if durations else 0.0


def scaling(args, res) -> dict:
    settings = ReferenceSettings(spp=args.spp, pass_spp=args.pass_spp)
    out = {"scene": str(args.scene.relative_to(ROOT)), "res": list(res), "spp": args.spp, "pass_spp": args.pass_spp,
           "passes": args.spp // args.pass_spp}
    t_in, r_in = _timed_in_process(args.scene, res, settings)
    out["in_process_s"] = t_in
    out["in_process_threads"] = dr.thread_count()
    for n in (1, 2):
        with open_cluster(ClusterSettings(workers=n), progress=False) as c:
            t, r = _timed_cluster(c, args.scene, res, settings)
        out[f"workers{n}_s"] = t
        out[f"workers{n}_pass_s"] = r.timings["warm_pass_s"]
        out[f"workers{n}_bitwise_equal_in_process"] = bool(np.array_equal(r.image, r_in.image))
        print(f"scaling: {n} worker(s) {t:.1f} s (in-process {t_in:.1f} s)", file=sys.stderr, flush=True)
    out["speedup_1_to_2_workers"] = out["workers1_s"] / out["workers2_s"]
    out["in_process_over_2_workers"] = out["in_process_s"] / out["workers2_s"]
    out["in_process_pass_s"] = r_in.timings["warm_pass_s"]
    return out


def overhead(args, res) -> dict:
    settings = ReferenceSettings(spp=4 * args.pass_spp, pass_spp=args.pass_spp, seed=5)
    t1, r1 = _timed_in_process(args.scene, res, settings, threads=1)
    tall, _ = _timed_in_process(args.scene, res, settings)
    with open_cluster(ClusterSettings(workers=1), progress=False) as c:
        tw, rw = _timed_cluster(c, args.scene, res, settings)
    return {"passes": 4, "spp": settings.spp, "res": list(res), "in_process_1_thread_s": t1,
            "in_process_all_threads_s": tall, "worker1_s": tw, "overhead_vs_1_thread": tw / t1 - 1.0,
            "overhead_vs_all_threads": tw / tall - 1.0, "bitwise_equal": bool(np.array_equal(r1.image, rw.image))}


def _reference_renders(path: Path, stages) -> list[str]:
    """The reference renders a report of ``path`` asks for (reference.cache.cached_reference calls that miss):
    a surface scene's depth-split render serves indirect1/indirect/full; direct is its own max_depth=2 render;
    a medium scene renders each stage alone (volpath)."""
    ref = [s for s in stages if s in reference_image_stages()]
    if describe_scene(path).has_media:
        return ref
    return (["direct"] if "direct" in ref else []) + (["full"] if set(ref) - {"direct"} else [])


def scale_out(args, probe, report_res) -> dict:
    s = ReportSettings(res=report_res)
    scale = (report_res[0] * report_res[1]) / (probe[0] * probe[1])
    pass_bytes = report_res[0] * report_res[1] * 3 * 4
    with open_cluster(ClusterSettings(workers=1), progress=False) as c:
        scenes, batches, kinds = [], [], {"reference pass": 0, "stage section": 0, "stability point": 0, "edit": 0}
        bytes_in, bytes_out = [], []
        for path in SCENES:
            stages = [st for st in supported_stages(path) if st in reference_image_stages() or st in ("gbuffer", "shadow")]
            bundle = bundle_scene(path)
            probe_settings = ReferenceSettings(spp=64, pass_spp=16)
            r = render_reference_stages_on(c, path, ["full"], probe_settings, res=probe, progress=False)["full"]
            pass_s = r.timings["warm_pass_s"] * scale
            renders = _reference_renders(path, stages)
            n_pass = s.ref_spp // 16
            for _ in renders:
                batches.append([pass_s] * n_pass)
                kinds["reference pass"] += n_pass
                bytes_in += [0] * n_pass                   # the bundle is scattered once per render
                bytes_out += [pass_bytes * (4 if not describe_scene(path).has_media else 1)] * n_pass
            # A stage section re-renders the fast path and compares: measured as a full-stage PRC render at the
            # probe size on the worker, not scaled (its cost is mostly the caches' lumitexels and kernel
            # compilation, which do not grow with the pixels: a lower bound at the report's size).
            t0 = time.perf_counter()
            c.submit(_probe_section, str(path), probe).result()
            section_s = time.perf_counter() - t0
            batches.append([section_s] * len(stages))
            kinds["stage section"] += len(stages)
            bytes_in += [bundle.nbytes] * len(stages)
            bytes_out += [4 * report_res[0] * report_res[1] * 3] * len(stages)   # four 8-bit RGB PNGs at most
            paints = bundled_paints(path)
            kinds["edit"] += len(paints)
            scenes.append({"scene": path.name, "stages": stages, "reference_renders": renders,
                           "probe_pass_s": r.timings["warm_pass_s"], "projected_pass_s": pass_s,
                           "projected_section_s": section_s, "bundle_bytes": bundle.nbytes, "paints": len(paints)})
            print(f"scale-out: {path.name} pass {pass_s:.1f} s, section {section_s:.1f} s (projected)",
                  file=sys.stderr, flush=True)
        # Stability sweeps: points at their own small size (not scaled), on the speed scene (the first).
        t0 = time.perf_counter()
        c.submit(stability_point, str(SCENES[0]), res=s.stability_res, ref_spp=s.stability_spp,
                 caches=s.stability_caches).result()
        point_s = time.perf_counter() - t0
        n_points = sum(len(v) for v in SWEEPS.values())
        batches.append([point_s] * n_points)
        kinds["stability point"] = n_points
    total_tasks = sum(kinds.values())
    critical = sum(max(b) for b in batches if b)
    # Without the barriers (every reference of every scene submitted at once, each section after its own
    # references only): the longest pass plus the longest section plus the longest stability point.
    ideal = (max(x["projected_pass_s"] for x in scenes) + max(x["projected_section_s"] for x in scenes)
             + max(batches[-1]))
    projected = {str(w): sum(_makespan(b, w) for b in batches) for w in (1, 2, 16, 64)}
    return {"report_res": list(report_res), "probe_res": list(probe), "ref_spp": s.ref_spp, "pass_spp": 16,
            "scenes": scenes, "tasks": kinds, "task_count": total_tasks,
            "measured_task_kinds": ["reference pass", "stage section", "stability point"],
            "not_projected": {"edit": "edit sections (one per bundled paint) are counted, not timed here",
                              "speed": "the speed chart runs in-process on the client on purpose (its timings)"},
            "bytes_per_task": {"sent_mean": float(np.mean(bytes_in)) if bytes_in else 0.0,
                               "returned_mean": float(np.mean(bytes_out)) if bytes_out else 0.0,
                               "scene_bundles_total": sum(x["bundle_bytes"] for x in scenes)},
            "critical_path_s": critical, "critical_path_without_barriers_s": ideal, "projected_wall_s": projected,
            "barriers": "each reference render, each scene's stage sections, the stability batch"}


def _probe_section(path: str, res):
    """A stage section's fast-path work: load the scene and render ``full`` through the radiance caches."""
    s = ReportSettings(res=res)
    scene = reference.load_scene(path, res=tuple(res))
    return float(np.asarray(PRCRenderer(scene, s.approx_settings(), s.prc_settings()).render("full").image).mean())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "benchmarks" / "distributed.json"))
    p.add_argument("--scene", type=Path, default=ROOT / "scenes" / "cornell.xml")
    p.add_argument("--res", default="256x256")
    p.add_argument("--spp", type=int, default=2048, help="samples per pixel of the scaling render")
    p.add_argument("--pass-spp", type=int, default=16)
    p.add_argument("--probe-res", default="64x64", help="size at which scale-out task times are measured")
    p.add_argument("--report-res", default="512x512")
    p.add_argument("--skip", nargs="*", default=[], choices=("scaling", "overhead", "scale_out"))
    args = p.parse_args(argv)
    args.scene = args.scene.resolve()
    variant = reference.use_variant()
    parse = parse_resolution
    # A private reference cache (inherited by the workers): every render here is timed, never a cache hit.
    os.environ["MATEDIT_CACHE"] = tempfile.mkdtemp(prefix="matedit-bench-distributed-")
    load0 = os.getloadavg()
    out = {"machine": {**provenance(variant), "cpu_count": os.cpu_count(), "loadavg_before": load0,
                       "contended": True}}
    if "scaling" not in args.skip:
        out["strong_scaling"] = scaling(args, parse(args.res))
    if "overhead" not in args.skip:
        out["overhead_4_passes"] = overhead(args, parse(args.res))
    if "scale_out" not in args.skip:
        out["scale_out"] = scale_out(args, parse(args.probe_res), parse(args.report_res))
        if "strong_scaling" in out:
            sc = out["strong_scaling"]
            model = {str(w): _makespan([sc["workers1_pass_s"]] * sc["passes"], w) for w in (1, 2)}
            out["scale_out"]["model_check"] = {
                "scaling_render_projected_s": model, "scaling_render_measured_s":
                    {"1": sc["workers1_s"], "2": sc["workers2_s"]}}
    out["machine"]["loadavg_after"] = os.getloadavg()
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.output, out)
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
