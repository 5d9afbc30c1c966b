"""Paint input (DESIGN.md section 6): an RGBA image or a stroke list, to a mask and target radiance.

Two formats, both at the render resolution ``W x H``:
- an **RGBA image** (PNG): ``alpha > 0`` marks painted pixels, RGB is the target colour in display sRGB;
- a **stroke list** (JSON): ``[{"points": [[x, y], ...], "radius": px, "color": "#rrggbb"}, ...]`` in pixel
  coordinates (origin at the top-left corner of the image, pixel ``(i, j)`` has its centre at
  ``(i + 0.5, j + 0.5)``). A pixel is painted by a stroke when its centre lies within ``radius`` of the
  stroke's polyline (a single point paints a disk); later strokes paint over earlier ones.

The target radiance is :func:`matedit.core.color.display_inverse` of the painted colour (the inverse of the display
transform the renders are viewed with). Every problem with the file is a :class:`~matedit.core.errors.UserError`
naming the file and the fix.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from approx.scene_data import INVALID_OBJECT
from matedit.core.color import display_inverse, parse_hex_color
from matedit.core.errors import UserError
from matedit.core.imageio import read_png

__all__ = ["Paint", "load_paint", "rasterize_strokes", "paint_from_arrays", "painted_objects"]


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
    """
    mask: np.ndarray
    srgb: np.ndarray
    target: np.ndarray
    source: str = "<array>"
    exposure: float = 1.0
    strokes: int = 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def pixel_count(self) -> int:
        return int(self.mask.sum())


def paint_from_arrays(mask, srgb, *, source: str = "<array>", exposure: float = 1.0, strokes: int = 0) -> Paint:
    """A :class:`Paint` from a mask and display colours (checks them; empty mask is an error)."""
    mask = np.asarray(mask, dtype=bool)
    srgb = np.asarray(srgb, dtype=np.float64)
    if srgb.shape != mask.shape + (3,):
        raise UserError(source, f"paint colours have shape {srgb.shape}, expected {mask.shape + (3,)}",
                        "give an HxWx3 colour image matching the HxW mask")
    if not mask.any():
        raise UserError(source, "the paint covers no pixel (empty mask)",
                        "paint at least one pixel (alpha > 0 in an RGBA image, or a stroke inside the image)")
    srgb = np.where(mask[..., None], np.clip(np.nan_to_num(srgb, nan=0.0), 0.0, 1.0), 0.0)
    target = np.where(mask[..., None], display_inverse(srgb, exposure=exposure), 0.0)
    return Paint(mask=mask, srgb=srgb, target=target, source=source, exposure=float(exposure), strokes=strokes)


def _segment_distance(px, py, a, b):
    """Distance of points ``(px, py)`` to the segment ``a -> b`` (vectorised)."""
    d = b - a
    len2 = float(d @ d)
    if len2 <= 0.0:
        return np.hypot(px - a[0], py - a[1])
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / len2, 0.0, 1.0)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


def rasterize_strokes(strokes, width: int, height: int, *, where: str = "strokes") -> tuple[np.ndarray, np.ndarray]:
    """Rasterise a stroke list into a mask and display colours (see the module docstring).

    Parameters
    ----------
    strokes : list of dict
        ``{"points": [[x, y], ...], "radius": float > 0, "color": "#rrggbb"}``.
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
    if not isinstance(strokes, list) or not strokes:
        raise UserError(where, "the stroke file must hold a non-empty JSON list of strokes",
                        'write [{"points": [[x, y], ...], "radius": 8, "color": "#cc2010"}]')
    mask = np.zeros((height, width), dtype=bool)
    srgb = np.zeros((height, width, 3), dtype=np.float64)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    for k, stroke in enumerate(strokes):   # strokes are few; each one is rasterised vectorised
        label = f"{where}: stroke {k}"
        if not isinstance(stroke, dict) or not {"points", "radius", "color"} <= set(stroke):
            raise UserError(label, "a stroke needs the keys 'points', 'radius' and 'color'",
                            'write {"points": [[x, y], ...], "radius": 8, "color": "#cc2010"}')
        unknown = set(stroke) - {"points", "radius", "color"}
        if unknown:
            raise UserError(label, f"unknown key(s) {sorted(unknown)}", "use only 'points', 'radius' and 'color'")
        try:
            pts = np.asarray(stroke["points"], dtype=np.float64)
        except (TypeError, ValueError):
            pts = np.zeros((0,))
        if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise UserError(label, "'points' must be a non-empty list of [x, y] pixel coordinates",
                            "write e.g. \"points\": [[40, 120], [60, 130]]")
        radius = stroke["radius"]
        if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not np.isfinite(radius) or radius <= 0:
            raise UserError(label, f"'radius' = {radius!r} is not a number > 0", "give the brush radius in pixels, e.g. 8")
        colour = np.asarray(parse_hex_color(stroke["color"], where=label), dtype=np.float64)
        dist = np.full((height, width), np.inf)
        segments = list(zip(pts[:-1], pts[1:])) or [(pts[0], pts[0])]
        for a, b in segments:              # segments of one stroke: a handful
            dist = np.minimum(dist, _segment_distance(xs, ys, a, b))
        hit = dist <= float(radius)
        mask |= hit
        srgb[hit] = colour
    return mask, srgb


def load_paint(path, *, width: int, height: int, exposure: float = 1.0) -> Paint:
    """Read a paint file (RGBA PNG or stroke JSON) for a render of ``width x height``.

    Parameters
    ----------
    path : str or Path
        ``.json``: a stroke list; anything else: an RGBA image.
    width, height : int
        The render resolution the paint must match.
    exposure : float
        Exposure of the display the paint was made on (default 1).

    Returns
    -------
    Paint

    Raises
    ------
    UserError
        Missing or unreadable file, bad JSON or stroke schema, an image of the wrong size or without an
        alpha channel, an empty mask.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(p, "paint file not found", "check the path (demo paint files are in scenes/paint/)")
    if p.suffix.lower() == ".json":
        try:
            strokes = json.loads(p.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise UserError(p, f"not valid JSON ({exc})", "write the strokes as a JSON list") from None
        if isinstance(strokes, dict) and "strokes" in strokes:
            strokes = strokes["strokes"]
        mask, srgb = rasterize_strokes(strokes, width, height, where=str(p))
        if not mask.any():
            raise UserError(p, "no stroke reaches a pixel of the image (empty mask)",
                            f"give stroke points inside the {width}x{height} image")
        return paint_from_arrays(mask, srgb, source=str(p), exposure=exposure, strokes=len(strokes))
    img = read_png(p)
    if img.ndim != 3 or img.shape[2] != 4:
        raise UserError(p, "the paint image has no alpha channel (RGB), so painted pixels cannot be told apart",
                        "save it as RGBA: alpha > 0 where painted, RGB = the target colour")
    if img.shape[:2] != (height, width):
        raise UserError(p, f"the paint image is {img.shape[1]}x{img.shape[0]}, the render is {width}x{height}",
                        f"paint at the render resolution {width}x{height} (or render with --res "
                        f"{img.shape[1]}x{img.shape[0]})")
    mask = img[..., 3] > 0
    if not mask.any():
        raise UserError(p, "the paint image has no painted pixel (alpha is 0 everywhere)",
                        "paint with alpha > 0 where the colour should change")
    return paint_from_arrays(mask, img[..., :3], source=str(p), exposure=exposure)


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
