"""Stage comparison: the fast path against its ground truth, one stage at a time (DESIGN.md sections 4-5).

:func:`compare_stage` renders a stage with ``approx`` and its ground truth with ``reference`` on the same
scene and film, computes the metrics of :func:`matedit.core.metrics.compare`, and writes
``approx.exr/png``, ``reference.exr/png``, ``error.png`` (the relMSE map) and ``metrics.json``.

==========  ===============================================  ====================================
stage       approx image                                     ground truth
==========  ===============================================  ====================================
gbuffer     ``kd`` (albedo) of the box-filtered G-buffer;    Mitsuba's ``aov`` integrator (same
            position, shading normal, shape index besides    sensor, box filter): ``albedo``,
                                                             ``position``, ``sh_normal``,
                                                             ``shape_index``
shadow      light-weighted shadow-map visibility             the same with exact shadow rays
                                                             (:mod:`reference.visibility`) at the
                                                             same G-buffer samples
direct      Phong direct light with shadow maps              ``direct`` reference (paths of length
                                                             2), cached (:mod:`reference.cache`)
translucent direct light + dipole splatting                  ``translucent`` reference (volpath),
                                                             cached
indirect1   radiance caches, one-bounce lumitexels           ``indirect1`` (paths of length 3)
indirect    radiance caches, iterated lumitexels             ``indirect`` (length >= 3)
full        direct + indirect (+ translucent objects)        ``full`` (path tracing), cached
==========  ===============================================  ====================================

The cache stages render with :class:`approx.prc.PRCRenderer` (``prc_settings``); their references come
from one depth-split render (:mod:`reference.cache` stores all four depth stages together).

The helpers :func:`exact_light_samples`, :func:`shadow_disagreement` and :func:`shadow_edge_mask` are the
shared definitions the tests and ``scripts/bench_direct.py`` use too.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

import reference
from approx.direct import light_samples, weighted_visibility
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.settings import ApproxSettings, PRCSettings
from approx.translucent_transmittance import MediumTable, exact_transmittance_fn
from matedit.core import stages
from matedit.core.errors import UserError
from matedit.core.imageio import all_or_none, write_exr, write_json, write_png, write_png_uint8
from matedit.core.metrics import compare, error_map_image, relmse, relmse_map
from matedit.core.provenance import provenance
from reference.cache import cached_reference
from reference.render import ReferenceSettings, noise_relmse
from reference.scene import scene_hash
from reference.visibility import exact_visibility

__all__ = [
    "COMPARE_STAGES",
    "DISAGREEMENT_THRESHOLD",
    "StageComparison",
    "exact_light_samples",
    "pixel_visibility",
    "shadow_disagreement",
    "shadow_edge_mask",
    "gbuffer_reference",
    "gbuffer_metrics",
    "interior_mask",
    "compare_stage",
    "output_names",
]

#: Stages :func:`compare_stage` knows: those with an image ground truth (:mod:`matedit.core.stages`).
COMPARE_STAGES = stages.compare_stages()
#: A pixel's shadow-map visibility *disagrees* with the exact one when they differ by more than this
#: (visibility of a pixel: the mean over its lit samples, in [0, 1]).
DISAGREEMENT_THRESHOLD = 0.5
#: Default half-width (pixels) of the neighbourhood in which exact visibility must be constant for a
#: pixel to count as "away from shadow edges", at 512 pixels across; scaled with the image width.
EDGE_RADIUS_AT_512 = 2


# --------------------------------------------------------------------------------------------------------
# Shadows: exact visibility at the G-buffer samples, disagreement, edge mask
# --------------------------------------------------------------------------------------------------------

def exact_light_samples(renderer):
    """:class:`approx.direct.LightSamples` of a renderer's G-buffer with *exact* visibility (shadow rays).

    Irradiance and directions are those of the approx path (the same code); only visibility differs, so
    that the two differ by the shadow-map approximation alone. Where the renderer's shadow maps see through
    translucent objects (``TranslucentSettings.light_transmittance``), so do these rays
    (:func:`approx.translucent_transmittance.exact_transmittance_fn`, per channel). Evaluated.
    """
    sd = renderer.scene_data
    gb = renderer.gbuffer()
    atlas = renderer.shadow_maps()
    if atlas.tau is not None:
        visibility = exact_transmittance_fn(sd, MediumTable(sd), layers=renderer.translucent_settings.transmittance_layers)
    else:
        def visibility(i, p, ng, active):
            return exact_visibility(sd.scene, sd.lights[i], p, ng, active)

    samples = light_samples(gb.points, gb.wo, sd.lights, visibility)
    dr.eval(samples)
    return samples


def pixel_visibility(gbuffer, samples) -> tuple[np.ndarray, np.ndarray]:
    """Per light and pixel: the mean visibility over the pixel's lit samples, and their count.

    Parameters
    ----------
    gbuffer : approx.gbuffer.GBuffer
    samples : approx.direct.LightSamples

    Returns
    -------
    visibility : numpy.ndarray
        ``lights x H x W`` in [0, 1]; NaN where no sample of the pixel receives that light.
    lit : numpy.ndarray
        ``lights x H x W``, the fraction of the pixel's samples that receive the light (irradiance > 0).
    """
    vis, lit = [], []
    for e, v in zip(samples.irradiance, samples.visibility):
        if isinstance(v, mi.Color3f):           # through translucent objects: per channel, here their mean
            v = (v.x + v.y + v.z) / 3.0
        reaches = dr.max(e) > 0.0
        count = gbuffer.resolve(reaches)
        total = gbuffer.resolve(dr.select(reaches, v, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            vis.append(np.where(count > 0, total / np.maximum(count, 1e-30), np.nan))
        lit.append(count)
    shape = (0, gbuffer.height, gbuffer.width)
    return (np.array(vis, dtype=np.float64).reshape(-1, *shape[1:]) if vis else np.zeros(shape),
            np.array(lit, dtype=np.float64).reshape(-1, *shape[1:]) if lit else np.zeros(shape))


def shadow_disagreement(approx_vis: np.ndarray, exact_vis: np.ndarray, *,
                        threshold: float = DISAGREEMENT_THRESHOLD) -> dict:
    """Where shadow-map visibility disagrees with exact visibility.

    Parameters
    ----------
    approx_vis, exact_vis : numpy.ndarray
        ``lights x H x W`` from :func:`pixel_visibility` (NaN = the light does not reach the pixel).
    threshold : float
        A pixel disagrees for a light where the two differ by more than this.

    Returns
    -------
    dict
        ``map`` (HxW bool: disagrees for some light), ``fraction`` (of the pixels some light reaches),
        ``fraction_of_all`` (of all pixels), ``pixels`` (count), ``lit_pixels``, ``per_light``
        (fractions), ``mean_abs`` (mean |difference| over lit pixel-light pairs), ``acne`` (fraction of
        lit pairs darker by more than the threshold: spurious shadow) and ``leak`` (brighter: light through
        an occluder or peter-panning).
    """
    a, e = np.asarray(approx_vis, dtype=np.float64), np.asarray(exact_vis, dtype=np.float64)
    lit = ~np.isnan(e)
    diff = np.where(lit, np.nan_to_num(a) - np.nan_to_num(e), 0.0)
    bad = np.abs(diff) > threshold
    bad_map = bad.any(axis=0) if bad.ndim == 3 and bad.shape[0] else np.zeros(a.shape[1:], dtype=bool)
    lit_map = lit.any(axis=0) if lit.ndim == 3 and lit.shape[0] else np.zeros(a.shape[1:], dtype=bool)
    n_lit = int(lit_map.sum())
    pairs = max(int(lit.sum()), 1)
    return {
        "map": bad_map,
        "fraction": float(bad_map.sum() / n_lit) if n_lit else 0.0,
        "fraction_of_all": float(bad_map.mean()) if bad_map.size else 0.0,
        "pixels": int(bad_map.sum()),
        "lit_pixels": n_lit,
        "per_light": [float(b.sum() / max(int(m.sum()), 1)) for b, m in zip(bad, lit)],
        "mean_abs": float(np.abs(diff)[lit].mean()) if lit.any() else 0.0,
        "acne": float((diff < -threshold).sum() / pairs),
        "leak": float((diff > threshold).sum() / pairs),
        "threshold": threshold,
    }


def shadow_edge_mask(exact_vis: np.ndarray, radius: int) -> np.ndarray:
    """Pixels *away from shadow edges*: exact visibility constant within a ``(2 radius + 1)^2`` window.

    Parameters
    ----------
    exact_vis : numpy.ndarray
        ``lights x H x W`` exact pixel visibility (NaN = light does not reach the pixel; ignored).
    radius : int
        Window half-width in pixels.

    Returns
    -------
    numpy.ndarray
        HxW bool: True where, for every light, every lit pixel of the window has the same visibility
        (all 0 or all 1 and no partly shadowed pixel).
    """
    v = np.asarray(exact_vis, dtype=np.float64)
    keep = np.ones(v.shape[1:], dtype=bool)
    k = int(radius)
    for layer in v:
        lo = np.where(np.isnan(layer), np.inf, layer)
        hi = np.where(np.isnan(layer), -np.inf, layer)
        win_lo = sliding_window_view(np.pad(lo, k, constant_values=np.inf), (2 * k + 1, 2 * k + 1)).min(axis=(2, 3))
        win_hi = sliding_window_view(np.pad(hi, k, constant_values=-np.inf), (2 * k + 1, 2 * k + 1)).max(axis=(2, 3))
        constant = ~(win_hi - win_lo > 1e-6)          # also True where the window holds no lit pixel
        keep &= constant
    return keep


# --------------------------------------------------------------------------------------------------------
# G-buffer: Mitsuba AOVs
# --------------------------------------------------------------------------------------------------------

_AOVS = "position:position,normal:sh_normal,shape_index:shape_index,kd:albedo"


def gbuffer_reference(scene, *, spp: int, seed: int = 0) -> dict:
    """Mitsuba's ``aov`` integrator on the scene's own sensor: ``position``, ``normal``, ``shape_index``, ``kd``.

    Two independent halves (seeds ``2 seed`` and ``2 seed + 1``, ``spp / 2`` each) give the noise estimate.

    Returns
    -------
    dict
        HxW(x3) float32 images of the full render, ``"halves"``: the two half renders (same keys), and
        ``"spp"``.
    """
    if spp < 2:
        raise UserError(f"--ref-spp {spp}", "the G-buffer reference needs at least 2 samples per pixel",
                        "use --ref-spp 2 or more")
    integrator = mi.load_dict({"type": "aov", "aovs": _AOVS})
    halves = []
    for k in range(2):
        raw = np.array(integrator.render(scene, seed=2 * seed + k, spp=spp // 2), dtype=np.float32)
        halves.append({"position": raw[..., 0:3], "normal": raw[..., 3:6], "shape_index": raw[..., 6],
                       "kd": raw[..., 7:10]})
    full = {key: 0.5 * (halves[0][key] + halves[1][key]) for key in halves[0]}
    return {**full, "halves": halves, "spp": 2 * (spp // 2)}


def interior_mask(gbuffer, *, normal_tolerance: float = 0.02) -> np.ndarray:
    """Pixels away from geometric edges: all samples of the pixel and of its 8 neighbours hit the same object
    with (nearly) the same shading normal.

    Parameters
    ----------
    gbuffer : approx.gbuffer.GBuffer
    normal_tolerance : float
        Largest ``1 - cos`` between the normals of the samples (within a pixel: ``1 - |mean normal|``) and
        between neighbouring pixels' mean normals: excludes creases (a box's edges) besides silhouettes.

    Returns
    -------
    numpy.ndarray
        HxW bool. Pixels that see nothing are excluded.
    """
    pts = gbuffer.points
    ident = dr.select(pts.valid, mi.Float(pts.object_id), -1.0)
    mean = gbuffer.resolve(ident)
    mean_sq = gbuffer.resolve(ident * ident)
    normal = gbuffer.resolve(pts.n).astype(np.float64)
    length = np.linalg.norm(normal, axis=-1)
    keep = (np.abs(mean_sq - mean * mean) < 1e-6) & (length > 1.0 - normal_tolerance)
    keep &= gbuffer.resolve(pts.valid) > 0.999
    unit = normal / np.maximum(length, 1e-12)[..., None]
    pad_id = np.pad(mean, 1, mode="edge")
    pad_n = np.pad(unit, ((1, 1), (1, 1), (0, 0)), mode="edge")
    h, w = mean.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            keep &= pad_id[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] == mean
            keep &= (pad_n[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] * unit).sum(axis=-1) > 1.0 - normal_tolerance
    return keep


def gbuffer_metrics(approx_images: dict, ref: dict, interior: np.ndarray) -> dict:
    """G-buffer errors against the AOV reference, on interior pixels and on the rest.

    Returns
    -------
    dict
        ``position_mae`` (mean |difference| per component, scene units), ``normal_deg`` (mean angle between
        the pixel-mean normals, degrees), ``kd_mae``, ``shape_index_mismatch`` (fraction of pixels whose mean
        shape index differs by more than 1e-3) -- each ``{"interior": ..., "edges": ...}`` -- and the
        reference's own noise on interior pixels (``*_noise``: the same error between its two halves, / 2).
    """
    def split(err):
        edges = ~interior
        return {"interior": float(err[interior].mean()) if interior.any() else 0.0,
                "edges": float(err[edges].mean()) if edges.any() else 0.0}

    def angle(a, b):
        na = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
        nb = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
        return np.degrees(np.arccos(np.clip((na * nb).sum(axis=-1), -1.0, 1.0)))

    out = {
        "position_mae": split(np.abs(approx_images["position"] - ref["position"]).mean(axis=-1)),
        "normal_deg": split(angle(approx_images["normal"], ref["normal"])),
        "kd_mae": split(np.abs(approx_images["kd"] - ref["kd"]).mean(axis=-1)),
        "shape_index_mismatch": split((np.abs(approx_images["shape_index"] - ref["shape_index"]) > 1e-3)
                                      .astype(np.float64)),
        "interior_fraction": float(interior.mean()),
    }
    h0, h1 = ref["halves"]
    # Each half has twice the variance of the full render: their difference / 2 estimates the full's error.
    out["position_noise"] = float((np.abs(h0["position"] - h1["position"]).mean(axis=-1)[interior]).mean() / 2) \
        if interior.any() else 0.0
    out["kd_noise"] = float((np.abs(h0["kd"] - h1["kd"]).mean(axis=-1)[interior]).mean() / 2) if interior.any() else 0.0
    return out


# --------------------------------------------------------------------------------------------------------
# The comparison
# --------------------------------------------------------------------------------------------------------

@dataclass
class StageComparison:
    """Result of :func:`compare_stage`: both images, the error map and the metrics (as in ``metrics.json``)."""
    stage: str
    approx: np.ndarray
    reference: np.ndarray
    error: np.ndarray
    metrics: dict
    files: dict


def compare_stage(scene_path, stage: str, *, res=None, approx_settings=None, ref_spp: int = 256,
                  out_dir=None, seed: int = 0, variant: str | None = None, exposure: float = 1.0,
                  edge_radius: int | None = None, progress: bool = False,
                  overwrite: bool = True, prc_settings=None) -> StageComparison:
    """Render one stage with approx and with its ground truth, and compare them.

    Parameters
    ----------
    scene_path : str or Path
        The scene's XML file.
    stage : str
        One of :data:`COMPARE_STAGES`.
    res : (int, int), optional
        Film size (width, height); default the scene's.
    approx_settings : approx.settings.ApproxSettings, optional
    ref_spp : int
        Samples per pixel of the reference (``direct``: cached reference; ``gbuffer``: AOV render;
        ``shadow`` traces one exact shadow ray per G-buffer sample and light and needs none).
    out_dir : str or Path, optional
        Where to write ``approx.exr/png``, ``reference.exr/png``, ``error.png``, ``metrics.json`` (and for
        ``shadow``, ``disagreement.png``); nothing is written if None.
    seed : int
        Reference seed.
    variant : str, optional
        Mitsuba variant (default as :func:`reference.use_variant`).
    exposure : float
        Display exposure of the PNGs, SSIM and FLIP.
    edge_radius : int, optional
        Half-width (pixels) of the shadow-edge neighbourhood of the masked ``direct`` metric; default
        :data:`EDGE_RADIUS_AT_512` scaled to the image width (at least 1).
    progress : bool
        Progress bar while a reference renders.
    overwrite : bool
        Replace existing files in ``out_dir`` (default True).
    prc_settings : approx.prc.PRCSettings, optional
        Radiance caches of ``indirect1``, ``indirect`` and ``full`` (default :class:`~approx.prc.PRCSettings`).

    Returns
    -------
    StageComparison

    Raises
    ------
    UserError
        For an unknown stage, a bad scene, setting or output folder.
    """
    if stage not in COMPARE_STAGES:
        raise UserError(f"--stage {stage}", "there is no stage comparison for this stage yet",
                        f"use one of {', '.join(COMPARE_STAGES)}")
    if out_dir is not None and not overwrite:
        for name in output_names(stage):
            if (Path(out_dir) / name).exists():
                raise UserError(Path(out_dir) / name, "already exists",
                                "pass --overwrite to replace it, or choose another -o")
    variant = reference.use_variant(variant)
    scene_path = Path(scene_path)
    settings = (approx_settings or ApproxSettings()).validate()
    scene = reference.load_scene(scene_path, res=res)
    if stages.stage(stage).needs_caches:
        prc = PRCRenderer(scene, settings, prc=(prc_settings or PRCSettings()))
        renderer = prc.base
    else:
        prc, renderer = None, ApproxRenderer(scene, settings)
    t0 = time.perf_counter()
    result = (prc or renderer).render(stage)
    approx_s = time.perf_counter() - t0
    gb = renderer.gbuffer()
    width, height = gb.width, gb.height
    radius = edge_radius if edge_radius is not None else max(1, round(EDGE_RADIUS_AT_512 * width / 512))

    extra: dict = {}
    ref_info: dict = {}
    t1 = time.perf_counter()
    if stage == "direct" or stage == "shadow":
        exact = exact_light_samples(renderer)
        approx_vis, _ = pixel_visibility(gb, renderer.light_samples())
        exact_vis, _ = pixel_visibility(gb, exact)
        dis = shadow_disagreement(approx_vis, exact_vis)
        extra["shadow_disagreement"] = {k: v for k, v in dis.items() if k != "map"}
    if stage == "shadow":
        ref_image = gb.resolve(weighted_visibility(exact))
        if ref_image.ndim == 2:                  # grey visibility (no translucent layer)
            ref_image = np.repeat(ref_image[..., None], 3, axis=2)
        ref_info = {"method": "exact shadow rays (reference.visibility)", "noise_relmse": 0.0}
    elif stage == "direct":
        # Paths of length 2 only: the direct bin is the same with deeper paths, which would only cost time.
        ref = cached_reference(scene_path, "direct", res=(width, height), spp=ref_spp, seed=seed,
                               variant=variant, progress=progress, settings=ReferenceSettings(max_depth=2))
        ref_image = ref.image
        ref_info = {"method": f"reference direct ({ref.method}, cached)", "spp": ref.spp,
                    "noise_relmse": ref.noise_relmse, "timings": ref.timings}
        mask = shadow_edge_mask(exact_vis, radius)
        extra["away_from_shadow_edges"] = {
            "relmse": relmse(result.image, ref_image, mask=mask) if mask.any() else 0.0,
            "edge_radius_px": radius, "masked_out_fraction": float(1.0 - mask.mean())}
        # Also away from geometric edges (silhouettes, creases): what is left there is the model itself.
        smooth = mask & interior_mask(gb)
        extra["away_from_all_edges"] = {
            "relmse": relmse(result.image, ref_image, mask=smooth) if smooth.any() else 0.0,
            "masked_out_fraction": float(1.0 - smooth.mean())}
    elif stage != "gbuffer":
        ref = cached_reference(scene_path, stage, res=(width, height), spp=ref_spp, seed=seed,
                               variant=variant, progress=progress)
        ref_image = ref.image
        ref_info = {"method": f"reference {stage} ({ref.method}, cached)", "spp": ref.spp,
                    "noise_relmse": ref.noise_relmse, "timings": ref.timings}
    else:
        aov = gbuffer_reference(scene, spp=ref_spp, seed=seed)
        ref_image = aov["kd"]
        interior = interior_mask(gb)
        approx_images = {"kd": result.image, **result.channels}
        extra["gbuffer"] = gbuffer_metrics(approx_images, aov, interior)
        noise = noise_relmse(aov["halves"][0]["kd"], aov["halves"][1]["kd"], aov["kd"])
        ref_info = {"method": "Mitsuba aov integrator (box filter)", "spp": aov["spp"], "noise_relmse": noise}
    ref_s = time.perf_counter() - t1

    metrics = compare(result.image, ref_image, exposure=exposure)
    err = relmse_map(result.image, ref_image)
    vmax = float(max(np.percentile(err, 99), 1e-6))
    metrics_json = {
        "scene": str(scene_path), "scene_hash": scene_hash(scene_path), "stage": stage, "method": "approx",
        "resolution": [width, height], "seed": seed, "metrics": metrics, **extra,
        "reference": ref_info, "noise_floor_relmse": ref_info.get("noise_relmse", 0.0),
        "error_map": {"quantity": "relMSE per pixel", "vmax": vmax},
        "settings": settings.asdict(), "exposure": exposure,
        **({"prc_settings": prc.prc.asdict(), "prc_stats": {k: v for k, v in prc.stats().items() if k != "changes"}}
           if prc is not None else {}),
        "timings": {"approx_s": approx_s, "reference_s": ref_s, "stages": renderer.timings()},
        **provenance(variant),
    }
    files = {}
    if out_dir is not None:
        files = _write(Path(out_dir), result, ref_image, err, vmax, metrics_json, exposure, overwrite,
                       dis["map"] if stage == "shadow" else None)
    dr.sync_thread()
    return StageComparison(stage=stage, approx=result.image, reference=ref_image, error=err,
                           metrics=metrics_json, files=files)


def output_names(stage: str) -> list[str]:
    """Files :func:`compare_stage` writes into its output folder for a stage."""
    names = ["approx.exr", "approx.png", "reference.exr", "reference.png", "error.png", "metrics.json"]
    return names + (["disagreement.png"] if stage == "shadow" else [])


def _write(out: Path, result, ref_image, err, vmax, metrics_json, exposure, overwrite, disagreement):
    paths = {n: out / n for n in output_names(result.stage)}
    if not overwrite:
        for p in paths.values():
            if p.exists():
                raise UserError(p, "already exists", "pass --overwrite to replace it, or choose another -o")
    out.mkdir(parents=True, exist_ok=True)
    with all_or_none() as keep:
        keep(write_exr(paths["approx.exr"], result.image, channels=result.channels))
        keep(write_png(paths["approx.png"], result.image, exposure=exposure))
        keep(write_exr(paths["reference.exr"], ref_image))
        keep(write_png(paths["reference.png"], ref_image, exposure=exposure))
        keep(write_png_uint8(paths["error.png"], error_map_image(err, vmax=vmax)))
        if disagreement is not None:
            img = np.zeros(disagreement.shape + (3,), dtype=np.uint8)
            img[disagreement] = (255, 0, 255)
            keep(write_png_uint8(paths["disagreement.png"], img))
        keep(write_json(paths["metrics.json"], metrics_json))
    return {k: str(v) for k, v in paths.items()}
