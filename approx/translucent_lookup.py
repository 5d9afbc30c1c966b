"""The light of translucent objects away from the screen: at the irradiance samples and at surface points.

The radiance caches' texels (DESIGN.md section 4) see translucent objects at arbitrary surface points, not
at G-buffer pixels. There the diffusion sums are taken with the irradiance samples themselves as receivers
(:class:`SampleRadiance`: the same bands and cluster terms as the screen splats,
:mod:`approx.translucent_kernel`, over static (cluster, receiver sample) pair lists) and interpolated at
the points from their nearest samples (:func:`prepare_points`, :func:`radiance_at`; :func:`prepare_lanes`
for the few lanes of a large array that lie on the objects).

With ``fixed_clusters`` the coarse levels' clusters sit at their area-weighted centres and spreads
(Jensen & Buhler 2002's static hierarchy) instead of the power-weighted ones: the sums are then a linear
map of the power with light-independent, cached terms -- per call only cluster power sums, a gather,
multiply and scatter-add per pair. ``scripts/bench_translucent.py`` (part ``edit``) measures what it saves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from .translucent_hierarchy import SampleHierarchy, band_weight, cluster_moments
from .translucent_kernel import by_receiver, cluster_terms, diffusion_radiance, scatter_terms

__all__ = ["SurfaceLookup", "LaneLookup", "SamplePairs", "FixedTerms", "SampleRadiance", "prepare_points",
           "prepare_lanes", "radiance_at"]


@dataclass
class SurfaceLookup:
    """Interpolation of sample radiance at fixed surface points (:func:`prepare_points`)."""
    index: list             # k arrays of mi.UInt32: nearest samples (global lanes)
    weight: list            # k arrays of mi.Float: normalised weights (0 where the point is not translucent)
    mask: mi.Bool


@dataclass
class LaneLookup:
    """:class:`SurfaceLookup` of the lanes of a larger array that lie on translucent objects."""
    lanes: mi.UInt32        # those lanes
    points: SurfaceLookup | None
    width: int              # lanes of the full array


@dataclass
class SamplePairs:
    """Static (cluster, receiver sample) pairs of one level of one object, for :class:`SampleRadiance`."""
    object_index: int
    level: int
    cluster: mi.UInt32
    receiver: mi.UInt32     # sample of the object (add ``first`` for the global lane)
    count: int


@dataclass
class FixedTerms:
    """Band-weighted terms of the pairs of one level with the clusters at their area-weighted centres."""
    object_index: int
    level: int
    cluster: mi.UInt32
    receiver: mi.UInt32     # global sample lane
    phi: mi.Color3f         # w_l phi
    E: mi.Color3f           # w_l E


class SampleRadiance:
    """Diffusion sums ``(S_phi, S_E)`` at every irradiance sample (module docstring).

    Parameters
    ----------
    model : str
        Diffusion model of the profile terms.

    Notes
    -----
    The pair lists are cached per set of samples (a ``sigma_t`` edit gives new samples), the fixed-cluster
    terms per medium arrays (an albedo edit gives new ones).
    """

    def __init__(self, model: str):
        self.model = model
        self._pairs: list | None = None
        self._pairs_of = None           # the samples the pairs were built for
        self._fixed: tuple | None = None  # (medium arrays of every object, [FixedTerms])

    def pairs(self, hierarchy: SampleHierarchy) -> list:
        """Static (cluster, receiver sample) pair lists of every object and level (:class:`SamplePairs`)."""
        if self._pairs is not None and self._pairs_of is hierarchy.samples:
            return self._pairs
        pairs = []
        for k, obj in enumerate(hierarchy.objects):
            host = hierarchy.samples.host[k]
            tree = cKDTree(host.p)
            for l, level in enumerate(obj.levels):
                if level.cluster_of is None:
                    centers, margin = host.p, 0.0
                else:
                    inv = np.array(level.cluster_of, dtype=np.int64)
                    centers = np.stack([np.bincount(inv, host.p[:, a] * host.area, level.count)
                                        / np.maximum(np.bincount(inv, host.area, level.count), 1e-30)
                                        for a in range(3)], axis=1)
                    margin = math.sqrt(3) * obj.spacing * 2 ** l
                # Every (cluster, receiver) within reach, from one dual-tree traversal (no per-cluster
                # lists), cluster-major with the receivers ascending.
                near = cKDTree(centers).sparse_distance_matrix(tree, level.outer + margin, output_type="ndarray")
                order = np.argsort(near["i"].astype(np.int64) * obj.count + near["j"])
                c_idx = near["i"][order].astype(np.uint32)
                r_idx = near["j"][order].astype(np.uint32)
                pairs.append(SamplePairs(k, l, mi.UInt32(c_idx), mi.UInt32(r_idx), len(c_idx)))
        self._pairs, self._pairs_of, self._fixed = pairs, hierarchy.samples, None
        return pairs

    def fixed_terms(self, hierarchy: SampleHierarchy) -> list:
        """Band-weighted profile terms of :meth:`pairs` with the clusters at their area-weighted centres.

        Per (cluster, receiver sample) pair with a band weight > 0 (the others dropped), sorted by
        receiver (:class:`FixedTerms`). Light-independent: cached until the medium changes.
        """
        pair_lists = self.pairs(hierarchy)
        key = [(o.sigma_t, o.albedo) for o in hierarchy.objects]
        if self._fixed is not None and all(a is c and b is d for (a, b), (c, d) in zip(self._fixed[0], key)):
            return self._fixed[1]
        samples = hierarchy.samples
        area = mi.Color3f(samples.area, samples.area, samples.area)
        out = []
        for pl in pair_lists:
            if pl.count == 0:
                continue
            obj = hierarchy.objects[pl.object_index]
            cl = cluster_moments(samples, obj, obj.levels[pl.level], area)      # area-weighted
            d = dr.norm(dr.gather(mi.Point3f, samples.p, pl.receiver + obj.first)
                        - dr.gather(mi.Point3f, cl.p, pl.cluster))
            wband = band_weight(d, pl.level, obj)
            dr.eval(wband)
            keep = by_receiver(dr.compress(wband > 0.0), pl.receiver)
            if dr.width(keep) == 0:                         # no pair of this level within its band
                continue
            c_k, r_k = dr.gather(mi.UInt32, pl.cluster, keep), dr.gather(mi.UInt32, pl.receiver, keep)
            d_k, w_k = dr.gather(mi.Float, d, keep), dr.gather(mi.Float, wband, keep)
            t_phi, t_E = cluster_terms(obj, pl.level, d_k, footprint=dr.gather(mi.Float, cl.footprint, c_k),
                                       spread2=dr.gather(mi.Float, cl.spread2, c_k), model=self.model,
                                       weight=w_k).folded()
            r_lane = r_k + obj.first
            dr.eval(c_k, r_lane, t_phi, t_E)
            out.append(FixedTerms(pl.object_index, pl.level, c_k, r_lane, t_phi, t_E))
        self._fixed = (key, out)
        return out

    def __call__(self, hierarchy: SampleHierarchy, power, *, fixed_clusters: bool = False):
        """``(S_phi, S_E)`` at every sample for the power entering each (mi.Color3f each, evaluated).

        ``fixed_clusters``: the coarse levels' clusters at their area-weighted centres (module docstring),
        with cached terms (:meth:`fixed_terms`); else the power-weighted clusters, terms per call.
        """
        samples = hierarchy.samples
        s_phi = dr.zeros(mi.Color3f, samples.count)
        s_E = dr.zeros(mi.Color3f, samples.count)
        if fixed_clusters:
            sums = {}
            for ft in self.fixed_terms(hierarchy):
                obj = hierarchy.objects[ft.object_index]
                level = obj.levels[ft.level]
                if (ft.object_index, ft.level) not in sums:
                    phi = dr.gather(mi.Color3f, power, obj.lanes())
                    if level.cluster_of is not None:
                        total = dr.zeros(mi.Color3f, level.count)
                        dr.scatter_reduce(dr.ReduceOp.Add, total, phi, level.cluster_of)
                        phi = total
                    dr.eval(phi)
                    sums[(ft.object_index, ft.level)] = phi
                flux = dr.gather(mi.Color3f, sums[(ft.object_index, ft.level)], ft.cluster)
                scatter_terms(s_phi, s_E, flux, ft.phi, ft.E, ft.receiver)
            dr.eval(s_phi, s_E)
            return s_phi, s_E
        for pl in self.pairs(hierarchy):
            if pl.count == 0:
                continue
            obj = hierarchy.objects[pl.object_index]
            cl = cluster_moments(samples, obj, obj.levels[pl.level], power)
            c = pl.cluster
            d = dr.norm(dr.gather(mi.Point3f, samples.p, pl.receiver + obj.first) - dr.gather(mi.Point3f, cl.p, c))
            terms = cluster_terms(obj, pl.level, d, footprint=dr.gather(mi.Float, cl.footprint, c),
                                  spread2=dr.gather(mi.Float, cl.spread2, c), model=self.model)
            flux = dr.gather(mi.Color3f, cl.power, c) * terms.weight
            scatter_terms(s_phi, s_E, flux, terms.phi, terms.E, pl.receiver + obj.first, terms.weight > 0.0)
        dr.eval(s_phi, s_E)
        return s_phi, s_E


def prepare_points(hierarchy: SampleHierarchy, p, object_id, *, k: int = 4) -> SurfaceLookup:
    """Interpolation weights of surface points from their object's nearest samples (host, static points).

    Parameters
    ----------
    hierarchy : SampleHierarchy
    p : mi.Point3f or ndarray (N, 3)
    object_id : mi.UInt32 or ndarray (N,)
    k : int
        Samples to interpolate from (inverse-square-distance weights).
    """
    P = np.array(p, dtype=np.float64)
    P = P.T if P.ndim == 2 and P.shape[0] == 3 and P.shape[1] != 3 else P
    P = P.reshape(-1, 3)
    ids = np.asarray(object_id, dtype=np.int64).reshape(-1)
    n = len(ids)
    index = np.zeros((k, n), dtype=np.uint32)
    weight = np.zeros((k, n), dtype=np.float32)
    for j, obj in enumerate(hierarchy.objects):
        sel = np.flatnonzero(ids == obj.object_id)
        if len(sel) == 0 or obj.count == 0:
            continue
        kk = min(k, obj.count)
        dist, nn = cKDTree(hierarchy.samples.host[j].p).query(P[sel], k=kk)
        dist, nn = dist.reshape(len(sel), kk), nn.reshape(len(sel), kk)
        w = 1.0 / (dist * dist + (0.25 * obj.spacing) ** 2)
        w /= w.sum(axis=1, keepdims=True)
        index[:kk, sel] = (nn + obj.first).T
        weight[:kk, sel] = w.T
    mask = mi.Bool(np.isin(ids, [o.object_id for o in hierarchy.objects]))
    return SurfaceLookup([mi.UInt32(index[i]) for i in range(k)], [mi.Float(weight[i]) for i in range(k)], mask)


def prepare_lanes(hierarchy: SampleHierarchy, p, object_id, active=True) -> LaneLookup:
    """:func:`prepare_points` for the lanes of a large Dr.Jit array that lie on translucent objects.

    Only those lanes are looked up (compressed on the device, then prepared on the host): the hit records
    of the lumitexels are millions of lanes, of which the few on translucent objects matter.

    Parameters
    ----------
    hierarchy : SampleHierarchy
    p : mi.Point3f
    object_id : mi.UInt32
    active : mi.Bool, optional
    """
    width = dr.width(object_id)
    on = dr.zeros(mi.Bool, width)
    for obj in hierarchy.objects:                         # translucent objects (a handful), not lanes
        on |= object_id == obj.object_id                  # set-up code: a literal id is fine
    on &= mi.Bool(active)
    dr.eval(on)
    lanes = dr.compress(on)
    if dr.width(lanes) == 0:
        return LaneLookup(lanes, None, width)
    sub = prepare_points(hierarchy, dr.gather(mi.Point3f, p, lanes), dr.gather(mi.UInt32, object_id, lanes))
    return LaneLookup(lanes, sub, width)


def radiance_at(lookup: SurfaceLookup, n, wo, sample_terms, model: str) -> "mi.Color3f":
    """Outgoing radiance (multiple scattering) of translucent objects at prepared points towards ``wo``.

    Parameters
    ----------
    lookup : SurfaceLookup
    n, wo : mi.Vector3f
        Surface normals at the points and unit directions towards the viewer; only ``|n . wo|`` matters.
    sample_terms : (mi.Color3f, mi.Color3f)
        :class:`SampleRadiance` of this frame.
    model : str

    Returns
    -------
    mi.Color3f
        Zero where the point is not on a translucent object.
    """
    s_phi, s_E = sample_terms
    phi, E = mi.Color3f(0.0), mi.Color3f(0.0)
    for idx, w in zip(lookup.index, lookup.weight):
        active = lookup.mask & (w > 0.0)
        phi += w * dr.gather(mi.Color3f, s_phi, idx, active)
        E += w * dr.gather(mi.Color3f, s_E, idx, active)
    L = diffusion_radiance(model, phi, E, dr.abs(dr.dot(n, wo)))
    ok = lookup.mask & dr.isfinite(L.x) & dr.isfinite(L.y) & dr.isfinite(L.z)
    return dr.select(ok, dr.maximum(L, 0.0), mi.Color3f(0.0))
