"""The fast renderer: the stages of approx/ chained, with every intermediate result cached.

:class:`ApproxRenderer` owns one scene and keeps what each stage produced -- the G-buffer, the shadow maps,
the light samples -- so that work is redone only where its inputs changed:
==============================  ==========================================================
change                          redone
==============================  ==========================================================
a material (``set_material``)   shading only (:func:`approx.direct.shade_direct`): no ray is
                                traced and no kernel compiled (the table is data)
lights / geometry               :meth:`ApproxRenderer.invalidate`
==============================  ==========================================================

Every stage is timed (:class:`matedit.core.timing.StageTimer`): its first run, which includes compiling its
kernels, separately from the latest run.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core import stages as stage_table
from matedit.core.errors import UserError
from matedit.core.timing import StageTimer

from .budget import check_film_memory
from .direct import LightSamples, light_samples, shade_direct, weighted_visibility
from .gbuffer import GBuffer, render_gbuffer
from .scene_data import SceneData
from .settings import ApproxSettings, TranslucentSettings
from .shadowmap import ShadowAtlas, build_shadow_maps
from .translucent import TranslucentRenderer
from .translucent_medium import translucent_objects
from .translucent_transmittance import MediumTable

__all__ = ["STAGES", "StageImage", "ApproxRenderer"]

#: Stages this renderer renders as images: those of the stage table that need no radiance caches
#: (:mod:`matedit.core.stages`; :class:`approx.prc.PRCRenderer` adds the others).
STAGES = stage_table.names(where=lambda s: s.approx_image and not s.needs_caches)


@dataclass
class StageImage:
    """One stage rendered as an image.

    Attributes
    ----------
    stage : str
    image : numpy.ndarray
        HxWx3 float32: ``kd`` (albedo) for ``gbuffer``, light-weighted visibility (grey) for ``shadow``,
        linear radiance for ``direct``. Finite everywhere.
    channels : dict of str to numpy.ndarray
        Further HxW or HxWx3 images (G-buffer fields, per-light visibility, coverage) for the EXR.
    """
    stage: str
    image: np.ndarray
    channels: dict = field(default_factory=dict)


def _light_names(lights) -> list[str]:
    names = []
    for i, light in enumerate(lights):
        name = light.id or f"light{i}"
        names.append(name if name not in names else f"{name}_{i}")
    return names


class ApproxRenderer:
    """Render the stages of the fast path for one scene, caching each stage's result.

    Parameters
    ----------
    scene : mitsuba.Scene
        A scene loaded by :func:`reference.load_scene` (one shape per object).
    settings : ApproxSettings, optional
    translucent : approx.settings.TranslucentSettings, optional
        Settings of the scene's translucent objects (:meth:`translucent_renderer`).

    Examples
    --------
    >>> renderer = ApproxRenderer(reference.load_scene("scenes/cornell.xml"))     # doctest: +SKIP
    >>> before = renderer.render("direct").image                                  # doctest: +SKIP
    >>> renderer.set_material("left_wall", kd=[0.75, 0.06, 0.05])                 # doctest: +SKIP
    >>> after = renderer.render("direct").image     # re-shaded: no ray, no compile # doctest: +SKIP
    """

    def __init__(self, scene, settings: ApproxSettings | None = None, *,
                 translucent: TranslucentSettings | None = None):
        self.settings = (settings or ApproxSettings()).validate()
        self.translucent_settings = (translucent or TranslucentSettings()).validate()
        self.scene_data = SceneData.from_scene(scene)
        check_film_memory(self.scene_data, self.settings)     # before the G-buffer allocates anything
        self.timer = StageTimer()
        self._gbuffer: GBuffer | None = None
        self._atlas: ShadowAtlas | None = None
        self._samples: LightSamples | None = None
        self._radiance = None
        self._coverage = None
        self._translucent: TranslucentRenderer | None = None    # the stage's, lit by settings.indirect
        self._translucent_lit: dict = {}     # indirect source -> a renderer of the same objects lit by it

    # -- cached stages ----------------------------------------------------------------------------

    def gbuffer(self) -> GBuffer:
        """The G-buffer (traced on first use)."""
        if self._gbuffer is None:
            with self.timer("gbuffer"):
                self._gbuffer = render_gbuffer(self.scene_data, self.settings.gbuffer)
        return self._gbuffer

    def shadow_maps(self) -> ShadowAtlas:
        """The shadow maps of every light (rendered on first use)."""
        if self._atlas is None:
            ts = self.translucent_settings
            # Lights see through translucent objects (TranslucentSettings.light_transmittance): a translucent
            # layer in the maps, so the direct light, the lumitexels and the objects' samples all see it.
            table = MediumTable(self.scene_data) if ts.light_transmittance else None
            with self.timer("shadow_maps"):
                self._atlas = build_shadow_maps(self.scene_data, self.settings.shadow, translucent=table,
                                                layers=ts.transmittance_layers)
        return self._atlas

    def light_samples(self) -> LightSamples:
        """Directions, irradiance and shadow-map visibility of every light at every G-buffer sample."""
        if self._samples is None:
            gb, atlas = self.gbuffer(), self.shadow_maps()
            with self.timer("light_samples"):
                samples = light_samples(gb.points, gb.wo, self.scene_data.lights, atlas.visibility)
                dr.eval(samples)
            self._samples = samples
        return self._samples

    def direct_radiance(self) -> "mi.Color3f":
        """Direct radiance of every G-buffer sample (shaded on first use and after a material edit)."""
        if self._radiance is None:
            gb, samples = self.gbuffer(), self.light_samples()
            with self.timer("shade"):
                radiance = shade_direct(gb.points, gb.wo, samples, self.scene_data.materials)
                dr.eval(radiance)
            self._radiance = radiance
        return self._radiance

    def invalidate(self, *, geometry: bool = True, lights: bool = True) -> None:
        """Drop cached stages: everything after a geometry/camera change, shadows and light after a light change."""
        if geometry:
            self._gbuffer = None
            self._coverage = None
        if geometry or lights:
            self._atlas = None
            self._samples = None
            self._translucent = None
            self._translucent_lit = {}
        self._radiance = None

    def set_medium(self, obj, *, albedo=None, sigma_t=None) -> bool:
        """Change a translucent object's medium (:meth:`approx.translucent.TranslucentRenderer.set_medium`, the
        objects' one owner) and what this renderer derived from it.

        An albedo edit is data. A ``sigma_t`` edit also changes how much light crosses the object: the shadow
        maps' translucent layer is re-traced **in place** (the same :class:`ShadowAtlas` object, so every
        ``visibility`` bound to it sees the new optical depths) and the G-buffer's light samples and direct
        radiance are redone on next use. Returns whether the objects' samples were rebuilt.
        """
        rebuilt = self.translucent_renderer().set_medium(obj, albedo=albedo, sigma_t=sigma_t)
        if sigma_t is not None and self._atlas is not None and self._atlas.tau is not None:
            ts = self.translucent_settings
            with self.timer("shadow_maps"):
                fresh = build_shadow_maps(self.scene_data, self.settings.shadow,
                                          translucent=self.translucent_renderer().media,   # every edit so far
                                          layers=ts.transmittance_layers)
            self._atlas.tau, self._atlas.t_in, self._atlas.t_out = fresh.tau, fresh.t_in, fresh.t_out
            self._samples = None
            self._radiance = None
        return rebuilt

    def translucent_renderer(self, indirect: str | None = None) -> TranslucentRenderer:
        """The dipole splatting of the scene's translucent objects (:mod:`approx.translucent`), built once.

        This renderer is the one owner of the objects' samples, hierarchy and media. Without ``indirect``
        it is the stage ``translucent`` on its own: the lights through this renderer's shadow maps plus
        ``TranslucentSettings.indirect`` (default a one-bounce traced gather). With another ``indirect``
        (a value of that field; :class:`approx.translucent_gi.TranslucentGI` asks for ``external``, set from
        the radiance caches each frame) it is the same objects lit by that source
        (:meth:`approx.translucent.TranslucentRenderer.with_indirect`): one set of samples and one medium,
        so a medium edit through either is seen by both.

        Raises
        ------
        UserError
            For a scene without a translucent object.
        """
        if self._translucent is None:
            if not translucent_objects(self.scene_data):
                raise UserError("--stage translucent", "this scene has no translucent object (no medium)",
                                "render the direct or full stage instead, or add a closed shape with a null "
                                "BSDF and a homogeneous interior")
            atlas = self.shadow_maps()
            with self.timer("translucent_setup"):
                self._translucent = TranslucentRenderer(self.scene_data, self.translucent_settings,
                                                        visibility=atlas.visibility)
        if indirect is None or indirect == self._translucent.settings.indirect:
            return self._translucent
        if indirect not in self._translucent_lit:
            self._translucent_lit[indirect] = self._translucent.with_indirect(indirect)
        return self._translucent_lit[indirect]

    # -- edits ------------------------------------------------------------------------------------

    def set_material(self, obj, *, kd=None, ks=None, alpha=None) -> int:
        """Give an object constant Phong parameters; the next ``render("direct")`` re-shades only.

        Parameters
        ----------
        obj : int or str
            Object id (index in ``scene.shapes()``) or name (the shape's ``id``).
        kd, ks : float or sequence of 3 floats, optional
        alpha : float, optional
            Parameters not given stay as they are; see :meth:`approx.materials.MaterialTable.set`.

        Returns
        -------
        int
            The object id.
        """
        index = self.scene_data.materials.set(obj, kd=kd, ks=ks, alpha=alpha)
        self._radiance = None
        return index

    def reset_material(self, obj=None) -> None:
        """Return an object (default: all) to the scene's own parameters."""
        self.scene_data.materials.reset(obj)
        self._radiance = None

    def material_state(self, *, lumitexels: bool = True) -> dict:
        """What this renderer computed from the current materials (references to device arrays, no copy): an
        editor that puts the same materials back passes it to :meth:`restore_material_state`, so that the
        render after an undo is the one before, bit for bit, without rendering again. (``lumitexels``: as
        :meth:`approx.prc.PRCRenderer.material_state`; this renderer has none.)"""
        return {"radiance": self._radiance}

    def restore_material_state(self, state: dict) -> None:
        """Put back a :meth:`material_state` taken when the materials were the ones now set."""
        self._radiance = state["radiance"]

    # -- images -----------------------------------------------------------------------------------

    def render(self, stage: str) -> StageImage:
        """Render a stage as images (see :class:`StageImage`).

        Raises
        ------
        UserError
            For a stage the fast path does not have (yet).
        """
        if stage not in STAGES:
            raise UserError(f"--stage {stage}", "the approx method does not render this stage yet",
                            f"use one of {', '.join(STAGES)}")
        gb = self.gbuffer()
        if stage == "gbuffer":
            images = gb.images(self.scene_data)
            image = images.pop("kd")
            return StageImage(stage, image, images)
        samples = self.light_samples()
        if self._coverage is None:
            self._coverage = gb.resolve(gb.points.valid)
        coverage = self._coverage
        if stage == "shadow":
            image = gb.resolve(weighted_visibility(samples))
            if image.ndim == 2:     # grey (opaque maps); a colour through translucent objects
                image = np.repeat(image[..., None], 3, axis=2)
            channels = {"coverage": coverage}
            for name, v in zip(_light_names(self.scene_data.lights), samples.visibility):
                channels[f"visibility.{name}"] = gb.resolve(v)
            return StageImage(stage, image, channels)
        if stage == "translucent":
            # Direct light on opaque surfaces plus the light leaving the translucent objects (their null
            # boundary shades to 0 in the direct stage).
            translucent = self.translucent_renderer()
            with self.timer("translucent"):
                result = translucent.render(gb)
                dr.eval(result.radiance)
            image = gb.resolve(self.direct_radiance() + result.radiance)
            mask = gb.resolve(dr.select(result.mask, mi.Float(1.0), mi.Float(0.0)))
            return StageImage(stage, image, {"coverage": coverage, "translucent_mask": mask,
                                             "translucent": gb.resolve(result.radiance)})
        image = gb.resolve(self.direct_radiance())
        return StageImage(stage, image, {"coverage": coverage})

    def timings(self) -> dict:
        """Per-stage timings (see :class:`matedit.core.timing.StageTimer`)."""
        return self.timer.summary()
