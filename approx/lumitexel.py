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
caches (Scherzer et al. 2012, section 4.5); it stops when the mean absolute change of the lumitexels is
below ``tolerance`` (default 1 %) of their mean radiance, so the ``indirect`` stage gathers every bounce,
not one.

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
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from reference.phong import phong_lobes, reflect

from .direct import light_samples
from .paraboloid import paraboloid_grid
from .preconvolve import PyramidBuilder, apply_operator, level_plan
from .splat import CachePairs, lookup_coords, neighbour_pairs, shade_pairs
from .surface import SurfacePoints

__all__ = ["HitRecords", "trace_hit_records", "footprint_variance", "widened_exponent", "to_maps", "maps_to_numpy", "LumitexelState", "Lumitexels"]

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

    Notes
    -----
    :class:`Lumitexels` drops ``points.ng``, ``points.uv`` and ``distance`` of its full-resolution records
    once they are set up (replaced by width-1 zeros): only re-shading reads them afterwards.
    """
    size: int
    n_caches: int
    points: SurfacePoints
    wo: object
    normal: object
    distance: object

    @property
    def count(self) -> int:
        return dr.width(self.wo)


def _cat(parts):
    """Concatenate the lanes of flat or nested (Vector3f, Color3f, ...) Dr.Jit arrays."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    if dr.depth_v(first) > 1:
        return type(first)(*[dr.concat([p[i] for p in parts]) for i in range(len(first))])
    return dr.concat(parts)


def trace_hit_records(scene_data, caches, size: int) -> HitRecords:
    """Trace every texel of every cache's ``size x size`` map once (evaluated).

    The ray of texel ``t`` leaves ``x_c + eps n_c`` (``eps = 1e-4 (1 + |x_c|_inf)``) along the texel's mean
    direction in the cache's frame. Traced in chunks of at most 2^21 rays.
    """
    grid = paraboloid_grid(size)
    C, T = caches.count, grid.traced_count
    dirs = grid.direction[grid.traced].astype(np.float32)
    d_local = mi.Vector3f(np.ascontiguousarray(dirs.T))
    dr.make_opaque(d_local)
    total = C * T
    fields = {k: [] for k in ("p", "n", "ng", "uv", "object_id", "valid", "kd", "ks", "alpha")}
    wo_parts, nf_parts, dist_parts = [], [], []
    for start in range(0, total, _TRACE_CHUNK):          # chunks of lanes (memory), not a loop over caches
        count = min(_TRACE_CHUNK, total - start)
        lane = start + dr.arange(mi.UInt32, count)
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
        dr.eval(pts, wo, nf, dist)
        for k in fields:
            fields[k].append(getattr(pts, k))
        wo_parts.append(wo)
        nf_parts.append(nf)
        dist_parts.append(dist)
    points = SurfacePoints(**{k: _cat(v) for k, v in fields.items()})
    return HitRecords(size=size, n_caches=C, points=points, wo=_cat(wo_parts), normal=_cat(nf_parts),
                      distance=_cat(dist_parts))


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


def slots_to_maps(values, map_slot, n_slots: int, size: int, n_caches: int):
    """Per-slot Color3f values to square maps (as :func:`to_maps`), texel ``c M^2 + o`` reading slot
    ``map_slot[c M^2 + o]`` (``n_slots``: no record there, radiance 0)."""
    c, k, o = _map_lanes(size, n_caches)
    src = dr.gather(mi.UInt32, map_slot, c * (size * size) + o)
    return _gather_channel(values, src, k, src < n_slots)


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
        self.builder = PyramidBuilder(self.size, levels, rank=rank)
        # The iteration's pyramid: its own, coarser plan (see :meth:`solve`).
        s_it = int(min(iteration_input, self.builder.input_size, self.bounce_size))
        self.bounce_builder = PyramidBuilder(self.bounce_size, level_plan(self.bounce_size, input_size=s_it, ratio=4.0,
                                                                            sharp_blur=0.0), interpolation="log")
        self.records = trace_hit_records(scene_data, caches, self.size)
        self.light = light_samples(self.records.points, self.records.wo, scene_data.lights, visibility)
        dr.eval(self.light)
        if self.bounce_size == self.size:
            self.bounce_records = self.records
        else:
            self.bounce_records = trace_hit_records(scene_data, caches, self.bounce_size)
        self.footprint = footprint_variance(self.records)
        self.bounce_footprint = (self.footprint if self.bounce_records is self.records
                                 else footprint_variance(self.bounce_records))
        # What re-shading the direct term reads of each light, BRDF aside: E V (zero where light and cache
        # lie on opposite sides, approx.direct's test) and cos_r = wo . R(wi). 4 floats per light instead of 7.
        n, wo = self.records.points.n, self.records.wo
        self.light_terms = []
        for wi, e, v in zip(self.light.wi, self.light.irradiance, self.light.visibility):
            term = (e * v, dr.dot(wo, reflect(wi, n)))
            dr.eval(term)
            self.light_terms.append(term)
        del self.light
        if self.bounce_records is not self.records:
            # The fine records are only re-shaded from here on: drop what shading does not read (geometric
            # and facing normals, UVs, distance), and without textures the scene's own BRDF parameters,
            # which are then the material table's per-object values (gathered when shading): nearly half of
            # their memory (``peak_rss_gib`` of ``scripts/bench_prc.py --sections speed`` at 60,000 caches).
            pts = self.records.points
            pts.ng, pts.uv = mi.Vector3f(0.0), mi.Point2f(0.0)
            self.records.distance = mi.Float(0.0)
            self.records.normal = mi.Vector3f(0.0)
            table = scene_data.materials
            if not table.textured.any():
                pts.kd = dr.gather(mi.Color3f, table.base_kd, pts.object_id, pts.valid)
                pts.ks = dr.gather(mi.Color3f, table.base_ks, pts.object_id, pts.valid)
                pts.alpha = dr.select(pts.valid, dr.gather(mi.Float, table.base_alpha, pts.object_id, pts.valid), 1.0)
        self.pairs = self._bounce_pairs(neighbours, weight, max_normal_deg)
        self._slots = self._slot_data()

    @property
    def n_caches(self) -> int:
        return self.caches.count

    def _bounce_pairs(self, k: int, weight: str, max_normal_deg: float) -> CachePairs:
        """(record, cache) pairs for the hit records' indirect light, zero weights dropped.

        Query slots are the valid records sorted by their best cache, so that consecutive lanes read the
        same caches' maps (the pyramid gathers are the cost of re-shading).
        """
        rec = self.bounce_records
        valid = np.asarray(rec.points.valid, dtype=bool)
        q = np.flatnonzero(valid)
        p = np.asarray(rec.points.p, dtype=np.float64).T[q]
        n = np.asarray(rec.normal, dtype=np.float64).T[q]
        cache, w = neighbour_pairs(self.caches, p, n, weight=weight, max_normal_deg=max_normal_deg, k=k)
        keep = w > 0.0                                        # (Q, k)
        if q.size == 0:
            # No lumitexel ray hit a surface (e.g. a lone plane): one zero-weight pair on record 0 keeps every
            # array non-empty; the indirect light it carries is 0, as it should be.
            q = np.zeros(1, dtype=np.int64)
            cache, w = np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1))
            keep = np.ones((1, 1), dtype=bool)
        # Query slots in the order of their best cache: consecutive lanes read the same caches' maps.
        slot_order = np.argsort(cache[:, 0], kind="stable")
        records = q[slot_order]
        slot_of = np.empty(q.size, dtype=np.int64)
        slot_of[slot_order] = np.arange(q.size)
        slot = np.broadcast_to(slot_of[:, None], keep.shape)[keep]
        rec_of_pair = np.broadcast_to(q[:, None], keep.shape)[keep]
        c_np, w_np = cache[keep], w[keep]
        r_j = mi.UInt32(rec_of_pair.astype(np.uint32))
        c_j = mi.UInt32(c_np.astype(np.uint32))
        nq = dr.gather(mi.Vector3f, rec.normal, r_j)
        woq = dr.gather(mi.Vector3f, rec.wo, r_j)
        u_n, v_n, u_r, v_r = lookup_coords(self.caches, c_j, nq, woq)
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

    def direct(self, materials):
        """One-bounce lumitexels: the hit points' direct light, ``N x N`` maps (evaluated)."""
        rec = self.records
        kd, ks, alpha = materials.resolve(rec.points)
        alpha = widened_exponent(alpha, self.footprint)
        radiance = mi.Color3f(0.0)
        # approx.direct.shade_direct with the footprint-widened exponent (same maths: reference.phong; the
        # same-side test is folded into the stored E V).
        for e, cos_r in self.light_terms:
            diffuse, specular = phong_lobes(alpha, cos_r)
            radiance += (kd * diffuse + ks * specular) * e
        radiance = dr.select(rec.points.valid, radiance, mi.Color3f(0.0))
        dr.eval(radiance)                                     # once, not once per channel of to_maps
        out = to_maps(radiance, self.size, self.n_caches)
        dr.eval(out)
        return out

    def indirect_at_hits(self, pyramid, materials):
        """The bounce records' indirect light from ``pyramid``, ``bounce_size^2`` maps (evaluated)."""
        sl = self._slots
        kd, ks, alpha = materials.resolve(sl.points)
        alpha = widened_exponent(alpha, sl.footprint)
        radiance = shade_pairs(sl.pairs, pyramid, kd, ks, alpha, sl.cos_o, valid=sl.points.valid)
        dr.eval(radiance)
        out = slots_to_maps(radiance, sl.map_slot, sl.n_slots, self.bounce_size, self.n_caches)
        dr.eval(out)
        return out

    def _resample(self, maps, in_size: int, out_size: int):
        if in_size == out_size:
            return maps
        kind = "up" if out_size > in_size else "down"
        out = apply_operator(kind, maps, in_size, out_size, self.n_caches)
        return out

    def pyramid(self, state: LumitexelState, *, include_raw: bool = True):
        """The pre-convolved levels of the lumitexels ``D + I`` (:class:`approx.preconvolve.Pyramid`).

        ``include_raw=False`` leaves out the raw ``N x N`` level (lookups then stop at the convolution
        input's raw level): what the iteration uses.
        """
        b, m = self.builder, self.bounce_size
        add_input = self._resample(state.indirect, m, b.input_size)
        addend = (state.indirect, m) if include_raw and b.input_size < self.size else None
        return b.build(state.direct, self.n_caches, add_input=add_input, raw_addend=addend,
                       include_raw=include_raw, raw_input=state.direct_input)

    def solve(self, materials, *, tolerance: float = 0.01, max_iterations: int = 32, initial=None,
              direct=None, extrapolate: bool = True) -> LumitexelState:
        """Iterate ``L <- D + T L`` until the relative change is below ``tolerance`` (module docstring).

        Parameters
        ----------
        materials : approx.materials.MaterialTable
        tolerance : float
            Stop when the mean absolute change of the indirect term is below this fraction of the mean
            radiance ``|D| + |I|`` (default 0.01).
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

        Returns
        -------
        LumitexelState
        """
        bb = self.bounce_builder
        d = self.direct(materials) if direct is None else direct
        m = self.bounce_size
        # The direct term at the final pyramid's convolution input, then at the iteration's coarser one.
        d_in = self.builder.convolution_input(d, self.n_caches)
        dr.eval(d_in)
        x_d = self._resample(d_in, self.builder.input_size, bb.input_size)
        dr.eval(x_d)
        i_cur = initial if initial is not None else dr.zeros(mi.Float, m * m * 3 * self.n_caches)
        state = LumitexelState(direct=d, indirect=i_cur, direct_input=d_in)
        if max_iterations <= 0:
            return state
        mean_d = float(dr.mean(dr.abs(x_d))[0]) if dr.width(x_d) else 0.0
        deltas, step = [], None
        for it in range(max_iterations):                  # iterations, not a loop over data
            x = x_d + self._resample(i_cur, m, bb.input_size)
            pyr = bb.build(None, self.n_caches, add_input=x, include_raw=False)
            i_new = self.indirect_at_hits(pyr, materials)
            step = i_new - i_cur
            delta = float(dr.mean(dr.abs(step))[0])
            level = mean_d + float(dr.mean(dr.abs(i_new))[0])
            change = delta / level if level > 0 else 0.0
            i_cur = i_new
            deltas.append(delta)
            state.changes.append(change)
            state.iterations = it + 1
            if change < tolerance:
                state.converged = True
                break
        if extrapolate and len(deltas) >= 2 and deltas[-2] > 0:
            rho = deltas[-1] / deltas[-2]
            if 0.0 < rho < 0.95:
                i_cur = i_cur + dr.opaque(mi.Float, rho / (1.0 - rho)) * step   # data: no recompile
                state.extrapolation = rho / (1.0 - rho)
        state.indirect = i_cur
        dr.eval(state.indirect)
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
