"""The editing session: an approx renderer kept warm, paint in, BRDF maps out, the preview re-shaded.

Nguyen et al. 2013 let the user paint the colour a surface should show and find the reflectance that shows
it, with a preview fast enough to paint on. :class:`EditSession` loads a scene once, renders it with the
fast path (PRC indirect light when ``caches > 0``, direct light only otherwise) and keeps every
BRDF-independent result. An edit (:meth:`EditSession.apply_paint`):

1. finds the painted objects (each pixel's majority object; background pixels are ignored),
2. plans each one's BRDF change -- directly (:class:`edit.direct.DirectPlan`: the per-pixel solve of
   :mod:`edit.solve`) or through the surfaces that light it (:class:`edit.indirect.IndirectPlan`),
3. applies the plans: each spreads its change over the edited surface by similarity, as far as the stroke's
   reach (``local``, ``object`` or ``material``: :mod:`edit.propagate`, resolved per stroke by
   :meth:`EditSession.stroke_similarity`), into a spatially varying map (a ``bitmap`` over UVs, or
   per-vertex values) and writes the map into the renderer's surface points (:mod:`edit.maps`: the
   G-buffer samples and the lumitexels' hit records, so reflections of the edited surface change elsewhere
   too); the scene is re-rendered: the lumitexels re-shaded and iterated, pre-convolved and splatted again
   (no ray traced, no kernel compiled),
4. refines: the residual of the new render at the painted pixels updates the plans (a Newton step on the
   linear model), ``refine`` times.

A stroke on a **translucent object** (a ``null`` boundary around a homogeneous medium) edits its medium
instead (:class:`edit.translucent.TranslucentPlan`: the albedo, and the mean free path where the paint asks
for a change of translucency), solved after the BRDF plans of the same stroke, on the render they left. The
preview includes the objects' light (:meth:`EditSession.radiance`): the dipole splats lit through the
radiance caches with PRC (stage ``full``), the ``translucent`` stage's own lighting without.

Timing: :meth:`EditSession.clock` splits an edit into the renderer's part (the approx re-render) and the
editor's steps (``factors``, ``solve``, ``interpolate``, ``map_write``, ``resolve``, ``metrics``);
:meth:`EditSession.apply_paint` returns the split in ``EditResult.timings`` and ``scripts/bench_edit.py``
measures it warm.
"""
from __future__ import annotations

import dataclasses
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

import reference
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.scene_data import INVALID_OBJECT
from approx.settings import PRCSettings
from approx.splat import shade_pairs
from approx.translucent_medium import TranslucentMedium, translucent_objects
from matedit.core.color import display
from matedit.core.errors import UserError
from matedit.core.metrics import delta_e2000
from reference.scene import describe_scene

from .direct import DirectPlan
from .indirect import IndirectPlan
from .maps import SurfaceMaps, as_rows
from .paint import Paint, painted_objects
from .propagate import EditSamples, Similarity
from .records import HitRecordView
from .results import EditResult, ObjectMap
from .settings import (MATERIAL_ALPHA_TOLERANCE, MATERIAL_TOLERANCE, MODES, EditSettings, need_feather,
                       need_reach)
from .solve import DEFAULT_ALPHAS
from . import translucent
from .translucent import TranslucentPlan

__all__ = ["EditSession"]


class EditSession:
    """A scene open for painting (module docstring).

    Parameters
    ----------
    scene_path : str or Path
    edit_settings : EditSettings, optional
        The editor's settings (default ``EditSettings()``).
    res : (int, int), optional
        Render resolution (default: the scene's).
    settings : approx.settings.ApproxSettings, optional
        The fast path's settings.
    prc : approx.settings.PRCSettings, optional
        The indirect light's settings; overrides ``caches`` (default: ``PRCSettings(caches, seed)`` when
        ``caches > 0``).
    progress : callable, optional
        ``progress(step, event, seconds)`` during the cold start: ``("load", "start", 0)`` before the scene
        loads, then each of the renderer's timed steps as it starts and ends (``gbuffer``, ``shadow_maps``,
        ``light_samples``, ``placement``, ``trace_lumitexels``, ``splat_pairs``, ...;
        :attr:`matedit.core.timing.StageTimer.listeners`), and ``("ready", "end", cold_s)``. It stays attached
        to the renderer's timer only during the cold start.
    **fields
        Fields of ``edit_settings`` to replace: ``EditSession(path, caches=0)`` is
        ``EditSession(path, EditSettings(caches=0))``.
    """

    #: The renderer's timed steps of a cold start, in order (what ``progress`` reports; a scene without caches
    #: or without translucent objects skips some).
    COLD_STEPS = ("gbuffer", "shadow_maps", "light_samples", "placement", "trace_lumitexels", "splat_pairs")

    def __init__(self, scene_path, edit_settings: EditSettings | None = None, *, res=None, settings=None,
                 prc: PRCSettings | None = None, progress=None, **fields):
        if mi.variant() is None:
            reference.use_variant()
        t0 = time.perf_counter()
        es = dataclasses.replace(edit_settings or EditSettings(), **fields)
        if prc is not None:
            es = dataclasses.replace(es, caches=prc.caches)
        elif es.caches > 0:
            prc = PRCSettings(caches=es.caches, seed=es.seed)
        self.edit_settings: EditSettings = es.validate()   # the editor's settings (caches: the renderer's)
        self.scene_path = Path(scene_path)                 # the scene file (never modified)
        if progress is not None:
            progress("load", "start", 0.0)
        self.scene = reference.load_scene(self.scene_path, res=res)      # the loaded, validated scene
        self.description = describe_scene(self.scene_path)               # its XML tree (the scene writer's input)
        self.prc = prc                                     # PRC settings; None: direct light only
        if prc is not None:
            self.renderer = PRCRenderer(self.scene, settings, prc)       # the renderer kept warm
            self.base = self.renderer.base                 # its G-buffer and direct light
        else:
            self.renderer = self.base = ApproxRenderer(self.scene, settings)
        self.scene_data = self.base.scene_data             # shapes, names and material table
        self._pair_start = None                            # NumPy start of each sample's splat pairs (cached)
        self._ids_image = None                             # each pixel's majority object (cached)
        self._position_image = None                        # each pixel's mean position on it (cached)
        self._clock: dict[str, float] = {}                 # seconds per step since the last clock reset
        self.report_fn = None                              # report(message): progress of long edit steps
        self.translucent_ids = list(translucent_objects(self.scene_data))   # objects with a medium
        self._translucent_image = None                     # without PRC: the translucent light (cached)
        self._translucent_last = None                      # the translucent light of the last full render
        timer = self.base.timer
        if progress is not None:
            timer.listeners.append(progress)
        try:
            if prc is not None:
                self.renderer.cold_start()
                if self.translucent_ids:
                    self.renderer.translucent_setup()
            else:
                self.base.light_samples()
                if self.translucent_ids:
                    self.base.translucent_renderer()
        finally:
            if progress is not None:
                timer.listeners.remove(progress)
        self.records = HitRecordView(self.renderer) if prc is not None else None   # lumitexel hit records
        shape_types = {n.get("id"): n.get("type") for n in self.description.root.iter()
                       if n.tag == "shape" and n.get("id")}
        self.surfaces = SurfaceMaps(self.scene, self.scene_data, shape_types, self.renderer,   # the maps
                                    self.gbuffer.points, self.records, es.map_size)
        self._media0 = {o: self.medium(o) for o in self.translucent_ids}   # the scene's media
        self.timings = {"cold_s": time.perf_counter() - t0}   # cold start (load, first render)
        if progress is not None:
            progress("ready", "end", self.timings["cold_s"])

    # -- what plans and solvers read -----------------------------------------------------------------

    @property
    def gbuffer(self):
        return self.base.gbuffer()

    @property
    def light_samples(self):
        return self.base.light_samples()

    @property
    def has_indirect(self) -> bool:
        return self.prc is not None

    @property
    def names(self) -> list[str]:
        return list(self.scene_data.names)

    @property
    def maps(self) -> dict[int, ObjectMap]:
        """The edited objects' maps now, by object id."""
        return self.surfaces.maps

    @property
    def pair_start(self):
        """Start of each G-buffer sample's screen splat pairs (NumPy int64), None without PRC."""
        if self._pair_start is None and self.has_indirect:
            self._pair_start = np.asarray(self.renderer.splat_pairs().pairs.start, dtype=np.int64)
        return self._pair_start

    def indirect_handles(self):
        """(pyramid, splat pairs) of the current indirect light, or (None, None) without PRC."""
        if not self.has_indirect:
            return None, None
        return self.renderer.indirect_pyramid(), self.renderer.splat_pairs().pairs

    def radiance(self):
        """Per G-buffer sample: the current radiance (direct + PRC indirect + the translucent objects' light,
        :meth:`translucent_radiance`)."""
        out = self.base.direct_radiance()
        if self.has_indirect:
            out = out + self.renderer.indirect_radiance()
        light = self.translucent_radiance()
        return out if light is None else out + light

    def translucent_radiance(self):
        """Per G-buffer sample: the translucent objects' light now, or None without any. With PRC the
        objects lit through this frame's converged caches (:meth:`approx.prc.PRCRenderer.translucent_radiance`,
        the ``full`` stage's); without, the ``translucent`` stage's renderer (the lights through the shadow
        maps and its own indirect source), re-splatted after a medium edit."""
        if not self.translucent_ids:
            return None
        if self.has_indirect:
            light = self.renderer.translucent_radiance().radiance
        else:
            if self._translucent_image is None:
                self._translucent_image = self.base.translucent_renderer().render(self.gbuffer).radiance
            light = self._translucent_image
        self._translucent_last = light
        return light

    # -- media -----------------------------------------------------------------------------------------

    @property
    def translucent_model(self) -> str:
        """The diffusion model of the translucent objects (``TranslucentSettings.model``)."""
        return self.base.translucent_settings.model

    def medium(self, obj: int) -> TranslucentMedium | None:
        """Object ``obj``'s medium now (None: it has none)."""
        if obj not in self.translucent_ids:
            return None
        tr = self.renderer.translucent_renderer() if self.has_indirect else self.base.translucent_renderer()
        return next(o.medium for o in tr.objects if o.object_id == obj)

    @property
    def media(self) -> dict[int, TranslucentMedium]:
        """The edited media now (those that differ from the scene's), by object id."""
        out = {}
        for o in self.translucent_ids:
            m = self.medium(o)
            if not _same_medium(m, self._media0[o]):
                out[o] = m
        return out

    def set_medium(self, obj: int, *, albedo=None, sigma_t=None) -> None:
        """Give translucent object ``obj`` a new albedo and/or sigma_t (per unit length, scale applied;
        :meth:`approx.prc.PRCRenderer.set_medium`): the next render re-renders what depends on it (an albedo
        is data; a sigma_t rebuilds the objects' samples, seconds)."""
        with self.timed("medium"):
            if self.has_indirect:
                self.renderer.set_medium(obj, albedo=albedo, sigma_t=sigma_t)
            else:
                self.base.set_medium(obj, albedo=albedo, sigma_t=sigma_t)
            self._translucent_image = self._translucent_last = None

    def material_state(self, *, lumitexels: bool = True) -> dict:
        """The renderer's state of the current materials and media (:meth:`approx.prc.PRCRenderer.material_state`)
        plus the session's own translucent light without PRC: what :class:`edit.editor.Editor` keeps for an
        exact undo (the translucent splats scatter-add, so a re-render may differ in the last bit)."""
        state = dict(self.renderer.material_state(lumitexels=lumitexels))
        state["session_translucent"] = self._translucent_image
        return state

    def restore_material_state(self, state: dict) -> None:
        """Put back a :meth:`material_state` taken when the materials and media were the ones now set."""
        self.renderer.restore_material_state(state)
        self._translucent_image = state.get("session_translucent")
        self._translucent_last = None

    def report(self, message: str) -> None:
        """Progress of a long edit step (:attr:`report_fn`, e.g. the CLI's progress lines)."""
        if self.report_fn is not None:
            self.report_fn(message)

    def alpha_of(self, obj: int) -> float:
        """Object ``obj``'s Phong exponent now."""
        return self.surfaces.alpha_of(obj)

    def current_map(self, obj: int) -> ObjectMap:
        """Object ``obj``'s map now (a copy; :meth:`edit.maps.SurfaceMaps.current_map`)."""
        return self.surfaces.current_map(obj)

    def object_id_image(self) -> np.ndarray:
        """Each pixel's majority object id (0xFFFFFFFF on the background); the G-buffer is fixed: cached."""
        if self._ids_image is None:
            self._ids_image = self.gbuffer.object_id_image()
        return self._ids_image

    def position_image(self) -> np.ndarray:
        """Each pixel's mean surface position over its samples on its majority object (HxWx3; NaN where most
        samples hit nothing); the G-buffer is fixed: cached."""
        if self._position_image is None:
            gb = self.gbuffer
            h, w, spp = gb.height, gb.width, gb.spp
            p = as_rows(gb.points.p).reshape(h, w, spp, 3)
            ids = np.asarray(gb.points.object_id, dtype=np.uint32).reshape(h, w, spp)
            ids_img = self.object_id_image()
            on = (ids == ids_img[..., None]) & (ids_img[..., None] != INVALID_OBJECT)
            count = on.sum(axis=-1)
            mean = (p * on[..., None]).sum(axis=2) / np.maximum(count, 1)[..., None]
            self._position_image = np.where((count > 0)[..., None], mean, np.nan)
        return self._position_image

    def pixel_footprint(self, mask: np.ndarray) -> tuple[float, float]:
        """The size of a pixel on the surface at the painted pixels ``mask`` (HxW bool), world units, across
        and down the image: the median distance between the positions of horizontally (vertically) adjacent
        pixels on the same object, one of them painted.

        Where no such pair exists in one direction (a stroke one pixel wide between other objects) the other
        direction's is used; where none exists at all, the camera's: the distance to the painted surface
        times the angle between the camera rays through adjacent pixels.
        """
        pos, ids = self.position_image(), self.object_id_image()
        mask = np.asarray(mask, dtype=bool)
        out = []
        for axis in (1, 0):                       # across (x), down (y)
            a = [slice(None), slice(None)]
            b = [slice(None), slice(None)]
            a[axis], b[axis] = slice(None, -1), slice(1, None)
            a, b = tuple(a), tuple(b)
            pair = (mask[a] | mask[b]) & (ids[a] == ids[b]) & (ids[a] != INVALID_OBJECT)
            d = np.linalg.norm(pos[b] - pos[a], axis=-1)[pair]
            out.append(float(np.median(d)) if d.size else None)
        if out[0] is None and out[1] is None:
            cam = self.scene_data.camera_position()
            dist = np.linalg.norm(pos[mask & (ids != INVALID_OBJECT)] - cam, axis=-1)
            sensor = self.scene_data.sensor
            w, h = self.gbuffer.width, self.gbuffer.height
            r0, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.5), mi.Point2f(0.5, 0.5))
            r1, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(0.5 + 1.0 / w, 0.5 + 1.0 / h), mi.Point2f(0.5, 0.5))
            cos = float(np.clip(np.asarray(dr.dot(r0.d, r1.d)).reshape(-1)[0], -1.0, 1.0))
            size = float(np.median(dist)) * float(np.arccos(cos)) / np.sqrt(2.0) if dist.size else 0.0
            return size, size
        return (out[0] if out[0] is not None else out[1]), (out[1] if out[1] is not None else out[0])

    def stroke_similarity(self, mask: np.ndarray, reach: str | None = None,
                          feather: float | None = None) -> Similarity:
        """The similarity of one stroke: the settings' (``EditSettings.similarity``) with the stroke's reach
        (default ``EditSettings.reach``) and, for ``local`` and ``material`` (where the stroke's own change
        gives way to the material's one), its feather (pixels; default
        ``EditSettings.feather``) in world units at the stroke ``mask`` (HxW bool), from the pixel's size on
        the surface ``dx``, ``dy`` there (:meth:`pixel_footprint`; formula :mod:`edit.propagate`):
        ``F = feather * min(dx, dy)`` and the core ``c = sqrt(dx^2 + dy^2) / 2``. The core is half the
        pixel's diagonal, so every point of a painted pixel takes the full change; the feather is isotropic
        on the surface, so it reaches at most ``feather`` pixels in the image in any direction (in a
        foreshortened direction less, as a brush's soft edge on the surface itself would).

        Raises
        ------
        UserError
            An unknown reach, a feather that is negative or not a number.
        """
        es = self.edit_settings
        reach = es.reach if reach is None else reach
        feather = es.feather if feather is None else feather
        need_reach(reach)
        need_feather(feather)
        if reach == "object":
            return dataclasses.replace(es.similarity, reach=reach)
        dx, dy = self.pixel_footprint(mask)        # local: the fall-off; material: where the stroke's own change ends
        return dataclasses.replace(es.similarity, reach=reach, feather=float(feather) * min(dx, dy),
                                   core=0.5 * float(np.hypot(dx, dy))).validate()

    def material_objects(self, obj: int, mask: np.ndarray) -> list[int]:
        """The other objects whose *original* BRDF (the scene's) matches that of object ``obj`` where the
        stroke ``mask`` paints it (``material`` reach, :mod:`edit.propagate`).

        The stroke's BRDF is the per-channel median of the scene's ``kd``, ``ks`` over its G-buffer samples
        on ``obj``; another object matches when its scene exponent equals ``obj``'s within
        :data:`edit.settings.MATERIAL_ALPHA_TOLERANCE` (relative) and some point of it has every channel of
        ``kd`` and ``ks`` within :data:`edit.settings.MATERIAL_TOLERANCE` of the stroke's (a constant
        material at its one value, a textured one at its map points), and when it can hold a map (a
        rectangle, sphere, disk or mesh). An exponent given by a texture matches none.
        """
        mats = self.scene_data.materials
        gb = self.gbuffer
        pixels = np.flatnonzero(np.asarray(mask, dtype=bool).reshape(-1))
        lanes = (pixels[:, None] * gb.spp + np.arange(gb.spp)[None, :]).reshape(-1)
        on = np.asarray(gb.points.object_id, dtype=np.int64)[lanes] == obj
        if not on.any() or mats.textured[obj, 2]:
            return []
        kd0, ks0 = self.surfaces.original_brdf(gb.points, mi.UInt32(lanes[on].astype(np.uint32)))
        stroke = np.median(np.concatenate([kd0, ks0], axis=1), axis=0)
        alpha = np.asarray(mats.base_alpha, dtype=np.float64).reshape(-1)
        base = np.concatenate([as_rows(mats.base_kd), as_rows(mats.base_ks)], axis=1)   # (objects, 6)
        out = []
        for o in range(len(self.names)):
            if o == obj or not mats.reflects[o] or mats.textured[o, 2]:
                continue
            if abs(alpha[o] - alpha[obj]) > MATERIAL_ALPHA_TOLERANCE * max(alpha[o], alpha[obj]):
                continue
            if not (self.surfaces.map_kind(o) == "bitmap" or self.scene_data.shapes[o].is_mesh()):
                continue
            if mats.textured[o, :2].any():
                s = self.surfaces.surface(o)
                values = np.concatenate([s.kd, s.ks], axis=1)[s.valid]
            else:
                values = base[o][None, :]
            if np.any(np.abs(values - stroke).max(axis=1) <= MATERIAL_TOLERANCE):
                out.append(o)
        return out

    # -- timing --------------------------------------------------------------------------------------

    @contextmanager
    def timed(self, name: str):
        """Add the wall time of the body (device synchronised at both ends) to ``self.clock()[name]``."""
        dr.sync_thread()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dr.sync_thread()
            self._clock[name] = self._clock.get(name, 0.0) + time.perf_counter() - t0

    def clock(self, reset: bool = False) -> dict:
        """Seconds spent per step since the last reset: ``renderer`` (the approx re-render: re-shading,
        bounce iteration, pre-convolution, splatting, direct light), ``resolve`` (samples to image),
        ``factors``, ``solve``, ``interpolate``, ``map_write``, ``metrics`` (the editor's own steps)."""
        out = dict(self._clock)
        if reset:
            self._clock.clear()
        return out

    # -- rendering -----------------------------------------------------------------------------------

    def render(self) -> np.ndarray:
        """The current image (HxWx3 linear radiance): ``full`` with PRC, else ``direct``."""
        with self.timed("renderer"):
            rad = self.radiance()
            dr.eval(rad)
        with self.timed("resolve"):
            return self.gbuffer.resolve(rad)

    def quick_render(self, pyramid=None) -> np.ndarray:
        """Preview without re-shading the lumitexels: new direct light plus the lumitexels of ``pyramid`` (the
        indirect pyramid of an earlier state; None: direct light only) splatted with the new BRDF (exact on
        the edited surface's own pixels up to its self-interreflection; the reflections of it elsewhere
        update in :meth:`render`); translucent objects show their light of the last full render."""
        gb = self.gbuffer
        with self.timed("renderer"):
            rad = self.base.direct_radiance()
            if self.has_indirect and pyramid is not None:
                kd, ks, alpha = self.scene_data.materials.resolve(gb.points)
                rad = rad + shade_pairs(self.renderer.splat_pairs().pairs, pyramid, kd, ks, alpha,
                                        dr.abs(dr.dot(gb.points.n, gb.wo)), valid=gb.points.valid)
            if self.translucent_ids:
                rad = rad + (self._translucent_last if self._translucent_last is not None
                             else self.translucent_radiance())
            dr.eval(rad)
        with self.timed("resolve"):
            return gb.resolve(rad)

    # -- maps ----------------------------------------------------------------------------------------

    def build_map(self, obj: int, samples: EditSamples, base: ObjectMap, option: str, alpha: float, *,
                  similarity: Similarity | None = None, cache: dict | None = None):
        """``base`` plus the similarity interpolation of the samples' changes (at most ``max_edit_samples`` of
        them), made admissible (:meth:`edit.maps.SurfaceMaps.propagate`; ``similarity``: instead of the
        session's; ``cache``: the neighbour search of an edit's earlier rounds)."""
        es = self.edit_settings
        with self.timed("interpolate"):
            return self.surfaces.propagate(obj, samples.at_most(es.max_edit_samples, es.seed), base, option, alpha,
                                           similarity or es.similarity, cache)

    def set_map(self, obj: int, m: ObjectMap) -> None:
        """Give object ``obj`` the map ``m``: its points' kd/ks take the map's values; the next render re-shades."""
        with self.timed("map_write"):
            self.surfaces.write(obj, m)

    def reset(self) -> None:
        """Undo every edit of the session (maps and media)."""
        self.surfaces.reset()
        self.restore_media({})

    def restore_media(self, media: dict[int, TranslucentMedium]) -> None:
        """Put the media back to ``media`` (a snapshot of :attr:`media`): an object of it whose medium now
        differs gets it back exactly, an edited object missing from it the scene's medium (a sigma_t that
        differs rebuilds the samples, deterministically from the seed)."""
        for o in self.translucent_ids:
            want = media.get(o, self._media0[o])
            now = self.medium(o)
            if _same_medium(now, want):
                continue
            st = None if np.array_equal(now.sigma_t, want.sigma_t) else want.sigma_t
            self.set_medium(o, albedo=want.albedo, sigma_t=st)

    def restore(self, maps: dict[int, ObjectMap], media: dict[int, TranslucentMedium] | None = None) -> None:
        """Put the maps back to ``maps`` (a snapshot of :attr:`maps`, e.g. before a stroke; the stroke log's
        undo, :mod:`edit.editor`): an object of ``maps`` whose map now differs gets it back
        (:meth:`set_map`), an edited object missing from ``maps`` its unedited BRDF
        (:meth:`edit.maps.SurfaceMaps.restore`); with ``media`` (a snapshot of :attr:`media`), the media too
        (:meth:`restore_media`); the next render re-shades."""
        if media is not None:
            self.restore_media(media)
        with self.timed("map_write"):
            for obj in [o for o in self.surfaces.maps if o not in maps]:
                self.surfaces.restore(obj)
            for obj, m in maps.items():
                now = self.surfaces.maps.get(obj)
                if (now is None or now.kind != m.kind or now.alpha != m.alpha
                        or not (np.array_equal(now.kd, m.kd) and np.array_equal(now.ks, m.ks))):
                    self.surfaces.write(obj, m)

    # -- the edit ------------------------------------------------------------------------------------

    def apply_paint(self, paint: Paint, *, mode: str | None = None, reach: str | None = None,
                    feather: float | None = None, refine: int | None = None, source=None,
                    alphas=DEFAULT_ALPHAS, full_preview: bool = True) -> EditResult:
        """Plan the BRDF changes the paint asks for, apply them and render the preview.

        Parameters
        ----------
        paint : Paint
            At the render resolution.
        mode : str, optional
            ``direct`` (edit the painted surfaces), ``indirect`` (edit the surfaces that light them,
            :mod:`edit.indirect`; needs PRC) or ``auto`` (direct where it reaches the paint, median
            predicted ΔE2000 at most ``auto_delta_e``, indirect otherwise); default the settings'.
        reach : str, optional
            How far the stroke reaches, one of :data:`edit.settings.REACHES` (:mod:`edit.propagate`); default
            the settings'. ``material``: a direct plan also edits every other object whose original BRDF
            matches the painted one (:meth:`material_objects`; an object painted by the same paint keeps its
            own plan); each edit's ``info["reached"]`` lists the objects it changed.
        feather : float, optional
            ``local`` reach: fall-off width in pixels of the render at the stroke, >= 0; default the settings'
            (:meth:`stroke_similarity` turns it into world units).
        refine : int, optional
            Newton refinements on the rendered residual (0 = one solve, the interactive path); default
            the settings'.
        source : str or int, optional
            Indirect mode: the object to edit (default: the one that lights the painted region most).
        alphas : sequence of float
            Candidate exponents of the specular option.
        full_preview : bool
            Re-shade the lumitexels for the preview (default True); False: :meth:`quick_render`.

        Returns
        -------
        EditResult
            ``timings``: ``before_render_s`` (the render before the edit; free when the session is warm),
            ``edit_s`` (paint -> solved edit -> updated preview), split into ``renderer_s`` (the approx
            re-renders) and ``editor_s`` (everything else), with ``steps_s`` per step (:meth:`clock`).

        Raises
        ------
        UserError
            Paint of the wrong size, only on the background, on no editable object; an unknown mode, reach or
            source; a negative feather; indirect mode without radiance caches or without a surface lighting
            the paint; paint on a translucent object thinner than the diffusion profile allows where painted
            (:class:`edit.translucent.TranslucentPlan`; nothing is changed then).

        Warns
        -----
        UserWarning
            Painted pixels on the background (ignored), and a paint that is not reachable with an admissible
            BRDF or medium (the closest admissible one is kept; the message gives
            the residual ΔE2000 of the after-render in the paint); a ``material`` stroke on a BRDF no other
            surface shares (it reached one object).
        """
        es = self.edit_settings
        mode = es.mode if mode is None else mode
        refine = es.refine if refine is None else refine
        reach = es.reach if reach is None else reach
        feather = es.feather if feather is None else feather
        if mode not in MODES:
            raise UserError(f"--mode {mode}", "unknown edit mode", f"use one of {', '.join(MODES)}")
        need_reach(reach)
        need_feather(feather)
        h, w = self.gbuffer.height, self.gbuffer.width
        if paint.shape != (h, w):
            raise UserError(paint.source, f"the paint is {paint.shape[1]}x{paint.shape[0]}, the render is {w}x{h}",
                            f"paint at {w}x{h}")
        if not self.scene_data.lights:
            raise UserError(paint.source, "the scene has no light, so no material can show the painted colour "
                            "(every render of it is black)", "add a <emitter type=\"point\"> or \"spot\" to the "
                            "scene, then paint on its render")
        if mode == "indirect" and not self.has_indirect:
            raise UserError("--mode indirect", "the indirect edit needs the PRC indirect light (caches > 0)",
                            f"run with --caches N (e.g. {PRCSettings.caches}) or use --mode direct")
        t0 = time.perf_counter()
        before = self.render()
        timings = {"before_render_s": time.perf_counter() - t0}
        self.clock(reset=True)
        t_edit = time.perf_counter()
        ids = self.object_id_image()
        per_object = painted_objects(paint, ids)
        notes = []
        background = int((paint.mask & (ids == INVALID_OBJECT)).sum())
        if background:
            notes.append(f"{paint.source}: {background} painted pixel(s) lie on the background and were ignored")
        plans, media_plans, claimed = [], [], set(per_object)
        for obj, mask in per_object.items():              # objects, each planned for itself
            if not self.scene_data.materials.reflects[obj]:
                # A translucent object: its medium (edit.translucent); refused here before anything changes.
                media_plans.append(TranslucentPlan.prepare(self, obj, mask))
                if mode == "indirect":
                    notes.append(f"object '{self.names[obj]}' is translucent: the stroke edits its medium "
                                 "(mode indirect applies to phong surfaces)")
                continue
            sim = self.stroke_similarity(mask, reach, feather)
            plan = None
            if mode in ("direct", "auto"):
                plan = DirectPlan.solve(self, obj, mask, paint, alphas, similarity=sim)
                if mode == "auto" and plan.predicted_delta_e_median > es.auto_delta_e and self.has_indirect:
                    plan = None
            if plan is None:
                plan = IndirectPlan.build(self, obj, mask, paint, source=source, similarity=sim)
            elif sim.reach == "material":
                # Objects painted by this paint keep their own plan; one reached by several plans, the first's.
                shares = self.material_objects(obj, mask)
                plan.reached = [o for o in shares if o not in claimed]
                claimed.update(plan.reached)
                if not shares:
                    notes.append(f"reach material: no other surface shares the BRDF of '{self.names[obj]}'; "
                                 "the stroke reached one object")
            plans.append(plan)
        if not plans and not media_plans:
            raise UserError(paint.source, "no painted pixel lies on an object that can be edited",
                            "paint over an object with a phong BSDF or a translucent object")
        edits, previous, groups = [], None, []
        after = before
        for rnd in range(refine + 1 if plans else 0):
            quick = not full_preview and rnd == refine
            # The quick preview splats the pyramid of the state before this round's change (rendered: cached).
            pyramid = self.indirect_handles()[0] if quick and self.has_indirect else None
            # An indirect plan edits every source that lights its paint: one ObjectEdit each, main source first.
            groups = [plan.apply_all(self, paint, previous) if isinstance(plan, IndirectPlan)
                      else [plan.apply(self, paint, previous)] for plan in plans]
            after = self.quick_render(pyramid) if quick else self.render()
            previous = after
        edits = [e for group in groups for e in group]
        if media_plans:                                    # on the render the BRDF plans left
            for mp in media_plans:
                e = mp.solve(self, paint, before)
                edits.append(e)
                groups.append([e])
                plans.append(mp)
            after = self.render()
        with self.timed("metrics"):
            de = np.full((h, w), np.nan)
            de[paint.mask] = delta_e2000(display(after[paint.mask], exposure=es.exposure),
                                         paint.shown(before)[paint.mask])
            painted = {self.names[obj]: float(np.median(de[mask])) for obj, mask in per_object.items()}
            for group, plan in zip(groups, plans):
                for e in group:
                    if isinstance(plan, DirectPlan):
                        unreachable = np.zeros(h * w, dtype=bool)
                        unreachable[plan.unreachable_pixels()] = True
                        e.info["residual_delta_e_median_unreachable"] = (
                            float(np.median(de.reshape(-1)[unreachable])) if unreachable.any() else 0.0)
                    e.info["residual_delta_e_median"] = float(np.median(de[plan.mask]))
        timings["edit_s"] = time.perf_counter() - t_edit
        timings["total_s"] = time.perf_counter() - t0
        steps = self.clock()
        timings["steps_s"] = steps
        timings["renderer_s"] = steps.get("renderer", 0.0)
        timings["editor_s"] = timings["edit_s"] - timings["renderer_s"]
        whole = _unreachable_paint_note(paint, plans, after, de, es.exposure)
        if whole is not None:
            notes.append(whole)                            # one note for the paint, not one per object
        for e in edits:
            if e.mode == "translucent":
                m = e.info["medium"]
                if e.info["unreachable_channels"]:
                    notes.append(f"object '{e.name}': the paint is brighter than its medium can show in channel(s) "
                                 f"{', '.join(e.info['unreachable_channels'])} (albedo {translucent.ALBEDO_MAX:g} "
                                 f"there); the closest admissible medium was kept (albedo "
                                 f"{_rgb(m['after']['albedo'])}; residual of the after-render: median ΔE2000 "
                                 f"{e.info['residual_delta_e_median']:.2f} in the paint); paint a darker colour to "
                                 "reach it exactly")
                if e.info["sigma_t_rule"].get("limited_by_thickness"):
                    notes.append(f"object '{e.name}': the paint asks for a longer mean free path than the object's "
                                 f"thickness allows the diffusion profile ({translucent.MIN_THICKNESS_MFP:g} mean "
                                 "free paths at least); the longest admissible one was kept")
                continue
            if e.clamped_fraction > 0.01 and whole is None:
                where = "painted pixels" if e.mode == "direct" else "edit samples (hit records it was solved on)"
                extra = (f", {e.info['residual_delta_e_median_unreachable']:.2f} on the unreachable pixels"
                         if e.mode == "direct" else "")
                notes.append(f"object '{e.name}': the paint is not reachable with kd + ks <= 1 on "
                             f"{100 * e.clamped_fraction:.1f}% of its {where}; the closest admissible BRDF was kept "
                             f"(residual of the after-render: median ΔE2000 {e.info['residual_delta_e_median']:.2f} "
                             f"in the paint{extra}); paint a darker or less saturated colour to reach it exactly")
        for n in notes:
            warnings.warn(n, stacklevel=2)
        return EditResult(edits=edits, warnings=notes, before=before, after=after, timings=timings,
                          painted_delta_e=painted)


def _unreachable_paint_note(paint: Paint, plans, after: np.ndarray, de: np.ndarray, exposure: float) -> str | None:
    """The warning of a paint that is unreachable on every pixel it paints, or None.

    Only direct edits decide per pixel whether the paint is reachable (:meth:`DirectPlan.unreachable_pixels`:
    no BRDF with kd + ks <= 1 at an admissible exponent shows the painted colour there, and the closest one is
    visibly off, ΔE2000 > 1); a stroke with an indirect or translucent edit is judged by those edits' own
    notes. The note names the paint, the colour it asks for and the nearest colour reachable -- what the
    after-render shows there (medians over the painted pixels, display sRGB) -- and the residual ``de`` (the
    after-render's ΔE2000 to the paint, HxW)."""
    if not plans or not all(isinstance(p, DirectPlan) for p in plans):
        return None
    painted = np.concatenate([p.factors.pixels for p in plans])
    unreachable = np.concatenate([p.unreachable_pixels() for p in plans])
    if painted.size == 0 or np.setdiff1d(painted, unreachable).size:
        return None
    asked = np.median(paint.srgb.reshape(-1, 3)[painted], axis=0)
    nearest = np.median(display(after.reshape(-1, 3)[painted], exposure=exposure), axis=0)
    residual = float(np.median(de.reshape(-1)[painted]))
    return (f"{paint.source}: the paint is not reachable on any painted pixel: it asks for {_hex(asked)} (median), "
            f"brighter or more saturated than any BRDF with kd + ks <= 1 shows under this scene's light; the "
            f"nearest reachable colour, kept, is {_hex(nearest)} (median; residual of the after-render: median "
            f"ΔE2000 {residual:.2f} in the paint); paint that colour or a darker, less saturated one (or brighten "
            "the light) to reach it")


def _hex(srgb) -> str:
    return "#" + "".join(f"{int(round(255 * min(max(float(c), 0.0), 1.0))):02x}" for c in srgb)


def _same_medium(a: TranslucentMedium, b: TranslucentMedium) -> bool:
    return np.array_equal(a.albedo, b.albedo) and np.array_equal(a.sigma_t, b.sigma_t)


def _rgb(v) -> str:
    return "(" + ", ".join(f"{float(c):.4g}" for c in v) + ")"
