"""Colour: the sRGB transfer curves and the one display transform (DESIGN.md section 5).

Radiance everywhere in matedit is linear Rec.709 RGB (float32, HxWx3). What a person sees, paints and
compares is *display sRGB* in [0, 1]::

    display(L) = srgb_oetf(clip(exposure * L, 0, 1))

The paint editor inverts this same transform (:func:`display_inverse`) to turn painted colours into target
radiance, so previews, paint and metrics all agree on what a pixel value means.

References
----------
.. [1] IEC 61966-2-1:1999, "Multimedia systems and equipment - Colour measurement and management -
       Part 2-1: Colour management - Default RGB colour space - sRGB".
.. [2] ITU-R BT.709-6 (2015), "Parameter values for the HDTV standards for production and international
       programme exchange", item 3.2 (luminance weights).
"""
from __future__ import annotations

import re

import numpy as np

from .errors import UserError

__all__ = [
    "srgb_oetf",
    "srgb_eotf",
    "display",
    "display_inverse",
    "to_uint8",
    "parse_hex_color",
    "luminance",
    "REC709_LUMA",
]

#: Rec.709 / sRGB luminance weights of linear R, G, B (ITU-R BT.709-6, item 3.2).
REC709_LUMA = (0.2126, 0.7152, 0.0722)

# IEC 61966-2-1 constants: the linear segment meets the power segment at 0.0031308 (linear) and
# 0.04045 (encoded); both are the standard's own rounded values.
_LINEAR_CUT = 0.0031308
_ENCODED_CUT = 0.04045


def _float_array(x, name: str) -> np.ndarray:
    """Return ``x`` as a floating array (float32 stays float32; everything else becomes float64)."""
    a = np.asarray(x)
    if a.dtype.kind not in "fiub":
        raise TypeError(f"{name} must be a numeric array, got dtype {a.dtype}.")
    if a.dtype.kind != "f":
        a = a.astype(np.float64)
    return a


def _check_exposure(exposure: float) -> float:
    exposure = float(exposure)
    if not (np.isfinite(exposure) and exposure > 0.0):
        raise ValueError(f"exposure must be a finite number > 0, got {exposure!r}.")
    return exposure


def srgb_oetf(x):
    """Encode linear values with the sRGB transfer curve (IEC 61966-2-1).

    ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x^(1/2.4) - 0.055``.

    Parameters
    ----------
    x : array_like
        Linear values. The curve is defined on [0, 1]; values outside are clipped to [0, 1] first.
        NaN stays NaN (use :func:`display` for images, which never emits NaN).

    Returns
    -------
    ndarray
        Encoded values in [0, 1], same shape as ``x``; float32 if ``x`` is float32, else float64.

    References
    ----------
    .. [1] IEC 61966-2-1:1999, section 5.3 (the inverse of equation (1)).

    Examples
    --------
    >>> float(srgb_oetf(0.5))  # doctest: +ELLIPSIS
    0.7353569...
    """
    a = _float_array(x, "x")
    v = np.clip(a.astype(np.float64), 0.0, 1.0)
    out = np.where(v <= _LINEAR_CUT, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)
    return out.astype(a.dtype, copy=False)


def srgb_eotf(v):
    """Decode sRGB-encoded values to linear (IEC 61966-2-1), the inverse of :func:`srgb_oetf`.

    ``v / 12.92`` for ``v <= 0.04045``, else ``((v + 0.055) / 1.055)^2.4``.

    Parameters
    ----------
    v : array_like
        Encoded values, clipped to [0, 1] first. NaN stays NaN.

    Returns
    -------
    ndarray
        Linear values in [0, 1]; float32 if ``v`` is float32, else float64.

    References
    ----------
    .. [1] IEC 61966-2-1:1999, section 5.2, equation (1).
    """
    a = _float_array(v, "v")
    e = np.clip(a.astype(np.float64), 0.0, 1.0)
    out = np.where(e <= _ENCODED_CUT, e / 12.92, np.power((e + 0.055) / 1.055, 2.4))
    return out.astype(a.dtype, copy=False)


def display(radiance, *, exposure: float = 1.0):
    """The display transform: linear radiance to display sRGB, ``srgb_oetf(clip(exposure * L, 0, 1))``.

    Parameters
    ----------
    radiance : array_like
        Linear Rec.709 radiance, any shape (typically HxWx3).
    exposure : float, optional
        Scale applied before clipping (> 0). Default 1.

    Returns
    -------
    ndarray
        Display sRGB in [0, 1], same shape; float32 if ``radiance`` is float32, else float64.

    Notes
    -----
    Never emits NaN: NaN maps to 0 (black) and +Inf to 1 (white), -Inf to 0. An image reaching here with
    NaN is a bug upstream (DESIGN.md section 7); this keeps a preview viewable while the bug is found.
    """
    exposure = _check_exposure(exposure)
    a = _float_array(radiance, "radiance")
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = a.astype(np.float64) * exposure
    scaled = np.nan_to_num(scaled, nan=0.0, posinf=1.0, neginf=0.0)
    return srgb_oetf(np.clip(scaled, 0.0, 1.0)).astype(a.dtype, copy=False)


def display_inverse(srgb, *, exposure: float = 1.0):
    """Target radiance for a display sRGB colour: the inverse of :func:`display` on its unclipped range.

    ``srgb_eotf(v) / exposure``. This is what the paint editor uses to turn painted colours into target
    radiance.

    Parameters
    ----------
    srgb : array_like
        Display sRGB values in [0, 1] (e.g. a painted colour, or an HxWx3 paint image).
    exposure : float, optional
        The exposure the colour was painted under (> 0). Default 1.

    Returns
    -------
    ndarray
        Linear radiance in [0, 1/exposure], same shape; float32 if ``srgb`` is float32, else float64.

    Raises
    ------
    ValueError
        If ``srgb`` has NaN/Inf or values outside [0, 1].

    Notes
    -----
    :func:`display` clips, so it is not invertible above the clip point: a value of 1.0 maps to the clip
    point ``1 / exposure``, and every radiance at or above it displays as 1.0. A saturated paint channel
    (1.0) therefore means "at least this bright", not "exactly this bright"; the editor should treat it as
    a lower bound. Likewise 0.0 means "at most 0", which for radiance is exactly 0.
    """
    exposure = _check_exposure(exposure)
    a = _float_array(srgb, "srgb")
    if a.size:
        if not np.all(np.isfinite(a)):
            raise ValueError("display_inverse: srgb has NaN or Inf values; display sRGB must lie in [0, 1].")
        lo, hi = float(a.min()), float(a.max())
        if lo < 0.0 or hi > 1.0:
            raise ValueError(
                f"display_inverse: srgb values must lie in [0, 1], got range [{lo:g}, {hi:g}]; "
                "pass display sRGB (e.g. from read_png or parse_hex_color), not radiance or 0-255 values."
            )
    return (srgb_eotf(a).astype(np.float64) / exposure).astype(a.dtype, copy=False)


def to_uint8(display_img):
    """Quantise a display image in [0, 1] to 8 bits: ``round(255 * clip(v, 0, 1))``.

    Parameters
    ----------
    display_img : array_like
        Display sRGB values (output of :func:`display`), any shape.

    Returns
    -------
    ndarray of uint8
        Same shape.

    Raises
    ------
    ValueError
        If the input has NaN (a bug upstream: :func:`display` never emits NaN).
    """
    a = _float_array(display_img, "display_img")
    if np.isnan(a).any():
        raise ValueError("to_uint8: input has NaN values; pass the output of display(), which has none.")
    return np.rint(np.clip(a.astype(np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)


_HEX = re.compile(r"#([0-9a-fA-F]{6})")


def parse_hex_color(text: str, *, where: str = "color") -> tuple[float, float, float]:
    """Parse a ``'#rrggbb'`` colour to a display sRGB triple in [0, 1].

    Parameters
    ----------
    text : str
        The colour, ``#`` followed by six hex digits (case-insensitive; surrounding spaces allowed).
    where : str, optional
        Where the colour came from, for the error message (e.g. ``"strokes.json: stroke 3"``).

    Returns
    -------
    tuple of float
        ``(r, g, b)``, each ``byte / 255``: display sRGB, not radiance (see :func:`display_inverse`).

    Raises
    ------
    UserError
        If ``text`` is not of the form ``#rrggbb``.

    Examples
    --------
    >>> parse_hex_color("#ff8000")  # doctest: +ELLIPSIS
    (1.0, 0.50196..., 0.0)
    """
    m = _HEX.fullmatch(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise UserError(where, f"{text!r} is not a colour of the form '#rrggbb'",
                        "write the colour as '#' and six hex digits, e.g. '#ff8000'")
    h = m.group(1)
    return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))


def luminance(rgb):
    """Relative luminance of linear Rec.709 RGB: ``0.2126 R + 0.7152 G + 0.0722 B``.

    Parameters
    ----------
    rgb : array_like
        Linear RGB with channels on the last axis (shape ``(..., 3)``).

    Returns
    -------
    ndarray
        Shape ``rgb.shape[:-1]``; float32 if ``rgb`` is float32, else float64.

    Notes
    -----
    The weights apply to *linear* values; for display sRGB decode with :func:`srgb_eotf` first.

    References
    ----------
    .. [1] ITU-R BT.709-6 (2015), item 3.2.
    """
    a = _float_array(rgb, "rgb")
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"luminance: rgb must have 3 channels on its last axis, got shape {a.shape}.")
    return (a.astype(np.float64) @ np.asarray(REC709_LUMA)).astype(a.dtype, copy=False)
