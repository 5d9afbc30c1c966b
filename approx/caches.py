"""Radiance caches: where they are (placement), which way they face, how far each one is valid.

A radiance cache is a surface point ``x_c`` with a normal ``n_c`` (the hemisphere its lumitexel covers) and a
validity radius ``r_c`` (the distance beyond which its splat weight is zero). :class:`CacheSet` holds them
as Dr.Jit arrays (with NumPy copies for the set-up code), and their local frames (``mi.Frame3f`` of the
normal, the frame of every lumitexel).

Placement (both deterministic from a seed)
------------------------------------------
``poisson`` -- the seed report's choice: Poisson-disk samples over every surface of the scene. Candidates
  are drawn uniformly by area (``candidates_per_cache`` per cache, from ``Shape.sample_position``), then a
  maximal Poisson-disk subset is kept by *greedy elimination in random priority order* (a point survives
  if no higher-priority survivor lies within ``d``; computed in parallel rounds, Luby-style, which gives the
  sequential greedy result). Points whose normals differ by more than 60 degrees do not exclude each other,
  so both sides of a corner get caches. ``d`` is solved for the target count (secant steps on
  ``count ~ d^-2``), then the count is made exact by dropping the last-added survivors or adding the
  candidates farthest from every survivor. Cf. Yuksel 2015 (sample elimination) and Bridson 2007.

``view`` -- adapted to the fixed view, after Clustered PRC (Rehfeld et al. 2014), who place caches where the
  G-buffer's pixels need them: ``view_fraction`` of the caches are a Poisson-disk subset of the camera's
  *visible surface samples* in screen space (distance in pixels; samples on different surfaces -- normals
  more than 30 degrees apart or depths more than 5 % apart -- do not exclude each other, so silhouettes and
  creases get caches on both sides), and the rest are ``poisson`` caches over all surfaces, for what the
  lumitexels see off screen. The bundled scenes' cameras see almost every surface, and there
  screen-uniform caches thin out where the lumitexels' hit points need them, so ``poisson`` is the default
  (:class:`approx.settings.PRCSettings`); ``scripts/bench_prc.py --sections compare`` measures both
  placements at equal cache count.

Orientation
-----------
Surfaces are two-sided, and a cache covers one hemisphere. :func:`orient_normals` turns each cache towards the
side from which the camera or the lights are visible (one shadow ray per side and viewpoint): the inside of
a room, the outside of an object, the inside of a closed sphere lit from its centre. A point seen from
neither side keeps the shape's normal. ``view`` caches on visible samples face the camera.

Validity radius
---------------
``r_c = overlap * s_c`` with ``s_c`` the cache's local spacing: the distance to its ``spacing_neighbours``-th
nearest cache (normals within 60 degrees). Adaptive to the local density, so every surface point lies
within the radius of a few caches whatever the placement.

References
----------
.. [1] D. Scherzer, C. H. Nguyen, T. Ritschel, H.-P. Seidel, "Pre-convolved Radiance Caching", CGF 31(4),
   2012 (section 5: cache placement by Poisson-disk sampling).
.. [2] H. Rehfeld, T. Zirr, C. Dachsbacher, "Clustered Pre-convolved Radiance Caching", EGPGV 2014.
.. [3] C. Yuksel, "Sample Elimination for Generating Poisson Disk Sample Sets", CGF 34(2), 2015.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["CacheSet", "surface_candidates", "poisson_disk_subset", "orient_normals", "place_poisson",
           "place_view", "place_caches", "validity_radius"]

#: Cosine below which two points' normals make them different surfaces for Poisson-disk exclusion.
_SAME_SURFACE_COS = 0.5


@dataclass
class CacheSet:
    """Radiance caches (one lane each).

    Attributes
    ----------
    p : mi.Point3f
        Positions (on surfaces).
    n : mi.Vector3f
        Unit normals: the axis of each lumitexel's hemisphere.
    s, t : mi.Vector3f
        Tangents: ``mi.Frame3f(n)``; a lumitexel's local direction ``d`` is ``d.x s + d.y t + d.z n``.
    radius : mi.Float
        Validity radius ``r_c`` (world units).
    object_id : mi.UInt32
        Object each cache lies on.
    positions, normals, radii, objects : numpy.ndarray
        The same, in NumPy (C, 3), (C, 3), (C,), (C,).
    placement : str
        ``poisson`` or ``view``.
    seed : int
    """
    p: object
    n: object
    s: object
    t: object
    radius: object
    object_id: object
    positions: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    objects: np.ndarray
    placement: str
    seed: int

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])

    @classmethod
    def from_numpy(cls, positions, normals, radii, objects, *, placement: str, seed: int) -> "CacheSet":
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        normals = np.asarray(normals, dtype=np.float64)
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
        p = mi.Point3f(np.ascontiguousarray(positions.T, dtype=np.float32))
        n = mi.Vector3f(np.ascontiguousarray(normals.T, dtype=np.float32))
        frame = mi.Frame3f(n)
        s, t = mi.Vector3f(frame.s), mi.Vector3f(frame.t)
        radius = mi.Float(np.asarray(radii, dtype=np.float32))
        object_id = mi.UInt32(np.asarray(objects, dtype=np.uint32))
        dr.make_opaque(p, n, s, t, radius, object_id)
        return cls(p=p, n=n, s=s, t=t, radius=radius, object_id=object_id, positions=positions,
                   normals=normals, radii=np.asarray(radii, dtype=np.float64),
                   objects=np.asarray(objects, dtype=np.int64), placement=placement, seed=int(seed))

    def to_local(self, cache, d, active=True):
        """Direction(s) ``d`` (world) in the frames of caches ``cache`` (UInt32 per lane)."""
        s = dr.gather(mi.Vector3f, self.s, cache, active)
        t = dr.gather(mi.Vector3f, self.t, cache, active)
        n = dr.gather(mi.Vector3f, self.n, cache, active)
        return mi.Vector3f(dr.dot(d, s), dr.dot(d, t), dr.dot(d, n))

    def frames_numpy(self):
        """(s, t, n) as NumPy (C, 3) each."""
        return (np.asarray(self.s, dtype=np.float64).T, np.asarray(self.t, dtype=np.float64).T,
                np.asarray(self.n, dtype=np.float64).T)


# ---------------------------------------------------------------------------------------------------
#  Candidates and Poisson-disk subsets
# ---------------------------------------------------------------------------------------------------

def surface_candidates(scene_data, count: int, rng: np.random.Generator):
    """Points drawn uniformly by area over every reflecting surface of the scene.

    Returns
    -------
    positions (K, 3), normals (K, 3), objects (K,) : numpy.ndarray
        Normals as the shape reports them (``PositionSample3f.n``).
    """
    shapes = scene_data.shapes
    reflects = scene_data.materials.reflects
    areas = np.array([float(np.asarray(s.surface_area()).reshape(-1)[0]) if reflects[i] else 0.0
                      for i, s in enumerate(shapes)])
    if areas.sum() <= 0:
        raise ValueError("the scene has no reflecting surface to place radiance caches on")
    counts = rng.multinomial(count, areas / areas.sum())
    pos, nor, obj = [], [], []
    for i, (shape, k) in enumerate(zip(shapes, counts)):   # a loop over objects
        if k == 0:
            continue
        uv = rng.random((2, k), dtype=np.float64).astype(np.float32)
        ps = shape.sample_position(0.0, mi.Point2f(uv[0], uv[1]))
        zeros = dr.zeros(mi.Float, int(k))
        p = np.asarray(mi.Point3f(ps.p.x + zeros, ps.p.y + zeros, ps.p.z + zeros), dtype=np.float64).T
        n = np.asarray(mi.Vector3f(ps.n.x + zeros, ps.n.y + zeros, ps.n.z + zeros), dtype=np.float64).T
        pos.append(p)
        nor.append(n)
        obj.append(np.full(int(k), i, dtype=np.int64))
    positions, normals = np.concatenate(pos), np.concatenate(nor)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    ok = np.isfinite(positions).all(axis=1) & np.isfinite(normals).all(axis=1)
    return positions[ok], normals[ok], np.concatenate(obj)[ok]


def _greedy_mis(n: int, pairs: np.ndarray, priority: np.ndarray) -> np.ndarray:
    """Greedy maximal independent set in priority order (highest first), computed in parallel rounds.

    A node joins when it has the highest priority among its undecided neighbours; its undecided
    neighbours leave. The result equals the sequential greedy pass over nodes sorted by priority.
    """
    state = np.zeros(n, dtype=np.int8)                      # 0 undecided, 1 kept, 2 removed
    i, j = pairs[:, 0], pairs[:, 1]
    while True:
        und = state == 0
        if not und.any():
            break
        live = und[i] & und[j]
        li, lj = i[live], j[live]
        beaten = np.zeros(n, dtype=bool)                    # has an undecided neighbour of higher priority
        hi_i = priority[li] > priority[lj]
        beaten[lj[hi_i]] = True
        beaten[li[~hi_i]] = True
        join = und & ~beaten
        state[join] = 1
        # Undecided neighbours of the joined leave.
        drop = np.zeros(n, dtype=bool)
        drop[lj[join[li]]] = True
        drop[li[join[lj]]] = True
        state[(state == 0) & drop] = 2
    return state == 1


def _conflict_pairs(points: np.ndarray, radius: float, compatible) -> np.ndarray:
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    if pairs.size == 0:
        return pairs.reshape(0, 2)
    return pairs if compatible is None else pairs[compatible(pairs[:, 0], pairs[:, 1])]


def greedy_poisson(points: np.ndarray, radius: float, priority: np.ndarray, *, compatible=None) -> np.ndarray:
    """Boolean mask of the greedy (by decreasing ``priority``) maximal subset of ``points`` whose pairwise
    distances are >= ``radius`` (only pairs ``compatible(i, j)`` conflict, if given): Poisson-disk sample
    elimination shared by the radiance caches and the translucent irradiance samples."""
    return _greedy_mis(len(points), _conflict_pairs(points, radius, compatible), priority)


def poisson_disk_subset(points: np.ndarray, target: int, rng: np.random.Generator, *, compatible=None,
                        radius0: float | None = None, steps: int = 4) -> tuple[np.ndarray, float]:
    """Indices of exactly ``target`` points forming a Poisson-disk subset of ``points`` (K, D).

    Parameters
    ----------
    points : numpy.ndarray (K, D)
        Candidate points (K > target).
    target : int
    rng : numpy.random.Generator
        Supplies the random priority order.
    compatible : callable, optional
        ``compatible(i, j) -> bool array``: which candidate pairs may exclude each other (default all).
    radius0 : float, optional
        First guess of the exclusion distance.
    steps : int
        Secant steps on the distance (default 4).

    Returns
    -------
    indices : numpy.ndarray of int (target,)
    radius : float
        The exclusion distance used.
    """
    k = points.shape[0]
    if target >= k:
        return np.arange(k), 0.0
    compatible = compatible or (lambda a, b: np.ones(a.shape, dtype=bool))
    priority = rng.permutation(k).astype(np.int64)
    span = np.ptp(points, axis=0)
    extent = float(np.prod(span[span > 0])) if np.any(span > 0) else 1.0
    dim = max(1, int(np.count_nonzero(span > 0)))
    radius = radius0 or (0.7 * extent / target) ** (1.0 / dim)
    best = None
    for _ in range(steps):
        kept = _greedy_mis(k, _conflict_pairs(points, radius, compatible), priority)
        count = int(kept.sum())
        if best is None or abs(count - target) < abs(best[1] - target):
            best = (kept, count, radius)
        if count == target or abs(count - target) <= 0.005 * target:
            break
        radius *= (count / target) ** (1.0 / 2.0)            # count ~ radius^-2 on surfaces
    kept, count, radius = best
    idx = np.flatnonzero(kept)
    if count > target:
        # Drop the lowest-priority survivors (the last the greedy pass added).
        idx = idx[np.argsort(-priority[idx], kind="stable")[:target]]
    elif count < target:
        rest = np.flatnonzero(~kept)
        d, _ = cKDTree(points[idx]).query(points[rest])
        extra = rest[np.argsort(-d, kind="stable")[:target - count]]
        idx = np.concatenate([idx, extra])
    return np.sort(idx), float(radius)


def validity_radius(positions: np.ndarray, normals: np.ndarray, *, overlap: float, neighbours: int) -> np.ndarray:
    """``overlap`` times the distance to the ``neighbours``-th nearest cache with a compatible normal."""
    c = positions.shape[0]
    k = min(c, 4 * neighbours + 1)
    d, idx = cKDTree(positions).query(positions, k=k)
    d, idx = np.atleast_2d(d)[:, 1:], np.atleast_2d(idx)[:, 1:]
    ok = np.einsum("ij,ikj->ik", normals, normals[np.minimum(idx, c - 1)]) > _SAME_SURFACE_COS
    d = np.where(ok & np.isfinite(d), d, np.inf)
    d.sort(axis=1)
    m = min(neighbours, d.shape[1]) - 1
    spacing = d[:, m] if m >= 0 else np.full(c, np.inf)
    # A cache without enough compatible neighbours (a small isolated surface) uses its nearest at all.
    fallback = np.atleast_2d(cKDTree(positions).query(positions, k=min(c, 2))[0])[:, -1]
    spacing = np.where(np.isfinite(spacing), spacing, fallback)
    spacing = np.where(spacing > 0, spacing, np.median(spacing[spacing > 0]) if np.any(spacing > 0) else 1.0)
    return overlap * spacing


def orient_normals(scene_data, positions: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Flip normals towards the side from which more of {camera, lights} are visible (ties: unchanged)."""
    if positions.shape[0] == 0:
        return normals
    views = [scene_data.camera_position()] + [np.asarray(l.position, dtype=np.float64) for l in scene_data.lights]
    p = mi.Point3f(np.ascontiguousarray(positions.T, dtype=np.float32))
    n = mi.Vector3f(np.ascontiguousarray(normals.T, dtype=np.float32))
    eps = 1e-4 * (1.0 + dr.max(dr.abs(p)))
    score = dr.zeros(mi.Int32, positions.shape[0])
    for view in views:                                     # the camera and each light (a handful)
        target = mi.Point3f(*[float(x) for x in view])
        to = target - p
        side = dr.dot(to, n)
        for sign in (1.0, -1.0):
            facing = sign * side > 0.0
            o = p + (sign * eps) * n
            d = target - o
            ray = mi.Ray3f(o=o, d=dr.normalize(d), maxt=dr.norm(d) * (1.0 - 1e-4), time=0.0, wavelengths=[])
            seen = facing & ~scene_data.scene.ray_test(ray, facing)
            score += dr.select(seen, 1 if sign > 0 else -1, 0)
    flip = np.asarray(score) < 0
    return np.where(flip[:, None], -normals, normals)


def place_poisson(scene_data, count: int, *, seed: int = 0, candidates_per_cache: int = 8,
                  overlap: float = 2.0, spacing_neighbours: int = 3) -> CacheSet:
    """``count`` Poisson-disk caches over every surface (see module docstring)."""
    rng = np.random.default_rng([seed, 0x9C])
    pos, nor, obj = surface_candidates(scene_data, max(count * candidates_per_cache, count + 16), rng)
    idx, _ = _surface_subset(pos, nor, count, rng)
    normals = orient_normals(scene_data, pos[idx], nor[idx])
    radii = validity_radius(pos[idx], normals, overlap=overlap, neighbours=spacing_neighbours)
    return CacheSet.from_numpy(pos[idx], normals, radii, obj[idx], placement="poisson", seed=seed)


def _surface_subset(pos, nor, count, rng):
    def compatible(a, b):
        return np.einsum("ij,ij->i", nor[a], nor[b]) > _SAME_SURFACE_COS
    return poisson_disk_subset(pos, count, rng, compatible=compatible)


def place_view(scene_data, gbuffer, count: int, *, seed: int = 0, view_fraction: float = 0.75,
               candidates_per_cache: int = 8, overlap: float = 2.0, spacing_neighbours: int = 3) -> CacheSet:
    """Caches adapted to the fixed view (Clustered PRC style; see module docstring).

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    gbuffer : approx.gbuffer.GBuffer
        The camera's samples; their visible points are the candidates.
    count : int
    view_fraction : float
        Share of the caches placed on visible samples (default 0.75); the rest are ``poisson``.
    """
    rng = np.random.default_rng([seed, 0x71E])
    n_view = int(round(count * view_fraction))
    n_world = count - n_view
    pts = gbuffer.points
    valid = np.asarray(pts.valid, dtype=bool)
    p = np.asarray(pts.p, dtype=np.float64).T
    n = np.asarray(pts.n, dtype=np.float64).T
    wo = np.asarray(gbuffer.wo, dtype=np.float64).T
    obj = np.asarray(pts.object_id, dtype=np.int64)
    reflects = scene_data.materials.reflects
    ok = valid & reflects[np.minimum(obj, len(reflects) - 1)] & np.isfinite(p).all(axis=1)
    sel = np.flatnonzero(ok)
    if sel.size < n_view:
        n_view, n_world = sel.size, count - sel.size
    # Candidates: a random subset of the visible samples.
    k = min(sel.size, max(n_view * candidates_per_cache, n_view + 16))
    cand = np.sort(rng.choice(sel, size=k, replace=False)) if k < sel.size else sel
    spp, width = gbuffer.spp, gbuffer.width
    pixel = cand // spp
    sub = cand % spp
    m = int(round(np.sqrt(spp)))
    xy = np.stack([pixel % width + ((sub % m) + 0.5) / m, pixel // width + ((sub // m) + 0.5) / m], axis=1)
    cam = scene_data.camera_position()
    depth = np.linalg.norm(p[cand] - cam, axis=1)
    nf = np.where((np.einsum("ij,ij->i", n[cand], wo[cand]) < 0)[:, None], -n[cand], n[cand])

    def compatible(a, b):
        same_n = np.einsum("ij,ij->i", nf[a], nf[b]) > 0.866
        same_z = np.abs(depth[a] - depth[b]) < 0.05 * np.minimum(depth[a], depth[b])
        return same_n & same_z

    parts_p, parts_n, parts_o = [], [], []
    if n_view > 0:
        idx, _ = poisson_disk_subset(xy, n_view, rng, compatible=compatible)
        parts_p.append(p[cand][idx])
        parts_n.append(nf[idx])
        parts_o.append(obj[cand][idx])
    if n_world > 0:
        wpos, wnor, wobj = surface_candidates(scene_data, max(n_world * candidates_per_cache, n_world + 16), rng)
        widx, _ = _surface_subset(wpos, wnor, n_world, rng)
        parts_p.append(wpos[widx])
        parts_n.append(orient_normals(scene_data, wpos[widx], wnor[widx]))
        parts_o.append(wobj[widx])
    positions, normals, objects = np.concatenate(parts_p), np.concatenate(parts_n), np.concatenate(parts_o)
    radii = validity_radius(positions, normals, overlap=overlap, neighbours=spacing_neighbours)
    return CacheSet.from_numpy(positions, normals, radii, objects, placement="view", seed=seed)


def place_caches(scene_data, count: int, *, method: str = "view", gbuffer=None, seed: int = 0,
                 **kwargs) -> CacheSet:
    """Place ``count`` caches with ``method`` (``poisson`` or ``view``; ``view`` needs the G-buffer)."""
    if method == "poisson":
        kwargs.pop("view_fraction", None)
        return place_poisson(scene_data, count, seed=seed, **kwargs)
    if method == "view":
        if gbuffer is None:
            raise ValueError("view-adapted placement needs the G-buffer")
        return place_view(scene_data, gbuffer, count, seed=seed, **kwargs)
    raise ValueError(f"unknown cache placement '{method}' (use poisson or view)")
