"""Irradiance samples on translucent objects: where light enters, and how much.

The dipole integral ``Lo(xo) = int R(|xo - xi|) E(xi) dA(xi)`` (:mod:`approx.dipole`) is a sum over points
``xi`` spread over the object's surface, each standing for a patch of area ``A_i`` (Jensen & Buhler 2002;
Chen et al. 2012 call them irradiance samples).

**Placement** (:func:`poisson_disk_samples`, once per object, on the host): a Poisson-disk set with minimum
distance ``spacing`` (Euclidean, in 3D), deterministic from a seed. Candidates are drawn uniformly by area
with the shape's own ``sample_position`` (meshes and analytic closed shapes alike); each gets a random
priority, and the candidates that have the highest priority among their not yet decided neighbours within
``spacing`` are accepted, their neighbours rejected, until none is left undecided. This parallel greedy
maximal independent set (Luby 1986) accepts exactly what sequential dart throwing in priority order would,
in ``O(log n)`` vectorised rounds. Every candidate then gives its share ``area / n_candidates`` to its
nearest accepted sample: ``A_i`` is the sample's Voronoi area, estimated. The spacing is tied to the
medium: by default one mean free path (``1 / max(sigma_t)``), the scale of the profile's peak
(``z_r = 1 / sigma_t'``), Jensen & Buhler's criterion. Normals are oriented outwards (their divergence
sum ``sum (p . n) A = 3 V`` must be positive).

**Irradiance** (:func:`direct_irradiance`, per frame, vectorised Dr.Jit): with eta = 1 every photon that
reaches the surface enters (no Fresnel), so ``E_i = sum_l E_perp,l max(0, n . wi_l) V_l(xi)`` with ``V`` the
shadow-map visibility (or any ``visibility(light_index, p, ng, active)`` callable, e.g. exact rays). Indirect
light is added by the caller: from the radiance caches of :mod:`approx.prc` where they exist, or from
:func:`traced_indirect_irradiance`, a one-bounce gather (stand-in and check).

**Indirect irradiance from the radiance caches** (:class:`CacheIrradiance`, set up once per view, shaded per
frame with no ray traced). The caches lie on the Phong surfaces only (a ``null`` boundary reflects nothing,
:mod:`approx.caches`), so at the samples themselves no cache is near with a matching normal. Two ways:
- ``gather`` (default): a final gather through the caches. ``rays`` cosine-distributed rays per sample are
  traced once (the directions of :func:`traced_indirect_irradiance`); at each hit ``y`` on a Phong surface
  the outgoing radiance towards the sample is the one the fast path gives every pixel,
  ``Lo(y) = direct(y) + L_ind(y)`` -- direct light through the shadow maps (:func:`approx.direct.shade_direct`)
  and the caches' pre-convolved light (:func:`approx.splat.shade_pairs` over the hit's best caches,
  :func:`approx.splat.neighbour_pairs`) -- and ``E_ind = pi / K sum_k Lo(y_k)``: every bounce, as the caches
  hold it, re-shaded after a BRDF edit like the lumitexels' hit records.
- ``lookup``: the cosine level of the samples' best caches at the samples' own positions and normals,
  ``E_ind = pi P_1(n)`` (one lookup per pair, no ray): what the caches give a point of a Phong surface there.
  Caches farther than their validity radius, or facing elsewhere, are used as the fill of
  :func:`~approx.splat.neighbour_pairs` (nearest with ``n . n_c > 0`` among ``search``): a cache on the
  floor beside the object stands for the object's top. Cheap, and biased (``scripts/bench_translucent.py``
  measures both).

References
----------
.. [1] H. W. Jensen, J. Buhler, "A rapid hierarchical rendering technique for translucent materials",
   SIGGRAPH 2002 (irradiance samples, spacing below the mean free path).
.. [2] G. Chen, P. Peers, J. Zhang, X. Tong, "Real-time rendering of deformable heterogeneous translucent
   objects using multiresolution splatting", The Visual Computer 28, 2012.
.. [3] M. Luby, "A simple parallel algorithm for the maximal independent set problem", SIAM J. Comput.
   15(4), 1986.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from reference.lights import incident_light, scene_lights
from reference.media import translucent_shapes
from reference.visibility import exact_visibility

from .caches import greedy_poisson
from .direct import light_samples, shade_direct
from .splat import CachePairs, lookup_coords, neighbour_pairs, shade_pairs
from .surface import SurfacePoints

__all__ = [
    "SamplePatches",
    "IrradianceSamples",
    "poisson_disk_samples",
    "direct_light_terms",
    "direct_irradiance",
    "traced_indirect_irradiance",
    "exact_visibility_fn",
    "cache_pairs",
    "CacheIrradiance",
]


@dataclass
class SamplePatches:
    """Poisson-disk samples of one shape, on the host (NumPy).

    Attributes
    ----------
    p, n : ndarray (N, 3)
        Positions and outward unit normals.
    area : ndarray (N,)
        Patch area of each sample (they sum to the shape's surface area).
    spacing : float
        Minimum distance between samples.
    """
    p: np.ndarray
    n: np.ndarray
    area: np.ndarray
    spacing: float

    @property
    def count(self) -> int:
        return len(self.area)


def _candidates(shape, count: int, rng) -> tuple[np.ndarray, np.ndarray]:
    u = rng.random((2, count)).astype(np.float32)
    ps = shape.sample_position(0.0, mi.Point2f(u[0], u[1]))
    p = np.asarray(ps.p).astype(np.float64).T       # one copy out of Dr.Jit, then widened (the same values)
    n = np.asarray(ps.n).astype(np.float64).T
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(n), axis=1) & (norm[:, 0] > 0.5)
    return p[ok], n[ok] / norm[ok]


def poisson_disk_samples(shape, spacing: float, *, seed: int = 0, candidates_per_sample: int = 8,
                         area_points_per_sample: int = 64, max_samples: int = 2_000_000) -> SamplePatches:
    """Poisson-disk irradiance samples on a closed shape (module docstring).

    Parameters
    ----------
    shape : mi.Shape
        A closed shape (mesh or analytic), in world space.
    spacing : float
        Minimum distance between samples (> 0).
    seed : int
        Seed of the candidates and priorities (same seed, same samples).
    candidates_per_sample : int
        Candidates drawn per expected sample (default 8; more gives a denser, more maximal set).
    area_points_per_sample : int
        Uniform points per sample for the patch areas (default 64: about 12 % noise per area).
    max_samples : int
        Refuse (ValueError) a spacing that would need more samples than this.

    Returns
    -------
    SamplePatches
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"the sample spacing must be a finite number > 0, got {spacing}.")
    area = float(np.asarray(shape.surface_area()).reshape(-1)[0])
    # Random sequential adsorption jams at about 1.44 s^2 per sample (disk coverage 0.547).
    expected = area / (1.44 * spacing * spacing)
    if expected > max_samples:
        raise ValueError(f"spacing {spacing:.3g} on a surface of area {area:.3g} needs about "
                         f"{expected:.0f} samples (> {max_samples}); use a larger spacing.")
    rng = np.random.default_rng(np.random.PCG64(seed))
    p, n = _candidates(shape, max(64, int(candidates_per_sample * expected)), rng)
    chosen = np.flatnonzero(greedy_poisson(p, spacing, rng.permutation(len(p))))
    sp, sn = p[chosen], n[chosen]
    # Voronoi areas, estimated by the nearest sample of many more uniform points (relative noise
    # 1 / sqrt(area_points_per_sample)).
    q, _ = _candidates(shape, area_points_per_sample * len(chosen), rng)
    _, nearest = cKDTree(sp).query(q, workers=-1)     # every core: the same nearest samples
    share = np.bincount(nearest, minlength=len(chosen)).astype(np.float64) * (area / len(q))
    if np.sum(np.einsum("ij,ij->i", sp - sp.mean(axis=0), sn) * share) < 0.0:
        sn = -sn                                # inward winding: flip to outward
    return SamplePatches(p=sp, n=sn, area=share, spacing=float(spacing))


@dataclass
class IrradianceSamples:
    """Irradiance samples of all translucent objects, concatenated, as Dr.Jit arrays (one lane each).

    Attributes
    ----------
    p : mi.Point3f
    n : mi.Vector3f
        Outward unit normals.
    area : mi.Float
    object_id : mi.UInt32
        Object id (index in ``scene.shapes()``) of each sample.
    offsets : list of int
        Samples of translucent object ``k`` are lanes ``offsets[k]:offsets[k + 1]``.
    objects : list of int
        Object id of each translucent object, in order.
    host : list of SamplePatches
        The host copies, per translucent object.
    """
    p: mi.Point3f
    n: mi.Vector3f
    area: mi.Float
    object_id: mi.UInt32
    offsets: list
    objects: list
    host: list

    @property
    def count(self) -> int:
        return int(self.offsets[-1])

    @classmethod
    def from_patches(cls, objects: list, patches: list) -> "IrradianceSamples":
        p = np.concatenate([x.p for x in patches]) if patches else np.zeros((0, 3))
        n = np.concatenate([x.n for x in patches]) if patches else np.zeros((0, 3))
        a = np.concatenate([x.area for x in patches]) if patches else np.zeros(0)
        ids = np.concatenate([np.full(x.count, o, dtype=np.uint32) for o, x in zip(objects, patches)]) \
            if patches else np.zeros(0, dtype=np.uint32)
        offsets = [0]
        for x in patches:
            offsets.append(offsets[-1] + x.count)
        f32 = lambda v: np.ascontiguousarray(v.T, dtype=np.float32)  # noqa: E731
        out = cls(p=mi.Point3f(f32(p)), n=mi.Vector3f(f32(n)), area=mi.Float(a.astype(np.float32)),
                  object_id=mi.UInt32(ids), offsets=offsets, objects=list(objects), host=list(patches))
        dr.make_opaque(out.p, out.n, out.area, out.object_id)
        return out


def exact_visibility_fn(scene):
    """A ``visibility(light_index, p, ng, active)`` callable from exact shadow rays (no shadow maps)."""
    lights = scene_lights(scene)

    def visibility(index, p, ng, active=True):
        return exact_visibility(scene, lights[index], p, ng, active)
    return visibility


def direct_light_terms(samples: IrradianceSamples, lights, visibility) -> list:
    """Per delta light: ``(E_l, cos_l)``, the irradiance it brings into each sample and the cosine of its
    direction with the sample's normal (not evaluated).

    ``E_l = E_perp,l max(0, n . wi_l) V_l``; zero where the light is behind the surface, outside a spot's cone,
    or not finite (a light on the surface). The cosine lets the translucent stage weight each light by the
    medium's reflectance at that incidence (:func:`approx.dipole.incidence_weight`).

    Parameters
    ----------
    samples : IrradianceSamples
    lights : list of reference.lights.PointLight or SpotLight
    visibility : callable
        ``visibility(light_index, p, ng, active) -> mi.Float`` (or per channel ``mi.Color3f``:
        ``ShadowAtlas.visibility``, or :func:`exact_visibility_fn`).
    """
    terms = []
    for index, light in enumerate(lights):
        wi, dist, e_perp = incident_light(light, samples.p)
        cos_i = dr.dot(samples.n, wi)
        e = e_perp * dr.maximum(cos_i, 0.0)
        ok = (cos_i > 0.0) & (dist > 0.0) & dr.isfinite(e.x) & dr.isfinite(e.y) & dr.isfinite(e.z)
        v = visibility(index, samples.p, samples.n, ok)
        terms.append((dr.select(ok, e * v, mi.Color3f(0.0)), dr.clip(cos_i, 0.0, 1.0)))
    return terms


def direct_irradiance(samples: IrradianceSamples, lights, visibility) -> "mi.Color3f":
    """Irradiance entering each sample from the delta lights (not evaluated): the sum of
    :func:`direct_light_terms`."""
    E = mi.Color3f(0.0)
    for e, _ in direct_light_terms(samples, lights, visibility):
        E += e
    return E


def _fibonacci_cosine_directions(count: int, seed: int) -> np.ndarray:
    """``count`` cosine-distributed directions around +z (spherical Fibonacci, rotated by the seed)."""
    k = np.arange(count) + 0.5
    rng = np.random.default_rng(seed)
    u = (k / count + rng.random()) % 1.0
    phi = 2.0 * np.pi * ((k * 0.6180339887498949 + rng.random()) % 1.0)
    r = np.sqrt(u)
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - u, 0.0))], axis=1)


def _gather_rays(samples: IrradianceSamples, rays: int, seed: int):
    """``rays`` cosine-distributed rays leaving every sample outwards (lane ``s rays + k``).

    The same spherical-Fibonacci directions in every sample's frame, rotated about the normal by a
    per-sample angle from the seed (decorrelates neighbours; deterministic).
    """
    n_s = samples.count
    dirs = _fibonacci_cosine_directions(rays, seed)
    lane = dr.arange(mi.UInt32, n_s * rays)
    s_idx, k_idx = lane // rays, lane % rays
    local = mi.Vector3f(dr.gather(mi.Float, mi.Float(dirs[:, 0].astype(np.float32)), k_idx),
                        dr.gather(mi.Float, mi.Float(dirs[:, 1].astype(np.float32)), k_idx),
                        dr.gather(mi.Float, mi.Float(dirs[:, 2].astype(np.float32)), k_idx))
    angle = mi.Float(mi.PCG32(size=n_s, initstate=seed, initseq=dr.arange(mi.UInt64, n_s)).next_float32())
    angle = dr.gather(mi.Float, angle, s_idx) * (2.0 * math.pi)
    ca, sa = dr.cos(angle), dr.sin(angle)
    local = mi.Vector3f(ca * local.x - sa * local.y, sa * local.x + ca * local.y, local.z)
    p = dr.gather(mi.Point3f, samples.p, s_idx)
    n = dr.gather(mi.Vector3f, samples.n, s_idx)
    d = mi.Frame3f(n).to_world(local)
    it = dr.zeros(mi.Interaction3f, n_s * rays)
    it.p, it.n = p, mi.Normal3f(n)
    return it.spawn_ray(d)


def traced_indirect_irradiance(scene_data, samples: IrradianceSamples, visibility, *, rays: int = 32,
                               seed: int = 0, integrator=None) -> "mi.Color3f":
    """One-bounce indirect irradiance at the samples, gathered by tracing (a stand-in for the caches).

    ``E_ind(xi) = pi / K sum_k Lo(hit_k, -d_k)``: ``K`` cosine-distributed rays leave each sample outwards;
    where one hits a Phong surface, ``Lo`` is that surface's direct Phong reflection of the lights
    (visibility from ``visibility``) towards the sample. Rays that hit a translucent object or escape add
    nothing (the object's own light is transported by the diffusion profile). Deterministic from ``seed``
    (the same directions in every sample's frame, rotated by a per-sample angle from the seed).

    With ``integrator`` (a Mitsuba integrator, e.g. ``volpath``), ``Lo`` is instead that integrator's
    path-traced radiance along the ray (every bounce; one path per ray): the ground-truth incident light,
    used to measure the profile apart from the irradiance.

    Returns
    -------
    mi.Color3f
        Evaluated, one value per sample.
    """
    n_s = samples.count
    if n_s == 0:
        return mi.Color3f(0.0)
    ray = _gather_rays(samples, rays, seed)
    si = scene_data.scene.ray_intersect(ray)
    hit = si.is_valid()
    # Light of translucent objects (their own, or another's) is not gathered here.
    oid = scene_data.object_ids(si.shape, hit)
    translucent = np.zeros(len(scene_data.shapes) + 1, dtype=bool)     # + the miss id
    translucent[translucent_shapes(scene_data.shapes)] = True
    is_tr = dr.gather(mi.Bool, mi.Bool(translucent), dr.minimum(oid, len(translucent) - 1), hit)
    hit &= ~is_tr
    if integrator is not None:
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed, n_s * rays)
        L, _, _ = integrator.sample(scene_data.scene, sampler, ray, None, hit)
        L = dr.select(hit & dr.isfinite(L.x) & dr.isfinite(L.y) & dr.isfinite(L.z), mi.Color3f(L), mi.Color3f(0.0))
        E = dr.block_sum(L, rays) * (math.pi / rays)
        dr.eval(E)
        return E
    bsdf = si.bsdf()
    ctx = mi.BSDFContext()
    L = mi.Color3f(0.0)
    for index, light in enumerate(scene_data.lights):
        wi, dist, e_perp = incident_light(light, si.p)
        ok = hit & (dist > 0.0)
        v = visibility(index, si.p, si.n, ok)
        f = bsdf.eval(ctx, si, si.to_local(wi), ok)      # includes |cos| at the hit
        contrib = f * e_perp * v
        ok &= dr.isfinite(contrib.x) & dr.isfinite(contrib.y) & dr.isfinite(contrib.z)
        L += dr.select(ok, contrib, mi.Color3f(0.0))
    E = dr.block_sum(L, rays) * (math.pi / rays)
    dr.eval(E)
    return E


# --- indirect irradiance from the radiance caches ------------------------------------------------------
def cache_pairs(caches, p: np.ndarray, n: np.ndarray, *, weight: str = "gaussian", max_normal_deg: float = 30.0,
                neighbours: int = 2, search: int = 8, queries=None, wo=None) -> CachePairs:
    """(query, cache) pairs of points with their best caches, grouped for :func:`approx.splat.shade_pairs`.

    Parameters
    ----------
    caches : approx.caches.CacheSet
    p, n : numpy.ndarray (Q, 3)
        Query points and their facing unit normals.
    weight, max_normal_deg, neighbours, search :
        As :func:`approx.splat.neighbour_pairs` (``neighbours`` is its ``k``).
    queries : numpy.ndarray (Q,) of int, optional
        Target lane of each query (e.g. the valid hit records among all); default ``0 .. Q-1``.
    wo : mi.Vector3f, optional
        Per target lane: the direction towards the viewer of the glossy lookup (default: the normal).

    Returns
    -------
    CachePairs
        Ordered by each query's best cache (consecutive lanes read the same maps); ``order`` maps query
        slots to target lanes.
    """
    q_n = p.shape[0]
    queries = np.arange(q_n) if queries is None else np.asarray(queries, dtype=np.int64)
    cache, w = neighbour_pairs(caches, p, n, weight=weight, max_normal_deg=max_normal_deg, k=neighbours,
                               search=search)
    keep = w > 0.0
    if q_n == 0:     # nothing to shade: one zero-weight pair keeps the arrays non-empty
        queries = np.zeros(1, dtype=np.int64)
        cache, w, keep = np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1)), np.ones((1, 1), dtype=bool)
        n = np.array([[0.0, 0.0, 1.0]])
    slot_order = np.argsort(cache[:, 0], kind="stable")
    slot_of = np.empty(len(queries), dtype=np.int64)
    slot_of[slot_order] = np.arange(len(queries))
    slot = np.broadcast_to(slot_of[:, None], keep.shape)[keep]
    row = np.broadcast_to(np.arange(len(queries))[:, None], keep.shape)[keep]
    c_j = mi.UInt32(cache[keep].astype(np.uint32))
    n_j = mi.Vector3f(np.ascontiguousarray(n[row].T, dtype=np.float32))
    if wo is None:
        wo_j = n_j
    else:
        wo_j = dr.gather(mi.Vector3f, wo, mi.UInt32(queries[row].astype(np.uint32)))
    u_n, v_n, u_r, v_r = lookup_coords(caches, c_j, n_j, wo_j)
    return CachePairs.grouped(slot, c_j, mi.Float(w[keep].astype(np.float32)), u_n, v_n, u_r, v_r,
                              len(queries), order=mi.UInt32(queries[slot_order].astype(np.uint32)))


class CacheIrradiance:
    """Indirect irradiance at the irradiance samples from the radiance caches (module docstring).

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    samples : IrradianceSamples
    caches : approx.caches.CacheSet
    visibility : callable
        ``visibility(light_index, p, ng, active)`` of the lights at the gather hits (the shadow maps).
    method : str
        ``gather`` (default) or ``lookup``.
    rays : int
        Gather rays per sample (default 32).
    seed : int
        Seed of the gather directions (default 0).
    weight, max_normal_deg, neighbours :
        Splat weight and caches per query (:func:`cache_pairs`; default the PRC's gaussian, 30 degrees, 2).
    search : int
        Nearest caches searched per query (default 8; ``lookup`` uses at least 32, see the module docstring).

    Notes
    -----
    Construction traces (``gather``) and finds the pairs, once per view and geometry; :meth:`irradiance`
    shades them for the current materials and caches without tracing or compiling.
    """
    METHODS = ("gather", "lookup")

    def __init__(self, scene_data, samples: IrradianceSamples, caches, visibility, *, method: str = "gather",
                 rays: int = 32, seed: int = 0, weight: str = "gaussian", max_normal_deg: float = 30.0,
                 neighbours: int = 2, search: int = 8):
        if method not in self.METHODS:
            raise ValueError(f"unknown cache irradiance method '{method}' (use gather or lookup)")
        self.method = method
        self.rays = int(rays)
        self.samples = samples
        self.scene_data = scene_data
        kw = dict(weight=weight, max_normal_deg=max_normal_deg, neighbours=neighbours)
        if samples.count == 0:
            self.pairs = None
            return
        if method == "lookup":
            p = np.asarray(samples.p, dtype=np.float64).T
            n = np.asarray(samples.n, dtype=np.float64).T
            self.pairs = cache_pairs(caches, p, n, search=max(search, 32), **kw)
            return
        ray = _gather_rays(samples, self.rays, seed)
        si = scene_data.scene.ray_intersect(ray)
        pts = SurfacePoints.from_interaction(si, scene_data)
        # Only Phong surfaces reflect: a hit on a translucent object (its own light is the profile's, or
        # another object's, not gathered here, as in traced_indirect_irradiance) adds nothing.
        reflects = mi.Bool(np.append(scene_data.materials.reflects, False))
        pts.valid &= dr.gather(mi.Bool, reflects, dr.minimum(pts.object_id, len(scene_data.materials.reflects)))
        self.points = pts
        self.wo = dr.select(pts.valid, -ray.d, mi.Vector3f(0.0))
        self.facing = dr.select(dr.dot(pts.n, self.wo) < 0.0, -pts.n, pts.n)
        self.light = light_samples(pts, self.wo, scene_data.lights, visibility)
        dr.eval(self.points, self.wo, self.facing, self.light)
        valid = np.asarray(pts.valid, dtype=bool)
        q = np.flatnonzero(valid)
        p = np.asarray(pts.p, dtype=np.float64).T[q]
        n = np.asarray(self.facing, dtype=np.float64).T[q]
        self.pairs = cache_pairs(caches, p, n, queries=q, wo=self.wo, search=search, **kw)

    def irradiance(self, materials, pyramid=None) -> "mi.Color3f":
        """Indirect irradiance per sample (evaluated).

        Parameters
        ----------
        materials : approx.materials.MaterialTable
            The current BRDFs (gather hits are re-shaded with them).
        pyramid : approx.preconvolve.Pyramid, optional
            The caches' pre-convolved lumitexels. Without it, ``gather`` gives the hits' direct light only
            (one-bounce irradiance) and ``lookup`` gives 0.
        """
        if self.pairs is None:
            return mi.Color3f(0.0)
        if self.method == "lookup":
            if pyramid is None:
                return dr.zeros(mi.Color3f, self.samples.count)
            one = dr.full(mi.Color3f, 1.0, self.samples.count)
            zero = dr.zeros(mi.Color3f, self.samples.count)
            P1 = shade_pairs(self.pairs, pyramid, one, zero, dr.full(mi.Float, 1.0, self.samples.count),
                             dr.full(mi.Float, 1.0, self.samples.count))
            E = P1 * math.pi
        else:
            pts, wo = self.points, self.wo
            L = shade_direct(pts, wo, self.light, materials)
            if pyramid is not None:
                kd, ks, alpha = materials.resolve(pts)
                L += shade_pairs(self.pairs, pyramid, kd, ks, alpha, dr.dot(self.facing, wo), valid=pts.valid)
            ok = pts.valid & dr.isfinite(L.x) & dr.isfinite(L.y) & dr.isfinite(L.z)
            L = dr.select(ok, dr.maximum(L, 0.0), mi.Color3f(0.0))
            E = dr.block_sum(L, self.rays) * (math.pi / self.rays)
        dr.eval(E)
        return E
