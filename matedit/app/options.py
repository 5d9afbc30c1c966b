"""Command-line building blocks every ``matedit`` sub-command shares: the help style, argparse number
parsers that name their option, and the option groups of rendering commands.

The defaults of every approx option are read from the settings dataclasses (:mod:`approx.settings`), so a
default has one home.
"""
from __future__ import annotations

import argparse

from approx.settings import PLACEMENTS, ApproxSettings, GBufferSettings, PRCSettings, ShadowSettings
from matedit.core.cluster import SCHEDULER_ENV, ClusterSettings, cluster_settings

__all__ = ["HelpFormatter", "MAX_SPP", "int_at_least", "spp_option", "positive_int", "nonneg_int", "positive_float",
           "add_common_options", "add_approx_options", "approx_settings_from", "add_cluster_options",
           "cluster_settings_from"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds "(default: ...)" to every option, unless its help already says what the default is."""

    def _get_help_string(self, action):
        if "(default" in (action.help or "") or action.required:
            return action.help
        return super()._get_help_string(action)


#: Samples per pixel at most (``--spp``, ``--ref-spp``, ``--verify-spp``): Mitsuba counts samples in 32-bit
#: integers, and a larger count would never finish anyway (``--time-budget`` stops a render early).
MAX_SPP = 2**31 - 1


def int_at_least(option: str, lo: int, hi: int | None = None):
    """argparse type: a whole number >= ``lo`` (and <= ``hi`` where given), with a message naming ``option``."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} takes a whole number, got '{text}'") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{option} must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"{option} must be <= {hi:,}, got {v:,}")
        return v
    return parse


def spp_option(option: str, lo: int = 1):
    """argparse type of a samples-per-pixel option: a whole number from ``lo`` to :data:`MAX_SPP`."""
    return int_at_least(option, lo, MAX_SPP)


def positive_int(option):
    return int_at_least(option, 1)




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


def add_common_options(p, *, seed_help: str, exposure_help: str) -> None:
    """Options every rendering sub-command shares."""
    p.add_argument("--res", default=None, metavar="WxH", help="film size, e.g. 512x512 (default: the scene's)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=0, help=seed_help)
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant: llvm_ad_rgb (CPU) or cuda_ad_rgb (GPU) "
                        "(default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--exposure", type=positive_float("--exposure"), default=1.0, help=exposure_help)
    p.add_argument("--overwrite", action="store_true", help="replace outputs that already exist")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def add_approx_options(parser) -> None:
    """Options of the fast path; their defaults are the settings dataclasses' (approx/settings.py)."""
    parser.add_argument("--subpixel", type=positive_int("--subpixel"), default=GBufferSettings.subpixel,
                        metavar="N", help="approx: N x N G-buffer samples per pixel (stratum centres)")
    parser.add_argument("--shadow-res", type=positive_int("--shadow-res"), default=ShadowSettings.resolution,
                        metavar="TEXELS", help="approx: shadow-map texels per face side")
    parser.add_argument("--caches", type=positive_int("--caches"), default=PRCSettings.caches, metavar="N",
                        help="approx: radiance caches for the indirect1/indirect/full stages")
    parser.add_argument("--placement", choices=PLACEMENTS, default=PRCSettings.placement,
                        help="approx: where the radiance caches go (adaptive: denser near geometry, on glossy "
                             "receivers and near translucent objects; approx/caches.py)")
    parser.add_argument("--pcf-radius", type=nonneg_int("--pcf-radius"),
                        default=ShadowSettings.pcf_radius, metavar="R",
                        help="approx: percentage-closer filtering with (2R+1)^2 bilinear taps")


def nonneg_int(option):
    return int_at_least(option, 0)


def approx_settings_from(args):
    """The :class:`approx.settings.ApproxSettings` of parsed options (validated: UserError if bad)."""
    return ApproxSettings(gbuffer=GBufferSettings(subpixel=args.subpixel),
                          shadow=ShadowSettings(resolution=args.shadow_res, pcf_radius=args.pcf_radius)).validate()




def add_cluster_options(p) -> None:
    """``--workers N | --scheduler ADDRESS`` (DESIGN.md sections 8 and 10): run the command's tasks on Dask."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=positive_int("--workers"), default=None, metavar="N",
                   help="run reference passes and report sections on a local Dask cluster of N worker processes "
                        f"of {ClusterSettings.threads_per_worker} thread each, needs pip install '.[distributed]' "
                        "(default: in-process)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run them on the Dask scheduler at ADDRESS, e.g. tcp://host:8786 (README: 'Running on a "
                        f"Dask cluster') (default: ${SCHEDULER_ENV} if set, else in-process)")
    p.add_argument("--connect-timeout", type=positive_float("--connect-timeout"),
                   default=ClusterSettings.connect_timeout_s, metavar="SECONDS",
                   help="with --scheduler: how long to wait for the scheduler and a worker")


def cluster_settings_from(args) -> ClusterSettings | None:
    """The cluster of parsed :func:`add_cluster_options` options (None: in-process). A command without them,
    or ``render --method approx`` (one fast render), ignores ``$MATEDIT_SCHEDULER``."""
    if not hasattr(args, "workers"):
        return None
    explicit = args.workers is not None or args.scheduler is not None
    if getattr(args, "method", None) == "approx" and not explicit:
        return None
    return cluster_settings(getattr(args, "workers", None), getattr(args, "scheduler", None),
                            connect_timeout_s=getattr(args, "connect_timeout", ClusterSettings.connect_timeout_s))
