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
import math
import time
from pathlib import Path

import numpy as np

import reference
from approx.prc import PRCRenderer
from matedit.core import stages as stage_table
from matedit.core.cluster import active_cluster
from matedit.core.metrics import FLOOR_FACTOR, at_floor, compare, flip, noise_floor, relmse, relmse_map, robust_max
from matedit.core.stages import names, stages_for_scene
from reference.cache import cached_reference, find_cached_reference
from reference.scene import describe_scene

from ..bench import log_progress, release_memory
from ..compare import compare_stage
from .cache import ImageSink, SectionCache
from .converge import (LADDER_STEPS, RULE, RefBudget, converged, format_minutes, ladder, needed_spp,
                       reference_settings, render_group, render_seconds)
from .html import error_view, num, radiance_view, table, viewer
from .settings import ReportSettings

__all__ = ["STAGE_ORDER", "STAGE_NOTES", "LADDER_STAGES", "supported_stages", "cached_ladder", "stage_sections",
           "scene_html", "converged_text"]

#: Every stage of the table, in pipeline order (``--stages`` chooses among them).
STAGE_ORDER = names()
#: Compared by :func:`matedit.app.compare.compare_stage` (fast path without caches or a medium).
_COMPARE = names(where=lambda s: not s.needs_caches and not s.needs_medium)
#: Rendered through the radiance caches as an image (their sections carry the caches' statistics).
_PRC = names(where=lambda s: s.needs_caches and s.approx_image)
#: Compared per texel in their tests: no image ground truth.
_PER_TEXEL = names(where=lambda s: s.reference is None)
#: Stages whose reference is a cached path-traced image: their spp climbs the ladder until converged
#: (:mod:`matedit.app.report.converge`).
LADDER_STAGES = tuple(stage_table.reference_image_stages())
#: Metrics shown with their noise floors, in table order.
_FLOOR_METRICS = ("relmse", "flip", "ssim")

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


def _stage_record(sink: ImageSink, stage: str, approx, ref, *, exposure: float, floors: dict, extra=None,
                  mask=None, ref_result=None) -> dict:
    """Images (approx, reference, relMSE map, FLIP map), metrics, their noise floors (``floors``, as
    :func:`matedit.core.metrics.noise_floor`; None where a metric has none) and the 10x rule of one stage."""
    approx = np.nan_to_num(np.asarray(approx, dtype=np.float32))
    ref = np.nan_to_num(np.asarray(ref, dtype=np.float32))
    metrics = compare(approx, ref, exposure=exposure)
    err = relmse_map(approx, ref)
    vmax = robust_max(err)
    _, fmap = flip(approx, ref, exposure=exposure)
    noise = float(floors.get("relmse") or 0.0)
    rec = {
        "stage": stage, "metrics": metrics, "noise_floor_relmse": noise, "floors": floors,
        "at_floor": {m: at_floor(m, metrics[m], floors.get(m)) for m in metrics},
        "converged": converged(noise, metrics["relmse"]),
        "error_vmax": vmax, "mean_ratio": float(approx.mean() / max(float(ref.mean()), 1e-12)),
        "finite": bool(np.isfinite(approx).all()), "min": float(approx.min()),
        "images": {"approx": sink.radiance("approx", approx), "reference": sink.radiance("reference", ref),
                   "error": sink.error("error", err, vmax), "flip": sink.error("flip", fmap, 1.0)},
        **(extra or {}),
    }
    if mask is not None and mask.any():
        rec["masked"] = {"relmse": relmse(approx, ref, mask=mask), "flip": flip(approx, ref, mask=mask)[0],
                         "pixels": int(mask.sum())}
        if ref_result is not None:
            mf = _floors(ref_result, exposure, mask=mask)
            rec["masked"]["floors"] = mf
            rec["masked_noise_relmse"] = mf["relmse"]
    return rec


def _floors(ref, exposure: float, mask=None) -> dict:
    """Every metric's noise floor against a cached reference (its two halves)."""
    return noise_floor(ref.half_a, ref.half_b, spp_a=ref.half_spp[0], spp_b=ref.half_spp[1], exposure=exposure,
                       mask=mask)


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


def _stage_section(ctx: _SceneContext, stage: str, spp: int, sink: ImageSink, progress: bool) -> dict:
    """One stage against its reference of ``spp`` samples per pixel (``gbuffer``: an AOV render of at most
    64; ``shadow``: exact, no spp)."""
    s = ctx.settings
    if stage in _COMPARE:
        t0 = time.perf_counter()
        c = compare_stage(ctx.path, stage, res=tuple(s.res), approx_settings=s.approx_settings(), ref_spp=spp,
                          seed=s.seed, variant=s.variant, exposure=s.exposure, progress=progress)
        m = c.metrics
        extra = {k: m[k] for k in ("shadow_disagreement", "away_from_shadow_edges", "away_from_all_edges", "gbuffer")
                 if k in m}
        extra.update(reference=m["reference"], ref_spp=spp, approx_s=m["timings"]["approx_s"],
                     total_s=time.perf_counter() - t0)
        if stage == "shadow":                       # exact shadow rays: no noise at all
            floors = {"relmse": 0.0, "rmse": 0.0, "flip": 0.0, "ssim": 1.0}
        elif stage in LADDER_STAGES:                # the cached reference compare_stage used (a cache hit)
            floors = _floors(cached_reference(ctx.path, stage, res=tuple(s.res), spp=spp, seed=s.seed,
                                              variant=s.variant, progress=progress,
                                              settings=reference_settings(stage)), s.exposure)
        else:                                       # the G-buffer's AOV halves are not kept: relMSE only
            floors = {"relmse": float(m["noise_floor_relmse"]), "rmse": None, "flip": None, "ssim": None}
        return _stage_record(sink, stage, c.approx, c.reference, exposure=s.exposure, floors=floors, extra=extra)

    ref = cached_reference(ctx.path, stage, res=tuple(s.res), spp=spp, seed=s.seed, variant=s.variant,
                           progress=progress, settings=reference_settings(stage))
    r = ctx.renderer()
    t0 = time.perf_counter()
    result = r.render(stage)
    approx_s = time.perf_counter() - t0
    extra = {"reference": {"method": ref.method, "spp": ref.spp, "timings": ref.timings, "noise_relmse": ref.noise_relmse},
             "ref_spp": ref.spp, "approx_s": approx_s,
             "approx_settings": {"prc": r.prc.asdict(), **r.base.settings.asdict()}}
    mask = None
    if "translucent_mask" in result.channels:               # translucent, and full on a scene with a medium
        mask = np.asarray(result.channels["translucent_mask"]) > 0.999
    if stage in _PRC:
        extra["prc_stats"] = {k: v for k, v in r.stats().items() if k != "changes"}
    return _stage_record(sink, stage, result.image, ref.image, exposure=s.exposure, floors=_floors(ref, s.exposure),
                         extra=extra, mask=mask, ref_result=ref)


def cached_ladder(scene_path, stage: str, s: ReportSettings) -> list[int]:
    """The rungs of the ladder (:func:`~matedit.app.report.converge.ladder`) whose reference of ``stage``
    is in the reference cache (nothing is rendered)."""
    return [n for n in ladder(s.ref_spp)
            if find_cached_reference(scene_path, stage, res=tuple(s.res), spp=n, seed=s.seed, variant=s.variant,
                                     settings=reference_settings(stage)) is not None]


def _workers() -> int:
    """The passes the active cluster runs at once (its workers' threads), 1 in-process."""
    cluster = active_cluster()
    return max(sum(cluster.workers.values()), 1) if cluster is not None else 1


def stage_sections(cache: SectionCache, scene_path: Path, shash: str, s: ReportSettings, progress: bool,
                   budget: RefBudget | None = None) -> list:
    """The stage records of one scene (cached or computed), in :data:`STAGE_ORDER`, each against a reference
    converged by the 10x rule where one is cached or the budget allows (:mod:`.converge`).

    Each stage of :data:`LADDER_STAGES` is computed against its pilot (``ref_spp``, rendered if missing) and
    then its cached ladder references, smallest first, until one is converged. A stage converged at none gets the
    spp it needs and its time; with ``budget`` (``--ref-budget``) the missing references are rendered, the
    noisiest stages first, while it lasts (the plan printed before), and the stage computed again.

    On a cluster (:meth:`SectionCache.get_or_compute_many`) the sections of each round run as tasks at once,
    after the references they need are rendered into the reference cache as pass tasks
    (:func:`_prefetch_references`)."""
    ctx = _SceneContext(scene_path, s)
    recs: dict = {}
    order: list = []
    todo: dict = {}                                      # stage -> the spp still to try, ascending
    for st in supported_stages(scene_path):
        if s.stages is not None and st not in s.stages:
            continue
        order.append(st)
        if st in _PER_TEXEL:
            recs[st] = {"stage": st, "per_texel": True}
        elif st in LADDER_STAGES:
            # The pilot (``ref_spp``) always, rendered if missing: the rungs a run tries must not depend on
            # what an earlier section of the same run happened to render (a re-run re-uses every section).
            todo[st] = sorted({s.ref_spp, *cached_ladder(scene_path, st, s)})
        else:
            todo[st] = [min(s.ref_spp, 64) if st == "gbuffer" else s.ref_spp]
    tried: dict = {st: [] for st in todo}
    while todo:                                          # rounds: every undecided stage at its next spp
        batch = [(st, spps[0]) for st, spps in todo.items()]
        items = [_item(ctx, scene_path, shash, s, st, spp, progress) for st, spp in batch]
        if active_cluster() is not None:
            _prefetch_references(cache, scene_path, s, items, progress)
        for (st, spp), rec in zip(batch, cache.get_or_compute_many(items)):
            recs[st] = rec
            tried[st].append(spp)
            todo[st] = todo[st][1:]
            if rec["converged"] or not todo[st] or st not in LADDER_STAGES:
                del todo[st]
    _converge(cache, ctx, scene_path, shash, s, recs, tried, budget, progress)
    ctx.close()
    return [{**recs[st], "anchor": f"{scene_path.stem}-{st}"} for st in order]


def _item(ctx, scene_path: Path, shash: str, s: ReportSettings, st: str, spp: int, progress: bool):
    """``(label, inputs, compute)`` of one stage section against a reference of ``spp``."""
    approx_kw = ({"shadow": s.shadow_res} if st in _COMPARE else
                 {"shadow": s.shadow_res, "caches": s.caches, "lumitexel": s.lumitexel_size})
    inputs = {"section": "stage", "stage": st, "scene_hash": shash, "res": list(s.res), "ref_spp": spp,
              "seed": s.seed, "exposure": s.exposure, **approx_kw}
    return (f"{scene_path.name}: {st} ({spp} spp reference)", inputs,
            lambda sink: _stage_section(ctx, st, spp, sink, progress))


def _need(rec: dict, s: ReportSettings, tried: list) -> dict:
    """A ladder stage's ``convergence`` entry: the spp tried; if not converged, the spp the rule needs and
    its estimated time (:func:`~matedit.app.report.converge.needed_spp`, from this record as the pilot)."""
    info = {"rule": RULE, "tried_spp": list(tried), "spp": rec["ref_spp"]}
    if not rec["converged"]:
        n = needed_spp(rec["ref_spp"], rec["noise_floor_relmse"], rec["metrics"]["relmse"], s.ref_spp)
        rate = (rec.get("reference") or {}).get("timings", {}).get("samples_per_s")
        info.update(needs_spp=n["spp"], estimate_spp=n["estimate"], approx_error=n["approx_error"],
                    estimate_s=render_seconds(n["spp"], s.res, rate, _workers()), workers=_workers())
    return info


def _converge(cache, ctx, scene_path: Path, shash: str, s: ReportSettings, recs: dict, tried: dict,
              budget: RefBudget | None, progress: bool) -> None:
    """Fill each ladder stage's ``convergence`` entry; while the budget lasts, render the references the
    unconverged stages need (noisiest first; the plan printed before each round) and compute them again,
    until converged, out of budget, or no closer (each new estimate comes from the better pilot)."""
    ladder_stages = [st for st in tried if st in LADDER_STAGES]
    for st in ladder_stages:
        recs[st]["convergence"] = _need(recs[st], s, tried[st])
    for _ in range(LADDER_STEPS):
        need = [st for st in ladder_stages if "needs_spp" in recs[st]["convergence"]
                and recs[st]["convergence"]["needs_spp"] > recs[st]["ref_spp"]]
        if not need or budget is None or budget.left <= 0:
            return
        plan = sorted(need, key=lambda st: -recs[st]["noise_floor_relmse"])    # where the noise is: first
        est = {st: recs[st]["convergence"]["estimate_s"] for st in plan}
        media = describe_scene(scene_path).has_media
        renders = {}                                 # (render, spp) -> seconds: a shared render counted once
        for st in plan:
            renders[(render_group(st, media), recs[st]["convergence"]["needs_spp"])] = est[st] or 0.0
        log_progress(f"[report] {scene_path.name}: references short of the {RULE:g}x rule (budget left "
                     f"{budget.left:.0f} s of {budget.total:.0f} s): " + "; ".join(
                         f"{st} needs {recs[st]['convergence']['needs_spp']} spp, {format_minutes(est[st])}"
                         for st in plan) + f"; in all {format_minutes(sum(renders.values()))} "
                     f"({len(renders)} render(s))", progress)
        moved = False
        for st in plan:
            spp = recs[st]["convergence"]["needs_spp"]
            have = [n for n in cached_ladder(scene_path, st, s) if n >= spp]     # e.g. made by a sibling's render
            if not have:
                if not budget.allows(est[st]):
                    log_progress(f"[report] {scene_path.name}: {st}: {spp} spp would take {format_minutes(est[st])}, "
                                 f"more than the {budget.left:.0f} s left: not rendered", progress)
                    continue
                log_progress(f"[report] {scene_path.name}: rendering the {st} reference at {spp} spp "
                             f"({format_minutes(est[st])})", progress)
                t0 = time.perf_counter()
                cached_reference(scene_path, st, res=tuple(s.res), spp=spp, seed=s.seed, variant=s.variant,
                                 progress=progress, settings=reference_settings(st))
                budget.take(time.perf_counter() - t0)
                have = [spp]
            rec = cache.get_or_compute(*_item(ctx, scene_path, shash, s, st, have[0], progress))
            tried[st].append(have[0])
            rec["convergence"] = {**_need(rec, s, tried[st]), "rendered_for_budget": True}
            recs[st] = rec
            moved = True
        if not moved:
            return


def _prefetch_references(cache: SectionCache, scene_path: Path, s: ReportSettings, items, progress: bool) -> None:
    """Render the references of the sections ``items`` that miss the section cache, each as pass tasks on the
    active cluster (through :func:`reference.cache.cached_reference`, so the section tasks then find them in
    the reference cache), with the arguments :func:`_stage_section` and ``compare_stage`` use."""
    for label, inputs, _ in items:
        st = inputs["stage"]
        if st not in stage_table.reference_image_stages() or cache.has(inputs):
            continue
        cached_reference(scene_path, st, res=tuple(s.res), spp=inputs["ref_spp"], seed=s.seed, variant=s.variant,
                         progress=progress, settings=reference_settings(st))


def converged_text(rec: dict) -> str:
    """The stage row's "converged" cell: ``yes``, or what converging would take (spp and time)."""
    if rec.get("converged"):
        return "yes"
    c = rec.get("convergence") or {}
    if rec.get("stage") == "gbuffer":
        return (f"no (an AOV reference of {rec.get('ref_spp')} spp: its noise lies on silhouettes only, where "
                "the table's interior rows leave it out)")
    if "needs_spp" not in c:
        return "no"
    est = c.get("estimate_s")
    where = (f"rerun with --ref-budget {math.ceil(est * 1.2 / 60) * 60:.0f} or on a cluster" if est is not None
             else "rerun with --ref-budget SECONDS or on a cluster")
    return f"no — needs {c['needs_spp']} spp, {format_minutes(est)} ({where})"


def _with_floor(rec: dict, m: str, value=None, floors=None) -> str:
    """A metric's cell: its value, its noise floor beside it, "at floor" within FLOOR_FACTOR of it."""
    v = rec["metrics"][m] if value is None else value
    fl = (rec.get("floors") or {}).get(m) if floors is None else floors.get(m)
    if fl is None:
        return num(v)
    mark = " <b>at floor</b>" if at_floor(m, v, fl) else ""
    return f'{num(v)} <span class="floor">(floor {num(fl)})</span>{mark}'


def _stage_html(rec: dict, relmse_vmax: float, relmse_scale: str) -> str:
    if rec.get("per_texel"):
        return (f'<h3 id="{rec["anchor"]}">{rec["stage"]}</h3><p class="note">{html.escape(STAGE_NOTES[rec["stage"]])}.'
                "</p>")
    m = rec["metrics"]
    im = rec["images"]
    rows = [["relMSE (its noise floor)", _with_floor(rec, "relmse")], ["FLIP (floor)", _with_floor(rec, "flip")],
            ["SSIM (floor)", _with_floor(rec, "ssim")], ["RMSE (floor)", _with_floor(rec, "rmse")],
            ["reference noise (relMSE of its estimate)", num(rec["noise_floor_relmse"])],
            [f"reference converged (noise <= relMSE / {RULE:g})", html.escape(converged_text(rec))],
            ["mean approx / reference", num(rec["mean_ratio"])]]
    if "masked" in rec:
        mf = rec["masked"].get("floors") or {}
        rows += [["relMSE on the object's pixels (floor)", _with_floor(rec, "relmse", rec["masked"]["relmse"], mf)],
                 ["FLIP on the object's pixels (floor)", _with_floor(rec, "flip", rec["masked"]["flip"], mf)],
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
    summary = [[f'<a href="#{r["anchor"]}">{r["stage"]}</a>', _with_floor(r, "relmse"), _with_floor(r, "flip"),
                _with_floor(r, "ssim"), str(r["ref_spp"]) if (r.get("reference") or {}).get("spp") else "–",
                html.escape(converged_text(r))] for r in sc["stages"] if not r.get("per_texel")]
    return (table(summary, ["stage", "relMSE (floor)", "FLIP (floor)", "SSIM (floor)", "ref. spp", "converged"])
            + f'<p class="note">{html.escape(FLOORS_NOTE)}</p>'
            + "".join(_stage_html(r, *scale) for r, scale in zip(sc["stages"], _relmse_scales(sc))))


#: How the floors beside each value are made (printed under each scene's table).
FLOORS_NOTE = (
    "Noise floors: every metric is also computed between the reference's two independent halves (even and odd "
    "passes). relMSE and RMSE are scaled to the reference's full sample count: the halves differ with the variance "
    "of each, i.e. 4x the variance of the full estimate against its expectation (equal halves; n_a n_b / n^2 in "
    "general), so the floor is the squared difference over 4 -- the relMSE an exact image would score against "
    "this reference (an approximation with its own error e scores about e + floor; path tracing at the "
    "reference's spp about 2x the floor). FLIP and SSIM are not linear in the noise's variance, so there is no "
    "sound scaling: their floor is the halves' value, each half holding half the samples, an upper bound of what "
    "the reference's noise alone gives (for SSIM a lower bound). A value within "
    f"{FLOOR_FACTOR:g}x of its floor (for SSIM: 1 - SSIM within {FLOOR_FACTOR:g}x of 1 - floor) is marked "
    f"\"at floor\": it measures the reference's noise more than the approximation. Converged: the reference's "
    f"noise is at most 1/{RULE:g} of the approx's relMSE against it; its spp is the smallest of ref_spp x 4^k "
    "cached that is, else the time a converged one would take is given.")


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
