"""The report's driver: validate everything, compute or re-use every section, write the page.

:func:`build_report` checks the scenes, settings, sweep files and output folder before anything is written,
then walks the sections in page order -- stages per scene (:mod:`.stages`), speed against accuracy
(:mod:`.speed`), stability (:mod:`.stability`), edits (:mod:`.edits`) -- through one
:class:`~matedit.app.report.cache.SectionCache`, and writes ``DIR/index.html`` (:func:`render_html`) and
``DIR/report.json`` (every section's numbers).
"""
from __future__ import annotations

import html
import os
import time
from dataclasses import asdict
from pathlib import Path

import reference
from matedit.core.errors import UserError
from matedit.core.imageio import atomic_write, write_json
from matedit.core.provenance import provenance
from reference.cache import find_cached_reference
from reference.scene import describe_scene, scene_hash

from ..bench import log_progress
from .cache import SectionCache
from .converge import RefBudget, format_minutes, ladder, reference_settings, render_group, render_seconds
from .edits import edit_sections, edits_html
from .html import page
from .settings import ReportSettings
from .speed import speed_html, speed_sections
from .stability import read_sweep_file, stability_html, stability_sections
from .stages import LADDER_STAGES, cached_ladder, scene_html, stage_sections, supported_stages

__all__ = ["MARKER", "check_output_dir", "render_plan", "build_report", "render_html"]

#: Marker file of a report folder (a re-run may reuse a folder that has it).
MARKER = ".matedit-report"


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


def render_plan(paths, s: ReportSettings) -> dict:
    """What the report will render before any section, from the reference cache alone: per scene and stage of
    :data:`~matedit.app.report.stages.LADDER_STAGES`, the ladder spp already cached, or the pilot (``ref_spp``)
    it must render and its estimated time (from the warm rate of any cached reference of the scene; stages one
    depth-split render makes together are counted once). The 10x rule may ask for more once the approximation
    is measured against them (with ``--ref-budget``, printed again, stage by stage, before rendering).

    Returns ``{"scenes": [{"scene", "stages": {stage: {"cached": [spp...]} | {"render_spp", "estimate_s"}}}],
    "total_s"}`` (``total_s`` None when some time is unknown)."""
    out, total, unknown = [], 0.0, False
    for p in paths:
        shown = [st for st in supported_stages(p) if st in LADDER_STAGES and (s.stages is None or st in s.stages)]
        rates, stages, renders = [], {}, set()
        media = describe_scene(p).has_media
        for st in shown:
            have = cached_ladder(p, st, s)
            stages[st] = {"cached": have}
            for n in have:
                r = find_cached_reference(p, st, res=tuple(s.res), spp=n, seed=s.seed, variant=s.variant,
                                          settings=reference_settings(st))
                rates.append((r.timings or {}).get("samples_per_s"))
        rate = min((r for r in rates if r and r == r), default=None)         # the slowest: errs long
        for st, info in stages.items():
            if info["cached"]:
                continue
            group = render_group(st, media)                                   # one render for the depth split
            est = render_seconds(s.ref_spp, s.res, rate) if group not in renders else 0.0
            renders.add(group)
            stages[st] = {"render_spp": s.ref_spp, "estimate_s": est, "shared_render": est == 0.0}
            if est is None:
                unknown = True
            else:
                total += est
        out.append({"scene": str(p), "stages": stages})
    return {"scenes": out, "total_s": None if unknown else total}


def _print_plan(plan: dict, s: ReportSettings, progress: bool) -> None:
    for sc in plan["scenes"]:
        parts = []
        for st, info in sc["stages"].items():
            if info.get("cached"):
                parts.append(f"{st} cached at {', '.join(map(str, info['cached']))} spp")
            elif info.get("shared_render"):
                parts.append(f"{st} from the same render")
            else:
                t = info["estimate_s"]
                parts.append(f"{st} to render at {info['render_spp']} spp ("
                             + (format_minutes(t) if t is not None else "time unknown: no cached reference of the "
                                "scene to take the rate from") + ")")
        log_progress(f"[report] {Path(sc['scene']).name} references: " + ("; ".join(parts) or "none needed"), progress)
    t = plan["total_s"]
    missing = any("render_spp" in i for sc in plan["scenes"] for i in sc["stages"].values())
    log_progress(f"[report] references to render before the sections: "
                 + ((f"{format_minutes(t)} in all" if t is not None else "some of unknown time") if missing
                    else "none (all cached)")
                 + (f"; then up to {s.ref_budget_s:.0f} s more (--ref-budget) for stages not converged by the 10x "
                    f"rule (ladder {', '.join(map(str, ladder(s.ref_spp)[:4]))} ... spp)" if s.ref_budget_s > 0 else
                    "; stages not converged by the 10x rule will say what converging takes (--ref-budget to render)"),
                 progress)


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
    plan = render_plan(paths, s)
    _print_plan(plan, s, progress)
    data["render_plan"] = plan
    budget = RefBudget(s.ref_budget_s)

    for p in paths:
        shash = scene_hash(p)
        data["scenes"].append({"scene": str(p), "scene_hash": shash,
                               "stages": stage_sections(cache, p, shash, s, progress, budget)})
    data["ref_budget"] = {"total_s": budget.total, "spent_s": budget.spent}
    sp = Path(s.speed_scene) if s.speed_scene else paths[0]
    if s.speed:
        # Against the same (converged where it could be) full reference as the scene's full stage row.
        full = [r for sc in data["scenes"] if Path(sc["scene"]) == sp for r in sc["stages"] if r["stage"] == "full"]
        ref_spp = full[0]["ref_spp"] if full and full[0].get("ref_spp") else None
        data["speed"] = speed_sections(cache, sp, scene_hash(sp), s, progress, ref_spp=ref_spp)
    if s.stability and s.stability_sweeps:
        data["stability"] = [{"scene": str(sp), "sweeps": stability_sections(cache, sp, s, work / "scenes", progress)}]
    data["sweep_files"] = sweep_files
    if s.edits:
        data["edits"] = [e for p in paths for e in edit_sections(cache, p, scene_hash(p), s, work, progress)]

    data["total_s"] = time.perf_counter() - t_start
    data["cache"] = {"hits": cache.hits, "misses": cache.misses}
    data["provenance"] = provenance(variant)
    text = render_html(data)
    write_json(out / "report.json", {k: v for k, v in data.items() if k != "settings_obj"})
    with atomic_write(out / "index.html") as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    log_progress(f"[report] wrote {out / 'index.html'}: {cache.misses} sections computed, {cache.hits} re-used, "
                 f"{data['total_s']:.0f} s", progress)
    return out / "index.html"


def render_html(data: dict) -> str:
    """The report page from the collected section results (pure: no rendering)."""
    s: ReportSettings = data["settings_obj"]
    toc, body = [], []
    for sc in data["scenes"]:
        name = Path(sc["scene"]).name
        anchor = f"scene-{Path(sc['scene']).stem}"
        toc.append(f'<a href="#{anchor}">{html.escape(name)}</a>')
        body.append(f'<h2 id="{anchor}">{html.escape(name)} <small>({s.res[0]}x{s.res[1]}, scene hash '
                    f'{sc["scene_hash"]})</small></h2>' + scene_html(sc))
    if data.get("speed"):
        toc.append('<a href="#speed">speed vs accuracy</a>')
        body.append('<h2 id="speed">Speed against accuracy</h2>' + speed_html(data["speed"]))
    if data.get("stability") or data.get("sweep_files"):
        toc.append('<a href="#stability">stability</a>')
        body.append('<h2 id="stability">Stability</h2>'
                    + stability_html(data.get("stability") or [], data.get("sweep_files") or [], s))
    if data.get("edits") is not None:
        toc.append('<a href="#edits">edits</a>')
        body.append('<h2 id="edits">Edits</h2>' + edits_html(data["edits"]))
    return page(toc, body, prov=data["provenance"], cache=data["cache"], total_s=data["total_s"],
                settings=data["settings"])
