"""Settings of the fast path, one typed dataclass per concern, with documented defaults.

:class:`ApproxSettings` groups them; ``ApproxSettings().asdict()`` is what goes into every output's JSON
sidecar, and the CLI builds its approx-only options from the fields here (later issues add cache,
lumitexel and splatting settings beside these).

Every setting is validated at the door (:meth:`ApproxSettings.validate`): a bad value is a
:class:`~matedit.errors.UserError` naming the setting and the fix, since settings come from the user
(command line, bench scripts).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from matedit.errors import UserError

__all__ = ["GBufferSettings", "ShadowSettings", "ApproxSettings"]


def _need(ok: bool, where: str, problem: str, fix: str) -> None:
    if not ok:
        raise UserError(where, problem, fix)


@dataclass(frozen=True)
class GBufferSettings:
    """How the G-buffer samples each pixel.

    Attributes
    ----------
    subpixel : int
        ``N``: each pixel is sampled at the centres of an ``N x N`` grid of strata (deterministic), default
        2 (4 samples per pixel). The pixel value is their mean, the box filter of the scene's ``hdrfilm``:
        edges then match the box-filtered reference up to the coverage error of ``N^2`` point samples.
        1 = one sample at the pixel centre (aliased edges).
    """

    subpixel: int = 2

    @property
    def samples_per_pixel(self) -> int:
        return self.subpixel * self.subpixel

    def validate(self) -> "GBufferSettings":
        _need(isinstance(self.subpixel, int) and 1 <= self.subpixel <= 16, f"subpixel={self.subpixel}",
              "the subpixel grid must be a whole number from 1 to 16", "use e.g. --subpixel 2 (2x2 samples)")
        return self


@dataclass(frozen=True)
class ShadowSettings:
    """Shadow maps: resolution, depth bias and percentage-closer filtering (see :mod:`approx.shadowmap`).

    Biases are in units of the *texel footprint* ``w = d * s`` (``d`` the distance from the light, ``s`` the
    texel size in the face's tangent plane at unit distance), so they scale with the scene and the map
    resolution. A depth texel whose centre is ``rho`` texels from the point's own projection counts as lit
    when

        stored_depth >= d - w constant_bias - min(planar, w slope_bias min(tan(theta), max_slope) rho)

    where ``theta`` is the angle between the geometric normal and the light direction and ``planar`` how
    much nearer the receiver's tangent plane is along that texel's ray (0 if farther). A plane tilted by
    ``theta`` changes its depth by ``w tan(theta)`` per texel, so ``slope_bias = 1`` would just suffice
    for a plane; the default bound leaves a margin for the curved receivers it applies to.

    Attributes
    ----------
    resolution : int
        Texels per side of every face (cube faces of point lights, the face of a spot), guard band
        included; default 256 (``scenes/cornell.xml`` at 512x512 pixels: no pixel's visibility off by more
        than 0.5 from exact shadow rays; see ``scripts/bench_direct.py``). Memory: ``6 resolution^2 4``
        bytes per point light (1.5 MiB at 256).
    constant_bias : float
        Depth bias independent of the slope, in texel footprints (default 0.5): covers rounding in the
        depth and in the hit points.
    slope_bias : float
        Slope-scaled bias factor, per texel of distance between the compared texel and the point's
        projection (default 1.5): the most bias a texel gets, whatever the receiver plane says.
    max_slope : float
        Clamp of ``tan(theta)`` (default 200, i.e. 89.7 degrees): beyond it the bias stops growing and
        very grazing receivers may show acne; they receive under 0.5 % of the light at normal incidence.
    pcf_radius : int
        Percentage-closer filtering: ``(2 r + 1)^2`` bilinear taps one texel apart (default 1: 3x3 taps,
        a 4x4-texel footprint with tent weights). 0 = one bilinear tap (2x2 texels).
    spot_face_max_deg : float
        A spot light whose cutoff angle is at most this (degrees) gets one perspective face covering its
        cone; a wider one gets a cube map like a point light (default 60).
    """

    resolution: int = 256
    constant_bias: float = 0.5
    slope_bias: float = 1.5
    max_slope: float = 200.0
    pcf_radius: int = 1
    spot_face_max_deg: float = 60.0

    @property
    def guard_texels(self) -> int:
        """Texels of the guard band round each face: PCF taps near a face's edge stay inside the face."""
        return self.pcf_radius + 2

    def validate(self) -> "ShadowSettings":
        _need(isinstance(self.pcf_radius, int) and 0 <= self.pcf_radius <= 8, f"pcf_radius={self.pcf_radius}",
              "the PCF radius must be a whole number from 0 to 8 texels", "use e.g. --pcf-radius 1")
        _need(isinstance(self.resolution, int) and 4 * self.guard_texels <= self.resolution <= 8192,
              f"shadow resolution={self.resolution}",
              f"the shadow-map resolution must be a whole number from {4 * self.guard_texels} to 8192",
              "use e.g. --shadow-res 256")
        for name in ("constant_bias", "slope_bias"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, f"{name}={v}",
                  "the bias must be a finite number >= 0", f"use e.g. {name}={getattr(ShadowSettings, name)}")
        _need(math.isfinite(self.max_slope) and self.max_slope > 0, f"max_slope={self.max_slope}",
              "the slope clamp must be a finite number > 0", "use e.g. max_slope=200")
        _need(0 < self.spot_face_max_deg < 90, f"spot_face_max_deg={self.spot_face_max_deg}",
              "one perspective face covers less than 90 degrees either side of its axis",
              "use a value in (0, 90), e.g. 60")
        return self


@dataclass(frozen=True)
class ApproxSettings:
    """All settings of the fast path.

    Attributes
    ----------
    gbuffer : GBufferSettings
    shadow : ShadowSettings
    """

    gbuffer: GBufferSettings = field(default_factory=GBufferSettings)
    shadow: ShadowSettings = field(default_factory=ShadowSettings)

    def validate(self) -> "ApproxSettings":
        self.gbuffer.validate()
        self.shadow.validate()
        return self

    def asdict(self) -> dict:
        """Plain nested dict of every setting (what sidecars record)."""
        return asdict(self)
