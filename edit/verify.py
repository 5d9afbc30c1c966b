"""Check an edit against Mitsuba: re-render the edited scene and measure it against the paint.

:func:`verify_edit` path-traces the edited scene (``reference.render_reference``, stage ``full``, through
our ``phong`` plugin) at the edit's resolution and returns the image and the metrics DESIGN.md section 6
asks for:
``painted``            ΔE2000 of the Mitsuba re-render against the paint colour (where the paint is soft, weight
                       below 1, the colour it shows over the approx render before the edit:
                       :meth:`edit.paint.Paint.shown`, what the solve aims at), in the painted pixels that
                       lie on a surface (median, mean, 90th percentile)
``approx_vs_mitsuba``  ΔE2000 of the approx after-render against the re-render: median over the covered
                       image and over the paint; the standard metrics (:func:`matedit.core.metrics.compare`)
``outside_paint``      change before -> after outside the paint, ΔE2000 (approx renders, and Mitsuba's when a
                       before re-render is given): median, 99th percentile, fraction of pixels above 1 and 2
``noise_floor``        the re-render's own noise: relMSE of its halves and the median ΔE2000 between them in
                       the paint (each half has half the samples, so the full re-render's own ΔE noise is
                       about half of that; a ΔE below it cannot be told from noise)
``painted_approx``     ΔE2000 of the approx before- and after-renders against the paint
``edited_objects``     with ``object_ids``: per edited object (by name with ``names``), over its pixels: the
                       median ΔE2000 of the approx after-render against the re-render, and of the re-render
                       against the paint in its painted pixels; ``translucent`` marks a medium edit's object
                       (a scene with media is re-rendered by ``volpath``)
``painted_before``     with a Mitsuba render of the input scene: its ΔE2000 to the paint, and
``painted_moved``      how far the edit moved Mitsuba's pixels towards the paint (median ΔE before and
                       after, their difference, the fraction of painted pixels that came closer)
"""
from __future__ import annotations

import numpy as np

import reference
from matedit.core.color import display
from matedit.core.metrics import compare, delta_e2000
from reference.media import translucent_shapes
from reference.render import ReferenceSettings, render_reference

from .settings import EditSettings

__all__ = ["verify_edit", "delta_e_map", "paint_delta_e", "change_stats"]


def delta_e_map(a, b, *, exposure: float = 1.0) -> np.ndarray:
    """ΔE2000 between two radiance images (HxW)."""
    return delta_e2000(display(np.nan_to_num(a), exposure=exposure), display(np.nan_to_num(b), exposure=exposure))


def paint_delta_e(image, paint, approx_before, *, exposure: float = 1.0, covered=None) -> np.ndarray:
    """ΔE2000 of a render against the paint: the one map of how far an image is from what was painted.

    ``image`` (HxWx3 radiance, e.g. a Mitsuba re-render) is displayed under ``exposure`` and compared with
    what the paint shows laid over ``approx_before`` (the approx render before the paint,
    :meth:`edit.paint.Paint.shown`: the paint colour where its weight is 1, the blend the solve aims at where
    it is soft), in the painted pixels that are ``covered`` (HxW bool, e.g. on a surface; default all). 0
    elsewhere. :func:`verify_edit` and the studio's verify stream both read it.

    Returns
    -------
    numpy.ndarray (H, W)
    """
    scored = paint.mask if covered is None else paint.mask & np.asarray(covered, dtype=bool)
    disp = display(np.nan_to_num(image), exposure=exposure)
    wanted = paint.shown(approx_before)
    return np.where(scored, delta_e2000(disp, np.where(paint.mask[..., None], wanted, disp)), 0.0)


def _stats(v: np.ndarray) -> dict:
    if v.size == 0:
        return {"pixels": 0}
    return {"pixels": int(v.size), "median": float(np.median(v)), "mean": float(np.mean(v)),
            "p90": float(np.percentile(v, 90)), "max": float(np.max(v))}


def change_stats(before, after, outside: np.ndarray, *, exposure: float = 1.0) -> tuple[dict, np.ndarray]:
    """ΔE2000 of before vs after over ``outside`` pixels, and the HxW ΔE map."""
    de = delta_e_map(before, after, exposure=exposure)
    v = de[outside]
    out = {"pixels": int(v.size), "median": float(np.median(v)) if v.size else 0.0,
           "p99": float(np.percentile(v, 99)) if v.size else 0.0,
           "fraction_above_1": float(np.mean(v > 1.0)) if v.size else 0.0,
           "fraction_above_2": float(np.mean(v > 2.0)) if v.size else 0.0}
    return out, de


def verify_edit(edited_scene, paint, approx_before, approx_after, *, res, spp: int = EditSettings.verify_spp,
                seed: int = 0, exposure: float = 1.0, coverage=None, reference_before=None, object_ids=None,
                edited=(), names=None, progress: bool = False):
    """Re-render the edited scene with Mitsuba and measure it (module docstring).

    Parameters
    ----------
    edited_scene : str or Path
        The edited ``scene.xml``.
    paint : edit.paint.Paint
    approx_before, approx_after : numpy.ndarray (H, W, 3)
    res : (int, int)
        Resolution of the edit.
    spp : int
        Samples per pixel of the re-render (default ``EditSettings.verify_spp``).
    coverage : numpy.ndarray (H, W), optional
        Fraction of each pixel on a surface (the painted pixels scored are those with coverage > 0).
    reference_before : numpy.ndarray (H, W, 3), optional
        A Mitsuba render of the input scene (same settings), for the change outside the paint in Mitsuba.
    object_ids : numpy.ndarray (H, W), optional
        Each pixel's object id; with ``edited`` (ids of the objects whose BRDF changed), the change outside
        the paint is also split into ``on_edited`` (the rest of the edited surfaces: the change spreading
        over them, wanted) and ``elsewhere`` (other objects: reflections and colour bleeding of the edit);
        and ``edited_objects`` is measured per edited object.
    names : list of str, optional
        Object names by id (``edited_objects``' keys; default the ids).
    progress : bool
        Show the re-render's progress (:func:`reference.render.render_reference`).

    Returns
    -------
    image : numpy.ndarray (H, W, 3)
    metrics : dict
    maps : dict of str to numpy.ndarray (H, W)
        ``delta_e_paint`` (re-render vs paint, 0 outside), ``delta_e_approx`` (approx vs Mitsuba),
        ``change_approx`` (and ``change_mitsuba``): ΔE maps.
    """
    scene = reference.load_scene(edited_scene, res=tuple(res))
    result = render_reference(scene, "full", ReferenceSettings(spp=int(spp), seed=int(seed)), progress=progress)
    image = np.nan_to_num(result.image).astype(np.float32)
    covered = np.ones(paint.mask.shape, bool) if coverage is None else coverage > 0
    scored = paint.mask & covered
    wanted = paint.shown(approx_before)          # where the paint is soft (weight < 1): the paint over the render
    de_paint = paint_delta_e(image, paint, approx_before, exposure=exposure, covered=covered)
    de_approx = delta_e_map(approx_after, image, exposure=exposure)
    halves = delta_e_map(result.half_a, result.half_b, exposure=exposure)
    outside = ~paint.mask & covered
    change_a, map_a = change_stats(approx_before, approx_after, outside, exposure=exposure)
    regions = {}
    if object_ids is not None:
        on_edited = np.isin(np.asarray(object_ids), np.asarray(list(edited), dtype=np.int64)) & outside
        regions = {"on_edited": on_edited, "elsewhere": outside & ~on_edited}

    def by_region(change_map):
        out = {}
        for name, region in regions.items():
            v = change_map[region]
            out[name] = {"pixels": int(v.size), "median": float(np.median(v)) if v.size else 0.0,
                         "fraction_above_2": float(np.mean(v > 2.0)) if v.size else 0.0}
        return out
    change_a["regions"] = by_region(map_a)
    metrics = {
        "painted": _stats(de_paint[scored]),
        "approx_vs_mitsuba": {"delta_e_median_image": float(np.median(de_approx[covered])),
                              "delta_e_median_paint": float(np.median(de_approx[scored])) if scored.any() else None,
                              **compare(approx_after, image)},
        "outside_paint": {"approx": change_a},
        "noise_floor": {"relmse": float(result.noise_relmse),
                        "delta_e_halves_median_paint": float(np.median(halves[scored])) if scored.any() else None,
                        "delta_e_halves_median_image": float(np.median(halves[covered]))},
        "reference": {"spp": int(result.spp), "seed": int(seed), "method": result.method,
                      "timings": result.timings, "nonfinite": int(result.nonfinite)},
    }
    if object_ids is not None:
        ids = np.asarray(object_ids)
        media = {int(o) for o in translucent_shapes(scene.shapes())}
        per = {}
        for o in edited:
            on = (ids == o) & covered
            key = names[o] if names is not None else str(o)
            per[key] = {"pixels": int(on.sum()), "translucent": int(o) in media,
                        "approx_delta_e_median": float(np.median(de_approx[on])) if on.any() else None,
                        "painted_delta_e_median": (float(np.median(de_paint[on & scored])) if (on & scored).any()
                                                   else None)}
        metrics["edited_objects"] = per
    maps = {"delta_e_paint": de_paint, "delta_e_approx": de_approx, "change_approx": map_a}
    de_paint_approx = delta_e2000(display(np.nan_to_num(approx_before[scored]), exposure=exposure), wanted[scored])
    metrics["painted_approx"] = {"before": _stats(de_paint_approx),
                                 "after": _stats(delta_e2000(display(np.nan_to_num(approx_after[scored]),
                                                                     exposure=exposure), wanted[scored]))}
    if reference_before is not None:
        reference_before = np.nan_to_num(np.asarray(reference_before, dtype=np.float32))
        change_m, map_m = change_stats(reference_before, image, outside, exposure=exposure)
        change_m["regions"] = by_region(map_m)
        metrics["outside_paint"]["mitsuba"] = change_m
        maps["change_mitsuba"] = map_m
        de_before = paint_delta_e(reference_before, paint, approx_before, exposure=exposure, covered=covered)
        metrics["painted_before"] = _stats(de_before[scored])
        if scored.any():
            metrics["painted_moved"] = {
                "median_before": float(np.median(de_before[scored])), "median_after": float(np.median(de_paint[scored])),
                "median_reduction": float(np.median(de_before[scored]) - np.median(de_paint[scored])),
                "fraction_closer": float(np.mean(de_paint[scored] < de_before[scored]))}
        maps["delta_e_paint_before"] = de_before
    return image, metrics, maps
