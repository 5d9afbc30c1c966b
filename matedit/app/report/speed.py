"""The report's speed-against-accuracy section: FLIP and relMSE against time, log-log.

The fast path at several settings (its warm re-render after a BRDF change, what an edit costs,
:func:`matedit.app.bench.measure_approx`) and Mitsuba path tracing at rising spp
(:func:`matedit.app.bench.measure_path_tracing`), measured in the same run on the same machine and variant,
both against the cached ``full`` reference; the equal-error speedups (:func:`matedit.app.bench.speedups`:
per edit and for a first frame with the cold start, by relMSE and by FLIP) are written on the charts.
"""
from __future__ import annotations

import html
import math
from pathlib import Path

from matedit.core.metrics import flip, relmse
from reference.cache import cached_reference

from ..bench import measure_approx, measure_path_tracing, release_memory, speedup_lines, speedups
from .cache import SectionCache
from .charts import svg_chart
from .html import num, table
from .settings import ReportSettings

__all__ = ["speed_configs", "speed_sections", "speed_html"]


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
    release_memory()
    return out


def speed_sections(cache: SectionCache, scene_path: Path, shash: str, s: ReportSettings, progress: bool) -> dict:
    """Every point of the chart (cached or measured) and the equal-error speedups of the report's setting."""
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
    return {"scene": str(scene_path), "points": points, "path": pt["curve"], "speedup": speedups(pt["curve"], default),
            "reference": {"spp": ref.spp, "noise_relmse": ref.noise_relmse}, "res": list(s.res)}


def speed_html(sp: dict) -> str:
    """The two charts (FLIP, relMSE against time) and the table of every point."""
    pts, path = sp["points"], sp["path"]
    base = pts[0]["config"]

    def lab(c):
        return f'{c["caches"]}/{c["lumitexel"]}/{c["shadow"]}'

    lines = speedup_lines(sp["speedup"])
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
                                hlines=hl, notes=[line for line in lines if name in line]))
    rows = [[html.escape(lab(p["config"])) + (" (report's)" if i == 0 else ""), num(p["warm_s"]), num(p["cold_s"]),
             num(p["compile_s"]), num(p["relmse"]), num(p["flip"]), html.escape(str(p["warm_compiled"]))]
            for i, p in enumerate(pts)]
    rows += [[f"path tracing {p['spp']} spp", num(p["s"]), "", "", num(p["relmse"]), num(p["flip"]), ""] for p in path]
    when = min(p.get("_computed_at", "") for p in pts)
    return (f'<div class="row">{charts[0]}{charts[1]}</div>'
            + table(rows, ["setting", "warm s", "cold s", "compile s", "relMSE", "FLIP", "warm kernels compiled"])
            + f'<p class="note">Points are labelled caches/lumitexel size/shadow-map size; the report\'s own setting '
              f'({lab(base)}) is the first row and the one the equal-error speedups are given for, per edit (its warm time) and for a first frame (its cold time). Approx time: median warm re-render of '
              f'<code>full</code> after a BRDF change (what an edit costs); cold: new renderer to first image, '
              f'compilation included. Path tracing: Mitsuba <code>path</code>/<code>volpath</code>, same machine and '
              f'variant, after a compile warm-up. Errors against the cached reference ({sp["reference"]["spp"]} spp), '
              f'whose own noise bounds how low path tracing can go. Measured {html.escape(when)}.</p>')
