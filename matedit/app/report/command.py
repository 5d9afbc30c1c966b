"""``matedit report``: its command line, built from :class:`~matedit.app.report.settings.ReportSettings`'s
defaults, and the parsing of its list options."""
from __future__ import annotations

from pathlib import Path

from edit.session import MODES
from matedit.core.errors import UserError
from reference.scene import parse_resolution

from ..options import HelpFormatter, int_at_least, positive_float
from .build import build_report
from .cache import ROOT
from .settings import BUNDLED_SCENES, SWEEPS, ReportSettings

__all__ = ["parse_sweeps", "add_parser", "run"]


def _ints(text: str, option: str) -> tuple:
    """Comma-separated whole numbers of a list option (``--speed-caches 1000,4000``)."""
    try:
        v = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{option} {text}", "takes comma-separated whole numbers", f"write e.g. {option} 1000,4000")
    return v


def parse_sweeps(text: str) -> tuple:
    """``--stability-sweeps`` text: ``NAME[:v1,v2,...]`` separated by spaces or ``;`` (default values from
    :data:`SWEEPS`), e.g. ``"alpha:1,10000 light"``."""
    out = []
    for item in text.replace(";", " ").split():
        name, _, vals = item.partition(":")
        if name not in SWEEPS:
            raise UserError(f"--stability-sweeps {item}", "unknown sweep", f"use some of {', '.join(SWEEPS)}")
        try:
            values = tuple(float(v) for v in vals.split(",") if v) if vals else SWEEPS[name]
        except ValueError:
            raise UserError(f"--stability-sweeps {item}", "values must be numbers", f"write e.g. {name}:1,100")
        out.append((name, tuple(int(v) if float(v).is_integer() and name != "light" else v for v in values)))
    return tuple(out)


def add_parser(subparsers):
    """Add ``matedit report`` to an argparse sub-parser collection; returns its parser."""
    d = ReportSettings()
    p = subparsers.add_parser(
        "report", formatter_class=HelpFormatter, help="HTML accuracy report: stages, speed vs accuracy, stability, edits",
        description="Write DIR/index.html (self-contained, opens offline): every stage of each scene against its "
                    "ground truth, a speed-against-accuracy chart, stability sweeps and the bundled edits. "
                    "Re-runs into the same DIR recompute only what changed.")
    p.add_argument("scenes", metavar="SCENE", nargs="*",
                   help="scene XML files (default: the bundled scenes, " + ", ".join(BUNDLED_SCENES) + ")")
    p.add_argument("-o", "--output", default="out/report", metavar="DIR", help="output folder")
    p.add_argument("--res", default=f"{d.res[0]}x{d.res[1]}", metavar="WxH", help="film size")
    p.add_argument("--ref-spp", type=int_at_least("--ref-spp", 2), default=d.ref_spp,
                   help="samples per pixel of the (cached) references")
    p.add_argument("--ref-budget", type=float, default=d.ref_budget_s, metavar="SECONDS",
                   help="seconds to spend rendering references beyond the cached ones until each stage's is "
                        "converged by the 10x rule (total, noisiest stages first; printed before starting)")
    p.add_argument("--stages", default=None, help="comma-separated stages (default: all each scene supports)")
    p.add_argument("--caches", type=int_at_least("--caches", 8), default=d.caches, help="approx: radiance caches")
    p.add_argument("--lumitexel", type=int, default=d.lumitexel_size, help="approx: lumitexel size (8/16/32/64)")
    p.add_argument("--shadow-res", type=int_at_least("--shadow-res", 1), default=d.shadow_res,
                   help="approx: shadow-map texels per face side")
    p.add_argument("--exposure", type=positive_float("--exposure"), default=d.exposure, help="display exposure")
    p.add_argument("--seed", type=int_at_least("--seed", 0), default=d.seed, help="seed of every random choice")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--no-speed", action="store_true", help="leave out the speed-against-accuracy chart")
    p.add_argument("--speed-scene", default=None, metavar="SCENE",
                   help="scene of the speed chart and the stability sweeps (default: the first SCENE)")
    p.add_argument("--speed-caches", default=",".join(map(str, d.speed_caches)), help="cache counts on the chart")
    p.add_argument("--speed-lumitexel", default=",".join(map(str, d.speed_lumitexel)), help="lumitexel sizes on the chart")
    p.add_argument("--speed-shadow", default=",".join(map(str, d.speed_shadow)), help="shadow-map sizes on the chart")
    p.add_argument("--speed-base-caches", type=int_at_least("--speed-base-caches", 8), default=d.speed_base_caches,
                   help="cache count of the chart's lumitexel and shadow-map variations")
    p.add_argument("--pt-max-s", type=positive_float("--pt-max-s"), default=d.pt_max_s,
                   help="time budget of the path-tracing curve (seconds)")
    p.add_argument("--pt-max-spp", type=int_at_least("--pt-max-spp", 1), default=d.pt_max_spp,
                   help="largest spp of the path-tracing curve (powers of two from 1)")
    p.add_argument("--warm-runs", type=int_at_least("--warm-runs", 1), default=d.warm_runs,
                   help="timed warm re-renders per setting (median)")
    p.add_argument("--no-stability", action="store_true", help="leave out the computed stability sweeps")
    p.add_argument("--stability-sweeps", default=" ".join(SWEEPS), metavar="SPEC",
                   help="sweeps to compute: NAME[:v1,v2,...] separated by spaces, NAME in " + ", ".join(
                       f"{k} ({','.join(map(str, v))})" for k, v in SWEEPS.items()))
    p.add_argument("--stability-res", type=int_at_least("--stability-res", 8), default=d.stability_res,
                   help="square film size of the sweeps")
    p.add_argument("--stability-spp", type=int_at_least("--stability-spp", 2), default=d.stability_spp,
                   help="reference spp of the sweeps")
    p.add_argument("--stability-caches", type=int_at_least("--stability-caches", 8), default=d.stability_caches,
                   help="cache count of the sweeps' baseline")
    p.add_argument("--sweeps", nargs="+", default=[], metavar="FILE",
                   help="benchmark JSON (scripts/bench_prc.py, scripts/bench_translucent.py) whose sweeps to chart")
    p.add_argument("--no-edits", action="store_true", help="leave out the bundled edits")
    p.add_argument("--edit-spp", type=int_at_least("--edit-spp", 2), default=d.edit_spp,
                   help="samples per pixel of each edit's Mitsuba re-render")
    p.add_argument("--edit-mode", choices=MODES, default=d.edit_mode,
                   help="edit mode of every bundled paint (default: each paint's own, scenes/paint/modes.json)")
    p.add_argument("--recompute", action="store_true", help="ignore the cached sections (references stay cached)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty folder that holds no earlier report")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(run=run)
    return p


def run(args) -> int:
    """Run ``matedit report`` with parsed arguments (UserError propagates to the CLI)."""
    stages = tuple(x.strip() for x in args.stages.split(",") if x.strip()) if args.stages else None
    settings = ReportSettings(
        res=parse_resolution(args.res), ref_spp=args.ref_spp, ref_budget_s=args.ref_budget, stages=stages, caches=args.caches,
        lumitexel_size=args.lumitexel, shadow_res=args.shadow_res, exposure=args.exposure, seed=args.seed,
        variant=args.variant, speed=not args.no_speed, speed_scene=args.speed_scene,
        speed_caches=_ints(args.speed_caches, "--speed-caches"),
        speed_lumitexel=_ints(args.speed_lumitexel, "--speed-lumitexel"),
        speed_shadow=_ints(args.speed_shadow, "--speed-shadow"), speed_base_caches=args.speed_base_caches,
        pt_max_s=args.pt_max_s, pt_max_spp=args.pt_max_spp, warm_runs=args.warm_runs, stability=not args.no_stability,
        stability_sweeps=parse_sweeps(args.stability_sweeps),
        stability_res=args.stability_res, stability_spp=args.stability_spp, stability_caches=args.stability_caches,
        sweep_files=tuple(args.sweeps), edits=not args.no_edits, edit_spp=args.edit_spp, edit_mode=args.edit_mode)
    scenes = args.scenes or [ROOT / p for p in BUNDLED_SCENES]
    index = build_report(scenes, Path(args.output), settings, recompute=args.recompute, overwrite=args.overwrite,
                         progress=not args.no_progress)
    print(f"wrote {index}")
    return 0
