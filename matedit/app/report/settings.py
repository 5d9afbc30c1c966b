"""What a report depends on besides its scenes: :class:`ReportSettings`, and the stability sweeps it knows.

The fast path's own defaults (cache count, lumitexel size, shadow-map size) are read from
:mod:`approx.settings`, so the report renders with what ``matedit render`` renders with unless told
otherwise. Validation is :func:`matedit.core.settings.need`, before any work.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from approx.settings import ApproxSettings, PRCSettings, ShadowSettings
from edit.session import MODES
from matedit.core.settings import need
from matedit.core.stages import names

__all__ = ["ReportSettings", "SWEEPS", "BUNDLED_SCENES", "approx_settings", "prc_settings"]

#: The scenes ``matedit report`` shows when given none (paths from the checkout; the complex scene last).
BUNDLED_SCENES = ("scenes/cornell.xml", "scenes/bunny.xml", "scenes/translucent.xml", "scenes/gallery.xml")

#: The stability sweeps the report can compute, with their default values (``--stability-sweeps``).
SWEEPS = {
    "alpha": (1, 10, 100, 1000, 10000),
    "caches": (500, 1000, 2000, 6000),
    "lumitexel": (8, 16, 32),
    "shadow": (32, 128, 512, 2048),
    "light": (0.3, 0.1, 0.01, 0.001),
}


def approx_settings(shadow_res: int) -> ApproxSettings:
    """The fast path's settings with shadow maps of ``shadow_res`` texels per face side."""
    return ApproxSettings(shadow=ShadowSettings(resolution=int(shadow_res))).validate()


def prc_settings(caches: int, lumitexel: int, seed: int) -> PRCSettings:
    """Radiance-cache settings with ``caches`` caches of ``lumitexel``-sized maps (the bounce term at most
    the default bounce size)."""
    return PRCSettings(caches=int(caches), seed=seed).with_lumitexel_size(int(lumitexel)).validate()


@dataclass(frozen=True)
class ReportSettings:
    """Everything a report depends on besides its scenes (defaults sized for 3 scenes at 256x256 with cached
    references; ``scripts/bench_all.sh`` times it).

    Attributes
    ----------
    res : (int, int)
        Film size of the stage comparisons, the speed chart and the edits.
    ref_spp : int
        Samples per pixel of the pilot references, the bottom of the ladder ``ref_spp * 4^k`` each stage's
        reference climbs until converged (:mod:`matedit.app.report.converge`).
    ref_budget_s : float
        Seconds the report may spend rendering references beyond the cached ones to converge them (total;
        0: none, the stage rows say what converging would take).
    stages : tuple of str or None
        Stages to show (None: every stage each scene supports).
    caches, lumitexel_size, shadow_res : int
        The fast path's settings for the stages and edits (the speed chart varies them); defaults those of
        :class:`approx.settings.PRCSettings` and :class:`approx.settings.ShadowSettings`.
    exposure : float
        Display exposure of the images, SSIM and FLIP.
    seed : int
        Seed of every random choice (cache placement, references, path tracing, edits).
    variant : str or None
    speed : bool
        Draw the speed-against-accuracy chart (on ``speed_scene``, default the first scene).
    speed_caches, speed_lumitexel, speed_shadow : tuple of int
        Settings of the chart, each varied alone (see :func:`matedit.app.report.speed.speed_configs`).
    speed_base_caches : int
        Cache count of the chart's lumitexel and shadow-map variations.
    pt_max_s : float
        Path tracing's time budget on the chart (rising spp until spent or below every approx error).
    pt_max_spp : int
    warm_runs : int
        Timed warm re-renders per setting (median).
    stability : bool
    stability_sweeps : tuple of (str, tuple)
        Sweeps to compute, ``(name, values)``; names from :data:`SWEEPS`.
    stability_res, stability_spp, stability_caches : int
        Film size (square), reference spp and base cache count of the computed sweeps.
    sweep_files : tuple of str
        Benchmark JSON files whose sweeps are charted too.
    edits : bool
    edit_spp : int
        Samples per pixel of the Mitsuba re-render of each edit.
    edit_mode : str, optional
        ``direct``, ``indirect`` or ``auto`` (as ``matedit edit --mode``) for every paint; default each
        paint's own mode (:func:`matedit.app.report.edits.paint_mode`).
    """
    res: tuple = (256, 256)
    ref_spp: int = 1024
    ref_budget_s: float = 0.0
    stages: tuple | None = None
    caches: int = PRCSettings.caches
    lumitexel_size: int = PRCSettings.lumitexel_size
    shadow_res: int = ShadowSettings.resolution
    exposure: float = 1.0
    seed: int = 0
    variant: str | None = None
    speed: bool = True
    speed_scene: str | None = None
    speed_caches: tuple = (1000, 4000, 12000)
    speed_lumitexel: tuple = (16, 32)
    speed_shadow: tuple = (512, 1024, 2048)
    speed_base_caches: int = 4000
    pt_max_s: float = 60.0
    pt_max_spp: int = 1024
    warm_runs: int = 2
    stability: bool = True
    stability_sweeps: tuple = tuple(SWEEPS.items())
    stability_res: int = 48
    stability_spp: int = 256
    stability_caches: int = 2000
    sweep_files: tuple = ()
    edits: bool = True
    edit_spp: int = 256
    edit_mode: str | None = None

    def approx_settings(self, shadow_res: int | None = None) -> ApproxSettings:
        """The fast path's settings (shadow maps of ``shadow_res``, default the report's)."""
        return approx_settings(shadow_res or self.shadow_res)

    def prc_settings(self, caches: int | None = None, lumitexel: int | None = None) -> PRCSettings:
        """Radiance-cache settings (the report's, with ``caches`` or ``lumitexel`` replaced where given)."""
        return prc_settings(caches or self.caches, lumitexel or self.lumitexel_size, self.seed)

    def validate(self) -> "ReportSettings":
        """Raise :class:`~matedit.core.errors.UserError` for a bad setting (before any work)."""
        need(self.ref_spp >= 2 and self.stability_spp >= 2 and self.edit_spp >= 2,
             "--ref-spp/--stability-spp/--edit-spp", "a reference needs at least 2 samples per pixel (its noise "
             "estimate compares two halves)", "use 2 or more")
        need(math.isfinite(self.ref_budget_s) and self.ref_budget_s >= 0, f"--ref-budget {self.ref_budget_s}",
             "the reference budget must be 0 or more seconds", "give e.g. --ref-budget 3600 (or leave it out)")
        known = names()
        for s in self.stages or ():
            need(s in known, f"--stages {s}", "unknown stage", f"use some of {', '.join(known)}")
        self.prc_settings()
        for c in self.speed_caches:
            self.prc_settings(caches=c)
        for n in self.speed_lumitexel:
            self.prc_settings(lumitexel=n)
        self.prc_settings(caches=self.stability_caches)
        self.prc_settings(caches=self.speed_base_caches)
        for s in (self.shadow_res, *self.speed_shadow):
            ShadowSettings(resolution=int(s)).validate()
        for name, values in self.stability_sweeps:
            need(name in SWEEPS, f"--stability-sweeps {name}", "unknown sweep", f"use some of {', '.join(SWEEPS)}")
            for v in values:
                if name == "caches":
                    self.prc_settings(caches=int(v))
                elif name == "lumitexel":
                    self.prc_settings(lumitexel=int(v))
                elif name == "shadow":
                    ShadowSettings(resolution=int(v)).validate()
                else:
                    need(v > 0, f"--stability-sweeps {name}:{v}", "values must be > 0", "give positive values")
        need(self.edit_mode is None or self.edit_mode in MODES, f"--edit-mode {self.edit_mode}",
             "unknown mode", "use direct, indirect or auto")
        need(min(self.res) >= 8 and self.stability_res >= 8, f"--res {self.res[0]}x{self.res[1]}",
             "images must be at least 8x8 (SSIM's window)", "use e.g. --res 64x64")
        return self
