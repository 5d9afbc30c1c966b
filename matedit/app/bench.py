"""``matedit bench``: performance numbers of both render paths as JSON, comparable between runs.

The measurements here are the one home of "how long does a render take" for the CLI and the report
(:mod:`matedit.app.report` draws its speed-against-accuracy chart from :func:`measure_approx` and
:func:`measure_path_tracing`). They follow DESIGN.md section 2: wall time around a forced evaluation, after
warm-up, with the first run (kernel compilation, or its load from Dr.Jit's disk cache ``~/.drjit``)
reported separately.

================  ===========================================================================================
quantity          meaning
================  ===========================================================================================
``cold_s``        new renderer to first ``full`` image: placement, tracing, shadow maps, splat pairs, every
                  kernel compiled (or loaded from disk) -- what opening a scene in the editor costs
``compile_s``     Dr.Jit's code generation + back-end time of the kernels compiled during the cold run
                  (:class:`matedit.core.timing.StageTimer`; a kernel loaded from the disk cache counts its load)
``warm_s``        a re-render of ``full`` after a BRDF change (``set_material``): re-shade, iterate the
                  bounces, pre-convolve, splat, add the direct light; median of ``warm_runs``. What an edit
                  costs; ``warm_compiled`` must be 0 (no kernel compiled)
``stages``        per stage of the renderer (``gbuffer``, ``shadow_maps``, ``trace_lumitexels``, ...): the
                  first run and the latest run, each with its compile count and time
reference         Mitsuba: first pass (compile) and warm pass times, samples per second
``speedup``       equal-error speedups (:func:`speedups`) of each setting against Mitsuba path tracing, both
                  scored against a converged reference (``--converged-spp``): per edit (path tracing's time
                  over ``warm_s``) and for a first frame (over ``cold_s``), each by relMSE and by FLIP
================  ===========================================================================================

Why both: the editor's loop pays ``warm_s`` per edit, but a user opening a scene (or changing the view)
pays ``cold_s`` once, and path tracing has no cold start to amortise. A speedup of the warm edit alone
flatters the method whenever few edits follow a cold start; the cold one is the honest figure for a single
image. Path tracing is timed after its own compile warm-up (its compile is not counted, which favours it).

``matedit bench --compare OLD.json`` prints ``new / old`` for every entry the two files share, so a change
can be judged against an earlier run on the same machine (the machine of each is printed too).
"""
from __future__ import annotations

import gc
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

import reference
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.settings import ApproxSettings, PRCSettings, ShadowSettings
from matedit.core.errors import UserError
from matedit.core.imageio import read_json, write_json
from matedit.core.metrics import flip, relmse
from matedit.core.provenance import provenance
from matedit.core.timing import count_compiled
from reference.cache import cached_reference
from reference.media import has_media
from reference.render import ReferenceSettings, render_reference
from reference.scene import describe_scene, parse_resolution, scene_hash

from .options import HelpFormatter, int_at_least, positive_float
from .outputs import check_outputs

__all__ = ["ApproxMeasurement", "measure_approx", "measure_path_tracing", "equal_error_speedup", "speedups",
           "flatten_entries", "compare_entries", "log_progress", "release_memory", "add_parser", "run"]

#: Edits cycled through by the warm re-renders (a BRDF change each time, so that nothing is cached).
_WARM_EDITS = (dict(kd=[0.2, 0.3, 0.4]), dict(kd=[0.3, 0.25, 0.2], alpha=60.0), dict(ks=[0.3, 0.3, 0.3]))


def log_progress(msg: str, progress: bool = True) -> None:
    """One progress line on stderr (when ``progress``), as every measuring command writes them."""
    if progress:
        print(msg, file=sys.stderr, flush=True)


@dataclass
class ApproxMeasurement:
    """What :func:`measure_approx` measured: the first image (original BRDFs) and the timings.

    Attributes
    ----------
    image : numpy.ndarray
        HxWx3 float32 ``full`` render with the scene's own materials (finite).
    cold_s, compile_s, warm_s : float
        See the module docstring; ``warm_s`` is the median of ``warm_runs_s``.
    warm_runs_s : list of float
    warm_compiled : list of int
        Kernels compiled during each warm re-render (0 expected).
    stages : dict
        :meth:`approx.prc.PRCRenderer.timings` after the runs.
    stats : dict
        :meth:`approx.prc.PRCRenderer.stats` (cache, pair and iteration counts).
    settings : dict
    """
    image: np.ndarray
    cold_s: float
    compile_s: float
    warm_s: float
    warm_runs_s: list = field(default_factory=list)
    warm_compiled: list = field(default_factory=list)
    stages: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    def asdict(self) -> dict:
        """Everything but the image, for JSON."""
        return {k: getattr(self, k) for k in ("cold_s", "compile_s", "warm_s", "warm_runs_s", "warm_compiled",
                                              "stages", "stats", "settings")}


class _CompileCount:
    """Kernels compiled while a renderer re-renders: those its :class:`~matedit.core.timing.StageTimer` saw in the
    stages that ran, plus those launched outside any timed stage.

    Kernels launched between two timed stages are drained by the next stage's counter and not seen, so this
    is a lower bound; for ``full`` only the final sum and read-back run outside the timers, after the last
    one, and are counted. (:class:`matedit.core.timing.KernelCounter` s nest, so one around ``render`` would
    see every kernel.)
    """

    def __init__(self, timer):
        self.timer = timer
        self.compiled = 0

    def __enter__(self):
        self._runs = {k: v["runs"] for k, v in self.timer.records.items()}
        self._flag = dr.flag(dr.JitFlag.KernelHistory)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()                                   # clear what came before
        return self

    def __exit__(self, *exc):
        outside = count_compiled(dr.kernel_history())[0]
        dr.set_flag(dr.JitFlag.KernelHistory, self._flag)
        inside = sum(v["last_compiled"] for k, v in self.timer.records.items() if v["runs"] > self._runs.get(k, 0))
        self.compiled = int(outside + inside)


def _edit_target(renderer) -> str | int:
    """The object whose BRDF the warm runs change: ``floor`` if there is one, else the first non-null BSDF."""
    names = list(renderer.scene_data.names)
    if "floor" in names:
        return "floor"
    for i, shape in enumerate(renderer.scene_data.shapes):
        bsdf = shape.bsdf()
        if bsdf is not None and not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null):
            return i
    return 0


def measure_approx(scene_path, *, res, approx=None, prc=None, warm_runs: int = 2, scene=None,
                   stage: str = "full") -> ApproxMeasurement:
    """Cold start, first render and warm re-renders after BRDF changes of the PRC fast path.

    Parameters
    ----------
    scene_path : str or Path
    res : (int, int)
        Film size (width, height).
    approx : approx.settings.ApproxSettings, optional
    prc : approx.prc.PRCSettings, optional
    warm_runs : int
        Timed re-renders after the first (untimed) warm-up of the edit path; each follows a BRDF change
        and the last one restores the scene's own materials.
    scene : mitsuba.Scene, optional
        The loaded scene (loaded from ``scene_path`` at ``res`` if None).
    stage : str
        The stage rendered (default ``full``).

    Returns
    -------
    ApproxMeasurement
    """
    if scene is None:
        scene = reference.load_scene(scene_path, res=tuple(res))
    dr.sync_thread()
    t0 = time.perf_counter()
    r = PRCRenderer(scene, approx, prc)
    image = np.asarray(r.render(stage).image, dtype=np.float32)
    dr.sync_thread()
    cold_s = time.perf_counter() - t0
    compile_s = float(sum(v.get("first_compile_s", 0.0) for v in r.timings().values()))
    target = _edit_target(r)
    runs, compiled = [], []
    for i in range(warm_runs + 1):                    # run 0 warms up the edit path itself
        last = i == warm_runs
        if last:
            r.reset_material()
        else:
            r.set_material(target, **_WARM_EDITS[i % len(_WARM_EDITS)])
        with _CompileCount(r.timer) as kernels:
            dr.sync_thread()
            t1 = time.perf_counter()
            r.render(stage)
            dr.sync_thread()
            dt = time.perf_counter() - t1
        if i > 0:
            runs.append(dt)
            compiled.append(kernels.compiled)
    settings = {"approx": r.base.settings.asdict(), "prc": r.prc.asdict()}
    stats = {k: v for k, v in r.stats().items() if k != "changes"}
    return ApproxMeasurement(image=np.nan_to_num(image), cold_s=cold_s, compile_s=compile_s,
                             warm_s=float(np.median(runs)) if runs else float("nan"), warm_runs_s=runs,
                             warm_compiled=compiled, stages=r.timings(), stats=stats, settings=settings)


def measure_path_tracing(scene_path, *, res, reference_image, spp_list=(1, 2, 4, 8, 16, 32, 64, 128, 256),
                         max_total_s: float = 60.0, seed: int = 0, exposure: float = 1.0, stop_below=None,
                         progress: bool = True) -> list[dict]:
    """Mitsuba path tracing (``path``, or ``volpath`` for scenes with media) at rising spp, timed and scored.

    Parameters
    ----------
    scene_path : str or Path
    res : (int, int)
    reference_image : numpy.ndarray
        The converged ``full`` reference the renders are scored against.
    spp_list : sequence of int
        Sample counts, rising.
    max_total_s : float
        Stop once this much render time is spent (the render that crosses it is kept).
    seed : int
        Render ``k`` uses seed ``seed * 7919 + k + 1`` (none equals the reference's passes at small seeds).
    exposure : float
        For FLIP.
    stop_below : dict, optional
        ``{"relmse": x, "flip": y}``: stop once both errors are below these (the approx's errors).

    Returns
    -------
    list of dict
        ``{"spp", "s", "relmse", "flip"}`` per render; ``s`` is wall time after a compile warm-up.
    """
    scene = reference.load_scene(scene_path, res=tuple(res))
    kind = "volpath" if has_media(scene) else "path"
    integrator = mi.load_dict({"type": kind, "max_depth": -1})
    mi.render(scene, integrator=integrator, spp=1, seed=seed * 7919 + 10_000)   # compile (not timed)
    dr.sync_thread()
    curve, total = [], 0.0
    for k, spp in enumerate(spp_list):
        dr.sync_thread()
        t0 = time.perf_counter()
        img = np.array(mi.render(scene, integrator=integrator, spp=int(spp), seed=seed * 7919 + k + 1),
                       dtype=np.float32)[..., :3]
        dr.sync_thread()
        dt = time.perf_counter() - t0
        total += dt
        img = np.where(np.isfinite(img), img, 0.0)
        point = {"spp": int(spp), "s": dt, "relmse": relmse(img, reference_image),
                 "flip": flip(img, reference_image, exposure=exposure)[0]}
        curve.append(point)
        log_progress(f"    {kind} {spp:5d} spp: {dt:6.2f} s, relMSE {point['relmse']:.2e}, FLIP {point['flip']:.3f}",
                     progress)
        if total > max_total_s:
            break
        if stop_below and all(point[m] <= v for m, v in stop_below.items()):
            break
    return curve


def equal_error_speedup(curve: list[dict], target: float, approx_s: float, metric: str) -> dict:
    """Time path tracing needs to reach the approx's error, over the approx's time.

    Interpolates ``log time`` linearly in ``log error`` between the two renders that bracket ``target``
    (error falls about as ``1 / spp`` for relMSE, more slowly for FLIP).

    Returns
    -------
    dict
        ``metric``, ``target``, ``approx_s``, ``path_s`` (None if not reached), ``speedup`` (float or None),
        ``bound`` (``"="`` interpolated, ``">"`` path tracing did not reach the target: the speedup is at least
        the value given, ``"<"`` its first render was already better: at most), ``text`` (for the chart).
    """
    pts = [(p["s"], p[metric]) for p in curve if p[metric] > 0 and p["s"] > 0]
    out = {"metric": metric, "target": float(target), "approx_s": float(approx_s), "path_s": None,
           "speedup": None, "bound": None, "text": "no path-tracing data"}
    if not pts or not (target > 0) or not (approx_s > 0):
        return out
    errs = [e for _, e in pts]
    if errs[0] <= target:
        s = pts[0][0]
        out.update(path_s=s, speedup=s / approx_s, bound="<",
                   text=f"<= {s / approx_s:.2g}x (path tracing's first render is already as good)")
        return out
    for (t_a, e_a), (t_b, e_b) in zip(pts, pts[1:]):
        if e_a > target >= e_b:
            f = (math.log(e_a) - math.log(target)) / max(math.log(e_a) - math.log(e_b), 1e-12)
            s = math.exp(math.log(t_a) + f * (math.log(t_b) - math.log(t_a)))
            out.update(path_s=s, speedup=s / approx_s, bound="=", text=f"{s / approx_s:.3g}x")
            return out
    s = pts[-1][0]
    out.update(path_s=None, speedup=s / approx_s, bound=">",
               text=f"> {s / approx_s:.3g}x (not reached at {curve[-1]['spp']} spp)")
    return out


#: The speedups :func:`speedups` reports: (name, which approx time it divides by).
SPEEDUP_KINDS = (("warm", "warm_s"), ("cold", "cold_s"))
#: The error metrics of the equal-error speedups.
SPEEDUP_METRICS = ("relmse", "flip")


def speedups(curve: list[dict], point: dict) -> dict:
    """Equal-error speedups of one fast-path measurement against a path-tracing curve.

    Parameters
    ----------
    curve : list of dict
        :func:`measure_path_tracing`'s points (``s``, ``relmse``, ``flip``).
    point : dict
        The fast path's ``warm_s`` (re-render after a BRDF change), ``cold_s`` (new renderer to first image,
        cold start and compilation included) and its errors ``relmse`` and ``flip`` against the same
        reference as the curve.

    Returns
    -------
    dict
        ``{"warm": {"relmse": ..., "flip": ...}, "cold": {...}}`` of :func:`equal_error_speedup` results:
        per edit and for a first frame, by each metric (see the module docstring for why both).
    """
    return {kind: {m: equal_error_speedup(curve, point[m], point[key], m) for m in SPEEDUP_METRICS}
            for kind, key in SPEEDUP_KINDS}


def speedup_lines(table: dict) -> list[str]:
    """One line per (kind, metric) of a :func:`speedups` result, for charts and the console."""
    names = {"relmse": "relMSE", "flip": "FLIP"}
    what = {"warm": "per edit (warm)", "cold": "first frame (cold start included)"}
    return [f"equal-{names[m]} speedup, {what[k]}: {table[k][m]['text']}" for k, _ in SPEEDUP_KINDS
            for m in SPEEDUP_METRICS]


# --------------------------------------------------------------------------------------------------------
# matedit bench
# --------------------------------------------------------------------------------------------------------

def _config_name(caches: int, lumitexel: int, shadow: int) -> str:
    return f"caches={caches},lumitexel={lumitexel},shadow={shadow}"


def bench_scene(scene_path: Path, *, res, configs, warm_runs: int, ref_spp: int, seed: int,
                progress: bool = True, converged_spp: int = 0, pt_max_s: float = 300.0) -> dict:
    """Every measurement of one scene (see the module docstring), as nested JSON-able dicts.

    ``converged_spp > 0`` adds the ``speedup`` part: a converged ``full`` reference at that spp (from the
    reference cache, rendered on a miss), each setting's errors against it, path tracing at rising spp (up to
    ``pt_max_s`` seconds of rendering, or until it is as good as every setting) and :func:`speedups`.
    """
    out: dict = {"scene": str(scene_path), "res": list(res), "approx": {}, "direct": {}, "reference": {}}
    images = {}
    for caches, lumitexel, shadow in configs:
        name = _config_name(caches, lumitexel, shadow)
        log_progress(f"  bench {scene_path.name}: approx full, {name}", progress)
        m = measure_approx(scene_path, res=res, warm_runs=warm_runs,
                           approx=ApproxSettings(shadow=ShadowSettings(resolution=shadow)),
                           prc=PRCSettings(caches=caches, seed=seed).with_lumitexel_size(lumitexel))
        out["approx"][name] = m.asdict()
        images[name] = m.image
        release_memory()
    if converged_spp > 0:
        out["speedup"] = _speedup_part(scene_path, res, out["approx"], images, converged_spp, pt_max_s, seed,
                                       progress)

    log_progress(f"  bench {scene_path.name}: approx direct (re-shade after a BRDF change)", progress)
    scene = reference.load_scene(scene_path, res=tuple(res))
    r = ApproxRenderer(scene)
    t0 = time.perf_counter()
    r.render("direct")
    dr.sync_thread()
    first = time.perf_counter() - t0
    runs, compiled = [], []
    target = _edit_target(r)
    for i in range(warm_runs + 1):
        r.set_material(target, **_WARM_EDITS[i % len(_WARM_EDITS)])
        with _CompileCount(r.timer) as kernels:
            t1 = time.perf_counter()
            r.render("direct")
            dr.sync_thread()
            dt = time.perf_counter() - t1
        if i:
            runs.append(dt)
            compiled.append(kernels.compiled)
    out["direct"] = {"cold_s": first, "warm_s": float(np.median(runs)), "warm_runs_s": runs,
                     "warm_compiled": compiled, "stages": r.timings()}
    if has_media(scene):
        log_progress(f"  bench {scene_path.name}: approx translucent", progress)
        t0 = time.perf_counter()
        r.render("translucent")
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        r.reset_material()
        r.render("translucent")
        out["translucent"] = {"cold_s": first, "warm_s": time.perf_counter() - t0,
                              "stages": {k: v for k, v in r.timings().items() if k.startswith("translucent")}}
    del r
    release_memory()

    log_progress(f"  bench {scene_path.name}: reference full, {ref_spp} spp", progress)
    ref = render_reference(scene, "full", ReferenceSettings(spp=ref_spp, seed=seed), progress=False)
    out["reference"] = {"spp": ref.spp, "method": ref.method, **ref.timings}
    return out


def _speedup_part(scene_path, res, approx: dict, images: dict, spp: int, max_s: float, seed: int,
                  progress: bool) -> dict:
    """``bench_scene``'s ``speedup`` part: errors against a converged reference, path tracing, speedups."""
    log_progress(f"  bench {scene_path.name}: converged reference, {spp} spp (cached)", progress)
    ref = cached_reference(scene_path, "full", res=tuple(res), spp=spp, seed=seed, progress=progress)
    errors = {name: {"relmse": relmse(img, ref.image), "flip": flip(img, ref.image)[0]} for name, img in images.items()}
    target = {m: min(e[m] for e in errors.values()) for m in SPEEDUP_METRICS}
    log_progress(f"  bench {scene_path.name}: Mitsuba path tracing to relMSE {target['relmse']:.3g} / "
                 f"FLIP {target['flip']:.3g} (at most {max_s:g} s)", progress)
    top = max(1, int(math.log2(max(spp, 1))))
    curve = measure_path_tracing(scene_path, res=tuple(res), reference_image=ref.image,
                                 spp_list=[2 ** k for k in range(top + 1)], max_total_s=max_s, seed=seed,
                                 stop_below=target, progress=progress)
    configs = {name: {**errors[name], **speedups(curve, {**errors[name], "warm_s": approx[name]["warm_s"],
                                                           "cold_s": approx[name]["cold_s"]})}
               for name in images}
    return {"reference": {"spp": ref.spp, "noise_relmse": ref.noise_relmse}, "path": curve, "configs": configs}


def release_memory() -> None:
    """Free what the last renderer held: Dr.Jit keeps freed blocks in its allocator cache until flushed."""
    gc.collect()
    dr.flush_malloc_cache()


def flatten_entries(result: dict) -> dict[str, float]:
    """The timings of a bench result as ``{"scene/part/name": seconds}`` (what ``--compare`` compares)."""
    flat: dict[str, float] = {}
    for scene in result.get("scenes", []):
        s = Path(scene["scene"]).name + f"@{scene['res'][0]}x{scene['res'][1]}"
        for name, m in scene.get("approx", {}).items():
            for key in ("cold_s", "compile_s", "warm_s"):
                flat[f"{s}/approx[{name}]/full/{key}"] = m[key]
            for stage, rec in m.get("stages", {}).items():
                flat[f"{s}/approx[{name}]/{stage}/first_s"] = rec.get("first_s", 0.0)
                flat[f"{s}/approx[{name}]/{stage}/last_s"] = rec.get("last_s", 0.0)
        for part in ("direct", "translucent"):
            for key in ("cold_s", "warm_s"):
                if key in scene.get(part, {}):
                    flat[f"{s}/approx/{part}/{key}"] = scene[part][key]
        ref = scene.get("reference", {})
        for key in ("first_pass_s", "warm_pass_s", "total_s"):
            if key in ref:
                flat[f"{s}/reference/full/{key}"] = ref[key]
    return flat


def compare_entries(new: dict, old: dict) -> list[tuple[str, float, float, float]]:
    """``(entry, old, new, new / old)`` for every entry both results have (sorted by name)."""
    a, b = flatten_entries(old), flatten_entries(new)
    rows = []
    for k in sorted(set(a) & set(b)):
        ratio = b[k] / a[k] if a[k] > 0 else float("inf") if b[k] > 0 else 1.0
        rows.append((k, a[k], b[k], ratio))
    return rows


def _print_comparison(new: dict, old: dict, old_path) -> None:
    rows = compare_entries(new, old)
    m_old, m_new = old.get("machine", {}), new.get("machine", {})
    print(f"compare with {old_path}: old {m_old.get('device')} ({m_old.get('variant')}, commit "
          f"{str(m_old.get('git_commit'))[:10]}), new {m_new.get('device')} ({m_new.get('variant')}, commit "
          f"{str(m_new.get('git_commit'))[:10]})")
    if m_old.get("device") != m_new.get("device") or m_old.get("variant") != m_new.get("variant"):
        print("  warning: different machine or variant: ratios compare machines, not code")
    if not rows:
        print("  no entry in common (other scenes, resolution or settings?)")
    width = max((len(r[0]) for r in rows), default=10)
    for name, a, b, ratio in rows:
        flag = "  slower" if ratio > 1.2 and a > 0.05 else "  faster" if ratio < 1 / 1.2 and a > 0.05 else ""
        print(f"  {name:<{width}}  {a:9.3f} s -> {b:9.3f} s  x{ratio:6.2f}{flag}")


def add_parser(subparsers):
    """Add ``matedit bench`` to an argparse sub-parser collection; returns its parser."""
    p = subparsers.add_parser(
        "bench", formatter_class=HelpFormatter, help="performance numbers (JSON) of the fast path and Mitsuba",
        description="Measure cold start, compile time and warm re-render after a BRDF change of the fast path "
                    "(per stage and setting), and Mitsuba's throughput, on this machine; write them as JSON. "
                    "--compare OLD.json prints new/old per entry.")
    p.add_argument("scenes", metavar="SCENE", nargs="*", default=["scenes/cornell.xml"],
                   help="scene XML files (default: scenes/cornell.xml)")
    p.add_argument("-o", "--output", default="out/bench.json", metavar="OUT.json", help="JSON output")
    p.add_argument("--res", default=None, metavar="WxH", help="film size (default: each scene's own)")
    p.add_argument("--caches", default=f"4000,{PRCSettings.caches}", help="comma-separated cache counts (one setting each)")
    p.add_argument("--lumitexel", default=str(PRCSettings.lumitexel_size), help="comma-separated lumitexel sizes (8, 16, 32, 64)")
    p.add_argument("--shadow-res", default=str(ShadowSettings.resolution), help="comma-separated shadow-map sizes")
    p.add_argument("--warm-runs", type=int_at_least("--warm-runs", 1), default=3,
                   help="timed re-renders after BRDF changes (median reported)")
    p.add_argument("--ref-spp", type=int_at_least("--ref-spp", 2), default=64,
                   help="samples per pixel of the timed Mitsuba render")
    p.add_argument("--seed", type=int_at_least("--seed", 0), default=0, help="seed of every random choice")
    p.add_argument("--converged-spp", type=int_at_least("--converged-spp", 0), default=4096,
                   help="spp of the converged reference the equal-error speedups are scored against "
                        "(cached; 0 skips the speedups)")
    p.add_argument("--pt-max-s", type=positive_float("--pt-max-s"), default=300.0, metavar="S",
                   help="most seconds of path tracing spent reaching the fast path's error")
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--compare", default=None, metavar="OLD.json", help="print new/old for every shared entry")
    p.add_argument("--overwrite", action="store_true", help="replace OUT.json if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(run=run)
    return p


def _int_list(text: str, option: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"{option} {text}", "takes comma-separated whole numbers", f"write e.g. {option} 4000,12000")
    if not values:
        raise UserError(f"{option} {text}", "is empty", f"give at least one value, e.g. {option} 4000")
    return values


def run(args) -> int:
    """Run ``matedit bench`` with parsed arguments (UserError propagates to the CLI)."""
    out = Path(args.output)
    if out.suffix.lower() != ".json":
        raise UserError(f"-o {out}", "the output must be a .json file", f"write e.g. -o {out.with_suffix('.json')}")
    check_outputs({"json": out}, overwrite=args.overwrite)
    old = read_json(args.compare) if args.compare else None
    if old is not None and "scenes" not in old:
        raise UserError(args.compare, "is not a 'matedit bench' result (no 'scenes')", "give a JSON written by matedit bench")
    res_opt = parse_resolution(args.res) if args.res else None
    caches = _int_list(args.caches, "--caches")
    lumis = _int_list(args.lumitexel, "--lumitexel")
    shadows = _int_list(args.shadow_res, "--shadow-res")
    configs = sorted({(c, n, s) for c in caches for n in lumis for s in shadows})
    for c, n, s in configs:                                   # validate before any work
        PRCSettings(caches=c).with_lumitexel_size(n).validate()
        ShadowSettings(resolution=s).validate()
    scenes = [Path(s) for s in args.scenes]
    for s in scenes:
        describe_scene(s)
    variant = reference.use_variant(args.variant)
    progress = not args.no_progress
    t0 = time.perf_counter()
    result = {"format": 1, "machine": provenance(variant), "args": {k: v for k, v in vars(args).items() if k != "run"},
              "scenes": []}
    for s in scenes:
        if res_opt is None:
            film = reference.load_scene(s).sensors()[0].film().crop_size()
            res = (int(film[0]), int(film[1]))
        else:
            res = res_opt
        rec = bench_scene(s, res=res, configs=configs, warm_runs=args.warm_runs, ref_spp=args.ref_spp,
                          seed=args.seed, progress=progress, converged_spp=args.converged_spp,
                          pt_max_s=args.pt_max_s)
        rec["scene_hash"] = scene_hash(s)
        result["scenes"].append(rec)
    result["total_s"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result, overwrite=True)
    for name, v in flatten_entries(result).items():
        if name.endswith(("/full/warm_s", "/full/cold_s", "/full/compile_s", "direct/warm_s", "reference/full/warm_pass_s")):
            print(f"  {name}: {v:.3f} s")
    for rec in result["scenes"]:
        for name, table in rec.get("speedup", {}).get("configs", {}).items():
            print(f"  {Path(rec['scene']).name} [{name}]: relMSE {table['relmse']:.3g}, FLIP {table['flip']:.3g}")
            for line in speedup_lines(table):
                print(f"    {line}")
    print(f"wrote {out} ({result['total_s']:.0f} s)")
    if old is not None:
        _print_comparison(result, old, args.compare)
    return 0
