"""Stage ``translucent``: dipole splatting of irradiance samples onto the screen (Chen et al. 2012 style).

A translucent object (DESIGN.md section 3: closed shape, ``null`` boundary, homogeneous index-matched
interior) shows only light scattered inside it. Its radiance at a visible point ``xo`` towards the camera
is the diffusion integral over where light entered (:mod:`approx.dipole`, Jensen et al. 2001 eq. 5 with
``Ft = 1``)::
    Lo(xo, wo) = sum_i Phi_i [w_phi phi(|xo - xi|) + (w_E + w_mu mu_o) E(|xo - xi|)]  (+ single scattering)

with ``Phi_i = E_i A_i`` the power entering irradiance sample ``i`` (:mod:`approx.irradiance_samples`).

**Splatting.** Each sample's contribution is scattered (``dr.scatter_reduce``) onto the pixels of its
object within the profile's reach, with a fixed square footprint of lanes per sample (no Python loop over
samples or pixels). A pixel's receiver is the mean position of its G-buffer samples on that object.

**Multiresolution** (Chen et al. 2012; Jensen & Buhler 2002's clustering). The profile is split into
distance bands by a partition of unity in ``log2(d / d0)`` (``d0 = near_spacings * spacing``): level ``l``
has weight ``w_l(d) = max(0, 1 - |clamp(log2(d/d0), 0, L-1) - l|)``, so level 0 takes ``d < 2 d0`` and
level ``l`` the band ``(d0 2^(l-1), d0 2^(l+1))``; the weights sum to 1 at every distance up to the reach.
Level ``l`` splats *clusters* of the samples (voxel cells of size ``spacing 2^l``: summed power, power-
weighted centroid and spread, evaluated at the RMS distance of their samples) onto a screen pyramid ``2^l`` times coarser (receivers: mean positions
of the object's pixels in each block). Per level, clusters shrink by 4 and the footprint in coarse pixels
stays the same, so the work is about the object's pixel count times a constant per level, and the number
of levels grows with ``log(reach / spacing)``: not with the square of the object's size. Coarse levels are
brought back to the pixels by bilinear interpolation weighted by receiver proximity (a joint-bilateral
upsampling in 3D: a coarse receiver far from the pixel's own point -- across a silhouette of the object
itself -- gets no weight).

**What is fixed per view** (:meth:`TranslucentRenderer._static`, once per G-buffer): the object's lanes
(everything after the splats runs on them only, not on the whole frame), each level's receiver pyramid
and the upsampling taps with their final weights, and the splat pairs -- level 0's (sample, pixel) pairs
inside its band, with their profile terms (cached until the medium changes), and for coarser levels the
(cluster, pixel) pairs a cluster can reach whatever the lighting (its power-weighted centroid stays
within the largest sample distance of its area-weighted centre). Pairs are sorted by receiver, so the
atomic adds to one pixel come from neighbouring lanes. Per frame: cluster sums, a profile evaluation per
reachable pair of the coarse levels, the scatter-adds and four gathers per level and lane. On
translucent.xml at 512x512 with 20,000 samples this cut the warm pass from 0.27-0.42 s to 0.04-0.05 s
(2 loaded CPU cores): of the footprints' 4.3 M lanes, 0.45 M pairs remain.

**Everywhere else** (:meth:`TranslucentRenderer.radiance_at`): the object's outgoing light at arbitrary
surface points (texels of lumitexels, DESIGN.md section 4), from the same bands with receivers at the
irradiance samples (static pair lists), interpolated from the nearest samples. For the radiance caches the
clusters may be fixed at their area-weighted centres (``sample_radiance(fixed_clusters=True)``): the sums
are then a cached linear map of the power (12x less CPU on translucent.xml, totals within 0.1 %).

Ground truth: volumetric path tracing (``reference.render_reference(scene, "translucent")``) on the same
pixels.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from matedit.core.errors import UserError
from reference.lights import incident_light

from . import dipole
from .settings import TranslucentSettings
from .irradiance_samples import (IrradianceSamples, direct_irradiance, exact_visibility_fn, poisson_disk_samples,
                                 traced_indirect_irradiance)

__all__ = ["TranslucentSettings", "TranslucentMedium", "TranslucentResult", "SurfaceLookup", "LaneLookup",
           "TranslucentRenderer", "translucent_objects", "medium_of"]


@dataclass(frozen=True)
class TranslucentMedium:
    """Optical parameters of one translucent object (per unit length, scale applied), RGB."""
    sigma_t: np.ndarray
    albedo: np.ndarray

    @property
    def mean_free_path(self) -> float:
        """Mean free path of the densest channel."""
        return float(1.0 / np.max(self.sigma_t))


def medium_of(shape) -> TranslucentMedium | None:
    """The interior medium of a translucent shape, or None for an opaque one.

    Raises
    ------
    UserError
        For parameters outside the model (albedo outside [0, 1], sigma_t <= 0, not finite).
    """
    medium = shape.interior_medium()
    if medium is None:
        return None
    params = mi.traverse(medium)
    keys = list(params.keys())

    def rgb(prefix):
        key = next((k for k in keys if k.startswith(prefix)), None)
        if key is None:
            raise UserError(f"shape '{shape.id()}'", f"its medium has no {prefix} parameter",
                            "use a homogeneous medium with rgb sigma_t and albedo")
        v = np.array(params[key], dtype=np.float64).reshape(-1)
        return np.broadcast_to(v, (3,)).copy() if v.size in (1, 3) else v[:3]

    scale = float(np.array(params["scale"]).reshape(-1)[0]) if "scale" in keys else 1.0
    sigma_t, albedo = rgb("sigma_t") * scale, rgb("albedo")
    where = f"shape '{shape.id()}' (medium)"
    if not np.all(np.isfinite(sigma_t)) or np.any(sigma_t <= 0):
        raise UserError(where, f"sigma_t * scale = {sigma_t.tolist()} is not > 0", "give sigma_t > 0 and scale > 0")
    if not np.all(np.isfinite(albedo)) or np.any(albedo < 0) or np.any(albedo > 1):
        raise UserError(where, f"albedo = {albedo.tolist()} is outside [0, 1]", "give albedo in [0, 1]")
    return TranslucentMedium(sigma_t=sigma_t, albedo=albedo)


def translucent_objects(scene_data) -> list[int]:
    """Object ids of the shapes with an interior medium."""
    return [i for i, s in enumerate(scene_data.shapes) if s.interior_medium() is not None]


# --- camera -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Camera:
    """Pinhole projection of the scene's perspective sensor onto film pixels."""
    world_to_camera: np.ndarray     # 4x4
    cot: float                      # 1 / tan(x_fov / 2)
    width: int
    height: int

    @classmethod
    def of(cls, scene_data) -> "_Camera":
        sensor = scene_data.sensor
        fov = float(np.array(mi.traverse(sensor)["x_fov"]).reshape(-1)[0])
        m = np.array(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
        return cls(np.linalg.inv(m), 1.0 / math.tan(math.radians(fov) / 2), scene_data.width, scene_data.height)

    @property
    def focal_px(self) -> float:
        """Pixels per unit of ``x / z`` (Mitsuba's camera_to_sample with fov_axis x)."""
        return 0.5 * self.cot * self.width

    def depth_np(self, p: np.ndarray) -> np.ndarray:
        return p @ self.world_to_camera[2, :3] + self.world_to_camera[2, 3]

    def project(self, p):
        """Film pixel coordinates (continuous; pixel ``x`` spans ``[x, x + 1)``) and camera depth."""
        m = self.world_to_camera
        row = lambda k: float(m[k, 0]) * p.x + float(m[k, 1]) * p.y + float(m[k, 2]) * p.z + float(m[k, 3])  # noqa: E731
        x, y, z = row(0), row(1), row(2)
        inv_z = 1.0 / dr.maximum(z, 1e-6)
        aspect = self.width / self.height
        # Mitsuba: sample = scale(-0.5, -0.5 aspect) translate(-1, -1/aspect) perspective(fov).
        u = (0.5 - 0.5 * x * self.cot * inv_z) * self.width
        v = (0.5 - 0.5 * aspect * y * self.cot * inv_z) * self.height
        return u, v, z


# --- per-object static data -------------------------------------------------------------------------
@dataclass
class _Level:
    """One level of an object's sample hierarchy (level 0: the samples themselves)."""
    cluster_of: mi.UInt32 | None     # per sample of the object: its cluster (None at level 0)
    count: int                       # clusters
    inner: float                     # band: weight > 0 for inner < d < outer
    outer: float
    center: mi.Point3f | None = None  # per cluster: area-weighted centroid of its samples
    extent: mi.Float | None = None    # per cluster: largest distance of a sample from ``center``
    extent_max: float = 0.0


@dataclass
class _Object:
    object_id: int
    medium: TranslucentMedium
    first: int                       # first sample lane
    count: int
    spacing: float
    reach: float
    d0: float
    levels: list
    sigma_t: mi.Color3f = None       # opaque data (edits do not recompile)
    albedo: mi.Color3f = None


#: Scatter-reduction strategy of the splats (their pairs are sorted by receiver; see _by_receiver).
_SPLAT_MODE = dr.ReduceMode.Auto


def _by_receiver(lanes, receiver):
    """``lanes`` reordered by their receiver (stable; set-up code): the splats' atomic adds to one receiver
    then come from neighbouring lanes, which a local reduction merges before the atomic."""
    lanes_np = np.asarray(lanes, dtype=np.int64)
    if lanes_np.size == 0:
        return lanes
    q = np.asarray(dr.gather(mi.UInt32, receiver, lanes), dtype=np.int64)
    return mi.UInt32(lanes_np[np.argsort(q, kind="stable")].astype(np.uint32))


def _band_weight(d, level: int, levels: int, d0: float, reach: float):
    """``w_l(d)``: the partition of unity over levels in ``log2(d / d0)`` (module docstring)."""
    lam = dr.clip(dr.log2(dr.maximum(d, 1e-30) * (1.0 / d0)), 0.0, float(levels - 1))
    w = dr.maximum(0.0, 1.0 - dr.abs(lam - float(level)))
    return dr.select(d <= reach, w, 0.0)


def _band_weight_np(d, level, levels, d0, reach):
    lam = np.clip(np.log2(np.maximum(d, 1e-30) / d0), 0.0, levels - 1)
    return np.where(d <= reach, np.maximum(0.0, 1.0 - np.abs(lam - level)), 0.0)


@dataclass
class TranslucentResult:
    """The translucent stage at the G-buffer samples.

    Attributes
    ----------
    radiance : mi.Color3f
        Per G-buffer lane: the translucent objects' outgoing radiance (0 on other surfaces and misses).
    multiple, single : mi.Color3f
        Its diffusion and single-scattering parts.
    mask : mi.Bool
        Lanes on translucent objects.
    timings : dict
        Seconds of the last :meth:`TranslucentRenderer.render` (``irradiance_s``, ``splat_s``, ``total_s``).
    stats : dict
        Sample and lane counts per level, footprint cuts.
    """
    radiance: mi.Color3f
    multiple: mi.Color3f
    single: mi.Color3f
    mask: mi.Bool
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


@dataclass
class SurfaceLookup:
    """Interpolation of sample radiance at fixed surface points (:meth:`TranslucentRenderer.prepare_points`)."""
    index: list             # k arrays of mi.UInt32: nearest samples (global lanes)
    weight: list            # k arrays of mi.Float: normalised weights (0 where the point is not translucent)
    mask: mi.Bool


@dataclass
class _ViewLevel:
    """One level's receivers and footprint for a fixed view, and its upsampling taps at the object's lanes."""
    Wl: int
    Hl: int
    cnt: mi.Float
    pos: mi.Point3f
    h: int                  # footprint half-size (coarse pixels)
    cut: bool
    taps: list              # [(mi.UInt32, mi.Float)]: receiver index and normalised weight per lane
    pairs: tuple = None     # levels >= 1: (cluster, receiver, receiver position) it can reach


@dataclass
class _ViewData:
    """An object's view-dependent splat data (:meth:`TranslucentRenderer._static`)."""
    gbuffer: object
    lanes: mi.UInt32        # G-buffer lanes on the object
    px: mi.UInt32
    py: mi.UInt32
    levels: list            # of _ViewLevel
    pairs0: tuple           # level 0: (sample, receiver, distance) of the pairs inside the band
    lanes0: int             # level-0 footprint lanes before compaction (stats)
    terms0: tuple | None    # (albedo array they were computed with, t_phi, t_E)


@dataclass
class LaneLookup:
    """:class:`SurfaceLookup` of the lanes of a larger array that lie on translucent objects."""
    lanes: mi.UInt32        # those lanes
    points: SurfaceLookup | None
    width: int              # lanes of the full array


class TranslucentRenderer:
    """Irradiance samples, their hierarchy, and the splatting of the translucent stage for one scene.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    settings : TranslucentSettings, optional
    visibility : callable, optional
        ``visibility(light_index, p, ng, active) -> mi.Float`` for the lights (``ShadowAtlas.visibility``);
        default exact shadow rays.

    Notes
    -----
    Construction places the samples and builds the hierarchy (host, once per geometry). :meth:`render`
    (per frame) computes the irradiance, the cluster sums and the splats; medium parameters are opaque
    Dr.Jit data (:meth:`set_medium`), so an edit re-renders without compiling.
    """

    def __init__(self, scene_data, settings: TranslucentSettings | None = None, *, visibility=None,
                 media: dict | None = None):
        self.settings = (settings or TranslucentSettings()).validate()
        self.scene_data = scene_data
        self.visibility = visibility or exact_visibility_fn(scene_data.scene)
        self.camera = _Camera.of(scene_data)
        self._build(media or {})

    def _build(self, media: dict) -> None:
        """Samples, hierarchy and medium arrays of every translucent object (host, once per geometry).

        ``media`` maps object ids to a :class:`TranslucentMedium` replacing the shape's own (an edit).
        """
        t0 = time.perf_counter()
        objects: list[_Object] = []          # assigned at the end: a refused edit leaves the renderer as it was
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
            obj = _Object(object_id=oid, medium=medium, first=first, count=patch.count, spacing=spacing,
                          reach=max(reach, spacing), d0=self.settings.near_spacings * spacing, levels=[])
            self._set_medium_arrays(obj)
            objects.append(obj)
            patches.append(patch)
            first += patch.count
        for obj, patch in zip(objects, patches):
            obj.levels = self._hierarchy(obj, patch)
        self.objects = objects
        self.samples = IrradianceSamples.from_patches([o.object_id for o in objects], patches)
        self._indirect = None
        self._sample_pairs = None
        self._fixed_terms = None
        self._views = {}
        self.setup_s = time.perf_counter() - t0

    # -- construction -----------------------------------------------------------------------------
    def _spacing(self, shape, medium: TranslucentMedium) -> float:
        area = float(np.asarray(shape.surface_area()).reshape(-1)[0])
        if self.settings.sample_count is not None:
            return math.sqrt(area / (1.86 * self.settings.sample_count))   # measured area per sample 1.86 s^2
        cap = math.sqrt(area / (1.86 * self.settings.min_samples))
        return min(self.settings.spacing_mfp * medium.mean_free_path, cap)

    def _hierarchy(self, obj: _Object, patch) -> list:
        levels_n = 1
        while obj.d0 * 2 ** (levels_n - 1) < obj.reach:
            levels_n += 1
        out = []
        for l in range(levels_n):
            inner = 0.0 if l == 0 else obj.d0 * 2 ** (l - 1)
            outer = obj.reach if l == levels_n - 1 else min(obj.reach, obj.d0 * 2 ** (l + 1))
            if l == 0:
                out.append(_Level(None, obj.count, inner, outer))
                continue
            cell = obj.spacing * 2 ** l
            key = np.floor(patch.p / cell).astype(np.int64)
            _, inverse = np.unique(key, axis=0, return_inverse=True)
            inverse = inverse.reshape(-1).astype(np.uint32)
            cluster_of = mi.UInt32(inverse)
            dr.make_opaque(cluster_of)
            n_c = int(inverse.max()) + 1
            # A cluster's power-weighted centroid (per frame) lies in the convex hull of its samples: within
            # ``extent`` of the area-weighted one, which fixes the receivers it can reach (see _static).
            a = np.bincount(inverse, patch.area, n_c)
            center = np.stack([np.bincount(inverse, patch.p[:, i] * patch.area, n_c) for i in range(3)], 1)
            center /= np.maximum(a, 1e-30)[:, None]
            extent = np.zeros(n_c)
            np.maximum.at(extent, inverse, np.linalg.norm(patch.p - center[inverse], axis=1))
            out.append(_Level(cluster_of, n_c, inner, outer,
                              center=mi.Point3f(np.ascontiguousarray(center.T, dtype=np.float32)),
                              extent=mi.Float(extent.astype(np.float32)), extent_max=float(extent.max())))
        return out

    def _set_medium_arrays(self, obj: _Object) -> None:
        obj.sigma_t = mi.Color3f(*[mi.Float(float(v)) for v in obj.medium.sigma_t])
        obj.albedo = mi.Color3f(*[mi.Float(float(v)) for v in obj.medium.albedo])
        dr.make_opaque(obj.sigma_t, obj.albedo)

    def set_medium(self, key, *, albedo=None, sigma_t=None) -> bool:
        """Change a translucent object's medium.

        An albedo edit is data (opaque arrays): the next :meth:`render` recompiles nothing, and the samples,
        hierarchy and view data stay. A ``sigma_t`` edit changes the sample spacing (one mean free path),
        the profile's reach and so the hierarchy: every object's samples and hierarchy are rebuilt
        (:meth:`_build`, deterministic from the seed) and the view data dropped -- a cold start of this
        renderer (seconds), after which ``samples`` is a new object.

        Parameters
        ----------
        key : int or str
            Object id or name.
        albedo : float or sequence of 3 floats, optional
            Single-scattering albedo in [0, 1].
        sigma_t : float or sequence of 3 floats, optional
            Extinction per unit length (the scene's ``scale`` applied), > 0.

        Returns
        -------
        bool
            Whether the samples were rebuilt (a ``sigma_t`` edit).

        Raises
        ------
        UserError
            For an object without a medium, or values outside the model.
        """
        oid = self.scene_data.object_index(key)
        obj = next((o for o in self.objects if o.object_id == oid), None)
        if obj is None:
            raise UserError(f"object '{key}'", "it is not a translucent object", "give a shape with a medium")

        def rgb(value, name):
            v = np.broadcast_to(np.asarray(value, dtype=np.float64).reshape(-1), (3,)).copy()
            bad = np.any(v < 0) or np.any(v > 1) if name == "albedo" else np.any(v <= 0)
            if not np.all(np.isfinite(v)) or bad:
                want = "in [0, 1]" if name == "albedo" else "> 0"
                raise UserError(f"object '{key}'", f"{name} = {v.tolist()} is not {want}", f"give {name} {want}")
            return v
        a = rgb(albedo, "albedo") if albedo is not None else obj.medium.albedo
        st = rgb(sigma_t, "sigma_t") if sigma_t is not None else obj.medium.sigma_t
        medium = TranslucentMedium(st, a)
        if sigma_t is not None:
            self._build({**{o.object_id: o.medium for o in self.objects}, oid: medium})
            return True
        obj.medium = medium
        self._set_medium_arrays(obj)
        return False

    # -- irradiance -------------------------------------------------------------------------------
    def set_indirect(self, irradiance) -> None:
        """Indirect irradiance at the samples (mi.Color3f, one per sample, e.g. from the radiance caches)."""
        self._indirect = mi.Color3f(irradiance)

    def indirect_irradiance(self) -> "mi.Color3f":
        """Indirect irradiance at the samples (computed once for ``indirect = traced``; cached)."""
        mode = self.settings.indirect
        if mode == "none" or self.samples.count == 0:
            return mi.Color3f(0.0)
        if self._indirect is None:
            if mode == "external":
                return mi.Color3f(0.0)
            integrator = mi.load_dict({"type": "volpath"}) if mode == "path" else None
            self._indirect = traced_indirect_irradiance(self.scene_data, self.samples, self.visibility,
                                                        rays=self.settings.indirect_rays, seed=self.settings.seed,
                                                        integrator=integrator)
        return self._indirect

    def sample_irradiance(self, indirect=None) -> "mi.Color3f":
        """Irradiance entering every sample: lights through ``visibility``, plus indirect (not evaluated).

        Parameters
        ----------
        indirect : mi.Color3f, optional
            Indirect irradiance per sample to use instead of :meth:`indirect_irradiance`.
        """
        E = direct_irradiance(self.samples, self.scene_data.lights, self.visibility)
        return E + (self.indirect_irradiance() if indirect is None else indirect)

    # -- frame ------------------------------------------------------------------------------------
    def render(self, gbuffer) -> TranslucentResult:
        """Translucent radiance at the G-buffer samples.

        Parameters
        ----------
        gbuffer : approx.gbuffer.GBuffer

        Returns
        -------
        TranslucentResult
            Evaluated.
        """
        t0 = time.perf_counter()
        pts, n_lanes = gbuffer.points, gbuffer.size
        E = self.sample_irradiance()
        power = E * self.samples.area
        dr.eval(power)
        dr.sync_thread()            # the LLVM backend runs kernels asynchronously: wait before timing
        t1 = time.perf_counter()
        multiple = dr.zeros(mi.Color3f, n_lanes)
        single = dr.zeros(mi.Color3f, n_lanes)
        mask = dr.zeros(mi.Bool, n_lanes)
        stats = {"samples": self.samples.count, "levels": []}
        for obj in self.objects:
            mine = pts.valid & (pts.object_id == obj.object_id)
            mask |= mine
            s_phi, s_E, st, view = self._splat_object(obj, power, gbuffer, mine)
            stats["levels"].append(st)
            w = dipole.profile_weights(self.settings.model)
            mu_o = dr.abs(dr.dot(dr.gather(mi.Vector3f, pts.n, view.lanes), dr.gather(mi.Vector3f, gbuffer.wo, view.lanes)))
            L = w.w_phi * s_phi + (w.w_E + w.w_mu * mu_o) * s_E
            dr.scatter(multiple, L, view.lanes)
            if self.settings.single_scattering:
                single = dr.select(mine, self._single(obj, pts, gbuffer.wo, mine), single)
        radiance = multiple + single
        ok = dr.isfinite(radiance.x) & dr.isfinite(radiance.y) & dr.isfinite(radiance.z)
        radiance = dr.select(mask & ok, dr.maximum(radiance, 0.0), mi.Color3f(0.0))
        dr.eval(radiance, multiple, mask)
        if self.settings.single_scattering:   # else a literal zero: nothing allocated for it
            dr.eval(single)
        dr.sync_thread()
        t2 = time.perf_counter()
        return TranslucentResult(radiance=radiance, multiple=multiple, single=single, mask=mask,
                                 timings={"irradiance_s": t1 - t0, "splat_s": t2 - t1, "total_s": t2 - t0},
                                 stats=stats)

    def _single(self, obj, pts, wo, active):
        """Single scattering of the half space at each lane (the lane's own light and visibility)."""
        n = dr.select(dr.dot(pts.n, wo) < 0.0, -pts.n, pts.n)      # towards the viewer: outside
        mu_o = dr.abs(dr.dot(n, wo))
        L = mi.Color3f(0.0)
        for index, light in enumerate(self.scene_data.lights):
            wi, dist, e_perp = incident_light(light, pts.p)
            mu_i = dr.dot(n, wi)
            ok = active & (mu_i > 0.0) & (dist > 0.0)
            v = self.visibility(index, pts.p, pts.ng, ok)
            e = dr.select(ok, e_perp * mu_i * v, mi.Color3f(0.0))
            e = dr.select(dr.isfinite(e.x) & dr.isfinite(e.y) & dr.isfinite(e.z), e, mi.Color3f(0.0))
            L += dipole.single_scattering(e, obj.albedo, dr.maximum(mu_i, 0.0), mu_o)
        return L

    # -- splatting --------------------------------------------------------------------------------
    def _clusters(self, obj: _Object, level: _Level, power):
        """Clusters of a level (level 0: the samples): centroid, power, footprint radius, spread.

        The spread ``sigma_c^2`` is the power-weighted mean squared distance of the cluster's samples from
        its centroid: for any receiver ``x``, ``mean |x - x_i|^2 = |x - c|^2 + sigma_c^2`` exactly, so the
        cluster is evaluated at the RMS distance ``sqrt(|x - c|^2 + sigma_c^2)``, not at its (closer)
        centroid. The footprint is that of the cluster's mean sample (the blur of one sample).
        """
        lanes = dr.arange(mi.UInt32, obj.count) + obj.first
        p = dr.gather(mi.Point3f, self.samples.p, lanes)
        phi = dr.gather(mi.Color3f, power, lanes)
        area = dr.gather(mi.Float, self.samples.area, lanes)
        if level.cluster_of is None:
            return p, phi, dr.sqrt(area * (1.0 / math.pi)), dr.zeros(mi.Float, obj.count)
        # Power-weighted moments (luminance), area-weighted where unlit.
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
        return centroid, C, footprint, spread2

    def _receivers(self, gbuffer, mine, level: int):
        """Receiver pyramid level: per coarse pixel, the count and mean position of the object's samples."""
        W, H, spp = gbuffer.width, gbuffer.height, gbuffer.spp
        Wl, Hl = (W + (1 << level) - 1) >> level, (H + (1 << level) - 1) >> level
        lane = dr.arange(mi.UInt32, gbuffer.size)
        pix = lane // spp
        x, y = (pix % W) >> level, (pix // W) >> level
        q = y * Wl + x
        cnt = dr.zeros(mi.Float, Wl * Hl)
        pos = dr.zeros(mi.Point3f, Wl * Hl)
        dr.scatter_reduce(dr.ReduceOp.Add, cnt, 1.0, q, mine)
        dr.scatter_reduce(dr.ReduceOp.Add, pos, mi.Point3f(gbuffer.points.p), q, mine)
        pos = pos / dr.maximum(cnt, 1.0)
        dr.eval(cnt, pos)
        return Wl, Hl, cnt, pos

    def _footprint(self, obj: _Object, level: _Level, l: int, z_min: float) -> tuple[int, bool]:
        r = level.outer
        near = z_min - r
        want = math.inf if near <= 1e-6 else self.camera.focal_px * r / near / (1 << l)
        h = int(math.ceil(want)) + 1 if math.isfinite(want) else self.settings.max_footprint + 1
        return min(h, self.settings.max_footprint), h > self.settings.max_footprint

    def _static(self, obj: _Object, gbuffer, mine) -> "_ViewData":
        """What the splats of one object need that depends on the view only (cached per G-buffer).

        The object's lanes (compressed), per level the receiver pyramid and, at the lanes, the four upsampling
        taps with their final weights; and level 0's (sample, pixel) pairs that fall inside the band (the
        samples do not move; their profile terms are cached per medium, :meth:`_level0_terms`).
        """
        key = (self.objects.index(obj), id(gbuffer))
        view = self._views.get(key)
        if view is not None and view.gbuffer is gbuffer:
            return view
        dr.eval(mine)
        lanes = dr.compress(mine)
        pix = lanes // gbuffer.spp
        px, py = pix % gbuffer.width, pix // gbuffer.width
        p = dr.gather(mi.Point3f, gbuffer.points.p, lanes)
        host_p = self.samples.host[self.objects.index(obj)].p
        z_min = float(np.min(self.camera.depth_np(host_p))) if obj.count else 1.0
        levels = []
        for l, level in enumerate(obj.levels):
            Wl, Hl, cnt, pos = self._receivers(gbuffer, mine, l)
            h, cut = self._footprint(obj, level, l, z_min)
            taps = self._upsample_taps(cnt, pos, Wl, Hl, l, px, py, p, obj)
            lv = _ViewLevel(Wl, Hl, cnt, pos, h, cut, taps)
            if l > 0:
                lv.pairs = self._candidate_pairs(obj, level, l, lv, z_min)
            levels.append(lv)
        # Level 0: the pairs of the fixed samples that reach a receiver within the band.
        lv0 = levels[0]
        k = 2 * lv0.h + 1
        idx = dr.arange(mi.UInt32, obj.count * k * k)
        c, o = idx // (k * k), idx % (k * k)
        cp = dr.gather(mi.Point3f, self.samples.p, c + obj.first)
        q, active, d = self._footprint_lanes(cp, o, k, lv0.h, 0, lv0, obj, obj.levels[0])
        dr.eval(active)
        keep = _by_receiver(dr.compress(active), q)
        pairs0 = (dr.gather(mi.UInt32, c, keep), dr.gather(mi.UInt32, q, keep), dr.gather(mi.Float, d, keep))
        dr.eval(pairs0)
        view = _ViewData(gbuffer, lanes, px, py, levels, pairs0, dr.width(idx), None)
        self._views[key] = view
        return view

    def _candidate_pairs(self, obj: _Object, level: _Level, l: int, lv: "_ViewLevel", z_min: float):
        """(cluster, receiver) pairs a cluster of level ``l >= 1`` can reach, whatever the lighting.

        Its centroid moves with the power, within ``extent`` of the area-weighted centre: receivers within
        ``outer + extent`` of that centre, searched in the footprint widened by the extent's projection.
        Per frame only these pairs are evaluated (about a tenth of the footprint's lanes on translucent.xml).
        """
        near = z_min - level.outer - level.extent_max
        grow = level.extent_max / near * self.camera.focal_px / (1 << l) if near > 1e-6 else self.settings.max_footprint
        h = min(lv.h + int(math.ceil(grow)) + 1, self.settings.max_footprint + 1)
        k = 2 * h + 1
        idx = dr.arange(mi.UInt32, level.count * k * k)
        c, o = idx // (k * k), idx % (k * k)
        cp = dr.gather(mi.Point3f, level.center, c)
        q, inside = self._footprint_receivers(cp, o, k, h, l, lv)
        active = inside & (dr.gather(mi.Float, lv.cnt, q, inside) > 0.0)
        rp = dr.gather(mi.Point3f, lv.pos, q, active)
        active &= dr.norm(rp - cp) < level.outer + dr.gather(mi.Float, level.extent, c)
        dr.eval(active)
        keep = _by_receiver(dr.compress(active), q)
        out = (dr.gather(mi.UInt32, c, keep), dr.gather(mi.UInt32, q, keep), dr.gather(mi.Point3f, rp, keep))
        dr.eval(out)
        return out

    def _footprint_receivers(self, cp, o, k: int, h: int, l: int, lv):
        """Receiver cell ``q`` of level ``l``'s screen grid under lane ``o`` of the ``k x k`` footprint (half-width
        ``h``) around the projection of ``cp``, and whether that cell is on screen (in front of the camera)."""
        dx, dy = mi.Int32(o % k) - h, mi.Int32(o // k) - h
        u, v, z = self.camera.project(cp)
        scale = 1.0 / (1 << l)
        qx = mi.Int32(dr.floor(u * scale)) + dx
        qy = mi.Int32(dr.floor(v * scale)) + dy
        inside = (qx >= 0) & (qy >= 0) & (qx < lv.Wl) & (qy < lv.Hl) & (z > 0.0)
        return mi.UInt32(dr.select(inside, qy * lv.Wl + qx, 0)), inside

    def _footprint_lanes(self, cp, o, k: int, h: int, l: int, lv, obj: _Object, level: _Level):
        """Receiver index, activity and distance of the ``k x k`` footprint lanes around cluster points ``cp``."""
        q, inside = self._footprint_receivers(cp, o, k, h, l, lv)
        rc = dr.gather(mi.Float, lv.cnt, q, inside)
        active = inside & (rc > 0.0)
        rp = dr.gather(mi.Point3f, lv.pos, q, active)
        d = dr.norm(rp - cp)
        wband = _band_weight(d, l, len(obj.levels), obj.d0, obj.reach)
        active &= (wband > 0.0) & (d < level.outer)
        return q, active, d

    def _level0_terms(self, obj: _Object, view: "_ViewData"):
        """Band-weighted profile terms of level 0's pairs (cached until the medium changes)."""
        if view.terms0 is None or view.terms0[0] is not obj.albedo:
            c, q, d = view.pairs0
            wband = _band_weight(d, 0, len(obj.levels), obj.d0, obj.reach)
            foot = dr.sqrt(dr.gather(mi.Float, self.samples.area, c + obj.first) * (1.0 / math.pi))
            t_phi, t_E = dipole.profile_terms(d, obj.sigma_t, obj.albedo, self.settings.model, footprint=foot)
            t_phi, t_E = t_phi * wband, t_E * wband
            dr.eval(t_phi, t_E)
            view.terms0 = (obj.albedo, t_phi, t_E)
        return view.terms0[1], view.terms0[2]

    def _splat_object(self, obj: _Object, power, gbuffer, mine):
        """Diffusion sums ``(S_phi, S_E)`` at the object's lanes (``view.lanes``), per-level stats, view data."""
        view = self._static(obj, gbuffer, mine)
        n_obj = dr.width(view.lanes)
        s_phi = dr.zeros(mi.Color3f, n_obj)
        s_E = dr.zeros(mi.Color3f, n_obj)
        stats = []
        for l, level in enumerate(obj.levels):
            lv = view.levels[l]
            acc_phi = dr.zeros(mi.Color3f, lv.Wl * lv.Hl)
            acc_E = dr.zeros(mi.Color3f, lv.Wl * lv.Hl)
            k = 2 * lv.h + 1
            if l == 0:
                c, q, _ = view.pairs0
                t_phi, t_E = self._level0_terms(obj, view)
                flux = dr.gather(mi.Color3f, power, c + obj.first)
                dr.scatter_reduce(dr.ReduceOp.Add, acc_phi, flux * t_phi, q, mode=_SPLAT_MODE)
                dr.scatter_reduce(dr.ReduceOp.Add, acc_E, flux * t_E, q, mode=_SPLAT_MODE)
                lanes_n = dr.width(c)
            else:
                c_p, c_phi, c_foot, c_spread2 = self._clusters(obj, level, power)
                c, q, rp = lv.pairs                     # the pairs it can reach (_candidate_pairs)
                d = dr.norm(rp - dr.gather(mi.Point3f, c_p, c))
                wband = _band_weight(d, l, len(obj.levels), obj.d0, obj.reach)
                active = (wband > 0.0) & (d < level.outer)
                r_eff = dr.sqrt(dr.square(d) + dr.gather(mi.Float, c_spread2, c))
                t_phi, t_E = dipole.profile_terms(r_eff, obj.sigma_t, obj.albedo, self.settings.model,
                                                  footprint=dr.gather(mi.Float, c_foot, c))
                flux = dr.gather(mi.Color3f, c_phi, c) * wband
                dr.scatter_reduce(dr.ReduceOp.Add, acc_phi, flux * t_phi, q, active, mode=_SPLAT_MODE)
                dr.scatter_reduce(dr.ReduceOp.Add, acc_E, flux * t_E, q, active, mode=_SPLAT_MODE)
                lanes_n = dr.width(c)
            a_phi, a_E = self._upsample(acc_phi, acc_E, lv.taps)
            s_phi += a_phi
            s_E += a_E
            stats.append({"level": l, "clusters": level.count, "footprint": k, "lanes": lanes_n,
                          "band": [level.inner, level.outer], "cut": lv.cut})
        return s_phi, s_E, stats, view

    def _upsample_taps(self, cnt, pos, Wl, Hl, l, px, py, p, obj):
        """Upsampling of level ``l`` to lanes at pixels ``(px, py)``, points ``p``: bilinear, weighted by
        receiver proximity (module docstring); returns four ``(index, weight)`` taps, weights normalised."""
        if l == 0:
            return [(py * Wl + px, dr.full(mi.Float, 1.0, dr.width(px)))]
        scale = 1.0 / (1 << l)
        fx = (mi.Float(px) + 0.5) * scale - 0.5
        fy = (mi.Float(py) + 0.5) * scale - 0.5
        x0, y0 = dr.floor(fx), dr.floor(fy)
        tx, ty = fx - x0, fy - y0
        sigma = self.settings.upsample_sigma * obj.spacing * (1 << l)
        inv2s2 = 1.0 / (2.0 * sigma * sigma)
        taps = []
        wsum, wsum_plain = mi.Float(0.0), mi.Float(0.0)
        for ox, oy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            qx, qy = mi.Int32(x0) + ox, mi.Int32(y0) + oy
            ok = (qx >= 0) & (qy >= 0) & (qx < Wl) & (qy < Hl)
            q = mi.UInt32(dr.select(ok, qy * Wl + qx, 0))
            ok &= dr.gather(mi.Float, cnt, q, ok) > 0.0
            bil = (tx if ox else 1.0 - tx) * (ty if oy else 1.0 - ty)
            rp = dr.gather(mi.Point3f, pos, q, ok)
            w_plain = dr.select(ok, bil + 1e-6, 0.0)
            w = w_plain * dr.exp(-dr.squared_norm(rp - p) * inv2s2)
            taps.append((q, w, w_plain))
            wsum += w
            wsum_plain += w_plain
        # Where every proximity weight vanishes (a receiver far from all four coarse ones), plain bilinear.
        good = wsum > 1e-4 * wsum_plain
        inv = dr.select(good, 1.0 / dr.maximum(wsum, 1e-30), 1.0 / dr.maximum(wsum_plain, 1e-30))
        out = []
        for q, w, w_plain in taps:
            wt = dr.select(good, w, w_plain) * inv
            dr.eval(q, wt)
            out.append((q, wt))
        return out

    def _upsample(self, acc_phi, acc_E, taps):
        """A level's sums at the object's lanes from its precomputed taps."""
        phi, E = mi.Color3f(0.0), mi.Color3f(0.0)
        for q, w in taps:
            active = w > 0.0
            phi += w * dr.gather(mi.Color3f, acc_phi, q, active)
            E += w * dr.gather(mi.Color3f, acc_E, q, active)
        return phi, E

    # -- light at arbitrary surface points (lumitexels) -----------------------------------------------
    def _pairs(self):
        """Static (cluster, receiver sample, level) pair lists of every object, for sample radiance."""
        if self._sample_pairs is not None:
            return self._sample_pairs
        pairs = []
        for k, obj in enumerate(self.objects):
            host = self.samples.host[k]
            tree = cKDTree(host.p)
            for l, level in enumerate(obj.levels):
                if level.cluster_of is None:
                    centers, margin = host.p, 0.0
                else:
                    inv = np.array(level.cluster_of, dtype=np.int64)
                    w = np.bincount(inv, minlength=level.count)
                    centers = np.stack([np.bincount(inv, host.p[:, a] * host.area, level.count)
                                        / np.maximum(np.bincount(inv, host.area, level.count), 1e-30)
                                        for a in range(3)], axis=1)
                    margin = math.sqrt(3) * obj.spacing * 2 ** l
                    del w
                lists = tree.query_ball_point(centers, level.outer + margin)
                c_idx = np.repeat(np.arange(len(lists)), [len(x) for x in lists]).astype(np.uint32)
                r_idx = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists]).astype(np.uint32) \
                    if len(lists) else np.zeros(0, np.uint32)
                pairs.append((k, l, mi.UInt32(c_idx), mi.UInt32(r_idx), len(c_idx)))
        self._sample_pairs = pairs
        return pairs

    def _fixed_cluster_terms(self):
        """Band-weighted profile terms of :meth:`_pairs` with the clusters at their area-weighted centres.

        Per (cluster, receiver sample) pair with a band weight > 0 (the others dropped), sorted by
        receiver: ``(k, l, cluster, receiver lane, t_phi, t_E)``. Light-independent: cached until the
        medium changes (:meth:`set_medium` gives new medium arrays).
        """
        key = [(o.sigma_t, o.albedo) for o in self.objects]
        cached = self._fixed_terms
        if cached is not None and all(a is c and b is d for (a, b), (c, d) in zip(cached[0], key)):
            return cached[1]
        area = mi.Color3f(self.samples.area, self.samples.area, self.samples.area)
        out = []
        for k, l, c_idx, r_idx, n_pairs in self._pairs():
            if n_pairs == 0:
                continue
            obj = self.objects[k]
            c_p, _, c_foot, c_spread2 = self._clusters(obj, obj.levels[l], area)   # area-weighted
            d = dr.norm(dr.gather(mi.Point3f, self.samples.p, r_idx + obj.first) - dr.gather(mi.Point3f, c_p, c_idx))
            wband = _band_weight(d, l, len(obj.levels), obj.d0, obj.reach)
            dr.eval(wband)
            keep = _by_receiver(dr.compress(wband > 0.0), r_idx)
            if dr.width(keep) == 0:                         # no pair of this level within its band
                continue
            c_k, r_k = dr.gather(mi.UInt32, c_idx, keep), dr.gather(mi.UInt32, r_idx, keep)
            d_k, w_k = dr.gather(mi.Float, d, keep), dr.gather(mi.Float, wband, keep)
            r_eff = dr.sqrt(dr.square(d_k) + dr.gather(mi.Float, c_spread2, c_k))
            t_phi, t_E = dipole.profile_terms(r_eff, obj.sigma_t, obj.albedo, self.settings.model,
                                              footprint=dr.gather(mi.Float, c_foot, c_k))
            t_phi, t_E = t_phi * w_k, t_E * w_k
            r_lane = r_k + obj.first
            dr.eval(c_k, r_lane, t_phi, t_E)
            out.append((k, l, c_k, r_lane, t_phi, t_E))
        self._fixed_terms = (key, out)
        return out

    def sample_radiance(self, power=None, *, fixed_clusters: bool = False):
        """Diffusion terms ``(S_phi, S_E)`` at every irradiance sample (mi.Color3f each, evaluated).

        Parameters
        ----------
        power : mi.Color3f, optional
            Power entering each sample (default: :meth:`sample_irradiance` times the areas).
        fixed_clusters : bool
            Evaluate each coarse level's clusters at their area-weighted centre and spread instead of the
            power-weighted ones (default False). The sums are then linear in the power, with profile terms
            cached per medium (:meth:`_fixed_cluster_terms`): per call, cluster power sums, one gather,
            multiply and scatter-add per pair -- no profile evaluation. For the light of the objects seen
            by the radiance caches' texels (:meth:`approx.prc.PRCRenderer.add_translucent_light`); measured
            on translucent.xml (4,636 samples, 2.1 M pairs, 2 loaded cores) about 0.12 s CPU less per call.
        """
        if power is None:
            power = self.sample_irradiance() * self.samples.area
        if fixed_clusters:
            s_phi = dr.zeros(mi.Color3f, self.samples.count)
            s_E = dr.zeros(mi.Color3f, self.samples.count)
            sums = {}
            for k, l, c_k, r_lane, t_phi, t_E in self._fixed_cluster_terms():
                obj = self.objects[k]
                level = obj.levels[l]
                if (k, l) not in sums:
                    lanes = dr.arange(mi.UInt32, obj.count) + obj.first
                    phi = dr.gather(mi.Color3f, power, lanes)
                    if level.cluster_of is not None:
                        total = dr.zeros(mi.Color3f, level.count)
                        dr.scatter_reduce(dr.ReduceOp.Add, total, phi, level.cluster_of)
                        phi = total
                    dr.eval(phi)
                    sums[(k, l)] = phi
                flux = dr.gather(mi.Color3f, sums[(k, l)], c_k)
                dr.scatter_reduce(dr.ReduceOp.Add, s_phi, flux * t_phi, r_lane, mode=_SPLAT_MODE)
                dr.scatter_reduce(dr.ReduceOp.Add, s_E, flux * t_E, r_lane, mode=_SPLAT_MODE)
            dr.eval(s_phi, s_E)
            return s_phi, s_E
        s_phi = dr.zeros(mi.Color3f, self.samples.count)
        s_E = dr.zeros(mi.Color3f, self.samples.count)
        for k, l, c_idx, r_idx, n_pairs in self._pairs():
            if n_pairs == 0:
                continue
            obj = self.objects[k]
            level = obj.levels[l]
            c_p, c_phi, c_foot, c_spread2 = self._clusters(obj, level, power)
            cp = dr.gather(mi.Point3f, c_p, c_idx)
            rp = dr.gather(mi.Point3f, self.samples.p, r_idx + obj.first)
            d = dr.norm(rp - cp)
            wband = _band_weight(d, l, len(obj.levels), obj.d0, obj.reach)
            r_eff = dr.sqrt(dr.square(d) + dr.gather(mi.Float, c_spread2, c_idx))
            t_phi, t_E = dipole.profile_terms(r_eff, obj.sigma_t, obj.albedo, self.settings.model,
                                              footprint=dr.gather(mi.Float, c_foot, c_idx))
            flux = dr.gather(mi.Color3f, c_phi, c_idx) * wband
            active = wband > 0.0
            dr.scatter_reduce(dr.ReduceOp.Add, s_phi, flux * t_phi, r_idx + obj.first, active)
            dr.scatter_reduce(dr.ReduceOp.Add, s_E, flux * t_E, r_idx + obj.first, active)
        dr.eval(s_phi, s_E)
        return s_phi, s_E

    def prepare_points(self, p, object_id, *, k: int = 4) -> SurfaceLookup:
        """Interpolation weights of surface points from their object's nearest samples (host, static points).

        Parameters
        ----------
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
        for j, obj in enumerate(self.objects):
            sel = np.flatnonzero(ids == obj.object_id)
            if len(sel) == 0 or obj.count == 0:
                continue
            kk = min(k, obj.count)
            dist, nn = cKDTree(self.samples.host[j].p).query(P[sel], k=kk)
            dist, nn = dist.reshape(len(sel), kk), nn.reshape(len(sel), kk)
            w = 1.0 / (dist * dist + (0.25 * obj.spacing) ** 2)
            w /= w.sum(axis=1, keepdims=True)
            index[:kk, sel] = (nn + obj.first).T
            weight[:kk, sel] = w.T
        mask = mi.Bool(np.isin(ids, [o.object_id for o in self.objects]))
        return SurfaceLookup([mi.UInt32(index[i]) for i in range(k)], [mi.Float(weight[i]) for i in range(k)], mask)

    def radiance_at(self, lookup: SurfaceLookup, n, wo, sample_terms=None) -> "mi.Color3f":
        """Outgoing radiance of translucent objects at prepared surface points towards ``wo``.

        For the radiance caches: a lumitexel texel that sees a translucent object reads its light here.

        Parameters
        ----------
        lookup : SurfaceLookup
            From :meth:`prepare_points`.
        n, wo : mi.Vector3f
            Surface normals at the points and unit directions from the points towards the viewer (the
            cache); only ``|n . wo|`` matters.
        sample_terms : (mi.Color3f, mi.Color3f), optional
            :meth:`sample_radiance` of this frame, to share it between calls.

        Returns
        -------
        mi.Color3f
            Zero where the point is not on a translucent object. Multiple scattering only.
        """
        s_phi, s_E = sample_terms or self.sample_radiance()
        phi, E = mi.Color3f(0.0), mi.Color3f(0.0)
        for idx, w in zip(lookup.index, lookup.weight):
            active = lookup.mask & (w > 0.0)
            phi += w * dr.gather(mi.Color3f, s_phi, idx, active)
            E += w * dr.gather(mi.Color3f, s_E, idx, active)
        wts = dipole.profile_weights(self.settings.model)
        L = wts.w_phi * phi + (wts.w_E + wts.w_mu * dr.abs(dr.dot(n, wo))) * E
        ok = lookup.mask & dr.isfinite(L.x) & dr.isfinite(L.y) & dr.isfinite(L.z)
        return dr.select(ok, dr.maximum(L, 0.0), mi.Color3f(0.0))

    def prepare_lanes(self, p, object_id, active=True) -> "LaneLookup":
        """:meth:`prepare_points` for the lanes of a large Dr.Jit array that lie on translucent objects.

        Only those lanes are looked up (compressed on the device, then prepared on the host): the hit
        records of the lumitexels are millions of lanes, of which the few on translucent objects matter.

        Parameters
        ----------
        p : mi.Point3f
        object_id : mi.UInt32
        active : mi.Bool, optional
        """
        width = dr.width(object_id)
        on = dr.zeros(mi.Bool, width)
        for obj in self.objects:                              # translucent objects (a handful), not lanes
            on |= object_id == obj.object_id                  # set-up code: a literal id is fine
        on &= mi.Bool(active)
        dr.eval(on)
        lanes = dr.compress(on)
        n = dr.width(lanes)
        if n == 0:
            return LaneLookup(lanes, None, width)
        sub = self.prepare_points(dr.gather(mi.Point3f, p, lanes), dr.gather(mi.UInt32, object_id, lanes))
        return LaneLookup(lanes, sub, width)

    def radiance_at_lanes(self, lookup: "LaneLookup", n, wo, sample_terms=None) -> "mi.Color3f":
        """:meth:`radiance_at` on prepared lanes (:meth:`prepare_lanes`), zero on the other lanes (evaluated).

        Parameters
        ----------
        lookup : LaneLookup
        n, wo : mi.Vector3f
            Per lane of the full array: normals and directions towards the viewer.
        sample_terms : (mi.Color3f, mi.Color3f), optional
            :meth:`sample_radiance` of this frame.
        """
        out = dr.zeros(mi.Color3f, lookup.width)
        if lookup.points is None:
            return out
        L = self.radiance_at(lookup.points, dr.gather(mi.Vector3f, n, lookup.lanes),
                             dr.gather(mi.Vector3f, wo, lookup.lanes), sample_terms)
        dr.scatter(out, L, lookup.lanes)
        dr.eval(out)
        return out

    def describe(self) -> dict:
        """Settings and per-object hierarchy, for sidecars."""
        return {"settings": asdict(self.settings), "setup_s": self.setup_s,
                "objects": [{"object": self.scene_data.names[o.object_id], "samples": o.count,
                             "spacing": o.spacing, "reach": o.reach, "d0": o.d0,
                             "sigma_t": o.medium.sigma_t.tolist(), "albedo": o.medium.albedo.tolist(),
                             "levels": [{"clusters": lv.count, "band": [lv.inner, lv.outer]} for lv in o.levels]}
                            for o in self.objects]}
