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

from matedit.errors import UserError

from .caches import CacheSet, place_caches
from .lumitexel import LumitexelState, Lumitexels
from .pipeline import ApproxRenderer, StageImage
from .preconvolve import level_plan
from .settings import ApproxSettings
from .splat import WEIGHTS, SplatPairs, build_splat_pairs, shade_pairs

__all__ = ["PRCSettings", "PRCRenderer", "PRC_STAGES"]

#: Stages this module adds to the fast path.
PRC_STAGES = ("lumitexel", "preconvolved", "indirect1", "indirect", "full")


def _need(ok: bool, where: str, problem: str, fix: str) -> None:
    if not ok:
        raise UserError(where, problem, fix)


@dataclass(frozen=True)
class PRCSettings:
    """Pre-convolved radiance caching: placement, lumitexels, pre-convolution, splatting, iteration.

    Attributes
    ----------
    caches : int
        Number of radiance caches (default 12,000, the report's figure).
    placement : str
        ``poisson`` (default: Poisson-disk over all surfaces, the report's choice) or ``view`` (adapted to the
        fixed view, Clustered-PRC style). At equal count on ``cornell.xml`` at 512x512 with 12,000 caches,
        ``poisson`` measured better (full relMSE 0.0024 vs 0.0029, FLIP 0.046 vs 0.049, Gaussian weight,
        overlap 2): the Cornell view sees almost every surface, and screen-uniform caches thin out where the
        lumitexels' hit points need them; see ``scripts/bench_prc.py`` (placement comparison).
    view_fraction : float
        Share of ``view`` caches placed on visible samples; the rest are Poisson over all surfaces for what
        lumitexels see off screen (default 0.75).
    candidates_per_cache : int
        Candidates drawn per cache for Poisson-disk elimination (default 8).
    overlap : float
        Validity radius over the local cache spacing (distance to the ``spacing_neighbours``-th nearest
        cache; default 2.0 and 3): each point lies in the zones of several caches. Measured on the Cornell
        box (512x512, 12,000 caches, Gaussian weight): FLIP 0.048 at 1.5, 0.046 at 2.0, 0.045 at 2.5, with
        1.8x and 2.7x the splat pairs of 1.5.
    spacing_neighbours : int
    lumitexel_size : int
        Texels per side of each paraboloid map (default 32), a power of two from 8 to 64.
    bounce_size : int
        Resolution of the iterated indirect term of the lumitexels (default 16, at most
        ``lumitexel_size``).
    iteration_input : int
        Convolution input size of the bounce iteration's pyramid (default 8; see
        :class:`approx.lumitexel.Lumitexels`).
    texels_per_sigma : float
        MIP level resolution, texels per lobe width (default 1, see :func:`approx.preconvolve.level_plan`).
    weight : str
        Splat weight: ``gaussian`` (default; the seed report's RBF) or ``gautron`` (Ward's weight as in
        Gautron et al. 2005). Measured on the Cornell box (512x512, 12,000 Poisson caches, overlap 1.5):
        relMSE 0.0027 vs 0.0031, FLIP 0.048 vs 0.050 -- Ward's weight is infinite at each cache, so every
        cache shows as a disc; the benchmark repeats the comparison.
    max_normal_deg : float
        Normal tolerance of the weight (default 30 degrees).
    min_weight : float
        Weight sum under which a sample is filled from its nearest cache (default 0.02).
    record_neighbours : int
        Caches that shade each hit record's indirect light (default 2: the same error as 4 on the Cornell
        box at 512x512, full relMSE 0.0025 and FLIP 0.045, at half the cost of an iteration).
    tolerance : float
        Bounce iteration stops when the lumitexels change by less than this (default 0.01 = 1 %).
    max_iterations : int
        Bound on the bounce iterations (default 32).
    seed : int
        Seed of the placement (default 0).
    """
    caches: int = 12000
    placement: str = "poisson"
    view_fraction: float = 0.75
    candidates_per_cache: int = 8
    overlap: float = 2.0
    spacing_neighbours: int = 3
    lumitexel_size: int = 32
    bounce_size: int = 16
    iteration_input: int = 8
    texels_per_sigma: float = 1.0
    weight: str = "gaussian"
    max_normal_deg: float = 30.0
    min_weight: float = 0.02
    record_neighbours: int = 2
    tolerance: float = 0.01
    max_iterations: int = 32
    seed: int = 0

    def validate(self) -> "PRCSettings":
        _need(isinstance(self.caches, int) and 8 <= self.caches <= 1_000_000, f"caches={self.caches}",
              "the cache count must be a whole number from 8 to 1,000,000", "use e.g. --caches 12000")
        _need(self.placement in ("view", "poisson"), f"placement={self.placement}",
              "unknown cache placement", "use view or poisson")
        _need(0.0 <= self.view_fraction <= 1.0, f"view_fraction={self.view_fraction}",
              "the view fraction must lie in [0, 1]", "use e.g. 0.75")
        n = self.lumitexel_size
        _need(isinstance(n, int) and n in (8, 16, 32, 64), f"lumitexel_size={n}",
              "lumitexels are 8, 16, 32 or 64 texels per side", "use e.g. 32")
        m = self.bounce_size
        _need(isinstance(m, int) and m in (4, 8, 16, 32, 64) and m <= n, f"bounce_size={m}",
              "the bounce resolution must be a power of two from 4 up to the lumitexel size",
              f"use e.g. {min(16, n)}")
        _need(isinstance(self.iteration_input, int) and self.iteration_input in (4, 8, 16, 32, 64),
              f"iteration_input={self.iteration_input}", "must be a power of two from 4 to 64", "use e.g. 8")
        _need(self.weight in WEIGHTS, f"weight={self.weight}", "unknown splat weight",
              f"use one of {', '.join(WEIGHTS)}")
        for name in ("overlap", "texels_per_sigma", "min_weight", "tolerance"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, f"{name}={v}",
                  "must be a finite number > 0", f"use e.g. {getattr(PRCSettings, name)}")
        _need(0.0 < self.max_normal_deg < 90.0, f"max_normal_deg={self.max_normal_deg}",
              "the normal tolerance must lie in (0, 90) degrees", "use e.g. 30")
        for name in ("record_neighbours", "spacing_neighbours", "candidates_per_cache"):
            v = getattr(self, name)
            _need(isinstance(v, int) and 1 <= v <= 64, f"{name}={v}", "must be a whole number from 1 to 64",
                  f"use e.g. {getattr(PRCSettings, name)}")
        _need(isinstance(self.max_iterations, int) and 0 <= self.max_iterations <= 1000,
              f"max_iterations={self.max_iterations}", "must be a whole number from 0 to 1000", "use e.g. 32")
        return self

    def asdict(self) -> dict:
        return asdict(self)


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
    translucent : approx.translucent.TranslucentSettings, optional
        Dipole splatting of translucent objects in ``full`` (its ``indirect`` is replaced, see below).
    translucent_indirect : str
        Indirect irradiance of the translucent objects' samples: ``gather`` (default; a final gather through
        the caches, :class:`approx.irradiance_samples.CacheIrradiance`), ``lookup`` (the caches' cosine
        level at the samples), or the translucent module's ``traced``, ``path``, ``none``. On
        translucent.xml at 64x64 the object's relMSE against volpath measured 0.042, 0.174, 0.104 (traced),
        ``tests/test_translucent.py::test11``.

    Examples
    --------
    >>> r = PRCRenderer(reference.load_scene("scenes/cornell.xml", res=(128, 128)))   # doctest: +SKIP
    >>> full = r.render("full").image                                                 # doctest: +SKIP
    >>> r.set_material("left_wall", kd=[0.75, 0.06, 0.05])                            # doctest: +SKIP
    >>> after = r.render("full").image      # re-shaded, re-iterated, re-splatted      # doctest: +SKIP
    """

    def __init__(self, scene, settings: ApproxSettings | None = None, prc: PRCSettings | None = None, *,
                 base: ApproxRenderer | None = None, translucent=None, translucent_indirect: str = "gather"):
        self.base = base or ApproxRenderer(scene, settings)
        self.prc = (prc or PRCSettings()).validate()
        # Translucent objects in ``full`` (approx/translucent.py): their settings, and where the indirect
        # irradiance of their samples comes from -- the caches (``gather``, default: a final gather through
        # them; ``lookup``: their cosine level at the samples) or the translucent module's own
        # ``traced``/``path``/``none``. See :meth:`translucent_radiance`.
        _need(translucent_indirect in ("gather", "lookup", "traced", "path", "none"),
              f"translucent_indirect={translucent_indirect}", "unknown indirect source of translucent objects",
              "use gather, lookup, traced, path or none")
        self.translucent_settings = translucent
        self.translucent_indirect = translucent_indirect
        self._translucent = None            # TranslucentRenderer, False when the scene has none
        self._translucent_source = None     # approx.irradiance_samples.CacheIrradiance
        self._translucent_records = None    # LaneLookup of the lumitexel hit records on translucent objects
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
                    iteration_input=s.iteration_input,
                    levels=level_plan(s.lumitexel_size, texels_per_sigma=s.texels_per_sigma))
        return self._lumitexels

    def splat_pairs(self) -> SplatPairs:
        if self._splat is None:
            caches, gb = self.caches(), self.base.gbuffer()
            with self.timer("splat_pairs"):
                self._splat = build_splat_pairs(gb, caches, self.scene_data, weight=self.prc.weight,
                                                max_normal_deg=self.prc.max_normal_deg,
                                                min_weight=self.prc.min_weight)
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
            from .translucent import TranslucentRenderer, TranslucentSettings, translucent_objects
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
            from .irradiance_samples import CacheIrradiance
            s = self.prc
            self._translucent_source = CacheIrradiance(
                self.scene_data, tr.samples, self.caches(), self.base.shadow_maps().visibility,
                method=self.translucent_indirect, rays=tr.settings.indirect_rays, seed=tr.settings.seed,
                weight=s.weight, max_normal_deg=s.max_normal_deg, neighbours=s.record_neighbours)
        return self._translucent_source

    def translucent_records(self):
        """The lumitexel hit records on translucent objects, prepared for their light (cold), or None."""
        tr = self.translucent_renderer()
        if tr is None:
            return None
        if self._translucent_records is None:
            rec = self.lumitexels().records
            self._translucent_records = tr.prepare_lanes(rec.points.p, rec.points.object_id, rec.points.valid)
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
        tints the surfaces near it through the caches; its null boundary reflects nothing else. The
        objects' samples are lit by the lights (shadow maps) and an indirect term that cannot be the
        converged caches' (they need these lumitexels first): for ``gather``, two bounces -- the gather hits'
        direct light plus their light from the one-bounce caches (these maps, pre-convolved once more, no
        iteration); 0 for ``lookup``; the translucent module's own source otherwise. Measured on
        ``translucent.xml`` (64x64, 1,500 caches; relMSE of the floor and walls next to the object against
        volpath): 0.033 without the object's light in the lumitexels, 0.018 with one bounce, 0.014 with two,
        0.013 with the converged caches (a second solve).

        Parameters
        ----------
        direct_maps : mi.Float
            :meth:`approx.lumitexel.Lumitexels.direct` (cache-major ``N x N`` maps).

        Returns
        -------
        mi.Float
            The same layout (``direct_maps`` itself without translucent objects or hits on them).
        """
        tr = self.translucent_renderer()
        if tr is None:
            return direct_maps
        from .lumitexel import to_maps
        lum = self.lumitexels()
        rec = lum.records
        lanes = self.translucent_records()
        if lanes.points is None:
            return direct_maps
        # No timer here: this runs inside lumitexel_state's "reshade_lumitexels".
        source = self.translucent_source()
        if source is not None:
            if source.method == "gather":
                # Two bounces: the gather hits' direct light and their light from the one-bounce caches
                # (these maps, pre-convolved without their raw level; no iteration).
                one = LumitexelState(direct=direct_maps, indirect=dr.zeros(mi.Float, lum.bounce_size ** 2 * 3 * lum.n_caches))
                indirect = source.irradiance(self.scene_data.materials, lum.pyramid(one, include_raw=False))
            else:
                indirect = dr.zeros(mi.Color3f, tr.samples.count)
        else:
            indirect = tr.indirect_irradiance()
        power = tr.sample_irradiance(indirect) * tr.samples.area
        terms = tr.sample_radiance(power)
        radiance = tr.radiance_at_lanes(lanes, rec.points.n, rec.wo, terms)
        out = direct_maps + to_maps(radiance, lum.size, lum.n_caches)
        dr.eval(out)
        return out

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
