"""Stage ``translucent``: dipole splatting of irradiance samples onto the screen (Chen et al. 2012 style).

A translucent object (DESIGN.md section 3: closed shape, ``null`` boundary, homogeneous index-matched
interior) shows only light scattered inside it. Its radiance at a visible point ``xo`` towards the camera
is the diffusion integral over where light entered (:mod:`approx.dipole`, Jensen et al. 2001 eq. 5 with
``Ft = 1``)::
    Lo(xo, wo) = sum_i Phi_i [w_phi phi(|xo - xi|) + (w_E + w_mu mu_o) E(|xo - xi|)]  (+ single scattering)

with ``Phi_i = E_i A_i`` the power entering irradiance sample ``i`` (:mod:`approx.irradiance_samples`).
:class:`TranslucentRenderer` composes the parts, one concept per module:
- :mod:`approx.translucent_medium` -- the objects' media, read and validated;
- :mod:`approx.translucent_hierarchy` -- their irradiance samples, clusters and distance bands;
- :mod:`approx.translucent_kernel` -- the cluster -> profile -> scatter kernel every sum uses;
- :mod:`approx.translucent_screen` -- the multiresolution screen splats at the G-buffer lanes;
- :mod:`approx.translucent_lookup` -- the same sums at the samples, interpolated at surface points (for the
  radiance caches, :mod:`approx.translucent_gi`);
- :mod:`approx.translucent_transmittance` -- the unscattered light through thin parts: the scene behind an
  object seen through it (``view_transmittance``) and lights seen through it (``light_transmittance``);
and lights the samples here: the lights through ``visibility`` (through translucent objects, attenuated,
where it is the shadow maps' translucent layer or the exact rays of the default), plus an indirect
irradiance (``TranslucentSettings.indirect``). The pixel of a lane on an object is then::

    L = Lo(diffusion) (+ single scattering) + exp(-sigma_t chord) L_behind

with ``L_behind`` the light of the first opaque surface behind the object along the camera ray.

Ground truth: volumetric path tracing (``reference.render_reference(scene, "translucent")``) on the same
pixels; ``scripts/bench_translucent.py`` measures accuracy and speed.

References
----------
.. [1] H. W. Jensen, S. R. Marschner, M. Levoy, P. Hanrahan, "A practical model for subsurface light
   transport", SIGGRAPH 2001 -- eq. 4 (the dipole's ``Rd``), eq. 5 (the BSSRDF, here with ``Ft = 1``).
.. [2] H. W. Jensen, J. Buhler, "A rapid hierarchical rendering technique for translucent materials",
   SIGGRAPH 2002 -- irradiance samples, their spacing, the clustered hierarchy.
.. [3] G. Chen, P. Peers, J. Zhang, X. Tong, "Real-time rendering of deformable heterogeneous translucent
   objects using multiresolution splatting", The Visual Computer 28, 2012 -- the screen-space
   multiresolution splats.
.. [4] E. d'Eon, "A better dipole", 2012 -- the ``better`` profile.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace

import drjit as dr
import mitsuba as mi

from reference.lights import incident_light

from . import dipole
from .camera import Camera
from .irradiance_samples import direct_light_terms, exact_visibility_fn, traced_indirect_irradiance
from .settings import TranslucentSettings
from .translucent_hierarchy import SampleHierarchy
from .translucent_kernel import diffusion_radiance
from .translucent_lookup import LaneLookup, SampleRadiance, SurfaceLookup, prepare_lanes, prepare_points, radiance_at
from .translucent_screen import ScreenSplats
from .translucent_transmittance import MediumTable, ViewTransmittance, exact_transmittance_fn

__all__ = ["TranslucentResult", "TranslucentRenderer"]


@dataclass
class TranslucentResult:
    """The translucent stage at the G-buffer samples.

    Attributes
    ----------
    radiance : mi.Color3f
        Per G-buffer lane: the translucent objects' outgoing radiance (0 on other surfaces and misses).
    multiple, single : mi.Color3f
        Its diffusion and single-scattering parts.
    transmitted : mi.Color3f or None
        Its view-transmittance part (the scene behind the object seen through it,
        :class:`approx.translucent_transmittance.ViewTransmittance`); None when switched off.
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
    transmitted: mi.Color3f | None = None
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


class TranslucentRenderer:
    """Irradiance samples, their hierarchy, and the splatting of the translucent stage for one scene.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    settings : TranslucentSettings, optional
    visibility : callable, optional
        ``visibility(light_index, p, ng, active) -> mi.Float`` or ``mi.Color3f`` for the lights
        (``ShadowAtlas.visibility``); default exact shadow rays, through translucent objects
        (:func:`approx.translucent_transmittance.exact_transmittance_fn`) with
        ``TranslucentSettings.light_transmittance``.

    Notes
    -----
    Construction places the samples and builds the hierarchy (host, once per geometry). :meth:`render`
    (per frame) computes the irradiance, the cluster sums and the splats; medium parameters are opaque
    Dr.Jit data (:meth:`set_medium`), so an edit re-renders without compiling. :meth:`with_indirect` gives
    a renderer of the same objects lit by another indirect source (one set of samples, one medium).
    """

    def __init__(self, scene_data, settings: TranslucentSettings | None = None, *, visibility=None):
        self.settings = (settings or TranslucentSettings()).validate()
        self.scene_data = scene_data
        self.media = MediumTable(scene_data)
        if visibility is None:
            visibility = (exact_transmittance_fn(scene_data, self.media, layers=self.settings.transmittance_layers)
                          if self.settings.light_transmittance else exact_visibility_fn(scene_data.scene))
        self.visibility = visibility
        self.view_transmittance = ViewTransmittance(scene_data, self.media, visibility,
                                                    layers=self.settings.transmittance_layers)
        self.camera = Camera.of(scene_data)
        self.hierarchy = SampleHierarchy(scene_data, self.settings)
        self.screen = ScreenSplats(self.camera, self.settings)
        self.sample_terms = SampleRadiance(self.settings.model)
        self._indirect = None           # indirect irradiance per sample (computed, or set_indirect)
        self._indirect_of = None        # the samples it belongs to
        self._direct = None             # per light (irradiance, cosine) at the samples (BRDF and albedo edits keep it)
        self._direct_sum = None         # their sum
        self._direct_of = None          # the samples it belongs to

    @property
    def objects(self) -> list:
        """The translucent objects (:class:`approx.translucent_hierarchy.TranslucentObject`)."""
        return self.hierarchy.objects

    @property
    def samples(self):
        """Their irradiance samples (:class:`approx.irradiance_samples.IrradianceSamples`)."""
        return self.hierarchy.samples

    def with_indirect(self, indirect: str) -> "TranslucentRenderer":
        """A renderer of the same objects whose samples' indirect irradiance is ``indirect`` (a value of
        ``TranslucentSettings.indirect``).

        It shares this one's samples, hierarchy, media and splat data: a medium edit through either is the
        other's too (:meth:`set_medium`), and nothing is placed or built twice.
        """
        twin = copy.copy(self)          # the same hierarchy, screen splats and sample sums
        twin.settings = replace(self.settings, indirect=indirect).validate()
        twin._indirect, twin._indirect_of = None, None
        return twin

    def set_medium(self, key, *, albedo=None, sigma_t=None) -> bool:
        """Change a translucent object's medium.

        An albedo edit is data (opaque arrays): the next :meth:`render` recompiles nothing, and the samples,
        hierarchy and view data stay. A ``sigma_t`` edit changes the sample spacing (one mean free path),
        the profile's reach and so the hierarchy: every object's samples and hierarchy are rebuilt
        (deterministic from the seed) and what depends on them is rebuilt on next use -- a cold start of
        this renderer (seconds), after which ``samples`` is a new object.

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
        rebuilt = self.hierarchy.set_medium(key, albedo=albedo, sigma_t=sigma_t)
        if sigma_t is not None:
            index = self.scene_data.object_index(key)
            for obj in self.objects:
                if obj.object_id == index:
                    self.media.set_sigma_t(index, obj.medium.sigma_t)
            self.view_transmittance.invalidate()
        return rebuilt

    # -- irradiance -------------------------------------------------------------------------------
    def set_indirect(self, irradiance) -> None:
        """Indirect irradiance at the samples (mi.Color3f, one per sample, e.g. from the radiance caches)."""
        self._indirect, self._indirect_of = mi.Color3f(irradiance), self.samples

    def indirect_irradiance(self) -> "mi.Color3f":
        """Indirect irradiance at the samples (computed once for ``indirect = traced``; cached)."""
        mode = self.settings.indirect
        if mode == "none" or self.samples.count == 0:
            return mi.Color3f(0.0)
        if self._indirect_of is not self.samples:
            self._indirect, self._indirect_of = None, None
        if self._indirect is None:
            if mode == "external":
                return mi.Color3f(0.0)
            integrator = mi.load_dict({"type": "volpath"}) if mode == "path" else None
            self._indirect = traced_indirect_irradiance(self.scene_data, self.samples, self.visibility,
                                                        rays=self.settings.indirect_rays, seed=self.settings.seed,
                                                        integrator=integrator)
            self._indirect_of = self.samples
        return self._indirect

    def sample_irradiance(self, indirect=None) -> "mi.Color3f":
        """Irradiance entering every sample: lights through ``visibility``, plus indirect (not evaluated).

        Parameters
        ----------
        indirect : mi.Color3f, optional
            Indirect irradiance per sample to use instead of :meth:`indirect_irradiance`.
        """
        return self.direct_irradiance() + (self.indirect_irradiance() if indirect is None else indirect)

    def direct_irradiance(self) -> "mi.Color3f":
        """The lights' irradiance at the samples (the sum of :meth:`direct_light_terms`, evaluated)."""
        self.direct_light_terms()
        return self._direct_sum

    def direct_light_terms(self) -> list:
        """Per light ``(E_l, cos_l)`` at the samples (:func:`approx.irradiance_samples.direct_light_terms`, evaluated).

        They depend on the samples, the lights and ``visibility`` only -- not on any BRDF, nor on the
        medium's albedo -- so they are computed once per set of samples (a ``sigma_t`` edit gives new ones)
        and every frame and every BRDF or albedo edit reuses them.
        """
        if self._direct_of is not self.samples:
            self._direct = direct_light_terms(self.samples, self.scene_data.lights, self.visibility)
            total = mi.Color3f(0.0) if self._direct else dr.zeros(mi.Color3f, self.samples.count)
            for e, _ in self._direct:
                total = total + e
            self._direct_sum = total
            dr.eval(self._direct, self._direct_sum)
            self._direct_of = self.samples
        return self._direct

    def _sample_media(self):
        """Per sample: its object's ``(sigma_t, albedo)`` (mi.Color3f each, from the objects' opaque data)."""
        lane = dr.arange(mi.UInt32, self.samples.count)
        sigma_t, albedo = mi.Color3f(1.0), mi.Color3f(0.0)
        for obj in self.objects:                   # objects, not lanes: one select each
            mine = (lane >= obj.first) & (lane < obj.first + obj.count)
            sigma_t = dr.select(mine, obj.sigma_t, sigma_t)
            albedo = dr.select(mine, obj.albedo, albedo)
        return sigma_t, albedo

    def sample_power(self, indirect=None) -> "mi.Color3f":
        """Power entering every sample for the profile: ``A_i (sum_l w(mu_l) E_l + w_d E_indirect)`` (not evaluated).

        With ``TranslucentSettings.incidence = exact`` the weights are :func:`approx.dipole.incidence_weight`
        (the half space's reflectance at each light's incidence, and under diffuse light, over the profile's
        plane total), so each sample's exitance is right for where its light comes from; with ``profile``
        they are 1 (the classical use of the profile). The weights read the media's opaque data: an albedo
        edit recompiles nothing.

        Parameters
        ----------
        indirect : mi.Color3f, optional
            Indirect irradiance per sample to use instead of :meth:`indirect_irradiance`.
        """
        E_ind = self.indirect_irradiance() if indirect is None else indirect
        if self.settings.incidence == "profile" or self.samples.count == 0:
            return (self.direct_irradiance() + E_ind) * self.samples.area
        model, single = self.settings.model, self.settings.adds_single_scattering
        sigma_t, albedo = self._sample_media()
        E = E_ind * dipole.incidence_weight(sigma_t, albedo, model, single=single)
        for e, cos_i in self.direct_light_terms():
            E = E + e * dipole.incidence_weight(sigma_t, albedo, model, cos_i, single=single)
        return E * self.samples.area

    # -- frame ------------------------------------------------------------------------------------
    def render(self, gbuffer, behind_indirect=None) -> TranslucentResult:
        """Translucent radiance at the G-buffer samples.

        Parameters
        ----------
        gbuffer : approx.gbuffer.GBuffer
        behind_indirect : callable, optional
            ``behind_indirect(behind) -> mi.Color3f``: indirect radiance of the surfaces seen through an object
            (``TranslucentSettings.view_transmittance``; :meth:`approx.translucent_gi.TranslucentGI.radiance`
            gives the caches'); default their direct light only, as the stage ``translucent`` shows the rest.

        Returns
        -------
        TranslucentResult
            Evaluated.
        """
        t0 = time.perf_counter()
        pts, n_lanes = gbuffer.points, gbuffer.size
        power = self.sample_power()
        dr.eval(power)
        dr.sync_thread()            # the LLVM backend runs kernels asynchronously: wait before timing
        t1 = time.perf_counter()
        multiple = dr.zeros(mi.Color3f, n_lanes)
        single = dr.zeros(mi.Color3f, n_lanes)
        mask = dr.zeros(mi.Bool, n_lanes)
        transmitted = dr.zeros(mi.Color3f, n_lanes) if self.settings.view_transmittance else None
        stats = {"samples": self.samples.count, "levels": []}
        for k, obj in enumerate(self.objects):
            mine = pts.valid & (pts.object_id == obj.object_id)
            mask |= mine
            sums = self.screen.splat(self.hierarchy, k, power, gbuffer, mine)
            stats["levels"].append(sums.stats)
            lanes = sums.view.lanes
            mu_o = dr.abs(dr.dot(dr.gather(mi.Vector3f, pts.n, lanes), dr.gather(mi.Vector3f, gbuffer.wo, lanes)))
            dr.scatter(multiple, diffusion_radiance(self.settings.model, sums.s_phi, sums.s_E, mu_o), lanes)
            if transmitted is not None:
                behind = self.view_transmittance.prepare(gbuffer, lanes, k)
                extra = behind_indirect(behind) if behind_indirect is not None else None
                dr.scatter(transmitted, self.view_transmittance.radiance(behind, extra), lanes)
            if self.settings.adds_single_scattering:
                single = dr.select(mine, self._single(obj, pts, gbuffer.wo, mine), single)
        radiance = multiple + single if transmitted is None else multiple + single + transmitted
        ok = dr.isfinite(radiance.x) & dr.isfinite(radiance.y) & dr.isfinite(radiance.z)
        radiance = dr.select(mask & ok, dr.maximum(radiance, 0.0), mi.Color3f(0.0))
        dr.eval(radiance, multiple, mask)
        if self.settings.adds_single_scattering:   # else a literal zero: nothing allocated for it
            dr.eval(single)
        if transmitted is not None:
            dr.eval(transmitted)
        dr.sync_thread()
        t2 = time.perf_counter()
        return TranslucentResult(radiance=radiance, multiple=multiple, single=single, mask=mask, transmitted=transmitted,
                                 timings={"irradiance_s": t1 - t0, "splat_s": t2 - t1, "total_s": t2 - t0},
                                 stats=stats)

    def _single(self, obj, pts, wo, active):
        """Single scattering of the half space at each lane (the lane's own light and visibility;
        Hanrahan & Krueger 1993, :func:`approx.dipole.single_scattering`)."""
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

    # -- light at arbitrary surface points (lumitexels) -----------------------------------------------
    def sample_radiance(self, power=None, *, fixed_clusters: bool = False):
        """Diffusion terms ``(S_phi, S_E)`` at every irradiance sample (mi.Color3f each, evaluated).

        Parameters
        ----------
        power : mi.Color3f, optional
            Power entering each sample (default: :meth:`sample_power`).
        fixed_clusters : bool
            Clusters at their area-weighted centres, with cached, light-independent terms (default False:
            power-weighted; see :mod:`approx.translucent_lookup`).
        """
        if power is None:
            power = self.sample_power()
        return self.sample_terms(self.hierarchy, power, fixed_clusters=fixed_clusters)

    def prepare_points(self, p, object_id, *, k: int = 4) -> SurfaceLookup:
        """:func:`approx.translucent_lookup.prepare_points` on these objects' samples."""
        return prepare_points(self.hierarchy, p, object_id, k=k)

    def prepare_lanes(self, p, object_id, active=True) -> LaneLookup:
        """:func:`approx.translucent_lookup.prepare_lanes` on these objects' samples."""
        return prepare_lanes(self.hierarchy, p, object_id, active)

    def radiance_at(self, lookup: SurfaceLookup, n, wo, sample_terms=None) -> "mi.Color3f":
        """Outgoing radiance of translucent objects at prepared surface points towards ``wo``
        (:func:`approx.translucent_lookup.radiance_at`); ``sample_terms`` default :meth:`sample_radiance`."""
        return radiance_at(lookup, n, wo, sample_terms or self.sample_radiance(), self.settings.model)
