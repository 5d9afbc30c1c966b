"""Stage ``lumitexel``: per-cache paraboloid maps of incident radiance, by tracing, re-shading and iteration.

A lumitexel of cache ``c`` stores, for every texel direction ``w`` of its paraboloid map
(:mod:`approx.paraboloid`, in the cache's frame), the radiance arriving at ``x_c`` from ``w``:

    L_in(x_c, w) = L_out(y, -w),     y = the first surface hit from x_c along w,

    L_out(y, wo) = sum_l f_y(wi_l, wo) E_l V_l  +  L_ind(y, wo)          (wo = -w, towards x_c)

The first term is the direct light at ``y`` through the shadow maps (:func:`approx.direct.shade_direct`); the
second is ``y``'s own indirect light, shaded from the *previous iteration's* caches exactly as screen
pixels are (:func:`approx.splat.shade_pairs`: diffuse from the cosine level at ``y``'s normal, glossy at
``R(wo)`` and ``y``'s alpha). Starting from ``L_ind = 0`` (one-bounce lumitexels: the ``indirect1`` stage),
the iteration ``L^(t+1) = D + T L^(t)`` is the Neumann series of the rendering equation restricted to the
caches (Scherzer et al. 2012, section 4.5); from scratch it stops when the mean absolute change of the
lumitexels is below ``tolerance`` (default 1 %) of their mean radiance, so the ``indirect`` stage gathers
every bounce, not one; warm-started after an edit, when the change is small against the edit's own first
step (:meth:`Lumitexels.solve`).

Hit records
-----------
Tracing is done once (:func:`trace_hit_records`): every texel's hit point ``y`` is kept as
:class:`~approx.surface.SurfacePoints` (position, normal, object id, BRDF parameters) with ``wo``, and what
each light delivers there, BRDF aside (``E V`` from :func:`approx.direct.light_samples` -- shadow maps -- and
``cos_r = wo . R(wi)``), so a BRDF change re-shades lumitexels with no ray traced and no kernel compiled; the
editor's indirect mode can use the same records (:attr:`Lumitexels.records`, :attr:`Lumitexels.bounce_records`)
as its precomputed visibility. Each record's neighbouring caches (for
``L_ind(y)``, off screen too) are found once in 3D (``scipy.spatial.cKDTree``), weighted with the splat
weight and kept as (record, cache, weight, lookup coordinates) pairs: re-shading is gathers only.

Texel footprints (specular anti-aliasing)
-----------------------------------------
A texel stores one ray's radiance for a solid angle of ``(4/N)^2`` sr: a glossy highlight narrower than
that (the sphere's, alpha = 150, seen from the back wall) is either hit by the texel's ray -- and then
stands for the whole texel, many times its energy -- or missed, and caches that "hit" show as bright blobs
(``scripts/bench_prc.py --sections sweeps`` measures the error against the Phong exponent). So each
record's hit is shaded with its lobe widened by the texel's footprint (:func:`footprint_variance`): the
reflected direction varies across the footprint by the texel's angle (parallax) and by twice the change of
the surface normal between neighbouring texels (curvature), and a lobe of variance ``1/alpha`` convolved
with a box of that spread has ``1/alpha' = 1/alpha + var`` (the normalised Phong lobe keeps its energy).
Toksvig-style prefiltering (Toksvig 2005; Han et al. 2007).

Resolution split: the direct term lives at the lumitexel resolution ``N`` (default 32); the iterated term
``L_ind(y)`` is smooth and is computed at ``bounce_size`` (default 16) from its own, coarser hit records
(traced the same way), and resampled where it is added (:mod:`approx.preconvolve` adds it to the
convolution input, and to lookups of the raw ``N x N`` level at lookup time). With ``bounce_size = N``
both use the same records. The iteration itself convolves from a coarser input (``iteration_input``, 8x8)
and shades the bounce records in query-slot order (:meth:`Lumitexels._slot_data`); whoever writes
per-record BRDF parameters in place calls :meth:`Lumitexels.refresh_records`.

Layout: a record lane is ``c T + t`` (cache ``c``, compact texel ``t`` of :attr:`ParaboloidGrid.traced`:
the rays of one cache are traced together, coherently); maps are cache-major (``(3 c + k) M^2 + o``, see
:mod:`approx.preconvolve`).

References
----------
.. [1] D. Scherzer, C. H. Nguyen, T. Ritschel, H.-P. Seidel, "Pre-convolved Radiance Caching", CGF 31(4),
   2012, sections 4.1 (lumitexels) and 4.5 (multiple bounces by iterating the caches).
.. [2] W. Heidrich, H.-P. Seidel, "View-independent environment maps", 1998 (the parameterisation).
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from reference.phong import phong_lobes, reflect

from .direct import light_samples
from .paraboloid import paraboloid_grid
from .preconvolve import ITERATION_INTERPOLATION, PyramidBuilder, _jit_operator, apply_operator, iteration_plan
from .splat import CachePairs, lookup_coords, neighbour_pairs, shade_plan, shading_plan
from .surface import SurfacePoints

__all__ = ["HitRecords", "trace_hit_records", "footprint_variance", "widened_exponent", "to_maps", "maps_to_numpy", "LumitexelState", "Lumitexels"]

#: A warm-started bounce iteration stops when its change is below this times ``tolerance`` of its first
#: step (:meth:`Lumitexels.solve`).
EDIT_TOLERANCE_FACTOR = 20.0

#: Largest number of rays traced in one kernel (peak memory of the surface interactions).
_TRACE_CHUNK = 1 << 21


@dataclass
class HitRecords:
    """What each traced texel sees: one lane per (cache, texel), lane ``c T + t``.

    Attributes
    ----------
    size : int
        Map size ``N`` (the texels are ``paraboloid_grid(N).traced``).
    n_caches : int
    points : SurfacePoints
        The hit points ``y`` (invalid where the ray escaped: no radiance arrives from there).
    wo : mi.Vector3f
        Unit direction from ``y`` towards the cache (``-w``).
    normal : mi.Vector3f
        ``y``'s shading normal turned towards the cache (the side that is seen).
    distance : mi.Float
        Distance from the cache to ``y`` (0 where invalid).
    light_terms : list of (mi.Color3f, mi.Float), optional
        Per light of the scene, what re-shading reads of it, BRDF aside: ``E V`` and ``cos_r = wo . R(wi)``
        (:func:`trace_hit_records` with ``visibility``; None otherwise).

    Notes
    -----
    The full-resolution records of :class:`Lumitexels` are traced ``lean``: ``points.ng``, ``points.uv`` and
    ``distance`` are never stored (width-1 zeros), and ``normal`` is dropped once the footprints are set up:
    only re-shading reads them afterwards.
    """
    size: int
    n_caches: int
    points: SurfacePoints
    wo: object
    normal: object
    distance: object
    light_terms: list | None = None

    @property
    def count(self) -> int:
        return dr.width(self.wo)


def trace_hit_records(scene_data, caches, size: int, *, visibility=None, lean: bool = False) -> HitRecords:
    """Trace every texel of every cache's ``size x size`` map once (evaluated).

    The ray of texel ``t`` leaves ``x_c + eps n_c`` (``eps = 1e-4 (1 + |x_c|_inf)``) along the texel's mean
    direction in the cache's frame. Traced in chunks of at most 2^21 rays.

    Parameters
    ----------
    visibility : callable, optional
        ``visibility(light_index, p, ng, active)`` (:meth:`approx.shadowmap.ShadowAtlas.visibility`): then
        :attr:`HitRecords.light_terms` are computed in the tracing kernel itself, from the hit points still
        in registers (:func:`approx.direct.light_samples`), so neither the light samples nor the geometric
        normals they read need be stored.
    lean : bool
        Store only what re-shading and the footprints read (default False): no ``points.ng``, ``points.uv``
        or ``distance`` (width-1 zeros), and with an untextured material table no ``kd``, ``ks``, ``alpha``
        either -- they are then the table's per-object values, gathered lazily by object id when shading.
    """
    grid = paraboloid_grid(size)
    C, T = caches.count, grid.traced_count
    dirs = grid.direction[grid.traced].astype(np.float32)
    d_local = mi.Vector3f(np.ascontiguousarray(dirs.T))
    dr.make_opaque(d_local)
    total = C * T
    # The chunks' kernels scatter straight into the full-size arrays: no per-chunk copies to concatenate
    # (which would hold every field twice), and the surface interactions stay in registers.
    kinds = {"p": mi.Point3f, "n": mi.Vector3f, "ng": mi.Vector3f, "uv": mi.Point2f, "object_id": mi.UInt32,
             "valid": mi.Bool, "kd": mi.Color3f, "ks": mi.Color3f, "alpha": mi.Float}
    table = scene_data.materials
    lazy_brdf = lean and not table.textured.any()
    if lean:
        for k in ("ng", "uv") + (("kd", "ks", "alpha") if lazy_brdf else ()):
            del kinds[k]
    fields = {k: dr.empty(kind, total) for k, kind in kinds.items()}
    wo_all, nf_all = dr.empty(mi.Vector3f, total), dr.empty(mi.Vector3f, total)
    dist_all = mi.Float(0.0) if lean else dr.empty(mi.Float, total)
    lights = scene_data.lights if visibility is not None else []
    terms = [(dr.empty(mi.Color3f, total), dr.empty(mi.Float, total)) for _ in lights]
    dr.eval(*fields.values(), wo_all, nf_all, dist_all, *terms)
    for start in range(0, total, _TRACE_CHUNK):          # chunks of lanes (memory), not a loop over caches
        count = min(_TRACE_CHUNK, total - start)
        lane = dr.opaque(mi.UInt32, start) + dr.arange(mi.UInt32, count)   # data: one kernel for every chunk
        c = lane // T
        t = lane - c * T
        dl = dr.gather(mi.Vector3f, d_local, t)
        s = dr.gather(mi.Vector3f, caches.s, c)
        tt = dr.gather(mi.Vector3f, caches.t, c)
        n = dr.gather(mi.Vector3f, caches.n, c)
        o = dr.gather(mi.Point3f, caches.p, c)
        d = dr.normalize(dl.x * s + dl.y * tt + dl.z * n)
        eps = 1e-4 * (1.0 + dr.max(dr.abs(o)))
        ray = mi.Ray3f(o + eps * n, d)
        si = scene_data.scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True)
        pts = SurfacePoints.from_interaction(si, scene_data)
        wo = dr.select(pts.valid, -d, mi.Vector3f(0.0))
        nf = dr.select(dr.dot(pts.n, wo) < 0.0, -pts.n, pts.n)
        dist = dr.select(pts.valid, si.t, 0.0)
        for k in kinds:
            dr.scatter(fields[k], getattr(pts, k), lane)
        dr.scatter(wo_all, wo, lane)
        dr.scatter(nf_all, nf, lane)
        if not lean:
            dr.scatter(dist_all, dist, lane)
        if lights:
            # E V (zero where light and cache lie on opposite sides, approx.direct's test) and
            # cos_r = wo . R(wi): 4 floats per light instead of the samples' 7.
            light = light_samples(pts, wo, lights, visibility)
            for (ev, cos_r), wi, e, v in zip(terms, light.wi, light.irradiance, light.visibility):
                dr.scatter(ev, e * v, lane)
                dr.scatter(cos_r, dr.dot(wo, reflect(wi, pts.n)), lane)
        dr.eval()                                         # one kernel per chunk, writing every field
    if lean:
        fields["ng"], fields["uv"] = mi.Vector3f(0.0), mi.Point2f(0.0)
        if lazy_brdf:
            # SurfacePoints.from_interaction's values for an untextured table, not evaluated (shading fuses them).
            obj, valid = fields["object_id"], fields["valid"]
            fields["kd"] = dr.gather(mi.Color3f, table.base_kd, obj, valid)
            fields["ks"] = dr.gather(mi.Color3f, table.base_ks, obj, valid)
            fields["alpha"] = dr.select(valid, dr.gather(mi.Float, table.base_alpha, obj, valid), 1.0)
    return HitRecords(size=size, n_caches=C, points=SurfacePoints(**fields), wo=wo_all, normal=nf_all,
                      distance=dist_all, light_terms=terms if lights else None)


def footprint_variance(records: HitRecords):
    """Per record: the angular variance of reflected directions across its texel's footprint (rad^2).

    ``var = (delta^2 + (2 dn)^2) / 12`` per axis, with ``delta`` the texel's angular size (from neighbouring
    texel directions) and ``dn`` the change of the hit normal between the neighbouring texels of the same
    cache that hit the same object (a box of that width has variance ``width^2 / 12``); averaged over the
    two map axes. Only neighbours on the same object count (one-sided differences at its edges); with none
    on an axis, the object is narrower than the texel and ``dn = 1`` radian is assumed.
    """
    size, C = records.size, records.n_caches
    grid = paraboloid_grid(size)
    T = grid.traced_count
    compact = np.full(size * size, -1, dtype=np.int64)
    compact[grid.traced] = np.arange(T)
    j, i = np.divmod(grid.traced, size)
    dirs = grid.direction
    delta2 = np.zeros(T)
    nb = []
    for di, dj in ((1, 0), (0, 1)):                        # the two map axes
        fwd = np.where((i + di < size) & (j + dj < size), compact[np.minimum(j + dj, size - 1) * size
                                                                  + np.minimum(i + di, size - 1)], -1)
        bwd = np.where((i - di >= 0) & (j - dj >= 0), compact[np.maximum(j - dj, 0) * size + np.maximum(i - di, 0)], -1)
        a = np.where(fwd >= 0, fwd, np.arange(T))
        b = np.where(bwd >= 0, bwd, np.arange(T))
        span = np.maximum((fwd >= 0).astype(int) + (bwd >= 0).astype(int), 1)
        delta2 += (np.linalg.norm(dirs[grid.traced[a]] - dirs[grid.traced[b]], axis=1) / span) ** 2
        nb.append((a, b, span))
    delta2 *= 0.5
    pts = records.points
    lane = dr.arange(mi.UInt32, C * T)
    c = lane // T
    t = lane - c * T
    var = dr.gather(mi.Float, mi.Float(delta2.astype(np.float32)), t) * (1.0 / 12.0)
    obj = pts.object_id
    for a, b, span in nb:
        ia = c * T + dr.gather(mi.UInt32, mi.UInt32(a.astype(np.uint32)), t)
        ib = c * T + dr.gather(mi.UInt32, mi.UInt32(b.astype(np.uint32)), t)
        sa = pts.valid & (dr.gather(mi.UInt32, obj, ia) == obj) & (ia != lane)
        sb = pts.valid & (dr.gather(mi.UInt32, obj, ib) == obj) & (ib != lane)
        na = dr.select(sa, dr.gather(mi.Vector3f, records.normal, ia), records.normal)
        nb_ = dr.select(sb, dr.gather(mi.Vector3f, records.normal, ib), records.normal)
        steps = mi.Float(dr.select(sa, 1, 0) + dr.select(sb, 1, 0))
        dn = dr.norm(na - nb_) / dr.maximum(steps, 1.0)
        # An object narrower than a texel on this axis: its normals within the footprint are unresolved;
        # count a radian of change (a sphere under a texel), which turns a highlight into a broad lobe.
        dn = dr.select(steps > 0.0, dn, 1.0)
        var += dr.square(2.0 * dn) * (0.5 / 12.0)
    out = dr.select(pts.valid, var, 0.0)
    dr.eval(out)
    return out


def widened_exponent(alpha, variance):
    """``alpha'`` with ``1/alpha' = 1/alpha + variance`` (a lobe blurred by the footprint)."""
    return dr.rcp(dr.rcp(dr.maximum(alpha, 1e-6)) + variance)


def _pyramid_builder(size: int, levels, rank, *, interpolation: str = "variance"):
    """:class:`approx.preconvolve.PyramidBuilder` ``(size, levels, rank=rank)``, built once per process.

    Its level matrices (numerical lobe integrals, an SVD when ``rank`` is set) depend on nothing but these
    arguments, and a builder is only read after it is made; so a second cold start (a view change, another
    renderer of the same settings) reuses them instead of integrating them again. A plan that cannot be a
    dictionary key is built afresh.
    """
    try:
        hash((size, levels, rank))
    except TypeError:
        return PyramidBuilder(size, levels, rank=rank, interpolation=interpolation)
    return _cached_pyramid_builder(size, levels, rank, interpolation)


@functools.lru_cache(maxsize=8)
def _cached_pyramid_builder(size: int, levels, rank, interpolation: str):
    return PyramidBuilder(size, levels, rank=rank, interpolation=interpolation)


@functools.lru_cache(maxsize=16)
def _padded_taps(kind: str, in_size: int, out_size: int):
    """The taps of :func:`approx.preconvolve._jit_operator` ``(kind, in_size, out_size)`` as ``K`` per row:
    ``(K, col, weight)`` with tap ``j`` of row ``o`` at ``o K + j``. Rows with fewer taps (a box filter's
    texels at the disk's rim) are padded with their own first column and weight 0, so straight-line code
    over ``K`` taps computes :meth:`approx.preconvolve._JitOperator.apply`'s sums bit for bit
    (``fma(0, x, acc) = acc`` for finite ``x``) and reads no texel the row does not."""
    op = _jit_operator(kind, in_size, out_size)
    if op.uniform:
        return op.uniform, op.col, op.weight
    start, col, w = op.op.row_start, op.op.col, op.op.weight
    counts = np.diff(start)
    K = int(counts.max())
    rows = np.repeat(np.arange(counts.size), counts)
    slot = np.arange(col.size) - start[rows]
    pcol = np.repeat(col[np.minimum(start[:-1], col.size - 1)][:, None], K, axis=1)
    pw = np.zeros((counts.size, K), dtype=np.float32)
    pcol[rows, slot] = col
    pw[rows, slot] = w.astype(np.float32)
    out = (K, mi.UInt32(pcol.reshape(-1).astype(np.uint32)), mi.Float(pw.reshape(-1)))
    dr.make_opaque(out[1], out[2])
    return out


def _map_lanes(size: int, n_caches: int):
    """One lane per float of cache-major maps: ``(c, k, o)`` of lane ``(3c + k) size^2 + o``."""
    M2 = size * size
    idx = dr.arange(mi.UInt32, 3 * M2 * n_caches)
    row = idx // M2
    o = idx - row * M2
    c = row // 3
    return c, row - 3 * c, o


def _gather_channel(values, src, k, active=True):
    """Channel ``k`` (per lane) of Color3f ``values`` at ``src``. A map row (one cache and channel) spans
    ``size^2 >= 16`` lanes, so a SIMD packet reads one channel; the other two gathers are masked off."""
    return (dr.gather(mi.Float, values.x, src, active & (k == 0)) + dr.gather(mi.Float, values.y, src, active & (k == 1))
            + dr.gather(mi.Float, values.z, src, active & (k == 2)))


def to_maps(values, size: int, n_caches: int):
    """Per-record Color3f values (lanes ``c T + t``) to square maps, cache-major Float (``(3c+k) N^2 + o``).

    Texels outside the disk take the value of their nearest inside texel
    (:attr:`ParaboloidGrid.fill_index`). One lane per output float gathers its record's channel: no zero
    fill, no scatter.
    """
    grid = paraboloid_grid(size)
    fill = mi.UInt32(grid.fill_index.astype(np.uint32))
    c, k, o = _map_lanes(size, n_caches)
    return _gather_channel(values, c * grid.traced_count + dr.gather(mi.UInt32, fill, o), k)


def _texel_lanes(size: int, n_caches: int):
    """One lane per texel of cache-major maps (all three channels): ``(c, o)`` of lane ``c size^2 + o``."""
    M2 = size * size
    idx = dr.arange(mi.UInt32, M2 * n_caches)
    c = idx // M2
    return c, idx - c * M2


def _rows_from_texels(rgb, size: int, n_caches: int, add=None):
    """Per-texel Color3f (lanes of :func:`_texel_lanes`) as cache-major maps, ``(3c + k) size^2 + o``, plus
    ``add`` (maps of the same layout) if given: one scatter per channel (Dr.Jit runs each as its own
    kernel, which computes only its channel of ``rgb``; still cheaper than one lane per float picking its
    channel by three masked gathers)."""
    M2 = size * size
    c, o = _texel_lanes(size, n_caches)
    out = dr.empty(mi.Float, 3 * M2 * n_caches)
    row = 3 * c * M2 + o
    for k in range(3):                                   # channels
        v = rgb[k] if add is None else dr.gather(mi.Float, add, row + k * M2) + rgb[k]
        dr.scatter(out, v, row + k * M2)
    return out


def slots_to_maps(values, map_slot, n_slots: int, size: int, n_caches: int):
    """Per-slot Color3f values to square maps (as :func:`to_maps`), texel ``c M^2 + o`` reading slot
    ``map_slot[c M^2 + o]`` (``n_slots``: no record there, radiance 0).

    One lane per texel reads the slot's three channels at once (a slot lies anywhere in memory: one
    random read per texel instead of one per float) and writes the three rows."""
    c, o = _texel_lanes(size, n_caches)
    src = dr.gather(mi.UInt32, map_slot, c * (size * size) + o)
    return _rows_from_texels(dr.gather(mi.Color3f, values, src, src < n_slots), size, n_caches)


@dataclass
class _BounceSlots:
    """The bounce records in query-slot order (:meth:`Lumitexels._slot_data`)."""
    points: SurfacePoints
    footprint: object
    cos_o: object
    pairs: CachePairs
    map_slot: object
    n_slots: int


def maps_to_numpy(maps, size: int, n_caches: int) -> np.ndarray:
    """Cache-major maps as NumPy ``(C, size, size, 3)`` (row ``j`` along ``v``, column ``i`` along ``u``)."""
    a = np.asarray(maps, dtype=np.float32).reshape(n_caches, 3, size * size)
    return np.ascontiguousarray(a.transpose(0, 2, 1)).reshape(n_caches, size, size, 3)


@dataclass
class LumitexelState:
    """Lumitexels after an iteration (cache-major Float maps).

    Attributes
    ----------
    direct : mi.Float
        ``N x N``: the hit points' direct light (one-bounce lumitexels).
    indirect : mi.Float
        ``bounce_size^2``: the hit points' iterated indirect light (zero before any iteration).
    iterations : int
        Iterations run to reach it.
    changes : list of float
        Relative change after each iteration.
    converged : bool
        Whether the last change was below the tolerance.
    extrapolation : float
        Factor of the last step added as the series' geometric tail (0: none); see :meth:`Lumitexels.solve`.
    direct_input : mi.Float, optional
        The direct term box-filtered to the pyramid's convolution input (kept so that it is filtered once
        per edit, for the iteration and the final pyramid).
    """
    direct: object
    indirect: object
    iterations: int = 0
    changes: list = field(default_factory=list)
    converged: bool = False
    extrapolation: float = 0.0
    direct_input: object = None


class Lumitexels:
    """The lumitexels of a cache set: hit records (traced once), re-shading and the bounce iteration.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    caches : approx.caches.CacheSet
    visibility : callable
        ``visibility(light_index, p, ng, active)`` (the shadow maps' :meth:`ShadowAtlas.visibility`).
    size : int
        Lumitexel size ``N`` (default 32).
    bounce_size : int
        Resolution of the iterated indirect term (default 16; ``<= N``, ``N`` over a power of two).
    neighbours : int
        Caches per hit record for its indirect light (default 2).
    weight, max_normal_deg :
        Splat weight of those neighbours (:func:`approx.splat.splat_weight`).
    levels : tuple of approx.preconvolve.Level, optional
        Pyramid plan (default :func:`approx.preconvolve.level_plan`).
    rank : int, optional
        Rank of the final pyramid's convolution (:class:`approx.preconvolve.PyramidBuilder`; default exact).
    iteration_input : int
        Convolution input size of the bounce iteration's pyramid (default 8; at most the final pyramid's).
        The iteration only feeds the bounce records' lookups, i.e. light after two or more bounces, which
        is smooth: a coarse input (levels 9x9 instead of 17x17 from an 8x8 input) costs a sixteenth of the
        matrix product for little error. Coarser *records* (``bounce_size``) are another matter: they
        sample the hit points themselves more coarsely. ``scripts/bench_prc.py --sections accuracy``
        measures the error of the defaults, ``scripts/profile_prc.py`` the time of each pass per edit.
    """

    def __init__(self, scene_data, caches, visibility, *, size: int = 32, bounce_size: int = 16,
                 neighbours: int = 2, weight: str = "gaussian", max_normal_deg: float = 30.0, levels=None,
                 iteration_input: int = 8, rank: int | None = None):
        self.scene_data = scene_data
        self.caches = caches
        self.size = int(size)
        self.bounce_size = int(min(bounce_size, size))
        self.builder = _pyramid_builder(self.size, None if levels is None else tuple(levels), rank)
        # The iteration's pyramid: its own, coarser plan (see :meth:`solve`).
        s_it = int(min(iteration_input, self.builder.input_size, self.bounce_size))
        self.bounce_builder = _pyramid_builder(self.bounce_size, iteration_plan(self.bounce_size, s_it), None,
                                               interpolation=ITERATION_INTERPOLATION)
        # The fine records are only re-shaded once set up: traced lean (no geometric normals, UVs,
        # distances, and without textures no BRDF parameters of their own -- the material table's per-object
        # values, gathered when shading), with what re-shading reads of each light computed in the tracing
        # kernel (:attr:`light_terms`), so neither the light samples nor those fields are ever stored.
        lean = self.bounce_size != self.size
        self.records = trace_hit_records(scene_data, caches, self.size, visibility=visibility, lean=lean)
        self.light_terms = self.records.light_terms or []
        if self.bounce_size == self.size:
            self.bounce_records = self.records
        else:
            self.bounce_records = trace_hit_records(scene_data, caches, self.bounce_size)
        self.footprint = footprint_variance(self.records)
        self.bounce_footprint = (self.footprint if self.bounce_records is self.records
                                 else footprint_variance(self.bounce_records))
        if lean:
            self.records.normal = mi.Vector3f(0.0)           # the footprints' input, not read by shading
        # The set-up's temporaries (dropped record fields, pair copies) go back to the system instead of
        # staying in Dr.Jit's allocation cache, where blocks of their sizes would not be reused.
        dr.flush_malloc_cache()
        self.pairs = self._bounce_pairs(neighbours, weight, max_normal_deg)
        self._slots = self._slot_data()
        dr.flush_malloc_cache()

    @property
    def n_caches(self) -> int:
        return self.caches.count

    def _bounce_pairs(self, k: int, weight: str, max_normal_deg: float) -> CachePairs:
        """(record, cache) pairs for the hit records' indirect light, zero weights dropped.

        Query slots are the valid records sorted by their best cache, so that consecutive lanes read the
        same caches' maps (the pyramid gathers are the cost of re-shading).
        """
        rec = self.bounce_records
        q = np.flatnonzero(rec.points.valid.numpy())
        q_j = mi.UInt32(q.astype(np.uint32))
        p = dr.gather(mi.Point3f, rec.points.p, q_j).numpy().T        # valid records only, float32 as stored
        n = dr.gather(mi.Vector3f, rec.normal, q_j).numpy().T
        del q_j
        cache, w = neighbour_pairs(self.caches, p, n, weight=weight, max_normal_deg=max_normal_deg, k=k)
        del p, n
        keep = w > 0.0                                        # (Q, k)
        if q.size == 0:
            # No lumitexel ray hit a surface (e.g. a lone plane): one zero-weight pair on record 0 keeps every
            # array non-empty; the indirect light it carries is 0, as it should be.
            q = np.zeros(1, dtype=np.int64)
            cache, w = np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1))
            keep = np.ones((1, 1), dtype=bool)
        # Query slots in the order of their best cache: consecutive lanes read the same caches' maps. The
        # rows are permuted into slot order before flattening, so the pairs come out grouped by slot (the
        # order CachePairs.grouped's stable sort gives) and that sort finds them sorted.
        slot_order = np.argsort(cache[:, 0], kind="stable")
        records = q[slot_order]
        keep, cache, w = keep[slot_order], cache[slot_order], w[slot_order]
        slot = np.broadcast_to(np.arange(q.size)[:, None], keep.shape)[keep]
        rec_of_pair = np.broadcast_to(records[:, None], keep.shape)[keep]
        c_np, w_np = cache[keep], w[keep]
        del keep, cache, w
        r_j = mi.UInt32(rec_of_pair.astype(np.uint32))
        c_j = mi.UInt32(c_np.astype(np.uint32))
        nq = dr.gather(mi.Vector3f, rec.normal, r_j)
        woq = dr.gather(mi.Vector3f, rec.wo, r_j)
        u_n, v_n, u_r, v_r = lookup_coords(self.caches, c_j, nq, woq)
        dr.eval(u_n, v_n, u_r, v_r)                           # one kernel, not one per coordinate
        return CachePairs.grouped(slot, c_j, mi.Float(w_np.astype(np.float32)), u_n, v_n, u_r, v_r, q.size,
                                  order=mi.UInt32(records.astype(np.uint32)))

    def _slot_data(self) -> "_BounceSlots":
        """What shading the bounce records reads, gathered once into query-slot order.

        :func:`approx.splat.shade_pairs` with ``order`` would gather every record's normal, ``wo``,
        footprint and BRDF parameters through the permutation on every iteration, and scatter the result
        back; here they are read in slot order, and the maps are made straight from the slots
        (:func:`slots_to_maps`).
        """
        rec, order = self.bounce_records, self.pairs.order
        pts = rec.points

        def g(kind, a):
            return dr.gather(kind, a, order)

        slot_points = SurfacePoints(p=mi.Point3f(0.0), n=mi.Vector3f(0.0), ng=mi.Vector3f(0.0), uv=mi.Point2f(0.0),
                                    object_id=g(mi.UInt32, pts.object_id), valid=g(mi.Bool, pts.valid),
                                    kd=g(mi.Color3f, pts.kd), ks=g(mi.Color3f, pts.ks), alpha=g(mi.Float, pts.alpha))
        footprint = g(mi.Float, self.bounce_footprint)
        cos_o = g(mi.Float, dr.dot(rec.normal, rec.wo))
        q = self.pairs.n_queries
        grid = paraboloid_grid(self.bounce_size)
        rec_to_slot = np.full(self.n_caches * grid.traced_count, q, dtype=np.uint32)
        rec_to_slot[np.asarray(order, dtype=np.int64)] = np.arange(q, dtype=np.uint32)
        map_slot = rec_to_slot.reshape(self.n_caches, grid.traced_count)[:, grid.fill_index].reshape(-1)
        slots = _BounceSlots(points=slot_points, footprint=footprint, cos_o=cos_o,
                             pairs=dataclasses.replace(self.pairs, order=None),
                             map_slot=mi.UInt32(map_slot), n_slots=q)
        dr.eval(slot_points.object_id, slot_points.valid, slot_points.kd, slot_points.ks, slot_points.alpha,
                footprint, cos_o, slots.map_slot)
        return slots

    def refresh_records(self, slots=None) -> None:
        """Re-read the bounce records' BRDF (``kd``, ``ks``, ``alpha``) after they were written in place.

        The bounce iteration shades from a copy of those parameters in query-slot order (:meth:`_slot_data`);
        whoever writes per-record parameters into ``bounce_records.points`` (the editor's spatially varying
        maps) calls this afterwards. ``slots`` (UInt32 slot indices, see :meth:`slots_of_records`) limits the
        refresh to those slots; default all.
        """
        sl, src, order = self._slots, self.bounce_records.points, self.pairs.order
        for name, kind in (("kd", mi.Color3f), ("ks", mi.Color3f), ("alpha", mi.Float)):
            if slots is None:
                value = dr.gather(kind, getattr(src, name), order)
            else:
                value = getattr(sl.points, name)
                if dr.width(value) != sl.n_slots:
                    value = value + dr.zeros(kind, sl.n_slots)
                dr.scatter(value, dr.gather(kind, getattr(src, name), dr.gather(mi.UInt32, order, slots)), slots)
            setattr(sl.points, name, value)
        dr.eval(sl.points.kd, sl.points.ks, sl.points.alpha)

    def slots_of_records(self, records) -> "mi.UInt32":
        """Query slots of bounce-record lanes (NumPy int array of ``c T + t``); records without a slot (rays
        that escaped) are left out."""
        table = getattr(self, "_rec_to_slot", None)
        if table is None:
            order = np.asarray(self.pairs.order, dtype=np.int64)
            table = np.full(dr.width(self.bounce_records.points.valid), -1, dtype=np.int64)
            table[order] = np.arange(order.size)
            self._rec_to_slot = table
        s = table[np.asarray(records, dtype=np.int64)]
        return mi.UInt32(s[s >= 0].astype(np.uint32))

    # -- shading ------------------------------------------------------------------------------------

    def direct(self, materials, *, previous=None, objects=None):
        """One-bounce lumitexels: the hit points' direct light, ``N x N`` maps (evaluated).

        Every record shaded once, then gathered into maps (:func:`to_maps`). With ``previous`` (the maps of
        the materials before an edit) and ``objects`` (the ids whose BRDF changed since), only the texels
        whose record lies on one of ``objects`` (:meth:`object_texels`) are shaded again -- one lane per
        texel -- and scattered into ``previous`` (the Python object, returned): in place where nothing
        else shares its storage, else into a copy Dr.Jit makes first. That is copy on write: an array that
        shares the storage (an editor's undo state keeps its own ``mi.Float(maps)``) is left as it was.
        Both paths shade with the same code (:meth:`_shade`), so the maps are a full re-shade's bit for bit.
        """
        if previous is None or objects is None:
            radiance = self._shade(materials, None)
            dr.eval(radiance)                                 # once, not once per channel of to_maps
            out = to_maps(radiance, self.size, self.n_caches)
            dr.eval(out)
            return out
        texels = self.object_texels(objects)
        if texels is None:
            return previous
        _, rec = self._texel_records(texels)
        radiance = self._shade(materials, rec)
        dr.eval(radiance)
        # One lane per (channel, texel), channel-major (a SIMD packet reads one channel): one kernel for
        # the three channels (scatters into one array from separate calls would be separate kernels).
        n, m2 = dr.width(texels), self.size * self.size
        lane = dr.arange(mi.UInt32, 3 * n)
        k = lane // n
        j = lane - k * n
        texel = dr.gather(mi.UInt32, texels, j)
        c = texel // m2
        dr.scatter(previous, _gather_channel(radiance, j, k), 2 * c * m2 + texel + k * m2)   # (3c + k) N^2 + o
        dr.eval(previous)
        return previous

    def direct_input(self, maps, *, previous=None, objects=None):
        """The direct maps box-filtered to the final pyramid's convolution input
        (:meth:`approx.preconvolve.PyramidBuilder.convolution_input`, evaluated).

        With ``previous`` (the input of the maps before an edit) and ``objects`` (the ids whose BRDF changed
        since, :meth:`direct`), only the input texels whose filter reads a texel of those objects are
        filtered again -- same taps, weights and order as the full filter, so bit for bit -- and written
        into ``previous`` (copy on write, as :meth:`direct`).
        """
        b = self.builder
        op = _jit_operator("down", self.size, b.input_size) if b.input_size < self.size else None
        if previous is None or objects is None or op is None:
            out = b.convolution_input(maps, self.n_caches)
            dr.eval(out)
            return out
        cache = self.__dict__.setdefault("_object_inputs", {})
        parts = []
        for obj in sorted(int(o) for o in objects):          # the objects edited, not data
            if obj not in cache:
                cache[obj] = self._input_texels(self.object_texels([obj]))
            if cache[obj] is not None:
                parts.append(cache[obj])
        if not parts:
            return previous
        texels = parts[0] if len(parts) == 1 else dr.concat(parts)
        K, tap_col, tap_w = _padded_taps("down", self.size, b.input_size)
        n, s2, m2 = dr.width(texels), b.input_size ** 2, self.size ** 2
        lane = dr.arange(mi.UInt32, 3 * n)
        k = lane // n                                         # channel-major: a packet reads one channel
        texel = dr.gather(mi.UInt32, texels, lane - k * n)
        c = texel // s2
        o = texel - c * s2
        row = 3 * c + k
        acc = dr.zeros(mi.Float, 3 * n)
        for j in range(K):                                    # approx.preconvolve._JitOperator.apply's taps
            col = dr.gather(mi.UInt32, tap_col, o * K + j)
            w = dr.gather(mi.Float, tap_w, o * K + j)
            acc = dr.fma(w, dr.gather(mi.Float, maps, row * m2 + col), acc)
        dr.scatter(previous, acc, row * s2 + o)
        dr.eval(previous)
        return previous

    def _input_texels(self, texels):
        """Convolution-input texels ``c S^2 + o`` whose filter taps read one of the map texels ``texels``
        (``c N^2 + o``), or None."""
        if texels is None:
            return None
        K, tap_col, _ = _padded_taps("down", self.size, self.builder.input_size)
        m2, s2 = self.size ** 2, self.builder.input_size ** 2
        mask = dr.zeros(mi.Bool, self.n_caches * m2)
        dr.scatter(mask, True, texels)
        lane = dr.arange(mi.UInt32, self.n_caches * s2)
        c = lane // s2
        o = lane - c * s2
        hit = mi.Bool(False)
        for j in range(K):
            hit |= dr.gather(mi.Bool, mask, c * m2 + dr.gather(mi.UInt32, tap_col, o * K + j))
        out = dr.compress(hit)
        return out if dr.width(out) else None

    def object_texels(self, objects):
        """Map texels ``c N^2 + o`` (UInt32) whose hit record lies on one of ``objects`` (object ids), or None
        where there is none. Found once per object by a compress over all texels and kept (4 bytes per
        texel of the objects edited so far)."""
        cache = self.__dict__.setdefault("_object_texels", {})
        parts = []
        for obj in sorted(int(o) for o in objects):          # the objects edited, not data
            if obj not in cache:
                _, rec = self._texel_records(None)
                pts = self.records.points
                on = dr.gather(mi.Bool, pts.valid, rec) & (dr.gather(mi.UInt32, pts.object_id, rec) == obj)
                cache[obj] = dr.compress(on)
            if dr.width(cache[obj]):
                parts.append(cache[obj])
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else dr.concat(parts)

    def _texel_records(self, texels):
        """The texels (``c N^2 + o``; None: all, in order) and the record each reads, ``c T + fill[o]``."""
        grid = paraboloid_grid(self.size)
        m2 = self.size * self.size
        if texels is None:
            texels = dr.arange(mi.UInt32, self.n_caches * m2)
        c = texels // m2
        fill = mi.UInt32(grid.fill_index.astype(np.uint32))
        return texels, c * grid.traced_count + dr.gather(mi.UInt32, fill, texels - c * m2)

    def _shade(self, materials, rec):
        """The direct light of records ``rec`` (UInt32 lanes; None: every record, in order), not evaluated."""
        pts = self.records.points
        if rec is None:
            at, footprint, terms = pts, self.footprint, self.light_terms
        else:
            valid = dr.gather(mi.Bool, pts.valid, rec)

            def g(kind, a):
                return dr.gather(kind, a, rec, valid)

            at = SurfacePoints(p=mi.Point3f(0.0), n=mi.Vector3f(0.0), ng=mi.Vector3f(0.0), uv=mi.Point2f(0.0),
                               object_id=g(mi.UInt32, pts.object_id), valid=valid, kd=g(mi.Color3f, pts.kd),
                               ks=g(mi.Color3f, pts.ks), alpha=g(mi.Float, pts.alpha))
            footprint = g(mi.Float, self.footprint)
            terms = [(g(mi.Color3f, e), g(mi.Float, cos_r)) for e, cos_r in self.light_terms]
        kd, ks, alpha = materials.resolve(at)
        alpha = widened_exponent(alpha, footprint)
        radiance = mi.Color3f(0.0)
        # approx.direct.shade_direct with the footprint-widened exponent (same maths: reference.phong; the
        # same-side test is folded into the stored E V).
        for e, cos_r in terms:
            diffuse, specular = phong_lobes(alpha, cos_r)
            radiance += (kd * diffuse + ks * specular) * e
        return dr.select(at.valid, radiance, mi.Color3f(0.0))

    def indirect_at_hits(self, pyramid, materials):
        """The bounce records' indirect light from ``pyramid``, ``bounce_size^2`` maps (evaluated)."""
        sl = self._slots
        out = slots_to_maps(self._slot_radiance(pyramid, materials), sl.map_slot, sl.n_slots, self.bounce_size,
                            self.n_caches)
        dr.eval(out)
        return out

    def _slot_radiance(self, pyramid, materials, plan=None):
        """The bounce records' indirect light from ``pyramid``, per query slot (Color3f, evaluated);
        ``plan``: :meth:`_slot_plan` of ``materials``, if already made."""
        plan = self._slot_plan(pyramid, materials) if plan is None else plan
        radiance = shade_plan(self._slots.pairs, pyramid, plan)
        dr.eval(radiance)
        return radiance

    def _slot_plan(self, pyramid, materials):
        """The bounce records' :class:`approx.splat.ShadingPlan` for ``materials`` (footprint-widened
        exponents), for pyramids of :attr:`bounce_builder`: fixed during one :meth:`solve`."""
        sl = self._slots
        kd, ks, alpha = materials.resolve(sl.points)
        alpha = widened_exponent(alpha, sl.footprint)
        return shading_plan(sl.pairs, pyramid, kd, ks, alpha, sl.cos_o, valid=sl.points.valid)

    def _slot_layout(self):
        """Per query slot: its own texel ``c M^2 + o`` in the ``bounce_size`` maps (where a map made from slots
        holds exactly the slot's value) and how many map texels read it (its weight in a mean over the
        maps). Built once from :attr:`_slots` (8 bytes per slot)."""
        layout = self.__dict__.get("_slot_layout_cache")
        if layout is None:
            sl, grid = self._slots, paraboloid_grid(self.bounce_size)
            m2, T = self.bounce_size ** 2, grid.traced_count
            rec = np.asarray(self.pairs.order, dtype=np.int64)
            c, t = np.divmod(rec, T)
            texel = mi.UInt32((c * m2 + grid.traced[t]).astype(np.uint32))
            count = np.bincount(np.asarray(sl.map_slot, dtype=np.int64), minlength=sl.n_slots + 1)[:sl.n_slots]
            layout = (texel, mi.Float(count.astype(np.float32)))
            dr.eval(*layout)
            self._slot_layout_cache = layout
        return layout

    def _slots_from_maps(self, maps):
        """Per-slot Color3f values of ``bounce_size`` maps made by :func:`slots_to_maps` (the inverse)."""
        texel, _ = self._slot_layout()
        m2 = self.bounce_size ** 2
        base = 2 * (texel // m2) * m2 + texel                    # (3c + k) M^2 + o at k = 0
        out = mi.Color3f(*(dr.gather(mi.Float, maps, base + k * m2) for k in range(3)))
        dr.eval(out)
        return out

    def _slots_to_input(self, values, add=None):
        """``add + _resample(slots_to_maps(values), bounce_size, S_it)`` in one pass: each texel of the
        iteration's convolution input gathers its box filter's taps straight from the slots, all three
        channels of a tap at once (no ``bounce_size`` maps written). Same taps, weights and order as
        :func:`approx.preconvolve.apply_operator`, so the same sums bit for bit."""
        sl, m, s_it = self._slots, self.bounce_size, self.bounce_builder.input_size
        if m == s_it:
            out = slots_to_maps(values, sl.map_slot, sl.n_slots, m, self.n_caches)
            return out if add is None else add + out
        K, tap_col, tap_w = _padded_taps("down", m, s_it)
        c, o = _texel_lanes(s_it, self.n_caches)
        acc = mi.Color3f(0.0)
        for j in range(K):                                       # the taps of a row, unrolled
            col = dr.gather(mi.UInt32, tap_col, o * K + j)
            w = dr.gather(mi.Float, tap_w, o * K + j)
            src = dr.gather(mi.UInt32, sl.map_slot, c * (m * m) + col)
            acc = dr.fma(w, dr.gather(mi.Color3f, values, src, src < sl.n_slots), acc)
        return _rows_from_texels(acc, s_it, self.n_caches, add)

    def _resample(self, maps, in_size: int, out_size: int):
        if in_size == out_size:
            return maps
        if out_size > in_size:
            return apply_operator("up", maps, in_size, out_size, self.n_caches)
        # The box filter as straight-line code over padded taps (no loop of a data-dependent length per
        # lane): apply_operator's sums bit for bit.
        K, tap_col, tap_w = _padded_taps("down", in_size, out_size)
        c, k, o = _map_lanes(out_size, self.n_caches)
        base = (3 * c + k) * (in_size * in_size)
        acc = dr.zeros(mi.Float, 3 * out_size * out_size * self.n_caches)
        for j in range(K):                                       # the taps of a row, unrolled
            col = dr.gather(mi.UInt32, tap_col, o * K + j)
            acc = dr.fma(dr.gather(mi.Float, tap_w, o * K + j), dr.gather(mi.Float, maps, base + col), acc)
        return acc

    def pyramid(self, state: LumitexelState, *, include_raw: bool = True):
        """The pre-convolved levels of the lumitexels ``D + I`` (:class:`approx.preconvolve.Pyramid`).

        ``include_raw=False`` leaves out the raw ``N x N`` level, the alpha -> infinity limit (lookups then
        stop at the sharpest convolved level, see :func:`approx.preconvolve.level_plan`): what the
        translucent coupling's gathers use.
        """
        b, m = self.builder, self.bounce_size
        add_input = self._resample(state.indirect, m, b.input_size)
        addend = (state.indirect, m) if include_raw and b.input_size < self.size else None
        return b.build(state.direct, self.n_caches, add_input=add_input, raw_addend=addend,
                       include_raw=include_raw, raw_input=state.direct_input)

    def solve(self, materials, *, tolerance: float = 0.01, max_iterations: int = 32, initial=None,
              direct=None, direct_input=None, extrapolate: bool = True) -> LumitexelState:
        """Iterate ``L <- D + T L`` until the change is below ``tolerance`` of its scale (the rule below).

        Stopping rule. Let ``delta_t`` be the mean absolute change of the indirect term in iteration ``t``.

        - Cold start (``initial`` None): stop when ``delta_t < tolerance (|D| + |I_t|)`` (means over all
          texels): the change is small against the radiance itself.
        - Warm start (``initial``: the previous edit's converged solution): the remaining change is measured
          against *the edit's own change*, ``delta_1`` (the first step: what the edit changed in the indirect
          term after one propagation). Stop when ``delta_t < EDIT_TOLERANCE_FACTOR tolerance delta_1`` (20 %
          of the first step at the default 1 %) and the cold rule holds too (never less converged than a
          cold start), after at least two iterations (so the geometric tail below is extrapolated); or when
          ``delta_t < tolerance^2 (|D| + |I_t|)`` (nothing left to see: an edit that changed next to nothing
          stops at once). Measured against the radiance of everything alone, a small edit would stop after
          one step, its effect propagated by a single bounce.

        The error a linear fixed-point iteration leaves after stopping is about ``rho/(1 - rho) delta_t``;
        the extrapolation removes most of it, so 20 % of the edit's first step leaves a few per cent of the
        edit's change (``tests/test_prc.py`` checks warm against cold-started converged solves).

        Parameters
        ----------
        materials : approx.materials.MaterialTable
        tolerance : float
            See the rule above (default 0.01).
        extrapolate : bool
            Add the geometric tail of the series when stopping (default True): with successive changes
            ``delta_t = rho delta_{t-1}``, the iterations not run would add ``rho / (1 - rho)`` times the last
            change, ``I += rho/(1 - rho) (I_t - I_{t-1})`` (``rho`` measured from the last two changes, used
            when in (0, 0.95)). This is the Aitken extrapolation of a linear fixed-point iteration; in a
            closed diffuse sphere (``tests/test_lumitexel.py``) it removes most of the error the tolerance
            leaves.
        max_iterations : int
            Upper bound (default 32).
        initial : mi.Float, optional
            Starting indirect term (``bounce_size^2`` maps), e.g. the previous solution after an edit.
        direct : mi.Float, optional
            The direct term if already shaded.
        direct_input : mi.Float, optional
            :meth:`direct_input` of ``direct``, if already filtered.

        Returns
        -------
        LumitexelState
            ``changes``: ``delta_t`` over its scale, per iteration.
        """
        bb = self.bounce_builder
        d = self.direct(materials) if direct is None else direct
        m = self.bounce_size
        # The direct term at the final pyramid's convolution input, then at the iteration's coarser one.
        d_in = self.direct_input(d) if direct_input is None else direct_input
        x_d = self._resample(d_in, self.builder.input_size, bb.input_size)
        dr.eval(x_d)
        warm = initial is not None
        sl = self._slots
        i0 = initial if warm else dr.zeros(mi.Float, m * m * 3 * self.n_caches)
        state = LumitexelState(direct=d, indirect=i0, direct_input=d_in)
        if max_iterations <= 0:
            return state
        # The iteration runs on the query slots (the bounce records' values): the maps are a gather of them,
        # so means over the maps are slot sums weighted by how many texels read each slot, and the next
        # input is box-filtered straight from the slots (:meth:`_slots_to_input`).
        _, texels_per_slot = self._slot_layout()
        n_map = max(dr.width(i0), 1)
        mean_d = float(dr.mean(dr.abs(x_d))[0]) if dr.width(x_d) else 0.0
        # The previous solve's slot values when ``initial`` is its result, untouched since (its maps hold
        # exactly those values, so this is _slots_from_maps(initial) without the gather).
        last = self.__dict__.get("_last_solution")
        if warm and last is not None and last[0] is initial and last[1] == initial.index:
            s_cur = last[2]
        else:
            s_cur = self._slots_from_maps(initial) if warm else dr.zeros(mi.Color3f, sl.n_slots)
        self._last_solution = None
        x = self._slots_to_input(s_cur, x_d) if warm else x_d
        deltas, s_prev, plan = [], None, None
        for it in range(max_iterations):                  # iterations, not a loop over data
            pyr = bb.build(None, self.n_caches, add_input=x, include_raw=False)
            if plan is None:                              # the BRDF is fixed during the solve: one plan
                plan = self._slot_plan(pyr, materials)
            s_new = shade_plan(sl.pairs, pyr, plan)
            diff = s_new - s_cur
            # Both means' terms in the shading kernel itself, reduced, then read back (one wait per iteration).
            terms = (texels_per_slot * (dr.abs(diff.x) + dr.abs(diff.y) + dr.abs(diff.z)),
                     texels_per_slot * (dr.abs(s_new.x) + dr.abs(s_new.y) + dr.abs(s_new.z)))
            dr.eval(s_new, *terms)
            sums = tuple(dr.sum(t) for t in terms)
            dr.eval(*sums)
            delta, mean_i = (float(v[0]) / n_map for v in sums)
            level = mean_d + mean_i
            s_prev, s_cur = s_cur, s_new
            deltas.append(delta)
            state.iterations = it + 1
            if warm:
                scale = deltas[0]
                change = delta / scale if scale > 0 else 0.0
                done = ((it >= 1 and change < EDIT_TOLERANCE_FACTOR * tolerance and delta < tolerance * level)
                        or delta <= tolerance * tolerance * level)
            else:
                change = delta / level if level > 0 else 0.0
                done = change < tolerance
            state.changes.append(change)
            if done:
                state.converged = True
                break
            x = self._slots_to_input(s_cur, x_d)
        if extrapolate and len(deltas) >= 2 and deltas[-2] > 0:
            rho = deltas[-1] / deltas[-2]
            if 0.0 < rho < 0.95:
                s_cur = s_cur + dr.opaque(mi.Float, rho / (1.0 - rho)) * (s_cur - s_prev)   # data: no recompile
                state.extrapolation = rho / (1.0 - rho)
        state.indirect = slots_to_maps(s_cur, sl.map_slot, sl.n_slots, m, self.n_caches)
        dr.eval(state.indirect, s_cur)
        # Kept for the next warm start (12 bytes per bounce query slot).
        self._last_solution = (state.indirect, state.indirect.index, s_cur)
        return state

    def maps(self, state: LumitexelState):
        """The lumitexels ``D + I`` at ``N x N``, cache-major Float (``(3c + k) N^2 + o``; not evaluated).

        The indirect term is upsampled bilinearly from ``bounce_size``; texel ``o`` of compact texel ``t``
        is ``paraboloid_grid(N).traced[t]``, so hit record ``c T + t`` sees texel ``o`` of cache ``c``.
        """
        return state.direct + self._resample(state.indirect, self.bounce_size, self.size)

    def atlas(self, state: LumitexelState) -> np.ndarray:
        """The lumitexels ``D + I`` at ``N x N`` as NumPy ``(C, N, N, 3)``."""
        return maps_to_numpy(self.maps(state), self.size, self.n_caches)
