"""Stages ``indirect1``, ``indirect`` and ``full``: Pre-convolved Radiance Caching, orchestrated.

:class:`PRCRenderer` wraps :class:`approx.pipeline.ApproxRenderer` (G-buffer, shadow maps, direct light)
and adds the PRC stages, each cached so that work is redone only where its inputs changed:
=====================  ==========================================================================
cold (once per view)   cache placement (:mod:`approx.caches`), hit records of every lumitexel texel
                       and their light samples (:mod:`approx.lumitexel`), the hit records' neighbour
                       caches, the splat pairs of the fixed view (:mod:`approx.splat`)
warm (per BRDF edit)   re-shade the lumitexels' direct term, iterate the bounces (warm-started from the
                       previous solution), pre-convolve (:mod:`approx.preconvolve`), re-splat, add the
                       re-shaded direct stage -- no ray traced, no kernel compiled
=====================  ==========================================================================

``indirect1`` splats the one-bounce lumitexels (the hit points' direct light: paths of length 3);
``indirect`` the iterated ones (length >= 3); ``full = direct + indirect + translucent``: scenes with
translucent objects add the dipole splats of :mod:`approx.translucent`, lit by the lights and by a final
gather through the caches (:meth:`PRCRenderer.translucent_radiance`), and the caches' lumitexels see the
objects' light (:meth:`PRCRenderer.add_translucent_light`).

References
----------
.. [1] D. Scherzer, C. H. Nguyen, T. Ritschel, H.-P. Seidel, "Pre-convolved Radiance Caching", CGF 31(4),
   2012.
.. [2] P. Gautron et al., "Radiance Cache Splatting", EGSR 2005.
.. [3] H. Rehfeld, T. Zirr, C. Dachsbacher, "Clustered Pre-convolved Radiance Caching", EGPGV 2014.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError
from matedit.core.settings import need as _need

from .caches import CacheSet, place_caches
from .irradiance_samples import CacheIrradiance
from .lumitexel import Lumitexels, LumitexelState
from .paraboloid import paraboloid_grid
from .pipeline import ApproxRenderer, StageImage
from .preconvolve import level_plan
from .settings import ApproxSettings, PRCSettings, TranslucentSettings
from .splat import SplatPairs, build_splat_pairs, shade_pairs
from .translucent import TranslucentRenderer, translucent_objects

__all__ = ["PRCSettings", "PRCRenderer", "PRC_STAGES", "TranslucentRecords"]

#: Stages this module adds to the fast path.
PRC_STAGES = ("lumitexel", "preconvolved", "indirect1", "indirect", "full")


def mosaic(tiles: np.ndarray, columns: int | None = None) -> np.ndarray:
    """Tiles ``(K, h, w, 3)`` in a grid image (rows of ``columns`` tiles), for stage images."""
    k, h, w, ch = tiles.shape
    cols = columns or int(math.ceil(math.sqrt(k)))
    rows = int(math.ceil(k / cols))
    out = np.zeros((rows * h, cols * w, ch), dtype=np.float32)
    for i in range(k):  # a picture of the first tiles (small k), not a render loop
        r, c = divmod(i, cols)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = tiles[i]
    return out


@dataclass
class TranslucentRecords:
    """The lumitexel hit records on translucent objects and the map floats their light goes to (cold).

    Attributes
    ----------
    lanes : mi.UInt32
        Their record lanes ``c T + t`` (cache ``c``, compact texel ``t`` of ``paraboloid_grid(N).traced``).
    points : approx.translucent.SurfaceLookup or None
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
    points: object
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


class PRCRenderer:
    """The fast path with indirect light by pre-convolved radiance caching.

    Parameters
    ----------
    scene : mitsuba.Scene
        Loaded by :func:`reference.load_scene`.
    settings : ApproxSettings, optional
        G-buffer and shadow settings (the wrapped :class:`ApproxRenderer`'s).
    prc : PRCSettings, optional
    translucent : approx.translucent.TranslucentSettings, optional
        Dipole splatting of translucent objects in ``full`` (its ``indirect`` is replaced, see below).
    translucent_indirect : str
        Indirect irradiance of the translucent objects' samples: ``gather`` (default; a final gather through
        the caches, :class:`approx.irradiance_samples.CacheIrradiance`), ``lookup`` (the caches' cosine
        level at the samples), or the translucent module's ``traced``, ``path``, ``none``. The gather is the
        default because it is more accurate than ``traced`` and ``lookup`` (``tests/test_translucent.py``
        test11 checks ``gather < traced < lookup`` in the object's relMSE against volpath);
        ``scripts/bench_translucent.py --parts prc`` measures each.
    translucent_feedback : str
        Indirect light of the objects' samples while the lumitexels are re-shaded, for ``gather``
        (:meth:`add_translucent_light`): ``previous`` (default) -- the previous frame's converged caches,
        re-shaded with the current BRDFs at the gather hits (warm-started, like the bounce iteration; the
        first frame falls back to ``two_bounce``); ``two_bounce`` -- the one-bounce lumitexels
        pre-convolved once more every frame (a second pyramid per edit).

    Examples
    --------
    >>> r = PRCRenderer(reference.load_scene("scenes/cornell.xml", res=(128, 128)))   # doctest: +SKIP
    >>> full = r.render("full").image                                                 # doctest: +SKIP
    >>> r.set_material("left_wall", kd=[0.75, 0.06, 0.05])                            # doctest: +SKIP
    >>> after = r.render("full").image      # re-shaded, re-iterated, re-splatted      # doctest: +SKIP
    """

    def __init__(self, scene, settings: ApproxSettings | None = None, prc: PRCSettings | None = None, *,
                 base: ApproxRenderer | None = None, translucent=None, translucent_indirect: str = "gather",
                 translucent_feedback: str = "previous"):
        self.base = base or ApproxRenderer(scene, settings)
        self.prc = (prc or PRCSettings()).validate()
        # Translucent objects in ``full`` (approx/translucent.py): their settings, and where the indirect
        # irradiance of their samples comes from -- the caches (``gather``, default: a final gather through
        # them; ``lookup``: their cosine level at the samples) or the translucent module's own
        # ``traced``/``path``/``none``. See :meth:`translucent_radiance`.
        _need(translucent_indirect in ("gather", "lookup", "traced", "path", "none"),
              f"translucent_indirect={translucent_indirect}", "unknown indirect source of translucent objects",
              "use gather, lookup, traced, path or none")
        _need(translucent_feedback in ("previous", "two_bounce"), f"translucent_feedback={translucent_feedback}",
              "unknown indirect light of translucent samples in the lumitexels", "use previous or two_bounce")
        self.translucent_settings = translucent
        self.translucent_indirect = translucent_indirect
        self.translucent_feedback = translucent_feedback
        self._translucent_pyramid = None    # Pyramid.without_raw of the last frame's converged caches
        self._translucent = None            # TranslucentRenderer, False when the scene has none
        self._translucent_source = None     # approx.irradiance_samples.CacheIrradiance
        self._translucent_records = None    # TranslucentRecords: lumitexel hit records on translucent objects
        self.scene_data = self.base.scene_data
        self.timer = self.base.timer
        self._caches: CacheSet | None = None
        self._lumitexels: Lumitexels | None = None
        self._splat: SplatPairs | None = None
        self._state1: LumitexelState | None = None
        self._state: LumitexelState | None = None
        self._previous_indirect = None
        self._images: dict = {}

    # -- cold: once per view and geometry ------------------------------------------------------------

    def caches(self) -> CacheSet:
        if self._caches is None:
            s = self.prc
            gb = self.base.gbuffer() if s.placement == "view" else None
            with self.timer("placement"):
                self._caches = place_caches(self.scene_data, s.caches, method=s.placement, gbuffer=gb, seed=s.seed,
                                            view_fraction=s.view_fraction, candidates_per_cache=s.candidates_per_cache,
                                            overlap=s.overlap, spacing_neighbours=s.spacing_neighbours)
        return self._caches

    def lumitexels(self) -> Lumitexels:
        if self._lumitexels is None:
            caches, atlas = self.caches(), self.base.shadow_maps()
            s = self.prc
            with self.timer("trace_lumitexels"):
                self._lumitexels = Lumitexels(
                    self.scene_data, caches, atlas.visibility, size=s.lumitexel_size, bounce_size=s.bounce_size,
                    neighbours=s.record_neighbours, weight=s.weight, max_normal_deg=s.max_normal_deg,
                    iteration_input=s.iteration_input, rank=s.conv_rank or None,
                    levels=level_plan(s.lumitexel_size, texels_per_sigma=s.texels_per_sigma))
        return self._lumitexels

    def splat_pairs(self) -> SplatPairs:
        if self._splat is None:
            caches, gb = self.caches(), self.base.gbuffer()
            with self.timer("splat_pairs"):
                self._splat = build_splat_pairs(gb, caches, self.scene_data, weight=self.prc.weight,
                                                max_normal_deg=self.prc.max_normal_deg,
                                                min_weight=self.prc.min_weight, prune=self.prc.splat_prune)
        return self._splat

    def cold_start(self) -> None:
        """Everything that does not depend on the BRDF: G-buffer, shadow maps, caches, tracing, pairs."""
        self.base.light_samples()
        self.lumitexels()
        self.splat_pairs()

    # -- warm: per BRDF change -----------------------------------------------------------------------

    def lumitexel_state(self, *, bounces: bool = True) -> LumitexelState:
        """One-bounce (``bounces=False``) or iterated lumitexels for the current materials."""
        lum = self.lumitexels()
        materials = self.scene_data.materials
        if self._state1 is None:
            with self.timer("reshade_lumitexels"):
                d = self.add_translucent_light(lum.direct(materials))
                self._state1 = LumitexelState(direct=d, indirect=dr.zeros(mi.Float, lum.bounce_size ** 2 * 3 * lum.n_caches),
                                              converged=True)
        if not bounces:
            return self._state1
        if self._state is None:
            with self.timer("iterate_bounces"):
                self._state = lum.solve(materials, tolerance=self.prc.tolerance, max_iterations=self.prc.max_iterations,
                                        initial=self._previous_indirect, direct=self._state1.direct)
            self._previous_indirect = self._state.indirect
        return self._state

    def indirect_pyramid(self, *, bounces: bool = True):
        """The pre-convolved lumitexels (:class:`approx.preconvolve.Pyramid`) the current ``indirect``
        (or, without bounces, ``indirect1``) splats; computed if needed, kept until the next edit."""
        self.indirect_radiance(bounces=bounces)
        return self._images["indirect_pyramid" if bounces else "indirect1_pyramid"]

    def indirect_radiance(self, *, bounces: bool = True):
        """Per G-buffer sample: indirect radiance by splatting (``indirect`` or, without bounces, ``indirect1``)."""
        key = "indirect" if bounces else "indirect1"
        if key not in self._images:
            lum, pairs = self.lumitexels(), self.splat_pairs()
            state = self.lumitexel_state(bounces=bounces)
            gb = self.base.gbuffer()
            with self.timer(f"preconvolve_{key}"):
                pyramid = lum.pyramid(state)
            with self.timer(f"splat_{key}"):
                kd, ks, alpha = self.scene_data.materials.resolve(gb.points)
                n = gb.points.n
                cos_o = dr.abs(dr.dot(n, gb.wo))
                radiance = shade_pairs(pairs.pairs, pyramid, kd, ks, alpha, cos_o, valid=gb.points.valid)
                dr.eval(radiance)
            self._images[key] = radiance
            self._images[f"{key}_pyramid"] = pyramid
        return self._images[key]

    # -- translucent objects -------------------------------------------------------------------------

    def translucent_renderer(self):
        """The dipole splatting of the scene's translucent objects for ``full`` (None without any).

        Built once, with the shadow maps as the lights' visibility and, for ``translucent_indirect`` =
        ``gather``/``lookup``, indirect irradiance ``external`` (set from the caches each frame).
        """
        if self._translucent is None:
            if not translucent_objects(self.scene_data):
                self._translucent = False
                return None
            mode = self.translucent_indirect
            settings = self.translucent_settings or TranslucentSettings()
            settings = TranslucentSettings(**{**asdict(settings),
                                              "indirect": "external" if mode in ("gather", "lookup") else mode})
            # No timer here: this may run inside the lumitexel re-shading's (see translucent_setup).
            self._translucent = TranslucentRenderer(self.scene_data, settings,
                                                    visibility=self.base.shadow_maps().visibility)
        return self._translucent or None

    def translucent_source(self):
        """Indirect irradiance of the translucent samples from the caches (cold: traced once), or None."""
        tr = self.translucent_renderer()
        if tr is None or self.translucent_indirect not in ("gather", "lookup"):
            return None
        if self._translucent_source is None:
            s = self.prc
            self._translucent_source = CacheIrradiance(
                self.scene_data, tr.samples, self.caches(), self.base.shadow_maps().visibility,
                method=self.translucent_indirect, rays=tr.settings.indirect_rays, seed=tr.settings.seed,
                weight=s.weight, max_normal_deg=s.max_normal_deg, neighbours=s.record_neighbours)
        return self._translucent_source

    def translucent_records(self) -> TranslucentRecords | None:
        """The lumitexel hit records on translucent objects, prepared for their light (cold), or None.

        Only those records are looked up (compressed on the device, interpolation weights on the host),
        with the (record, map float) pairs their light is added to (:func:`record_texels`): re-shading then
        touches these few texels, not the full-size maps.
        """
        tr = self.translucent_renderer()
        if tr is None:
            return None
        if self._translucent_records is None:
            lum = self.lumitexels()
            rec = lum.records
            found = tr.prepare_lanes(rec.points.p, rec.points.object_id, rec.points.valid)
            out = TranslucentRecords(found.lanes, found.points, found.width)
            if found.points is not None:
                out.n = dr.gather(mi.Vector3f, rec.points.n, found.lanes)
                out.wo = dr.gather(mi.Vector3f, rec.wo, found.lanes)
                slot, target = record_texels(np.asarray(found.lanes), lum.size)
                out.slot, out.target = mi.UInt32(slot.astype(np.uint32)), mi.UInt32(target.astype(np.uint32))
                dr.eval(out.n, out.wo, out.slot, out.target)
            self._translucent_records = out
        return self._translucent_records

    def translucent_setup(self) -> None:
        """Everything translucent that does not depend on the BRDF, timed: the sample placement and
        hierarchy, the caches' gather rays and pairs, the hit records on the objects (once per view)."""
        self.base.shadow_maps()             # stages with timers of their own: not nested in the ones below
        if self._translucent is None:
            with self.timer("translucent_setup"):
                self.translucent_renderer()
        if self._translucent and self._translucent_source is None and self.translucent_indirect in ("gather", "lookup"):
            self.lumitexels()
            with self.timer("translucent_gather_setup"):
                self.translucent_source()
        if self._translucent and self._translucent_records is None:
            self.lumitexels()
            with self.timer("translucent_records"):
                self.translucent_records()

    def add_translucent_light(self, direct_maps):
        """The one-bounce lumitexels plus the light of translucent objects their texels see.

        A texel whose ray hits a translucent object reads the object's outgoing light there
        (:meth:`approx.translucent.TranslucentRenderer.radiance_at`, multiple scattering), so it lights and
        tints the surfaces near it through the caches; its null boundary reflects nothing else. Only the
        hit records on the objects are shaded, and their light is scatter-added into the texels they feed
        (:class:`TranslucentRecords`; no full-size pass). The samples' diffusion sums use fixed clusters
        (``sample_radiance(fixed_clusters=True)``: cached profile terms, linear in the power; on
        translucent.xml within 0.1 % of the power-weighted clusters in total, median 0.4 % per sample).

        The objects' samples are lit by the lights (shadow maps) and an indirect term that cannot be this
        frame's converged caches (they need these lumitexels first). For ``gather``
        (``translucent_feedback``): ``previous`` -- a final gather through the previous frame's converged
        caches (:meth:`approx.preconvolve.Pyramid.without_raw`), the gather hits re-shaded with the current BRDFs (their direct
        light exact, the light they receive one edit late); on the first frame, and for ``two_bounce``, the
        gather hits' direct light plus their light from these one-bounce maps pre-convolved once more (a
        second pyramid). 0 for ``lookup``; the translucent module's own source otherwise. Measured on
        ``translucent.xml`` (64x64, 1,500 caches; relMSE of the floor and walls next to the object against
        volpath): 0.033 without the object's light in the lumitexels, 0.018 with one bounce, 0.014 with two,
        0.013 with the converged caches (a second solve). At 128x128 with 12,000 caches against 256-spp
        volpath, after one edit (``scripts/bench_translucent.py``, part ``prc``): object / near-object /
        rest relMSE 0.0379 / 0.0110 / 0.0075 with ``previous``, 0.0385 / 0.0130 / 0.0077 with
        ``two_bounce``; the extra CPU time of the object per warm edit fell from 0.5 s to 0.1-0.2 s
        (part ``edit``).

        Parameters
        ----------
        direct_maps : mi.Float
            :meth:`approx.lumitexel.Lumitexels.direct` (cache-major ``N x N`` maps). Updated in place (a
            scatter-add into the texels that see an object; Dr.Jit copies it first if another array shares
            it) and returned.

        Returns
        -------
        mi.Float
            The same layout (``direct_maps`` unchanged without translucent objects or hits on them).
        """
        tr = self.translucent_renderer()
        if tr is None:
            return direct_maps
        recs = self.translucent_records()
        if recs.points is None:
            return direct_maps
        lum = self.lumitexels()
        # Nested in lumitexel_state's "reshade_lumitexels" (timers nest): its translucent part.
        with self.timer("translucent_lumitexels"):
            power = tr.sample_irradiance(self._lumitexel_sample_indirect(direct_maps)) * tr.samples.area
            terms = tr.sample_radiance(power, fixed_clusters=True)      # linear, cached terms
            L = tr.radiance_at(recs.points, recs.n, recs.wo, terms)
            dr.eval(L)
            m2 = lum.size ** 2
            for k, value in enumerate((L.x, L.y, L.z)):          # channels, not data
                dr.scatter_reduce(dr.ReduceOp.Add, direct_maps, dr.gather(mi.Float, value, recs.slot),
                                  recs.target + k * m2, mode=dr.ReduceMode.NoConflicts)
            dr.eval(direct_maps)
        return direct_maps

    def _lumitexel_sample_indirect(self, direct_maps):
        """Indirect irradiance of the translucent samples for :meth:`add_translucent_light` (evaluated)."""
        tr = self.translucent_renderer()
        source = self.translucent_source()
        if source is None:
            return tr.indirect_irradiance()
        if source.method != "gather":
            return dr.zeros(mi.Color3f, tr.samples.count)
        pyramid = self._translucent_pyramid if self.translucent_feedback == "previous" else None
        if pyramid is None:
            # Two bounces: the gather hits' direct light and their light from the one-bounce caches
            # (these maps, pre-convolved without their raw level; no iteration).
            lum = self.lumitexels()
            one = LumitexelState(direct=direct_maps, indirect=dr.zeros(mi.Float, lum.bounce_size ** 2 * 3 * lum.n_caches))
            pyramid = lum.pyramid(one, include_raw=False)
        return source.irradiance(self.scene_data.materials, pyramid)

    def translucent_radiance(self):
        """Per G-buffer sample: the translucent objects' light (:class:`approx.translucent.TranslucentResult`).

        None for a scene without translucent objects. The samples' irradiance is the lights' (shadow maps)
        plus, by default, the final gather through the converged caches (:meth:`translucent_source`).
        """
        tr = self.translucent_renderer()
        if tr is None:
            return None
        if "translucent" not in self._images:
            self.indirect_radiance()                        # the caches (and their pyramid) for this frame
            source = self.translucent_source()
            if source is not None:
                with self.timer("translucent_indirect"):
                    pyramid = self._images.get("indirect_pyramid")
                    if pyramid is None:
                        pyramid = self.lumitexels().pyramid(self.lumitexel_state())
                    tr.set_indirect(source.irradiance(self.scene_data.materials, pyramid))
                    if self.translucent_feedback == "previous" and source.method == "gather":
                        # The next edit's lumitexels light the samples through these converged caches.
                        self._translucent_pyramid = pyramid.without_raw()
            with self.timer("translucent"):
                self._images["translucent"] = tr.render(self.base.gbuffer())
        return self._images["translucent"]

    # -- edits ---------------------------------------------------------------------------------------

    def _dirty(self) -> None:
        self._state1 = None
        self._state = None
        self._images = {}

    def set_material(self, obj, *, kd=None, ks=None, alpha=None) -> int:
        """Change an object's BRDF; the next render re-shades, re-iterates (warm start) and re-splats."""
        index = self.base.set_material(obj, kd=kd, ks=ks, alpha=alpha)
        self._dirty()
        return index

    def reset_material(self, obj=None) -> None:
        self.base.reset_material(obj)
        self._dirty()

    def set_medium(self, obj, *, albedo=None, sigma_t=None) -> int:
        """Change a translucent object's medium; the next ``full`` redoes what depends on it.

        The object's light reaches the caches (:meth:`add_translucent_light`), so either edit redoes the
        warm path of a BRDF edit: lumitexels re-shaded, bounces iterated (warm start), pre-convolved,
        re-splatted, the translucent pass. An albedo edit is data (nothing compiled). A ``sigma_t`` edit
        re-places the samples (:meth:`approx.translucent.TranslucentRenderer.set_medium`), so their gather
        rays (:meth:`translucent_source`) and the hit records' interpolation (:meth:`translucent_records`)
        are rebuilt as well: the translucent cold set-up, not the caches' (no lumitexel is traced again).
        The wrapped renderer's ``translucent`` stage gets the edit too if it was built.

        Parameters
        ----------
        obj : int or str
            Object id or name of a shape with a medium.
        albedo, sigma_t : float or sequence of 3 floats, optional
            See :meth:`approx.translucent.TranslucentRenderer.set_medium`.

        Returns
        -------
        int
            The object id.

        Raises
        ------
        UserError
            For a scene or object without a medium, or values outside the model (nothing changed then).
        """
        tr = self.translucent_renderer()
        if tr is None:
            raise UserError(f"object '{obj}'", "the scene has no translucent object", "give a shape with a medium")
        index = self.scene_data.object_index(obj)
        if tr.set_medium(index, albedo=albedo, sigma_t=sigma_t):
            self._translucent_source = None         # new samples: new gather rays and pairs
            self._translucent_records = None        # and new interpolation weights of the hit records
        other = getattr(self.base, "_translucent", None)   # the wrapped renderer's `translucent` stage
        if other is not None and other is not tr:
            other.set_medium(index, albedo=albedo, sigma_t=sigma_t)
        self._dirty()
        return index

    # -- images --------------------------------------------------------------------------------------

    def render(self, stage: str) -> StageImage:
        """Render a stage: the wrapped renderer's, or ``lumitexel``, ``preconvolved``, ``indirect1``,
        ``indirect``, ``full``.

        ``lumitexel`` and ``preconvolved`` are pictures of the first 64 caches' maps (converged
        lumitexels; their cosine levels), for inspection; their comparisons with ground truth are per
        texel (``tests/test_lumitexel.py``, ``tests/test_preconvolve.py``).
        """
        if stage not in PRC_STAGES:
            return self.base.render(stage)
        gb = self.base.gbuffer()
        coverage = gb.resolve(gb.points.valid)
        if stage in ("lumitexel", "preconvolved"):
            lum = self.lumitexels()
            state = self.lumitexel_state()
            k = min(64, lum.n_caches)
            if stage == "lumitexel":
                tiles = lum.atlas(state)[:k]
            else:
                pyr = lum.pyramid(state)
                m = pyr.levels[0].size
                tiles = pyr.level_numpy(0)[:k].reshape(k, m, m, 3)
            return StageImage(stage, mosaic(tiles[:, ::-1]), {})
        splat = self.splat_pairs()
        channels = {"coverage": coverage, "cache_coverage": gb.resolve(splat.coverage),
                    "filled": gb.resolve(splat.filled)}
        if stage == "indirect1":
            image = gb.resolve(self.indirect_radiance(bounces=False))
        elif stage == "indirect":
            image = gb.resolve(self.indirect_radiance())
        else:
            self.translucent_setup()
            radiance = self.base.direct_radiance() + self.indirect_radiance()
            translucent = self.translucent_radiance()
            if translucent is not None:
                # Null boundaries reflect nothing (direct and indirect are 0 there): their pixels show the
                # light scattered out of the medium, as volpath's ``full`` does.
                radiance = radiance + translucent.radiance
                channels["translucent"] = gb.resolve(translucent.radiance)
                channels["translucent_mask"] = gb.resolve(dr.select(translucent.mask, mi.Float(1.0), mi.Float(0.0)))
            image = gb.resolve(radiance)
        return StageImage(stage, image, channels)

    def stats(self) -> dict:
        """Counts for sidecars and the benchmark."""
        out = {"caches": self.caches().count, "placement": self.prc.placement}
        if self._lumitexels is not None:
            lum = self._lumitexels
            out.update(hit_records=lum.records.count, bounce_records=lum.bounce_records.count,
                       bounce_pairs=lum.pairs.count, levels=[(l.exponent, l.size) for l in lum.builder.levels])
        if self._splat is not None:
            out.update(splat_pairs=self._splat.pairs.count, splat_raw_pairs=self._splat.raw_pairs,
                       filled_samples=int(dr.count(self._splat.filled)[0]) if dr.width(self._splat.filled) else 0)
        if self._state is not None:
            out.update(iterations=self._state.iterations, changes=self._state.changes,
                       converged=self._state.converged)
        return out

    def timings(self) -> dict:
        return self.timer.summary()
