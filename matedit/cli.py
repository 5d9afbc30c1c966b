"""The ``matedit`` command line (DESIGN.md section 8).

Every sub-command validates its inputs before any work, writes its outputs atomically, and turns a
:class:`~matedit.errors.UserError` into one message and exit status 2. Internal errors exit 1;
``MATEDIT_DEBUG=1`` shows their traceback.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .errors import UserError

STAGES = ("gbuffer", "shadow", "direct", "lumitexel", "preconvolved", "indirect1", "indirect", "translucent",
          "full")
#: Stages the reference renderer produces as images (the others are compared inside their own tests).
REFERENCE_STAGES = ("direct", "indirect1", "indirect", "translucent", "full")
#: Stages the fast path renders so far (approx.pipeline.STAGES; kept here so --help needs no Dr.Jit).
#: Stages the fast path compares with their ground truth in ``matedit compare`` (matedit/compare.py).
COMPARE_STAGES = ("gbuffer", "shadow", "direct", "translucent", "indirect1", "indirect", "full")
#: Stages of the radiance caches (approx/prc.py); they need --caches.
PRC_STAGES = ("lumitexel", "preconvolved", "indirect1", "indirect", "full")
#: Stages ``matedit render --method approx`` renders as images.
APPROX_STAGES = COMPARE_STAGES


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds "(default: ...)" to every option, unless its help already says what the default is."""

    def _get_help_string(self, action):
        if "(default" in (action.help or "") or action.required:
            return action.help
        return super()._get_help_string(action)


def int_at_least(option: str, lo: int):
    """argparse type: a whole number >= ``lo``, with a message naming ``option``."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} takes a whole number, got '{text}'") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{option} must be >= {lo}, got {v}")
        return v
    return parse


def _positive_int(option):
    return int_at_least(option, 1)


_nonneg_int = int_at_least("--seed", 0)


def positive_float(option: str):
    """argparse type: a finite number > 0, with a message naming ``option``."""
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} takes a number, got '{text}'") from None
        if not v > 0 or v == float("inf"):
            raise argparse.ArgumentTypeError(f"{option} must be a finite number > 0, got {text}")
        return v
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="matedit", formatter_class=HelpFormatter,
        description="Paint-driven Phong material editing: a fast Dr.Jit renderer checked against Mitsuba 3.")
    sub = p.add_subparsers(dest="command", required=True, metavar="{render,compare,edit,report,bench}")

    r = sub.add_parser("render", formatter_class=HelpFormatter,
                       help="render one stage of a scene (EXR + PNG preview + JSON sidecar)",
                       description="Render one stage of a scene and write OUT.exr, OUT.png and OUT.json.")
    r.add_argument("scene", metavar="SCENE", help="scene XML file (e.g. scenes/cornell.xml)")
    r.add_argument("--method", choices=("reference", "approx"), default="reference",
                   help="reference: Mitsuba 3 path tracing (the ground truth); approx: the fast Dr.Jit path")
    r.add_argument("--stage", choices=_stage_choices(), default="full",
                   help="what to render. reference: direct (paths of length 2), indirect1 (length 3), indirect "
                        "(length >= 3), translucent (volpath), full (all light); approx: gbuffer (albedo, "
                        "with position/normal/... channels), shadow (shadow-map visibility), direct, translucent (direct + "
                        "dipole splatting), indirect1, indirect, full (radiance caches, translucent objects "
                        "included)")
    r.add_argument("--spp", type=_positive_int("--spp"), default=256, help="samples per pixel (reference)")
    r.add_argument("--time-budget", type=positive_float("--time-budget"), default=None, metavar="SECONDS",
                   help="reference: stop early once this much render time is spent (default: render all --spp)")
    _add_common_options(r, seed_help="random seed (same seed -> same image)",
                        exposure_help="exposure of the PNG preview: srgb(clip(exposure * L))")
    r.add_argument("-o", "--output", default=None, metavar="OUT.exr",
                   help="output image (default: out/SCENE_METHOD_STAGE.exr); .png and .json go beside it")
    _add_approx_options(r)
    r.set_defaults(run=cmd_render)

    c = sub.add_parser("compare", formatter_class=HelpFormatter,
                       help="compare one stage of the fast path with its ground truth",
                       description="Render a stage with --method approx and with its ground truth, and write "
                                   "approx.exr/png, reference.exr/png, error.png (relMSE map) and metrics.json "
                                   "into the output folder.")
    c.add_argument("scene", metavar="SCENE", help="scene XML file (e.g. scenes/cornell.xml)")
    c.add_argument("--stage", choices=COMPARE_STAGES, default="direct",
                   help="gbuffer (vs Mitsuba AOVs), shadow (vs exact shadow rays), direct, translucent, "
                        "indirect1, indirect, full (vs the cached path-traced reference of that stage)")
    c.add_argument("--ref-spp", type=_positive_int("--ref-spp"), default=256,
                   help="samples per pixel of the reference (direct, gbuffer)")
    _add_common_options(c, seed_help="reference seed", exposure_help="exposure of the PNGs and of SSIM/FLIP")
    c.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="output folder (default: out/compare_SCENE_STAGE)")
    _add_approx_options(c)
    c.set_defaults(run=cmd_compare)

    from edit.cli import add_parser as add_edit_parser  # the editor sits above approx and reference
    add_edit_parser(sub)
    from .report import add_parser as add_report_parser  # report and bench sit on top of everything
    from .bench import add_parser as add_bench_parser
    add_report_parser(sub)
    add_bench_parser(sub)
    return p


def _add_common_options(p, *, seed_help: str, exposure_help: str) -> None:
    """Options every rendering sub-command shares."""
    p.add_argument("--res", default=None, metavar="WxH", help="film size, e.g. 512x512 (default: the scene's)")
    p.add_argument("--seed", type=_nonneg_int, default=0, help=seed_help)
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant: llvm_ad_rgb (CPU) or cuda_ad_rgb (GPU) "
                        "(default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--exposure", type=positive_float("--exposure"), default=1.0, help=exposure_help)
    p.add_argument("--overwrite", action="store_true", help="replace outputs that already exist")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _stage_choices():
    return tuple(dict.fromkeys(APPROX_STAGES + REFERENCE_STAGES))


def _add_approx_options(parser) -> None:
    """Options of the fast path, with the defaults of approx.settings (read without importing Dr.Jit)."""
    from approx.settings import GBufferSettings, ShadowSettings

    parser.add_argument("--subpixel", type=_positive_int("--subpixel"), default=GBufferSettings.subpixel,
                        metavar="N", help="approx: N x N G-buffer samples per pixel (stratum centres)")
    parser.add_argument("--shadow-res", type=_positive_int("--shadow-res"), default=ShadowSettings.resolution,
                        metavar="TEXELS", help="approx: shadow-map texels per face side")
    parser.add_argument("--caches", type=_positive_int("--caches"), default=12000, metavar="N",
                        help="approx: radiance caches for the indirect1/indirect/full stages")
    parser.add_argument("--pcf-radius", type=_nonneg_int_option("--pcf-radius"),
                        default=ShadowSettings.pcf_radius, metavar="R",
                        help="approx: percentage-closer filtering with (2R+1)^2 bilinear taps")


def _nonneg_int_option(option):
    return int_at_least(option, 0)


def approx_settings_from(args):
    """The :class:`approx.settings.ApproxSettings` of parsed options (validated: UserError if bad)."""
    from approx.settings import ApproxSettings, GBufferSettings, ShadowSettings

    return ApproxSettings(gbuffer=GBufferSettings(subpixel=args.subpixel),
                          shadow=ShadowSettings(resolution=args.shadow_res, pcf_radius=args.pcf_radius)).validate()


# --- outputs -------------------------------------------------------------------------------------------
def output_paths(output: str | None, scene: Path, method: str, stage: str) -> dict[str, Path]:
    """EXR, PNG and JSON paths of one render (the PNG and JSON beside the EXR)."""
    exr = Path(output) if output else Path("out") / f"{scene.stem}_{method}_{stage}.exr"
    if exr.suffix.lower() != ".exr":
        raise UserError(f"-o {exr}", "the output must be an .exr file", f"write e.g. -o {exr.with_suffix('.exr')}")
    return {"exr": exr, "png": exr.with_suffix(".png"), "json": exr.with_suffix(".json")}


def check_outputs(paths: dict[str, Path], *, overwrite: bool) -> None:
    """Refuse before any work when an output exists (without --overwrite) or its folder is unwritable."""
    for p in paths.values():
        if p.exists() and not overwrite:
            raise UserError(p, "already exists", "pass --overwrite to replace it, or choose another -o")
        folder = p.parent if str(p.parent) else Path(".")
        probe = folder
        while not probe.exists():
            probe = probe.parent
        if not probe.is_dir() or not os.access(probe, os.W_OK):
            raise UserError(p, f"cannot be written ({probe} is not a writable folder)",
                            "choose an output in a folder you can write to")


def write_image_outputs(paths, image, sidecar, *, exposure=1.0, channels=None) -> None:
    """Write EXR + PNG + JSON; each atomically, and none left behind if any fails."""
    from .imageio import all_or_none, write_exr, write_json, write_png

    paths["exr"].parent.mkdir(parents=True, exist_ok=True)
    with all_or_none() as keep:
        keep(write_exr(paths["exr"], image, channels=channels))
        keep(write_png(paths["png"], image, exposure=exposure))
        keep(write_json(paths["json"], sidecar))


# --- render ----------------------------------------------------------------------------------------------
def _open_render(args):
    """What every render starts with, before any work: the variant, outputs checked, the scene loaded.

    Returns (variant, scene_path, output paths, scene, load seconds).
    """
    import reference
    from reference.scene import parse_resolution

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
    if args.stage not in REFERENCE_STAGES:
        raise UserError(f"--stage {args.stage}", "the reference renders no image for this stage",
                        f"use --method approx, 'matedit compare --stage {args.stage}' for its ground truth, or a "
                        f"reference stage: {', '.join(REFERENCE_STAGES)}")
    from reference.render import ReferenceSettings, render_reference
    from reference.scene import scene_hash

    from .provenance import provenance

    if args.spp < 2:
        raise UserError(f"--spp {args.spp}", "a reference needs at least 2 samples per pixel (its noise estimate "
                        "compares two independent halves)", "use --spp 2 or more")
    variant, scene_path, paths, scene, load_s = _open_render(args)
    settings = ReferenceSettings(spp=args.spp, seed=args.seed, time_budget_s=args.time_budget)
    result = render_reference(scene, args.stage, settings, progress=not args.no_progress)

    sidecar = {
        "scene": str(scene_path), "scene_hash": scene_hash(scene_path), "stage": args.stage,
        "method": args.method, "resolution": list(result.image.shape[1::-1]), "seed": args.seed,
        "spp": result.spp, "noise_relmse": result.noise_relmse, "settings": result.settings,
        "exposure": args.exposure, "timings": {"load_s": load_s, **result.timings},
        **provenance(variant),
    }
    write_image_outputs(paths, result.image, sidecar, exposure=args.exposure)
    print(f"wrote {paths['exr']} (+ .png, .json): {args.stage}, {result.spp} spp, "
          f"{result.timings.get('total_s', 0):.1f} s, noise relMSE {result.noise_relmse:.2e}")
    return 0


def cmd_render_approx(args) -> int:
    from approx.pipeline import ApproxRenderer
    from reference.scene import scene_hash

    from .provenance import provenance

    if args.stage not in APPROX_STAGES:
        raise UserError(f"--stage {args.stage}", "the approx method does not render this stage yet",
                        f"use --stage {', '.join(APPROX_STAGES)} (or --method reference)")
    settings = approx_settings_from(args)
    variant, scene_path, paths, scene, load_s = _open_render(args)
    t1 = time.perf_counter()
    if args.stage in PRC_STAGES:
        from approx.prc import PRCRenderer, PRCSettings
        prc = PRCSettings(caches=args.caches, seed=args.seed)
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
        "seed": args.seed if args.stage in PRC_STAGES else None,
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
    import reference
    from reference.scene import parse_resolution

    from .compare import compare_stage, output_names

    settings = approx_settings_from(args)
    reference.use_variant(args.variant)
    res = parse_resolution(args.res) if args.res else None
    scene_path = Path(args.scene)
    out = Path(args.output) if args.output else Path("out") / f"compare_{scene_path.stem}_{args.stage}"
    if out.exists() and not out.is_dir():
        raise UserError(f"-o {out}", "is a file, not a folder", "give a folder for the comparison's outputs")
    check_outputs({n: out / n for n in output_names(args.stage)}, overwrite=args.overwrite)
    from approx.prc import PRCSettings
    prc = PRCSettings(caches=args.caches).validate()      # the cache seed stays 0: --seed is the reference's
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


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except UserError as exc:
        print(f"matedit: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("matedit: interrupted; nothing was written", file=sys.stderr)
        return 130
    except Exception as exc:  # internal error
        if os.environ.get("MATEDIT_DEBUG") == "1":
            raise
        print(f"matedit: internal error: {type(exc).__name__}: {exc} (set MATEDIT_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
