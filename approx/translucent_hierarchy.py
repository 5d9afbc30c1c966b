"""The sample hierarchy of translucent objects: irradiance samples, their clusters and distance bands.

Each translucent object gets Poisson-disk irradiance samples (:func:`approx.irradiance_samples.poisson_disk_samples`,
spacing tied to the mean free path: Jensen & Buhler 2002) and a hierarchy of *levels* for the
multiresolution splatting of Chen et al. 2012 (after Jensen & Buhler 2002's clustering):

- **Bands.** The profile is split into distance bands by a partition of unity in ``log2(d / d0)``
  (``d0 = near_spacings * spacing``): level ``l`` has weight
  ``w_l(d) = max(0, 1 - |clamp(log2(d/d0), 0, L-1) - l|)`` (:func:`band_weight`), so level 0 takes
  ``d < 2 d0`` and level ``l`` the band ``(d0 2^(l-1), d0 2^(l+1))``; the weights sum to 1 at every distance
  up to the profile's reach (:func:`approx.dipole.effective_reach`). The number of levels grows with
  ``log(reach / spacing)``.
- **Clusters.** Level 0 is the samples themselves; level ``l >= 1`` groups them in voxel cells of size
  ``spacing 2^l`` (:class:`SampleLevel`). A cluster stands for its samples by its summed power, its
  power-weighted centroid and spread (:func:`cluster_moments`), and is evaluated at the RMS distance of its
  samples from a receiver.

Built on the host once per geometry and medium ``sigma_t`` (:class:`SampleHierarchy`); an albedo edit only
replaces the opaque medium arrays, so it recompiles nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError

from . import dipole
from .irradiance_samples import IrradianceSamples, poisson_disk_samples
from .settings import TranslucentSettings
from .translucent_medium import TranslucentMedium, medium_of, translucent_objects

__all__ = ["SampleLevel", "TranslucentObject", "SampleHierarchy", "Clusters", "band_weight", "cluster_moments",
           "AREA_PER_SAMPLE"]

#: Surface area per accepted sample of :func:`approx.irradiance_samples.poisson_disk_samples`, in spacing^2
#: (its default 8 candidates per sample): turns a wanted sample count into a spacing.
AREA_PER_SAMPLE = 1.86


@dataclass
class SampleLevel:
    """One level of an object's sample hierarchy (level 0: the samples themselves).

    Attributes
    ----------
    cluster_of : mi.UInt32 or None
        Per sample of the object: its cluster (None at level 0).
    count : int
        Clusters.
    inner, outer : float
        The band: weight > 0 for ``inner < d < outer``.
    center : mi.Point3f or None
        Per cluster: area-weighted centroid of its samples.
    extent : mi.Float or None
        Per cluster: largest distance of a sample from ``center``.
    extent_max : float
        Largest ``extent``.
    """
    cluster_of: mi.UInt32 | None
    count: int
    inner: float
    outer: float
    center: mi.Point3f | None = None
    extent: mi.Float | None = None
    extent_max: float = 0.0


@dataclass
class TranslucentObject:
    """One translucent object: its medium, its samples' lanes, spacing, reach and levels.

    Attributes
    ----------
    object_id : int
    medium : approx.translucent_medium.TranslucentMedium
    first, count : int
        Its samples are lanes ``first .. first + count - 1`` of :attr:`SampleHierarchy.samples`.
    spacing, reach, d0 : float
        Sample spacing, profile reach, and the near-field distance of the bands (module docstring).
    levels : list of SampleLevel
    sigma_t, albedo : mi.Color3f
        The medium as opaque Dr.Jit data (an edit does not recompile).
    """
    object_id: int
    medium: TranslucentMedium
    first: int
    count: int
    spacing: float
    reach: float
    d0: float
    levels: list = field(default_factory=list)
    sigma_t: mi.Color3f = None
    albedo: mi.Color3f = None

    def use_medium(self, medium: TranslucentMedium) -> None:
        """Make ``medium`` this object's, with fresh opaque arrays."""
        self.medium = medium
        self.sigma_t = mi.Color3f(*[mi.Float(float(v)) for v in medium.sigma_t])
        self.albedo = mi.Color3f(*[mi.Float(float(v)) for v in medium.albedo])
        dr.make_opaque(self.sigma_t, self.albedo)

    def lanes(self) -> mi.UInt32:
        """Its sample lanes."""
        return dr.arange(mi.UInt32, self.count) + self.first


def band_weight(d, level: int, obj: TranslucentObject):
    """``w_l(d)``: the partition of unity over the object's levels in ``log2(d / d0)`` (module docstring)."""
    levels = len(obj.levels)
    lam = dr.clip(dr.log2(dr.maximum(d, 1e-30) * (1.0 / obj.d0)), 0.0, float(levels - 1))
    w = dr.maximum(0.0, 1.0 - dr.abs(lam - float(level)))
    return dr.select(d <= obj.reach, w, 0.0)


@dataclass
class Clusters:
    """The clusters of one level (level 0: the samples) for a given power.

    Attributes
    ----------
    p : mi.Point3f
        Power-weighted centroid.
    power : mi.Color3f
        Summed power.
    footprint : mi.Float
        Radius of the cluster's mean sample patch (the blur of one sample, :func:`approx.dipole.profile_terms`).
    spread2 : mi.Float
        Power-weighted mean squared distance of its samples from ``p``.
    """
    p: mi.Point3f
    power: mi.Color3f
    footprint: mi.Float
    spread2: mi.Float


def cluster_moments(samples: IrradianceSamples, obj: TranslucentObject, level: SampleLevel, power) -> Clusters:
    """The clusters of a level for the power entering each sample (``mi.Color3f`` over all samples).

    The spread ``sigma_c^2`` is the power-weighted mean squared distance of the cluster's samples from its
    centroid: for any receiver ``x``, ``mean |x - x_i|^2 = |x - c|^2 + sigma_c^2`` exactly, so the cluster is
    evaluated at the RMS distance ``sqrt(|x - c|^2 + sigma_c^2)``, not at its (closer) centroid. Weights are
    the power's luminance, area where unlit; ``power = area`` gives the area-weighted clusters.
    """
    lanes = obj.lanes()
    p = dr.gather(mi.Point3f, samples.p, lanes)
    phi = dr.gather(mi.Color3f, power, lanes)
    area = dr.gather(mi.Float, samples.area, lanes)
    if level.cluster_of is None:
        return Clusters(p, phi, dr.sqrt(area * (1.0 / math.pi)), dr.zeros(mi.Float, obj.count))
    w = mi.luminance(phi) + 1e-12 * area
    n = level.count
    P = dr.zeros(mi.Point3f, n)
    Q = dr.zeros(mi.Float, n)
    W = dr.zeros(mi.Float, n)
    C = dr.zeros(mi.Color3f, n)
    A = dr.zeros(mi.Float, n)
    N = dr.zeros(mi.Float, n)
    dr.scatter_reduce(dr.ReduceOp.Add, P, p * w, level.cluster_of)
    dr.scatter_reduce(dr.ReduceOp.Add, Q, dr.squared_norm(p) * w, level.cluster_of)
    dr.scatter_reduce(dr.ReduceOp.Add, W, w, level.cluster_of)
    dr.scatter_reduce(dr.ReduceOp.Add, C, phi, level.cluster_of)
    dr.scatter_reduce(dr.ReduceOp.Add, A, area, level.cluster_of)
    dr.scatter_reduce(dr.ReduceOp.Add, N, 1.0, level.cluster_of)
    inv_w = 1.0 / dr.maximum(W, 1e-30)
    centroid = P * inv_w
    spread2 = dr.maximum(Q * inv_w - dr.squared_norm(centroid), 0.0)
    footprint = dr.sqrt(A / dr.maximum(N, 1.0) * (1.0 / math.pi))
    return Clusters(centroid, C, footprint, spread2)


class SampleHierarchy:
    """Samples and levels of every translucent object of a scene (host set-up, once per geometry).

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    settings : approx.settings.TranslucentSettings
    media : dict, optional
        Object id -> :class:`~approx.translucent_medium.TranslucentMedium` replacing the shape's own (an edit).

    Attributes
    ----------
    objects : list of TranslucentObject
    samples : approx.irradiance_samples.IrradianceSamples
        All objects' samples, concatenated; a new object after every rebuild (what depends on the samples
        keys its caches on it).
    """

    def __init__(self, scene_data, settings: TranslucentSettings, media: dict | None = None):
        self.scene_data = scene_data
        self.settings = settings
        self.objects: list[TranslucentObject] = []
        self.samples: IrradianceSamples | None = None
        self._build(media or {})

    def _build(self, media: dict) -> None:
        objects: list[TranslucentObject] = []   # assigned at the end: a refused edit leaves the hierarchy as it was
        patches = []
        first = 0
        for oid in translucent_objects(self.scene_data):
            shape = self.scene_data.shapes[oid]
            medium = media.get(oid) or medium_of(shape)
            spacing = self._spacing(shape, medium)
            try:
                patch = poisson_disk_samples(shape, spacing, seed=self.settings.seed)
            except ValueError as exc:
                raise UserError(f"shape '{shape.id()}'", str(exc).rstrip("."),
                                "raise spacing_mfp or lower sample_count") from None
            reach = dipole.effective_reach(medium.sigma_t, medium.albedo, tolerance=self.settings.reach_tolerance,
                                           model=self.settings.model)
            obj = TranslucentObject(object_id=oid, medium=medium, first=first, count=patch.count, spacing=spacing,
                                    reach=max(reach, spacing), d0=self.settings.near_spacings * spacing)
            obj.use_medium(medium)
            objects.append(obj)
            patches.append(patch)
            first += patch.count
        for obj, patch in zip(objects, patches):
            obj.levels = self._levels(obj, patch)
        self.objects = objects
        self.samples = IrradianceSamples.from_patches([o.object_id for o in objects], patches)

    def _spacing(self, shape, medium: TranslucentMedium) -> float:
        area = float(np.asarray(shape.surface_area()).reshape(-1)[0])
        if self.settings.sample_count is not None:
            return math.sqrt(area / (AREA_PER_SAMPLE * self.settings.sample_count))
        cap = math.sqrt(area / (AREA_PER_SAMPLE * self.settings.min_samples))
        return min(self.settings.spacing_mfp * medium.mean_free_path, cap)

    @staticmethod
    def _levels(obj: TranslucentObject, patch) -> list:
        levels_n = 1
        while obj.d0 * 2 ** (levels_n - 1) < obj.reach:
            levels_n += 1
        out = []
        for l in range(levels_n):
            inner = 0.0 if l == 0 else obj.d0 * 2 ** (l - 1)
            outer = obj.reach if l == levels_n - 1 else min(obj.reach, obj.d0 * 2 ** (l + 1))
            if l == 0:
                out.append(SampleLevel(None, obj.count, inner, outer))
                continue
            cell = obj.spacing * 2 ** l
            key = np.floor(patch.p / cell).astype(np.int64)
            _, inverse = np.unique(key, axis=0, return_inverse=True)
            inverse = inverse.reshape(-1).astype(np.uint32)
            cluster_of = mi.UInt32(inverse)
            dr.make_opaque(cluster_of)
            n_c = int(inverse.max()) + 1
            # A cluster's power-weighted centroid (per frame) lies in the convex hull of its samples: within
            # ``extent`` of the area-weighted one, which bounds the receivers it can reach whatever the light.
            a = np.bincount(inverse, patch.area, n_c)
            center = np.stack([np.bincount(inverse, patch.p[:, i] * patch.area, n_c) for i in range(3)], 1)
            center /= np.maximum(a, 1e-30)[:, None]
            extent = np.zeros(n_c)
            np.maximum.at(extent, inverse, np.linalg.norm(patch.p - center[inverse], axis=1))
            out.append(SampleLevel(cluster_of, n_c, inner, outer,
                                   center=mi.Point3f(np.ascontiguousarray(center.T, dtype=np.float32)),
                                   extent=mi.Float(extent.astype(np.float32)), extent_max=float(extent.max())))
        return out

    def set_medium(self, key, *, albedo=None, sigma_t=None) -> bool:
        """Change a translucent object's medium; see :meth:`approx.translucent.TranslucentRenderer.set_medium`.

        Returns whether the samples were rebuilt (a ``sigma_t`` edit).
        """
        oid = self.scene_data.object_index(key)
        obj = next((o for o in self.objects if o.object_id == oid), None)
        if obj is None:
            raise UserError(f"object '{key}'", "it is not a translucent object", "give a shape with a medium")
        medium = obj.medium.edited(f"object '{key}'", albedo=albedo, sigma_t=sigma_t)
        if sigma_t is not None:
            self._build({**{o.object_id: o.medium for o in self.objects}, oid: medium})
            return True
        obj.use_medium(medium)
        return False
