"""Paint input (DESIGN.md section 6): an RGBA image, a stroke list or paint on the flattened render, to a mask,
a per-pixel weight and target radiance.

Three kinds of input, all at the render resolution ``W x H``, each read by one loader:

- an **RGBA image** (PNG, :func:`paint_from_rgba`): RGB is the target colour in display sRGB (straight alpha);
  alpha is the pixel's **weight**, and a pixel is **painted** when its alpha is at least the threshold
  :attr:`edit.settings.EditSettings.paint_alpha_threshold` (default 0.5; ``matedit edit --alpha-threshold``).
  Why a threshold and not ``alpha > 0``: an image editor's soft or antialiased brush fades its alpha to 0
  over a few pixels around the stroke; those faint pixels are the brush's antialiasing, not paint the user
  meant, and counting them at full strength would paint a ring several pixels wide around the stroke (for a
  small dot, several times the dot's area). Half coverage is where an antialiased edge lies, so 0.5 keeps
  the stroke as drawn. A hard-edged image (alpha 0 or 1) paints what it painted with any threshold;
- a **stroke list** (JSON): ``[{"points": [[x, y], ...], "radius": px, "color": "#rrggbb"}, ...]`` in pixel
  coordinates (origin at the top-left corner of the image, pixel ``(i, j)`` has its centre at
  ``(i + 0.5, j + 0.5)``). A pixel is painted by a stroke when its centre lies within ``radius`` of the
  stroke's polyline (a single point paints a disk); later strokes paint over earlier ones; weight 1. Two
  optional brush keys, which the studio writes: ``hardness`` in [0, 1] (default 1: a hard edge; lower: the
  opacity falls off smoothly from ``hardness * radius`` to 0 at ``radius``, and the pixels of the fall-off
  are painted with that weight, down to :data:`MIN_BRUSH_WEIGHT`), and ``exposure`` (the display exposure the
  colour was chosen under; default the paint's);
- **paint on the flattened render** (any PNG with ``--base RENDER.png``, :func:`paint_on_base`): the user
  painted over a copy of the render (``OUTDIR/before.png`` of ``matedit edit``, or the PNG beside
  ``matedit render --method approx ... -o X.exr``). A pixel is painted where the paint differs from the base
  by more than :data:`BASE_TOLERANCE` (2) 8-bit display levels in some channel; its target colour is the
  paint's RGB there; weight 1. Why 2 levels: the render's PNG is written and read back exactly, so an
  untouched pixel differs by 0, yet an editor that re-encodes the image (colour management through an ICC
  profile, a 16-bit working space, dithering on export) can move untouched pixels by a level or so; a
  deliberate stroke changes a colour by far more than 2 levels of 255. A paint with an alpha channel is first
  flattened over the base (``alpha * paint + (1 - alpha) * base``: what the user saw); the base's own alpha,
  if any, is ignored.

The target radiance is :func:`matedit.core.color.display_inverse` of the painted colour (the inverse of the display
transform the renders are viewed with). Every problem with the file is a :class:`~matedit.core.errors.UserError`
naming the file and the fix.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from approx.scene_data import INVALID_OBJECT
from matedit.core.color import display, display_inverse, parse_hex_color
from matedit.core.errors import UserError
from matedit.core.imageio import read_json, read_png

from .settings import EditSettings

__all__ = ["Paint", "BASE_TOLERANCE", "MAX_POINTS", "MAX_COORDINATE", "over", "load_paint", "rasterize_strokes", "paint_from_arrays", "paint_from_rgba",
           "paint_from_strokes", "paint_on_base", "painted_objects", "finite_number"]

#: Paint on the flattened render (``--base``): a pixel is painted where some channel differs from the base by
#: more than this many 8-bit display levels (of 255; module docstring).
BASE_TOLERANCE = 2

@dataclass
class Paint:
    """Painted pixels and what they should show.

    Attributes
    ----------
    mask : numpy.ndarray of bool, (H, W)
        Painted pixels.
    srgb : numpy.ndarray, (H, W, 3)
        Painted colour, display sRGB in [0, 1] (0 outside the mask).
    target : numpy.ndarray, (H, W, 3)
        Target radiance, ``display_inverse(srgb, exposure)`` (0 outside the mask).
    source : str
        The file (or ``"<array>"``) the paint came from, for messages and sidecars.
    exposure : float
        Display exposure the paint was made under.
    strokes : int
        Number of strokes (0 for an image).
    weight : numpy.ndarray, (H, W)
        Each pixel's weight in [0, 1]: an RGBA image's alpha where painted, 1 on a stroke or on paint made
        on the flattened render, 0 outside the mask (default: the mask). The direct solve
        (:mod:`edit.solve`) finds each painted pixel's BRDF from that pixel alone, so it reads the mask (a
        weight would not change a pixel's own solution); the weight is what a fit pooled over pixels reads.
    """
    mask: np.ndarray
    srgb: np.ndarray
    target: np.ndarray
    source: str = "<array>"
    exposure: float = 1.0
    strokes: int = 0
    weight: np.ndarray | None = None

    def __post_init__(self):
        if self.weight is None:
            self.weight = self.mask.astype(np.float64)

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def pixel_count(self) -> int:
        return int(self.mask.sum())

    def compact(self) -> "Paint":
        """The same paint with its colours, target and weight in float32 (half the memory): what a long
        session's history keeps for the edit's paint (:class:`edit.editor.Editor`), which only verification
        and sidecars read; a solve reads the float64 paint it was given."""
        return Paint(mask=self.mask, srgb=self.srgb.astype(np.float32), target=self.target.astype(np.float32),
                     source=self.source, exposure=self.exposure, strokes=self.strokes,
                     weight=self.weight.astype(np.float32))

    def shown(self, before: np.ndarray) -> np.ndarray:
        """The display colour the paint shows laid over the render ``before`` (HxWx3 linear radiance) with its
        weight as opacity, in linear radiance (premultiplied: ``w T + (1 - w) L``, what the solve aims at,
        :mod:`edit.solve`), then displayed: ``srgb`` where the weight is 1 and outside the mask."""
        w = self.weight[..., None]
        soft = self.mask & (self.weight < 1.0)
        if not soft.any():
            return self.srgb
        blend = display(np.clip(over(self.target, np.nan_to_num(before), self.weight), 0.0, None),
                        exposure=self.exposure)
        return np.where(soft[..., None], blend, self.srgb)


def over(target: np.ndarray, current: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Paint of opacity ``weight`` laid over the render: ``w T + (1 - w) L`` in linear radiance (premultiplied),
    per pixel; ``target``, ``current`` (..., 3), ``weight`` (...). The one home of the blend the solve aims at
    (:func:`edit.solve.solve_pixels`) and :meth:`Paint.shown` displays."""
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, 1.0)[..., None]
    return w * target + (1.0 - w) * current


def paint_from_arrays(mask, srgb, *, source: str = "<array>", exposure: float = 1.0, strokes: int = 0,
                      weight=None, target=None) -> Paint:
    """A :class:`Paint` from a mask and display colours (checks them; empty mask is an error); ``weight``
    (HxW, default 1) is kept on the painted pixels, 0 elsewhere; ``target`` (HxWx3 linear radiance, default
    ``display_inverse(srgb, exposure)``): a target the display colours show clipped (a colour chosen under
    another exposure, :func:`paint_from_strokes`)."""
    mask = np.asarray(mask, dtype=bool)
    srgb = np.asarray(srgb, dtype=np.float64)
    if srgb.shape != mask.shape + (3,):
        raise UserError(source, f"paint colours have shape {srgb.shape}, expected {mask.shape + (3,)}",
                        "give an HxWx3 colour image matching the HxW mask")
    if not mask.any():
        raise UserError(source, "the paint covers no pixel (empty mask)",
                        "paint at least one pixel (alpha at or above the threshold in an RGBA image, or a "
                        "stroke inside the image)")
    srgb = np.where(mask[..., None], np.clip(np.nan_to_num(srgb, nan=0.0), 0.0, 1.0), 0.0)
    target = np.where(mask[..., None], display_inverse(srgb, exposure=exposure) if target is None else
                      np.clip(np.nan_to_num(np.asarray(target, dtype=np.float64), nan=0.0), 0.0, None), 0.0)
    weight = np.ones(mask.shape) if weight is None else np.asarray(weight, dtype=np.float64)
    if weight.shape != mask.shape:
        raise UserError(source, f"paint weights have shape {weight.shape}, expected {mask.shape}",
                        "give an HxW weight image matching the HxW mask")
    weight = np.where(mask, np.clip(weight, 0.0, 1.0), 0.0)
    return Paint(mask=mask, srgb=srgb, target=target, source=source, exposure=float(exposure), strokes=strokes,
                 weight=weight)


def _segment_distance(px, py, a, b):
    """Distance of points ``(px, py)`` to the segment ``a -> b`` (vectorised)."""
    d = b - a
    len2 = float(d @ d)
    if len2 <= 0.0:
        return np.hypot(px - a[0], py - a[1])
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / len2, 0.0, 1.0)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


#: Stroke-JSON keys: the required ones and the optional brush keys (module docstring).
STROKE_KEYS = ("points", "radius", "color")
BRUSH_KEYS = ("hardness", "exposure")

#: A soft brush's fall-off ends where its opacity drops below one 8-bit level: fainter pixels are not painted.
MIN_BRUSH_WEIGHT = 1.0 / 255.0
#: Points of one stroke at most (the studio's messages have the same limit): each segment of the polyline
#: is rasterised over the stroke's bounding box, so a stroke of hundreds of thousands of points would take
#: minutes; a longer drag is several strokes.
MAX_POINTS = 4096
#: A point coordinate's and a radius' magnitude at most (pixels): far outside any render (16384 a side at
#: most), and small enough that the bounding box of a stroke is a finite whole number.
MAX_COORDINATE = 1e6


def _stroke_coverage(strokes, width: int, height: int, where: str):
    """Per stroke of a stroke list, validated: ``(hit, weight, colour, exposure)`` -- the pixels it paints
    (HxW bool), its opacity there (HxW), its display sRGB colour and the exposure it was chosen under (None:
    the paint's). ``weight`` is 1 within ``hardness * radius`` of the polyline and falls off smoothly to 0 at
    ``radius`` (``1 - smoothstep``); a hard brush (``hardness`` 1, the default) has weight 1 on every pixel it
    paints."""
    if not isinstance(strokes, list) or not strokes:
        raise UserError(where, "the stroke file must hold a non-empty JSON list of strokes",
                        'write [{"points": [[x, y], ...], "radius": 8, "color": "#cc2010"}]')
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    for k, stroke in enumerate(strokes):   # strokes are few; each one is rasterised vectorised
        label = f"{where}: stroke {k}"
        if not isinstance(stroke, dict) or not set(STROKE_KEYS) <= set(stroke):
            raise UserError(label, "a stroke needs the keys 'points', 'radius' and 'color'",
                            'write {"points": [[x, y], ...], "radius": 8, "color": "#cc2010"}')
        unknown = set(stroke) - set(STROKE_KEYS) - set(BRUSH_KEYS)
        if unknown:
            raise UserError(label, f"unknown key(s) {sorted(unknown)}",
                            f"use only {', '.join(repr(k) for k in STROKE_KEYS + BRUSH_KEYS)}")
        try:
            pts = np.asarray(stroke["points"], dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            pts = np.zeros((0,))
        if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise UserError(label, "'points' must be a non-empty list of [x, y] pixel coordinates",
                            "write e.g. \"points\": [[40, 120], [60, 130]]")
        if len(pts) > MAX_POINTS:
            raise UserError(label, f"'points' holds {len(pts):,} points, more than the {MAX_POINTS:,} a stroke may have",
                            f"split the stroke into strokes of at most {MAX_POINTS:,} points, or drop every "
                            "other point of a densely sampled drag")
        if np.abs(pts).max() > MAX_COORDINATE:
            raise UserError(label, f"a point of 'points' lies {np.abs(pts).max():.3g} pixels from the image, "
                            f"beyond the {MAX_COORDINATE:g} allowed", "give pixel coordinates of the render "
                            "(origin at its top-left corner)")
        radius = stroke["radius"]
        if not finite_number(radius) or not 0 < radius <= MAX_COORDINATE:
            raise UserError(label, f"'radius' = {radius!r} is not a number > 0 and <= {MAX_COORDINATE:g}",
                            "give the brush radius in pixels, e.g. 8")
        hardness = stroke.get("hardness", 1.0)
        if not finite_number(hardness) or not 0.0 <= hardness <= 1.0:
            raise UserError(f"{label}.hardness", f"{hardness!r} is not a number in [0, 1]",
                            "give the brush hardness: 1 = a hard edge, 0 = opacity falling off from the centre")
        exposure = stroke.get("exposure")
        if exposure is not None and (not finite_number(exposure) or exposure <= 0):
            raise UserError(f"{label}.exposure", f"{exposure!r} is not a number > 0",
                            "give the display exposure the colour was chosen under, e.g. 1")
        colour = np.asarray(parse_hex_color(stroke["color"], where=label), dtype=np.float64)
        r = float(radius)
        # Only the pixels of the stroke's bounding box (grown by its radius) can be painted: a long drag of a
        # small brush touches a sliver of the image, and each segment's distance is then computed there.
        x0, y0 = (max(0, int(np.floor(v))) for v in pts.min(axis=0) - r - 1.0)
        x1, y1 = int(np.ceil(pts[:, 0].max() + r + 1.0)), int(np.ceil(pts[:, 1].max() + r + 1.0))
        x1, y1 = min(width, max(x1, x0)), min(height, max(y1, y0))
        box = (slice(y0, y1), slice(x0, x1))
        dist = np.full(xs[box].shape, np.inf)
        segments = list(zip(pts[:-1], pts[1:])) or [(pts[0], pts[0])]
        for a, b in segments:              # segments of one stroke: a handful
            dist = np.minimum(dist, _segment_distance(xs[box], ys[box], a, b))
        if hardness >= 1.0:
            w_box = (dist <= r).astype(np.float64)
        else:
            inner = hardness * r
            t = np.clip((dist - inner) / (r - inner), 0.0, 1.0)
            w_box = np.where(dist <= r, 1.0 - t * t * (3.0 - 2.0 * t), 0.0)
        weight = np.zeros((height, width))
        weight[box] = w_box
        hit = weight >= (1.0 if hardness >= 1.0 else MIN_BRUSH_WEIGHT)
        yield hit, np.where(hit, weight, 0.0), colour, (None if exposure is None else float(exposure))


def finite_number(v) -> bool:
    """``v`` is a JSON number (an int or a float, not a bool), finite as a float: an int beyond float range
    (JSON can hold one) is not (NumPy's ``isfinite`` would raise on a big int, ``math.isfinite`` on a huge one)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def rasterize_strokes(strokes, width: int, height: int, *, where: str = "strokes") -> tuple[np.ndarray, np.ndarray]:
    """Rasterise a stroke list into a mask and display colours (see the module docstring): each pixel takes
    the colour of the last stroke that paints it (the brush keys ``hardness``/``exposure`` are read by
    :func:`paint_from_strokes`, which composites soft strokes; here a soft stroke paints where its opacity is
    at least :data:`MIN_BRUSH_WEIGHT`).

    Parameters
    ----------
    strokes : list of dict
        ``{"points": [[x, y], ...], "radius": float > 0, "color": "#rrggbb"}`` (optionally ``hardness``,
        ``exposure``).
    width, height : int
        Image size.
    where : str
        Name of the input for error messages.

    Returns
    -------
    mask : numpy.ndarray of bool (H, W)
    srgb : numpy.ndarray (H, W, 3)

    Raises
    ------
    UserError
        For a list that does not follow the schema (naming the stroke and the field).
    """
    mask = np.zeros((height, width), dtype=bool)
    srgb = np.zeros((height, width, 3), dtype=np.float64)
    for hit, _, colour, _ in _stroke_coverage(strokes, width, height, where):
        mask |= hit
        srgb[hit] = colour
    return mask, srgb


def _check_size(path, image: np.ndarray, width: int, height: int, what: str) -> None:
    """``image`` must be ``width x height`` (the render's size); ``what`` names it in the message."""
    if image.shape[:2] != (height, width):
        raise UserError(path, f"the {what} is {image.shape[1]}x{image.shape[0]}, the render is {width}x{height}",
                        f"paint at the render resolution {width}x{height} (or render with --res "
                        f"{image.shape[1]}x{image.shape[0]})")


def _threshold(alpha_threshold) -> float:
    """The alpha threshold, validated as :class:`edit.settings.EditSettings` validates it."""
    return EditSettings(paint_alpha_threshold=alpha_threshold).validate().paint_alpha_threshold


def paint_from_rgba(image, *, alpha_threshold: float = EditSettings.paint_alpha_threshold, source: str = "<array>",
                    exposure: float = 1.0) -> Paint:
    """A :class:`Paint` from an RGBA image (HxWx4 display values in [0, 1], straight alpha): painted where
    ``alpha >= alpha_threshold``, weight = alpha there (module docstring).

    Raises
    ------
    UserError
        A threshold outside ``(0, 1]``; no pixel with alpha at or above the threshold (the message gives the
        largest alpha found).
    """
    t = _threshold(alpha_threshold)
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 3 or image.shape[2] != 4:
        raise UserError(source, f"an RGBA paint image has shape HxWx4, this one {image.shape}",
                        "save the paint as RGBA (alpha = 1 where painted, RGB = the target colour)")
    alpha = np.nan_to_num(image[..., 3], nan=0.0)
    mask = alpha >= t
    if not mask.any():
        largest = float(alpha.max()) if alpha.size else 0.0
        problem = ("alpha is 0 everywhere" if largest <= 0.0 else
                   f"the largest alpha is {largest:.3g} ({round(255 * largest)}/255), below the threshold {t:g}")
        raise UserError(source, f"the paint image has no painted pixel ({problem}; a pixel is painted where its "
                        f"alpha is at least {t:g})",
                        f"paint with alpha >= {t:g} where the colour should change (a soft brush's faint edge "
                        f"is not paint), or lower the threshold with --alpha-threshold")
    return paint_from_arrays(mask, image[..., :3], source=source, exposure=exposure, weight=alpha)


def paint_on_base(image, base, *, source: str = "<array>", base_source: str = "<array>",
                  exposure: float = 1.0) -> Paint:
    """A :class:`Paint` from an image painted on the flattened render ``base`` (both HxWx3 or HxWx4 display
    values in [0, 1], same size): painted where some channel differs by more than :data:`BASE_TOLERANCE`
    8-bit levels; the paint's alpha, if any, flattens it over the base first (module docstring).

    Raises
    ------
    UserError
        Images of different sizes; a paint that nowhere differs from the base by more than the tolerance
        (the message gives the largest difference found).
    """
    image = np.asarray(image, dtype=np.float64)
    base_rgb = np.asarray(base, dtype=np.float64)[..., :3]
    if image.shape[:2] != base_rgb.shape[:2]:
        raise UserError(source, f"the paint is {image.shape[1]}x{image.shape[0]}, the base render {base_source} is "
                        f"{base_rgb.shape[1]}x{base_rgb.shape[0]}",
                        "paint on a copy of the base render and save it at the same size")
    rgb = image[..., :3]
    if image.shape[-1] == 4:
        a = image[..., 3:4]
        rgb = a * rgb + (1.0 - a) * base_rgb
    levels = np.rint(255.0 * np.abs(rgb - base_rgb).max(axis=-1))     # 8-bit display levels
    mask = levels > BASE_TOLERANCE
    if not mask.any():
        raise UserError(source, f"the paint does not differ from the base render {base_source} anywhere (largest "
                        f"difference {int(levels.max())}/255; a pixel is painted where it differs by more than "
                        f"{BASE_TOLERANCE}/255)",
                        "paint on a copy of the base render and give that copy to --paint, the unpainted render "
                        "to --base")
    return paint_from_arrays(mask, rgb, source=source, exposure=exposure)


def paint_from_strokes(strokes, width: int, height: int, *, source: str = "<strokes>",
                       exposure: float = 1.0) -> Paint:
    """A :class:`Paint` from a stroke list as a stroke JSON file holds it (a list, or ``{"strokes": [...]}``;
    module docstring), rasterised at ``width x height``; ``source`` names it in messages.

    The strokes are composited in linear radiance, later over earlier, each with its opacity (premultiplied
    *over*: ``A <- w + (1 - w) A``, ``P <- w T + (1 - w) P``, the target ``P / A``): a hard stroke replaces
    what it covers, a soft one blends over it, and the paint's weight is ``A``. A stroke's colour is display
    sRGB under its own ``exposure`` (the studio's view exposure when it was painted) or, without one, under
    the paint's ``exposure``; its target radiance is ``display_inverse(colour, exposure)``.

    Raises
    ------
    UserError
        A list that does not follow the schema, or strokes that reach no pixel of the image.
    """
    if isinstance(strokes, dict) and "strokes" in strokes:
        strokes = strokes["strokes"]
    premult = np.zeros((height, width, 3))
    weight = np.zeros((height, width))
    for hit, w, colour, e in _stroke_coverage(strokes, width, height, source):
        target = display_inverse(colour, exposure=exposure if e is None else e)
        w = w[..., None]
        premult = w * target + (1.0 - w) * premult
        weight = w[..., 0] + (1.0 - w[..., 0]) * weight
    mask = weight > 0.0
    if not mask.any():
        raise UserError(source, "no stroke reaches a pixel of the image (empty mask)",
                        f"give stroke points inside the {width}x{height} image")
    target = np.where(mask[..., None], premult / np.maximum(weight, 1e-12)[..., None], 0.0)
    return paint_from_arrays(mask, display(target, exposure=exposure), source=source, exposure=exposure,
                             strokes=len(strokes), weight=weight, target=target)


def _strokes_paint(path: Path, width: int, height: int, exposure: float) -> Paint:
    """The loader of a stroke list (JSON)."""
    return paint_from_strokes(read_json(path), width, height, source=str(path), exposure=exposure)


def _rgba_paint(path: Path, width: int, height: int, exposure: float, alpha_threshold: float) -> Paint:
    """The loader of an RGBA image (alpha = weight, painted at or above the threshold)."""
    img = read_png(path)
    if img.ndim != 3 or img.shape[2] != 4:
        raise UserError(path, "the paint image has no alpha channel (RGB), so painted pixels cannot be told apart",
                        "save it as RGBA (alpha = 1 where painted, RGB = the target colour), or, if you painted "
                        "on the render itself, give that render with --base RENDER.png")
    _check_size(path, img, width, height, "paint image")
    return paint_from_rgba(img, alpha_threshold=alpha_threshold, source=str(path), exposure=exposure)


def _base_paint(path: Path, base: Path, width: int, height: int, exposure: float) -> Paint:
    """The loader of paint on the flattened render ``base``."""
    if not base.is_file():
        raise UserError(base, "base render not found",
                        "give --base the PNG you painted on (OUTDIR/before.png of matedit edit, or the .png "
                        "beside matedit render -o X.exr)")
    base_img = read_png(base)
    if base_img.shape[:2] != (height, width):
        raise UserError(base, f"the base render is {base_img.shape[1]}x{base_img.shape[0]}, the edit renders at "
                        f"{width}x{height}",
                        f"give --base a render at {width}x{height}, or edit at the base's size with --res "
                        f"{base_img.shape[1]}x{base_img.shape[0]}")
    img = read_png(path)
    return paint_on_base(img, base_img, source=str(path), base_source=str(base), exposure=exposure)


def load_paint(path, *, width: int, height: int, exposure: float = 1.0,
               alpha_threshold: float = EditSettings.paint_alpha_threshold, base=None) -> Paint:
    """Read a paint file (stroke JSON, RGBA PNG, or with ``base`` a PNG painted on that render) for a render
    of ``width x height`` (module docstring).

    Parameters
    ----------
    path : str or Path
        ``.json``: a stroke list; anything else: an image.
    width, height : int
        The render resolution the paint must match.
    exposure : float
        Exposure of the display the paint was made on (default 1).
    alpha_threshold : float
        RGBA image: alpha at or above which a pixel is painted, in ``(0, 1]`` (default
        ``EditSettings.paint_alpha_threshold``).
    base : str or Path, optional
        The render (PNG) the paint was made on; painted = differs from it by more than
        :data:`BASE_TOLERANCE` levels.

    Returns
    -------
    Paint

    Raises
    ------
    UserError
        Missing or unreadable file, bad JSON or stroke schema, ``base`` with a stroke list, an image of the
        wrong size or without an alpha channel (without ``base``), a base of the wrong size, an alpha
        threshold outside ``(0, 1]``, an empty mask (alpha below the threshold everywhere, or a paint
        identical to its base).
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(p, "paint file not found", "check the path (demo paint files are in scenes/paint/)")
    if p.suffix.lower() == ".json":
        if base is not None:
            raise UserError(f"--base {base}", f"--base is for paint images painted on the render; {p} is a stroke "
                            "list, which gives its colours itself",
                            "drop --base, or give --paint the PNG you painted on the base render")
        return _strokes_paint(p, width, height, exposure)
    if base is not None:
        return _base_paint(p, Path(base), width, height, exposure)
    return _rgba_paint(p, width, height, exposure, alpha_threshold)


def painted_objects(paint: Paint, object_ids: np.ndarray, *, invalid: int = INVALID_OBJECT) -> dict[int, np.ndarray]:
    """The painted pixels of each object: ``{object id: HxW mask}`` (pixels' majority object).

    Raises
    ------
    UserError
        If every painted pixel lies on the background (no surface to edit).
    """
    ids = np.asarray(object_ids)
    if ids.shape != paint.mask.shape:
        raise UserError(paint.source, f"the paint is {paint.mask.shape[1]}x{paint.mask.shape[0]}, the render "
                        f"is {ids.shape[1]}x{ids.shape[0]}", "paint at the render resolution")
    on = paint.mask & (ids != invalid)
    if not on.any():
        raise UserError(paint.source, "the paint lies only on the background (no surface under any painted pixel)",
                        "paint over an object of the rendered image")
    return {int(o): on & (ids == o) for o in np.unique(ids[on])}
