"""Paraboloid maps of a hemisphere: the layout of every lumitexel (Heidrich & Seidel 1998).

A lumitexel stores incident radiance over the hemisphere of its cache's normal. In the cache's local frame
(``z`` = normal, :class:`mi.Frame3f` of the normal) a direction ``d`` maps to the unit disk by

    (u, v) = (d.x, d.y) / (1 + d.z),        d = (2u, 2v, 1 - u^2 - v^2) / (1 + u^2 + v^2),

the projection of the paraboloid ``z = 1/2 - (x^2 + y^2)/2`` [1]; it is also the stereographic projection
from the south pole, so it is *conformal*: a small round lobe stays round in the map, with a scale that
varies by a factor of 2 from the centre to the rim. Its Jacobian (solid angle per map area) is

    d omega = 4 / (1 + u^2 + v^2)^2  du dv,

so that the whole disk covers ``int_0^1 4 rho / (1 + rho^2)^2 drho * 2 pi = 2 pi`` and the cosine-weighted
disk ``pi`` (``tests/test_paraboloid.py`` checks both sums on the texel grid).

Texels
------
A map of ``N x N`` texels covers ``[-1, 1]^2``; texel ``(i, j)`` (column ``i`` along ``u``, row ``j`` along
``v``, flat index ``j N + i``) spans ``u in [-1 + 2i/N, -1 + 2(i+1)/N]``. Texels wholly outside the disk carry no
weight; texels across the rim carry the solid angle of their part inside the disk. :class:`ParaboloidGrid`
integrates each texel's solid angle, cosine-weighted solid angle and mean direction once (numerically,
``supersample^2`` points per texel), so that sums over texels are exact for radiance that is constant per
texel. Lookups are bilinear in texel coordinates ``x = (u + 1)/2 N - 1/2`` (:func:`texel_coords`); texels
outside the disk are filled with the value of the nearest texel inside (:attr:`ParaboloidGrid.fill_index`), so
bilinear lookups near the rim never blend in zeros.

Directions below the horizon (``d.z < 0``) have no texel: :func:`direction_to_map` projects them onto the rim
(same azimuth), where the map is continuous.

References
----------
.. [1] W. Heidrich and H.-P. Seidel, "View-independent environment maps", Proc. Eurographics/SIGGRAPH
   Workshop on Graphics Hardware 1998, pp. 39-45.
.. [2] L. Szirmay-Kalos et al., and Scherzer et al. 2012 (Pre-convolved Radiance Caching, section 4) use the
   same parameterisation for their per-cache maps.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "direction_to_map",
    "map_to_direction",
    "map_jacobian",
    "texel_coords",
    "ParaboloidGrid",
    "paraboloid_grid",
]


# ---------------------------------------------------------------------------------------------------
#  The mapping (Dr.Jit or NumPy, elementwise)
# ---------------------------------------------------------------------------------------------------

def direction_to_map(d):
    """Map coordinates ``(u, v)`` of unit local directions ``d`` (``z`` = the map's axis).

    Parameters
    ----------
    d : mi.Vector3f or numpy.ndarray (..., 3)
        Unit directions in the map's local frame.

    Returns
    -------
    u, v : mi.Float or numpy.ndarray
        ``(d.x, d.y) / (1 + d.z)`` for ``d.z >= 0``, inside the closed unit disk. Directions below the
        horizon are projected onto the rim: ``(d.x, d.y) / |(d.x, d.y)|`` (``(1, 0)`` for ``d = -z``), which
        joins the upper formula continuously at ``d.z = 0``. Never NaN for unit or zero input.
    """
    if isinstance(d, np.ndarray):
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        rho = np.sqrt(x * x + y * y)
        upper = 1.0 / (1.0 + np.maximum(z, 0.0))
        lower = np.where(rho > 1e-12, 1.0 / np.maximum(rho, 1e-12), 0.0)
        s = np.where(z >= 0.0, upper, lower)
        u = np.where((z < 0.0) & (rho <= 1e-12), 1.0, x * s)
        return u, y * s
    x, y, z = d.x, d.y, d.z
    rho = dr.sqrt(dr.fma(x, x, y * y))
    upper = dr.rcp(1.0 + dr.maximum(z, 0.0))
    lower = dr.select(rho > 1e-12, dr.rcp(dr.maximum(rho, 1e-12)), 0.0)
    s = dr.select(z >= 0.0, upper, lower)
    u = dr.select((z < 0.0) & (rho <= 1e-12), 1.0, x * s)
    return u, y * s


def map_to_direction(u, v):
    """Unit local direction of map coordinates: ``(2u, 2v, 1 - u^2 - v^2) / (1 + u^2 + v^2)``.

    Points outside the unit disk map below the horizon (the formula is the inverse stereographic projection
    on the whole plane); callers that need the hemisphere clamp ``(u, v)`` to the disk first.
    """
    if isinstance(u, np.ndarray) or isinstance(v, np.ndarray) or isinstance(u, float):
        u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
        r2 = u * u + v * v
        inv = 1.0 / (1.0 + r2)
        return np.stack([2.0 * u * inv, 2.0 * v * inv, (1.0 - r2) * inv], axis=-1)
    r2 = dr.fma(u, u, v * v)
    inv = dr.rcp(1.0 + r2)
    return mi.Vector3f(2.0 * u * inv, 2.0 * v * inv, (1.0 - r2) * inv)


def map_jacobian(u, v):
    """Solid angle per unit map area, ``d omega / (du dv) = 4 / (1 + u^2 + v^2)^2``."""
    if isinstance(u, np.ndarray):
        return 4.0 / (1.0 + u * u + v * v) ** 2
    return 4.0 * dr.square(dr.rcp(1.0 + dr.fma(u, u, v * v)))


def texel_coords(u, v, size):
    """Continuous texel coordinates ``(x, y)`` of map coordinates in an ``size x size`` map.

    Texel ``(i, j)`` has its centre at ``(i, j)``; ``x = (u + 1) / 2 * size - 1/2``. ``size`` may be a
    Python int or a Dr.Jit array (one size per lane: lookups into several levels in one kernel).
    """
    half = 0.5 * size
    if isinstance(u, np.ndarray):
        return u * half + (half - 0.5), v * half + (half - 0.5)
    return dr.fma(u, half, half - 0.5), dr.fma(v, half, half - 0.5)


# ---------------------------------------------------------------------------------------------------
#  The texel grid
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParaboloidGrid:
    """Per-texel geometry of an ``N x N`` paraboloid map (NumPy arrays, flat index ``j N + i``).

    Attributes
    ----------
    size : int
        ``N``.
    solid_angle : numpy.ndarray (N^2,)
        Solid angle of the part of each texel inside the unit disk (0 for texels wholly outside);
        sums to ``2 pi``.
    cos_solid_angle : numpy.ndarray (N^2,)
        ``int_texel cos(theta) d omega``; sums to ``pi``.
    direction : numpy.ndarray (N^2, 3)
        Unit mean direction of each texel's part inside the disk (solid-angle weighted): the direction a
        texel's ray is traced along. For texels outside, the direction of the nearest point of the rim.
    centre_uv : numpy.ndarray (N^2, 2)
        Map coordinates of the texel centres.
    inside : numpy.ndarray (N^2,) of bool
        ``solid_angle > 0``: the texels that are traced and stored.
    traced : numpy.ndarray (T,) of int
        Flat indices of the inside texels, in increasing order (``T = inside.sum()``); a lumitexel's
        compact texel ``t`` is square texel ``traced[t]``.
    fill_index : numpy.ndarray (N^2,) of int
        For each square texel, the compact index of itself (inside) or of the nearest inside texel
        (outside): how square maps are filled from compact ones.
    """
    size: int
    solid_angle: np.ndarray
    cos_solid_angle: np.ndarray
    direction: np.ndarray
    centre_uv: np.ndarray
    inside: np.ndarray
    traced: np.ndarray
    fill_index: np.ndarray

    @property
    def texel_count(self) -> int:
        """``N^2``."""
        return self.size * self.size

    @property
    def traced_count(self) -> int:
        """Texels with a non-zero solid angle (``T``)."""
        return int(self.traced.size)

    def to_square(self, compact: np.ndarray) -> np.ndarray:
        """A square map (N^2, ...) from compact values (T, ...), outside texels filled by the nearest."""
        return np.asarray(compact)[self.fill_index]


@functools.lru_cache(maxsize=32)
def paraboloid_grid(size: int, supersample: int = 16) -> ParaboloidGrid:
    """The texel grid of an ``size x size`` paraboloid map (cached per size).

    Parameters
    ----------
    size : int
        Texels per side, >= 2.
    supersample : int
        Least number of points per texel side of the numerical integration (default 16; raised so that
        ``size * supersample >= 1024``: the solid angles then sum to ``2 pi`` within 1e-4, see the tests).

    Returns
    -------
    ParaboloidGrid
    """
    if size < 2:
        raise ValueError(f"a paraboloid map needs at least 2x2 texels, got {size}")
    # At least 1024 integration points across the map: the rim's clipping error then stays below 1e-4.
    n = int(size)
    s = max(int(supersample), -(-1024 // n))
    # Sub-sample centres of every texel, (n, s) along one axis; the points form a regular (n s)^2 grid, row
    # ``v`` (texel j, sub-row a) by column ``u`` (texel i, sub-column b), reduced per texel as (n, s, n, s).
    edges = -1.0 + 2.0 * np.arange(n) / n
    sub = (np.arange(s) + 0.5) / s * (2.0 / n)
    axis = (edges[:, None] + sub[None, :])                 # (n, s)
    flat = axis.reshape(-1)
    r2 = flat[:, None] ** 2 + flat[None, :] ** 2            # (n s, n s): v down, u across
    inv = 1.0 / (1.0 + r2)
    d_area = (2.0 / n / s) ** 2
    # d omega = 4 / (1 + r^2)^2 du dv inside the disk; the direction is (2u, 2v, 1 - r^2) / (1 + r^2)
    # (map_to_direction), so its z component is cos(theta) and each component is jac * inv * (2u, 2v, 1 - r2).
    jac = np.where(r2 <= 1.0, 4.0 * d_area * inv * inv, 0.0)
    w = jac * inv
    del inv
    cos = (w * (1.0 - r2)).reshape(n, s, n, s)
    del r2
    solid = jac.reshape(n, s, n, s).sum(axis=(1, 3)).reshape(-1)
    w = w.reshape(n, s, n, s)
    mean_x = np.einsum("jaib,ib->ji", w, 2.0 * axis)
    mean_y = np.einsum("jaib,ja->ji", w, 2.0 * axis)
    cos_solid = cos.sum(axis=(1, 3)).reshape(-1)
    mean_dir = np.stack([mean_x.reshape(-1), mean_y.reshape(-1), cos_solid], axis=-1)
    del jac, w, cos

    centres = edges + 1.0 / n
    cu, cv = np.meshgrid(centres, centres)                   # cu varies along i (columns)
    centre_uv = np.stack([cu.reshape(-1), cv.reshape(-1)], axis=-1)
    inside = solid > 0.0
    # Outside texels: the rim point nearest to their centre.
    rho = np.linalg.norm(centre_uv, axis=-1)
    rim = centre_uv / np.maximum(rho, 1e-12)[:, None]
    rim_dir = map_to_direction(rim[:, 0], rim[:, 1])
    norm = np.linalg.norm(mean_dir, axis=-1)
    direction = np.where(inside[:, None], mean_dir / np.maximum(norm, 1e-30)[:, None], rim_dir)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)

    traced = np.flatnonzero(inside)
    compact_of = np.full(n * n, -1, dtype=np.int64)
    compact_of[traced] = np.arange(traced.size)
    # Nearest inside texel (by centre distance in the map) for every texel.
    nearest = traced[cKDTree(centre_uv[traced]).query(centre_uv)[1]]
    fill_index = np.where(inside, compact_of, compact_of[nearest])
    return ParaboloidGrid(size=n, solid_angle=solid, cos_solid_angle=cos_solid, direction=direction,
                          centre_uv=centre_uv, inside=inside, traced=traced,
                          fill_index=fill_index.astype(np.int64))
