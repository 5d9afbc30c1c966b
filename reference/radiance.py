"""Ground truth for the radiance caches: Monte Carlo radiance along given rays, and lobe integrals.

:func:`radiance_along_rays` estimates, for arbitrary rays ``(o, d)``, the radiance arriving at ``o`` from
``d`` -- what a lumitexel texel of a cache at ``o`` stores -- with the registered ``depthsplit`` integrator
(:mod:`reference.integrators`): its ``sample()`` is called on our own ray batches, ``spp`` samples per ray,
and the result is split as the integrator splits it:
- ``direct``: next-event estimation at the first hit (paths of length 2 from ``o``): the hit point's direct
  light towards ``o`` -- the one-bounce lumitexel; noise-free up to the hit point (every light is visited).
- ``total``: every path length: the converged lumitexel.

Each estimate comes with its standard error (from the per-sample variance), so tests can set tolerances
from the noise.

:func:`lobe_integral` integrates normalised Phong lobes numerically over radiance given on directions
with solid-angle weights (e.g. a fine paraboloid grid filled by :func:`radiance_along_rays`): the ground
truth of the ``preconvolved`` stage.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

import reference

__all__ = ["RayRadiance", "radiance_along_rays", "lobe_integral", "phong_glossy_integral"]


@dataclass
class RayRadiance:
    """Monte Carlo radiance along rays (NumPy, one row per ray).

    Attributes
    ----------
    direct, total : numpy.ndarray (R, 3)
        Means: direct light at the first hit (towards the ray origin), and all light.
    direct_se, total_se : numpy.ndarray (R, 3)
        Standard errors of the means.
    hit : numpy.ndarray (R,) of bool
        Whether the ray hit a surface.
    spp : int
    """
    direct: np.ndarray
    total: np.ndarray
    direct_se: np.ndarray
    total_se: np.ndarray
    hit: np.ndarray
    spp: int


def radiance_along_rays(scene, origins, directions, *, spp: int = 256, seed: int = 0, max_depth: int = -1,
                        rr_depth: int = 5, lanes_per_pass: int = 1 << 21) -> RayRadiance:
    """Radiance arriving at ``origins`` from ``directions``, by the ``depthsplit`` path tracer.

    Parameters
    ----------
    scene : mitsuba.Scene
        A surface scene (``depthsplit`` refuses media).
    origins, directions : numpy.ndarray (R, 3)
        Ray origins (offset them off their surface yourself) and unit directions.
    spp : int
        Samples per ray (default 256).
    seed : int
        Seed (default 0); pass ``i`` uses ``seed * 1000003 + i``.
    max_depth, rr_depth : int
        As the integrator's (default -1 = infinite, 5).
    lanes_per_pass : int
        Upper bound on ``rays x samples`` per kernel launch (memory); the samples of a ray are split over
        passes when needed.

    Returns
    -------
    RayRadiance
    """
    reference.use_variant(mi.variant())
    o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
    d = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
    n_rays = o.shape[0]
    integrator = mi.load_dict({"type": "depthsplit", "max_depth": int(max_depth), "rr_depth": int(rr_depth)})
    per_pass = max(1, min(spp, lanes_per_pass // max(n_rays, 1)))
    ray_chunk = max(1, lanes_per_pass // per_pass)
    sums = {k: np.zeros((n_rays, 3)) for k in ("direct", "total")}
    sq = {k: np.zeros((n_rays, 3)) for k in ("direct", "total")}
    hit = np.zeros(n_rays, dtype=bool)
    pass_index = 0
    for r0 in range(0, n_rays, ray_chunk):                # batches of rays, then passes of samples
        r1 = min(n_rays, r0 + ray_chunk)
        k = r1 - r0
        done = 0
        while done < spp:
            m = min(per_pass, spp - done)
            lanes = k * m
            sampler = mi.load_dict({"type": "independent", "sample_count": m})
            sampler.seed(seed * 1000003 + pass_index, lanes)
            pass_index += 1
            ray_idx = dr.arange(mi.UInt32, lanes) // m
            oj = dr.gather(mi.Point3f, mi.Point3f(np.ascontiguousarray(o[r0:r1].T)), ray_idx)
            dj = dr.gather(mi.Vector3f, mi.Vector3f(np.ascontiguousarray(d[r0:r1].T)), ray_idx)
            ray = mi.RayDifferential3f(mi.Ray3f(oj, dj))
            L, valid, aovs = integrator.sample(scene, sampler, ray, None, mi.Bool(True))
            direct = mi.Color3f(aovs[0], aovs[1], aovs[2])
            dr.eval(L, valid, direct)
            for key, val in (("direct", direct), ("total", L)):
                a = np.asarray(val, dtype=np.float64).T.reshape(k, m, 3)
                a = np.where(np.isfinite(a), a, 0.0)
                sums[key][r0:r1] += a.sum(axis=1)
                sq[key][r0:r1] += (a * a).sum(axis=1)
            hit[r0:r1] |= np.asarray(valid, dtype=bool).reshape(k, m).any(axis=1)
            done += m
    out = {}
    for key in ("direct", "total"):
        mean = sums[key] / spp
        var = np.maximum(sq[key] / spp - mean * mean, 0.0)
        out[key] = mean
        out[key + "_se"] = np.sqrt(var / max(spp - 1, 1))
    return RayRadiance(direct=out["direct"], total=out["total"], direct_se=out["direct_se"],
                       total_se=out["total_se"], hit=hit, spp=int(spp))


def lobe_integral(directions, solid_angles, radiance, axis, exponent):
    """``int L(w) (a+1)/(2 pi) max(0, w . axis)^a dw`` by quadrature (NumPy).

    Parameters
    ----------
    directions : numpy.ndarray (K, 3)
        Unit quadrature directions.
    solid_angles : numpy.ndarray (K,)
        Their weights (solid angles; sum 2 pi over a hemisphere).
    radiance : numpy.ndarray (K, 3) or (K,)
        Radiance arriving from each direction.
    axis : numpy.ndarray (3,) or (A, 3)
        Lobe axes (unit).
    exponent : float

    Returns
    -------
    numpy.ndarray (A, 3) or (A,)
        The normalised lobe's integral per axis.
    """
    axis = np.atleast_2d(np.asarray(axis, dtype=np.float64))
    c = np.clip(axis @ np.asarray(directions, dtype=np.float64).T, 0.0, 1.0)   # (A, K)
    lobe = np.where(c > 0, np.exp(exponent * np.log(np.maximum(c, 1e-300))), 0.0)
    w = lobe * np.asarray(solid_angles, dtype=np.float64)[None, :] * (exponent + 1.0) / (2.0 * np.pi)
    return w @ np.asarray(radiance, dtype=np.float64)


def phong_glossy_integral(directions, solid_angles, radiance, normal, wo, exponent):
    """The exact glossy term ``(a+2)/(2 pi) int L(w) max(0, w . R(wo))^a max(0, w . n) dw`` (NumPy).

    ``R(wo) = 2 (n . wo) n - wo``. The quantity that pre-convolved lookups approximate with
    ``(a+2)/(a+1) (n . wo) P_a(R(wo))``.
    """
    n = np.asarray(normal, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    r = 2.0 * np.dot(n, wo) * n - wo
    dirs = np.asarray(directions, dtype=np.float64)
    c = np.clip(dirs @ r, 0.0, 1.0)
    lobe = np.where(c > 0, np.exp(exponent * np.log(np.maximum(c, 1e-300))), 0.0)
    cos_t = np.maximum(dirs @ n, 0.0)
    w = lobe * cos_t * np.asarray(solid_angles, dtype=np.float64) * (exponent + 2.0) / (2.0 * np.pi)
    return w @ np.asarray(radiance, dtype=np.float64)
