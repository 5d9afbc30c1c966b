"""The report's stage sections (DESIGN.md section 4): each stage a scene supports against its ground truth.

Per stage, in the page's image viewer (:mod:`.viewer`): approx | reference | error maps (relMSE on a scale shared
by the scene's radiance stages, FLIP) side by side, an approx/reference wipe,
relMSE, FLIP, SSIM and the reference's noise floor. The stages come from the stage table
(:mod:`matedit.core.stages`): those whose fast path needs neither the radiance caches nor a medium
(``gbuffer``, ``shadow``, ``direct``) are compared by :func:`matedit.app.compare.compare_stage`, whose
references are not all path-traced images; the others render with :class:`approx.prc.PRCRenderer` against
:func:`reference.cache.cached_reference`. Stages without an image ground truth (``lumitexel``,
``preconvolved``) are compared per texel in their tests; the report says so.
"""
from __future__ import annotations

import html
import time
from pathlib import Path

import numpy as np

import reference
from approx.prc import PRCRenderer
from matedit.core import stages as stage_table
from matedit.core.cluster import active_cluster
from matedit.core.metrics import compare, flip, relmse, relmse_map, robust_max
from matedit.core.stages import names, stages_for_scene
from reference.cache import cached_reference
from reference.render import ReferenceSettings, noise_relmse
from reference.scene import describe_scene

from ..bench import release_memory
from ..compare import compare_stage
from .cache import ImageSink, SectionCache
from .html import error_view, num, radiance_view, table, viewer
from .settings import ReportSettings

__all__ = ["STAGE_ORDER", "STAGE_NOTES", "supported_stages", "stage_sections", "scene_html"]

#: Every stage of the table, in pipeline order (``--stages`` chooses among them).
STAGE_ORDER = names()
#: Compared by :func:`matedit.app.compare.compare_stage` (fast path without caches or a medium).
_COMPARE = names(where=lambda s: not s.needs_caches and not s.needs_medium)
#: Rendered through the radiance caches as an image (their sections carry the caches' statistics).
_PRC = names(where=lambda s: s.needs_caches and s.approx_image)
#: Compared per texel in their tests: no image ground truth.
_PER_TEXEL = names(where=lambda s: s.reference is None)

_NOTES = {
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
#: The report's sentence on what each stage of the table is compared with (a stage without one is an error).
STAGE_NOTES = {name: _NOTES[name] for name in STAGE_ORDER}


def supported_stages(scene_path) -> tuple[str, ...]:
    """Stages of :data:`STAGE_ORDER` the report shows for a scene (``translucent`` needs a medium)."""
    return stages_for_scene(has_medium=describe_scene(scene_path).has_media, image_only=False)


def _stage_record(sink: ImageSink, stage: str, approx, ref, *, exposure: float, noise: float, extra=None,
                  mask=None) -> dict:
    """Images (approx, reference, relMSE map, FLIP map) and metrics of one stage."""
    approx = np.nan_to_num(np.asarray(approx, dtype=np.float32))
    ref = np.nan_to_num(np.asarray(ref, dtype=np.float32))
    metrics = compare(approx, ref, exposure=exposure)
    err = relmse_map(approx, ref)
    vmax = robust_max(err)
    _, fmap = flip(approx, ref, exposure=exposure)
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

    def renderer(self) -> PRCRenderer:
        if self._renderer is None:
            s = self.settings
            scene = reference.load_scene(self.path, res=tuple(s.res))
            self._renderer = PRCRenderer(scene, s.approx_settings(), s.prc_settings())
        return self._renderer

    def close(self) -> None:
        self._renderer = None
        release_memory()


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


def stage_sections(cache: SectionCache, scene_path: Path, shash: str, s: ReportSettings, progress: bool) -> list:
    """The stage records of one scene (cached or computed), in :data:`STAGE_ORDER`.

    On a cluster (:meth:`SectionCache.get_or_compute_many`) the sections run as tasks at once, after the
    references they need are rendered into the reference cache as pass tasks (:func:`_prefetch_references`)."""
    ctx = _SceneContext(scene_path, s)
    recs: list = []
    items, slots = [], []
    for st in supported_stages(scene_path):
        if s.stages is not None and st not in s.stages:
            continue
        anchor = f"{scene_path.stem}-{st}"
        if st in _PER_TEXEL:
            recs.append({"stage": st, "per_texel": True, "anchor": anchor})
            continue
        approx_kw = ({"shadow": s.shadow_res} if st in _COMPARE else
                     {"shadow": s.shadow_res, "caches": s.caches, "lumitexel": s.lumitexel_size})
        inputs = {"section": "stage", "stage": st, "scene_hash": shash, "res": list(s.res),
                  "ref_spp": s.ref_spp, "seed": s.seed, "exposure": s.exposure, **approx_kw}
        items.append((f"{scene_path.name}: {st}", inputs, lambda sink, st=st: _stage_section(ctx, st, sink, progress)))
        slots.append((len(recs), anchor))
        recs.append(None)
    if active_cluster() is not None:
        _prefetch_references(cache, scene_path, s, items, progress)
    for (i, anchor), rec in zip(slots, cache.get_or_compute_many(items)):
        recs[i] = {**rec, "anchor": anchor}
    ctx.close()
    return recs


def _prefetch_references(cache: SectionCache, scene_path: Path, s: ReportSettings, items, progress: bool) -> None:
    """Render the references of the sections ``items`` that miss the section cache, each as pass tasks on the
    active cluster (through :func:`reference.cache.cached_reference`, so the section tasks then find them in
    the reference cache), with the arguments :func:`_stage_section` and ``compare_stage`` use."""
    for label, inputs, _ in items:
        st = inputs["stage"]
        if st not in stage_table.reference_image_stages() or cache.has(inputs):
            continue
        extra = {"settings": ReferenceSettings(max_depth=2)} if st == "direct" else {}
        cached_reference(scene_path, st, res=tuple(s.res), spp=s.ref_spp, seed=s.seed, variant=s.variant,
                         progress=progress, **extra)


def _stage_html(rec: dict, relmse_vmax: float, relmse_scale: str) -> str:
    if rec.get("per_texel"):
        return (f'<h3 id="{rec["anchor"]}">{rec["stage"]}</h3><p class="note">{html.escape(STAGE_NOTES[rec["stage"]])}.'
                "</p>")
    m = rec["metrics"]
    im = rec["images"]
    rows = [["relMSE", num(m["relmse"])], ["FLIP", num(m["flip"])], ["SSIM", num(m["ssim"])],
            ["RMSE", num(m["rmse"])], ["reference noise floor (relMSE)", num(rec["noise_floor_relmse"])],
            ["reference converged (noise < error / 10)", num(rec["converged"])],
            ["mean approx / reference", num(rec["mean_ratio"])]]
    if "masked" in rec:
        rows += [["relMSE on the object's pixels", num(rec["masked"]["relmse"])],
                 ["FLIP on the object's pixels", num(rec["masked"]["flip"])],
                 ["reference noise on the object's pixels", num(rec.get("masked_noise_relmse"))]]
    if "shadow_disagreement" in rec:
        rows.append(["shadow disagreement (fraction of lit pixels)", num(rec["shadow_disagreement"]["fraction"])])
    if "away_from_shadow_edges" in rec:
        rows.append(["relMSE away from shadow edges", num(rec["away_from_shadow_edges"]["relmse"])])
    if "gbuffer" in rec:
        g = rec["gbuffer"]
        rows += [["normal error, interior (deg)", num(g["normal_deg"]["interior"])],
                 ["position error, interior", num(g["position_mae"]["interior"])],
                 ["shape-index mismatch, edges", num(g["shape_index_mismatch"]["edges"])]]
    ref = rec.get("reference", {})
    spp = f", {ref['spp']} spp" if ref.get("spp") else ""
    rows.append(["reference", html.escape(f"{ref.get('method', '')}{spp}")])
    rows.append(["approx time (s, this run, first use incl. compile)", num(rec.get("approx_s"))])
    return (f'<h3 id="{rec["anchor"]}">{rec["stage"]}</h3><p class="note">{html.escape(STAGE_NOTES[rec["stage"]])}.</p>'
            + viewer([radiance_view(im["approx"], "approx"), radiance_view(im["reference"], "reference"),
                      error_view(im["error"], "relMSE map", metric="relMSE", vmax=relmse_vmax,
                                 scale=relmse_scale),
                      error_view(im["flip"], "FLIP map", metric="FLIP", vmax=1.0, scale="FLIP's range")],
                     wipes=[(0, 1)])
            + table(rows, ["metric", "value"]))


def scene_html(sc: dict) -> str:
    """A scene's summary table and its stage sections (below the scene's heading)."""
    summary = [[f'<a href="#{r["anchor"]}">{r["stage"]}</a>', num(r["metrics"]["relmse"]),
                num(r["metrics"]["flip"]), num(r["metrics"]["ssim"]), num(r["noise_floor_relmse"]),
                num(r["converged"])] for r in sc["stages"] if not r.get("per_texel")]
    return (table(summary, ["stage", "relMSE", "FLIP", "SSIM", "ref. noise", "converged"])
            + "".join(_stage_html(r, *scale) for r, scale in zip(sc["stages"], _relmse_scales(sc))))


def _relmse_scales(sc: dict) -> list[tuple[float, str]]:
    """Each stage's relMSE colour-map maximum and what it is. The stages against a path-traced radiance image
    share one scale, the largest of their maps' own 99th percentiles (relMSE is relative, so one colour is
    one relative error across them); ``gbuffer`` (albedo) and ``shadow`` (visibility: a disagreement is an
    error of 1) keep their own, which would leave the radiance stages' maps black."""
    radiance = set(stage_table.reference_image_stages())
    shared = max([r["error_vmax"] for r in sc["stages"] if r["stage"] in radiance and not r.get("per_texel")]
                 or [1.0])
    name = Path(sc["scene"]).name
    return [(shared, f"shared by {name}'s radiance stages") if r["stage"] in radiance else
            (r.get("error_vmax", 1.0), f"this stage's own: {r['stage']} is not radiance") for r in sc["stages"]]
