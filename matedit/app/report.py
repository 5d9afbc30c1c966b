"""``matedit report SCENE... -o DIR``: one self-contained HTML accuracy report (issue #7).

``DIR/index.html`` opens offline (no network, no JavaScript library; the PNGs lie in ``DIR/img/`` and are
referenced relatively, the charts are inline SVG drawn by :func:`svg_chart`). It holds:
1. **Stages** (DESIGN.md section 4), per scene, every stage it supports: approx | reference | error maps
   (relMSE and FLIP) side by side, an interactive slider / flip comparison, relMSE, FLIP, SSIM and the
   reference's noise floor. ``gbuffer``, ``shadow``, ``direct`` come from :func:`matedit.app.compare.compare_stage`;
   ``indirect1``, ``indirect``, ``full`` from :class:`approx.prc.PRCRenderer`; ``translucent`` from the dipole
   stage; references from :func:`reference.cache.cached_reference`. ``lumitexel`` and ``preconvolved`` are
   compared per texel in their tests, not as images; the report says so.
2. **Speed against accuracy**: FLIP and relMSE against time, log-log, for the fast path at several settings
   (warm re-render after a BRDF change, :func:`matedit.app.bench.measure_approx`) and Mitsuba path tracing at
   rising spp (:func:`matedit.app.bench.measure_path_tracing`), measured in the same run; the equal-error
   speedup is written on the chart.
3. **Stability**: error against alpha, cache count, lumitexel size, shadow-map size and a light close to a
   surface, computed at a small size (:func:`stability_point`) and/or read from benchmark JSON
   (``scripts/bench_prc.py`` ``sweeps``, ``scripts/bench_translucent.py`` ``sweeps``); regimes where the
   approximation fails are marked and explained.
4. **Edits**: for each bundled paint of a scene (``scenes/paint/<scene>_*.json|png``): before, paint, after,
   Mitsuba re-render and ΔE2000 maps (:class:`edit.session.EditSession`, :func:`edit.verify.verify_edit`).

**Incremental.** Every section (one stage of one scene, one speed setting, one stability point, one edit)
is cached in ``DIR/.cache/`` under a hash of its inputs: the scene's content hash
(:func:`reference.scene.scene_hash`), the settings it uses, the Mitsuba variant and versions, and a hash of
the code that computes it (every ``.py`` of ``approx/``, ``reference/``, ``edit/`` and the shared
``matedit`` modules, plus :data:`REPORT_FORMAT`). A re-run recomputes only what changed and rewrites
``index.html``; references are cached on disk by :mod:`reference.cache` as well. ``--recompute`` ignores
the section cache (not the reference cache). Cached timings are those of the run that measured them (the
report says when).
"""
from __future__ import annotations

import copy
import gc
import hashlib
import html
import json
import math
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

import reference
from approx.prc import PRCRenderer
from approx.settings import ApproxSettings, PRCSettings, ShadowSettings
from edit.paint import load_paint, paint_from_arrays, rasterize_strokes
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.verify import verify_edit
from matedit.core.color import display, to_uint8
from matedit.core.errors import UserError
from matedit.core.imageio import atomic_write, json_safe, read_json, read_png, write_json, write_png, write_png_uint8
from matedit.core.metrics import compare, error_map_image, flip, relmse, relmse_map, robust_max
from matedit.core.provenance import provenance
from reference.cache import cached_reference
from reference.render import noise_relmse
from reference.scene import describe_scene, parse_resolution, scene_hash

from .bench import equal_error_speedup, measure_approx, measure_path_tracing
from .options import HelpFormatter, int_at_least, positive_float
from .compare import compare_stage

__all__ = ["ReportSettings", "STAGE_ORDER", "SWEEPS", "svg_chart", "scene_variant", "stability_point",
           "build_report", "add_parser", "run", "REPORT_FORMAT"]

#: Bump when what a section computes changes in this module (the other modules are hashed).
REPORT_FORMAT = 1
#: Marker file of a report folder (a re-run may reuse a folder that has it).
MARKER = ".matedit-report"
_ROOT = Path(__file__).resolve().parents[2]

#: Stages of DESIGN.md section 4, in order; the report renders those with an image ground truth.
STAGE_ORDER = ("gbuffer", "shadow", "direct", "lumitexel", "preconvolved", "indirect1", "indirect", "translucent",
               "full")
_COMPARE = ("gbuffer", "shadow", "direct")
_PRC = ("indirect1", "indirect", "full")
_PER_TEXEL = ("lumitexel", "preconvolved")

STAGE_NOTES = {
    "gbuffer": "primary hits (albedo kd shown; position, normal, object id compared in the table) against "
               "Mitsuba's aov integrator on the same sensor",
    "shadow": "light-weighted shadow-map visibility against exact shadow rays at the same G-buffer samples "
              "(the reference is exact: no noise floor)",
    "direct": "Phong direct light with shadow maps against path tracing with paths of length 2",
    "lumitexel": "per-cache paraboloid maps of incident radiance: compared per texel with Monte Carlo radiance "
                 "in tests/test_lumitexel.py (no image ground truth)",
    "preconvolved": "MIP lookup by exponent: compared per texel with the numerical lobe integral in "
                    "tests/test_preconvolve.py (no image ground truth)",
    "indirect1": "PRC splatting of one-bounce lumitexels against paths of length exactly 3",
    "indirect": "PRC splatting of iterated lumitexels against paths of length >= 3",
    "translucent": "direct light + dipole splatting on the translucent object against volumetric path tracing "
                   "(all light): the opaque surfaces lack their indirect light in this stage, so judge the dipole "
                   "by the rows on the object's pixels",
    "full": "direct + indirect against full path tracing",
}

#: The stability sweeps the report can compute, with their default values (``--stability-sweeps``).
SWEEPS = {
    "alpha": (1, 10, 100, 1000, 10000),
    "caches": (500, 1000, 2000, 6000),
    "lumitexel": (8, 16, 32),
    "shadow": (32, 128, 512, 2048),
    "light": (0.3, 0.1, 0.01, 0.001),
}
_SWEEP_TEXT = {
    "alpha": ("Phong exponent of every glossy material (ks > 0)",
              "A lumitexel resolves lobes down to about one texel: above alpha ~ 1000 the specular lobe is "
              "narrower than a 32x32 paraboloid texel, the pre-convolved MIP chain has no level that sharp and "
              "glossy inter-reflections blur and can lose energy (see the mean ratio). The direct term is exact at "
              "any alpha; near-mirror materials are outside what PRC represents well."),
    "caches": ("number of radiance caches (Poisson placement)",
               "Few caches mean wide splats: indirect light is interpolated over large distances and contact "
               "detail (corners, the shadowed floor under the sphere) washes out; under ~1000 caches some surface "
               "samples lie outside every cache's validity zone and are filled from the nearest cache."),
    "lumitexel": ("texels per side of each lumitexel",
                  "8x8 maps alias the incident radiance: a bright wall is a handful of texels, glossy "
                  "reflections of it are blocky and energy is misplaced between texels."),
    "shadow": ("texels per side of each shadow-map face",
               "Coarse shadow maps blur and shift shadow edges (PCF over large texels) and bias contact "
               "shadows; the lumitexels' direct light uses the same maps, so the error also enters indirect light."),
    "light": ("distance of the point light to the surface above it (scene units)",
              "A light almost touching a surface makes an irradiance peak I/d^2 far smaller than a cache spacing "
              "and than a lumitexel texel: the hot spot reflects a large share of the light's power into the "
              "room, and caches near it see the peak or miss it, so that indirect light is underestimated (at "
              "32x32 and d = 1e-3 the fast path's mean is about 2/3 of a 1024-spp reference). The path-traced "
              "reference is heavy-tailed there (fireflies): at low spp it reads too dark and its noise estimate "
              "is too optimistic, so its relMSE is dominated by its own outliers. "
              "Outputs must stay finite and non-negative (tests/test_report.py locks this in)."),
}
#: A stability point *fails* when its relMSE exceeds this many times the sweep's baseline (the scene's own
#: settings) or its mean brightness is off by more than this factor; *degrades* past the milder pair.
FAIL_RELMSE_FACTOR, FAIL_MEAN_FACTOR = 10.0, 2.0
DEGRADE_RELMSE_FACTOR, DEGRADE_MEAN_FACTOR = 2.0, 1.25


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReportSettings:
    """Everything a report depends on besides its scenes (defaults sized for 3 scenes at 256x256 in <= 15
    minutes with cached references; see the README).

    Attributes
    ----------
    res : (int, int)
        Film size of the stage comparisons, the speed chart and the edits.
    ref_spp : int
        Samples per pixel of the cached references (stages, speed chart).
    stages : tuple of str or None
        Stages to show (None: every stage each scene supports).
    caches, lumitexel_size, shadow_res : int
        The fast path's settings for the stages and edits (the speed chart varies them).
    exposure : float
        Display exposure of the images, SSIM and FLIP.
    seed : int
        Seed of every random choice (cache placement, references, path tracing, edits).
    variant : str or None
    speed : bool
        Draw the speed-against-accuracy chart (on ``speed_scene``, default the first scene).
    speed_caches, speed_lumitexel, speed_shadow : tuple of int
        Settings of the chart, each varied alone (see :func:`speed_configs`).
    speed_base_caches : int
        Cache count of the chart's lumitexel and shadow-map variations.
    pt_max_s : float
        Path tracing's time budget on the chart (rising spp until spent or below every approx error).
    pt_max_spp : int
    warm_runs : int
        Timed warm re-renders per setting (median).
    stability : bool
    stability_sweeps : tuple of (str, tuple)
        Sweeps to compute, ``(name, values)``; names from :data:`SWEEPS`.
    stability_res, stability_spp, stability_caches : int
        Film size (square), reference spp and base cache count of the computed sweeps.
    sweep_files : tuple of str
        Benchmark JSON files whose sweeps are charted too.
    edits : bool
    edit_spp : int
        Samples per pixel of the Mitsuba re-render of each edit.
    edit_mode : str, optional
        ``direct``, ``indirect`` or ``auto`` (as ``matedit edit --mode``) for every paint; default each
        paint's own mode (:func:`paint_mode`).
    """
    res: tuple = (256, 256)
    ref_spp: int = 1024
    stages: tuple | None = None
    caches: int = 12000
    lumitexel_size: int = 32
    shadow_res: int = 256
    exposure: float = 1.0
    seed: int = 0
    variant: str | None = None
    speed: bool = True
    speed_scene: str | None = None
    speed_caches: tuple = (1000, 4000, 12000)
    speed_lumitexel: tuple = (16, 32)
    speed_shadow: tuple = (512, 1024, 2048)
    speed_base_caches: int = 4000
    pt_max_s: float = 60.0
    pt_max_spp: int = 1024
    warm_runs: int = 2
    stability: bool = True
    stability_sweeps: tuple = tuple(SWEEPS.items())
    stability_res: int = 48
    stability_spp: int = 256
    stability_caches: int = 2000
    sweep_files: tuple = ()
    edits: bool = True
    edit_spp: int = 256
    edit_mode: str | None = None

    def approx_settings(self, shadow_res: int | None = None):
        return ApproxSettings(shadow=ShadowSettings(resolution=int(shadow_res or self.shadow_res))).validate()

    def prc_settings(self, caches: int | None = None, lumitexel: int | None = None):
        n = int(lumitexel or self.lumitexel_size)
        return PRCSettings(caches=int(caches or self.caches), lumitexel_size=n, bounce_size=min(16, n),
                           seed=self.seed).validate()

    def validate(self) -> "ReportSettings":
        """Raise :class:`UserError` for a bad setting (before any work)."""
        if self.ref_spp < 2 or self.stability_spp < 2 or self.edit_spp < 2:
            raise UserError("--ref-spp/--stability-spp/--edit-spp", "a reference needs at least 2 samples per "
                            "pixel (its noise estimate compares two halves)", "use 2 or more")
        if self.stages is not None:
            for s in self.stages:
                if s not in STAGE_ORDER:
                    raise UserError(f"--stages {s}", "unknown stage", f"use some of {', '.join(STAGE_ORDER)}")
        self.prc_settings()
        for c in self.speed_caches:
            self.prc_settings(caches=c)
        for n in self.speed_lumitexel:
            self.prc_settings(lumitexel=n)
        self.prc_settings(caches=self.stability_caches)
        self.prc_settings(caches=self.speed_base_caches)
        for s in (self.shadow_res, *self.speed_shadow):
            ShadowSettings(resolution=int(s)).validate()
        for name, values in self.stability_sweeps:
            if name not in SWEEPS:
                raise UserError(f"--stability-sweeps {name}", "unknown sweep", f"use some of {', '.join(SWEEPS)}")
            for v in values:
                if name == "caches":
                    self.prc_settings(caches=int(v))
                elif name == "lumitexel":
                    self.prc_settings(lumitexel=int(v))
                elif name == "shadow":
                    ShadowSettings(resolution=int(v)).validate()
                elif not v > 0:
                    raise UserError(f"--stability-sweeps {name}:{v}", "values must be > 0", "give positive values")
        if self.edit_mode not in (None, "direct", "indirect", "auto"):
            raise UserError(f"--edit-mode {self.edit_mode}", "unknown mode", "use direct, indirect or auto")
        if min(self.res) < 8 or self.stability_res < 8:
            raise UserError(f"--res {self.res[0]}x{self.res[1]}", "images must be at least 8x8 (SSIM's window)",
                            "use e.g. --res 64x64")
        return self


# --------------------------------------------------------------------------------------------------------
# Section cache: DIR/.cache/<key>.json, images in DIR/img/<key>/
# --------------------------------------------------------------------------------------------------------

_CODE_HASH: str | None = None


def code_hash() -> str:
    """Hash of the code the sections' results depend on (every ``.py`` of approx/, reference/, edit/ and the
    shared matedit modules) and :data:`REPORT_FORMAT`."""
    global _CODE_HASH
    if _CODE_HASH is None:
        h = hashlib.sha256(f"report-format-{REPORT_FORMAT}".encode())
        files = [p for d in ("approx", "reference", "edit", "matedit/core") for p in sorted((_ROOT / d).glob("*.py"))]
        files += [_ROOT / "matedit" / "app" / f"{m}.py" for m in ("compare", "bench")]
        for p in files:
            if p.is_file():
                h.update(p.relative_to(_ROOT).as_posix().encode())
                h.update(p.read_bytes())
        _CODE_HASH = h.hexdigest()[:16]
    return _CODE_HASH


class ImageSink:
    """Writes a section's PNGs into ``DIR/img/<key>/`` and returns their paths relative to ``DIR``."""

    def __init__(self, out_dir: Path, key: str, exposure: float):
        self.out_dir, self.key, self.exposure = out_dir, key, exposure
        self.folder = out_dir / "img" / key
        self.files: list[str] = []

    def _path(self, name: str) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        return self.folder / f"{name}.png"

    def radiance(self, name: str, image) -> str:
        """Write linear radiance through the display transform."""
        write_png(self._path(name), np.nan_to_num(np.asarray(image, dtype=np.float32)), exposure=self.exposure)
        return self._rel(name)

    def uint8(self, name: str, image) -> str:
        write_png_uint8(self._path(name), image)
        return self._rel(name)

    def error(self, name: str, err, vmax: float) -> str:
        """An error map through :func:`matedit.core.metrics.error_map_image`."""
        return self.uint8(name, error_map_image(np.nan_to_num(err), vmax=vmax))

    def _rel(self, name: str) -> str:
        rel = f"img/{self.key}/{name}.png"
        self.files.append(rel)
        return rel


class SectionCache:
    """The results of a report's sections, keyed by a hash of their inputs (module docstring)."""

    def __init__(self, out_dir: Path, *, recompute: bool, progress: bool, exposure: float):
        self.out_dir, self.recompute, self.progress, self.exposure = out_dir, recompute, progress, exposure
        self.folder = out_dir / ".cache"
        self.used: set[str] = set()
        self.hits = self.misses = 0

    @staticmethod
    def key(inputs: dict) -> str:
        full = {**inputs, "code": code_hash(), "mitsuba": mi.__version__, "variant": mi.variant()}
        return hashlib.sha256(json.dumps(full, sort_keys=True, default=str).encode()).hexdigest()[:20]

    def get_or_compute(self, label: str, inputs: dict, compute) -> dict:
        """The cached result of ``inputs`` or ``compute(sink)`` (stored); ``label`` is for progress lines."""
        key = self.key(inputs)
        self.used.add(key)
        path = self.folder / f"{key}.json"
        if not self.recompute and path.is_file():
            try:
                data = json.loads(path.read_text())
                if all((self.out_dir / f).is_file() for f in data.get("_files", [])):
                    self.hits += 1
                    _log(f"[report] {label}: cached", self.progress)
                    return data
            except (OSError, ValueError):
                pass
        t0 = time.perf_counter()
        _log(f"[report] {label} ...", self.progress)
        sink = ImageSink(self.out_dir, key, self.exposure)
        data = compute(sink)
        data = json_safe({**data, "_files": sink.files, "_computed_s": time.perf_counter() - t0,
                          "_computed_at": time.strftime("%Y-%m-%d %H:%M:%S"), "_key": key})
        self.folder.mkdir(parents=True, exist_ok=True)
        write_json(path, data)
        self.misses += 1
        _log(f"[report] {label}: {data['_computed_s']:.1f} s", self.progress)
        return data


# --------------------------------------------------------------------------------------------------------
# Stage sections
# --------------------------------------------------------------------------------------------------------

def _has_medium(scene_path) -> bool:
    return any(n.tag == "medium" for n in describe_scene(scene_path).root.iter())


def supported_stages(scene_path) -> list[str]:
    """Stages of :data:`STAGE_ORDER` the report shows for a scene (``translucent`` needs a medium)."""
    media = _has_medium(scene_path)
    return [s for s in STAGE_ORDER if s != "translucent" or media]


def _stage_record(sink: ImageSink, stage: str, approx, ref, *, exposure: float, noise: float, extra=None,
                  mask=None) -> dict:
    """Images (approx, reference, relMSE map, FLIP map) and metrics of one stage."""
    approx = np.nan_to_num(np.asarray(approx, dtype=np.float32))
    ref = np.nan_to_num(np.asarray(ref, dtype=np.float32))
    metrics = compare(approx, ref, exposure=exposure)
    err = relmse_map(approx, ref)
    vmax = robust_max(err)
    fmean, fmap = flip(approx, ref, exposure=exposure)
    rec = {
        "stage": stage, "metrics": metrics, "noise_floor_relmse": float(noise),
        "converged": bool(noise < 0.1 * metrics["relmse"]) if metrics["relmse"] > 0 else True,
        "error_vmax": vmax, "mean_ratio": float(approx.mean() / max(float(ref.mean()), 1e-12)),
        "finite": bool(np.isfinite(approx).all()), "min": float(approx.min()),
        "images": {"approx": sink.radiance("approx", approx), "reference": sink.radiance("reference", ref),
                   "error": sink.error("error", err, vmax), "flip": sink.error("flip", fmap, 1.0)},
        **(extra or {}),
    }
    if mask is not None and mask.any():
        rec["masked"] = {"relmse": relmse(approx, ref, mask=mask), "flip": flip(approx, ref, mask=mask)[0],
                         "pixels": int(mask.sum())}
    return rec


class _SceneContext:
    """One scene of the report: its loaded scene and PRC renderer, built on first use."""

    def __init__(self, path: Path, settings: ReportSettings):
        self.path, self.settings = path, settings
        self._renderer = None
        self.hash = None

    def renderer(self):
        if self._renderer is None:
            s = self.settings
            scene = reference.load_scene(self.path, res=tuple(s.res))
            self._renderer = PRCRenderer(scene, s.approx_settings(), s.prc_settings())
        return self._renderer

    def close(self) -> None:
        self._renderer = None
        _release()


def _release() -> None:
    gc.collect()
    dr.flush_malloc_cache()


def _stage_section(ctx: _SceneContext, stage: str, sink: ImageSink, progress: bool) -> dict:
    s = ctx.settings
    if stage in _COMPARE:
        # The G-buffer reference is an AOV render (not cached): its noise lies on edges only, 64 spp suffice.
        spp = min(s.ref_spp, 64) if stage == "gbuffer" else s.ref_spp
        t0 = time.perf_counter()
        c = compare_stage(ctx.path, stage, res=tuple(s.res), approx_settings=s.approx_settings(), ref_spp=spp,
                          seed=s.seed, variant=s.variant, exposure=s.exposure, progress=progress)
        m = c.metrics
        extra = {k: m[k] for k in ("shadow_disagreement", "away_from_shadow_edges", "away_from_all_edges", "gbuffer")
                 if k in m}
        extra.update(reference=m["reference"], ref_spp=spp, approx_s=m["timings"]["approx_s"],
                     total_s=time.perf_counter() - t0)
        return _stage_record(sink, stage, c.approx, c.reference, exposure=s.exposure,
                             noise=m["noise_floor_relmse"], extra=extra)

    ref = cached_reference(ctx.path, stage, res=tuple(s.res), spp=s.ref_spp, seed=s.seed, variant=s.variant,
                           progress=progress)
    r = ctx.renderer()
    t0 = time.perf_counter()
    result = r.render(stage)
    approx_s = time.perf_counter() - t0
    extra = {"reference": {"method": ref.method, "spp": ref.spp, "timings": ref.timings},
             "approx_s": approx_s, "approx_settings": {"prc": r.prc.asdict(), **r.base.settings.asdict()}}
    mask = None
    if "translucent_mask" in result.channels:               # translucent, and full on a scene with a medium
        mask = np.asarray(result.channels["translucent_mask"]) > 0.999
        if mask.any():
            m3 = np.repeat(mask[..., None], 3, axis=2)
            extra["masked_noise_relmse"] = noise_relmse(ref.half_a[m3], ref.half_b[m3], ref.image[m3],
                                                        spp_a=ref.half_spp[0], spp_b=ref.half_spp[1])
    if stage in _PRC:
        extra["prc_stats"] = {k: v for k, v in r.stats().items() if k != "changes"}
    return _stage_record(sink, stage, result.image, ref.image, exposure=s.exposure, noise=ref.noise_relmse,
                         extra=extra, mask=mask)


# --------------------------------------------------------------------------------------------------------
# Speed against accuracy
# --------------------------------------------------------------------------------------------------------

def speed_configs(s: ReportSettings) -> list[tuple[int, int, int]]:
    """(caches, lumitexel size, shadow-map size) of the chart: the report's own setting first, then each of
    cache count (around the report's lumitexel and shadow sizes), lumitexel size and shadow-map size (around
    ``speed_base_caches`` caches, so that the chart fits the time budget) varied alone."""
    own = (s.caches, s.lumitexel_size, s.shadow_res)
    base = s.speed_base_caches
    cfg = [own] + [(c, own[1], own[2]) for c in s.speed_caches] + [(base, n, own[2]) for n in s.speed_lumitexel]
    cfg += [(base, own[1], r) for r in s.speed_shadow]
    return list(dict.fromkeys(cfg))


def _speed_point(scene_path, s: ReportSettings, cfg, ref_image, warm_runs: int) -> dict:
    caches, lumi, shadow = cfg
    m = measure_approx(scene_path, res=tuple(s.res), approx=s.approx_settings(shadow),
                       prc=s.prc_settings(caches=caches, lumitexel=lumi), warm_runs=warm_runs)
    out = {"config": {"caches": caches, "lumitexel": lumi, "shadow": shadow}, **m.asdict(),
           "relmse": relmse(m.image, ref_image), "flip": flip(m.image, ref_image, exposure=s.exposure)[0]}
    _release()
    return out


def _speed_sections(cache: SectionCache, scene_path: Path, shash: str, s: ReportSettings, progress: bool) -> dict:
    ref = cached_reference(scene_path, "full", res=tuple(s.res), spp=s.ref_spp, seed=s.seed, variant=s.variant,
                           progress=progress)
    common = {"scene_hash": shash, "res": list(s.res), "ref_spp": s.ref_spp, "seed": s.seed, "exposure": s.exposure}
    points = []
    for cfg in speed_configs(s):
        label = f"speed {scene_path.name}: approx caches={cfg[0]} lumitexel={cfg[1]} shadow={cfg[2]}"
        points.append(cache.get_or_compute(label, {"section": "speed_approx", **common, "config": cfg,
                                                   "warm_runs": s.warm_runs},
                                           lambda sink, cfg=cfg: _speed_point(scene_path, s, cfg, ref.image,
                                                                              s.warm_runs)))
    target = {"relmse": min(p["relmse"] for p in points), "flip": min(p["flip"] for p in points)}
    spp_list = [2 ** k for k in range(int(math.log2(s.pt_max_spp)) + 1)]
    rounded = {k: float(f"{v:.3g}") for k, v in target.items()}
    pt = cache.get_or_compute(
        f"speed {scene_path.name}: Mitsuba path tracing, 1..{spp_list[-1]} spp",
        {"section": "speed_path", **common, "spp": spp_list, "max_s": s.pt_max_s, "stop": rounded},
        lambda sink: {"curve": measure_path_tracing(scene_path, res=tuple(s.res), reference_image=ref.image,
                                                    spp_list=spp_list, max_total_s=s.pt_max_s, seed=s.seed,
                                                    exposure=s.exposure, stop_below=rounded, progress=progress)})
    default = points[0]
    speedups = {m: equal_error_speedup(pt["curve"], default[m], default["warm_s"], m) for m in ("relmse", "flip")}
    return {"scene": str(scene_path), "points": points, "path": pt["curve"], "speedup": speedups,
            "reference": {"spp": ref.spp, "noise_relmse": ref.noise_relmse}, "res": list(s.res)}


# --------------------------------------------------------------------------------------------------------
# Stability
# --------------------------------------------------------------------------------------------------------

def _point_light(root):
    """The first point emitter's ``<point name="position">`` node of a scene tree, or None."""
    for node in root.iter():
        if node.tag == "emitter" and node.get("type") == "point":
            pos = node.props("point").get("position")
            if pos is not None:
                return pos
    return None


def scene_variant(scene_path, folder, *, alpha: float | None = None, light_distance: float | None = None) -> Path:
    """A copy of a scene with every glossy exponent set to ``alpha`` and/or its point light moved up to
    ``light_distance`` from the surface above it; asset paths made absolute.

    Parameters
    ----------
    scene_path : str or Path
    folder : str or Path
        Where to write the copy (created); its name encodes the change.
    alpha : float, optional
        New ``alpha`` of every ``phong`` BSDF whose ``ks`` is not zero.
    light_distance : float, optional
        The first point light is moved along +y (up) so that the nearest surface in that direction is this
        far; a scene without a point light given as ``<point name="position">``, or with nothing above it,
        is refused.

    Returns
    -------
    Path
        The new scene file (deterministic content, so its reference cache entry is reused across runs).
    """
    desc = describe_scene(scene_path)
    root = copy.deepcopy(desc.root)
    src = Path(desc.path).parent
    for node in root.iter():
        if node.tag == "string" and node.get("name") == "filename":
            node.attrib["value"] = (src / node.get("value")).resolve().as_posix()
    tag = []
    if alpha is not None:
        for node in root.iter():
            if node.tag == "bsdf" and node.get("type") == "phong":
                props = node.props()
                ks = props.get("ks")
                if ks is not None and ks.get("value") and all(float(v) == 0 for v in ks.get("value").replace(",", " ").split()):
                    continue
                if "alpha" in props:
                    props["alpha"].attrib["value"] = f"{alpha:g}"
        tag.append(f"alpha{alpha:g}")
    if light_distance is not None:
        pos = _point_light(root)
        if pos is None:
            raise UserError(scene_path, "the light sweep needs a point light with <point name=\"position\">",
                            "leave 'light' out of --stability-sweeps for this scene")
        p = np.array([float(pos.get(k, 0.0)) for k in ("x", "y", "z")])
        up = _distance_up(scene_path, p)
        if up is None:
            raise UserError(scene_path, "nothing lies above the point light, so it cannot be moved close to a surface",
                            "leave 'light' out of --stability-sweeps for this scene")
        pos.attrib["y"] = repr(float(p[1] + up - light_distance))
        tag.append(f"light{light_distance:g}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{Path(scene_path).stem}_{'_'.join(tag) or 'copy'}.xml"
    text = root.to_xml() + "\n"
    if not out.is_file() or out.read_text() != text:
        with atomic_write(out) as tmp:
            Path(tmp).write_text(text)
    return out


def _distance_up(scene_path, p) -> float | None:
    """Distance from ``p`` to the nearest surface along +y, by a Mitsuba ray."""
    scene = reference.load_scene(scene_path, res=(8, 8))
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*(float(v) for v in p)), mi.Vector3f(0, 1, 0)))
    t = float(np.asarray(si.t)[0])
    return t if np.isfinite(t) and si.is_valid()[0] else None


def stability_point(scene_path, *, res: int, ref_spp: int, caches: int = 2000, lumitexel: int = 32,
                    shadow: int = 256, seed: int = 0, variant: str | None = None, exposure: float = 1.0,
                    progress: bool = False) -> dict:
    """The fast path's ``full`` stage against its reference at a small size, with robustness checks.

    Returns
    -------
    dict
        ``relmse``, ``flip``, ``mean_ratio`` (approx mean / reference mean), ``finite``, ``min`` (smallest
        pixel value), ``max``, ``black_surface_fraction``, ``ref_noise_relmse``, ``render_s``, and ``image`` /
        ``reference`` (numpy arrays, dropped before caching).
    """
    ref = cached_reference(scene_path, "full", res=(res, res), spp=ref_spp, seed=seed, variant=variant,
                           progress=progress)
    scene = reference.load_scene(scene_path, res=(res, res))
    r = PRCRenderer(scene, ApproxSettings(shadow=ShadowSettings(resolution=int(shadow))),
                    PRCSettings(caches=int(caches), lumitexel_size=int(lumitexel), bounce_size=min(16, int(lumitexel)),
                                seed=seed))
    t0 = time.perf_counter()
    raw = np.asarray(r.render("full").image, dtype=np.float32)
    dt = time.perf_counter() - t0
    gb = r.base.gbuffer()
    surface = gb.resolve(gb.points.valid) > 0.5
    finite = bool(np.isfinite(raw).all())
    img = np.nan_to_num(raw, nan=0.0, posinf=0.0, neginf=0.0)
    out = {"relmse": relmse(img, ref.image), "flip": flip(img, ref.image, exposure=exposure)[0],
           "mean_ratio": float(img.mean() / max(float(ref.image.mean()), 1e-12)), "finite": finite,
           "min": float(img.min()), "max": float(img.max()), "mean": float(img.mean()),
           "ref_mean": float(ref.image.mean()),
           "black_surface_fraction": float((img.sum(axis=-1)[surface] <= 0).mean()) if surface.any() else 0.0,
           "ref_noise_relmse": float(ref.noise_relmse), "render_s": dt, "image": img, "reference": ref.image,
           "stats": {k: v for k, v in r.stats().items() if k != "changes"}}
    del r
    _release()
    return out


def _classify(points: list[dict], base: dict | None) -> None:
    """Mark each point ``ok`` / ``degraded`` / ``fails`` against the baseline (module constants)."""
    for p in points:
        if not p.get("finite", True) or p.get("min", 0.0) < 0:
            p["status"] = "fails"
            continue
        if base is None:
            p["status"] = "ok"
            continue
        ratio = max(p["mean_ratio"], 1e-12)
        off = max(ratio, 1 / ratio)
        rel = p["relmse"] / max(base["relmse"], 1e-12)
        p["relmse_vs_base"] = rel
        p["status"] = ("fails" if rel > FAIL_RELMSE_FACTOR or off > FAIL_MEAN_FACTOR else
                       "degraded" if rel > DEGRADE_RELMSE_FACTOR or off > DEGRADE_MEAN_FACTOR else "ok")


def _stability_sections(cache: SectionCache, scene_path: Path, s: ReportSettings, work: Path, progress: bool) -> list:
    sweeps = []
    base_kw = {"caches": s.stability_caches, "lumitexel": s.lumitexel_size, "shadow": s.shadow_res}
    for name, values in s.stability_sweeps:
        points = []
        for v in values:
            kw, path = dict(base_kw), scene_path
            if name == "alpha":
                path = scene_variant(scene_path, work, alpha=float(v))
            elif name == "light":
                path = scene_variant(scene_path, work, light_distance=float(v))
            else:
                kw[{"caches": "caches", "lumitexel": "lumitexel", "shadow": "shadow"}[name]] = int(v)
            inputs = {"section": "stability", "scene_hash": scene_hash(path), "res": s.stability_res,
                      "ref_spp": s.stability_spp, "seed": s.seed, **kw}

            def compute(sink, path=path, kw=kw):
                p = stability_point(path, res=s.stability_res, ref_spp=s.stability_spp, seed=s.seed,
                                    variant=s.variant, exposure=s.exposure, progress=progress, **kw)
                img, ref = p.pop("image"), p.pop("reference")
                p["images"] = {"approx": sink.radiance("approx", img), "reference": sink.radiance("reference", ref)}
                return p
            p = cache.get_or_compute(f"stability {scene_path.name}: {name} = {v}", inputs, compute)
            points.append({**p, "value": v})
        base = _sweep_baseline(name, points, scene_path, s)
        _classify(points, base)
        sweeps.append({"name": name, "points": points, "baseline_value": base["value"] if base else None})
    return sweeps


def _sweep_baseline(name: str, points: list[dict], scene_path: Path, s: ReportSettings) -> dict | None:
    """The point of a sweep with the scene's own settings (or the closest to them)."""
    own = {"caches": s.stability_caches, "lumitexel": s.lumitexel_size, "shadow": s.shadow_res}
    if name in own:
        match = [p for p in points if int(p["value"]) == own[name]]
        return match[0] if match else None
    if name == "light":                       # the farthest light is the most benign
        return max(points, key=lambda p: p["value"]) if points else None
    if name == "alpha" and points:            # closest to the median exponent of the scene's glossy materials
        own_alpha = float(np.median(_glossy_alphas(scene_path) or [100.0]))
        return min(points, key=lambda p: abs(math.log(p["value"] / own_alpha)))
    return None


def _glossy_alphas(scene_path) -> list[float]:
    """Constant ``alpha`` of every ``phong`` BSDF with non-zero ``ks`` in a scene's XML."""
    out = []
    for node in describe_scene(scene_path).root.iter():
        if node.tag == "bsdf" and node.get("type") == "phong":
            props = node.props()
            ks, alpha = props.get("ks"), props.get("alpha")
            if alpha is None or alpha.get("value") is None:
                continue
            if ks is not None and ks.get("value") and not any(float(v) for v in ks.get("value").replace(",", " ").split()):
                continue
            out.append(float(alpha.get("value")))
    return out


def read_sweep_file(path) -> dict:
    """Sweeps from a benchmark JSON: ``scripts/bench_prc.py`` (``sweeps``: alpha, caches, lumitexel_size) or
    ``scripts/bench_translucent.py`` (``sweeps``: thickness, albedo).

    Returns
    -------
    dict
        ``{"file", "kind": "prc" | "translucent", "sweeps": {...}}``.

    Raises
    ------
    UserError
        A missing file, bad JSON or a JSON without recognised sweeps.
    """
    data = read_json(path)
    sw = data.get("sweeps") if isinstance(data, dict) else None
    if isinstance(sw, dict) and any(isinstance(sw.get(k), list) and sw[k] for k in ("alpha", "caches", "lumitexel_size")):
        return {"file": str(path), "kind": "prc", "sweeps": sw}
    if isinstance(sw, dict) and any(isinstance(sw.get(k), list) and sw[k] for k in ("thickness", "albedo")):
        return {"file": str(path), "kind": "translucent", "sweeps": sw}
    raise UserError(path, "holds no sweeps this report knows (a 'sweeps' object with alpha/caches/lumitexel_size "
                    "or thickness/albedo lists)", "give the JSON of scripts/bench_prc.py or scripts/bench_translucent.py")


# --------------------------------------------------------------------------------------------------------
# Edits
# --------------------------------------------------------------------------------------------------------

def bundled_paints(scene_path) -> list[Path]:
    """Paint files of ``scenes/paint/`` for a scene: ``<scene stem>_*.json`` or ``.png``."""
    folder = _ROOT / "scenes" / "paint"
    stem = Path(scene_path).stem
    return sorted(p for p in folder.glob(f"{stem}_*") if p.suffix.lower() in (".json", ".png")
                  and p.name != PAINT_MODES)


#: Beside the paint files: the edit mode each bundled paint is meant for (``{"file.json": "indirect"}``).
PAINT_MODES = "modes.json"


def paint_mode(paint_path, override: str | None = None) -> str:
    """The mode to edit with: ``override`` if given, else the paint's own (``scenes/paint/modes.json``),
    else ``direct``."""
    if override:
        return override
    table = Path(paint_path).parent / PAINT_MODES
    if table.is_file():
        modes = json.loads(table.read_text())
        mode = modes.get(Path(paint_path).name)
        if mode in ("direct", "indirect", "auto"):
            return mode
    return "direct"


def _scaled_paint(paint_path: Path, res, native, exposure: float):
    """A paint made for the scene's own film size, brought to ``res`` (strokes scaled; images resampled)."""
    w, h = res
    if tuple(native) == tuple(res):
        return load_paint(paint_path, width=w, height=h, exposure=exposure)
    sx, sy = w / native[0], h / native[1]
    if paint_path.suffix.lower() == ".json":
        strokes = json.loads(paint_path.read_text())
        if isinstance(strokes, dict):
            strokes = strokes.get("strokes", strokes)
        scaled = [{**st, "points": [[x * sx, y * sy] for x, y in st["points"]], "radius": st["radius"] * min(sx, sy)}
                  for st in strokes]
        mask, srgb = rasterize_strokes(scaled, w, h, where=str(paint_path))
        return paint_from_arrays(mask, srgb, source=str(paint_path), exposure=exposure, strokes=len(scaled))
    img = read_png(paint_path)
    rows = np.minimum((np.arange(h) + 0.5) / sy, img.shape[0] - 1).astype(int)
    cols = np.minimum((np.arange(w) + 0.5) / sx, img.shape[1] - 1).astype(int)
    img = img[rows][:, cols]
    return paint_from_arrays(img[..., 3] > 0, img[..., :3], source=str(paint_path), exposure=exposure)


class _EditContext:
    """One scene's :class:`edit.session.EditSession`, opened on first use and reset between paints."""

    def __init__(self, scene_path: Path, s: ReportSettings):
        self.scene_path, self.settings, self._session = scene_path, s, None

    def session(self):
        s = self.settings
        if self._session is None:
            self._session = EditSession(self.scene_path, res=tuple(s.res), caches=s.caches, seed=s.seed,
                                        exposure=s.exposure, settings=s.approx_settings(), prc=s.prc_settings())
        else:
            self._session.reset()
        return self._session

    def close(self) -> None:
        self._session = None
        _release()


def _edit_section(ctx: _EditContext, paint_path: Path, mode: str, work: Path, sink: ImageSink,
                  progress: bool) -> dict:
    scene_path, s = ctx.scene_path, ctx.settings
    film = reference.load_scene(scene_path).sensors()[0].film().crop_size()
    paint = _scaled_paint(paint_path, tuple(s.res), (int(film[0]), int(film[1])), s.exposure)
    session = ctx.session()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = session.apply_paint(paint, mode=mode, refine=2)
    folder = work / f"edit_{sink.key}"
    folder.mkdir(parents=True, exist_ok=True)
    maps = {session.names[o]: m for o, m in session.maps.items()}
    shapes = {session.names[o]: session.scene_data.shapes[o] for o in session.maps}
    edited = write_edited_scene(session.description, maps, shapes, folder)
    gb = session.gbuffer
    coverage = gb.resolve(gb.points.valid)
    image, metrics, dmaps = verify_edit(edited, paint, result.before, result.after, res=tuple(s.res),
                                        spp=s.edit_spp, seed=s.seed, exposure=s.exposure, coverage=coverage,
                                        progress=progress)
    before_disp = display(np.nan_to_num(result.before), exposure=s.exposure)
    overlay = np.where(paint.mask[..., None], paint.srgb, 0.35 * before_disp)
    images = {"before": sink.radiance("before", result.before), "paint": sink.uint8("paint", to_uint8(overlay)),
              "after": sink.radiance("after", result.after), "mitsuba": sink.radiance("mitsuba", image),
              "delta_e_approx": sink.error("delta_e_approx", dmaps["delta_e_approx"], 10.0),
              "delta_e_paint": sink.error("delta_e_paint", dmaps["delta_e_paint"], 10.0)}
    return {"scene": str(scene_path), "paint": str(paint_path), "mode": mode, "images": images,
            "metrics": metrics, "edits": [{k: v for k, v in e.__dict__.items() if k != "info"} for e in result.edits],
            "warnings": result.warnings, "approx_painted_delta_e_median": result.painted_delta_e,
            "timings": result.timings}


# --------------------------------------------------------------------------------------------------------
# Inline SVG charts
# --------------------------------------------------------------------------------------------------------

_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
_STATUS_COLOUR = {"ok": None, "degraded": "#e69500", "fails": "#d00000"}


def _ticks(lo: float, hi: float, log: bool) -> list[float]:
    if log:
        a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
        ticks = [10.0 ** k for k in range(a, b + 1)]
        inside = [t for t in ticks if lo <= t <= hi]
        if len(inside) < 3:
            ticks = sorted({m * 10.0 ** k for k in range(a, b + 1) for m in (1, 2, 5)})
        return [t for t in ticks if lo * 0.999 <= t <= hi * 1.001]
    raw = (hi - lo) / 5
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return list(np.arange(math.ceil(lo / step) * step, hi + 1e-9 * step, step))


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-2:
        m, e = f"{v:.0e}".split("e")
        return f"{m}e{int(e)}"
    return f"{v:.3g}"


def svg_chart(series: list[dict], *, title: str, xlabel: str, ylabel: str, logx: bool = True, logy: bool = True,
              width: int = 620, height: int = 380, hlines=(), notes=()) -> str:
    """An inline SVG line/scatter chart (no library, no script), log or linear axes.

    Parameters
    ----------
    series : list of dict
        ``x``, ``y`` (sequences), ``label``; optional ``color``, ``line`` (default True), ``dash``,
        ``point_labels`` (text next to each point), ``status`` (per point: ``ok`` / ``degraded`` / ``fails``,
        drawn as coloured rings).
    title, xlabel, ylabel : str
    logx, logy : bool
        Log-10 axes; non-positive values are left out on a log axis.
    hlines : sequence of (y, label)
        Dashed horizontal reference lines (e.g. the reference's noise floor).
    notes : sequence of str
        Lines of text printed in the plot's top-left corner (e.g. the equal-error speedup).

    Returns
    -------
    str
        ``<svg class="chart" ...>`` markup.
    """
    esc = html.escape
    ml, mr, mt, mb = 64, 16, 34, 46 + 16 * ((len(series) + 1) // 2)
    pw, ph = width - ml - mr, height - mt - mb
    xs, ys = [], []
    for s in series:
        x, y = np.asarray(s["x"], dtype=float), np.asarray(s["y"], dtype=float)
        ok = np.isfinite(x) & np.isfinite(y) & ((x > 0) if logx else True) & ((y > 0) if logy else True)
        xs.append(x[ok]), ys.append(y[ok])
    hl = [(float(v), t) for v, t in hlines if np.isfinite(v) and (v > 0 or not logy)]
    allx = np.concatenate(xs) if xs else np.zeros(0)
    ally = np.concatenate(ys + [np.array([v for v, _ in hl])]) if ys or hl else np.zeros(0)
    parts = [f'<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" role="img"><title>{esc(title)}</title>',
             f'<rect x="0" y="0" width="{width}" height="{height}" fill="#fff"/>',
             f'<text x="{width / 2}" y="20" text-anchor="middle" font-size="14" font-weight="bold">{esc(title)}</text>']
    if allx.size == 0 or ally.size == 0:
        parts.append(f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" fill="#888">no data</text></svg>')
        return "".join(parts)

    def rng(v, log):
        lo, hi = float(v.min()), float(v.max())
        if log:
            lo, hi = lo / 1.4, hi * 1.4
        else:
            pad = 0.06 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
            lo, hi = lo - pad, hi + pad
        if hi <= lo:
            hi = lo * 10 if log else lo + 1
        return lo, hi

    (x0, x1), (y0, y1) = rng(allx, logx), rng(ally, logy)
    fx = (lambda v: np.log10(v)) if logx else (lambda v: np.asarray(v, dtype=float))
    fy = (lambda v: np.log10(v)) if logy else (lambda v: np.asarray(v, dtype=float))
    tx = lambda v: ml + (fx(v) - fx(x0)) / (fx(x1) - fx(x0)) * pw          # noqa: E731
    ty = lambda v: mt + ph - (fy(v) - fy(y0)) / (fy(y1) - fy(y0)) * ph     # noqa: E731
    parts.append(f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>')
    for t in _ticks(x0, x1, logx):
        X = float(tx(t))
        parts.append(f'<line x1="{X:.1f}" y1="{mt}" x2="{X:.1f}" y2="{mt + ph}" stroke="#e4e4e4"/>'
                     f'<text x="{X:.1f}" y="{mt + ph + 14}" text-anchor="middle" font-size="11">{_fmt(t)}</text>')
    for t in _ticks(y0, y1, logy):
        Y = float(ty(t))
        parts.append(f'<line x1="{ml}" y1="{Y:.1f}" x2="{ml + pw}" y2="{Y:.1f}" stroke="#e4e4e4"/>'
                     f'<text x="{ml - 5}" y="{Y + 4:.1f}" text-anchor="end" font-size="11">{_fmt(t)}</text>')
    parts.append(f'<text x="{ml + pw / 2}" y="{mt + ph + 32}" text-anchor="middle" font-size="12">{esc(xlabel)}</text>'
                 f'<text x="14" y="{mt + ph / 2}" text-anchor="middle" font-size="12" '
                 f'transform="rotate(-90 14 {mt + ph / 2})">{esc(ylabel)}</text>')
    for v, label in hl:
        Y = float(ty(v))
        parts.append(f'<line x1="{ml}" y1="{Y:.1f}" x2="{ml + pw}" y2="{Y:.1f}" stroke="#777" stroke-dasharray="5,4"/>'
                     f'<text x="{ml + pw - 4}" y="{Y - 4:.1f}" text-anchor="end" font-size="10" fill="#555">{esc(label)}</text>')
    for i, (s, x, y) in enumerate(zip(series, xs, ys)):
        colour = s.get("color") or _PALETTE[i % len(_PALETTE)]
        if x.size == 0:
            continue
        X, Y = tx(x), ty(y)
        if s.get("line", True) and x.size > 1:
            dash = ' stroke-dasharray="6,3"' if s.get("dash") else ""
            pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(X, Y))
            parts.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-width="1.6"{dash}/>')
        x_all = np.asarray(s["x"], dtype=float)
        y_all = np.asarray(s["y"], dtype=float)
        ok = np.isfinite(x_all) & np.isfinite(y_all) & ((x_all > 0) if logx else True) & ((y_all > 0) if logy else True)
        labels = [l for l, k in zip(s.get("point_labels") or [None] * len(x_all), ok) if k]
        status = [l for l, k in zip(s.get("status") or [None] * len(x_all), ok) if k]
        for j, (a, b) in enumerate(zip(X, Y)):
            st = status[j] if j < len(status) else None
            tip = f"{s.get('label', '')}: x={_fmt(float(x[j]))}, y={_fmt(float(y[j]))}" + (f" ({st})" if st else "")
            parts.append(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="3.6" fill="{colour}"><title>{esc(tip)}</title></circle>')
            ring = _STATUS_COLOUR.get(st)
            if ring:
                parts.append(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="7" fill="none" stroke="{ring}" stroke-width="2"/>')
            if j < len(labels) and labels[j]:
                parts.append(f'<text x="{a + 6:.1f}" y="{b - 6:.1f}" font-size="10" fill="{colour}">{esc(str(labels[j]))}</text>')
    for k, s in enumerate(series):                               # legend below the plot, two per row
        colour = s.get("color") or _PALETTE[k % len(_PALETTE)]
        lx, ly = ml + (k % 2) * (pw / 2), mt + ph + 50 + 16 * (k // 2)
        parts.append(f'<rect x="{lx:.1f}" y="{ly - 9}" width="12" height="10" fill="{colour}"/>'
                     f'<text x="{lx + 16:.1f}" y="{ly}" font-size="11">{esc(s.get("label", ""))}</text>')
    for k, note in enumerate(notes):
        parts.append(f'<text x="{ml + 8}" y="{mt + 16 + 15 * k}" font-size="12" fill="#000" '
                     f'style="paint-order:stroke" stroke="#fff" stroke-width="3">{esc(note)}</text>')
    parts.append("</svg>")
    return "".join(parts)


# --------------------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1400px;padding:0 1em;color:#222}
h2{border-bottom:2px solid #ccc;padding-bottom:.2em;margin-top:2em}
.row{display:flex;flex-wrap:wrap;gap:10px;align-items:flex-start}
figure{margin:0}figcaption{font-size:12px;color:#555;text-align:center}
img.px{width:240px;height:auto;image-rendering:pixelated;display:block}
table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #ddd;padding:2px 8px;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.cmp{position:relative;width:240px;display:inline-block;cursor:ew-resize}
.cmp img{width:240px;image-rendering:pixelated;display:block}
.cmp img.top{position:absolute;left:0;top:0;clip-path:inset(0 50% 0 0)}
.cmp input{width:240px;display:block}
.note{font-size:13px;color:#444;max-width:1000px}.warn{color:#a00}
.fails{color:#d00000;font-weight:bold}.degraded{color:#b07000}.ok{color:#2a7d2a}
nav a{margin-right:1em}
"""

_JS = """
document.querySelectorAll('.cmp').forEach(function(c){
  var top=c.querySelector('img.top'), r=c.querySelector('input');
  function set(v){top.style.clipPath='inset(0 '+(100-v)+'% 0 0)';}
  r.addEventListener('input',function(){set(r.value);});
  c.querySelector('button').addEventListener('click',function(){
    r.value=(Number(r.value)>50)?0:100; set(r.value);});
  set(r.value);
});
"""


def _img(src: str, caption: str) -> str:
    return (f'<figure><img class="px" src="{html.escape(src)}" alt="{html.escape(caption)}">'
            f'<figcaption>{html.escape(caption)}</figcaption></figure>')


def _slider(a: str, b: str) -> str:
    return ('<figure><div class="cmp"><img src="{b}" alt="reference"><img class="top" src="{a}" alt="approx">'
            '<input type="range" min="0" max="100" value="50" aria-label="approx | reference">'
            '<button type="button">flip</button></div><figcaption>left of the line: approx, right: reference '
            '(drag, or flip)</figcaption></figure>').format(a=html.escape(a), b=html.escape(b))


def _table(rows: list[list], header: list[str]) -> str:
    head = "".join(f'<th class="{"l" if i == 0 else ""}">{html.escape(h)}</th>' for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i == 0 else ""}">{c}</td>' for i, c in enumerate(r)) + "</tr>"
                   for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _num(v, digits=3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return _fmt(float(v)) if abs(v) < 1e-2 or abs(v) >= 1e4 else f"{v:.{digits}g}"
    return html.escape(str(v))


def _stage_html(rec: dict) -> str:
    if rec.get("per_texel"):
        return (f'<h3 id="{rec["anchor"]}">{rec["stage"]}</h3><p class="note">{html.escape(STAGE_NOTES[rec["stage"]])}.'
                "</p>")
    m = rec["metrics"]
    im = rec["images"]
    rows = [["relMSE", _num(m["relmse"])], ["FLIP", _num(m["flip"])], ["SSIM", _num(m["ssim"])],
            ["RMSE", _num(m["rmse"])], ["reference noise floor (relMSE)", _num(rec["noise_floor_relmse"])],
            ["reference converged (noise < error / 10)", _num(rec["converged"])],
            ["mean approx / reference", _num(rec["mean_ratio"])]]
    if "masked" in rec:
        rows += [["relMSE on the object's pixels", _num(rec["masked"]["relmse"])],
                 ["FLIP on the object's pixels", _num(rec["masked"]["flip"])],
                 ["reference noise on the object's pixels", _num(rec.get("masked_noise_relmse"))]]
    if "shadow_disagreement" in rec:
        rows.append(["shadow disagreement (fraction of lit pixels)", _num(rec["shadow_disagreement"]["fraction"])])
    if "away_from_shadow_edges" in rec:
        rows.append(["relMSE away from shadow edges", _num(rec["away_from_shadow_edges"]["relmse"])])
    if "gbuffer" in rec:
        g = rec["gbuffer"]
        rows += [["normal error, interior (deg)", _num(g["normal_deg"]["interior"])],
                 ["position error, interior", _num(g["position_mae"]["interior"])],
                 ["shape-index mismatch, edges", _num(g["shape_index_mismatch"]["edges"])]]
    ref = rec.get("reference", {})
    spp = f", {ref['spp']} spp" if ref.get("spp") else ""
    rows.append(["reference", html.escape(f"{ref.get('method', '')}{spp}")])
    rows.append(["approx time (s, this run, first use incl. compile)", _num(rec.get("approx_s"))])
    note = f'<p class="note warn">{html.escape(rec["note"])}</p>' if rec.get("note") else ""
    return (f'<h3 id="{rec["anchor"]}">{rec["stage"]}</h3><p class="note">{html.escape(STAGE_NOTES[rec["stage"]])}.</p>'
            f'{note}<div class="row">{_img(im["approx"], "approx")}{_img(im["reference"], "reference")}'
            f'{_img(im["error"], "relMSE map (0..{:.2g})".format(rec["error_vmax"]))}{_img(im["flip"], "FLIP map (0..1)")}'
            f'{_slider(im["approx"], im["reference"])}</div>{_table(rows, ["metric", "value"])}')


def _speed_html(sp: dict) -> str:
    pts, path = sp["points"], sp["path"]
    base = pts[0]["config"]

    def lab(c):
        return f'{c["caches"]}/{c["lumitexel"]}/{c["shadow"]}'

    notes = []
    for m in ("flip", "relmse"):
        su = sp["speedup"][m]
        notes.append(f"equal-{'FLIP' if m == 'flip' else 'relMSE'} speedup (default setting, warm): {su['text']}")
    charts = []
    for m, name in (("flip", "FLIP"), ("relmse", "relMSE")):
        series = [{"label": "approx, warm re-render after a BRDF change", "x": [p["warm_s"] for p in pts],
                   "y": [p[m] for p in pts], "line": False, "point_labels": [lab(p["config"]) for p in pts]},
                  {"label": "approx cold (first image)", "x": [p["cold_s"] for p in pts], "y": [p[m] for p in pts],
                   "line": False, "color": "#aaaaaa"},
                  {"label": "Mitsuba path tracing", "x": [p["s"] for p in path], "y": [p[m] for p in path],
                   "point_labels": [f"{p['spp']}" for p in path], "color": "#d62728"}]
        hl = [(sp["reference"]["noise_relmse"], "reference noise floor")] if m == "relmse" else []
        charts.append(svg_chart(series, title=f"{name} against time, {Path(sp['scene']).name} "
                                f"{sp['res'][0]}x{sp['res'][1]}", xlabel="time (s, log)", ylabel=f"{name} (log)",
                                hlines=hl, notes=[notes[0] if m == "flip" else notes[1]]))
    rows = [[html.escape(lab(p["config"])) + (" (report's)" if i == 0 else ""), _num(p["warm_s"]), _num(p["cold_s"]), _num(p["compile_s"]),
             _num(p["relmse"]), _num(p["flip"]), html.escape(str(p["warm_compiled"]))] for i, p in enumerate(pts)]
    rows += [[f"path tracing {p['spp']} spp", _num(p["s"]), "", "", _num(p["relmse"]), _num(p["flip"]), ""] for p in path]
    when = min(p.get("_computed_at", "") for p in pts)
    return (f'<div class="row">{charts[0]}{charts[1]}</div>'
            + _table(rows, ["setting", "warm s", "cold s", "compile s", "relMSE", "FLIP", "warm kernels compiled"])
            + f'<p class="note">Points are labelled caches/lumitexel size/shadow-map size; the report\'s own setting '
              f'({lab(base)}) is the first row and the one the equal-error speedup is given for. Approx time: median warm re-render of '
              f'<code>full</code> after a BRDF change (what an edit costs); cold: new renderer to first image, '
              f'compilation included. Path tracing: Mitsuba <code>path</code>/<code>volpath</code>, same machine and '
              f'variant, after a compile warm-up. Errors against the cached reference ({sp["reference"]["spp"]} spp), '
              f'whose own noise bounds how low path tracing can go. Measured {html.escape(when)}.</p>')


def _stability_html(sw: dict, scene: str, s: ReportSettings) -> str:
    name, pts = sw["name"], sw["points"]
    what, why = _SWEEP_TEXT[name]
    status = [p["status"] for p in pts]
    series = [{"label": "relMSE", "x": [p["value"] for p in pts], "y": [p["relmse"] for p in pts], "status": status},
              {"label": "FLIP", "x": [p["value"] for p in pts], "y": [p["flip"] for p in pts], "status": status},
              {"label": "mean approx / reference", "x": [p["value"] for p in pts], "y": [p["mean_ratio"] for p in pts],
               "dash": True, "color": "#555"}]
    noise = float(np.median([p["ref_noise_relmse"] for p in pts]))
    chart = svg_chart(series, title=f"{name} sweep, {scene} {s.stability_res}x{s.stability_res}", xlabel=what,
                      ylabel="error (log)", hlines=[(noise, "reference noise (median)")],
                      notes=["rings: orange degraded, red fails"])
    rows = [[_num(p["value"]), _num(p["relmse"]), _num(p["flip"]), _num(p["mean_ratio"]), _num(p["ref_noise_relmse"]),
             _num(p["finite"]), _num(p["min"]), f'<span class="{p["status"]}">{p["status"]}</span>'] for p in pts]
    bad = [p for p in pts if p["status"] != "ok"]
    verdict = ("Failing or degraded: " + ", ".join(f'{name} = {_num(p["value"])} ({p["status"]}: relMSE '
                                                   f'{_num(p.get("relmse_vs_base", 0))}x the baseline, mean ratio '
                                                   f'{_num(p["mean_ratio"])})' for p in bad) + "."
               if bad else "No point of this sweep fails.")
    thumbs = "".join(_img(p["images"]["approx"], f"{name}={_num(p['value'])} approx") for p in pts)
    thumbs += _img(pts[-1]["images"]["reference"], f"{name}={_num(pts[-1]['value'])} reference") if pts else ""
    return (f'<h3>{name}</h3><div class="row">{chart}</div>'
            + _table(rows, [name, "relMSE", "FLIP", "mean ratio", "ref. noise", "finite", "min", "status"])
            + f'<p class="note">{html.escape(verdict)} {html.escape(why)}</p><div class="row">{thumbs}</div>')


def _sweep_file_html(f: dict) -> str:
    sw, out = f["sweeps"], [f'<h3>From {html.escape(f["file"])}</h3>']
    if f["kind"] == "prc":
        for key, xkey, what in (("alpha", "alpha", "Phong exponent alpha"), ("caches", "caches", "radiance caches"),
                                ("lumitexel_size", "lumitexel_size", "lumitexel size")):
            pts = [p for p in sw.get(key) or [] if xkey in p]
            if not pts:
                continue
            series = [{"label": "relMSE", "x": [p[xkey] for p in pts], "y": [p["relmse"] for p in pts]},
                      {"label": "FLIP", "x": [p[xkey] for p in pts], "y": [p["flip"] for p in pts]}]
            bad = [p for p in pts if not p.get("finite", True) or p.get("black_surface_fraction", 0) > 0.01]
            hl = [(float(np.median([p["ref_noise"] for p in pts])), "reference noise")] if "ref_noise" in pts[0] else []
            out.append(svg_chart(series, title=f"{key} sweep ({sw.get('res', '?')} px, bench_prc)", xlabel=what,
                                 ylabel="error (log)", hlines=hl))
            if bad:
                out.append(f'<p class="note fails">non-finite or black surface pixels at {key} = '
                           f'{", ".join(str(p[xkey]) for p in bad)}</p>')
    else:
        for key, xkey, what in (("thickness", "mfp_across", "mean free paths across the object"),
                                ("albedo", "albedo", "single-scattering albedo")):
            pts = sw.get(key) or []
            if not pts:
                continue
            series = []
            for mode in sorted({p.get("indirect", "") for p in pts}):
                sel = [p for p in pts if p.get("indirect", "") == mode]
                series.append({"label": f"relMSE, indirect={mode}", "x": [p[xkey] for p in sel],
                               "y": [p["relmse"] for p in sel]})
            hl = [(float(np.median([p["noise_relmse"] for p in pts])), "reference noise")] if "noise_relmse" in pts[0] else []
            out.append(svg_chart(series, title=f"translucent: {key} sweep (bench_translucent)", xlabel=what,
                                 ylabel="relMSE on the object (log)", logx=(key == "thickness"), hlines=hl))
        out.append('<p class="note">The dipole assumes a semi-infinite, optically thick medium: it degrades as the '
                   'object becomes thin (few mean free paths across: light goes through instead of diffusing) and '
                   'as the albedo falls (little multiple scattering; single scattering dominates).</p>')
    return "".join(out)


def _edit_html(e: dict) -> str:
    im, m = e["images"], e["metrics"]
    rows = [["Mitsuba re-render vs paint, median ΔE2000", _num(m["painted"].get("median"))],
            ["approx vs Mitsuba, median ΔE2000 (image)", _num(m["approx_vs_mitsuba"]["delta_e_median_image"])],
            ["approx vs Mitsuba, median ΔE2000 (paint)", _num(m["approx_vs_mitsuba"]["delta_e_median_paint"])],
            ["approx vs Mitsuba relMSE / FLIP", f'{_num(m["approx_vs_mitsuba"]["relmse"])} / '
                                                 f'{_num(m["approx_vs_mitsuba"]["flip"])}'],
            ["change outside the paint (> 2 ΔE, approx)", _num(m["outside_paint"]["approx"]["fraction_above_2"])],
            ["re-render noise: median ΔE between halves (paint)", _num(m["noise_floor"]["delta_e_halves_median_paint"])],
            ["edited objects", html.escape(", ".join(f'{x["name"]} ({x["mode"]}, {x["option"]})' for x in e["edits"]))]]
    warn = "".join(f'<p class="note warn">{html.escape(w)}</p>' for w in e["warnings"])
    return (f'<h3>{html.escape(Path(e["paint"]).name)} on {html.escape(Path(e["scene"]).name)} '
            f'(mode {e["mode"]})</h3><div class="row">{_img(im["before"], "before (approx)")}'
            f'{_img(im["paint"], "paint")}{_img(im["after"], "after (approx)")}{_img(im["mitsuba"], "Mitsuba re-render")}'
            f'{_img(im["delta_e_approx"], "ΔE2000 approx vs Mitsuba (0..10)")}'
            f'{_img(im["delta_e_paint"], "ΔE2000 Mitsuba vs paint (0..10)")}{_slider(im["after"], im["mitsuba"])}</div>'
            f'{warn}{_table(rows, ["metric", "value"])}')


def render_html(data: dict) -> str:
    """The report page from the collected section results (pure: no rendering)."""
    s: ReportSettings = data["settings_obj"]
    prov = data["provenance"]
    toc, body = [], []
    for sc in data["scenes"]:
        name = Path(sc["scene"]).name
        anchor = f"scene-{Path(sc['scene']).stem}"
        toc.append(f'<a href="#{anchor}">{html.escape(name)}</a>')
        summary = [[f'<a href="#{r["anchor"]}">{r["stage"]}</a>', _num(r["metrics"]["relmse"]),
                    _num(r["metrics"]["flip"]), _num(r["metrics"]["ssim"]), _num(r["noise_floor_relmse"]),
                    _num(r["converged"])] for r in sc["stages"] if not r.get("per_texel")]
        body.append(f'<h2 id="{anchor}">{html.escape(name)} <small>({s.res[0]}x{s.res[1]}, scene hash '
                    f'{sc["scene_hash"]})</small></h2>'
                    + _table(summary, ["stage", "relMSE", "FLIP", "SSIM", "ref. noise", "converged"])
                    + "".join(_stage_html(r) for r in sc["stages"]))
    if data.get("speed"):
        toc.append('<a href="#speed">speed vs accuracy</a>')
        body.append('<h2 id="speed">Speed against accuracy</h2>' + _speed_html(data["speed"]))
    if data.get("stability") or data.get("sweep_files"):
        toc.append('<a href="#stability">stability</a>')
        parts = ['<h2 id="stability">Stability</h2><p class="note">Each sweep changes one thing from the baseline '
                 f'(the scene as it is, {s.stability_caches} caches, lumitexel {s.lumitexel_size}, shadow maps '
                 f'{s.shadow_res}) and renders <code>full</code> at {s.stability_res}x{s.stability_res} against its own '
                 f'reference ({s.stability_spp} spp). A point <span class="fails">fails</span> when its relMSE exceeds '
                 f'{FAIL_RELMSE_FACTOR:g}x the baseline\'s or its mean brightness is off by more than '
                 f'{FAIL_MEAN_FACTOR:g}x, or an image is not finite / negative; it is '
                 f'<span class="degraded">degraded</span> past {DEGRADE_RELMSE_FACTOR:g}x / {DEGRADE_MEAN_FACTOR:g}x.</p>']
        for st in data.get("stability") or []:
            parts += [_stability_html(sw, Path(st["scene"]).name, s) for sw in st["sweeps"]]
        parts += [_sweep_file_html(f) for f in data.get("sweep_files") or []]
        body.append("".join(parts))
    if data.get("edits") is not None:
        toc.append('<a href="#edits">edits</a>')
        ed = "".join(_edit_html(e) for e in data["edits"]) or '<p class="note">No bundled paint for these scenes.</p>'
        body.append('<h2 id="edits">Edits</h2>' + ed)
    toc.append('<a href="#provenance">provenance</a>')
    settings_json = html.escape(json.dumps(data["settings"], indent=1))
    body.append(f'<h2 id="provenance">Provenance</h2>'
                + _table([[html.escape(k), html.escape(str(v))] for k, v in prov.items()], ["key", "value"])
                + f'<p class="note">{data["cache"]["hits"]} sections re-used from <code>.cache/</code>, '
                  f'{data["cache"]["misses"]} computed in this run ({data["total_s"]:.0f} s).</p>'
                  f'<details><summary>settings</summary><pre>{settings_json}</pre></details>')
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>matedit accuracy report</title>"
            f"<style>{_CSS}</style></head><body><h1>matedit accuracy report</h1>"
            f'<p class="note">Commit {html.escape(str(prov.get("git_commit", ""))[:12])}'
            f'{" (dirty)" if prov.get("git_dirty") else ""}, {html.escape(str(prov.get("variant")))} on '
            f'{html.escape(str(prov.get("device")))}, {html.escape(str(prov.get("timestamp")))}.</p>'
            f'<nav>{"".join(toc)}</nav>{"".join(body)}<script>{_JS}</script></body></html>')


# --------------------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------------------

def check_output_dir(out: Path, *, overwrite: bool) -> None:
    """Refuse a file, an unwritable folder, or a non-empty folder that is not an earlier report."""
    if out.exists() and not out.is_dir():
        raise UserError(out, "exists and is not a folder", "choose another -o DIR")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).is_file() and not overwrite:
        raise UserError(out, "the folder is not empty and holds no earlier matedit report",
                        "choose a new or empty folder, or pass --overwrite to write the report into it anyway "
                        "(an earlier report's folder is re-used incrementally without --overwrite)")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise UserError(out, f"cannot be written ({probe} is not a writable folder)",
                        "choose an output folder you can write to")


def build_report(scenes, out_dir, settings: ReportSettings | None = None, *, recompute: bool = False,
                 overwrite: bool = False, progress: bool = True) -> Path:
    """Compute (or re-use) every section and write ``out_dir/index.html`` and ``out_dir/report.json``.

    Parameters
    ----------
    scenes : sequence of str or Path
        Scene XML files.
    out_dir : str or Path
        Output folder: new, empty, or an earlier report's (re-used incrementally).
    settings : ReportSettings, optional
    recompute : bool
        Ignore the section cache (references stay cached by :mod:`reference.cache`).
    overwrite : bool
        Allow a non-empty folder that is not an earlier report.
    progress : bool
        One line per step on stderr.

    Returns
    -------
    Path
        ``out_dir / "index.html"``.

    Raises
    ------
    UserError
        Missing or invalid scene, unknown stage, bad setting, unreadable sweep file, unusable output folder;
        all checked before anything is written.
    """
    s = (settings or ReportSettings()).validate()
    out = Path(out_dir)
    paths = [Path(p) for p in scenes]
    if not paths:
        raise UserError("SCENE", "no scene given", "give one or more scene files, e.g. scenes/cornell.xml")
    for p in paths:
        describe_scene(p)                                         # missing / invalid scene: UserError
    if s.speed_scene is not None:
        describe_scene(s.speed_scene)
    sweep_files = [read_sweep_file(f) for f in s.sweep_files]
    if s.stages is not None:
        wanted = [st for st in s.stages if any(st in supported_stages(p) for p in paths)]
        if not wanted:
            raise UserError(f"--stages {','.join(s.stages)}", "no given scene supports these stages",
                            "choose stages the scenes have (translucent needs a translucent object)")
    check_output_dir(out, overwrite=overwrite)
    variant = reference.use_variant(s.variant)
    for p in paths:                                               # loads (validation of the loaded scene)
        reference.load_scene(p, res=tuple(s.res))

    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("matedit report folder: .cache/ holds re-usable section results\n")
    cache = SectionCache(out, recompute=recompute, progress=progress, exposure=s.exposure)
    work = out / ".cache" / "work"
    data: dict = {"scenes": [], "settings_obj": s, "settings": asdict(s)}

    for p in paths:
        shash = scene_hash(p)
        ctx = _SceneContext(p, s)
        stages = [st for st in supported_stages(p) if s.stages is None or st in s.stages]
        recs = []
        for st in stages:
            anchor = f"{p.stem}-{st}"
            if st in _PER_TEXEL:
                recs.append({"stage": st, "per_texel": True, "anchor": anchor})
                continue
            approx_kw = ({"shadow": s.shadow_res} if st in _COMPARE else
                         {"shadow": s.shadow_res, "caches": s.caches, "lumitexel": s.lumitexel_size})
            inputs = {"section": "stage", "stage": st, "scene_hash": shash, "res": list(s.res),
                      "ref_spp": s.ref_spp, "seed": s.seed, "exposure": s.exposure, **approx_kw}
            rec = cache.get_or_compute(f"{p.name}: {st}", inputs,
                                       lambda sink, st=st: _stage_section(ctx, st, sink, progress))
            recs.append({**rec, "anchor": anchor})
        ctx.close()
        data["scenes"].append({"scene": str(p), "scene_hash": shash, "stages": recs})

    if s.speed:
        sp = Path(s.speed_scene) if s.speed_scene else paths[0]
        data["speed"] = _speed_sections(cache, sp, scene_hash(sp), s, progress)
    if s.stability and s.stability_sweeps:
        sp = Path(s.speed_scene) if s.speed_scene else paths[0]
        data["stability"] = [{"scene": str(sp), "sweeps": _stability_sections(cache, sp, s, work / "scenes", progress)}]
    data["sweep_files"] = sweep_files
    if s.edits:
        data["edits"] = []
        for p in paths:
            shash = scene_hash(p)
            ectx = _EditContext(p, s)
            for paint in bundled_paints(p):
                mode = paint_mode(paint, s.edit_mode)
                inputs = {"section": "edit", "scene_hash": shash, "paint": hashlib.sha256(paint.read_bytes()).hexdigest(),
                          "res": list(s.res), "spp": s.edit_spp, "mode": mode, "caches": s.caches,
                          "lumitexel": s.lumitexel_size, "shadow": s.shadow_res, "seed": s.seed,
                          "exposure": s.exposure}
                data["edits"].append(cache.get_or_compute(
                    f"edit {p.name} with {paint.name}", inputs,
                    lambda sink, paint=paint, mode=mode: _edit_section(ectx, paint, mode, work, sink, progress)))
            ectx.close()

    data["total_s"] = time.perf_counter() - t_start
    data["cache"] = {"hits": cache.hits, "misses": cache.misses}
    data["provenance"] = provenance(variant)
    page = render_html(data)
    sidecar = {k: v for k, v in data.items() if k != "settings_obj"}
    write_json(out / "report.json", sidecar)
    with atomic_write(out / "index.html") as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
    _log(f"[report] wrote {out / 'index.html'}: {cache.misses} sections computed, {cache.hits} re-used, "
         f"{data['total_s']:.0f} s", progress)
    return out / "index.html"


# --------------------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------------------

def _ints(text: str, option: str) -> tuple:
    try:
        v = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{option} {text}", "takes comma-separated whole numbers", f"write e.g. {option} 1000,4000")
    return v


def parse_sweeps(text: str) -> tuple:
    """``--stability-sweeps`` text: ``NAME[:v1,v2,...]`` separated by spaces or ``;`` (default values from
    :data:`SWEEPS`), e.g. ``"alpha:1,10000 light"``."""
    out = []
    for item in text.replace(";", " ").split():
        name, _, vals = item.partition(":")
        if name not in SWEEPS:
            raise UserError(f"--stability-sweeps {item}", "unknown sweep", f"use some of {', '.join(SWEEPS)}")
        try:
            values = tuple(float(v) for v in vals.split(",") if v) if vals else SWEEPS[name]
        except ValueError:
            raise UserError(f"--stability-sweeps {item}", "values must be numbers", f"write e.g. {name}:1,100")
        out.append((name, tuple(int(v) if float(v).is_integer() and name != "light" else v for v in values)))
    return tuple(out)


def add_parser(subparsers):
    """Add ``matedit report`` to an argparse sub-parser collection; returns its parser."""
    d = ReportSettings()
    p = subparsers.add_parser(
        "report", formatter_class=HelpFormatter, help="HTML accuracy report: stages, speed vs accuracy, stability, edits",
        description="Write DIR/index.html (self-contained, opens offline): every stage of each scene against its "
                    "ground truth, a speed-against-accuracy chart, stability sweeps and the bundled edits. "
                    "Re-runs into the same DIR recompute only what changed.")
    p.add_argument("scenes", metavar="SCENE", nargs="+", help="scene XML files (e.g. scenes/cornell.xml)")
    p.add_argument("-o", "--output", default="out/report", metavar="DIR", help="output folder")
    p.add_argument("--res", default=f"{d.res[0]}x{d.res[1]}", metavar="WxH", help="film size")
    p.add_argument("--ref-spp", type=int_at_least("--ref-spp", 2), default=d.ref_spp,
                   help="samples per pixel of the (cached) references")
    p.add_argument("--stages", default=None, help="comma-separated stages (default: all each scene supports)")
    p.add_argument("--caches", type=int_at_least("--caches", 8), default=d.caches, help="approx: radiance caches")
    p.add_argument("--lumitexel", type=int, default=d.lumitexel_size, help="approx: lumitexel size (8/16/32/64)")
    p.add_argument("--shadow-res", type=int_at_least("--shadow-res", 1), default=d.shadow_res,
                   help="approx: shadow-map texels per face side")
    p.add_argument("--exposure", type=positive_float("--exposure"), default=d.exposure, help="display exposure")
    p.add_argument("--seed", type=int_at_least("--seed", 0), default=d.seed, help="seed of every random choice")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--no-speed", action="store_true", help="leave out the speed-against-accuracy chart")
    p.add_argument("--speed-scene", default=None, metavar="SCENE",
                   help="scene of the speed chart and the stability sweeps (default: the first SCENE)")
    p.add_argument("--speed-caches", default=",".join(map(str, d.speed_caches)), help="cache counts on the chart")
    p.add_argument("--speed-lumitexel", default=",".join(map(str, d.speed_lumitexel)), help="lumitexel sizes on the chart")
    p.add_argument("--speed-shadow", default=",".join(map(str, d.speed_shadow)), help="shadow-map sizes on the chart")
    p.add_argument("--speed-base-caches", type=int_at_least("--speed-base-caches", 8), default=d.speed_base_caches,
                   help="cache count of the chart's lumitexel and shadow-map variations")
    p.add_argument("--pt-max-s", type=positive_float("--pt-max-s"), default=d.pt_max_s,
                   help="time budget of the path-tracing curve (seconds)")
    p.add_argument("--pt-max-spp", type=int_at_least("--pt-max-spp", 1), default=d.pt_max_spp,
                   help="largest spp of the path-tracing curve (powers of two from 1)")
    p.add_argument("--warm-runs", type=int_at_least("--warm-runs", 1), default=d.warm_runs,
                   help="timed warm re-renders per setting (median)")
    p.add_argument("--no-stability", action="store_true", help="leave out the computed stability sweeps")
    p.add_argument("--stability-sweeps", default=" ".join(SWEEPS), metavar="SPEC",
                   help="sweeps to compute: NAME[:v1,v2,...] separated by spaces, NAME in " + ", ".join(
                       f"{k} ({','.join(map(str, v))})" for k, v in SWEEPS.items()))
    p.add_argument("--stability-res", type=int_at_least("--stability-res", 8), default=d.stability_res,
                   help="square film size of the sweeps")
    p.add_argument("--stability-spp", type=int_at_least("--stability-spp", 2), default=d.stability_spp,
                   help="reference spp of the sweeps")
    p.add_argument("--stability-caches", type=int_at_least("--stability-caches", 8), default=d.stability_caches,
                   help="cache count of the sweeps' baseline")
    p.add_argument("--sweeps", nargs="+", default=[], metavar="FILE",
                   help="benchmark JSON (scripts/bench_prc.py, scripts/bench_translucent.py) whose sweeps to chart")
    p.add_argument("--no-edits", action="store_true", help="leave out the bundled edits")
    p.add_argument("--edit-spp", type=int_at_least("--edit-spp", 2), default=d.edit_spp,
                   help="samples per pixel of each edit's Mitsuba re-render")
    p.add_argument("--edit-mode", choices=("direct", "indirect", "auto"), default=d.edit_mode,
                   help="edit mode of every bundled paint (default: each paint's own, scenes/paint/modes.json)")
    p.add_argument("--recompute", action="store_true", help="ignore the cached sections (references stay cached)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty folder that holds no earlier report")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(run=run)
    return p


def run(args) -> int:
    """Run ``matedit report`` with parsed arguments (UserError propagates to the CLI)."""
    stages = tuple(x.strip() for x in args.stages.split(",") if x.strip()) if args.stages else None
    settings = ReportSettings(
        res=parse_resolution(args.res), ref_spp=args.ref_spp, stages=stages, caches=args.caches,
        lumitexel_size=args.lumitexel, shadow_res=args.shadow_res, exposure=args.exposure, seed=args.seed,
        variant=args.variant, speed=not args.no_speed, speed_scene=args.speed_scene,
        speed_caches=_ints(args.speed_caches, "--speed-caches"),
        speed_lumitexel=_ints(args.speed_lumitexel, "--speed-lumitexel"),
        speed_shadow=_ints(args.speed_shadow, "--speed-shadow"), speed_base_caches=args.speed_base_caches, pt_max_s=args.pt_max_s, pt_max_spp=args.pt_max_spp,
        warm_runs=args.warm_runs, stability=not args.no_stability, stability_sweeps=parse_sweeps(args.stability_sweeps),
        stability_res=args.stability_res, stability_spp=args.stability_spp, stability_caches=args.stability_caches,
        sweep_files=tuple(args.sweeps), edits=not args.no_edits, edit_spp=args.edit_spp, edit_mode=args.edit_mode)
    index = build_report(args.scenes, Path(args.output), settings, recompute=args.recompute, overwrite=args.overwrite,
                         progress=not args.no_progress)
    print(f"wrote {index}")
    return 0
