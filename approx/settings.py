"""Settings of the fast path, one typed dataclass per concern, with documented defaults.

- :class:`GBufferSettings` -- subpixel sampling of the G-buffer (:mod:`approx.gbuffer`);
- :class:`ShadowSettings` -- shadow-map resolution, depth bias and PCF (:mod:`approx.shadowmap`);
- :class:`ApproxSettings` -- the two above, what :class:`approx.pipeline.ApproxRenderer` takes;
- :class:`PRCSettings` -- pre-convolved radiance caching (Scherzer et al. 2012): cache placement and validity
  (:mod:`approx.caches`), lumitexels and their bounce iteration (:mod:`approx.lumitexel`), pre-convolution
  (:mod:`approx.preconvolve`) and splatting (:mod:`approx.splat`), what :class:`approx.prc.PRCRenderer`
  takes beside an :class:`ApproxSettings`;
- :class:`TranslucentSettings` -- dipole splatting of translucent objects (:mod:`approx.translucent`).

``asdict()`` of them is what goes into every output's JSON sidecar, and the CLI builds its approx-only
options (:func:`matedit.app.options.add_approx_options`) with the defaults of the fields here, so a default
has one home.

Every setting is validated at the door (:meth:`ApproxSettings.validate`): a bad value is a
:class:`~matedit.core.errors.UserError` naming the setting and the fix, since settings come from the user
(command line, bench scripts).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from matedit.core.settings import need as _need

__all__ = ["GBufferSettings", "ShadowSettings", "PRCSettings", "TranslucentSettings", "ApproxSettings",
           "SPLAT_WEIGHTS", "DIFFUSION_MODELS", "SINGLE_SCATTERING_DEFAULT", "INDIRECT_WITH_CACHES", "PLACEMENTS"]

#: Cache placements (:func:`approx.caches.place_caches`).
PLACEMENTS = ("poisson", "adaptive", "view")
#: Splat weights of the radiance caches (:func:`approx.splat.splat_weight`).
SPLAT_WEIGHTS = ("gautron", "gaussian")
#: Diffusion profiles of translucent objects (:mod:`approx.dipole`).
DIFFUSION_MODELS = ("jensen", "better", "pbd", "burley", "burley_ss")
#: Whether a diffusion model adds the exact single-scattering term by default (:mod:`approx.dipole`): ``pbd``
#: and ``burley_ss`` leave single scattering out of their profile, the others already hold it.
SINGLE_SCATTERING_DEFAULT = {"jensen": False, "better": False, "pbd": True, "burley": False, "burley_ss": True}
#: Indirect sources of translucent samples in the PRC stages; the first two read the radiance caches.
INDIRECT_WITH_CACHES = ("gather", "lookup", "traced", "path", "none")


@dataclass(frozen=True)
class GBufferSettings:
    """How the G-buffer samples each pixel.

    Attributes
    ----------
    subpixel : int
        ``N``: each pixel is sampled at the centres of an ``N x N`` grid of strata (deterministic), default
        2 (4 samples per pixel). The pixel value is their mean, the box filter of the scene's ``hdrfilm``:
        edges then match the box-filtered reference up to the coverage error of ``N^2`` point samples.
        1 = one sample at the pixel centre (aliased edges).
    """
    subpixel: int = 2

    @property
    def samples_per_pixel(self) -> int:
        return self.subpixel * self.subpixel

    def validate(self) -> "GBufferSettings":
        _need(isinstance(self.subpixel, int) and 1 <= self.subpixel <= 16, f"subpixel={self.subpixel}",
              "the subpixel grid must be a whole number from 1 to 16", "use e.g. --subpixel 2 (2x2 samples)")
        return self


@dataclass(frozen=True)
class ShadowSettings:
    """Shadow maps: resolution, depth bias and percentage-closer filtering (see :mod:`approx.shadowmap`).

    Biases are in units of the *texel footprint* ``w = d * s`` (``d`` the distance from the light, ``s`` the
    texel size in the face's tangent plane at unit distance), so they scale with the scene and the map
    resolution. A depth texel whose centre is ``rho`` texels from the point's own projection counts as lit
    when

        stored_depth >= d - w constant_bias - min(planar, w slope_bias min(tan(theta), max_slope) rho)

    where ``theta`` is the angle between the geometric normal and the light direction and ``planar`` how
    much nearer the receiver's tangent plane is along that texel's ray (0 if farther). A plane tilted by
    ``theta`` changes its depth by ``w tan(theta)`` per texel, so ``slope_bias = 1`` would just suffice
    for a plane; the default bound leaves a margin for the curved receivers it applies to.

    Attributes
    ----------
    resolution : int
        Texels per side of every face (cube faces of point lights, the face of a spot), guard band
        included; default 256. ``scripts/bench_direct.py`` measures the shadow disagreement it gives (the
        fraction of lit pixels whose visibility differs from exact shadow rays by more than 0.5). Memory:
        ``6 resolution^2 4`` bytes per point light (1.5 MiB at 256).
    constant_bias : float
        Depth bias independent of the slope, in texel footprints (default 0.5): covers rounding in the
        depth and in the hit points.
    slope_bias : float
        Slope-scaled bias factor, per texel of distance between the compared texel and the point's
        projection (default 1.5): the most bias a texel gets, whatever the receiver plane says.
    max_slope : float
        Clamp of ``tan(theta)`` (default 200, i.e. 89.7 degrees): beyond it the bias stops growing and
        very grazing receivers may show acne; they receive under 0.5 % of the light at normal incidence.
    pcf_radius : int
        Percentage-closer filtering: ``(2 r + 1)^2`` bilinear taps one texel apart (default 1: 3x3 taps,
        a 4x4-texel footprint with tent weights). 0 = one bilinear tap (2x2 texels).
    spot_face_max_deg : float
        A spot light whose cutoff angle is at most this (degrees) gets one perspective face covering its
        cone; a wider one gets a cube map like a point light (default 60).
    """
    resolution: int = 256
    constant_bias: float = 0.5
    slope_bias: float = 1.5
    max_slope: float = 200.0
    pcf_radius: int = 1
    spot_face_max_deg: float = 60.0

    @property
    def guard_texels(self) -> int:
        """Texels of the guard band round each face: PCF taps near a face's edge stay inside the face."""
        return self.pcf_radius + 2

    def validate(self) -> "ShadowSettings":
        _need(isinstance(self.pcf_radius, int) and 0 <= self.pcf_radius <= 8, f"pcf_radius={self.pcf_radius}",
              "the PCF radius must be a whole number from 0 to 8 texels", "use e.g. --pcf-radius 1")
        _need(isinstance(self.resolution, int) and 4 * self.guard_texels <= self.resolution <= 8192,
              f"shadow resolution={self.resolution}",
              f"the shadow-map resolution must be a whole number from {4 * self.guard_texels} to 8192",
              "use e.g. --shadow-res 256")
        for name in ("constant_bias", "slope_bias"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, f"{name}={v}",
                  "the bias must be a finite number >= 0", f"use e.g. {name}={getattr(ShadowSettings, name)}")
        _need(math.isfinite(self.max_slope) and self.max_slope > 0, f"max_slope={self.max_slope}",
              "the slope clamp must be a finite number > 0", "use e.g. max_slope=200")
        _need(0 < self.spot_face_max_deg < 90, f"spot_face_max_deg={self.spot_face_max_deg}",
              "one perspective face covers less than 90 degrees either side of its axis",
              "use a value in (0, 90), e.g. 60")
        return self


@dataclass(frozen=True)
class PRCSettings:
    """Pre-convolved radiance caching: placement, lumitexels, pre-convolution, splatting, iteration.

    Attributes
    ----------
    caches : int
        Number of radiance caches (default 12,000, the report's figure).
    placement : str
        ``poisson`` (default: Poisson-disk over all surfaces, Scherzer et al. 2012 section 5, the report's
        choice), ``adaptive`` (Poisson-disk with a density that grows near other geometry, on glossy
        receivers and near translucent objects: Ward et al. 1988, Krivanek et al. 2005/2006; see
        :mod:`approx.caches`) or ``view`` (adapted to the fixed view, Clustered-PRC style, Rehfeld et al.
        2014). The bundled views see almost every surface, and screen-uniform caches thin out where the
        lumitexels' hit points need them; ``scripts/bench_prc.py --sections compare`` measures placement and
        weight at equal cache count, ``scripts/bench_adaptive.py`` adaptive against uniform at equal count and
        equal time.
    view_fraction : float
        Share of ``view`` caches placed on visible samples; the rest are Poisson over all surfaces for what
        lumitexels see off screen (default 0.75).
    candidates_per_cache : int
        Candidates drawn per cache for Poisson-disk elimination (default 8).
    overlap : float
        Validity radius over the local cache spacing (distance to the ``spacing_neighbours``-th nearest
        cache; default 2.0 and 3): each point lies in the zones of several caches. A larger overlap
        smooths the interpolation but multiplies the splat pairs (about as ``overlap^2``), hence the
        time of every re-splat; ``scripts/bench_prc.py --sections speed`` reports the pair count
        (``stats``) and the warm re-render time.
    spacing_neighbours : int
        Which nearest cache sets the local spacing of ``overlap`` (default 3).
    adaptive_rays : int
        ``adaptive`` placement: hemisphere rays per pilot point for the harmonic mean distance and the
        translucent objects' share of the hemisphere (default 16; pooled over 8 neighbouring pilots).
    adaptive_range : float
        ``adaptive``: bound of the geometry factor ``(R_ref / R)^2`` of the density (default 3: the caches'
        spacing shrinks by up to ``sqrt(3)`` near other geometry).
    adaptive_glossy : float
        ``adaptive``: bound of the glossy receiver's factor ``1 + w_s (alpha - 1)`` (default 1.5).
    adaptive_translucent : float
        ``adaptive``: factor of the density where translucent objects cover half the hemisphere or more
        (default 2).
    lumitexel_size : int
        Texels per side of each paraboloid map (default 32), a power of two from 8 to 64.
    bounce_size : int
        Resolution of the iterated indirect term of the lumitexels (default 16, at most
        ``lumitexel_size``).
    iteration_input : int
        Convolution input size of the bounce iteration's pyramid (default 8; see
        :class:`approx.lumitexel.Lumitexels`).
    conv_rank : int
        Rank of the pre-convolution's matrix product (default 96; 0: exact; see
        :class:`approx.preconvolve.PyramidBuilder`). The lobe matrix is close to low rank, so its
        truncated SVD costs part of the multiply-adds for an error far below the image's error against the
        reference; ``scripts/profile_prc.py`` times the convolution's matrix products (``BatchedGemm``)
        per warm edit, ``scripts/bench_prc.py --sections accuracy`` the image's error.
    texels_per_sigma : float
        MIP level resolution, texels per lobe width (default 1.5, see :func:`approx.preconvolve.level_plan`).
    weight : str
        Splat weight (:func:`approx.splat.splat_weight`): ``gaussian`` (default; the seed report's RBF) or
        ``gautron`` (Ward's weight as in Gautron et al. 2005). Ward's weight is infinite at each cache, so
        every cache shows as a disc; the Gaussian is smooth. ``scripts/bench_prc.py --sections compare``
        measures both at equal cache count.
    max_normal_deg : float
        Normal tolerance of the weight (default 30 degrees).
    min_weight : float
        Weight sum under which a sample is filled from its nearest cache (default 0.02).
    splat_prune : float
        Screen splat pairs carrying less than this fraction of their sample's weight are dropped, their
        weight given to the sample's other pairs (:func:`approx.splat.build_splat_pairs`; default 0.04).
        The pairs at the rim of a cache's zone carry little weight but cost as much to shade per edit as any
        other; dropping them trades a small error for fewer pairs. ``scripts/bench_prc.py`` reports the
        pair count (``stats`` of the speed section) and the error (accuracy section) of the default.
    record_neighbours : int
        Caches that shade each hit record's indirect light (default 2). The cost of a bounce iteration
        grows linearly with it, while the light after two or more bounces is smooth;
        ``scripts/profile_prc.py`` times the bounce shading per warm edit.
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
    adaptive_rays: int = 16
    adaptive_range: float = 3.0
    adaptive_glossy: float = 1.5
    adaptive_translucent: float = 2.0
    lumitexel_size: int = 32
    bounce_size: int = 16
    iteration_input: int = 8
    conv_rank: int = 96
    texels_per_sigma: float = 1.5
    weight: str = "gaussian"
    max_normal_deg: float = 30.0
    min_weight: float = 0.02
    splat_prune: float = 0.04
    record_neighbours: int = 2
    tolerance: float = 0.01
    max_iterations: int = 32
    seed: int = 0

    def validate(self) -> "PRCSettings":
        _need(isinstance(self.caches, int) and 8 <= self.caches <= 1_000_000, f"caches={self.caches}",
              "the cache count must be a whole number from 8 to 1,000,000", "use e.g. --caches 12000")
        _need(self.placement in PLACEMENTS, f"placement={self.placement}",
              "unknown cache placement", f"use one of {', '.join(PLACEMENTS)}")
        _need(isinstance(self.adaptive_rays, int) and not isinstance(self.adaptive_rays, bool)
              and 1 <= self.adaptive_rays <= 256, f"adaptive_rays={self.adaptive_rays}",
              "must be a whole number from 1 to 256", "use e.g. 16")
        for name in ("adaptive_range", "adaptive_glossy", "adaptive_translucent"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 1.0 <= v <= 64.0,
                  f"{name}={v}", "must be a bound from 1 (no adaptation) to 64",
                  f"use e.g. {getattr(PRCSettings, name)}")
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
        _need(isinstance(self.conv_rank, int) and 0 <= self.conv_rank <= 4096, f"conv_rank={self.conv_rank}",
              "must be 0 (exact) or a whole number up to 4096", "use e.g. 96")
        _need(self.weight in SPLAT_WEIGHTS, f"weight={self.weight}", "unknown splat weight",
              f"use one of {', '.join(SPLAT_WEIGHTS)}")
        for name in ("overlap", "texels_per_sigma", "min_weight", "tolerance"):
            v = getattr(self, name)
            _need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, f"{name}={v}",
                  "must be a finite number > 0", f"use e.g. {getattr(PRCSettings, name)}")
        _need(isinstance(self.splat_prune, (int, float)) and 0.0 <= self.splat_prune < 0.5,
              f"splat_prune={self.splat_prune}", "must lie in [0, 0.5)", f"use e.g. {PRCSettings.splat_prune}")
        _need(0.0 < self.max_normal_deg < 90.0, f"max_normal_deg={self.max_normal_deg}",
              "the normal tolerance must lie in (0, 90) degrees", "use e.g. 30")
        for name in ("record_neighbours", "spacing_neighbours", "candidates_per_cache"):
            v = getattr(self, name)
            _need(isinstance(v, int) and 1 <= v <= 64, f"{name}={v}", "must be a whole number from 1 to 64",
                  f"use e.g. {getattr(PRCSettings, name)}")
        _need(isinstance(self.max_iterations, int) and 0 <= self.max_iterations <= 1000,
              f"max_iterations={self.max_iterations}", "must be a whole number from 0 to 1000", "use e.g. 32")
        return self

    def placement_options(self) -> dict:
        """Keyword arguments of :func:`approx.caches.place_caches` (after ``method``, ``gbuffer``, ``seed``)."""
        return dict(view_fraction=self.view_fraction, candidates_per_cache=self.candidates_per_cache,
                    overlap=self.overlap, spacing_neighbours=self.spacing_neighbours, rays=self.adaptive_rays,
                    geometry_range=self.adaptive_range, glossy_max=self.adaptive_glossy,
                    translucent_max=self.adaptive_translucent)

    def with_lumitexel_size(self, n: int) -> "PRCSettings":
        """These settings with ``n`` texels per lumitexel side; the bounce term's resolution is capped at
        ``n`` (it cannot be finer than the maps it iterates)."""
        return replace(self, lumitexel_size=n, bounce_size=min(self.bounce_size, n))

    def asdict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TranslucentSettings:
    """Settings of translucent objects: samples, hierarchy, profile, and the sources of their indirect light.

    Attributes
    ----------
    model : str
        Diffusion profile (:mod:`approx.dipole`): ``burley`` (default: Christensen & Burley 2015's normalized
        diffusion with the total reflectance of an index-matched half space, every order in the profile),
        ``burley_ss`` (the same for the multiply scattered light, plus the exact single scattering of the
        lights: the closest to volpath on isolated objects, but the single scattering of *indirect* light is
        not modelled, so objects lit mostly by other surfaces come out dark), ``jensen`` (classical dipole of
        Jensen et al. 2001, Lambertian), ``better`` (d'Eon 2012's D, directional diffusion radiance) or
        ``pbd`` (photon beam diffusion, Habel et al. 2013: better dipoles along the incident beam, multiple
        scattering only). ``scripts/bench_profiles.py`` measures them against volpath on isolated objects.
    spacing_mfp : float
        Irradiance-sample spacing in mean free paths of the densest channel (default 1.0).
    sample_count : int or None
        If given, the spacing is chosen to give about this many samples per object instead.
    min_samples : int
        At least about this many samples per object (default 1024): the spacing is at most
        ``sqrt(area / (1.86 min_samples))``. An optically thin or small object (a slab 0.5 mfp thick,
        1 x 1 wide: 22 samples at one mfp) would otherwise alias the irradiance of a light near it.
    near_spacings : float
        ``d0`` in sample spacings: level 0 (individual samples) handles distances below ``2 d0``
        (default 2.0). Larger is more accurate and slower (level-0 footprint grows as its square).
    reach_tolerance : float
        The profile is cut where its tail holds this fraction of its exitance (default 1e-3).
    single_scattering : bool or None
        Add the single-scattering term of a lit half space (Hanrahan & Krueger 1993) at each visible point.
        None (default): as the model asks (:data:`SINGLE_SCATTERING_DEFAULT`, :attr:`adds_single_scattering`)
        -- on for ``pbd``, whose profile leaves single scattering out, off for the others, whose profile
        already holds it (their real source one mean free path deep stands for the first scattering; adding
        the term counts that light twice). True/False force it (``scripts/bench_profiles.py`` measures both).
    incidence : str
        How the power entering a sample meets the profile: ``exact`` (default) -- each light's irradiance
        weighted by the index-matched half space's total reflectance at its incidence, and the indirect
        irradiance by the reflectance under diffuse light, over the profile's plane total
        (:func:`approx.dipole.incidence_weight`, Chandrasekhar's H-function): oblique and diffuse light reflect
        more than the normal-incidence total every profile is made for; ``profile`` -- unweighted (the
        classical use of each profile). ``scripts/bench_profiles.py`` and ``tests/test_dipole.py`` measure both.
    indirect : str
        Indirect irradiance at the samples in the ``translucent`` stage: ``traced`` (one-bounce gather,
        :func:`approx.irradiance_samples.traced_indirect_irradiance`), ``path`` (path-traced gather with
        Mitsuba's ``volpath``: all bounces; a measurement tool, slow), ``none``, or ``external`` (set by
        :meth:`approx.translucent.TranslucentRenderer.set_indirect`). Default ``traced``.
    indirect_with_caches : str
        Indirect irradiance at the samples in the PRC stages (``full``, :mod:`approx.translucent_gi`):
        ``gather`` (default; a final gather through the radiance caches,
        :class:`approx.irradiance_samples.CacheIrradiance`), ``lookup`` (the caches' cosine level at the
        samples), or the stage's own ``traced``, ``path``, ``none``. ``scripts/bench_translucent.py`` (part
        ``prc``) and ``tests/test_translucent.py::test11`` compare them against volpath.
    feedback : str
        Indirect light of the samples while the lumitexels are re-shaded, for ``indirect_with_caches =
        gather``: ``previous`` (default) -- the previous frame's converged caches, re-shaded with the current
        BRDFs at the gather hits (warm-started, like the bounce iteration; the first frame falls back to
        ``two_bounce``); ``two_bounce`` -- the one-bounce lumitexels pre-convolved once more every frame (a
        second pyramid per edit). ``scripts/bench_translucent.py`` (part ``prc``) compares them.
    indirect_rays : int
        Rays per sample of the traced gather (default 32).
    upsample_sigma : float
        Proximity width of the upsampling, in cluster spacings of the level (default 1.0).
    max_footprint : int
        Largest splat half-size in pixels of a level (default 48): a camera inside the reach of the object
        would otherwise ask for unbounded footprints; beyond it the profile is cut (reported in the result).
    seed : int
        Seed of the sample placement and the traced gather (default 0).
    view_transmittance : bool
        A camera ray that hits a translucent object also sees the scene behind it, attenuated by
        ``exp(-sigma_t chord)`` (:class:`approx.translucent_transmittance.ViewTransmittance`; default True:
        ``scripts/bench_translucent.py`` sweeps it, it matters below about ten mean free paths across).
    light_transmittance : bool
        Lights see through translucent objects, attenuated by ``exp(-sigma_t chord)`` per channel: the
        shadow maps' translucent layer (:mod:`approx.shadowmap`) and the exact shadow rays of the stage's
        default visibility (default True; False: translucent objects cast opaque shadows).
    transmittance_layers : int
        Translucent surfaces a transmittance ray crosses at most (default 8; beyond them it counts as
        blocked).
    """
    model: str = "burley"
    spacing_mfp: float = 1.0
    sample_count: int | None = None
    min_samples: int = 1024
    near_spacings: float = 2.0
    reach_tolerance: float = 1e-3
    single_scattering: bool | None = None
    incidence: str = "exact"
    indirect: str = "traced"
    indirect_with_caches: str = "gather"
    feedback: str = "previous"
    indirect_rays: int = 32
    upsample_sigma: float = 1.0
    max_footprint: int = 48
    seed: int = 0
    view_transmittance: bool = True
    light_transmittance: bool = True
    transmittance_layers: int = 8

    @property
    def adds_single_scattering(self) -> bool:
        """Whether the single-scattering term is added: ``single_scattering``, or the model's default."""
        if self.single_scattering is None:
            return SINGLE_SCATTERING_DEFAULT[self.model]
        return bool(self.single_scattering)

    def validate(self) -> "TranslucentSettings":
        _need(self.model in DIFFUSION_MODELS, f"model={self.model}", "unknown diffusion model",
             f"use one of {', '.join(DIFFUSION_MODELS)}")
        _need(self.single_scattering in (None, True, False), f"single_scattering={self.single_scattering}",
             "single scattering is on, off or the model's default", "use true, false or leave it out")
        _need(math.isfinite(self.spacing_mfp) and 0.05 <= self.spacing_mfp <= 100, f"spacing_mfp={self.spacing_mfp}",
             "the sample spacing must be 0.05 to 100 mean free paths", "use e.g. 1.0")
        _need(self.sample_count is None or (isinstance(self.sample_count, int) and 16 <= self.sample_count <= 2_000_000),
             f"sample_count={self.sample_count}", "the sample count must be 16 to 2,000,000", "use e.g. 20000")
        _need(isinstance(self.min_samples, int) and 1 <= self.min_samples <= 200_000, f"min_samples={self.min_samples}",
             "the minimum sample count must be 1 to 200,000", "use e.g. 1024")
        _need(1.0 <= self.near_spacings <= 8.0, f"near_spacings={self.near_spacings}",
             "the near-field radius must be 1 to 8 sample spacings", "use e.g. 2.0")
        _need(1e-6 <= self.reach_tolerance <= 0.1, f"reach_tolerance={self.reach_tolerance}",
             "the reach tolerance must be in [1e-6, 0.1]", "use e.g. 1e-3")
        _need(self.incidence in ("exact", "profile"), f"incidence={self.incidence}",
             "unknown incidence weighting of translucent samples", "use exact or profile")
        _need(self.indirect in ("traced", "path", "none", "external"), f"indirect={self.indirect}",
             "unknown indirect source", "use traced, path, none or external")
        _need(self.indirect_with_caches in INDIRECT_WITH_CACHES, f"indirect_with_caches={self.indirect_with_caches}",
             "unknown indirect source of translucent objects", f"use {', '.join(INDIRECT_WITH_CACHES)}")
        _need(self.feedback in ("previous", "two_bounce"), f"feedback={self.feedback}",
             "unknown indirect light of translucent samples in the lumitexels", "use previous or two_bounce")
        _need(isinstance(self.indirect_rays, int) and 1 <= self.indirect_rays <= 1024,
             f"indirect_rays={self.indirect_rays}", "rays per sample must be 1 to 1024", "use e.g. 32")
        _need(0.1 <= self.upsample_sigma <= 10, f"upsample_sigma={self.upsample_sigma}",
             "the upsampling width must be 0.1 to 10 spacings", "use e.g. 1.0")
        _need(isinstance(self.max_footprint, int) and 2 <= self.max_footprint <= 256,
             f"max_footprint={self.max_footprint}", "the footprint cap must be 2 to 256 pixels", "use e.g. 48")
        _need(isinstance(self.view_transmittance, bool), f"view_transmittance={self.view_transmittance}",
              "view transmittance is on or off", "use True or False")
        _need(isinstance(self.light_transmittance, bool), f"light_transmittance={self.light_transmittance}",
              "light transmittance is on or off", "use True or False")
        _need(isinstance(self.transmittance_layers, int) and 2 <= self.transmittance_layers <= 64,
              f"transmittance_layers={self.transmittance_layers}",
              "a transmittance ray crosses 2 to 64 translucent surfaces", "use e.g. 8")
        return self


@dataclass(frozen=True)
class ApproxSettings:
    """All settings of the fast path.

    Attributes
    ----------
    gbuffer : GBufferSettings
    shadow : ShadowSettings
    """
    gbuffer: GBufferSettings = field(default_factory=GBufferSettings)
    shadow: ShadowSettings = field(default_factory=ShadowSettings)

    def validate(self) -> "ApproxSettings":
        self.gbuffer.validate()
        self.shadow.validate()
        return self

    def asdict(self) -> dict:
        """Plain nested dict of every setting (what sidecars record)."""
        return asdict(self)
