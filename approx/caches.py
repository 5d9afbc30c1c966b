"""Radiance caches: where they are (placement), which way they face, how far each one is valid.

A radiance cache is a surface point ``x_c`` with a normal ``n_c`` (the hemisphere its lumitexel covers) and a
validity radius ``r_c`` (the distance beyond which its splat weight is zero). :class:`CacheSet` holds them
as Dr.Jit arrays (with NumPy copies for the set-up code), and their local frames (``mi.Frame3f`` of the
normal, the frame of every lumitexel).

Placement (all deterministic from a seed)
-----------------------------------------
``poisson`` -- the seed report's choice: Poisson-disk samples over every surface of the scene. Candidates
  are drawn uniformly by area (``candidates_per_cache`` per cache, from ``Shape.sample_position``), then a
  maximal Poisson-disk subset is kept by *greedy elimination in random priority order* (a point survives
  if no higher-priority survivor lies within ``d``; computed in parallel rounds, Luby-style, which gives the
  sequential greedy result). Points whose normals differ by more than 60 degrees do not exclude each other,
  so both sides of a corner get caches. The conflicts are searched among each candidate's nearest
  neighbours (one k-d tree query, :func:`scaled_poisson_subset`); ``d`` starts from the jamming density of
  random sequential adsorption and takes secant steps on ``count ~ d^-2``, then the count is made exact by
  dropping the last-added survivors or adding the candidates farthest from every survivor. Cf. Yuksel 2015
  (sample elimination) and Bridson 2007.

``adaptive`` -- Poisson-disk with a density ``rho(x)`` per unit area, so that caches are few where indirect
  light is smooth and many where it changes fast (the seed names adaptive placement as the way past its
  bottleneck, Scherzer et al. 2012 section 6). ``rho`` is the product of three bounded factors, each >= 1:

  * geometry: ``(R_ref / R(x))^2`` clamped to ``[1, adaptive_range]``, where ``R`` is the harmonic mean
    distance to the geometry seen over the hemisphere (cosine-weighted rays). Ward et al. 1988 bound the
    irradiance's change over a step ``dx`` by ``dx / R`` (the split-sphere model) and give each record the
    radius ``a R``: spacing ~ ``R``, density ~ ``R^-2``; Krivanek et al. 2005 use the same for radiance
    records. ``R`` is pooled over the nearest pilots of the same surface and *neighbour-clamped*
    (``R_i <= R_j + |x_i - x_j|``, Krivanek et al. 2006) so that the spacing changes no faster than the
    distance; ``R_ref`` is the median ``R`` of the scene.
  * glossy receivers: ``1 + w_s (alpha - 1)`` clamped to ``[1, adaptive_glossy]``, ``w_s`` the glossy share
    of the albedo. A receiver with a Phong lobe of angular width ``sigma ~ alpha^-1/2`` reads the caches'
    finer levels; moving by ``dx`` turns the directions to geometry at ``R`` by ``dx / R``, which matters at
    the scale of ``sigma``, so the spacing shrinks as ``R sigma`` (Krivanek et al. 2005, the radiance
    cache's translational error) and the density grows as ``sigma^-2 ~ alpha`` (the cosine lobe, alpha 1,
    is the diffuse receiver's).
  * translucent objects: ``1 + (adaptive_translucent - 1) min(1, 2 F_t)``, ``F_t`` the cosine-weighted
    share of the hemisphere covered by translucent objects (the same rays). Their light comes from the
    dipole's spatially varying exitance and is gathered through the caches near them.

  Pilot points (one per cache, uniform by area) carry ``rho``; candidates are drawn per object at its
  largest ``rho`` and kept with probability ``rho / rho_cut``, so they follow ``rho``; the exclusion distance
  of each candidate is ``beta rho^-1/2``. The BRDF is the scene's at the cold start: an edit does not move
  the caches. ``scripts/bench_adaptive.py`` compares it with ``poisson`` at equal count and equal time.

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
within the radius of a few caches whatever the placement (the splat weight uses each cache's own radius):
under ``adaptive`` the zones shrink where caches crowd and widen where they thin out.

References
----------
.. [1] D. Scherzer, C. H. Nguyen, T. Ritschel, H.-P. Seidel, "Pre-convolved Radiance Caching", CGF 31(4),
   2012 (section 5: cache placement by Poisson-disk sampling; section 6: adaptive density as future work).
.. [2] H. Rehfeld, T. Zirr, C. Dachsbacher, "Clustered Pre-convolved Radiance Caching", EGPGV 2014.
.. [3] C. Yuksel, "Sample Elimination for Generating Poisson Disk Sample Sets", CGF 34(2), 2015.
.. [4] G. J. Ward, F. M. Rubinstein, R. D. Clear, "A Ray Tracing Solution for Diffuse Interreflection",
   SIGGRAPH 1988 (the split-sphere model: record radius ~ harmonic mean distance).
.. [5] J. Krivanek, P. Gautron, S. Pattanaik, K. Bouatouch, "Radiance Caching for Efficient Global
   Illumination Computation", IEEE TVCG 11(5), 2005.
.. [6] J. Krivanek, K. Bouatouch, S. Pattanaik, J. Zara, "Making Radiance and Irradiance Caching Practical:
   Adaptive Caching and Neighbor Clamping", EGSR 2006.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from matedit.core.settings import need_finite, need_int
from reference.media import translucent_shapes

from .surface import SurfacePoints

__all__ = ["CacheSet", "AdaptiveDensity", "surface_candidates", "scaled_poisson_subset", "poisson_disk_subset",
           "orient_normals", "adaptive_density", "adaptive_pilots", "place_poisson", "place_adaptive", "place_view", "place_caches",
           "validity_radius"]

#: Cosine below which two points' normals make them different surfaces for Poisson-disk exclusion.
_SAME_SURFACE_COS = 0.5
#: First guess of the area per survivor of a greedy Poisson-disk pass, in squared exclusion distances: 1.44 at
#: the jamming limit of random sequential adsorption (disk coverage 0.547); a finite candidate set stops short
#: of jamming, so the first secant step starts a little higher.
_AREA_PER_SAMPLE = 1.74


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

def surface_areas(scene_data) -> np.ndarray:
    """Area of every object that reflects (0 for the others, e.g. a translucent object's null boundary)."""
    reflects = scene_data.materials.reflects
    return np.array([float(np.asarray(s.surface_area()).reshape(-1)[0]) if reflects[i] else 0.0
                     for i, s in enumerate(scene_data.shapes)])


def surface_candidates(scene_data, count: int, rng: np.random.Generator, *, weights=None):
    """Points drawn uniformly by area over every reflecting surface of the scene (over object ``i`` with
    relative density ``weights[i]`` where given).

    Returns
    -------
    positions (K, 3), normals (K, 3), objects (K,) : numpy.ndarray
        Normals as the shape reports them (``PositionSample3f.n``).
    """
    areas = surface_areas(scene_data)
    if weights is not None:
        areas = areas * np.asarray(weights, dtype=np.float64)
    if areas.sum() <= 0:
        raise ValueError("the scene has no reflecting surface to place radiance caches on")
    counts = rng.multinomial(count, areas / areas.sum())
    pos, nor, obj = [], [], []
    for i, (shape, k) in enumerate(zip(scene_data.shapes, counts)):   # a loop over objects
        if k == 0:
            continue
        uv = rng.random((2, k), dtype=np.float64).astype(np.float32)
        ps = shape.sample_position(0.0, mi.Point2f(uv[0], uv[1]))
        zeros = dr.zeros(mi.Float, int(k))
        p = mi.Point3f(ps.p.x + zeros, ps.p.y + zeros, ps.p.z + zeros)
        n = mi.Vector3f(ps.n.x + zeros, ps.n.y + zeros, ps.n.z + zeros)
        dr.eval(p, n)                                       # one kernel for both
        pos.append(np.asarray(p, dtype=np.float64).T)
        nor.append(np.asarray(n, dtype=np.float64).T)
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


def _knn(points: np.ndarray, k: int):
    """The ``k`` nearest other points of every point: distances (K, k) and indices (K, k)."""
    k = min(k, points.shape[0] - 1)
    d, j = cKDTree(points).query(points, k=k + 1, workers=-1)
    return np.atleast_2d(d)[:, 1:], np.atleast_2d(j)[:, 1:]


def _mis(n: int, i: np.ndarray, j: np.ndarray, priority: np.ndarray) -> np.ndarray:
    """Greedy maximal independent set of the graph with edges ``(i, j)`` in decreasing ``priority``.

    The same parallel rounds as :func:`_greedy_mis` (Luby-style, equal to the sequential greedy pass), with
    the edge list shrunk to the edges between undecided nodes every round.
    """
    state = np.zeros(n, dtype=np.int8)                      # 0 undecided, 1 kept, 2 removed
    while True:
        live = (state[i] == 0) & (state[j] == 0)
        i, j = i[live], j[live]
        und = state == 0
        if i.size == 0:
            state[und] = 1
            break
        beaten = np.zeros(n, dtype=bool)                    # has an undecided neighbour of higher priority
        hi = priority[i] > priority[j]
        beaten[j[hi]] = True
        beaten[i[~hi]] = True
        join = und & ~beaten
        state[join] = 1
        state[j[join[i]]] = 2                               # neighbours of a joined node have lower priority
        state[i[join[j]]] = 2
    return state == 1


def scaled_poisson_subset(points: np.ndarray, target: int, rng: np.random.Generator, *, scale=None,
                          compatible=None, neighbours: int = 32, steps: int = 4) -> tuple[np.ndarray, float]:
    """Indices of exactly ``target`` points forming a Poisson-disk subset of ``points`` (K, D), with an
    exclusion distance that may vary from point to point.

    Two candidates ``i, j`` exclude each other when ``|x_i - x_j| < beta (s_i + s_j) / 2`` (``s`` =
    ``scale``, 1 by default) and ``compatible(i, j)``. Survivors are the greedy maximal subset in a random
    priority order (sample elimination, Yuksel 2015), computed on the ``neighbours``-nearest-neighbour graph
    of the candidates: candidates drawn with density ``~ s^-2`` have about the same number of candidates
    within their exclusion distance everywhere, so a fixed neighbour count finds (almost) every conflict, and
    one k-d tree query serves every step. ``beta`` starts from the jamming density of random sequential
    adsorption (a disk of diameter ``beta s`` covers 0.547 of the plane at saturation, i.e.
    ``1.44 (beta s)^2`` per sample) and takes secant steps on ``count ~ beta^-2``; the count is then made
    exact by dropping the last-added survivors or adding the candidates farthest (in units of ``s``) from
    every survivor.

    Returns
    -------
    indices : numpy.ndarray of int (target,), sorted
    beta : float
        The exclusion distance in units of ``scale``.
    """
    k = points.shape[0]
    if target >= k:
        return np.arange(k), 0.0
    s = np.ones(k) if scale is None else np.asarray(scale, dtype=np.float64)
    priority = rng.permutation(k).astype(np.int32)
    d, nb = _knn(points, neighbours)
    nb = nb.astype(np.int32)
    ratio = d if scale is None else d / (0.5 * (s[:, None] + s[nb]))
    # Scaled area per candidate from the distance to the farthest listed neighbour (k of them in pi d_k^2).
    dk = d[:, -1] / s
    area = float(np.sum(np.pi * dk[np.isfinite(dk)] ** 2) / d.shape[1])
    dim = points.shape[1]
    beta0 = beta = (area / (_AREA_PER_SAMPLE * target)) ** 0.5 if dim > 1 else area / target
    # Only pairs that can conflict within the secant's reach (beta within a factor 1.5 of its first guess) are
    # kept and tested for compatibility.
    ok = ratio < 1.5 * beta0
    rows = np.broadcast_to(np.arange(k, dtype=np.int32)[:, None], nb.shape)[ok]
    cols, ratio = nb[ok], ratio[ok]
    if compatible is not None:
        ok = compatible(rows, cols)
        rows, cols, ratio = rows[ok], cols[ok], ratio[ok]
    best = None
    for _ in range(steps):
        sel = ratio < beta
        kept = _mis(k, rows[sel], cols[sel], priority)
        count = int(kept.sum())
        if best is None or abs(count - target) < abs(best[1] - target):
            best = (kept, count, beta)
        if abs(count - target) <= 0.02 * target:
            break
        beta = float(np.clip(beta * (count / target) ** 0.5, beta0 / 1.5, beta0 * 1.5))   # count ~ beta^-2
    kept, count, beta = best
    idx = np.flatnonzero(kept)
    if count > target:
        # Drop the lowest-priority survivors (the last the greedy pass added).
        idx = idx[np.argsort(-priority[idx], kind="stable")[:target]]
    elif count < target:
        rest = np.flatnonzero(~kept)
        dist, _ = cKDTree(points[idx]).query(points[rest], workers=-1)
        extra = rest[np.argsort(-dist / s[rest], kind="stable")[:target - count]]
        idx = np.concatenate([idx, extra])
    return np.sort(idx), float(beta)


def poisson_disk_subset(points: np.ndarray, target: int, rng: np.random.Generator, *, compatible=None,
                        neighbours: int = 32, steps: int = 4) -> tuple[np.ndarray, float]:
    """Indices of exactly ``target`` points forming a uniform Poisson-disk subset of ``points`` (K, D)
    (:func:`scaled_poisson_subset` with one exclusion distance); returns ``(indices, radius)``.

    ``compatible(i, j) -> bool array`` says which candidate pairs may exclude each other (default all).
    """
    return scaled_poisson_subset(points, target, rng, compatible=compatible, neighbours=neighbours, steps=steps)


def validity_radius(positions: np.ndarray, normals: np.ndarray, *, overlap: float, neighbours: int) -> np.ndarray:
    """``overlap`` times the distance to the ``neighbours``-th nearest cache with a compatible normal."""
    c = positions.shape[0]
    k = min(c, 4 * neighbours + 1)
    d, idx = cKDTree(positions).query(positions, k=k, workers=-1)
    d, idx = np.atleast_2d(d).reshape(c, -1)[:, 1:], np.atleast_2d(idx).reshape(c, -1)[:, 1:]
    nearest = d[:, 0] if d.shape[1] else np.zeros(c)
    ok = np.einsum("ij,ikj->ik", normals, normals[np.minimum(idx, c - 1)]) > _SAME_SURFACE_COS
    d = np.where(ok & np.isfinite(d), d, np.inf)
    d.sort(axis=1)
    m = min(neighbours, d.shape[1]) - 1
    spacing = d[:, m] if m >= 0 else np.full(c, np.inf)
    # A cache without enough compatible neighbours (a small isolated surface) uses its nearest at all.
    spacing = np.where(np.isfinite(spacing), spacing, nearest)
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
    idx, _ = _surface_subset(pos, nor, count, rng, candidates_per_cache=candidates_per_cache)
    normals = orient_normals(scene_data, pos[idx], nor[idx])
    radii = validity_radius(pos[idx], normals, overlap=overlap, neighbours=spacing_neighbours)
    return CacheSet.from_numpy(pos[idx], normals, radii, obj[idx], placement="poisson", seed=seed)


@dataclass
class AdaptiveDensity:
    """The terms of the adaptive cache density at some surface points (see the module docstring).

    Attributes
    ----------
    harmonic_distance : numpy.ndarray (P,)
        ``R``: harmonic mean distance to the geometry seen over the oriented hemisphere (cosine-weighted
        rays, pooled with the nearest points of the same surface, neighbour-clamped); ``inf`` where every
        ray escapes.
    glossy_weight : numpy.ndarray (P,)
        ``w_s = Y(ks) / (Y(kd) + Y(ks))``, the glossy share of the receiver's albedo (``Y`` = luminance).
    alpha : numpy.ndarray (P,)
        The receiver's Phong exponent.
    translucent_fraction : numpy.ndarray (P,)
        ``F_t``: the cosine-weighted fraction of the hemisphere covered by translucent objects.
    geometry, glossy, translucent : numpy.ndarray (P,)
        The three factors (each >= 1).
    density : numpy.ndarray (P,)
        Their product: the relative cache density per unit area.
    """
    harmonic_distance: np.ndarray
    glossy_weight: np.ndarray
    alpha: np.ndarray
    translucent_fraction: np.ndarray
    geometry: np.ndarray
    glossy: np.ndarray
    translucent: np.ndarray
    density: np.ndarray


_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def _cosine_directions(normals: np.ndarray, rays: int, rng: np.random.Generator) -> np.ndarray:
    """``rays`` stratified cosine-weighted directions about each normal: (P, rays, 3)."""
    p = normals.shape[0]
    m = int(np.ceil(np.sqrt(rays)))
    cell = np.arange(rays)
    u = (np.stack([cell % m, (cell // m) % m], axis=1)[None] + rng.random((p, rays, 2))) / m
    r, phi = np.sqrt(u[..., 0]), 2.0 * np.pi * u[..., 1]
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u[..., 0]))], axis=-1)
    # Orthonormal basis of each normal (Duff et al. 2017).
    n = normals
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    s = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    t = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return local[..., :1] * s[:, None] + local[..., 1:2] * t[:, None] + local[..., 2:] * n[:, None]


def _receiver_brdf(scene_data, positions: np.ndarray, normals: np.ndarray, objects: np.ndarray):
    """Luminance of kd and ks and the Phong exponent at surface points (textures evaluated), from a short
    probe ray onto each point; the object's table values where the probe misses."""
    table = scene_data.materials
    p = mi.Point3f(np.ascontiguousarray(positions.T, dtype=np.float32))
    n = mi.Vector3f(np.ascontiguousarray(normals.T, dtype=np.float32))
    eps = 1e-4 * (1.0 + float(np.abs(positions).max(initial=0.0)))
    ray = mi.Ray3f(o=p + eps * n, d=-n, maxt=4.0 * eps, time=0.0, wavelengths=[])
    si = scene_data.scene.ray_intersect(ray)
    pts = SurfacePoints.from_interaction(si, scene_data)
    kd, ks, alpha = table.resolve(pts)
    hit = np.asarray(pts.valid, dtype=bool) & (np.asarray(pts.object_id, dtype=np.int64) == objects)
    obj = mi.UInt32(np.asarray(objects, dtype=np.uint32))
    kd0, ks0 = dr.gather(mi.Color3f, table.kd, obj), dr.gather(mi.Color3f, table.ks, obj)
    a0 = dr.gather(mi.Float, table.alpha, obj)
    pick = (lambda x, y: np.where(hit[:, None], np.asarray(x, dtype=np.float64).T, np.asarray(y, dtype=np.float64).T))
    kd, ks = pick(kd, kd0), pick(ks, ks0)
    alpha = np.where(hit, np.asarray(alpha, dtype=np.float64), np.asarray(a0, dtype=np.float64))
    return kd @ _LUMINANCE, ks @ _LUMINANCE, alpha


def adaptive_density(scene_data, positions: np.ndarray, normals: np.ndarray, objects: np.ndarray, *,
                     rays: int = 16, geometry_range: float = 3.0, glossy_max: float = 1.5,
                     translucent_max: float = 2.0, seed: int = 0, pool: int = 8) -> AdaptiveDensity:
    """The relative cache density at surface points (oriented normals), the criterion of ``adaptive``
    placement (module docstring): ``rho = rho_geometry * rho_glossy * rho_translucent``.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    positions, normals : numpy.ndarray (P, 3)
        Points and the normals of the side their caches will face (:func:`orient_normals`).
    objects : numpy.ndarray (P,)
    rays : int
        Hemisphere rays per point (pooled over the ``pool`` nearest points of the same surface).
    geometry_range, glossy_max, translucent_max : float
        Bounds of the three factors (each from 1 to its bound).
    seed : int
    """
    rng = np.random.default_rng([seed, 0xAD, 1])
    pcount = positions.shape[0]
    dirs = _cosine_directions(normals, rays, rng).reshape(-1, 3)
    eps = 1e-4 * (1.0 + float(np.abs(positions).max(initial=0.0)))
    org = np.repeat(positions + eps * normals, rays, axis=0)
    ray = mi.Ray3f(o=mi.Point3f(np.ascontiguousarray(org.T, dtype=np.float32)),
                   d=mi.Vector3f(np.ascontiguousarray(dirs.T, dtype=np.float32)), time=0.0, wavelengths=[])
    pi = scene_data.scene.ray_intersect_preliminary(ray)
    valid = pi.is_valid()
    hit_obj = np.asarray(scene_data.object_ids(pi.shape, valid), dtype=np.int64).reshape(pcount, rays)
    t = np.asarray(dr.select(valid, pi.t, dr.inf), dtype=np.float64).reshape(pcount, rays)
    inv = np.where(np.isfinite(t) & (t > 0), 1.0 / np.maximum(t, eps), 0.0).mean(axis=1)
    translucent_ids = np.array(translucent_shapes(scene_data.shapes), dtype=np.int64)
    frac = np.isin(hit_obj, translucent_ids).mean(axis=1) if translucent_ids.size else np.zeros(pcount)
    # Pool with the nearest points of the same surface (more rays per estimate), then clamp by the
    # neighbours: R_i <= R_j + |x_i - x_j| (Krivanek et al. 2006, neighbour clamping).
    d, nb = _knn(positions, pool)
    same = (np.einsum("ij,ikj->ik", normals, normals[nb]) > _SAME_SURFACE_COS) & (objects[nb] == objects[:, None])
    same &= np.isfinite(d)
    w = same.astype(np.float64)
    inv = (inv + (w * inv[nb]).sum(axis=1)) / (1.0 + w.sum(axis=1))
    frac = (frac + (w * frac[nb]).sum(axis=1)) / (1.0 + w.sum(axis=1))
    with np.errstate(divide="ignore"):
        radius = np.where(inv > 0, 1.0 / inv, np.inf)
    radius = np.minimum(radius, np.where(same, radius[nb] + d, np.inf).min(axis=1, initial=np.inf))
    finite = radius[np.isfinite(radius)]
    ref = float(np.median(finite)) if finite.size else 1.0
    geometry = (ref / np.clip(radius, ref / np.sqrt(geometry_range), ref)) ** 2
    kd, ks, alpha = _receiver_brdf(scene_data, positions, normals, objects)
    w_s = np.where(kd + ks > 0, ks / np.maximum(kd + ks, 1e-12), 0.0)
    glossy = np.clip(1.0 + w_s * (alpha - 1.0), 1.0, glossy_max)
    translucent = 1.0 + (translucent_max - 1.0) * np.minimum(1.0, 2.0 * frac)
    return AdaptiveDensity(harmonic_distance=radius, glossy_weight=w_s, alpha=alpha, translucent_fraction=frac,
                           geometry=geometry, glossy=glossy, translucent=translucent,
                           density=geometry * glossy * translucent)


def adaptive_pilots(scene_data, count: int, rng: np.random.Generator, *, seed: int = 0, **terms):
    """The pilot points of ``adaptive`` placement: ``max(count, 64)`` points uniform by area, oriented
    (:func:`orient_normals`), with their :func:`adaptive_density` (keyword arguments ``terms``).

    Returns
    -------
    positions, normals, objects : numpy.ndarray
    density : AdaptiveDensity
    """
    pos, nor, obj = surface_candidates(scene_data, max(count, 64), rng)
    nor = orient_normals(scene_data, pos, nor)
    return pos, nor, obj, adaptive_density(scene_data, pos, nor, obj, seed=seed, **terms)


def _check_adaptive(count, rays, geometry_range, glossy_max, translucent_max, candidates_per_cache):
    need_int(count, "caches", 8, 1_000_000, "use e.g. --caches 12000")
    need_int(rays, "adaptive_rays", 1, 256, "use e.g. 16")
    need_int(candidates_per_cache, "candidates_per_cache", 1, 64, "use e.g. 8")
    for name, v in (("adaptive_range", geometry_range), ("adaptive_glossy", glossy_max),
                    ("adaptive_translucent", translucent_max)):
        need_finite(v, name, "use a bound from 1 (off) to 64, e.g. 4", lo=1.0, hi=64.0)


def place_adaptive(scene_data, count: int, *, seed: int = 0, candidates_per_cache: int = 8, overlap: float = 2.0,
                   spacing_neighbours: int = 3, rays: int = 16, geometry_range: float = 3.0,
                   glossy_max: float = 1.5, translucent_max: float = 2.0,
                   max_oversampling: float = 16.0) -> CacheSet:
    """``count`` caches with the density of :func:`adaptive_density` (see the module docstring).

    Pilot points (one per cache, uniform by area, oriented) carry the density; candidates are drawn uniform
    by area and kept with probability ``rho / rho_cut`` (``rho`` of the nearest pilot on the same object), so
    their density follows ``rho`` up to ``max_oversampling`` times the mean; the Poisson-disk exclusion
    distance of each candidate is ``beta rho^-1/2`` (:func:`scaled_poisson_subset`), and the validity radius
    follows the local spacing (:func:`validity_radius`), so zones still overlap where the density changes.

    Parameters
    ----------
    rays, geometry_range, glossy_max, translucent_max
        As :func:`adaptive_density` (``PRCSettings.adaptive_*``).
    max_oversampling : float
        Bound on the candidate draws, in multiples of ``candidates_per_cache * count``.

    Raises
    ------
    UserError
        For a count or bound outside its range.
    """
    _check_adaptive(count, rays, geometry_range, glossy_max, translucent_max, candidates_per_cache)
    rng = np.random.default_rng([seed, 0xAD])
    ppos, _, pobj, terms = adaptive_pilots(scene_data, count, rng, rays=rays, geometry_range=geometry_range,
                                           glossy_max=glossy_max, translucent_max=translucent_max, seed=seed)
    rho = terms.density
    # Candidates: drawn per object with density rho_cut (its pilots' largest rho, at most max_oversampling
    # times their mean), each kept with probability rho / rho_cut, so kept candidates follow rho.
    n_obj = len(scene_data.shapes)
    total = np.bincount(pobj, weights=rho, minlength=n_obj)
    npil = np.bincount(pobj, minlength=n_obj)
    mean = np.where(npil > 0, total / np.maximum(npil, 1), 1.0)
    peak = np.zeros(n_obj)
    np.maximum.at(peak, pobj, rho)
    cut = np.where(npil > 0, np.minimum(peak, max_oversampling * mean), 1.0)
    areas = surface_areas(scene_data)
    want = max(count * candidates_per_cache, count + 16)
    draws = int(np.ceil(want * np.sum(areas * cut) / max(np.sum(areas * mean), 1e-30)))
    pos, nor, obj = surface_candidates(scene_data, draws, rng, weights=cut)
    # The density of each candidate: its nearest pilot on the same object (else its nearest pilot).
    _, near = cKDTree(ppos).query(pos, k=min(4, len(ppos)), workers=-1)
    near = np.atleast_2d(near.T).T if near.ndim == 1 else near
    same = pobj[near] == obj[:, None]
    first = np.where(same.any(axis=1), np.argmax(same, axis=1), 0)
    rho_c = rho[near[np.arange(len(pos)), first]]
    keep = rng.random(len(pos)) < rho_c / cut[obj]
    if keep.sum() < count + 16:                             # a degenerate field: keep every draw
        keep[:] = True
    pos, nor, obj, rho_c = pos[keep], nor[keep], obj[keep], rho_c[keep]
    idx, _ = _surface_subset(pos, nor, count, rng, scale=rho_c ** -0.5, candidates_per_cache=candidates_per_cache)
    normals = orient_normals(scene_data, pos[idx], nor[idx])
    radii = validity_radius(pos[idx], normals, overlap=overlap, neighbours=spacing_neighbours)
    return CacheSet.from_numpy(pos[idx], normals, radii, obj[idx], placement="adaptive", seed=seed)


def _neighbours(candidates_per_cache: int) -> int:
    """Neighbours of the conflict graph: about 1.5 times the candidates expected within the exclusion
    distance (``pi candidates_per_cache / 1.74`` for the first guess of :func:`scaled_poisson_subset`)."""
    return int(min(48, 3 * candidates_per_cache + 2))


def _surface_subset(pos, nor, count, rng, *, scale=None, candidates_per_cache=8):
    # Candidates in the k-d tree's leaf order: neighbours lie near each other in memory, which makes the
    # neighbour queries and the gathers of the conflict graph cache-friendly.
    order = cKDTree(pos).indices
    n32 = nor[order].astype(np.float32)

    def compatible(a, b):
        return np.einsum("ij,ij->i", n32[a], n32[b]) > _SAME_SURFACE_COS
    idx, beta = scaled_poisson_subset(pos[order], count, rng, scale=None if scale is None else scale[order],
                                      compatible=compatible, neighbours=_neighbours(candidates_per_cache))
    return np.sort(order[idx]), beta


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
        idx, _ = poisson_disk_subset(xy, n_view, rng, compatible=compatible,
                                     neighbours=_neighbours(candidates_per_cache))
        parts_p.append(p[cand][idx])
        parts_n.append(nf[idx])
        parts_o.append(obj[cand][idx])
    if n_world > 0:
        wpos, wnor, wobj = surface_candidates(scene_data, max(n_world * candidates_per_cache, n_world + 16), rng)
        widx, _ = _surface_subset(wpos, wnor, n_world, rng, candidates_per_cache=candidates_per_cache)
        parts_p.append(wpos[widx])
        parts_n.append(orient_normals(scene_data, wpos[widx], wnor[widx]))
        parts_o.append(wobj[widx])
    positions, normals, objects = np.concatenate(parts_p), np.concatenate(parts_n), np.concatenate(parts_o)
    radii = validity_radius(positions, normals, overlap=overlap, neighbours=spacing_neighbours)
    return CacheSet.from_numpy(positions, normals, radii, objects, placement="view", seed=seed)


def place_caches(scene_data, count: int, *, method: str = "view", gbuffer=None, seed: int = 0,
                 **kwargs) -> CacheSet:
    """Place ``count`` caches with ``method`` (``poisson``, ``adaptive`` or ``view``; ``view`` needs the
    G-buffer). Keyword arguments not used by the method (``PRCSettings.placement_options``) are ignored."""
    if method == "poisson":
        keys = ("candidates_per_cache", "overlap", "spacing_neighbours")
        return place_poisson(scene_data, count, seed=seed, **{k: v for k, v in kwargs.items() if k in keys})
    if method == "adaptive":
        keys = ("candidates_per_cache", "overlap", "spacing_neighbours", "rays", "geometry_range", "glossy_max",
                "translucent_max")
        return place_adaptive(scene_data, count, seed=seed, **{k: v for k, v in kwargs.items() if k in keys})
    if method == "view":
        if gbuffer is None:
            raise ValueError("view-adapted placement needs the G-buffer")
        keys = ("view_fraction", "candidates_per_cache", "overlap", "spacing_neighbours")
        return place_view(scene_data, gbuffer, count, seed=seed, **{k: v for k, v in kwargs.items() if k in keys})
    raise ValueError(f"unknown cache placement '{method}' (use poisson, adaptive or view)")
