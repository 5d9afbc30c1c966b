"""The ``matedit`` command line (DESIGN.md section 8).

Every sub-command validates its inputs before any work, writes its outputs atomically, and turns a
:class:`~matedit.core.errors.UserError` into one message and exit status 2. Internal errors exit 1;
``MATEDIT_DEBUG=1`` shows their traceback.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

import reference
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.settings import PRCSettings
from edit.settings import EditSettings
from matedit.core import stages
from matedit.core.cluster import active_cluster, open_cluster
from matedit.core.errors import UserError, interrupt_cause
from matedit.core.metrics import SSIM_WINDOW
from matedit.core.provenance import provenance
from reference.cache import render_checkpoint
from reference.distributed import render_reference_stages_on
from reference.render import ReferenceSettings, render_reference
from reference.scene import parse_resolution, scene_hash

from . import bench, edit_command, report
from .compare import compare_stage, output_names
from .options import (HelpFormatter, add_approx_options, add_cluster_options, add_common_options,
                      approx_settings_from, cluster_settings_from, nonneg_int, positive_float, spp_option)
from .outputs import check_outputs, output_paths, write_image_outputs
from .studio.server import TOKEN_ENV, serve as serve_studio
from .studio.state import StudioConfig


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="matedit", formatter_class=HelpFormatter,
        description="Paint-driven Phong material editing: a fast Dr.Jit renderer checked against Mitsuba 3.")
    sub = p.add_subparsers(dest="command", required=True, metavar="{render,compare,edit,studio,report,bench}")

    r = sub.add_parser("render", formatter_class=HelpFormatter,
                       help="render one stage of a scene (EXR + PNG preview + JSON sidecar)",
                       description="Render one stage of a scene and write OUT.exr, OUT.png and OUT.json.")
    r.add_argument("scene", metavar="SCENE", help="scene XML file (e.g. scenes/cornell.xml)")
    r.add_argument("--method", choices=("reference", "approx"), default="reference",
                   help="reference: Mitsuba 3 path tracing (the ground truth); approx: the fast Dr.Jit path")
    r.add_argument("--stage", choices=stages.names(where=lambda s: s.approx_image or s.reference_image),
                   default="full",
                   help="what to render. reference: direct (paths of length 2), indirect1 (length 3), indirect "
                        "(length >= 3), translucent (volpath), full (all light); approx: gbuffer (albedo, "
                        "with position/normal/... channels), shadow (shadow-map visibility), direct, translucent (direct + "
                        "dipole splatting), indirect1, indirect, full (radiance caches, translucent objects "
                        "included)")
    r.add_argument("--spp", type=spp_option("--spp"), default=ReferenceSettings.spp, help="samples per pixel (reference)")
    r.add_argument("--time-budget", type=positive_float("--time-budget"), default=None, metavar="SECONDS",
                   help="reference: stop early once this much render time is spent (default: render all --spp)")
    add_common_options(r, seed_help="random seed (same seed -> same image)",
                       exposure_help="exposure of the PNG preview: srgb(clip(exposure * L))")
    r.add_argument("-o", "--output", default=None, metavar="OUT.exr",
                   help="output image (default: out/SCENE_METHOD_STAGE.exr); .png and .json go beside it")
    add_approx_options(r)
    add_cluster_options(r)
    r.set_defaults(run=cmd_render)

    c = sub.add_parser("compare", formatter_class=HelpFormatter,
                       help="compare one stage of the fast path with its ground truth",
                       description="Render a stage with --method approx and with its ground truth, and write "
                                   "approx.exr/png, reference.exr/png, error.png (relMSE map) and metrics.json "
                                   "into the output folder.")
    c.add_argument("scene", metavar="SCENE", help="scene XML file (e.g. scenes/cornell.xml)")
    c.add_argument("--stage", choices=stages.compare_stages(), default="direct",
                   help="gbuffer (vs Mitsuba AOVs), shadow (vs exact shadow rays), direct, translucent, "
                        "indirect1, indirect, full (vs the cached path-traced reference of that stage)")
    c.add_argument("--ref-spp", type=spp_option("--ref-spp"), default=ReferenceSettings.spp,
                   help="samples per pixel of the reference (direct, gbuffer)")
    add_common_options(c, seed_help="reference seed", exposure_help="exposure of the PNGs and of SSIM/FLIP")
    c.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="output folder (default: out/compare_SCENE_STAGE)")
    add_approx_options(c)
    add_cluster_options(c)
    c.set_defaults(run=cmd_compare)

    edit_command.add_parser(sub)
    _add_studio_parser(sub)
    add_cluster_options(report.add_parser(sub))
    add_cluster_options(bench.add_parser(sub))
    return p


# --- outputs -------------------------------------------------------------------------------------------
# --- render ----------------------------------------------------------------------------------------------
def _open_render(args):
    """What every render starts with, before any work: the variant, outputs checked, the scene loaded.

    Returns (variant, scene_path, output paths, scene, load seconds).
    """
    variant = reference.use_variant(args.variant)
    res = parse_resolution(args.res) if args.res else None
    scene_path = Path(args.scene)
    paths = output_paths(args.output, scene_path, args.method, args.stage)
    check_outputs(paths, overwrite=args.overwrite)
    t0 = time.perf_counter()
    scene = reference.load_scene(scene_path, res=res)
    return variant, scene_path, paths, scene, time.perf_counter() - t0


def cmd_render(args) -> int:
    if args.method == "approx":
        return cmd_render_approx(args)
    if args.stage not in stages.reference_image_stages():
        raise UserError(f"--stage {args.stage}", "the reference renders no image for this stage",
                        f"use --method approx, 'matedit compare --stage {args.stage}' for its ground truth, or a "
                        f"reference stage: {', '.join(stages.reference_image_stages())}")

    if args.spp < 2:
        raise UserError(f"--spp {args.spp}", "a reference needs at least 2 samples per pixel (its noise estimate "
                        "compares two independent halves)", "use --spp 2 or more")
    variant, scene_path, paths, scene, load_s = _open_render(args)
    settings = ReferenceSettings(spp=args.spp, seed=args.seed, time_budget_s=args.time_budget)
    cluster = active_cluster()
    res = tuple(int(v) for v in scene.sensors()[0].film().crop_size())
    checkpoint = render_checkpoint(scene_path, [args.stage], res, settings, variant)   # kept for a re-run
    if cluster is None:
        result = render_reference(scene, args.stage, settings, progress=not args.no_progress, checkpoint=checkpoint)
    else:                                       # the same passes as tasks, merged in order: the same image
        result = render_reference_stages_on(cluster, scene_path, [args.stage], settings, res=res, variant=variant,
                                            progress=not args.no_progress, checkpoint=checkpoint)[args.stage]

    sidecar = {
        "scene": str(scene_path), "scene_hash": scene_hash(scene_path), "stage": args.stage,
        "method": args.method, "resolution": list(result.image.shape[1::-1]), "seed": args.seed,
        "spp": result.spp, "noise_relmse": result.noise_relmse, "settings": result.settings,
        "exposure": args.exposure, "timings": {"load_s": load_s, **result.timings},
        **provenance(variant),
    }
    write_image_outputs(paths, result.image, sidecar, exposure=args.exposure)
    if checkpoint is not None:
        checkpoint.discard()
    print(f"wrote {paths['exr']} (+ .png, .json): {args.stage}, {result.spp} spp, "
          f"{result.timings.get('total_s', 0):.1f} s, noise relMSE {result.noise_relmse:.2e}")
    return 0


def cmd_render_approx(args) -> int:
    if active_cluster() is not None:
        raise UserError("--workers/--scheduler", "the approx method renders in one process (it is the fast path)",
                        "drop --workers/--scheduler, or use --method reference")
    if args.stage not in stages.approx_image_stages():
        raise UserError(f"--stage {args.stage}", "the approx method does not render this stage yet",
                        f"use --stage {', '.join(stages.approx_image_stages())} (or --method reference)")
    settings = approx_settings_from(args)
    variant, scene_path, paths, scene, load_s = _open_render(args)
    t1 = time.perf_counter()
    if args.stage in stages.cache_stages():
        prc = PRCSettings(caches=args.caches, seed=args.seed, placement=args.placement)
        renderer = PRCRenderer(scene, settings, prc)
        settings_json = {**settings.asdict(), "prc": renderer.prc.asdict()}
    else:
        renderer = ApproxRenderer(scene, settings)
        settings_json = settings.asdict()
    result = renderer.render(args.stage)
    total_s = time.perf_counter() - t1

    sidecar = {
        "scene": str(scene_path), "scene_hash": scene_hash(scene_path), "stage": args.stage,
        "method": args.method, "resolution": list(result.image.shape[1::-1]),
        "seed": args.seed if args.stage in stages.cache_stages() else None,
        "settings": settings_json, "exposure": args.exposure,
        "channels": sorted(result.channels),
        "timings": {"load_s": load_s, "total_s": total_s, "stages": renderer.timings()},
        **provenance(variant),
    }
    write_image_outputs(paths, result.image, sidecar, exposure=args.exposure, channels=result.channels)
    print(f"wrote {paths['exr']} (+ .png, .json): approx {args.stage}, {total_s:.2f} s (first run in this process, "
          f"kernel compilation included)")
    return 0


# --- compare -------------------------------------------------------------------------------------------
def cmd_compare(args) -> int:
    settings = approx_settings_from(args)
    reference.use_variant(args.variant)
    res = parse_resolution(args.res) if args.res else None
    if res is not None and min(res) < SSIM_WINDOW:
        raise UserError(f"--res {args.res}", f"a comparison measures SSIM over {SSIM_WINDOW}x{SSIM_WINDOW}-pixel "
                        f"windows, so its images need at least {SSIM_WINDOW} pixels a side",
                        f"use --res {SSIM_WINDOW}x{SSIM_WINDOW} or larger")
    scene_path = Path(args.scene)
    out = Path(args.output) if args.output else Path("out") / f"compare_{scene_path.stem}_{args.stage}"
    if out.exists() and not out.is_dir():
        raise UserError(f"-o {out}", "is a file, not a folder", "give a folder for the comparison's outputs")
    check_outputs({n: out / n for n in output_names(args.stage)}, overwrite=args.overwrite)
    prc = PRCSettings(caches=args.caches, placement=args.placement).validate()      # the cache seed stays 0: --seed is the reference's
    result = compare_stage(scene_path, args.stage, res=res, approx_settings=settings, ref_spp=args.ref_spp,
                           out_dir=out, seed=args.seed, variant=args.variant, exposure=args.exposure,
                           progress=not args.no_progress, overwrite=args.overwrite, prc_settings=prc)
    m = result.metrics
    line = (f"wrote {out}/ (approx, reference, error, metrics.json): {args.stage}, relMSE "
            f"{m['metrics']['relmse']:.2e} (reference noise {m['noise_floor_relmse']:.1e})")
    if "shadow_disagreement" in m:
        line += f", shadow disagreement {100 * m['shadow_disagreement']['fraction']:.2f} % of lit pixels"
    if "away_from_shadow_edges" in m:
        line += f", relMSE away from shadow edges {m['away_from_shadow_edges']['relmse']:.2e}"
    print(line)
    return 0


# --- studio --------------------------------------------------------------------------------------------
def _add_studio_parser(sub) -> None:
    s = sub.add_parser("studio", formatter_class=HelpFormatter,
                       help="paint on the rendering in a browser and see the edit, live (a local web server)",
                       description="Open a scene for painting in the browser: a local web server (127.0.0.1, a "
                                   "random token in the URL) with the warm editor behind it. Strokes autosave "
                                   "to OUTDIR/strokes.json (replay: matedit edit SCENE --paint "
                                   "OUTDIR/strokes.json); the page's save writes OUTDIR as matedit edit does. "
                                   "See docs/studio.md.")
    s.add_argument("scene", metavar="SCENE", help="scene XML file (e.g. scenes/cornell.xml)")
    s.add_argument("--port", type=nonneg_int("--port"), default=StudioConfig.port,
                   help="TCP port (0: a free one)")
    s.add_argument("--host", default=StudioConfig.host,
                   help="address to listen on (a non-loopback one lets other machines in; with the token only)")
    s.add_argument("--res", default=None, metavar="WxH", help="render size, e.g. 256x256 (default: the scene's)")
    s.add_argument("--caches", type=nonneg_int("--caches"), default=EditSettings.caches, metavar="N",
                   help="radiance caches of the preview (0: direct light only, no indirect mode)")
    s.add_argument("-o", "--output", default=None, metavar="OUTDIR",
                   help="session folder (default: out/studio_SCENE); must be empty or new")
    s.add_argument("--resume", default=None, metavar="OUTDIR",
                   help="continue the session in OUTDIR (its strokes replayed; its resolution, caches, seed and "
                        "exposure)")
    s.add_argument("--seed", type=nonneg_int("--seed"), default=0, help="seed of every random choice")
    s.add_argument("--refine", type=nonneg_int("--refine"), default=StudioConfig.refine,
                   help="Newton refinements of each stroke's solve (0: one solve, the interactive path; each "
                        "costs a full render); written into the log")
    s.add_argument("--exposure", type=positive_float("--exposure"), default=1.0,
                   help="display exposure the page starts with")
    s.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    s.add_argument("--token", default=None,
                   help="access token (default: $MATEDIT_STUDIO_TOKEN, else a random one printed in the URL)")
    s.add_argument("--no-browser-hint", action="store_true",
                   help="do not print the URL with the token (use --token or $MATEDIT_STUDIO_TOKEN then)")
    s.set_defaults(run=cmd_studio)


def cmd_studio(args) -> int:
    scene = Path(args.scene)
    res = parse_resolution(args.res) if args.res else None
    if args.resume and args.output and Path(args.output).resolve() != Path(args.resume).resolve():
        raise UserError(f"-o {args.output}", f"differs from --resume {args.resume}",
                        "give the session folder once, with --resume OUTDIR")
    if args.no_browser_hint and not (args.token or os.environ.get(TOKEN_ENV)):
        raise UserError("--no-browser-hint", "hides the URL with the token, and no token is given (a random one "
                        "would be shown nowhere)", "pass --token T or set $MATEDIT_STUDIO_TOKEN, or drop "
                        "--no-browser-hint")
    outdir = Path(args.resume or args.output or StudioConfig.default_outdir(scene))
    config = StudioConfig(scene=scene, outdir=outdir, res=res, caches=args.caches, seed=args.seed,
                          exposure=args.exposure, refine=args.refine, resume=args.resume is not None,
                          variant=args.variant, host=args.host, port=args.port, token=args.token).validate()
    return serve_studio(config, show_hint=not args.no_browser_hint)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings to the user read as the errors do: ``matedit: warning: ...`` (MATEDIT_DEBUG=1: Python's form)."""
    print(f"matedit: warning: {message}", file=file or sys.stderr)


def _once(show):
    """``show`` for each warning text the first time only (the command's several loads of one scene)."""
    shown: set = set()

    def once(message, category, filename, lineno, file=None, line=None):
        if str(message) not in shown:
            shown.add(str(message))
            show(message, category, filename, lineno, file, line)
    return once


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised by :func:`main`'s handler: a ``KeyboardInterrupt`` so that it takes Ctrl-C's clean way
    out (partial outputs removed, a render's passes kept for a re-run, a cluster's tasks cancelled)."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _stop_signals():
    """For the command's duration: SIGTERM raises :class:`Terminated`, and SIGINT raises ``KeyboardInterrupt``
    even where it was inherited ignored (a shell's background job); the previous handlers come back on
    return. Only in the main thread (Python delivers signals there alone)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGTERM, _raise_terminated)
    if previous[signal.SIGINT] in (signal.SIG_IGN, signal.SIG_DFL, None):
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _stop_signals(), warnings.catch_warnings():   # both restored on return
            if os.environ.get("MATEDIT_DEBUG") != "1":
                warnings.showwarning = _once(_show_warning)         # a scene loaded thrice warns once
            with open_cluster(cluster_settings_from(args), progress=not getattr(args, "no_progress", False)):
                return args.run(args)
    except UserError as exc:
        print(f"matedit: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Exception) as caught:
        exc = interrupt_cause(caught)           # also one that Dr.Jit wrapped while it traced a loop
        if exc is None:
            if os.environ.get("MATEDIT_DEBUG") == "1":
                raise
            print(f"matedit: internal error: {type(caught).__name__}: {caught} (set MATEDIT_DEBUG=1 for the "
                  "traceback)", file=sys.stderr)
            return 1
        name, code = ("SIGTERM", 128 + signal.SIGTERM) if isinstance(exc, Terminated) else ("Ctrl-C", 130)
        print(f"matedit: interrupted ({name}); nothing was written (a re-run goes on from the cached passes)",
              file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
