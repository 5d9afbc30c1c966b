"""Translucent objects inside PRC global illumination: the caches light them, and they light the caches.

Pre-convolved radiance caching (:mod:`approx.prc`, Scherzer et al. 2012) and the dipole splats
(:mod:`approx.translucent`) meet twice in ``full``:

- **The caches light the objects.** The samples' indirect irradiance comes from the radiance caches
  (``TranslucentSettings.indirect_with_caches``): by default a final gather through them
  (:class:`approx.irradiance_samples.CacheIrradiance`), computed from this frame's converged caches
  before the translucent pass (:meth:`TranslucentGI.radiance`).
- **The objects light the caches.** A lumitexel texel whose ray hits a translucent object reads the
  object's outgoing light there (:func:`approx.translucent_lookup.radiance_at`, multiple scattering), so
  the object lights and tints the surfaces near it through the caches; its null boundary reflects nothing
  else (:meth:`TranslucentGI.add_light`). Only the hit records on the objects are shaded, and their light
  is scatter-added into the texels they feed (:class:`TranslucentRecords`, :func:`record_texels`; no
  full-size pass). The samples' diffusion sums there use fixed clusters (cached terms, linear in the power).
  Those samples cannot be lit by this frame's converged caches (they need these lumitexels first): with
  ``feedback = previous`` they are lit through the previous frame's converged caches (re-shaded with the
  current BRDFs at the gather hits: their direct light exact, the light they receive one edit late), on
  the first frame and for ``two_bounce`` by the one-bounce lumitexels pre-convolved once more.

``scripts/bench_translucent.py`` (parts ``prc`` and ``edit``) measures each choice against volpath and
the cost per warm edit.

The objects' samples, hierarchy and media have one owner, the wrapped
:meth:`approx.pipeline.ApproxRenderer.translucent_renderer`; this module asks it for the same objects lit
by the caches (``indirect = external``), so a medium edit (:meth:`TranslucentGI.set_medium`) reaches the
stage ``translucent`` too.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError

from .irradiance_samples import CacheIrradiance
from .lumitexel import Lumitexels, LumitexelState
from .paraboloid import paraboloid_grid
from .pipeline import ApproxRenderer
from .settings import PRCSettings
from .translucent import TranslucentRenderer, TranslucentResult
from .translucent_lookup import SurfaceLookup
from .translucent_medium import translucent_objects

__all__ = ["TranslucentRecords", "record_texels", "TranslucentGI"]

#: ``TranslucentSettings.indirect_with_caches`` values that read the radiance caches.
CACHE_SOURCES = CacheIrradiance.METHODS


@dataclass
class TranslucentRecords:
    """The lumitexel hit records on translucent objects and the map floats their light goes to (cold).

    Attributes
    ----------
    lanes : mi.UInt32
        Their record lanes ``c T + t`` (cache ``c``, compact texel ``t`` of ``paraboloid_grid(N).traced``).
    points : approx.translucent_lookup.SurfaceLookup or None
        Their interpolation from the objects' samples; None when no record hits an object.
    width : int
        Hit records in all.
    n, wo : mi.Vector3f
        Their normals and directions towards the cache.
    slot, target : mi.UInt32
        Per (record, texel) pair: the record (index into ``lanes``) and the float of channel 0 it feeds
        in the cache-major maps, ``3 c N^2 + o`` (channel ``k``: ``+ k N^2``). A record feeds its own
        texel ``traced[t]`` and the outside-disk texels filled from it (``fill_index``), the layout of
        :func:`approx.lumitexel.to_maps`; every map float has one record at most, so the adds do not
        conflict. Sorted by target.
    """
    lanes: mi.UInt32
    points: SurfaceLookup | None
    width: int
    n: mi.Vector3f = None
    wo: mi.Vector3f = None
    slot: mi.UInt32 = None
    target: mi.UInt32 = None

    @property
    def count(self) -> int:
        return dr.width(self.lanes) if self.points is not None else 0

    @property
    def pairs(self) -> int:
        return dr.width(self.target) if self.target is not None else 0


def record_texels(lanes: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(record, channel-0 float) pairs of hit-record lanes in ``size x size`` cache-major maps (host).

    Record lane ``c T + t`` goes to texel ``o`` of cache ``c`` for every ``o`` with ``fill_index[o] == t``
    (:func:`approx.lumitexel.to_maps`: the traced texel ``traced[t]`` and the outside-disk texels that copy
    it). Returns ``slot`` (index into ``lanes``) and ``target = 3 c N^2 + o``, sorted by target.
    """
    grid = paraboloid_grid(size)
    fill = np.asarray(grid.fill_index, dtype=np.int64)
    T, m2 = grid.traced_count, size * size
    lanes = np.asarray(lanes, dtype=np.int64)
    order = np.argsort(fill, kind="stable")                   # texels grouped by the record they copy
    start = np.searchsorted(fill[order], np.arange(T + 1))
    c, t = lanes // T, lanes % T
    count = start[t + 1] - start[t]                           # >= 1: a traced texel copies itself
    slot = np.repeat(np.arange(lanes.size), count)
    within = np.arange(slot.size) - np.repeat(np.cumsum(count) - count, count)
    o = order[np.repeat(start[t], count) + within]
    target = 3 * c[slot] * m2 + o
    k = np.argsort(target, kind="stable")
    return slot[k], target[k]


class TranslucentGI:
    """The translucent objects of a PRC renderer (module docstring); :class:`approx.prc.PRCRenderer` owns one.

    Parameters
    ----------
    base : approx.pipeline.ApproxRenderer
        The wrapped renderer: shadow maps, G-buffer, and the one owner of the objects
        (:meth:`~approx.pipeline.ApproxRenderer.translucent_renderer`); its ``translucent_settings`` choose
        the indirect source (``indirect_with_caches``) and the ``feedback``.
    prc : approx.settings.PRCSettings
        Splat weight, normal tolerance and neighbours of the cache lookups.
    timer : matedit.core.timing.StageTimer
    """

    def __init__(self, base: ApproxRenderer, prc: PRCSettings, timer):
        self.base = base
        self.prc = prc
        self.timer = timer
        self.settings = base.translucent_settings
        self._has_objects: bool | None = None
        self._source: CacheIrradiance | None = None     # cold: gather rays and pairs of the samples
        self._records: TranslucentRecords | None = None  # cold: lumitexel hit records on the objects
        self._previous_pyramid = None   # Pyramid.without_raw of the last frame's converged caches

    def material_state(self) -> dict:
        """The feedback that depends on the materials (the last frame's converged caches), for
        :meth:`approx.prc.PRCRenderer.material_state`."""
        return {"previous_pyramid": self._previous_pyramid}

    def restore_material_state(self, state: dict) -> None:
        self._previous_pyramid = state["previous_pyramid"]

    def renderer(self) -> TranslucentRenderer | None:
        """The objects lit for PRC (``external`` indirect for the cache sources, set each frame), or None
        for a scene without translucent objects."""
        if self._has_objects is None:
            self._has_objects = bool(translucent_objects(self.base.scene_data))
        if not self._has_objects:
            return None
        mode = self.settings.indirect_with_caches
        return self.base.translucent_renderer("external" if mode in CACHE_SOURCES else mode)

    def object_ids(self) -> set:
        """Ids of the translucent objects (empty for a scene without any).

        Their lumitexel texels are the only ones :meth:`add_light` writes: a partial re-shade
        (:meth:`approx.lumitexel.Lumitexels.direct` with ``objects``) that includes them returns their texels
        to the plain one-bounce light, and :meth:`add_light` adds the objects' current light on top -- the
        maps a full re-shade plus :meth:`add_light` gives, with no full-size pass.
        """
        tr = self.renderer()
        return set() if tr is None else {int(o.object_id) for o in tr.objects}

    # -- cold: once per view and samples ---------------------------------------------------------------
    def source(self, lumitexels: Lumitexels) -> CacheIrradiance | None:
        """Indirect irradiance of the samples from the caches (traced once), or None (another source)."""
        tr = self.renderer()
        if tr is None or self.settings.indirect_with_caches not in CACHE_SOURCES:
            return None
        if self._source is None:
            s = self.prc
            self._source = CacheIrradiance(
                self.base.scene_data, tr.samples, lumitexels.caches, self.base.shadow_maps().visibility,
                method=self.settings.indirect_with_caches, rays=tr.settings.indirect_rays, seed=tr.settings.seed,
                weight=s.weight, max_normal_deg=s.max_normal_deg, neighbours=s.record_neighbours)
        return self._source

    def records(self, lumitexels: Lumitexels) -> TranslucentRecords | None:
        """The lumitexel hit records on translucent objects, prepared for their light, or None.

        Only those records are looked up (compressed on the device, interpolation weights on the host),
        with the (record, map float) pairs their light is added to (:func:`record_texels`): re-shading then
        touches these few texels, not the full-size maps.
        """
        tr = self.renderer()
        if tr is None:
            return None
        if self._records is None:
            rec = lumitexels.records
            found = tr.prepare_lanes(rec.points.p, rec.points.object_id, rec.points.valid)
            out = TranslucentRecords(found.lanes, found.points, found.width)
            if found.points is not None:
                out.n = dr.gather(mi.Vector3f, rec.points.n, found.lanes)
                out.wo = dr.gather(mi.Vector3f, rec.wo, found.lanes)
                slot, target = record_texels(np.asarray(found.lanes), lumitexels.size)
                out.slot, out.target = mi.UInt32(slot.astype(np.uint32)), mi.UInt32(target.astype(np.uint32))
                dr.eval(out.n, out.wo, out.slot, out.target)
            self._records = out
        return self._records

    def setup(self, lumitexels: Lumitexels) -> None:
        """The cold parts that hang on the samples and the view, timed: the gather rays and pairs, the hit
        records on the objects and the profile terms their light sums."""
        if self.renderer() is None:
            return
        if self._source is None and self.settings.indirect_with_caches in CACHE_SOURCES:
            with self.timer("translucent_gather_setup"):
                self.source(lumitexels)
        if self._records is None:
            with self.timer("translucent_records"):
                self.records(lumitexels)
        if self._records.points is not None:
            with self.timer("translucent_terms"):
                # The light-independent profile terms the records' light sums (:meth:`add_light`; cached
                # by their owner until the medium changes): cold work, timed with the set-up.
                tr = self.renderer()
                tr.sample_terms.fixed_terms(tr.hierarchy)

    # -- warm: per frame --------------------------------------------------------------------------------
    def add_light(self, direct_maps, lumitexels: Lumitexels):
        """The one-bounce lumitexels plus the light of translucent objects their texels see (module docstring).

        Parameters
        ----------
        direct_maps : mi.Float
            :meth:`approx.lumitexel.Lumitexels.direct` (cache-major ``N x N`` maps) whose texels that see an
            object hold their plain one-bounce light (a full re-shade, or a partial one that included
            :meth:`object_ids`). Updated in place (a scatter-add into those texels only; Dr.Jit copies it
            first if another array shares it) and returned.
        lumitexels : approx.lumitexel.Lumitexels

        Returns
        -------
        mi.Float
            The same layout (``direct_maps`` unchanged without translucent objects or hits on them).
        """
        tr = self.renderer()
        if tr is None:
            return direct_maps
        recs = self.records(lumitexels)
        if recs.points is None:
            return direct_maps
        # Nested in the lumitexels' re-shading timer (timers nest): its translucent part.
        with self.timer("translucent_lumitexels"):
            power = tr.sample_power(self._lumitexel_sample_indirect(tr, direct_maps, lumitexels))
            terms = tr.sample_radiance(power, fixed_clusters=True)      # linear, cached terms
            L = tr.radiance_at(recs.points, recs.n, recs.wo, terms)
            dr.eval(L)
            m2 = lumitexels.size ** 2
            for k, value in enumerate((L.x, L.y, L.z)):          # channels, not data
                dr.scatter_reduce(dr.ReduceOp.Add, direct_maps, dr.gather(mi.Float, value, recs.slot),
                                  recs.target + k * m2, mode=dr.ReduceMode.NoConflicts)
            dr.eval(direct_maps)
        return direct_maps

    def _lumitexel_sample_indirect(self, tr: TranslucentRenderer, direct_maps, lumitexels: Lumitexels):
        """Indirect irradiance of the samples while the lumitexels are re-shaded (evaluated; module docstring)."""
        source = self.source(lumitexels)
        if source is None:
            return tr.indirect_irradiance()
        if source.method != "gather":
            return dr.zeros(mi.Color3f, tr.samples.count)
        pyramid = self._previous_pyramid if self.settings.feedback == "previous" else None
        if pyramid is None:
            # Two bounces: the gather hits' direct light and their light from the one-bounce caches
            # (these maps, pre-convolved without their raw level; no iteration).
            lum = lumitexels
            one = LumitexelState(direct=direct_maps, indirect=dr.zeros(mi.Float, lum.bounce_size ** 2 * 3 * lum.n_caches))
            pyramid = lum.pyramid(one, include_raw=False)
        return source.irradiance(self.base.scene_data.materials, pyramid)

    def radiance(self, gbuffer, lumitexels: Lumitexels, pyramid) -> TranslucentResult | None:
        """Per G-buffer sample: the objects' light, their samples lit by the lights (shadow maps) and the
        indirect source -- by default the final gather through this frame's converged caches ``pyramid``
        (:class:`approx.preconvolve.Pyramid`). None for a scene without translucent objects."""
        tr = self.renderer()
        if tr is None:
            return None
        source = self.source(lumitexels)
        if source is not None:
            with self.timer("translucent_indirect"):
                tr.set_indirect(source.irradiance(self.base.scene_data.materials, pyramid))
                if self.settings.feedback == "previous" and source.method == "gather":
                    # The next edit's lumitexels light the samples through these converged caches.
                    self._previous_pyramid = pyramid.without_raw()
        behind_indirect = None
        if tr.settings.view_transmittance:
            # The surfaces seen through an object get their indirect light from the same caches as the frame.
            s = self.prc

            def behind_indirect(behind):
                return tr.view_transmittance.indirect(behind, lumitexels.caches, pyramid, weight=s.weight,
                                                      max_normal_deg=s.max_normal_deg, neighbours=s.record_neighbours)
        with self.timer("translucent"):
            return tr.render(gbuffer, behind_indirect)

    # -- edits ------------------------------------------------------------------------------------------
    def set_medium(self, obj, *, albedo=None, sigma_t=None) -> int:
        """Change a translucent object's medium (:meth:`approx.translucent.TranslucentRenderer.set_medium`).

        A ``sigma_t`` edit re-places the samples, so their gather rays (:meth:`source`) and the hit records'
        interpolation (:meth:`records`) are rebuilt on next use. Returns the object id.

        Raises
        ------
        UserError
            For a scene or object without a medium, or values outside the model (nothing changed then).
        """
        tr = self.renderer()
        if tr is None:
            raise UserError(f"object '{obj}'", "the scene has no translucent object", "give a shape with a medium")
        index = self.base.scene_data.object_index(obj)
        if self.base.set_medium(index, albedo=albedo, sigma_t=sigma_t):
            self._source = None         # new samples: new gather rays and pairs
            self._records = None        # and new interpolation weights of the hit records
        return index
