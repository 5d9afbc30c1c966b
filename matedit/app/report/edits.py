"""The report's edit sections: each bundled paint of a scene, applied and checked against Mitsuba.

For every paint of ``scenes/paint/`` made for a scene (``<scene>_*.json|png``, strokes or an image), in the
mode and reach it is meant for (``scenes/paint/modes.json``): before, paint, after, the Mitsuba re-render of the
edited scene and the ΔE2000 maps (:class:`edit.session.EditSession`, :func:`edit.verify.verify_edit`).
"""
from __future__ import annotations

import hashlib
import html
import json
import warnings
from pathlib import Path

import numpy as np

import reference
from edit.paint import load_paint, paint_from_arrays, paint_from_rgba, rasterize_strokes
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.settings import MODES, REACHES, EditSettings
from edit.verify import verify_edit
from matedit.core.color import display, to_uint8
from matedit.core.imageio import read_png

from ..bench import release_memory
from .cache import ROOT, ImageSink, SectionCache
from .html import display_view, error_view, num, radiance_view, table, viewer
from .settings import ReportSettings

__all__ = ["PAINT_MODES", "bundled_paints", "paint_mode", "paint_reach", "paint_source", "edit_sections",
           "edits_html"]

#: Beside the paint files: the edit mode (and reach) each bundled paint is meant for: ``{"file.json":
#: "indirect"}`` or ``{"file.json": {"mode": "direct", "reach": "object"}}`` (reach: ``EditSettings.reach``
#: where not given); an indirect paint may name its ``source`` (the object to edit, as ``matedit edit
#: --source``; default the one that lights the painted region most).
PAINT_MODES = "modes.json"


def bundled_paints(scene_path) -> list[Path]:
    """Paint files of ``scenes/paint/`` for a scene: ``<scene stem>_*.json`` or ``.png``."""
    folder = ROOT / "scenes" / "paint"
    stem = Path(scene_path).stem
    return sorted(p for p in folder.glob(f"{stem}_*") if p.suffix.lower() in (".json", ".png")
                  and p.name != PAINT_MODES)


def _paint_entry(paint_path) -> dict:
    """The paint's entry of ``modes.json`` beside it, as ``{"mode": ..., "reach": ...}`` (empty if none)."""
    table_path = Path(paint_path).parent / PAINT_MODES
    if not table_path.is_file():
        return {}
    entry = json.loads(table_path.read_text()).get(Path(paint_path).name)
    return {"mode": entry} if isinstance(entry, str) else dict(entry or {})


def paint_mode(paint_path, override: str | None = None) -> str:
    """The mode to edit with: ``override`` if given, else the paint's own (``scenes/paint/modes.json``),
    else ``direct``."""
    if override:
        return override
    mode = _paint_entry(paint_path).get("mode")
    return mode if mode in MODES else "direct"


def paint_reach(paint_path) -> str:
    """The reach the paint is meant for (``scenes/paint/modes.json``), else ``EditSettings.reach``."""
    reach = _paint_entry(paint_path).get("reach")
    return reach if reach in REACHES else EditSettings.reach


def paint_source(paint_path) -> str | None:
    """The object an indirect paint is meant to edit (``scenes/paint/modes.json``'s ``source``), else None."""
    src = _paint_entry(paint_path).get("source")
    return str(src) if src else None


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
    image = read_png(paint_path)
    rows = np.minimum((np.arange(h) + 0.5) / sy, image.shape[0] - 1).astype(int)
    cols = np.minimum((np.arange(w) + 0.5) / sx, image.shape[1] - 1).astype(int)
    image = image[rows][:, cols]
    return paint_from_rgba(image, source=str(paint_path), exposure=exposure)


class _EditContext:
    """One scene's :class:`edit.session.EditSession`, opened on first use and reset between paints."""

    def __init__(self, scene_path: Path, s: ReportSettings):
        self.scene_path, self.settings, self._session = scene_path, s, None

    def session(self) -> EditSession:
        s = self.settings
        if self._session is None:
            self._session = EditSession(self.scene_path, res=tuple(s.res), caches=s.caches, seed=s.seed,
                                        exposure=s.exposure, settings=s.approx_settings(), prc=s.prc_settings())
        else:
            self._session.reset()
        return self._session

    def close(self) -> None:
        self._session = None
        release_memory()


def _edit_section(ctx: _EditContext, paint_path: Path, mode: str, reach: str, source: str | None, work: Path,
                  sink: ImageSink, progress: bool) -> dict:
    scene_path, s = ctx.scene_path, ctx.settings
    film = reference.load_scene(scene_path).sensors()[0].film().crop_size()
    paint = _scaled_paint(paint_path, tuple(s.res), (int(film[0]), int(film[1])), s.exposure)
    session = ctx.session()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = session.apply_paint(paint, mode=mode, reach=reach,   # refine: EditSettings.refine, as matedit edit
                                     source=source if mode != "direct" else None)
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
    return {"scene": str(scene_path), "paint": str(paint_path), "mode": mode, "reach": reach, "source": source,
            "images": images,
            "metrics": metrics, "edits": [{k: v for k, v in e.__dict__.items() if k != "info"} for e in result.edits],
            "warnings": result.warnings, "approx_painted_delta_e_median": result.painted_delta_e,
            "timings": result.timings}


def edit_sections(cache: SectionCache, scene_path: Path, shash: str, s: ReportSettings, work: Path,
                  progress: bool) -> list[dict]:
    """The edit records of one scene's bundled paints (cached or computed)."""
    ctx = _EditContext(scene_path, s)
    items = []
    for paint in bundled_paints(scene_path):
        mode, reach, source = paint_mode(paint, s.edit_mode), paint_reach(paint), paint_source(paint)
        inputs = {"section": "edit", "scene_hash": shash, "paint": hashlib.sha256(paint.read_bytes()).hexdigest(),
                  "res": list(s.res), "spp": s.edit_spp, "mode": mode, "reach": reach, "source": source,
                  "caches": s.caches,
                  "lumitexel": s.lumitexel_size, "shadow": s.shadow_res, "seed": s.seed, "exposure": s.exposure}
        items.append((f"edit {scene_path.name} with {paint.name}", inputs,
                      lambda sink, paint=paint, mode=mode, reach=reach, source=source: _edit_section(
                          ctx, paint, mode, reach, source, work, sink, progress)))
    recs = cache.get_or_compute_many(items)
    ctx.close()
    return recs


def _edit_html(e: dict) -> str:
    im, m = e["images"], e["metrics"]
    rows = [["Mitsuba re-render vs paint, median ΔE2000", num(m["painted"].get("median"))],
            ["approx vs Mitsuba, median ΔE2000 (image)", num(m["approx_vs_mitsuba"]["delta_e_median_image"])],
            ["approx vs Mitsuba, median ΔE2000 (paint)", num(m["approx_vs_mitsuba"]["delta_e_median_paint"])],
            ["approx vs Mitsuba relMSE / FLIP", f'{num(m["approx_vs_mitsuba"]["relmse"])} / '
                                                 f'{num(m["approx_vs_mitsuba"]["flip"])}'],
            ["change outside the paint (> 2 ΔE, approx)", num(m["outside_paint"]["approx"]["fraction_above_2"])],
            ["re-render noise: median ΔE between halves (paint)", num(m["noise_floor"]["delta_e_halves_median_paint"])],
            ["edited objects", html.escape(", ".join(f'{x["name"]} ({x["mode"]}, {x["option"]})' for x in e["edits"]))]]
    warn = "".join(f'<p class="note warn">{html.escape(w)}</p>' for w in e["warnings"])
    return (f'<h3>{html.escape(Path(e["paint"]).name)} on {html.escape(Path(e["scene"]).name)} '
            f'(mode {e["mode"]}, reach {e.get("reach", "object")})</h3>'
            + viewer([radiance_view(im["before"], "before (approx)"), display_view(im["paint"], "paint"),
                      radiance_view(im["after"], "after (approx)"), radiance_view(im["mitsuba"], "Mitsuba re-render"),
                      error_view(im["delta_e_approx"], "ΔE2000 approx vs Mitsuba", metric="ΔE2000", vmax=10.0,
                                 scale="shared by every edit"),
                      error_view(im["delta_e_paint"], "ΔE2000 Mitsuba vs paint", metric="ΔE2000", vmax=10.0,
                                 scale="shared by every edit")],
                     wipes=[(0, 2), (1, 3)])
            + f'{warn}{table(rows, ["metric", "value"])}')


def edits_html(edits: list[dict]) -> str:
    """Every edit section, or a note that the scenes have no bundled paint."""
    return "".join(_edit_html(e) for e in edits) or '<p class="note">No bundled paint for these scenes.</p>'
