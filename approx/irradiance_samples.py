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

from reference.lights import incident_light

from .caches import greedy_poisson

__all__ = [
    "SamplePatches",
    "IrradianceSamples",
    "poisson_disk_samples",
    "direct_irradiance",
    "traced_indirect_irradiance",
    "exact_visibility_fn",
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
    p = np.array(ps.p, dtype=np.float64).T
    n = np.array(ps.n, dtype=np.float64).T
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
    _, nearest = cKDTree(sp).query(q)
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
    from reference.lights import scene_lights
    from reference.visibility import exact_visibility
    lights = scene_lights(scene)

    def visibility(index, p, ng, active=True):
        return exact_visibility(scene, lights[index], p, ng, active)
    return visibility


def direct_irradiance(samples: IrradianceSamples, lights, visibility) -> "mi.Color3f":
    """Irradiance entering each sample from the delta lights (not evaluated).

    ``E = sum_l E_perp,l max(0, n . wi_l) V_l``; zero where a light is behind the surface, outside a spot's
    cone, or not finite (a light on the surface).

    Parameters
    ----------
    samples : IrradianceSamples
    lights : list of reference.lights.PointLight or SpotLight
    visibility : callable
        ``visibility(light_index, p, ng, active) -> mi.Float`` (``ShadowAtlas.visibility``, or
        :func:`exact_visibility_fn`).
    """
    E = mi.Color3f(0.0)
    for index, light in enumerate(lights):
        wi, dist, e_perp = incident_light(light, samples.p)
        cos_i = dr.dot(samples.n, wi)
        e = e_perp * dr.maximum(cos_i, 0.0)
        ok = (cos_i > 0.0) & (dist > 0.0) & dr.isfinite(e.x) & dr.isfinite(e.y) & dr.isfinite(e.z)
        v = visibility(index, samples.p, samples.n, ok)
        E += dr.select(ok, e * v, mi.Color3f(0.0))
    return E


def _fibonacci_cosine_directions(count: int, seed: int) -> np.ndarray:
    """``count`` cosine-distributed directions around +z (spherical Fibonacci, rotated by the seed)."""
    k = np.arange(count) + 0.5
    rng = np.random.default_rng(seed)
    u = (k / count + rng.random()) % 1.0
    phi = 2.0 * np.pi * ((k * 0.6180339887498949 + rng.random()) % 1.0)
    r = np.sqrt(u)
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - u, 0.0))], axis=1)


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
    dirs = _fibonacci_cosine_directions(rays, seed)
    lane = dr.arange(mi.UInt32, n_s * rays)
    s_idx, k_idx = lane // rays, lane % rays
    local = mi.Vector3f(dr.gather(mi.Float, mi.Float(dirs[:, 0].astype(np.float32)), k_idx),
                        dr.gather(mi.Float, mi.Float(dirs[:, 1].astype(np.float32)), k_idx),
                        dr.gather(mi.Float, mi.Float(dirs[:, 2].astype(np.float32)), k_idx))
    # Per-sample rotation about the normal, decorrelating neighbours (hash of the index).
    angle = mi.Float(mi.PCG32(size=n_s, initstate=seed, initseq=dr.arange(mi.UInt64, n_s)).next_float32())
    angle = dr.gather(mi.Float, angle, s_idx) * (2.0 * math.pi)
    ca, sa = dr.cos(angle), dr.sin(angle)
    local = mi.Vector3f(ca * local.x - sa * local.y, sa * local.x + ca * local.y, local.z)
    p = dr.gather(mi.Point3f, samples.p, s_idx)
    n = dr.gather(mi.Vector3f, samples.n, s_idx)
    d = mi.Frame3f(n).to_world(local)
    it = dr.zeros(mi.Interaction3f, n_s * rays)
    it.p, it.n = p, mi.Normal3f(n)
    ray = it.spawn_ray(d)
    si = scene_data.scene.ray_intersect(ray)
    hit = si.is_valid()
    # Light of translucent objects (their own, or another's) is not gathered here.
    oid = scene_data.object_ids(si.shape, hit)
    translucent = np.array([s.interior_medium() is not None for s in scene_data.shapes] + [False], dtype=bool)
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
