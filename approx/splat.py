"""Splatting interpolation: every cache splats its pre-convolved radiance over the pixels it may affect.

Radiance cache splatting (Gautron et al. 2005) inverts the usual "for each pixel, find the caches" of
irradiance caching: each cache ``c`` covers a screen-space box around the projection of its validity sphere
(centre ``x_c``, radius ``r_c``), and for each (cache, subpixel sample) pair of that box a weight ``w_c(x)``
is computed from the sample's position ``x`` and facing normal ``n``. The indirect radiance of the sample is
the normalised sum over its pairs (:func:`shade_pairs`):
    L_ind(x, wo) = sum_c w_c [kd P_1^c(n) + ks (alpha+2)/(alpha+1) (n.wo) P_alpha^c(R(wo))] / sum_c w_c

(``P_1`` is the cosine level normalised to the cache's hemisphere, see :mod:`approx.preconvolve`)
with ``P_a^c`` the cache's pre-convolved levels looked up in its own frame (:mod:`approx.preconvolve`). The
same function shades arbitrary points from precomputed neighbour lists -- the lumitexels' hit records
(:mod:`approx.lumitexel`).

Weights (``d = |x - x_c|``, ``cn = n . n_c``, both zero beyond ``r_c`` and beyond ``max_normal_deg``):
``gautron`` -- Ward's irradiance-cache weight as Gautron et al. 2005 splat it, ``1/eps - 1/a`` with
    ``eps = d/R + sqrt(1 - cn)``; here normalised so that the zone of influence ``w > 0`` is
    ``d/r_c + kappa sqrt(1 - cn) < 1``, ``kappa = 1/sqrt(1 - cos(max_normal_deg))``:
    ``w = 1/max(d/r_c + kappa sqrt(1 - cn), 1e-4) - 1``. Interpolating (infinite at the cache).
``gaussian`` -- the seed report's radial basis function: ``w = (exp(-d^2 / 2 sigma^2) - exp(-r_c^2 / 2
    sigma^2)) * max(0, (cn - cos_max) / (1 - cos_max))``, ``sigma = r_c/2``. Smooth, not interpolating.

``scripts/bench_prc.py --sections compare`` measures both at equal cache count.

Coverage and fill: a sample whose weight sum ``W`` is below ``min_weight`` gets one more pair, its nearest
cache with a compatible normal (3D, found once), weighted ``min_weight - W``; its coverage
``min(1, W / min_weight)`` goes into the coverage map. So no sample with a surface is left black or NaN where
a cache exists at all.

Pairs are built once for the fixed view and geometry (:func:`build_splat_pairs`: box areas, prefix sums, the
cache of each raw lane from a prefix sum of marks at the caches' last lanes, in chunks of lanes whose keep
mask alone is stored, then the kept lanes' weights and each pair's lookup coordinates in sample-major order),
and re-shaded after every
BRDF change (:func:`shade_pairs`). The splat itself -- one lane per (cache, pixel) pair, accumulated with
``dr.scatter_reduce`` -- is ``mode="scatter"``; the default ``mode="gather"`` is its transpose: pairs grouped
by sample once (CSR), one lane per sample summing its pairs. Same result (``tests/test_splat.py``), but no
atomics, the alpha-level choice made once per sample, and glossy lookups only where ``ks > 0``: less work
and no contention on the CPU, and deterministic (atomic float adds are not); ``scripts/profile_prc.py``
times the splat kernels of a warm edit. The weight sums that normalise the
pairs are taken in float64 once, at set-up.

References
----------
.. [1] P. Gautron, J. Krivanek, K. Bouatouch, S. Pattanaik, "Radiance Cache Splatting: A GPU-Friendly
   Global Illumination Algorithm", EGSR 2005.
.. [2] G. Ward, F. Rubinstein, R. Clear, "A ray tracing solution for diffuse interreflection",
   SIGGRAPH 1988 (the weight).
.. [3] D. Scherzer et al., "Pre-convolved Radiance Caching", CGF 31(4), 2012, section 4.4.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from reference.phong import reflect

from .camera import Camera
from .paraboloid import direction_to_map
from .settings import SPLAT_WEIGHTS as WEIGHTS

__all__ = ["WEIGHTS", "splat_weight", "splat_weight_numpy", "CachePairs", "lookup_coords", "shade_pairs",
           "ShadingPlan", "shading_plan", "shade_plan",
           "SplatPairs", "build_splat_pairs", "neighbour_pairs"]

#: Raw (cache, sample) lanes evaluated in one pass of :func:`build_splat_pairs` (bounds its temporaries).
_PAIR_CHUNK = 1 << 22

#: Query points of :func:`neighbour_pairs` handled at once (bounds its (Q, search) temporaries).
_QUERY_CHUNK = 1 << 18

#: Largest weight (the Ward weight is infinite at the cache itself).
_W_MAX = 1e4


def splat_weight(kind: str, d, cn, radius, max_normal_deg: float):
    """The splat weight (Dr.Jit): see the module docstring. ``d`` distance, ``cn`` normal cosine."""
    cos_max = math.cos(math.radians(max_normal_deg))
    if kind == "gautron":
        kappa = 1.0 / math.sqrt(1.0 - cos_max)
        eps = d / radius + kappa * dr.safe_sqrt(1.0 - cn)
        w = dr.rcp(dr.maximum(eps, 1.0 / _W_MAX)) - 1.0
    elif kind == "gaussian":
        inv2s2 = 2.0 / dr.square(radius)                     # 1 / (2 sigma^2), sigma = r/2
        g = dr.exp(-dr.square(d) * inv2s2) - math.exp(-2.0)
        w = g * dr.maximum((cn - cos_max) * (1.0 / (1.0 - cos_max)), 0.0)
    else:
        raise ValueError(f"unknown splat weight '{kind}' (use one of {', '.join(WEIGHTS)})")
    ok = (d < radius) & (cn > cos_max) & dr.isfinite(w)
    return dr.select(ok, dr.maximum(w, 0.0), 0.0)


def splat_weight_numpy(kind: str, d, cn, radius, max_normal_deg: float):
    """:func:`splat_weight` in NumPy (set-up code: neighbour lists)."""
    cos_max = math.cos(math.radians(max_normal_deg))
    if kind == "gautron":
        kappa = 1.0 / math.sqrt(1.0 - cos_max)
        eps = d / radius + kappa * np.sqrt(np.maximum(1.0 - cn, 0.0))
        w = 1.0 / np.maximum(eps, 1.0 / _W_MAX) - 1.0
    elif kind == "gaussian":
        g = np.exp(-2.0 * d * d / (radius * radius)) - math.exp(-2.0)
        w = g * np.maximum((cn - cos_max) / (1.0 - cos_max), 0.0)
    else:
        raise ValueError(f"unknown splat weight '{kind}' (use one of {', '.join(WEIGHTS)})")
    ok = (d < radius) & (cn > cos_max) & np.isfinite(w)
    return np.where(ok, np.maximum(w, 0.0), 0.0)


def lookup_coords(caches, cache, n, wo, active=True):
    """Map coordinates of the normal ``n`` and the mirror direction ``R(wo)`` in caches' frames.

    Returns ``(u_n, v_n, u_r, v_r)``: where the diffuse (cosine level) and the glossy lookups read.
    """
    n_local = caches.to_local(cache, n, active)
    r_local = caches.to_local(cache, reflect(wo, n), active)
    u_n, v_n = direction_to_map(n_local)
    u_r, v_r = direction_to_map(r_local)
    return u_n, v_n, u_r, v_r


@dataclass
class CachePairs:
    """(query, cache) pairs with normalised weights and lookup coordinates, grouped by query (CSR).

    The pairs of query slot ``s`` are lanes ``start[s] .. start[s + 1] - 1``; slot ``s`` shades target
    ``order[s]`` (a G-buffer sample, a hit record; ``order`` None = the identity). Weights of one query sum
    to 1 (a query no cache reaches has no pairs and stays black -- the fill in :func:`build_splat_pairs`
    and :func:`neighbour_pairs` makes sure that only happens where no cache exists at all).
    """
    query: object
    cache: object
    weight: object
    u_n: object
    v_n: object
    u_r: object
    v_r: object
    start: object
    n_queries: int
    order: object = None

    @property
    def count(self) -> int:
        return dr.width(self.cache)

    @classmethod
    def grouped(cls, query, cache, weight, u_n, v_n, u_r, v_r, n_queries: int, order=None) -> "CachePairs":
        """Sort pairs by query slot (stable: deterministic sums) and build the CSR offsets."""
        q = np.asarray(query, dtype=np.int64)
        counts = np.bincount(q, minlength=n_queries)
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint32)
        if np.all(q[1:] >= q[:-1]):
            # Already grouped (build_splat_pairs and the lumitexels' pairs make them so): no copies.
            perm = None

            def take(a, kind):
                return kind(a)
        else:
            perm = np.argsort(q, kind="stable")
            idx = mi.UInt32(perm.astype(np.uint32))

            def take(a, kind):
                return dr.gather(kind, a, idx)

        pairs = cls(query=mi.UInt32((q if perm is None else q[perm]).astype(np.uint32)), cache=take(cache, mi.UInt32),
                    weight=take(weight, mi.Float), u_n=take(u_n, mi.Float), v_n=take(v_n, mi.Float),
                    u_r=take(u_r, mi.Float), v_r=take(v_r, mi.Float), start=mi.UInt32(start),
                    n_queries=int(n_queries), order=order)
        dr.eval(pairs.query, pairs.cache, pairs.weight, pairs.u_n, pairs.v_n, pairs.u_r, pairs.v_r, pairs.start)
        return pairs


@dataclass
class ShadingPlan:
    """What :func:`shade_pairs` reads per query slot besides the pyramid's texels, for fixed BRDF parameters.

    The bounce iteration shades the same records with the same parameters in every iteration: it makes the
    plan once (:func:`shading_plan`) and shades each iteration's pyramid with it (:func:`shade_plan`), so
    the parameters are gathered, the glossy slots found and their levels chosen once per edit, not once
    per iteration.

    Attributes
    ----------
    target : mi.UInt32 or None
        The target of each slot (None: slot = target).
    n_targets : int
    kd : mi.Color3f
        Per slot.
    gloss : mi.Color3f
        Per slot: ``ks (alpha+2)/(alpha+1) max(cos_o, 0)``, the factor of the glossy sum.
    ok : mi.Bool
        Per slot: ``valid`` at its target.
    diffuse : mi.Bool
        Per slot: ``ok`` and ``kd > 0`` (the diffuse lookups run there only).
    glossy : list of tuple
        ``(slots, lo, hi, t, may_be_top)`` groups of the slots with ``ks > 0``: their levels
        (:meth:`approx.preconvolve.Pyramid.level_weights`), and whether a lane may read the pyramid's last
        level (its separate storage; only lanes that may pay for its masked gathers).
    """
    target: object
    n_targets: int
    kd: object
    gloss: object
    ok: object
    diffuse: object
    glossy: list


def shading_plan(pairs: CachePairs, pyramid, kd, ks, alpha, cos_o, *, valid=None, keep: bool = True) -> ShadingPlan:
    """The :class:`ShadingPlan` of ``pairs`` for these parameters (arguments as :func:`shade_pairs`;
    ``pyramid`` gives the level plan only: any pyramid of the same builder shades with it). Evaluated;
    with ``keep=False`` (a plan used once) the per-slot factors ``kd`` and ``gloss`` stay unevaluated, so
    the shading kernel computes them where it needs them instead of reading them back."""
    slot = dr.arange(mi.UInt32, pairs.n_queries)
    target = None if pairs.order is None else dr.gather(mi.UInt32, pairs.order, slot)
    at = slot if target is None else target
    kd_s, ks_s = dr.gather(mi.Color3f, kd, at), dr.gather(mi.Color3f, ks, at)
    a_s, c_s = dr.gather(mi.Float, alpha, at), dr.gather(mi.Float, cos_o, at)
    ok = (dr.full(mi.Bool, True, pairs.n_queries) if valid is None else dr.gather(mi.Bool, valid, at))
    gloss = ks_s * ((a_s + 2.0) / (a_s + 1.0) * dr.maximum(c_s, 0.0))          # combine_lobes' factor
    diffuse = ok & (dr.max(kd_s) > 0.0)
    glossy = ok & (dr.max(ks_s) > 0.0)
    dr.eval(ok, diffuse, glossy)
    if keep:
        dr.eval(kd_s, gloss)
    groups = []
    g = dr.compress(glossy)
    if dr.width(g):
        # The levels of the glossy slots only (the exponent is read there alone).
        lo, hi, t = pyramid.level_weights(dr.gather(mi.Float, a_s, g))
        dr.eval(lo, hi, t)
        if len(pyramid.arrays) > 1 or pyramid.addend is not None:
            # The last level lies apart (the raw N x N maps plus the iterated term): only the slots whose
            # upper level is that one read it; the others run the lookups of one buffer.
            needs_top = (hi == len(pyramid.levels) - 1) & (t > 0.0)
            dr.eval(needs_top)
            parts = ((dr.compress(~needs_top), False), (dr.compress(needs_top), True))
        else:
            parts = ((None, True),)
        for idx, may_be_top in parts:                    # two groups at most, not a loop over data
            if idx is None:
                group = (g, lo, hi, t)
            elif dr.width(idx):
                group = (dr.gather(mi.UInt32, g, idx), dr.gather(mi.UInt32, lo, idx),
                         dr.gather(mi.UInt32, hi, idx), dr.gather(mi.Float, t, idx))
            else:
                continue
            dr.eval(*group)
            groups.append((*group, may_be_top))
    if target is not None:
        dr.eval(target)
    return ShadingPlan(target=target, n_targets=dr.width(kd), kd=kd_s, gloss=gloss, ok=ok, diffuse=diffuse,
                       glossy=groups)


def shade_plan(pairs: CachePairs, pyramid, plan: ShadingPlan):
    """Indirect radiance of every target of ``pairs`` from ``pyramid`` with a :class:`ShadingPlan`
    (:func:`shade_pairs`'s gather form; not evaluated)."""
    slot = dr.arange(mi.UInt32, pairs.n_queries)
    # The glossy lookups (two levels, bilinear) cost twice the diffuse one: only on the plan's glossy slots.
    g_sum = dr.zeros(mi.Color3f, pairs.n_queries)
    for g_slots, lo, hi, t, may_be_top in plan.glossy:  # the plan's groups (two at most)
        dr.scatter(g_sum, _glossy_sums(pairs, pyramid, g_slots, lo, hi, t, may_be_top), g_slots)
    d_sum = _diffuse_sums(pairs, pyramid, slot, plan.diffuse)
    out = plan.kd * d_sum + plan.gloss * g_sum
    ok = plan.ok & dr.isfinite(out.x) & dr.isfinite(out.y) & dr.isfinite(out.z)
    out = dr.select(ok, out, mi.Color3f(0.0))
    if plan.target is None:
        return out
    result = dr.zeros(mi.Color3f, plan.n_targets)
    dr.scatter(result, out, plan.target)
    return result


def shade_pairs(pairs: CachePairs, pyramid, kd, ks, alpha, cos_o, *, valid=None, mode: str = "gather"):
    """Indirect radiance of every target from its pairs (module docstring formula).

    Parameters
    ----------
    pairs : CachePairs
    pyramid : approx.preconvolve.Pyramid
    kd, ks : mi.Color3f
        Per target.
    alpha : mi.Float
        Per target.
    cos_o : mi.Float
        Per target: ``n . wo`` with the facing normal (>= 0).
    valid : mi.Bool, optional
        Per target: 0 radiance where False.
    mode : str
        ``gather`` (default): one lane per query slot loops over its pairs and sums (no atomics; the level
        weights of ``alpha`` are computed once per query, :func:`shading_plan`). ``scatter``: one lane per
        pair, accumulated with ``dr.scatter_reduce`` -- splatting as Gautron et al. write it; same result up
        to float rounding (``tests/test_splat.py``), slower on the CPU (atomics contend where pairs share a
        target) and not deterministic.

    Returns
    -------
    mi.Color3f
        Per target (not evaluated).
    """
    if mode == "scatter":
        return _shade_scatter(pairs, pyramid, kd, ks, alpha, cos_o, valid)
    if mode != "gather":
        raise ValueError(f"unknown shading mode '{mode}' (use gather or scatter)")
    return shade_plan(pairs, pyramid, shading_plan(pairs, pyramid, kd, ks, alpha, cos_o, valid=valid, keep=False))


@dr.syntax
def _diffuse_sums(pairs, pyramid, slot, active):
    k = dr.gather(mi.UInt32, pairs.start, slot)
    end = dr.gather(mi.UInt32, pairs.start, slot + 1)
    k = dr.select(active, k, end)
    d_sum = dr.zeros(mi.Color3f, dr.width(slot))            # sum_c w_c P_1^c(n)
    while dr.hint(k < end, label="cache pairs (diffuse)", exclude=[pairs, pyramid]):
        c = dr.gather(mi.UInt32, pairs.cache, k)
        w = dr.gather(mi.Float, pairs.weight, k)
        d_sum += w * pyramid.lookup_level(0, c, dr.gather(mi.Float, pairs.u_n, k),
                                          dr.gather(mi.Float, pairs.v_n, k))
        k += 1
    return d_sum


@dr.syntax
def _glossy_sums(pairs, pyramid, slot, lo, hi, t, may_be_top):
    k = dr.gather(mi.UInt32, pairs.start, slot)
    end = dr.gather(mi.UInt32, pairs.start, slot + 1)
    g_sum = dr.zeros(mi.Color3f, dr.width(slot))            # sum_c w_c P_alpha^c(R(wo))
    while dr.hint(k < end, label="cache pairs (glossy)", exclude=[pairs, pyramid]):
        c = dr.gather(mi.UInt32, pairs.cache, k)
        w = dr.gather(mi.Float, pairs.weight, k)
        g_sum += w * pyramid.lookup_between(lo, hi, t, c, dr.gather(mi.Float, pairs.u_r, k),
                                            dr.gather(mi.Float, pairs.v_r, k), may_be_top=may_be_top)
        k += 1
    return g_sum


def _shade_scatter(pairs, pyramid, kd, ks, alpha, cos_o, valid):
    slot = pairs.query
    target = slot if pairs.order is None else dr.gather(mi.UInt32, pairs.order, slot)
    a = dr.gather(mi.Float, alpha, target)
    diffuse = pyramid.lookup_level(0, pairs.cache, pairs.u_n, pairs.v_n) * pairs.weight
    glossy = pyramid.lookup(pairs.cache, pairs.u_r, pairs.v_r, a) * pairs.weight
    n = dr.width(kd)
    d_sum = dr.zeros(mi.Color3f, n)
    g_sum = dr.zeros(mi.Color3f, n)
    dr.scatter_reduce(dr.ReduceOp.Add, d_sum, diffuse, target)
    dr.scatter_reduce(dr.ReduceOp.Add, g_sum, glossy, target)
    return combine_lobes(d_sum, g_sum, kd, ks, alpha, cos_o, valid)


def combine_lobes(d_sum, g_sum, kd, ks, alpha, cos_o, valid=None):
    """``kd P_1 + ks (alpha+2)/(alpha+1) cos_o P_alpha`` (the two lobes of the Phong BRDF)."""
    out = kd * d_sum + ks * ((alpha + 2.0) / (alpha + 1.0) * dr.maximum(cos_o, 0.0)) * g_sum
    ok = dr.isfinite(out.x) & dr.isfinite(out.y) & dr.isfinite(out.z)
    if valid is not None:
        ok &= valid
    return dr.select(ok, out, mi.Color3f(0.0))


# ---------------------------------------------------------------------------------------------------
#  Pairs from 3D neighbours (hit records, fill)
# ---------------------------------------------------------------------------------------------------

def neighbour_pairs(caches, positions: np.ndarray, normals: np.ndarray, *, weight: str, max_normal_deg: float,
                    k: int, search: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` best caches of every query point by splat weight, from its ``search`` nearest.

    The nearest caches come from a k-d tree (``scipy.spatial.cKDTree``, set-up code); their weights are
    computed in Dr.Jit (:func:`splat_weight`).

    Parameters
    ----------
    caches : approx.caches.CacheSet
    positions, normals : numpy.ndarray (Q, 3)
        Query points and their facing normals.

    Returns
    -------
    cache : numpy.ndarray (Q, k) of int
    weight : numpy.ndarray (Q, k)
        Normalised per query. A query no cache's zone reaches gets its nearest cache with a compatible
        normal (``n . n_c > 0``; failing that, its nearest) with weight 1.
    """
    c = caches.count
    search = min(search, c)
    k = min(k, search)
    q = positions.shape[0]
    if q == 0:  # no query point (e.g. every lumitexel ray left the scene): no pairs
        return np.zeros((0, k), dtype=np.int64), np.zeros((0, k))
    tree = cKDTree(caches.positions)
    parts = [_neighbour_block(tree, caches, positions[i:i + _QUERY_CHUNK], normals[i:i + _QUERY_CHUNK], weight,
                              max_normal_deg, k, search)
             for i in range(0, q, _QUERY_CHUNK)]                # blocks of queries (memory), not a loop over data
    if len(parts) == 1:
        return parts[0]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _neighbour_block(tree, caches, positions, normals, weight, max_normal_deg, k, search):
    """:func:`neighbour_pairs` of one block of queries."""
    q = positions.shape[0]
    _, idx = tree.query(positions, k=search, workers=-1)
    idx = np.asarray(idx, dtype=np.int64).reshape(q, search)
    lanes = mi.UInt32(idx.reshape(-1).astype(np.uint32))
    row = dr.arange(mi.UInt32, q * search) // search
    p = dr.gather(mi.Point3f, mi.Point3f(np.ascontiguousarray(positions.T, dtype=np.float32)), row)
    n = dr.gather(mi.Vector3f, mi.Vector3f(np.ascontiguousarray(normals.T, dtype=np.float32)), row)
    cn = dr.dot(n, dr.gather(mi.Vector3f, caches.n, lanes))
    w = splat_weight(weight, dr.norm(p - dr.gather(mi.Point3f, caches.p, lanes)), cn,
                     dr.gather(mi.Float, caches.radius, lanes), max_normal_deg)
    dr.eval(w, cn)                                           # one kernel for both
    w = w.numpy().astype(np.float64).reshape(q, search)
    cn = cn.numpy().reshape(q, search)
    # The k largest weights per row, ties to the nearer cache: k passes of argmax (first maximum), the
    # order a stable argsort of -w gives, without sorting all ``search`` columns.
    rows = np.arange(q)
    rest = w.copy()
    order = np.empty((q, k), dtype=np.int64)
    for j in range(k):                                       # k (2 by default) columns, not a loop over data
        order[:, j] = np.argmax(rest, axis=1)
        rest[rows, order[:, j]] = -np.inf
    top_w = w[rows[:, None], order]
    top_c = idx[rows[:, None], order]
    total = top_w.sum(axis=1)
    none = total <= 0
    if none.any():
        facing = cn[none] > 0
        first = np.where(facing.any(axis=1), np.argmax(facing, axis=1), 0)
        top_c[none, 0] = idx[none, first]
        top_w[none] = 0.0
        top_w[none, 0] = 1.0
        total = np.where(none, 1.0, total)
    return top_c, top_w / total[:, None]


# ---------------------------------------------------------------------------------------------------
#  Screen-space splatting
# ---------------------------------------------------------------------------------------------------

@dataclass
class SplatPairs:
    """Everything screen-space splatting needs for a fixed view (see :func:`build_splat_pairs`).

    Attributes
    ----------
    pairs : CachePairs
        (sample, cache) pairs, fill pairs included; ``query`` = G-buffer sample index.
    coverage : mi.Float
        Per sample: ``min(1, W / min_weight)`` (0 for samples without a surface).
    filled : mi.Bool
        Per sample: it got a fill pair (its weight sum was below ``min_weight``).
    raw_pairs : int
        Pairs generated from the boxes, before dropping zero weights.
    """
    pairs: CachePairs
    coverage: object
    filled: object
    raw_pairs: int


def _cat_flat(parts, kind):
    """Concatenate flat Dr.Jit arrays (an empty one of ``kind`` for none)."""
    parts = [p for p in parts if dr.width(p)]
    if not parts:
        return kind()
    return parts[0] if len(parts) == 1 else dr.concat(parts)


def _boxes(scene_data, caches):
    """Pixel boxes ``x0, y0, w, h`` (NumPy int) covering each cache's validity sphere on screen
    (:class:`approx.camera.Camera`: sample space after the homogeneous divide, times the film size)."""
    camera = Camera.of(scene_data)
    w2c, c2s, near = camera.world_to_camera, camera.camera_to_sample, camera.near
    W, H = scene_data.width, scene_data.height
    p = np.concatenate([caches.positions, np.ones((caches.count, 1))], axis=1)
    cam = p @ w2c.T
    s = cam @ c2s.T
    z = cam[:, 2]
    r = caches.radii
    ahead = z - r > near
    zs = np.where(ahead, z, 1.0)
    cx, cy = s[:, 0] / np.where(ahead, s[:, 3], 1.0) * W, s[:, 1] / np.where(ahead, s[:, 3], 1.0) * H
    # Sample-space scale per unit at depth z: |c2s[0,0]| / z (x) and |c2s[1,1]| / z (y); a sphere of radius
    # r at depth z covers at most r / (z - r) of that (conservative).
    rx = r * abs(c2s[0, 0]) * W / np.maximum(zs - r, 1e-6)
    ry = r * abs(c2s[1, 1]) * H / np.maximum(zs - r, 1e-6)
    x0 = np.where(ahead, np.floor(cx - rx), 0)
    x1 = np.where(ahead, np.ceil(cx + rx), W)
    y0 = np.where(ahead, np.floor(cy - ry), 0)
    y1 = np.where(ahead, np.ceil(cy + ry), H)
    x0, x1 = np.clip(x0, 0, W).astype(np.int64), np.clip(x1, 0, W).astype(np.int64)
    y0, y1 = np.clip(y0, 0, H).astype(np.int64), np.clip(y1, 0, H).astype(np.int64)
    return x0, y0, np.maximum(x1 - x0, 0), np.maximum(y1 - y0, 0)


def build_splat_pairs(gbuffer, caches, scene_data, *, weight: str = "gaussian", max_normal_deg: float = 30.0,
                      min_weight: float = 0.02, prune: float = 0.0) -> SplatPairs:
    """All (cache, subpixel sample) pairs with non-zero weight, normalised, plus fill pairs.

    Parameters
    ----------
    gbuffer : approx.gbuffer.GBuffer
    caches : approx.caches.CacheSet
    scene_data : approx.scene_data.SceneData
    weight : str
        ``gaussian`` (default) or ``gautron`` (module docstring).
    max_normal_deg : float
        Normal tolerance of the weight (default 30 degrees).
    prune : float
        Pairs with less than this fraction of their sample's weight sum are dropped and their weight
        given to the sample's other pairs (default 0: keep all; see :class:`approx.prc.PRCSettings`).
    min_weight : float
        Weight sum below which a sample is filled from its nearest cache (default 0.02).

    Returns
    -------
    SplatPairs
        Evaluated.
    """
    x0, y0, bw, bh = _boxes(scene_data, caches)
    spp, W = gbuffer.spp, gbuffer.width
    counts = bw * bh * spp
    ends = np.cumsum(counts)
    total = int(ends[-1]) if ends.size else 0
    n_samples = gbuffer.size
    pts = gbuffer.points
    n_face = dr.select(dr.dot(pts.n, gbuffer.wo) < 0.0, -pts.n, pts.n)

    if total > 0:
        box = [mi.UInt32(np.ascontiguousarray(a, dtype=np.uint32)) for a in (x0, y0, bw, ends - counts)]
        dr.make_opaque(*box)
        cache_p, cache_n, cache_r = caches.p, caches.n, caches.radius

        def lane_pairs(t, c):
            """Sample and weight of raw lane ``t`` of cache ``c``'s box (a function: evaluated twice, see below)."""
            bx = dr.gather(mi.UInt32, box[0], c)
            by = dr.gather(mi.UInt32, box[1], c)
            # At least 1: lanes past the end of the last packet gather 0, and integer division by 0 traps.
            bwid = dr.maximum(dr.gather(mi.UInt32, box[2], c), 1)
            local = t - dr.gather(mi.UInt32, box[3], c)
            pix = local // spp
            s = local - pix * spp
            sample = ((by + pix // bwid) * W + bx + pix % bwid) * spp + s
            valid = dr.gather(mi.Bool, pts.valid, sample)
            p = dr.gather(mi.Point3f, pts.p, sample, valid)
            n = dr.gather(mi.Vector3f, n_face, sample, valid)
            w = splat_weight(weight, dr.norm(p - dr.gather(mi.Point3f, cache_p, c, valid)),
                             dr.dot(n, dr.gather(mi.Vector3f, cache_n, c, valid)),
                             dr.gather(mi.Float, cache_r, c, valid), max_normal_deg)
            return sample, w, valid & (w > 0.0)

        parts = []
        for a in range(0, total, _PAIR_CHUNK):              # chunks of raw lanes (memory), not a loop over caches
            m = min(_PAIR_CHUNK, total - a)
            # The cache of lane t is the number of caches whose lanes end at or before t: a mark at each
            # cache's last lane and an exclusive prefix sum (one pass, no search per lane).
            lo, hi = np.searchsorted(ends, [a, a + m - 1], side="right")
            marks = dr.zeros(mi.UInt32, m)
            if hi > lo:
                dr.scatter_reduce(dr.ReduceOp.Add, marks, mi.UInt32(1), mi.UInt32((ends[lo:hi] - a - 1).astype(np.uint32)))
            base = dr.opaque(mi.UInt32, a)                   # data, not a literal: one kernel for every chunk
            cache_of = dr.prefix_sum(marks) + dr.opaque(mi.UInt32, int(lo))
            dr.eval(cache_of)
            del marks
            # Pass 1 keeps only the mask; pass 2 recomputes sample and weight on the kept lanes (a fifth or
            # fewer) instead of storing them for every raw lane.
            _, _, keep = lane_pairs(base + dr.arange(mi.UInt32, m), cache_of)
            dr.eval(keep)
            idx = dr.compress(keep)
            del keep
            c_k = dr.gather(mi.UInt32, cache_of, idx)
            s_k, w_k, _ = lane_pairs(base + idx, c_k)
            dr.eval(s_k, c_k, w_k)
            parts.append((s_k, c_k, w_k))
            del cache_of, idx
        q_sample = _cat_flat([p[0] for p in parts], mi.UInt32)
        q_cache = _cat_flat([p[1] for p in parts], mi.UInt32)
        q_w = _cat_flat([p[2] for p in parts], mi.Float)
        del parts
    else:
        q_sample, q_cache, q_w = mi.UInt32(), mi.UInt32(), mi.Float()
    # Weight sums per sample. (In NumPy, float64: an atomic scatter_reduce would add in thread order and
    # make the image depend on scheduling in its last bits; DESIGN.md section 7 wants it reproducible.)
    w_np = np.bincount(np.asarray(q_sample, dtype=np.uint32), weights=np.asarray(q_w, dtype=np.float64),
                       minlength=n_samples) if dr.width(q_w) else np.zeros(n_samples)
    w_sum = mi.Float(w_np.astype(np.float32))

    # Fill: samples with a surface whose weight sum is below min_weight get their nearest cache.
    valid_np = np.asarray(pts.valid, dtype=bool)
    weak = np.flatnonzero(valid_np & (w_np < min_weight))
    if weak.size:
        p_np = np.asarray(dr.gather(mi.Point3f, pts.p, mi.UInt32(weak.astype(np.uint32)))).T
        n_np = np.asarray(dr.gather(mi.Vector3f, n_face, mi.UInt32(weak.astype(np.uint32)))).T
        # The nearest cache facing the same way (else the nearest at all).
        kk = min(8, caches.count)
        d, cand = cKDTree(caches.positions).query(p_np, k=kk, workers=-1)
        cand = cand.reshape(-1, kk)
        facing = np.einsum("qj,qkj->qk", n_np, caches.normals[cand]) > 0.0
        first = np.where(facing.any(axis=1), np.argmax(facing, axis=1), 0)
        fill_cache = cand[np.arange(weak.size), first]
        fill_w = (min_weight - w_np[weak]).astype(np.float32)
        q_sample = dr.concat([q_sample, mi.UInt32(weak.astype(np.uint32))]) if dr.width(q_sample) else \
            mi.UInt32(weak.astype(np.uint32))
        q_cache = dr.concat([q_cache, mi.UInt32(fill_cache.astype(np.uint32))]) if dr.width(q_cache) else \
            mi.UInt32(fill_cache.astype(np.uint32))
        q_w = dr.concat([q_w, mi.Float(fill_w)]) if dr.width(q_w) else mi.Float(fill_w)
    norm = dr.maximum(w_sum, min_weight)
    weight_n = q_w / dr.gather(mi.Float, norm, q_sample)
    # The set-up's NumPy temporaries are the cold start's memory peak: each is made once and freed as soon
    # as it is used (the sample keys as the 4-byte indices Dr.Jit stores).
    qs = np.asarray(q_sample, dtype=np.uint32)
    if prune > 0.0 and dr.width(q_w):
        # Drop the pairs that carry less than ``prune`` of their sample's weight (the rims of the caches'
        # zones) and give their share back to the sample's other pairs, so each sample's sum is unchanged.
        wn = np.asarray(weight_n, dtype=np.float64)
        total_w = np.bincount(qs, weights=wn, minlength=n_samples)
        threshold = total_w[qs]
        threshold *= prune
        keep = wn >= threshold
        del threshold
        kept_w = np.bincount(qs[keep], weights=wn[keep], minlength=n_samples)
        scale = np.divide(total_w, kept_w, out=np.ones_like(total_w), where=kept_w > 0)
        del total_w, kept_w
        idx = np.flatnonzero(keep).astype(np.uint32)
        del keep
        qk = qs[idx]
        del qs
        order = np.argsort(qk, kind="stable")                # sample-major (CachePairs.grouped's order)
        idx, qk = idx[order], qk[order]
        del order
        w_np = wn[idx]
        del wn
        w_np *= scale[qk]
        weight_n = mi.Float(w_np.astype(np.float32))
        del w_np, scale
    else:
        order = np.argsort(qs, kind="stable")
        idx, qk = order.astype(np.uint32), qs[order]
        del order, qs
        weight_n = dr.gather(mi.Float, weight_n, mi.UInt32(idx))
    # In sample-major order already, so the lookup coordinates are computed once where they are stored.
    sel = mi.UInt32(idx)
    del idx
    q_sample, q_cache = mi.UInt32(qk), dr.gather(mi.UInt32, q_cache, sel)
    del qk
    dr.eval(q_cache, weight_n)
    del sel, q_w
    n_q = dr.gather(mi.Vector3f, n_face, q_sample)
    wo_q = dr.gather(mi.Vector3f, gbuffer.wo, q_sample)
    u_n, v_n, u_r, v_r = lookup_coords(caches, q_cache, n_q, wo_q)
    dr.eval(u_n, v_n, u_r, v_r)
    pairs = CachePairs.grouped(q_sample, q_cache, weight_n, u_n, v_n, u_r, v_r, n_samples)
    coverage = dr.select(pts.valid, dr.minimum(w_sum / min_weight, 1.0), 0.0)
    filled = pts.valid & (w_sum < min_weight)
    dr.eval(coverage, filled)
    dr.flush_malloc_cache()      # the raw-lane chunks and unsorted copies back to the system (see Lumitexels)
    return SplatPairs(pairs=pairs, coverage=coverage, filled=filled, raw_pairs=total)
