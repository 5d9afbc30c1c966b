"""``matedit edit SCENE --paint P -o DIR``: paint in, edited scene and renders out (DESIGN.md sections 6, 8).

``matedit.app.cli`` adds it with :func:`add_parser` (which sets ``run``). ``--paint`` takes a single paint or a
stroke log (:mod:`edit.strokes`: strokes solved in order, each on top of the ones before, with undos); the
log runs on one warm :class:`edit.editor.Editor`. ``--mode``, ``--reach``, ``--feather``, ``--source``,
``--alpha-threshold`` and ``--base`` apply to a single paint and are the defaults of log strokes without
their own (``--base``: of the strokes whose paint is an image). Every log problem (a bad field, an undo past
the first stroke, a paint missing or of the wrong size, a log whose undos leave no stroke) is found before the
renderer starts. Writes, into ``OUTDIR``:
==================  ==================================================================================
``scene.xml``       the edited scene (loads with ``reference.load_scene`` and in Mitsuba via our plugin),
                    maps beside it (``<object>_kd.exr`` ..., or ``<object>.ply``); a stroke on a
                    translucent object edits its medium's albedo/sigma_t in place (:mod:`edit.translucent`)
``before.exr/png``  approx render of the input scene (before the first stroke)
``after.exr/png``   approx render after the edit (after the last entry of a log)
``edit.json``       what was solved per object, warnings (with residuals), timings (editor / renderer
                    split), settings, provenance, and ``reload_check``: the written scene rendered again
                    by the fast path (direct light) against the session's own render; ``strokes``: each
                    entry of the log (a single paint: one) with its paint, mode, reach, feather, source,
                    its objects' edits, warnings and timings (or ``undo``); ``final``: the strokes that
                    remain and the edited objects' maps; ``edits``/``warnings``: the remaining strokes'
                    (``paint_pixels`` and ``--verify`` use their union, later strokes over earlier ones)
``verify.exr/png``  with ``--verify``: Mitsuba re-render of the edited scene (``--verify-spp`` samples per pixel)
``verify_before.*`` with ``--verify`` (unless ``--no-verify-before``): Mitsuba render of the input scene at
                    the same settings, from the reference cache when it was rendered before
``metrics.json``    with ``--verify``: :func:`edit.verify.verify_edit`'s metrics
``delta_e_*.png``   with ``--verify``: ΔE2000 maps: ``delta_e_paint`` (re-render vs paint),
                    ``delta_e_paint_before`` (input scene vs paint), ``delta_e_approx`` (approx vs Mitsuba)
``change_*.png``    with ``--verify``: ΔE2000 before -> after, ``change_mitsuba`` and ``change_approx``
                    (the difference images of what changed, inside and outside the paint)
==================  ==================================================================================

Everything is written into a staging folder beside ``OUTDIR`` and moved in only when all of it succeeded
(:func:`matedit.app.edit_outputs.write_edit_outputs`, which the studio's save shares);
the input scene is never touched. A non-empty ``OUTDIR`` is refused without ``--overwrite``.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import reference
from edit.editor import Editor
from edit.paint import BASE_TOLERANCE, load_paint
from edit.session import EditSession
from edit.settings import MODES, REACHES, EditSettings, Similarity
from edit.strokes import Undo, StrokeLog, load_log, union_paint
from edit.verify import verify_edit
from matedit.core.errors import UserError
from matedit.core.imageio import write_exr, write_json, write_png, write_png_uint8
from matedit.core.metrics import error_map_image
from matedit.core.provenance import provenance
from reference.cache import cached_reference
from reference.scene import parse_resolution

from .edit_outputs import painted_delta_e, summed_timings, write_edit_outputs
from .outputs import check_folder_writable
from .options import HelpFormatter, int_at_least, positive_float, spp_option

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``edit`` sub-command to an argparse sub-parser collection; returns its parser (option defaults:
    :class:`edit.settings.EditSettings`)."""
    d = EditSettings()
    p = subparsers.add_parser(
        "edit", formatter_class=HelpFormatter, help="paint-driven BRDF edit (direct or indirect), checked against Mitsuba",
        description="Change the BRDFs of a scene so that its approx rendering shows the painted colours; "
                    "write the edited scene, before/after renders and (with --verify) a Mitsuba re-render "
                    "with metrics into OUTDIR.")
    p.add_argument("scene", metavar="SCENE", help="scene XML file (e.g. scenes/cornell.xml); never modified")
    p.add_argument("--paint", required=True, metavar="PAINT",
                   help="what the edited surfaces should show, at the render resolution: a stroke JSON, an RGBA "
                        "PNG (painted where alpha >= --alpha-threshold, RGB = the colour), with --base a PNG "
                        "painted on that render, or a stroke log (JSON: strokes solved in order, each with its "
                        "own paint, mode and reach, and undos; see scenes/paint/README.md)")
    p.add_argument("--alpha-threshold", type=float, default=d.paint_alpha_threshold, metavar="A",
                   help="RGBA paint: alpha at or above which a pixel is painted, in (0, 1] (a soft brush's faint "
                        "edge is its antialiasing, not paint)")
    p.add_argument("--base", default=None, metavar="RENDER.png",
                   help="the render PAINT was painted on (OUTDIR/before.png of an earlier matedit edit, or the "
                        "PNG of matedit render --method approx -o X.exr): painted = differs from it by more "
                        f"than {BASE_TOLERANCE}/255 in some channel (default: none; an RGBA paint's alpha "
                        "marks what is painted)")
    p.add_argument("-o", "--output", default=None, metavar="OUTDIR",
                   help="output folder (default: out/<scene>_<paint>)")
    p.add_argument("--mode", choices=MODES, default=d.mode,
                   help="direct: edit the painted surfaces; indirect: edit the surfaces that light them "
                        "(their BRDF stays); auto: direct where it reaches the paint, else indirect; a log stroke's "
                        "own mode wins")
    p.add_argument("--reach", choices=REACHES, default=d.reach,
                   help="how far a stroke reaches: local (falls off with the distance from the stroke over "
                        "--feather pixels), object (the painted object where its normal and BRDF match), "
                        "material (every surface whose BRDF matches the painted one); a log stroke's own "
                        "reach wins")
    p.add_argument("--feather", type=float, default=d.feather, metavar="PX",
                   help="local reach: width of the fall-off around the stroke, in pixels (>= 0); a log "
                        "stroke's own feather wins")
    p.add_argument("--source", default=None, metavar="OBJECT",
                   help="indirect mode: the one object to edit (default: every surface lighting the paint, each "
                        "taking its part)")
    p.add_argument("--res", default=None, metavar="WxH", help="render resolution (default: the scene's)")
    p.add_argument("--caches", type=int_at_least("--caches", 0), default=d.caches,
                   help="PRC radiance caches for the indirect light; 0 = direct light only")
    p.add_argument("--refine", type=int_at_least("--refine", 0), default=d.refine,
                   help="Newton refinements of the solve on the rendered residual")
    p.add_argument("--map-size", type=int_at_least("--map-size", 4), default=d.map_size,
                   help="texels per side of the bitmap maps written for edited rectangles/spheres/disks")
    p.add_argument("--sigma-normal", type=positive_float("--sigma-normal"), default=d.similarity.sigma_normal,
                   help="similarity: normal term sigma_n (edit/propagate.py)")
    p.add_argument("--sigma-brdf", type=positive_float("--sigma-brdf"), default=d.similarity.sigma_brdf,
                   help="similarity: BRDF term sigma_b")
    p.add_argument("--sigma-position", type=positive_float("--sigma-position"),
                   default=d.similarity.sigma_position,
                   help="similarity: position term sigma_p in scene units (default: "
                        f"{d.similarity.position_scale:g} times the edit samples' median spacing)")
    p.add_argument("--verify", action="store_true", help="re-render the edited scene with Mitsuba and write metrics")
    p.add_argument("--verify-spp", type=spp_option("--verify-spp", 2), default=d.verify_spp,
                   help="samples per pixel of the Mitsuba re-render")
    p.add_argument("--verify-before", action=argparse.BooleanOptionalAction, default=True,
                   help="with --verify, also path-trace the input scene (same spp and seed; from the reference "
                        "cache when already rendered) to measure in Mitsuba how far the paint's pixels moved and "
                        "what changed outside the paint")
    p.add_argument("--seed", type=int_at_least("--seed", 0), default=d.seed, help="seed of every random choice")
    p.add_argument("--exposure", type=positive_float("--exposure"), default=d.exposure,
                   help="display exposure the paint was made under")
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty OUTDIR, replacing its files")
    p.set_defaults(run=run)
    return p


def _check_outdir(outdir: Path, overwrite: bool) -> None:
    if outdir.exists() and not outdir.is_dir():
        raise UserError(outdir, "exists and is not a folder", "choose another -o OUTDIR")
    if outdir.is_dir() and any(outdir.iterdir()) and not overwrite:
        raise UserError(outdir, "the output folder is not empty", "pass --overwrite, or choose another -o OUTDIR")
    check_folder_writable(outdir, outdir.parent if outdir.exists() else outdir)


def _load_log(paint_path: Path, w_h, settings: EditSettings, base) -> StrokeLog:
    """``--paint`` as a stroke log with every paint loaded and the whole log checked (a single paint: a log
    of one stroke, loaded as before logs existed); refuses a log whose undos leave no stroke."""
    log = load_log(paint_path)
    if log.single_paint:
        paint = load_paint(paint_path, width=w_h[0], height=w_h[1], exposure=settings.exposure,
                           alpha_threshold=settings.paint_alpha_threshold, base=base)
        log = StrokeLog.single(paint, where=str(paint_path))
    else:
        log = log.loaded(w_h[0], w_h[1], exposure=settings.exposure, alpha_threshold=settings.paint_alpha_threshold,
                         base=base)
    log.check(settings=settings)
    if not log.remaining():
        raise UserError(paint_path, "the log's undos leave no stroke, so the edit would change nothing",
                        "remove the last undo (or the log's last strokes and their undo)")
    return log


def run(args) -> int:
    """Run ``matedit edit`` with parsed arguments; returns the exit status (UserError propagates)."""
    scene_path = Path(args.scene)
    paint_path = Path(args.paint)
    if not scene_path.is_file():
        raise UserError(scene_path, "scene file not found", "check the path (scenes are in scenes/)")
    if not paint_path.is_file():
        raise UserError(paint_path, "paint file not found", "check the path (demo paint files are in scenes/paint/)")
    outdir = Path(args.output) if args.output else Path("out") / f"{scene_path.stem}_{paint_path.stem}"
    _check_outdir(outdir, args.overwrite)
    res = parse_resolution(args.res) if args.res else None
    if outdir.resolve() == scene_path.resolve().parent:
        raise UserError(outdir, "is the input scene's folder (scene.xml could overwrite the input)",
                        "choose another -o OUTDIR")
    variant = reference.use_variant(args.variant)

    t0 = time.perf_counter()
    settings = EditSettings(mode=args.mode, caches=args.caches, refine=args.refine, map_size=args.map_size,
                            similarity=Similarity(sigma_position=args.sigma_position, sigma_normal=args.sigma_normal,
                                                  sigma_brdf=args.sigma_brdf),
                            seed=args.seed, exposure=args.exposure, verify_spp=args.verify_spp,
                            paint_alpha_threshold=args.alpha_threshold, reach=args.reach,
                            feather=args.feather).validate()
    # The paints' sizes and the whole log are checked against the scene's film before the renderer starts.
    w_h = res
    if w_h is None:
        film = reference.load_scene(scene_path).sensors()[0].film().crop_size()
        w_h = (int(film[0]), int(film[1]))
    log = _load_log(paint_path, w_h, settings, args.base)
    remaining = log.remaining()
    paint = union_paint([e.paint for e in remaining], source=log.source)
    print(f"matedit edit: {scene_path} at {w_h[0]}x{w_h[1]}, {settings.caches} caches, paint {paint_path} "
          + (f"on {args.base} " if args.base else "")
          + (f"({paint.pixel_count} px), mode {settings.mode}" if log.single_paint else
             f"(log: {len(log.strokes)} stroke(s), {len(log.entries) - len(log.strokes)} undo(s), "
             f"{len(remaining)} remaining; {paint.pixel_count} px painted), default mode {settings.mode}, "
             f"reach {settings.reach}"), flush=True)
    session = EditSession(scene_path, settings, res=w_h)
    session.report_fn = lambda message: print(f"  {message}", flush=True)     # long steps (medium edits)
    print(f"  renderer ready in {session.timings['cold_s']:.1f} s", flush=True)
    editor = Editor(session, source=args.source)
    entries = []

    def progress(i, entry, result, seconds):
        if isinstance(entry, Undo):
            entries.append({"entry": i, "undo": entry.count, "seconds": seconds})
            print(f"  undo {entry.count}: {len(editor.history)} stroke(s) remain", flush=True)
            return
        entries.append({"entry": i, "paint": entry.paint.source, "paint_pixels": entry.paint.pixel_count,
                        **entry.settings(settings, args.source), "edits": [e.__dict__ for e in result.edits],
                        "warnings": result.warnings, "approx_painted_delta_e_median": result.painted_delta_e,
                        "timings": result.timings})
        for note in result.warnings:
            print(f"  warning: {note}", file=sys.stderr)
        src = entry.paint.source
        lead = "" if log.single_paint else (f"strokes[{i}]" + ("" if src.endswith(f"strokes[{i}].paint") else
                                                                f" ({src})") + ": ")
        for e in result.edits:
            what = (f"medium: albedo {_rgb(e.info['medium']['after']['albedo'])}, sigma_t "
                    f"{_rgb(e.info['medium']['after']['sigma_t'])}" if e.mode == "translucent" else f"alpha {e.alpha:g}")
            print(f"  {lead}edited '{e.name}' ({e.mode}, {e.option}, {what}); approx median ΔE2000 in the "
                  "paint: " + ", ".join(f"{k} {v:.2f}" for k, v in result.painted_delta_e.items()), flush=True)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = editor.run_log(log, progress)
    before, after = results[0].before, editor.render()
    kept = editor.history                              # the strokes that remain, and their log entries
    final_entries = [i for i, e in enumerate(log.entries) if any(e is r for r in remaining)]
    gb = session.gbuffer
    edit_meta = {
        "scene": str(scene_path), "paint": paint.source, "paint_base": args.base, "paint_pixels": paint.pixel_count,
        "resolution": list(w_h), **settings.asdict(), "source": args.source,
        "edits": [e.__dict__ for h in kept for e in h.result.edits],
        "warnings": [n for h in kept for n in h.result.warnings],
        "approx_painted_delta_e_median": (results[0].painted_delta_e if log.single_paint else
                                          painted_delta_e(after, paint, session, settings.exposure)),
        "timings": results[0].timings if log.single_paint else summed_timings([r.timings for r in results]),
        "strokes": entries,
        "final": {"entries": final_entries, "edited_objects": [session.names[o] for o in session.maps],
                  "maps": {session.names[o]: {"kind": m.kind, "alpha": m.alpha} for o, m in session.maps.items()}},
        "renderer_timings": session.renderer.timings(), "provenance": provenance(variant),
    }
    coverage = gb.resolve(gb.points.valid)

    def verify(staging: Path) -> None:
        """``--verify``: the Mitsuba re-render and its metrics, into the staging folder."""
        print(f"  verifying with Mitsuba ({settings.verify_spp} spp) ...", flush=True)
        ref_before = None
        if args.verify_before:
            ref_before = cached_reference(scene_path, "full", res=w_h, spp=settings.verify_spp, seed=settings.seed,
                                          variant=variant, progress=False).image
            write_exr(staging / "verify_before.exr", ref_before)
            write_png(staging / "verify_before.png", ref_before, exposure=settings.exposure)
        image, metrics, dmaps = verify_edit(staging / "scene.xml", paint, before, after, res=w_h,
                                            spp=settings.verify_spp, seed=settings.seed, exposure=settings.exposure,
                                            coverage=coverage, reference_before=ref_before,
                                            object_ids=session.object_id_image(),
                                            edited=list(session.maps) + list(session.media), names=session.names,
                                            progress=True)
        write_exr(staging / "verify.exr", image)
        write_png(staging / "verify.png", image, exposure=settings.exposure)
        vmax = {}
        for key, m in dmaps.items():
            vmax[key] = 10.0
            write_png_uint8(staging / f"{key}.png", error_map_image(m, vmax=10.0))
        metrics["images"] = {k: f"{k}.png (ΔE2000, colour map 0..{v:g})" for k, v in vmax.items()}
        metrics["provenance"] = provenance(variant)
        write_json(staging / "metrics.json", metrics)
        p = metrics["painted"]
        moved = metrics.get("painted_moved")
        noise = metrics["noise_floor"]["delta_e_halves_median_paint"]
        print(f"  Mitsuba re-render vs paint: median ΔE2000 {p.get('median', float('nan')):.2f}"
              + (f" (input scene {moved['median_before']:.2f})" if moved else "")
              + f", noise of the halves {noise or 0:.2f}; approx vs Mitsuba: median ΔE2000 "
              f"{metrics['approx_vs_mitsuba']['delta_e_median_image']:.2f} (image), "
              f"{metrics['approx_vs_mitsuba']['delta_e_median_paint'] or 0:.2f} (paint)", flush=True)
        for name, o in metrics.get("edited_objects", {}).items():
            if o.get("translucent"):
                print(f"  translucent '{name}': Mitsuba (volpath) vs paint median ΔE2000 "
                      f"{o['painted_delta_e_median'] if o['painted_delta_e_median'] is not None else float('nan'):.2f}"
                      f", approx vs Mitsuba on the object {o['approx_delta_e_median']:.2f}", flush=True)
        out_m = metrics["outside_paint"].get("mitsuba", metrics["outside_paint"]["approx"])
        reg = out_m["regions"]
        print(f"  change outside the paint ({'Mitsuba' if 'mitsuba' in metrics['outside_paint'] else 'approx'}, "
              f"ΔE2000 before -> after): on the edited surfaces {100 * reg['on_edited']['fraction_above_2']:.0f}% "
              f"of pixels > 2 (median {reg['on_edited']['median']:.1f}), elsewhere "
              f"{100 * reg['elsewhere']['fraction_above_2']:.0f}% > 2 (median {reg['elsewhere']['median']:.1f}: "
              "reflections and colour bleeding)", flush=True)

    write_edit_outputs(outdir, session, before, after, edit_meta, extra=verify if args.verify else None,
                       started=t0)
    print(f"matedit edit: results in {outdir}/")
    print(f"  edited scene     {outdir / 'scene.xml'} (maps beside it; the input {scene_path} is unchanged)")
    print(f"  approx renders   {outdir / 'before.png'}, {outdir / 'after.png'} (+ .exr)")
    if args.verify:
        print(f"  Mitsuba          {outdir / 'verify.png'}"
              + (f", {outdir / 'verify_before.png'}" if args.verify_before else "")
              + f"; metrics {outdir / 'metrics.json'}")
        print(f"  ΔE2000 maps      {outdir / 'delta_e_paint.png'} (re-render vs paint), "
              f"{outdir / 'delta_e_approx.png'} (approx vs Mitsuba), "
              + (f"{outdir / 'change_mitsuba.png'}" if args.verify_before else f"{outdir / 'change_approx.png'}")
              + " (change before -> after)")
    print(f"  render it again  matedit render {outdir / 'scene.xml'} --method reference --stage full")
    return 0


def _rgb(v) -> str:
    return "(" + ", ".join(f"{float(c):.4g}" for c in v) + ")"
