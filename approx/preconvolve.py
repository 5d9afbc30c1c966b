"""Stage ``preconvolved``: lumitexels blurred by normalised Phong lobes into MIP levels (Scherzer et al. 2012).

Shading a point with a radiance cache needs two lobe integrals of the cache's incident radiance ``L``:
    diffuse:  kd/pi  int L(w) cos(theta) dw                      = kd P_1(n)
    glossy:   ks (alpha+2)/(2 pi) int L(w) max(0, w.r)^alpha cos(theta) dw
              ~= ks (alpha+2)/(alpha+1) cos(theta_r) P_alpha(r)

with ``r = R(wo)`` and the *pre-convolved radiance*

    P_a(d) = int_{H^2} L(w) (a+1)/(2 pi) max(0, w.d)^a dw

(the normalised Phong lobe: it integrates to 1 over the sphere). ``P_1(n)`` is exactly the cosine lobe (the
irradiance over pi). The glossy line pulls ``cos(theta)`` out of the integral at the lobe axis ``r``
(Scherzer et al. 2012, section 4.2; the split-sum idea of prefiltered environment maps, Heidrich & Seidel
1999); it is exact as ``alpha -> inf`` and errs where wide lobes meet the horizon
(``tests/test_preconvolve.py`` checks it against the exact numerical integral).

Levels
------
:func:`level_plan` picks the cosine lobe (``a = 1``, for diffuse), then ``a = 2, 4, 8, ...`` (times 2) while
``a`` stays below half the effective exponent of the convolution input (the raw ``N x N`` map box-filtered
to ``S x S``, ``S = N/2`` for ``N >= 32``), then one *sharp* level, and then the raw maps. A level of
exponent ``a`` has ``4 sqrt(a) / texels_per_sigma`` texels per side (the lobe width ``sigma ~ 1/sqrt(a)``
radians over a central texel's ``4/M``), a power of two between ``min_size`` and ``S``, plus one (odd sizes:
a texel on the axis, see :func:`level_plan`). Default at ``N = 32``: cosine 17x17, a = 2, 4, 8 9x9,
a = 16, 32 17x17, the sharp level 32x32, and the raw 32x32 map.

What a lookup approximates is the lobe integral over the lumitexel's *bilinear reconstruction*: its texels
are point samples (the radiance along each texel's ray), and the raw map read bilinearly is the limit of
that integral as ``alpha -> inf`` -- the reference for lobes narrower than a texel (alpha 10^4 is a
hundredth of a radian, a central texel an eighth). Levels convolved from the box-filtered ``S x S`` input
cannot be sharper than about two raw texels; a level of a sharper lobe on a grid of its own, read
bilinearly, adds that grid's tent to the lobe. The sharp level therefore lies on the raw map's own grid:
the reconstruction blurred by a separable Gaussian of ``blur`` texels in map coordinates, ``B X B^T`` per
map (:func:`sharp_matrices`), which the paraboloid's conformal map makes a round lobe of a width that
varies by a factor of 2 from the centre to the rim (:func:`sharp_exponent` takes it at
:data:`SHARP_RADIUS`). Lookups interpolate between neighbouring levels linearly in the lobe *variance*
``1/alpha`` (:meth:`Pyramid.level_weights`; :func:`effective_exponent` gives each level's variance as read):
between the sharp level and the raw map this is the first-order change of a blur (the Laplacian term),
and between the lower levels, a factor 2 apart, the mixture of two lobes stays close to the lobe between.

Every map is in its own cache's local frame, so the convolution is the *same* linear map for every cache.
Its weights are integrated exactly over each input texel, for radiance constant per texel:
    W[o, i] = int_{texel i, inside the disk} (a+1)/(2 pi) max(0, d_o . w)^a dw

(``d_o`` the mean direction of output texel ``o``; outside the disk, its nearest rim direction, so that
bilinear lookups near the rim never blend in zeros). The cosine level's rows are *normalised* to sum to 1:
it stores the mean radiance under the part of each cosine lobe that lies over the cache's hemisphere, and
diffuse shading ``kd P_1(n)`` then assumes the rest of the lobe as bright. On a flat surface (``n = n_c``)
nothing changes; a point whose normal is tilted by ``t`` from its cache's would otherwise lose the
``(1 - cos t)/2`` of its lobe that no texel covers, and the iterated radiance of a closed surface would
fall short of its closed form (``tests/test_lumitexel.py``, a closed diffuse sphere). Glossy levels stay
unnormalised: a lobe cut by the cache's horizon is cut by the point's own as well.

All convolved levels stack into one dense matrix that multiplies the maps of all caches at once
(``dr.matmul`` on tensors, Dr.Jit's tiled GEMM on the CPU and the GPU):
``levels (3C, sum M_l^2) = X (3C, S^2) @ W^T (S^2, sum M_l^2)`` -- one dense product, which runs at the
GEMM's arithmetic rate instead of the memory-bound rate of the same product as sparse taps through gathers
(``scripts/profile_prc.py`` times the ``BatchedGemm`` kernels of a warm edit). The lobes are smooth, so
``W`` is close to low rank: :class:`PyramidBuilder` (``rank``) can multiply by its truncated SVD factors
instead, ``(X V_r^T)(U_r S_r)^T`` -- at rank 96 for ``N = 32`` (``W`` is 1110 x 256) that is 46 % of the
multiply-adds, the radiance caches' default (:class:`approx.settings.PRCSettings` ``conv_rank``;
``tests/test_preconvolve.py`` checks the factorised levels against the exact ones).
The box filter ``N -> S`` (solid-angle-weighted means) is a sparse :class:`TexelOperator` (a loop over
``(N/S)^2`` taps).

:class:`Pyramid` holds the levels in two flat arrays (the raw ``N x N`` level in place);
:meth:`Pyramid.lookup` interpolates bilinearly within a level and linearly in ``log alpha`` between the two
levels whose exponents bracket ``alpha`` (the exponents are data, so a new ``alpha`` runs the same kernel).
The sharp level is stored column-major, the layout its second matrix product writes (:class:`Pyramid`).

Layout: *cache-major* maps: texel ``o`` of channel ``k`` of cache ``c`` at ``(3 c + k) M^2 + o`` -- the rows
of a ``(3C, M^2)`` matrix, so that one bilinear lookup touches a few cache lines and tracing, re-shading and
the convolution all stream through memory. A level ``l`` of the pyramid sits at
``offset_l + (3 c + k) stride_l + o`` (the convolved levels of one matrix product share its rows).

References
----------
.. [1] D. Scherzer, C. H. Nguyen, T. Ritschel and H.-P. Seidel, "Pre-convolved Radiance Caching",
   Computer Graphics Forum 31(4) (EGSR 2012), sections 4.1-4.3.
.. [2] W. Heidrich and H.-P. Seidel, "Realistic, hardware-accelerated shading and lighting", SIGGRAPH 1999
   (pre-filtered environment maps for Phong lobes).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .paraboloid import direction_to_map, map_to_direction, paraboloid_grid, texel_coords

__all__ = [
    "Level",
    "level_plan",
    "iteration_plan",
    "ITERATION_INTERPOLATION",
    "conv_size",
    "raw_exponent",
    "effective_exponent",
    "TexelOperator",
    "lobe_matrix",
    "downsample_operator",
    "upsample_operator",
    "apply_operator",
    "Pyramid",
    "PyramidBuilder",
]

#: Fraction of a row's mass that sparse operators may drop (then rescaled back).
_DROP_MASS = 1e-3


def raw_exponent(size: int) -> float:
    """Effective Phong exponent of a raw ``size x size`` map: ``2 pi / dw_0 - 1``.

    ``dw_0 = 4 (2/size)^2`` is the solid angle of a central texel; a normalised lobe of exponent ``a`` covers
    about ``2 pi / (a + 1)``. Lookups with ``alpha`` at or above this read the raw map.
    """
    return 2.0 * math.pi / (4.0 * (2.0 / size) ** 2) - 1.0


#: Map radius at which a sharp level's (position-dependent) width is taken for its exponent: the rms radius
#: of reflection directions within 60 degrees of the axis is 0.33; the paraboloid's scale varies by
#: ``(1 + r^2)^2`` in variance, 1.2 at this radius.
SHARP_RADIUS = 0.3


def sharp_exponent(blur: float, size: int) -> float:
    """Exponent of the lobe a sharp level's map-space Gaussian of ``blur`` texels of an ``size x size`` map
    amounts to: ``1 / a = (2 blur / size)^2 (2 / (1 + r^2))^2`` (a map distance ``du`` is ``2 du / (1 + r^2)``
    radians, the stereographic projection's scale) at ``r =`` :data:`SHARP_RADIUS`."""
    s = 2.0 * blur / size * 2.0 / (1.0 + SHARP_RADIUS ** 2)
    return 1.0 / (s * s)


def effective_exponent(level: "Level") -> float:
    """The exponent of a Phong lobe as wide as a level looks up (what lookups interpolate between).

    The reference a lookup converges to is the lobe integral over the lumitexel's *bilinear reconstruction*
    (the texels are point samples of the radiance, read bilinearly; as ``alpha -> inf`` the integral tends
    to the bilinear lookup of the raw map itself). Relative to it:

    - a convolved level of exponent ``a`` is read bilinearly from texels ``h = 4/size`` radians apart near
      the axis: the tent adds ``h^2/6`` to the lobe's variance ``1/a`` per axis, ``1/a_eff = 1/a + h^2/6``;
    - a sharp level (``blur > 0``) is the reconstruction blurred in map space: :func:`sharp_exponent`;
    - the raw map read as the limit (``limit``) is exact at ``alpha = inf``;
    - other raw levels (a box-filtered map read bilinearly) act as ``raw_exponent(size)`` (a lobe as wide as
      a texel).
    """
    if level.raw:
        return math.inf if level.limit else raw_exponent(level.size)
    if level.blur > 0.0:
        return sharp_exponent(level.blur, level.size)
    if level.normalised:                 # the cosine level: exact at alpha = 1 by its definition (diffuse)
        return level.exponent
    h = 4.0 / level.size
    return 1.0 / (1.0 / level.exponent + h * h / 6.0)


def conv_size(size: int) -> int:
    """Resolution ``S`` of the convolution input for ``size x size`` lumitexels: ``size/2`` from 32 on."""
    return size // 2 if size >= 32 else size


@dataclass(frozen=True)
class Level:
    """One MIP level: its exponent (the lobe's, or a raw map's effective one), size, whether raw, and the
    size of the box-filtered raw map it is convolved from (0 for raw levels).

    ``blur > 0``: a *sharp* level, the raw ``N x N`` map blurred by a separable Gaussian of ``blur`` raw texels
    in map coordinates (:func:`sharp_exponent`), stored column-major (:class:`Pyramid`). ``limit``: a raw
    level read as the ``alpha -> inf`` limit of the lobe integrals (effective exponent infinite, see
    :func:`effective_exponent`)."""
    exponent: float
    size: int
    raw: bool = False
    input_size: int = 0
    normalised: bool = False
    blur: float = 0.0
    limit: bool = False


def _pow2_ceil(x: float) -> int:
    return 1 << max(0, math.ceil(math.log2(max(x, 1.0))))


def level_plan(size: int, *, texels_per_sigma: float = 1.5, min_size: int = 8, cosine_size: int = 16,
               ratio: float = 2.0, input_size: int | None = None, sharp_blur: float = 0.8) -> tuple[Level, ...]:
    """The levels of a pyramid for ``size x size`` lumitexels, widest lobe first, raw maps last.

    Convolved levels have an *odd* number of texels per side (``2^k + 1``), so that one texel is centred on
    the map's axis. ``P_1`` peaks near the axis, and bilinear lookups underestimate a peak: with 8x8 texels
    the four nearest the axis lie 20 degrees off it, and the error shrinks as texels get finer. Hence the
    cosine level, which all diffuse shading reads, has ``cosine_size + 1 = 17`` texels per side; the glossy
    levels at least ``min_size + 1 = 9`` (``tests/test_preconvolve.py`` test04 checks the cosine level at
    and near the normal against the exact integral).

    Every convolved level is convolved from the raw map box-filtered to ``S`` (16 at ``N = 32``): a coarser
    input (8x8, half-radian texels) errs where radiance varies within a texel, and so does the cosine. The
    box filter limits these levels to lobes wider than about two raw texels, so they stop at
    ``a <= raw_exponent(S) / 2``. Above, up to the raw map read bilinearly (the ``alpha -> inf`` limit of
    the lobe integrals over the map's bilinear reconstruction), there is one *sharp* level: the raw
    ``N x N`` map blurred by a separable Gaussian of ``sharp_blur`` raw texels in map coordinates, on the
    raw map's own texel grid (a convolved level on another grid, read bilinearly, adds its tent to a lobe
    narrower than a texel: the raw grid keeps the reconstruction's kinks where they are). It costs two
    thin matrix products (:class:`PyramidBuilder`), against a dense ``N^2 x N^2`` one for a 2-D lobe.

    Successive exponents differ by ``ratio`` (2): interpolating between two blurs is not a blur of
    intermediate width, and the mixture of two lobes departs from the lobe between them the more the
    further apart they are, most on a small bright source (:meth:`Pyramid.level_weights` interpolates
    in the lobe variance; ``tests/test_preconvolve.py`` test08 sweeps alpha from 1 to 10^4).

    Parameters
    ----------
    size : int
        Raw lumitexel size ``N`` (a power of two, >= 4).
    texels_per_sigma : float
        Level resolution: a lobe of width ``sigma = 1/sqrt(a)`` spans this many texels (default 1.5).
    min_size : int
        Smallest glossy level size before the ``+ 1`` (default 8).
    cosine_size : int
        Cosine level size before the ``+ 1`` (default 16).
    ratio : float
        Ratio of successive exponents (default 2: one level per factor sqrt 2 in lobe width).
    input_size : int, optional
        Largest convolution input size ``S`` (default :func:`conv_size`).
    sharp_blur : float
        Width of the sharp level's Gaussian in raw texels (default 0.8); 0: no sharp level (the raw
        levels then act as lobes as wide as their texels, :func:`raw_exponent`). Only where ``S < N``.

    Returns
    -------
    tuple of Level
        ``Level(1, ...)`` (cosine), ``Level(ratio, ...)``, ..., the sharp level if any, then
        ``Level(a_raw(S), S, raw=True)`` and, if ``S < N``, ``Level(a_raw(N), N, raw=True)`` (``limit``
        with a sharp level).
    """
    s_in = input_size or conv_size(size)
    top = 0.5 * raw_exponent(s_in)
    levels, a = [], 1.0
    while a <= top or not levels:
        m = _pow2_ceil(4.0 * math.sqrt(a) / texels_per_sigma)
        lowest = cosine_size if not levels else min_size
        levels.append(Level(a, int(min(s_in, max(min(lowest, s_in), m))) + 1, input_size=s_in,
                            normalised=not levels))
        a *= ratio
    sharp = sharp_blur > 0.0 and s_in < size
    if sharp:
        levels.append(Level(sharp_exponent(sharp_blur, size), size, input_size=size, blur=float(sharp_blur)))
    levels.append(Level(raw_exponent(s_in), s_in, raw=True))
    if s_in < size:
        levels.append(Level(raw_exponent(size), size, raw=True, limit=sharp))
    return tuple(levels)


# ---------------------------------------------------------------------------------------------------
#  Operators (the same for every cache)
# ---------------------------------------------------------------------------------------------------


#: How the bounce iteration's pyramid blends its levels (its plan: :func:`iteration_plan`).
ITERATION_INTERPOLATION = "log"


def iteration_plan(size: int, input_size: int) -> tuple:
    """The bounce iteration's level plan (:meth:`approx.lumitexel.Lumitexels.solve`): levels a factor 4 apart
    from the coarse ``input_size`` and no sharp level. The iteration shades the hit records' indirect light,
    a smooth term read at the records' widened exponents; the gapless default of :func:`level_plan` would
    double its convolutions for nothing it can resolve. :mod:`approx.budget` counts the same plan."""
    return level_plan(size, input_size=input_size, ratio=4.0, sharp_blur=0.0)

@dataclass(frozen=True)
class TexelOperator:
    """A sparse linear map between square paraboloid maps, ``out[o] = sum_k weight[k] in[col[k]]``.

    Rows ``o`` of ``out_size^2`` outputs; columns index ``in_size^2`` inputs. CSR arrays (NumPy): row ``o``
    has taps ``row_start[o] .. row_start[o + 1] - 1``.
    """
    in_size: int
    out_size: int
    row_start: np.ndarray
    col: np.ndarray
    weight: np.ndarray

    @property
    def taps(self) -> int:
        return int(self.col.size)

    def dense(self) -> np.ndarray:
        """The operator as a dense ``out^2 x in^2`` matrix."""
        m = np.zeros((self.out_size ** 2, self.in_size ** 2))
        rows = np.repeat(np.arange(self.out_size ** 2), np.diff(self.row_start))
        np.add.at(m, (rows, self.col), self.weight)
        return m


def _csr(dense: np.ndarray, in_size: int, out_size: int) -> TexelOperator:
    rows, cols = np.nonzero(dense)
    starts = np.zeros(out_size ** 2 + 1, dtype=np.int64)
    np.add.at(starts, rows + 1, 1)
    return TexelOperator(in_size, out_size, np.cumsum(starts), cols.astype(np.int64), dense[rows, cols])


def _texel_subsamples(size: int, sub: int):
    """Directions and solid angles of ``sub x sub`` points in every texel: (N^2, sub^2, 3), (N^2, sub^2)."""
    n = size
    edges = -1.0 + 2.0 * np.arange(n) / n
    off = (np.arange(sub) + 0.5) / sub * (2.0 / n)
    ax = edges[:, None] + off[None, :]                      # (n, sub)
    u = np.broadcast_to(ax[None, :, None, :], (n, n, sub, sub))
    v = np.broadcast_to(ax[:, None, :, None], (n, n, sub, sub))
    r2 = u * u + v * v
    w = np.where(r2 <= 1.0, 4.0 / (1.0 + r2) ** 2, 0.0) * (2.0 / n / sub) ** 2
    d = map_to_direction(u, v)
    return d.reshape(n * n, sub * sub, 3), w.reshape(n * n, sub * sub)


@functools.lru_cache(maxsize=64)
def lobe_matrix(in_size: int, out_size: int, exponent: float, sub: int = 0) -> np.ndarray:
    """Dense ``(out^2, in^2)`` matrix of ``P_a`` at the output texels' directions (module docstring).

    Row ``o`` integrates the normalised lobe around output direction ``d_o`` over every input texel
    (``sub x sub`` points per texel; default enough for a tenth of the lobe width, 4 to 16).
    """
    out_dir = paraboloid_grid(out_size).direction          # inside: mean dir; outside: nearest rim
    sigma = 1.0 / math.sqrt(exponent)
    if sub <= 0:
        sub = int(min(16, max(4, math.ceil(10.0 * (4.0 / in_size) / (4.0 * sigma)))))
    dirs, w = _texel_subsamples(in_size, sub)              # (in^2, S, 3), (in^2, S)
    norm = (exponent + 1.0) / (2.0 * math.pi)
    dense = np.zeros((out_size ** 2, in_size ** 2))
    chunk = max(1, 2 ** 22 // (in_size * in_size * sub * sub))
    for start in range(0, out_size ** 2, chunk):          # NumPy set-up, in chunks of output rows
        c = np.einsum("od,isd->ois", out_dir[start:start + chunk], dirs)
        lobe = np.where(c > 0.0, np.exp(exponent * np.log(np.maximum(c, 1e-300))), 0.0)
        dense[start:start + chunk] = norm * np.einsum("ois,is->oi", lobe, w)
    return dense


@functools.lru_cache(maxsize=64)
def downsample_operator(in_size: int, out_size: int) -> TexelOperator:
    """Solid-angle-weighted box filter ``in_size -> out_size`` (outside texels: the nearest inside one)."""
    fine, coarse = paraboloid_grid(in_size), paraboloid_grid(out_size)
    f = in_size // out_size
    if f * out_size != in_size:
        raise ValueError(f"{in_size} is not a multiple of {out_size}")
    dense = np.zeros((out_size ** 2, in_size ** 2))
    j, i = np.divmod(np.arange(in_size ** 2), in_size)
    dense[(j // f) * out_size + (i // f), np.arange(in_size ** 2)] = fine.solid_angle
    sums = dense.sum(axis=1, keepdims=True)
    dense = np.where(sums > 0, dense / np.maximum(sums, 1e-30), 0.0)
    outside = ~coarse.inside
    dense[outside] = dense[coarse.traced[coarse.fill_index[outside]]]
    return _csr(dense, in_size, out_size)


@functools.lru_cache(maxsize=64)
def upsample_operator(in_size: int, out_size: int) -> TexelOperator:
    """Bilinear resampling by direction: ``out[o] = L_in(d_o)`` (4 taps per output texel)."""
    out_grid = paraboloid_grid(out_size)
    u, v = direction_to_map(out_grid.direction)
    x = np.clip((u + 1.0) * 0.5 * in_size - 0.5, 0.0, in_size - 1.0)
    y = np.clip((v + 1.0) * 0.5 * in_size - 0.5, 0.0, in_size - 1.0)
    x0 = np.minimum(np.floor(x), in_size - 2).astype(np.int64)
    y0 = np.minimum(np.floor(y), in_size - 2).astype(np.int64)
    fx, fy = x - x0, y - y0
    dense = np.zeros((out_size ** 2, in_size ** 2))
    rows = np.arange(out_size ** 2)
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(dense, (rows, (y0 + dy) * in_size + x0 + dx), w)
    return _csr(dense, in_size, out_size)


@functools.lru_cache(maxsize=16)
def sharp_matrices(size: int, input_size: int, blur: float) -> tuple[np.ndarray, np.ndarray]:
    """The 1-D factors of a sharp level (:func:`level_plan`): ``B`` (``size x size``), a Gaussian of ``blur``
    texels along one map axis, rows normalised to 1 and cut at the map's edges (outside texels hold their
    nearest inside texel's value, so the map is defined on the whole square), and ``B U`` (``size x
    input_size``): the same after linear interpolation from ``input_size`` texels at the texel centres
    (the part of the radiance known at the convolution input). The level is ``B X B^T`` per map."""
    i = np.arange(size, dtype=np.float64)
    b = np.exp(-0.5 * ((i[:, None] - i[None, :]) / blur) ** 2)
    b /= b.sum(axis=1, keepdims=True)
    x = np.clip((i + 0.5) * input_size / size - 0.5, 0.0, input_size - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(input_size - 2, 0))
    f = x - x0
    up = np.zeros((size, input_size))
    np.add.at(up, (np.arange(size), x0), 1.0 - f)
    np.add.at(up, (np.arange(size), np.minimum(x0 + 1, input_size - 1)), f)
    return b, b @ up


class _JitOperator:
    """A :class:`TexelOperator` uploaded once as Dr.Jit arrays."""

    def __init__(self, op: TexelOperator):
        self.op = op
        counts = np.diff(op.row_start)
        # Operators with the same number of taps per row (box filters, bilinear resampling) run as straight
        # line code: tap j of row o at o K + j.
        self.uniform = int(counts[0]) if counts.size and np.all(counts == counts[0]) else 0
        self.row_start = mi.UInt32(op.row_start.astype(np.uint32))
        self.col = mi.UInt32(op.col.astype(np.uint32))
        self.weight = mi.Float(op.weight.astype(np.float32))
        dr.make_opaque(self.row_start, self.col, self.weight)

    def apply(self, src, rows: int):
        """``out[r M_out^2 + o] = sum_k w[k] src[r M_in^2 + col[k]]`` for ``rows`` maps (cache-major)."""
        m_in, m_out = self.op.in_size ** 2, self.op.out_size ** 2
        lanes = m_out * rows
        idx = dr.arange(mi.UInt32, lanes)
        r = idx // m_out
        o = idx - r * m_out
        base = r * m_in
        if not self.uniform:
            return self._apply_loop(src, o, base, lanes)
        K = self.uniform
        acc = dr.zeros(mi.Float, lanes)                      # out[o]: running weighted sum
        for j in range(K):                                   # the taps of a row (4), unrolled
            col = dr.gather(mi.UInt32, self.col, o * K + j)
            w = dr.gather(mi.Float, self.weight, o * K + j)
            acc = dr.fma(w, dr.gather(mi.Float, src, base + col), acc)
        return acc

    @dr.syntax
    def _apply_loop(self, src, o, base, lanes):
        acc = dr.zeros(mi.Float, lanes)                      # out[o]: running weighted sum
        k = dr.gather(mi.UInt32, self.row_start, o)
        end = dr.gather(mi.UInt32, self.row_start, o + 1)
        while dr.hint(k < end, label="texel operator"):
            col = dr.gather(mi.UInt32, self.col, k)
            w = dr.gather(mi.Float, self.weight, k)
            acc = dr.fma(w, dr.gather(mi.Float, src, base + col), acc)
            k += 1
        return acc


@functools.lru_cache(maxsize=64)
def _jit_operator(kind: str, in_size: int, out_size: int) -> _JitOperator:
    make = {"down": downsample_operator, "up": upsample_operator}[kind]
    return _JitOperator(make(in_size, out_size))


def apply_operator(kind: str, src, in_size: int, out_size: int, n_caches: int):
    """Apply :func:`downsample_operator` (``"down"``) or :func:`upsample_operator` (``"up"``) to the RGB
    maps of ``n_caches`` caches (cache-major Float, ``3 C in_size^2`` lanes)."""
    if in_size == out_size:
        return src
    return _jit_operator(kind, in_size, out_size).apply(src, 3 * n_caches)


# ---------------------------------------------------------------------------------------------------
#  The pyramid
# ---------------------------------------------------------------------------------------------------

def _bilinear_taps(arrays, which, size, offset, stride, cache, u, v, active, step_x=None, step_y=None):
    """Bilinear RGB lookup in maps held in one of ``arrays`` (``which`` per lane): texel ``(x, y)`` of
    channel ``k`` of ``cache`` at ``offset + (3 cache + k) stride + y step_y + x step_x`` (default
    ``step_x = 1``, ``step_y = size``: cache-major rows)."""
    sizef = mi.Float(size)
    x, y = texel_coords(u, v, sizef)
    x = dr.clip(x, 0.0, sizef - 1.0)
    y = dr.clip(y, 0.0, sizef - 1.0)
    x0 = dr.minimum(mi.UInt32(x), size - 2)                 # x >= 0: truncation is floor
    y0 = dr.minimum(mi.UInt32(y), size - 2)
    fx, fy = x - mi.Float(x0), y - mi.Float(y0)
    sx = 1 if step_x is None else step_x
    sy = size if step_y is None else step_y
    base = offset + 3 * cache * stride + y0 * sy + x0 * sx
    masks = [active] if len(arrays) == 1 else [active & (which == i) for i in range(len(arrays))]
    out = []
    for k in range(3):                                       # channels
        b = base + k * stride
        taps = []
        for off in (0, sx, sy, sx + sy):
            t = None
            for data, m in zip(arrays, masks):               # masked: each lane reads its own array
                g = dr.gather(mi.Float, data, b + off, m)
                t = g if t is None else t + g
            taps.append(t)
        out.append(dr.lerp(dr.lerp(taps[0], taps[1], fx), dr.lerp(taps[2], taps[3], fx), fy))
    return mi.Color3f(*out)


def _upsample_numpy(maps: np.ndarray, in_size: int, out_size: int, n_caches: int) -> np.ndarray:
    """:func:`upsample_operator` on NumPy cache-major maps, ``(C, 3, out^2)`` (for inspection only)."""
    if in_size == out_size:
        return maps.reshape(n_caches, 3, out_size ** 2).astype(np.float64)
    dense = upsample_operator(in_size, out_size).dense()
    return np.einsum("oi,cki->cko", dense, maps.reshape(n_caches, 3, in_size ** 2).astype(np.float64))


@dataclass
class Pyramid:
    """All levels of all caches, in a few flat Float arrays (module docstring: layout).

    The convolved levels and the sharp level (or, in a plan without one, the raw ``S x S`` level) share one
    buffer (``arrays[0]``). The raw ``N x N``
    level, the largest by far, is read where it already lies: the lumitexels' direct term (``arrays[1]``),
    with the iterated term added at lookup time from its own coarser maps (``addend``: bilinear at the same
    ``(u, v)``, the same as upsampling it bilinearly first up to the second bilinear pass). Building it
    used to cost a 16-tap upsampling and a copy of ``3 C N^2`` floats per re-render (more than the
    convolutions' matrix product); now only lookups that may reach that level pay, with a masked gather.

    Attributes
    ----------
    levels : tuple of Level
        The levels present, widest lobe first.
    n_caches : int
    arrays : tuple of mi.Float
        The storage.
    array_of, offsets, strides : list of int
        Level ``l``'s texel ``o`` of channel ``k`` of cache ``c`` is
        ``arrays[array_of[l]][offsets[l] + (3c + k) strides[l] + o]``.
    addend : tuple (mi.Float, int), optional
        Maps of size ``M`` (cache-major, ``3 C M^2``) added to the lookups of the levels ``addend_levels``.
    addend_levels : tuple of int, optional
        Default: the last level. A sharp level built from the raw maps alone is one as well: the part
        known at ``M`` (the iterated term, smooth) is added unblurred instead of through two more products.
    interpolation : str
        ``variance`` (default) or ``log``: see :meth:`level_weights`.
    steps : list of (int, int), optional
        Per level, the distance of the next texel along ``x`` and along ``y`` (default ``(1, size)``:
        cache-major rows). A sharp level is stored column-major, ``offset + (x 3C + 3c + k) size + y``
        (the layout its second matrix product writes): steps ``(3 C size, 1)``, stride ``size``.
    """
    levels: tuple
    n_caches: int
    arrays: tuple
    array_of: list
    offsets: list
    strides: list
    addend: tuple | None = None
    interpolation: str = "variance"
    steps: list | None = None
    addend_levels: tuple | None = None

    def __post_init__(self):
        if self.steps is None:
            self.steps = [(1, l.size) for l in self.levels]
        if self.addend_levels is None:
            self.addend_levels = (len(self.levels) - 1,) if self.addend is not None else ()
        exps = np.asarray([effective_exponent(l) for l in self.levels], dtype=np.float64)
        keys = np.log(np.minimum(exps, 1e30)) if self.interpolation == "log" else -1.0 / exps
        self._key = mi.Float(keys.astype(np.float32))
        self._size = mi.UInt32(np.asarray([l.size for l in self.levels], dtype=np.uint32))
        self._offset = mi.UInt32(np.asarray(self.offsets, dtype=np.uint32))
        self._stride = mi.UInt32(np.asarray(self.strides, dtype=np.uint32))
        self._array = mi.UInt32(np.asarray(self.array_of, dtype=np.uint32))
        self._step_x = mi.UInt32(np.asarray([st[0] for st in self.steps], dtype=np.uint32))
        self._step_y = mi.UInt32(np.asarray([st[1] for st in self.steps], dtype=np.uint32))
        dr.make_opaque(self._key, self._size, self._offset, self._stride, self._array, self._step_x, self._step_y)

    def without_raw(self) -> "Pyramid":
        """This pyramid without its raw ``N x N`` level (what ``include_raw=False`` builds), sharing storage:
        keeping it alive keeps only the small buffer (convolved and sharp levels, or the raw ``S x S`` one), not the
        full-size maps. A pyramid without that level is returned as it is."""
        if len(self.arrays) < 2:
            return self
        n = len(self.levels) - 1
        keep = tuple(l for l in self.addend_levels if l < n)
        return Pyramid(levels=tuple(self.levels[:n]), n_caches=self.n_caches, arrays=self.arrays[:1],
                       array_of=list(self.array_of[:n]), offsets=list(self.offsets[:n]),
                       strides=list(self.strides[:n]), addend=self.addend if keep else None,
                       interpolation=self.interpolation, steps=list(self.steps[:n]), addend_levels=keep)

    def level_numpy(self, level: int) -> np.ndarray:
        """One level as NumPy ``(C, size^2, 3)``."""
        m, c = self.levels[level].size, self.n_caches
        stride, off = self.strides[level], self.offsets[level]
        data = np.asarray(self.arrays[self.array_of[level]])
        if self.steps[level] != (1, m):                      # column-major (a sharp level)
            a = data[off:off + 3 * c * m * m].reshape(m, 3 * c, m).transpose(1, 2, 0).reshape(c, 3, m * m)
            a = a.astype(np.float64)
        else:
            a = data[off:off + 3 * c * stride].reshape(c, 3, stride)[:, :, :m * m].astype(np.float64)
        if self.addend is not None and level in self.addend_levels:
            add, size = self.addend
            a = a + _upsample_numpy(np.asarray(add), size, m, c)
        return np.ascontiguousarray(a.transpose(0, 2, 1)).astype(np.float32)

    def _bilinear(self, level, cache, u, v, active, *, may_be_top: bool = True):
        """Bilinear lookup of ``level`` (a Python int, or a UInt32 per lane).

        Only lanes that may read the last level pay for its separate storage (masked gathers from both
        arrays), and only lanes of ``addend_levels`` for the addend; ``may_be_top=False`` promises that
        ``level`` is not the last.
        """
        top_level = len(self.levels) - 1
        split = len(self.arrays) > 1
        if isinstance(level, int):
            lv = self.levels[level]
            which = self.array_of[level]
            sx, sy = self.steps[level]
            out = _bilinear_taps((self.arrays[which],), None, mi.UInt32(lv.size), mi.UInt32(self.offsets[level]),
                                 mi.UInt32(self.strides[level]), cache, u, v, active,
                                 None if sx == 1 else mi.UInt32(sx), None if sy == lv.size else mi.UInt32(sy))
            is_add = active if level in self.addend_levels else None
        else:
            size = dr.gather(mi.UInt32, self._size, level, active)
            offset = dr.gather(mi.UInt32, self._offset, level, active)
            stride = dr.gather(mi.UInt32, self._stride, level, active)
            sx = sy = None
            if any(st != (1, l.size) for st, l in zip(self.steps, self.levels)):
                sx = dr.gather(mi.UInt32, self._step_x, level, active)
                sy = dr.gather(mi.UInt32, self._step_y, level, active)
            if split and may_be_top:
                which = dr.gather(mi.UInt32, self._array, level, active)
                out = _bilinear_taps(self.arrays, which, size, offset, stride, cache, u, v, active, sx, sy)
            else:
                out = _bilinear_taps(self.arrays[:1], None, size, offset, stride, cache, u, v, active, sx, sy)
            is_add = None
            for a in self.addend_levels:
                if a != top_level or may_be_top:
                    is_add = (level == a) if is_add is None else is_add | (level == a)
            if is_add is not None:
                is_add = active & is_add
        if self.addend is not None and is_add is not None:
            add, m = self.addend
            out += _bilinear_taps((add,), None, mi.UInt32(m), mi.UInt32(0), mi.UInt32(m * m), cache, u, v, is_add)
        return out

    def lookup_level(self, level, cache, u, v, active=True):
        """Bilinear lookup of one level (``level`` a Python int or a UInt32 per lane)."""
        cache = mi.UInt32(cache)
        if not isinstance(level, int):
            level = mi.UInt32(level) + dr.zeros(mi.UInt32, dr.width(cache))
        return self._bilinear(level, cache, u, v, mi.Bool(active))

    def level_weights(self, alpha):
        """The two levels around each ``alpha`` and the weight of the upper one: ``(lo, hi, t)``.

        Between the two levels whose (effective, :func:`effective_exponent`) exponents bracket ``alpha``,
        linear in the lobe variance ``1/alpha`` (default, ``interpolation="variance"``: the first-order
        change of a blur, and the raw map read as the limit has variance 0) or in ``log alpha``
        (``interpolation="log"``, the bounce iteration's coarser plan). ``tests/test_preconvolve.py``
        test03 and test08 check the lookups from alpha 1 to 10,000 against lobe integrals. Below the
        cosine level's exponent: the cosine level; above the sharpest level's: that level.
        """
        n = len(self.levels)
        width = dr.width(alpha)
        a = dr.maximum(alpha, 1e-6)
        key = dr.log(a) if self.interpolation == "log" else -dr.rcp(a)
        lo = dr.zeros(mi.UInt32, width)
        for l in range(1, n - 1):                            # a loop over levels, not lanes
            le = dr.gather(mi.Float, self._key, mi.UInt32(l) + dr.zeros(mi.UInt32, width))
            lo = dr.select(key >= le, l, lo)
        hi = dr.minimum(lo + 1, n - 1)
        e_lo = dr.gather(mi.Float, self._key, lo)
        e_hi = dr.gather(mi.Float, self._key, hi)
        t = dr.clip((key - e_lo) / dr.maximum(e_hi - e_lo, 1e-6), 0.0, 1.0)
        return lo, hi, t

    def lookup_between(self, lo, hi, t, cache, u, v, active=True, *, may_be_top: bool = True):
        """``(1 - t) level_lo + t level_hi`` at ``(u, v)`` (see :meth:`level_weights`); ``may_be_top=False``
        promises that no active lane with ``t > 0`` has ``hi`` the last level (its separate storage is then
        not read at all)."""
        active = mi.Bool(active)
        a = self._bilinear(lo, cache, u, v, active & (t < 1.0), may_be_top=False)   # lo < the last level
        b = self._bilinear(hi, cache, u, v, active & (t > 0.0), may_be_top=may_be_top)
        return dr.select(t <= 0.0, a, dr.select(t >= 1.0, b, dr.lerp(a, b, t)))

    def lookup(self, cache, u, v, alpha, active=True):
        """Pre-convolved radiance ``P_alpha`` at map coordinates ``(u, v)`` of each lane's cache.

        Bilinear within each level, interpolated between levels by :meth:`level_weights`.
        """
        cache = mi.UInt32(cache)
        alpha = alpha + dr.zeros(mi.Float, dr.width(cache))
        lo, hi, t = self.level_weights(alpha)
        return self.lookup_between(lo, hi, t, cache, u, v, active)


def _level_matrix(src: int, level: Level) -> np.ndarray:
    m = lobe_matrix(src, level.size, float(level.exponent))
    if level.normalised:
        m = m / np.maximum(m.sum(axis=1, keepdims=True), 1e-30)
    return m


class PyramidBuilder:
    """Pre-convolves raw lumitexels into a :class:`Pyramid` (matrices built once).

    Parameters
    ----------
    size : int
        Raw lumitexel size ``N``.
    levels : tuple of Level, optional
        Default :func:`level_plan` ``(size)``.
    rank : int, optional
        Truncate the stacked convolution matrix of each input size to this rank (SVD), where that saves
        at least 20 % of the multiply-adds; default None (exact). The lobes are smooth, so the matrix's
        singular values decay fast: at rank 96 for ``N = 32`` (the 1110 x 256 matrix of the 17x17 cosine,
        9x9 a = 2, 4, 8 and 17x17 a = 16, 32 levels) the product costs ``96 (1110 + 256)``, 46 % of
        ``1110 x 256`` multiply-adds per map (``tests/test_preconvolve.py`` checks the levels against the
        exact ones). Sharp levels are two exact thin products each (:attr:`flops_per_cache`).
    interpolation : str
        The pyramids' interpolation between levels (:meth:`Pyramid.level_weights`; default ``variance``).
    """

    def __init__(self, size: int, levels: tuple | None = None, *, rank: int | None = None,
                 interpolation: str = "variance"):
        self.size = int(size)
        self.rank = rank
        self.interpolation = interpolation
        self.levels = tuple(levels) if levels is not None else level_plan(self.size)
        raws = [l for l in self.levels if l.raw]
        if not raws or raws[-1].size != self.size or not self.levels[-1].raw:
            raise ValueError("the last level must be the raw map")
        self.input_size = raws[0].size
        self.conv_levels = [l for l in self.levels if not l.raw and l.blur <= 0.0]
        # Sharp levels: B X B^T per map, two thin products (and two more for the part known at S).
        self.sharp_levels = [l for l in self.levels if not l.raw and l.blur > 0.0]
        self.sharp = {}
        for l in self.sharp_levels:
            if l.size != self.size:
                raise ValueError(f"a sharp level must have the raw map's size {self.size}, not {l.size}")
            b, bu = sharp_matrices(self.size, self.input_size, l.blur)
            self.sharp[l] = tuple(mi.TensorXf(mi.Float(m.astype(np.float32).reshape(-1)), shape=m.shape)
                                  for m in (b, bu))
        # One dense matrix per input size: the levels convolved from it, stacked.
        self.groups = {}
        for l in self.conv_levels:
            src = l.input_size or self.input_size
            if self.input_size % src:
                raise ValueError(f"level input size {src} must divide {self.input_size}")
            self.groups.setdefault(src, []).append(l)
        self.matrices = {}
        self.factors = {}
        self.group_rows = {}
        for src, group in self.groups.items():
            dense = np.concatenate([_level_matrix(src, l) for l in group], axis=0)
            self.group_rows[src] = int(dense.shape[0])
            rows, cols = dense.shape
            if rank is not None and rank * (rows + cols) < 0.8 * rows * cols:
                # Low-rank factorisation W ~ (U S) Vt: two thin products instead of one wide one.
                u, sv, vt = np.linalg.svd(dense, full_matrices=False)
                left, right = u[:, :rank] * sv[:rank], vt[:rank]
                self.factors[src] = tuple(mi.TensorXf(mi.Float(m.astype(np.float32).reshape(-1)), shape=m.shape)
                                          for m in (right, left))
            else:
                self.matrices[src] = mi.TensorXf(mi.Float(dense.astype(np.float32).reshape(-1)), shape=dense.shape)

    @property
    def flops_per_cache(self) -> int:
        """Multiply-adds per cache and channel of the convolutions (the cost model): the lobe matrices'
        products, and per sharp level ``2 N^3`` (``B X B^T``; a pyramid built without the raw ``N x N``
        level blurs the part known at ``S`` as well, ``N S^2 + N^2 S`` more)."""
        n = self.size
        return (sum(int(m.shape[0]) * int(m.shape[1]) for m in self.matrices.values())
                + sum(int(a.shape[0]) * int(a.shape[1]) + int(b.shape[0]) * int(b.shape[1])
                      for a, b in self.factors.values())
                + len(self.sharp_levels) * 2 * n ** 3)

    @property
    def floats_per_cache(self) -> int:
        """Floats per cache a built pyramid adds to the raw maps (3 channels of every convolved, sharp and
        raw ``S x S`` level; the raw ``N x N`` level is the lumitexels' own storage)."""
        raw_s = 0 if self.sharp_levels else self.input_size ** 2
        return 3 * (sum(self.group_rows.values()) + sum(l.size ** 2 for l in self.sharp_levels) + raw_s)

    def convolution_input(self, raw, n_caches: int):
        """The raw maps box-filtered to the convolution input size ``S`` (cache-major Float)."""
        return apply_operator("down", raw, self.size, self.input_size, n_caches)

    def build(self, raw, n_caches: int, *, add_input=None, raw_addend=None, include_raw: bool = True,
              raw_input=None) -> Pyramid:
        """All levels of raw maps (cache-major Float, ``3 C size^2`` lanes, outside texels filled).

        Parameters
        ----------
        raw : mi.Float or None
            Raw maps (None: the convolution input is ``add_input`` alone; then ``include_raw``
            must be False unless ``S = N``).
        add_input : mi.Float, optional
            Added to the convolution input (cache-major, ``3C S^2``): a part of the radiance known at ``S``.
        raw_addend : tuple (mi.Float, int), optional
            Maps of size ``M`` added to the raw ``N x N`` level and the sharp levels at lookup time
            (:class:`Pyramid`, ``addend``); that part of the radiance must be in ``add_input`` as well (the
            convolved levels read it there; the sharp levels then blur the raw maps alone).
        include_raw : bool
            Whether the raw ``N x N`` level is part of the pyramid (default True; iterations leave it out
            when ``S < N``: their lookups then stop at the ``S x S`` raw level).
        raw_input : mi.Float, optional
            :meth:`convolution_input` of ``raw``, if already computed.

        Returns
        -------
        Pyramid
            Evaluated. The raw ``N x N`` level is ``raw`` itself (not copied).
        """
        if raw is not None:
            x = raw_input if raw_input is not None else self.convolution_input(raw, n_caches)
        else:
            x = None
        if add_input is not None:
            x = add_input if x is None else x + add_input
        dr.eval(x)
        rows = 3 * n_caches
        inputs = {self.input_size: x}
        for src in sorted(self.groups, reverse=True):
            if src not in inputs:
                inputs[src] = apply_operator("down", x, self.input_size, src, n_caches)
        parts, offsets, strides, total = [], {}, {}, 0
        for src, group in self.groups.items():
            # (3C, S^2) @ (S^2, R): every level of the group for every cache and channel.
            xin = mi.TensorXf(inputs[src], shape=(rows, src * src))
            if src in self.factors:
                right, left = self.factors[src]
                z = dr.matmul(xin, right, Bt=True)                # (3C, rank)
                y = dr.matmul(z, left, Bt=True)                   # (3C, R)
            else:
                y = dr.matmul(xin, self.matrices[src], Bt=True)
            base = 0
            for l in group:
                offsets[l], strides[l] = total + base, self.group_rows[src]
                base += l.size ** 2
            # Radiance is >= 0; a truncated factorisation can dip below by a hair (the max is fused into
            # the copy below).
            parts.append(dr.maximum(y.array, 0.0) if src in self.factors else y.array)
            total += rows * self.group_rows[src]
        levels = list(self.conv_levels)
        steps = {l: (1, l.size) for l in self.levels}
        if self.sharp_levels:
            if raw is None:
                raise ValueError("a sharp level is blurred from the raw maps: pass raw")
            n, s_in = self.size, self.input_size
            for l in self.sharp_levels:
                b, bu = self.sharp[l]
                # B X^T per map as one product over all rows: (N, 3C N), i.e. rows (x', 3c + k) of y's...
                y = dr.matmul(b, mi.TensorXf(raw, shape=(rows * n, n)), Bt=True)
                # ... which times B^T gives the level column-major: (x' 3C + 3c + k) N + y'.
                z = dr.matmul(mi.TensorXf(y.array, shape=(n * rows, n)), b, Bt=True).array
                if add_input is not None and not (include_raw and raw_addend is not None and s_in < n):
                    yi = dr.matmul(bu, mi.TensorXf(add_input, shape=(rows * s_in, s_in)), Bt=True)
                    z = z + dr.matmul(mi.TensorXf(yi.array, shape=(n * rows, s_in)), bu, Bt=True).array
                levels.append(l)
                offsets[l], strides[l], steps[l] = total, n, (rows * n, 1)
                parts.append(z)
                total += rows * n * n
        else:
            # Without a sharp level, lookups above the convolved levels read the convolution input.
            raw_s = next(l for l in self.levels if l.raw)
            levels.append(raw_s)
            offsets[raw_s], strides[raw_s] = total, raw_s.size ** 2
            parts.append(x)
        arrays = [dr.concat(parts) if len(parts) > 1 else parts[0]]   # the small levels: one buffer
        array_of = {l: 0 for l in levels}
        addend, addend_levels = None, None
        if self.input_size < self.size and include_raw:
            top = self.levels[-1]                                  # the raw N x N maps: not copied
            levels.append(top)
            array_of[top], offsets[top], strides[top] = 1, 0, self.size ** 2
            arrays.append(raw)
            if raw_addend is not None:
                addend = (raw_addend[0], int(raw_addend[1]))
                # The sharp levels were blurred from the raw maps alone: the addend completes them too.
                addend_levels = tuple(i for i, l in enumerate(levels) if l.blur > 0.0) + (len(levels) - 1,)
        dr.eval(*arrays)
        return Pyramid(levels=tuple(levels), n_caches=n_caches, arrays=tuple(arrays),
                       array_of=[array_of[l] for l in levels], offsets=[offsets[l] for l in levels],
                       strides=[strides[l] for l in levels], addend=addend, interpolation=self.interpolation,
                       steps=[steps[l] for l in levels], addend_levels=addend_levels)
