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

from matedit.core.metrics import FLOOR_FACTOR, at_floor, flip, noise_floor, relmse
from reference.cache import cached_reference

from ..bench import measure_approx, measure_path_tracing, release_memory, speedup_lines, speedups
from .cache import SectionCache
from .charts import svg_chart
from .html import num, table
from .settings import ReportSettings

__all__ = ["speed_configs", "speed_sections", "speed_series", "speed_html", "reference_floors"]


def speed_configs(s: ReportSettings) -> list[tuple[int, int, int]]:
    """(caches, lumitexel size, shadow-map size) of the chart: the report's own setting first, then each of
    cache count (around the report's lumitexel and shadow sizes), lumitexel size and shadow-map size (around
    ``speed_base_caches`` caches, so that the chart fits the time budget) varied alone."""
    own = (s.caches, s.lumitexel_size, s.shadow_res)
    base = s.speed_base_caches
    cfg = [own] + [(c, own[1], own[2]) for c in s.speed_caches] + [(base, n, own[2]) for n in s.speed_lumitexel]
    cfg += [(base, own[1], r) for r in s.speed_shadow]
    return list(dict.fromkeys(cfg))


def reference_floors(ref, exposure: float) -> dict:
    """The noise floor of every metric against reference ``ref`` (:func:`matedit.core.metrics.noise_floor`
    of its two halves)."""
    return noise_floor(ref.half_a, ref.half_b, spp_a=ref.half_spp[0], spp_b=ref.half_spp[1], exposure=exposure)


def _speed_point(scene_path, s: ReportSettings, cfg, ref_image, warm_runs: int) -> dict:
    caches, lumi, shadow = cfg
    m = measure_approx(scene_path, res=tuple(s.res), approx=s.approx_settings(shadow),
                       prc=s.prc_settings(caches=caches, lumitexel=lumi), warm_runs=warm_runs)
    out = {"config": {"caches": caches, "lumitexel": lumi, "shadow": shadow}, **m.asdict(),
           "relmse": relmse(m.image, ref_image), "flip": flip(m.image, ref_image, exposure=s.exposure)[0]}
    release_memory()
    return out


def speed_sections(cache: SectionCache, scene_path: Path, shash: str, s: ReportSettings, progress: bool,
                   ref_spp: int | None = None) -> dict:
    """Every point of the chart (cached or measured) and the equal-error speedups of the report's setting,
    against the ``full`` reference of ``ref_spp`` (default the report's ``ref_spp``; the driver passes the spp
    the scene's ``full`` stage converged at)."""
    ref_spp = int(ref_spp or s.ref_spp)
    ref = cached_reference(scene_path, "full", res=tuple(s.res), spp=ref_spp, seed=s.seed, variant=s.variant,
                           progress=progress)
    common = {"scene_hash": shash, "res": list(s.res), "ref_spp": ref_spp, "seed": s.seed, "exposure": s.exposure}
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
    floors = reference_floors(ref, s.exposure)
    at_ref = [p for p in pt["curve"] if p["spp"] == ref.spp]
    check = ({"spp": ref.spp, "flip": at_ref[0]["flip"], "flip_floor": floors["flip"],
              "within": bool(at_ref[0]["flip"] <= floors["flip"]),
              "relmse_over_floor": at_ref[0]["relmse"] / floors["relmse"] if floors["relmse"] > 0 else None}
             if at_ref else None)
    for p in points + pt["curve"]:
        p["at_floor"] = {m: at_floor(m, p[m], floors[m]) for m in ("relmse", "flip")}
    return {"scene": str(scene_path), "points": points, "path": pt["curve"], "speedup": speedups(pt["curve"], default),
            "reference": {"spp": ref.spp, "noise_relmse": ref.noise_relmse, "floors": floors,
                          "path_at_reference_spp": check}, "res": list(s.res)}


def _lab(c) -> str:
    return f'{c["caches"]}/{c["lumitexel"]}/{c["shadow"]}'


def speed_series(sp: dict, metric: str) -> dict:
    """The arguments of :func:`~matedit.app.report.charts.svg_chart` for one metric (``flip`` or ``relmse``)
    of a speed section: approx warm and cold points, the path-tracing curve, the reference's noise floor (a
    dashed line) and the band within :data:`~matedit.core.metrics.FLOOR_FACTOR` of it."""
    pts, path = sp["points"], sp["path"]
    name = {"flip": "FLIP", "relmse": "relMSE"}[metric]
    floor = (sp["reference"].get("floors") or {}).get(metric)
    if floor is None and metric == "relmse":
        floor = sp["reference"]["noise_relmse"]
    series = [{"label": "approx, warm re-render (an edit)", "x": [p["warm_s"] for p in pts],
               "y": [p[metric] for p in pts], "line": False, "point_labels": [_lab(p["config"]) for p in pts]},
              {"label": "approx cold (first image)", "x": [p["cold_s"] for p in pts], "y": [p[metric] for p in pts],
               "line": False, "color": "#aaaaaa"},
              {"label": "Mitsuba path tracing (spp)", "x": [p["s"] for p in path], "y": [p[metric] for p in path],
               "point_labels": [f"{p['spp']}" for p in path], "color": "#d62728"}]
    what = "halves' FLIP, upper bound" if metric == "flip" else "an exact image's relMSE"
    hl = [(floor, f"noise floor ({what})", "#444444")] if floor else []
    bands = [(floor, FLOOR_FACTOR * floor, f"at floor (within {FLOOR_FACTOR:g}x)", "#2ca02c")] if floor else []
    return {"series": series, "title": f"{name} against time, {Path(sp['scene']).name} {sp['res'][0]}x{sp['res'][1]}",
            "xlabel": "time (s, log)", "ylabel": f"{name} (log)", "hlines": hl, "bands": bands,
            "notes": [line for line in speedup_lines(sp["speedup"]) if name in line], "notes_at": "lower left"}


def speed_html(sp: dict) -> str:
    """The two charts (FLIP, relMSE against time) and the table of every point, each value beside its floor."""
    pts, path = sp["points"], sp["path"]
    base = pts[0]["config"]
    lab = _lab
    charts = [svg_chart(**speed_series(sp, m)) for m in ("flip", "relmse")]
    floors = sp["reference"].get("floors") or {"relmse": sp["reference"]["noise_relmse"]}

    def val(p, m):
        mark = " (at floor)" if (p.get("at_floor") or {}).get(m) else ""
        return f"{num(p[m])}{mark}"
    rows = [[html.escape(lab(p["config"])) + (" (report's)" if i == 0 else ""), num(p["warm_s"]), num(p["cold_s"]),
             num(p["compile_s"]), val(p, "relmse"), val(p, "flip"), html.escape(str(p["warm_compiled"]))]
            for i, p in enumerate(pts)]
    rows += [[f"path tracing {p['spp']} spp", num(p["s"]), "", "", val(p, "relmse"), val(p, "flip"), ""] for p in path]
    rows.append(["noise floor of the reference", "", "", "", num(floors.get("relmse")), num(floors.get("flip")), ""])
    chk = sp["reference"].get("path_at_reference_spp")
    check = (f'Check: path tracing at the reference\'s own {chk["spp"]} spp scores FLIP {num(chk["flip"])} against '
             f'it, {"within" if chk["within"] else "ABOVE"} the FLIP floor {num(chk["flip_floor"])}; its relMSE is '
             f'{num(chk["relmse_over_floor"])}x the relMSE floor (2 expected: both images carry the same noise). '
             if chk else "")
    when = min(p.get("_computed_at", "") for p in pts)
    return (f'<div class="row">{charts[0]}{charts[1]}</div>'
            + table(rows, ["setting", "warm s", "cold s", "compile s", "relMSE", "FLIP", "warm kernels compiled"])
            + f'<p class="note">Points are labelled caches/lumitexel size/shadow-map size; the report\'s own setting '
              f'({lab(base)}) is the first row and the one the equal-error speedups are given for, per edit (its warm time) and for a first frame (its cold time). Approx time: median warm re-render of '
              f'<code>full</code> after a BRDF change (what an edit costs); cold: new renderer to first image, '
              f'compilation included. Path tracing: Mitsuba <code>path</code>/<code>volpath</code>, same machine and '
              f'variant, after a compile warm-up. Errors against the cached reference ({sp["reference"]["spp"]} spp), '
              f'whose own noise bounds how low anything can go: the dashed line is that noise floor (for relMSE, '
              f'the relMSE an exact image would score, from the squared difference of the reference\'s two '
              f'independent halves over 4; for FLIP, the FLIP of one half against the other, an upper bound since '
              f'each half has half the samples) and the shaded band reaches {FLOOR_FACTOR:g}x above it: a point in '
              f'the band is "at floor", its error is mostly the reference\'s. {check}Measured {html.escape(when)}.</p>')
