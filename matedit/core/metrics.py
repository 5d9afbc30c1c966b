"""Image metrics, on arrays: the one module every stage comparison, test and report uses (DESIGN.md §5).

All functions take ``(test, ref)`` in that order: the image being judged first, the ground truth second.
Radiance inputs are linear Rec.709 (HxWx3); SSIM, FLIP and ΔE2000 work on *display* images, obtained with
the shared display transform :func:`matedit.core.color.display` at the given exposure.

Bad inputs here are programming errors (shapes that differ, NaN in a render), so they raise ``ValueError``
with the fix in the message, never :class:`~matedit.core.errors.UserError`.

References
----------
.. [1] Rousselle, Knaus & Zwicker (2011), "Adaptive sampling and reconstruction using greedy error
       minimization", ACM TOG 30(6) -- relative MSE.
.. [2] Wang, Bovik, Sheikh & Simoncelli (2004), "Image quality assessment: from error visibility to
       structural similarity", IEEE TIP 13(4) -- SSIM.
.. [3] Andersson et al. (2020), "FLIP: A Difference Evaluator for Alternating Images", Proc. ACM CGIT 3(2).
.. [4] Sharma, Wu & Dalal (2005), "The CIEDE2000 color-difference formula: implementation notes,
       supplementary test data, and mathematical observations", Color Res. Appl. 30(1).
"""
from __future__ import annotations

import flip_evaluator
import matplotlib
import numpy as np
from skimage.color import deltaE_ciede2000, rgb2lab
from skimage.metrics import structural_similarity

from .color import display

__all__ = [
    "SSIM_WINDOW",
    "relmse",
    "relmse_map",
    "rmse",
    "ssim",
    "flip",
    "delta_e2000",
    "delta_e2000_lab",
    "robust_max",
    "error_map_image",
    "compare",
    "halves_relmse",
    "noise_floor",
    "at_floor",
    "FLOOR_FACTOR",
    "RELMSE_EPS",
]

#: The ε of relMSE, DESIGN.md §5: keeps dark reference pixels from dominating.
RELMSE_EPS = 0.01

#: A metric within this factor of its noise floor is "at floor" (:func:`at_floor`).
FLOOR_FACTOR = 2.0

#: SSIM window (scikit-image's default, uniform 7x7); images must be at least this large.
SSIM_WINDOW = _SSIM_WIN = 7


# --------------------------------------------------------------------------------------------------------
# Validation at the door
# --------------------------------------------------------------------------------------------------------

def _check_image(a, name: str, *, rgb: bool) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a numeric array, got dtype {a.dtype}.")
    if rgb and (a.ndim != 3 or a.shape[2] != 3):
        raise ValueError(f"{name} must be an HxWx3 image, got shape {a.shape}.")
    if not rgb and a.ndim not in (2, 3):
        raise ValueError(f"{name} must be an HxW or HxWxC image, got shape {a.shape}.")
    if a.size == 0:
        raise ValueError(f"{name} is empty (shape {a.shape}).")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise ValueError(f"{name} has {bad} NaN/Inf values; metrics need finite images "
                         "(fix the producer: no NaN may reach an output, DESIGN.md §7).")
    return a


def _check_pair(test, ref, *, rgb: bool) -> tuple[np.ndarray, np.ndarray]:
    t = _check_image(test, "test", rgb=rgb)
    r = _check_image(ref, "ref", rgb=rgb)
    if t.shape != r.shape:
        raise ValueError(f"Input images must have the same dimensions: test {t.shape} vs ref {r.shape}.")
    return t.astype(np.float64), r.astype(np.float64)


def _check_mask(mask, shape: tuple[int, ...]) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise ValueError(f"mask must be a boolean HxW array, got dtype {m.dtype} (use mask > 0).")
    if m.shape != tuple(shape[:2]):
        raise ValueError(f"mask must be HxW = {tuple(shape[:2])} to match the images, got {m.shape}.")
    if not m.any():
        raise ValueError("mask selects no pixels; a metric over nothing is undefined.")
    return m


def _pixels(a: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    return a if mask is None else a[mask]


# --------------------------------------------------------------------------------------------------------
# Radiance metrics
# --------------------------------------------------------------------------------------------------------

def relmse_map(test, ref, *, eps: float = RELMSE_EPS) -> np.ndarray:
    """Per-pixel relative squared error ``(t - r)^2 / (r^2 + eps)``, averaged over channels.

    Parameters
    ----------
    test, ref : array_like
        HxW or HxWxC linear images of the same shape.
    eps : float, optional
        Regulariser (> 0), default 0.01 (DESIGN.md §5).

    Returns
    -------
    ndarray
        HxW float64 map.

    References
    ----------
    .. [1] Rousselle, Knaus & Zwicker (2011), ACM TOG 30(6).
    """
    t, r = _check_pair(test, ref, rgb=False)
    if not eps > 0:
        raise ValueError(f"eps must be > 0, got {eps!r}.")
    e = (t - r) ** 2 / (r ** 2 + eps)
    return e if e.ndim == 2 else e.mean(axis=2)


def relmse(test, ref, *, eps: float = RELMSE_EPS, mask=None) -> float:
    """Relative MSE: mean over pixels and channels of ``(t - r)^2 / (r^2 + eps)``.

    Parameters
    ----------
    test, ref : array_like
        HxW or HxWxC linear images of the same shape.
    eps : float, optional
        Regulariser (> 0), default 0.01 (DESIGN.md §5).
    mask : ndarray of bool, optional
        HxW; if given, only these pixels count.

    Returns
    -------
    float

    Examples
    --------
    >>> relmse(np.full((2, 2, 3), 1.1), np.ones((2, 2, 3)))  # 0.01 / 1.01  # doctest: +ELLIPSIS
    0.0099009...
    """
    t, _ = _check_pair(test, ref, rgb=False)
    m = _check_mask(mask, t.shape)
    return float(_pixels(relmse_map(test, ref, eps=eps), m).mean())


def rmse(test, ref, *, mask=None) -> float:
    """Root mean squared error over pixels and channels.

    Parameters
    ----------
    test, ref : array_like
        HxW or HxWxC images of the same shape.
    mask : ndarray of bool, optional
        HxW; if given, only these pixels count.

    Returns
    -------
    float
    """
    t, r = _check_pair(test, ref, rgb=False)
    m = _check_mask(mask, t.shape)
    return float(np.sqrt(np.mean(_pixels((t - r) ** 2, m))))


# --------------------------------------------------------------------------------------------------------
# Display-image metrics
# --------------------------------------------------------------------------------------------------------

def ssim(test, ref, *, exposure: float = 1.0, mask=None) -> float:
    """Mean SSIM of the display images (scikit-image, ``data_range=1``, 7x7 uniform window).

    Parameters
    ----------
    test, ref : array_like
        HxWx3 linear radiance, at least 7x7.
    exposure : float, optional
        Display exposure, default 1 (see :func:`matedit.core.color.display`).
    mask : ndarray of bool, optional
        HxW; if given, the SSIM map (computed on the whole image) is averaged over these pixels.

    Returns
    -------
    float
        In [-1, 1]; 1 for identical images.

    Notes
    -----
    Computed per channel on display sRGB and averaged, as ``skimage.metrics.structural_similarity`` with
    ``channel_axis=-1``. Like scikit-image, the mean leaves out the 3-pixel border the window cannot cover.

    References
    ----------
    .. [1] Wang, Bovik, Sheikh & Simoncelli (2004), IEEE TIP 13(4).
    """
    t, r = _check_pair(test, ref, rgb=True)
    m = _check_mask(mask, t.shape)
    if min(t.shape[:2]) < _SSIM_WIN:
        raise ValueError(f"ssim needs images of at least {_SSIM_WIN}x{_SSIM_WIN} pixels, got {t.shape[:2]}.")
    dt, dr = display(t, exposure=exposure), display(r, exposure=exposure)
    kw = dict(data_range=1.0, channel_axis=-1, win_size=_SSIM_WIN)
    if m is None:
        return float(structural_similarity(dt, dr, **kw))
    _, smap = structural_similarity(dt, dr, full=True, **kw)
    pad = (_SSIM_WIN - 1) // 2
    inner = np.zeros_like(m)
    inner[pad:-pad, pad:-pad] = True
    if not (m & inner).any():
        raise ValueError(f"mask selects only border pixels (within {pad} px of the edge); SSIM is undefined.")
    return float(smap[m & inner].mean())


def flip(test, ref, *, exposure: float = 1.0, mask=None) -> tuple[float, np.ndarray]:
    """LDR-FLIP between the display images, with NVIDIA's ``flip_evaluator``.

    Parameters
    ----------
    test, ref : array_like
        HxWx3 linear radiance.
    exposure : float, optional
        Display exposure, default 1 (see :func:`matedit.core.color.display`).
    mask : ndarray of bool, optional
        HxW; if given, the mean is taken over these pixels (the map is always the full image).

    Returns
    -------
    mean : float
        Mean FLIP error in [0, 1]; 0 for identical images.
    error_map : ndarray
        HxW float32 per-pixel FLIP error.

    Notes
    -----
    ``flip_evaluator.evaluate(reference, test, "LDR")`` takes HxWx3 float arrays in [0, 1] and, in LDR
    mode, assumes they are *sRGB-encoded* (``inputsRGB=True``, its default); it linearises them itself.
    So we pass the display sRGB images, not radiance. Viewing conditions are FLIP's default, 67 pixels per
    degree. For reference, black against white gives a mean of about 0.967.

    References
    ----------
    .. [1] Andersson et al. (2020), Proc. ACM CGIT 3(2).
    """
    t, r = _check_pair(test, ref, rgb=True)
    m = _check_mask(mask, t.shape)
    dt = np.ascontiguousarray(display(t.astype(np.float32), exposure=exposure))
    dr = np.ascontiguousarray(display(r.astype(np.float32), exposure=exposure))
    # A fresh parameters dict each call: evaluate() has a mutable default and writes the used values back.
    emap, mean, _ = flip_evaluator.evaluate(dr, dt, "LDR", inputsRGB=True, applyMagma=False,
                                            computeMeanError=True, parameters={})
    emap = np.asarray(emap, dtype=np.float32).reshape(t.shape[:2])
    if m is not None:
        mean = float(emap[m].astype(np.float64).mean())
    return float(mean), emap


def delta_e2000_lab(lab1, lab2) -> np.ndarray:
    """CIEDE2000 colour difference of CIE L*a*b* colours (scikit-image, kL = kC = kH = 1).

    Parameters
    ----------
    lab1, lab2 : array_like
        L*a*b* with channels on the last axis, same shape ``(..., 3)``.

    Returns
    -------
    ndarray
        ΔE00, shape ``lab1.shape[:-1]``.

    References
    ----------
    .. [1] Sharma, Wu & Dalal (2005), Color Res. Appl. 30(1); the tests check their Table 1.
    """
    a, b = np.asarray(lab1, dtype=np.float64), np.asarray(lab2, dtype=np.float64)
    if a.shape != b.shape or a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"lab1 and lab2 must have the same shape (..., 3), got {a.shape} and {b.shape}.")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("lab1/lab2 have NaN or Inf values.")
    return np.asarray(deltaE_ciede2000(a, b, channel_axis=-1), dtype=np.float64)


def delta_e2000(srgb_a, srgb_b) -> np.ndarray:
    """CIEDE2000 difference of display sRGB colours (D65, 2° observer), e.g. painted vs rendered.

    Parameters
    ----------
    srgb_a, srgb_b : array_like
        Display sRGB in [0, 1], same shape ``(..., 3)`` (an HxWx3 image or an Nx3 list of pixels). Use
        :func:`matedit.core.color.display` to get them from radiance.

    Returns
    -------
    ndarray
        ΔE00 map, shape ``srgb_a.shape[:-1]`` (HxW for images). About 1 is a just-noticeable difference.

    Notes
    -----
    ``skimage.color.rgb2lab`` decodes sRGB with the IEC 61966-2-1 curve, then converts to XYZ and L*a*b*
    under D65, so the input is display sRGB, not linear radiance.
    """
    a, b = np.asarray(srgb_a, dtype=np.float64), np.asarray(srgb_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"srgb_a and srgb_b must have the same shape (..., 3), got {a.shape} and {b.shape}.")
    for name, x in (("srgb_a", a), ("srgb_b", b)):
        if not np.all(np.isfinite(x)) or x.min() < 0.0 or x.max() > 1.0:
            raise ValueError(f"{name} must be finite display sRGB in [0, 1]; pass display(radiance), "
                             "not radiance or 0-255 values.")
    return delta_e2000_lab(rgb2lab(a, channel_axis=-1), rgb2lab(b, channel_axis=-1))


# --------------------------------------------------------------------------------------------------------
# Error maps as images
# --------------------------------------------------------------------------------------------------------

def robust_max(err, *, percentile: float = 99.0) -> float:
    """The ``percentile`` of the nonzero values of ``err`` (1.0 if there are none): a colour-map range
    that a few fireflies do not wash out."""
    e = np.asarray(err, dtype=np.float64)
    nz = e[e > 0]
    return float(np.percentile(nz, percentile)) if nz.size else 1.0


def error_map_image(err, *, vmax: float | None = None, cmap: str = "magma") -> np.ndarray:
    """Colour an HxW error map for viewing: ``cmap(clip(err / vmax, 0, 1))`` as HxWx3 uint8.

    Parameters
    ----------
    err : array_like
        HxW non-negative errors (e.g. :func:`relmse_map`, the FLIP map, a ΔE map).
    vmax : float, optional
        Error shown at the top of the colour map; default :func:`robust_max` (99th percentile of the
        nonzero errors). Record it beside the image, e.g. in the sidecar.
    cmap : str, optional
        A matplotlib colour map name, default ``"magma"`` (as FLIP's own maps).

    Returns
    -------
    ndarray
        HxWx3 uint8, ready for :func:`matedit.core.imageio.write_png_uint8`.

    Raises
    ------
    ValueError
        If ``err`` is not HxW or has NaN/Inf (no NaN may reach an output image, DESIGN.md §7).
    """
    e = _check_image(err, "err", rgb=False)
    if e.ndim != 2:
        raise ValueError(f"err must be an HxW map, got shape {e.shape}; average channels first.")
    e = e.astype(np.float64)
    vmax = robust_max(e) if vmax is None else float(vmax)
    if not (np.isfinite(vmax) and vmax > 0):
        raise ValueError(f"vmax must be a finite number > 0, got {vmax!r}.")
    colours = matplotlib.colormaps[cmap](np.clip(e / vmax, 0.0, 1.0))[..., :3]
    return np.rint(colours * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------------------------------------
# The standard set
# --------------------------------------------------------------------------------------------------------

def compare(test, ref, *, mask=None, exposure: float = 1.0) -> dict[str, float]:
    """The standard metrics every stage comparison reports.

    Parameters
    ----------
    test, ref : array_like
        HxWx3 linear radiance (at least 7x7, for SSIM).
    mask : ndarray of bool, optional
        HxW pixels to score; SSIM and FLIP are computed on the whole images and averaged over the mask.
    exposure : float, optional
        Display exposure for SSIM and FLIP, default 1.

    Returns
    -------
    dict
        ``{"relmse": float, "rmse": float, "ssim": float, "flip": float}``.
    """
    t, r = _check_pair(test, ref, rgb=True)
    return {
        "relmse": relmse(t, r, mask=mask),
        "rmse": rmse(t, r, mask=mask),
        "ssim": ssim(t, r, exposure=exposure, mask=mask),
        "flip": flip(t, r, exposure=exposure, mask=mask)[0],
    }


# --------------------------------------------------------------------------------------------------------
# Noise floors: what a metric shows of the reference's own noise
# --------------------------------------------------------------------------------------------------------

def halves_relmse(half_a, half_b, image, *, spp_a: int = 1, spp_b: int = 1, eps: float = RELMSE_EPS) -> float:
    """Estimated relMSE of ``image`` (the mean of two independent halves) against its expectation.

    Per pixel and channel, the halves are independent means of ``n_a`` and ``n_b`` samples of variance
    ``s^2`` and ``image = (n_a a + n_b b) / n``, ``n = n_a + n_b``. Then ``E[(a - b)^2] = s^2 (1/n_a +
    1/n_b) = s^2 n / (n_a n_b)`` and ``Var(image) = s^2 / n``, hence

        Var(image) = E[(a - b)^2] * n_a n_b / n^2           (= E[(a - b)^2] / 4 for equal halves),

    and the estimate is ``mean((a - b)^2 n_a n_b / n^2 / (image^2 + eps))``: the relMSE of DESIGN.md
    section 5 with the full image as the denominator's ``r`` (less noisy than either half).

    Parameters
    ----------
    half_a, half_b, image : array_like
        Arrays of the same shape.
    spp_a, spp_b : int
        Samples in each half (only their ratio matters; default equal).
    eps : float
        The relMSE regulariser.
    """
    if spp_a <= 0 or spp_b <= 0:
        raise ValueError(f"spp_a and spp_b must be > 0, got {spp_a}, {spp_b}.")
    n = spp_a + spp_b
    a, b, r = (np.asarray(x, dtype=np.float64) for x in (half_a, half_b, image))
    if not a.shape == b.shape == r.shape or a.size == 0:
        raise ValueError(f"halves and image must be non-empty and of one shape, got {a.shape}, {b.shape}, {r.shape}.")
    var = (a - b) ** 2 * (spp_a * spp_b / n ** 2)
    return float(np.mean(var / (r ** 2 + eps)))


def noise_floor(half_a, half_b, *, spp_a: int = 1, spp_b: int = 1, exposure: float = 1.0,
                mask=None) -> dict[str, float]:
    """The noise floor of every metric of :func:`compare` against a reference made of two independent halves.

    Any image judged against a noisy reference ``r = mu + e`` (``mu`` its expectation, ``e`` its noise) sees
    that noise: for a test ``t`` independent of ``e``, ``E[(t - r)^2] = (t - mu)^2 + Var(r)``. So

    * ``relmse``: ``Var(r) / (r^2 + eps)`` estimated from the halves (:func:`halves_relmse`: their squared
      difference times ``n_a n_b / n^2``, a quarter for equal halves, since the halves differ with 4x the
      variance of the full estimate against its expectation). It is scaled to the full sample count: the
      relMSE an exact image would score against this reference. Path tracing with the reference's own spp
      (independent samples) is expected at twice it; an approximation whose error is ``b`` (bias) scores
      about ``b + floor``.
    * ``rmse``: the same scaling on the squared error, ``sqrt(mean((a - b)^2) n_a n_b / n^2)``.
    * ``flip`` and ``ssim``: FLIP and SSIM of one half against the other. They are not linear in the noise's
      variance, so there is no sound scaling to the full count: each half holds half the samples, so the value
      is an *upper bound* (for SSIM a lower bound) of what two independent images with the reference's spp
      would score, i.e. of what path tracing at the reference's spp scores against it.

    Parameters
    ----------
    half_a, half_b : array_like
        HxWx3 linear radiance, the reference's two independent halves.
    spp_a, spp_b : int
        Samples in each half.
    exposure : float
        Display exposure of FLIP and SSIM.
    mask : ndarray of bool, optional
        HxW pixels to score.

    Returns
    -------
    dict
        ``{"relmse", "rmse", "flip", "ssim"}`` (the keys of :func:`compare`).
    """
    a, b = _check_pair(half_a, half_b, rgb=True)
    m = _check_mask(mask, a.shape)
    n = spp_a + spp_b
    image = (spp_a * a + spp_b * b) / n
    scale = spp_a * spp_b / n ** 2
    if m is None:
        rel = halves_relmse(a, b, image, spp_a=spp_a, spp_b=spp_b)
    else:
        m3 = np.repeat(m[..., None], 3, axis=2)
        rel = halves_relmse(a[m3], b[m3], image[m3], spp_a=spp_a, spp_b=spp_b)
    return {
        "relmse": rel,
        "rmse": float(np.sqrt(np.mean(_pixels((a - b) ** 2, m)) * scale)),
        "flip": flip(a, b, exposure=exposure, mask=mask)[0],
        "ssim": ssim(a, b, exposure=exposure, mask=mask),
    }


def at_floor(metric: str, value: float, floor: float | None, *, factor: float = FLOOR_FACTOR) -> bool:
    """Whether ``value`` of ``metric`` lies within ``factor`` of its noise floor (:func:`noise_floor`): the
    metric then says more about the reference's noise than about the image judged. SSIM, a similarity, is
    compared as ``1 - SSIM``. False where there is no floor (None or not finite) or the floor is 0."""
    if floor is None or not np.isfinite(floor) or value is None or not np.isfinite(value):
        return False
    if metric == "ssim":
        return bool(1.0 - value <= factor * max(1.0 - floor, 0.0)) and floor < 1.0
    return bool(floor > 0 and value <= factor * floor)
