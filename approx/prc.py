"""Stages ``indirect1``, ``indirect`` and ``full``: Pre-convolved Radiance Caching, orchestrated.

:class:`PRCRenderer` wraps :class:`approx.pipeline.ApproxRenderer` (G-buffer, shadow maps, direct light)
and adds the PRC stages, each cached so that work is redone only where its inputs changed:
=====================  ==========================================================================
cold (once per view)   cache placement (:mod:`approx.caches`), hit records of every lumitexel texel
                       and their light samples (:mod:`approx.lumitexel`), the hit records' neighbour
                       caches, the splat pairs of the fixed view (:mod:`approx.splat`)
warm (per BRDF edit)   re-shade the lumitexels' direct term where a texel sees an edited object (and
                       re-filter its convolution input there), iterate the bounces (warm-started from the
                       previous solution, stopped by the edit's own change), pre-convolve
                       (:mod:`approx.preconvolve`), re-splat, add the re-shaded direct stage -- no ray
                       traced, no kernel compiled
=====================  ==========================================================================

``indirect1`` splats the one-bounce lumitexels (the hit points' direct light: paths of length 3);
``indirect`` the iterated ones (length >= 3); ``full = direct + indirect + translucent``: scenes with
translucent objects add the dipole splats of :mod:`approx.translucent`, lit by the lights and by a final
gather through the caches, and the caches' lumitexels see the objects' light -- the coupling of
:mod:`approx.translucent_gi`, of which the renderer owns one (:attr:`PRCRenderer.translucent`).

References
----------
.. [1] D. Scherzer, C. H. Nguyen, T. Ritschel, H.-P. Seidel, "Pre-convolved Radiance Caching", CGF 31(4),
   2012.
.. [2] P. Gautron et al., "Radiance Cache Splatting", EGSR 2005.
.. [3] H. Rehfeld, T. Zirr, C. Dachsbacher, "Clustered Pre-convolved Radiance Caching", EGPGV 2014.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.settings import need as _need

from .budget import check_memory
from .caches import CacheSet, place_caches
from .lumitexel import Lumitexels, LumitexelState
from .pipeline import ApproxRenderer, StageImage
from .preconvolve import level_plan
from .settings import ApproxSettings, PRCSettings, TranslucentSettings
from .splat import SplatPairs, build_splat_pairs, shade_pairs
from .translucent_gi import TranslucentGI, TranslucentRecords

__all__ = ["PRCSettings", "PRCRenderer", "PRC_STAGES", "LUMITEXEL_STATE_KEYS"]

#: The keys of :meth:`PRCRenderer.material_state` that hold the lumitexel states (left out with
#: ``lumitexels=False``).
LUMITEXEL_STATE_KEYS = ("state1", "state", "previous_indirect", "direct_plain")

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


class PRCRenderer:
    """The fast path with indirect light by pre-convolved radiance caching.

    Parameters
    ----------
    scene : mitsuba.Scene
        Loaded by :func:`reference.load_scene`.
    settings : ApproxSettings, optional
        G-buffer and shadow settings (the wrapped :class:`ApproxRenderer`'s).
    prc : PRCSettings, optional
    base : ApproxRenderer, optional
        The renderer to wrap (default: a new one with ``settings`` and ``translucent``).
    translucent : approx.settings.TranslucentSettings, optional
        Translucent objects (both the ``translucent`` stage and ``full``; the indirect source of their
        samples in ``full`` is ``indirect_with_caches``, the lumitexels' ``feedback``). Given to the wrapped
        renderer, their one owner; with ``base``, the base's own.

    Attributes
    ----------
    translucent : approx.translucent_gi.TranslucentGI
        The translucent objects inside the caches' global illumination.

    Examples
    --------
    >>> r = PRCRenderer(reference.load_scene("scenes/cornell.xml", res=(128, 128)))   # doctest: +SKIP
    >>> full = r.render("full").image                                                 # doctest: +SKIP
    >>> r.set_material("left_wall", kd=[0.75, 0.06, 0.05])                            # doctest: +SKIP
    >>> after = r.render("full").image      # re-shaded, re-iterated, re-splatted      # doctest: +SKIP
    """

    def __init__(self, scene, settings: ApproxSettings | None = None, prc: PRCSettings | None = None, *,
                 base: ApproxRenderer | None = None, translucent: TranslucentSettings | None = None):
        _need(base is None or translucent is None, "translucent=... with base=...",
              "the wrapped renderer owns the translucent settings", "give them to the ApproxRenderer passed as base")
        self.base = base or ApproxRenderer(scene, settings, translucent=translucent)
        self.prc = (prc or PRCSettings()).validate()
        self.scene_data = self.base.scene_data
        check_memory(self.scene_data, self.prc, self.base.settings)   # before anything is allocated
        self.timer = self.base.timer
        self.translucent = TranslucentGI(self.base, self.prc, self.timer)
        self._caches: CacheSet | None = None
        self._lumitexels: Lumitexels | None = None
        self._splat: SplatPairs | None = None
        self._state1: LumitexelState | None = None
        self._state: LumitexelState | None = None
        self._previous_indirect = None
        self._images: dict = {}
        # Partial re-shading (:meth:`lumitexel_state`): the one-bounce maps (with the translucent objects'
        # light on the texels that see them) for the materials they were shaded with, the objects whose BRDF changed since
        # (None: every object), and every object whose parameters were ever set (what a reset of all
        # objects changes).
        self._direct_plain = None
        self._dirty_objects: set | None = None
        self._direct_input = None                   # the same for their convolution input (no translucent objects)
        self._input_dirty: set | None = None
        self._touched: set = set()

    # -- cold: once per view and geometry ------------------------------------------------------------

    def caches(self) -> CacheSet:
        if self._caches is None:
            s = self.prc
            gb = self.base.gbuffer() if s.placement == "view" else None
            with self.timer("placement"):
                self._caches = place_caches(self.scene_data, s.caches, method=s.placement, gbuffer=gb, seed=s.seed,
                                            **s.placement_options())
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
                dirty, previous = self._dirty_objects, self._direct_plain
                if dirty is not None:
                    # The texels that see a translucent object are re-shaded plain, then get the objects'
                    # current light added (their light depends on every edit through what lights them).
                    dirty = dirty | self.translucent.object_ids()
                self._direct_plain = None                 # no reference of ours: scattered in place if unshared
                d = self.add_translucent_light(lum.direct(materials, previous=previous, objects=dirty))
                self._direct_plain, self._dirty_objects = d, set()
                # The state's own reference: the next partial re-shade then writes in place once the
                # state is dropped, and copies first while someone (an editor's undo) keeps it.
                self._state1 = LumitexelState(direct=mi.Float(d), indirect=dr.zeros(mi.Float, lum.bounce_size ** 2 * 3 * lum.n_caches),
                                              converged=True)
        if not bounces:
            return self._state1
        if self._state is None:
            with self.timer("iterate_bounces"):
                # The convolution input is updated where the direct maps changed: the edited objects'
                # texels and those that see a translucent object (their light added anew).
                dirty, previous = self._input_dirty, self._direct_input
                if dirty is not None:
                    dirty = dirty | self.translucent.object_ids()
                self._direct_input = None
                self._direct_input = lum.direct_input(self._state1.direct, previous=previous, objects=dirty)
                self._input_dirty = set()
                d_in = mi.Float(self._direct_input)           # the state's own reference (copy on write)
                self._state = lum.solve(materials, tolerance=self.prc.tolerance, max_iterations=self.prc.max_iterations,
                                        initial=self._previous_indirect, direct=self._state1.direct, direct_input=d_in)
            self._previous_indirect = self._state.indirect
        return self._state

    def indirect_pyramid(self, *, bounces: bool = True):
        """The pre-convolved lumitexels (:class:`approx.preconvolve.Pyramid`) the current ``indirect``
        (or, without bounces, ``indirect1``) splats; computed if needed, kept until the next edit."""
        key = "indirect_pyramid" if bounces else "indirect1_pyramid"
        self.indirect_radiance(bounces=bounces)
        if key not in self._images:        # left out of a restored material_state: pre-convolve it again
            with self.timer(f"preconvolve_{key[:-len('_pyramid')]}"):
                self._images[key] = self.lumitexels().pyramid(self.lumitexel_state(bounces=bounces))
        return self._images[key]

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
        """The translucent objects lit for ``full`` (:meth:`approx.translucent_gi.TranslucentGI.renderer`), or
        None for a scene without any."""
        return self.translucent.renderer()

    def translucent_records(self) -> TranslucentRecords | None:
        """The lumitexel hit records on translucent objects, prepared for their light (cold), or None."""
        if self.translucent_renderer() is None:
            return None
        return self.translucent.records(self.lumitexels())

    def translucent_setup(self) -> None:
        """Everything translucent that does not depend on the BRDF, timed: the sample placement and
        hierarchy, the caches' gather rays and pairs, the hit records on the objects (once per view)."""
        self.base.shadow_maps()             # stages with timers of their own: not nested in the ones below
        if self.translucent_renderer() is None:
            return
        self.translucent.setup(self.lumitexels())

    def add_translucent_light(self, direct_maps):
        """The one-bounce lumitexels plus the light of the translucent objects their texels see
        (:meth:`approx.translucent_gi.TranslucentGI.add_light`); ``direct_maps`` as it is without any."""
        if self.translucent_renderer() is None:
            return direct_maps
        return self.translucent.add_light(direct_maps, self.lumitexels())

    def translucent_radiance(self):
        """Per G-buffer sample: the translucent objects' light (:class:`approx.translucent.TranslucentResult`),
        lit through this frame's converged caches; None for a scene without translucent objects."""
        if self.translucent_renderer() is None:
            return None
        if "translucent" not in self._images:
            self.indirect_radiance()                        # the caches (and their pyramid) for this frame
            self._images["translucent"] = self.translucent.radiance(self.base.gbuffer(), self.lumitexels(),
                                                                    self.indirect_pyramid())
        return self._images["translucent"]

    # -- edits ---------------------------------------------------------------------------------------

    def _dirty(self, objects=None) -> None:
        """Forget what the materials determine; ``objects`` (ids) are the ones whose BRDF changed (None: any
        object's, or something every texel sees: the next re-shade is a full one)."""
        self._state1 = None
        self._state = None
        self._images = {}
        if objects is None or self._dirty_objects is None:
            self._dirty_objects = None
        else:
            self._dirty_objects |= set(objects)
        if objects is None or self._input_dirty is None:
            self._input_dirty = None
        else:
            self._input_dirty |= set(objects)

    def set_material(self, obj, *, kd=None, ks=None, alpha=None) -> int:
        """Change an object's BRDF; the next render re-shades the lumitexel texels that see that object,
        re-iterates (warm start) and re-splats."""
        index = self.base.set_material(obj, kd=kd, ks=ks, alpha=alpha)
        self._touched.add(index)
        self._dirty([index])
        return index

    def reset_material(self, obj=None) -> None:
        """Return an object (default: all) to the scene's own parameters. Whoever wrote per-record BRDF
        parameters of an object in place (``edit/maps.py``) calls this with that object: it is how the
        renderer learns which lumitexel texels to re-shade."""
        self.base.reset_material(obj)
        if obj is None:
            self._dirty(self._touched)
        else:
            index = self.scene_data.materials.index(obj)
            self._touched.add(index)
            self._dirty([index])

    def material_state(self, *, lumitexels: bool = True) -> dict:
        """What the renderer computed from the current materials (references, no copy): the direct light, the
        cached images (not the pre-convolved pyramids), the translucent coupling's feedback and, with
        ``lumitexels``, the lumitexels' shading and bounce iteration with its warm start.
        :meth:`restore_material_state` puts it back once the same materials are set again -- an editor's
        undo then renders what it rendered before, bit for bit (the warm start of the iteration otherwise
        makes a render depend on the edits before it, within its tolerance).

        The pyramids are always left out and ``lumitexels=False`` leaves out the lumitexel states too: they
        are most of the memory (every cache's lumitexels), and the image does not need them. A state restored
        without them gives the same image; what needs them next (a quick preview's pyramid, the next edit's
        render) re-shades and iterates them from the renderer's current warm start (the pyramids alone,
        from a kept state, come back bit for bit)."""
        state = {"base": self.base.material_state(),
                 "images": {k: v for k, v in self._images.items() if not k.endswith("_pyramid")},
                 "translucent": self.translucent.material_state() if self.translucent is not None else None}
        if lumitexels:
            state.update(zip(LUMITEXEL_STATE_KEYS, (self._state1, self._state, self._previous_indirect,
                                                    # a reference of its own: the next partial re-shade
                                                    # then copies before writing (copy on write)
                                                    mi.Float(self._direct_plain) if self._state1 is not None
                                                    else None)))
        return state

    def restore_material_state(self, state: dict) -> None:
        """Put back a :meth:`material_state` taken when the materials were the ones now set."""
        self.base.restore_material_state(state["base"])
        self._state1, self._state = state.get("state1"), state.get("state")
        self._images = dict(state["images"])
        if "previous_indirect" in state:
            self._previous_indirect = state["previous_indirect"]
        # The one-bounce maps of the restored materials, or (a state without lumitexels) a full re-shade next.
        plain = state.get("direct_plain")
        self._direct_plain = None if plain is None else mi.Float(plain)      # the state keeps its own
        self._dirty_objects = set() if self._direct_plain is not None else None
        restored = state.get("state")
        self._direct_input = None if restored is None or restored.direct_input is None else mi.Float(restored.direct_input)
        self._input_dirty = set() if self._direct_input is not None else None
        if self.translucent is not None and state["translucent"] is not None:
            self.translucent.restore_material_state(state["translucent"])

    def set_medium(self, obj, *, albedo=None, sigma_t=None) -> int:
        """Change a translucent object's medium; the next ``full`` redoes what depends on it.

        The object's light reaches the caches (:meth:`add_translucent_light`), so either edit redoes the
        warm path of a BRDF edit: lumitexels re-shaded, bounces iterated (warm start), pre-convolved,
        re-splatted, the translucent pass. An albedo edit is data (nothing compiled). A ``sigma_t`` edit
        re-places the samples, so their gather rays and the hit records' interpolation are rebuilt as well
        (:meth:`approx.translucent_gi.TranslucentGI.set_medium`): the translucent cold set-up, not the
        caches' (no lumitexel is traced again). The objects have one owner, so the wrapped renderer's
        ``translucent`` stage sees the edit too.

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
        index = self.translucent.set_medium(obj, albedo=albedo, sigma_t=sigma_t)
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
        if not dr.any(gb.points.valid):
            # The camera sees no surface (it looks away from the scene): no pixel receives indirect light,
            # and the caches would have no receiver to splat to. The image is the direct stage's (background).
            direct = self.base.direct_radiance()
            return StageImage(stage, gb.resolve(direct if stage == "full" else direct * 0.0), {"coverage": coverage})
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
