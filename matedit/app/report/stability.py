"""The report's stability section: error against one setting at a time, where the approximation fails.

Each sweep changes one thing from a baseline -- the Phong exponent alpha of every glossy material, the cache
count, the lumitexel size, the shadow-map size, or a point light moved close to a surface (scene variants of
:mod:`reference.variants`) -- and renders ``full`` at a small size against its own reference
(:func:`stability_point`). A point *fails* or is *degraded* when its relMSE or mean brightness strays from
the baseline's by the factors below, or an image is not finite or negative; the report explains the regimes.
Sweeps measured by the benchmarks (``scripts/bench_prc.py`` and ``scripts/bench_translucent.py``,
``sweeps``) are charted from their JSON (:func:`read_sweep_file`).
"""
from __future__ import annotations

import html
import math
import time
from pathlib import Path

import numpy as np

import reference
from approx.prc import PRCRenderer
from matedit.core.errors import UserError
from matedit.core.imageio import read_json
from matedit.core.metrics import FLOOR_FACTOR, flip, relmse
from reference.cache import cached_reference
from reference.scene import scene_hash
from reference.variants import glossy_alphas, scene_variant

from ..bench import release_memory
from .cache import SectionCache
from .charts import svg_chart
from .html import num, radiance_view, table, viewer
from .settings import ReportSettings, approx_settings, prc_settings

__all__ = ["stability_point", "stability_sections", "read_sweep_file", "stability_html",
           "FAIL_RELMSE_FACTOR", "FAIL_MEAN_FACTOR", "DEGRADE_RELMSE_FACTOR", "DEGRADE_MEAN_FACTOR"]

#: A stability point *fails* when its relMSE exceeds this many times the sweep's baseline (the scene's own
#: settings) or its mean brightness is off by more than this factor; *degrades* past the milder pair.
FAIL_RELMSE_FACTOR, FAIL_MEAN_FACTOR = 10.0, 2.0
DEGRADE_RELMSE_FACTOR, DEGRADE_MEAN_FACTOR = 2.0, 1.25

#: Per sweep: what it varies (the chart's x axis) and how the approximation fails along it.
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
              "room, and caches near it see the peak or miss it, so that indirect light is underestimated "
              "(tests/test_report.py test01 bounds by how much). The path-traced "
              "reference is heavy-tailed there (fireflies): at low spp it reads too dark and its noise estimate "
              "is too optimistic, so its relMSE is dominated by its own outliers. "
              "Outputs must stay finite and non-negative (tests/test_report.py locks this in)."),
}


def stability_point(scene_path, *, res: int, ref_spp: int, caches: int = ReportSettings.stability_caches,
                    lumitexel: int = ReportSettings.lumitexel_size, shadow: int = ReportSettings.shadow_res,
                    seed: int = 0, variant: str | None = None, exposure: float = 1.0, progress: bool = False) -> dict:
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
    r = PRCRenderer(scene, approx_settings(shadow), prc_settings(caches, lumitexel, seed))
    t0 = time.perf_counter()
    raw = np.asarray(r.render("full").image, dtype=np.float32)
    dt = time.perf_counter() - t0
    gb = r.base.gbuffer()
    surface = gb.resolve(gb.points.valid) > 0.5
    finite = bool(np.isfinite(raw).all())
    image = np.nan_to_num(raw, nan=0.0, posinf=0.0, neginf=0.0)
    out = {"relmse": relmse(image, ref.image), "flip": flip(image, ref.image, exposure=exposure)[0],
           "mean_ratio": float(image.mean() / max(float(ref.image.mean()), 1e-12)), "finite": finite,
           "min": float(image.min()), "max": float(image.max()), "mean": float(image.mean()),
           "ref_mean": float(ref.image.mean()),
           "black_surface_fraction": float((image.sum(axis=-1)[surface] <= 0).mean()) if surface.any() else 0.0,
           "ref_noise_relmse": float(ref.noise_relmse), "render_s": dt, "image": image, "reference": ref.image,
           "stats": {k: v for k, v in r.stats().items() if k != "changes"}}
    del r
    release_memory()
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


def _sweep_baseline(name: str, points: list[dict], scene_path: Path, s: ReportSettings) -> dict | None:
    """The point of a sweep with the scene's own settings (or the closest to them)."""
    own = {"caches": s.stability_caches, "lumitexel": s.lumitexel_size, "shadow": s.shadow_res}
    if name in own:
        match = [p for p in points if int(p["value"]) == own[name]]
        return match[0] if match else None
    if name == "light":                       # the farthest light is the most benign
        return max(points, key=lambda p: p["value"]) if points else None
    if name == "alpha" and points:            # closest to the median exponent of the scene's glossy materials
        own_alpha = float(np.median(glossy_alphas(scene_path) or [100.0]))
        return min(points, key=lambda p: abs(math.log(p["value"] / own_alpha)))
    return None


def stability_sections(cache: SectionCache, scene_path: Path, s: ReportSettings, work: Path, progress: bool) -> list:
    """Every sweep of ``s.stability_sweeps`` on one scene: its points (cached or computed), classified."""
    base_kw = {"caches": s.stability_caches, "lumitexel": s.lumitexel_size, "shadow": s.shadow_res}
    items, owners = [], []
    for name, values in s.stability_sweeps:
        for v in values:
            kw, path = dict(base_kw), scene_path
            if name == "alpha":
                path = scene_variant(scene_path, work, alpha=float(v))
            elif name == "light":
                path = scene_variant(scene_path, work, light_distance=float(v))
            else:                                               # caches, lumitexel, shadow
                kw[name] = int(v)
            inputs = {"section": "stability", "scene_hash": scene_hash(path), "res": s.stability_res,
                      "ref_spp": s.stability_spp, "seed": s.seed, **kw}

            def compute(sink, path=path, kw=kw):
                p = stability_point(path, res=s.stability_res, ref_spp=s.stability_spp, seed=s.seed,
                                    variant=s.variant, exposure=s.exposure, progress=progress, **kw)
                image, ref = p.pop("image"), p.pop("reference")
                p["images"] = {"approx": sink.radiance("approx", image), "reference": sink.radiance("reference", ref)}
                return p
            items.append((f"stability {scene_path.name}: {name} = {v}", inputs, compute))
            owners.append((name, v))
    # One batch for every sweep (a cluster computes them at once); classified per sweep afterwards.
    results = cache.get_or_compute_many(items)
    sweeps = []
    for name, _ in s.stability_sweeps:
        points = [{**p, "value": v} for (n, v), p in zip(owners, results) if n == name]
        base = _sweep_baseline(name, points, scene_path, s)
        _classify(points, base)
        sweeps.append({"name": name, "points": points, "baseline_value": base["value"] if base else None})
    return sweeps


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


def _sweep_html(sw: dict, scene: str, s: ReportSettings) -> str:
    name, pts = sw["name"], sw["points"]
    what, why = _SWEEP_TEXT[name]
    status = [p["status"] for p in pts]
    series = [{"label": "relMSE", "x": [p["value"] for p in pts], "y": [p["relmse"] for p in pts], "status": status},
              {"label": "FLIP", "x": [p["value"] for p in pts], "y": [p["flip"] for p in pts], "status": status},
              {"label": "mean approx / reference", "x": [p["value"] for p in pts], "y": [p["mean_ratio"] for p in pts],
               "dash": True, "color": "#555"}]
    noise = float(np.median([p["ref_noise_relmse"] for p in pts]))
    chart = svg_chart(series, title=f"{name} sweep, {scene} {s.stability_res}x{s.stability_res}", xlabel=what,
                      ylabel="error (log)", hlines=[(noise, "relMSE noise floor (median)")],
                      bands=[(noise, FLOOR_FACTOR * noise, f"relMSE at floor (within {FLOOR_FACTOR:g}x)")],
                      notes=["rings: orange degraded, red fails"])
    rows = [[num(p["value"]), num(p["relmse"]), num(p["flip"]), num(p["mean_ratio"]), num(p["ref_noise_relmse"]),
             num(p["finite"]), num(p["min"]), f'<span class="{p["status"]}">{p["status"]}</span>'] for p in pts]
    bad = [p for p in pts if p["status"] != "ok"]
    verdict = ("Failing or degraded: " + ", ".join(f'{name} = {num(p["value"])} ({p["status"]}: relMSE '
                                                   f'{num(p.get("relmse_vs_base", 0))}x the baseline, mean ratio '
                                                   f'{num(p["mean_ratio"])})' for p in bad) + "."
               if bad else "No point of this sweep fails.")
    views = [radiance_view(p["images"]["approx"], f"{name}={num(p['value'])} approx") for p in pts]
    views += [radiance_view(pts[-1]["images"]["reference"], f"{name}={num(pts[-1]['value'])} reference")] if pts else []
    thumbs = viewer(views, wipes=[(len(pts) - 1, len(pts))]) if pts else ""
    return (f'<h3>{name}</h3><div class="row">{chart}</div>'
            + table(rows, [name, "relMSE", "FLIP", "mean ratio", "ref. noise", "finite", "min", "status"])
            + f'<p class="note">{html.escape(verdict)} {html.escape(why)}</p>{thumbs}')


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
                                 ylabel="error (log)", hlines=hl, bands=_floor_bands(hl)))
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
                                 ylabel="relMSE on the object (log)", logx=(key == "thickness"), hlines=hl,
                                 bands=_floor_bands(hl)))
        out.append('<p class="note">The dipole assumes a semi-infinite, optically thick medium: it degrades as the '
                   'object becomes thin (few mean free paths across: light goes through instead of diffusing) and '
                   'as the albedo falls (little multiple scattering; single scattering dominates).</p>')
    return "".join(out)


def _floor_bands(hlines) -> list:
    """The "at floor" band above each relMSE noise line (within FLOOR_FACTOR of it)."""
    return [(v, FLOOR_FACTOR * v, f"at floor (within {FLOOR_FACTOR:g}x)") for v, *_ in hlines]


def stability_html(stability: list[dict], sweep_files: list[dict], s: ReportSettings) -> str:
    """What the sweeps do and how points are judged, then each computed sweep and each benchmark file's."""
    parts = ['<p class="note">Each sweep changes one thing from the baseline '
             f'(the scene as it is, {s.stability_caches} caches, lumitexel {s.lumitexel_size}, shadow maps '
             f'{s.shadow_res}) and renders <code>full</code> at {s.stability_res}x{s.stability_res} against its own '
             f'reference ({s.stability_spp} spp). A point <span class="fails">fails</span> when its relMSE exceeds '
             f'{FAIL_RELMSE_FACTOR:g}x the baseline\'s or its mean brightness is off by more than '
             f'{FAIL_MEAN_FACTOR:g}x, or an image is not finite / negative; it is '
             f'<span class="degraded">degraded</span> past {DEGRADE_RELMSE_FACTOR:g}x / {DEGRADE_MEAN_FACTOR:g}x.</p>']
    for st in stability:
        parts += [_sweep_html(sw, Path(st["scene"]).name, s) for sw in st["sweeps"]]
    parts += [_sweep_file_html(f) for f in sweep_files]
    return "".join(parts)
