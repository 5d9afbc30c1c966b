"""Stage ``gbuffer``: the primary hits of the scene's own camera, a few per pixel.

Every pixel is sampled at the centres of an ``N x N`` grid of strata (:class:`~approx.settings.GBufferSettings`),
through ``sensor.sample_ray`` with film coordinates in ``[0, 1]^2`` -- the rays Mitsuba's own integrators
trace for those film positions. The samples of one pixel are contiguous (lane ``pixel * spp + s``, pixels
in Mitsuba's order: top row first, left to right), so a pixel value is a block mean
(:meth:`GBuffer.resolve`): the ``box`` reconstruction filter of a matedit film, whose samples each fall into
exactly the pixel they were drawn in. Later stages shade every sample and resolve the radiance, so edges
are antialiased as in the box-filtered reference (DESIGN.md section 4, row ``gbuffer``).

Ground truth: Mitsuba's ``aov`` integrator on the same sensor (``position``, ``sh_normal``, ``albedo``,
``shape_index``), see :func:`matedit.app.compare.compare_stage`.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .settings import GBufferSettings
from .surface import SurfacePoints

__all__ = ["GBuffer", "film_positions", "render_gbuffer", "GBUFFER_CHANNELS"]

#: Images :meth:`GBuffer.images` returns, with their channel counts.
GBUFFER_CHANNELS = {"position": 3, "normal": 3, "kd": 3, "ks": 3, "alpha": 1, "coverage": 1,
                    "shape_index": 1, "object_id": 1}


def film_positions(width: int, height: int, subpixel: int) -> "mi.Point2f":
    """Film coordinates in ``[0, 1]^2`` of the stratum centres of every pixel.

    Lane ``(y * width + x) * subpixel^2 + j * subpixel + i`` is at
    ``((x + (i + 1/2) / N) / width, (y + (j + 1/2) / N) / height)``: pixel-major, top row first.
    """
    spp = subpixel * subpixel
    idx = dr.arange(mi.UInt32, width * height * spp)
    pixel, s = idx // spp, idx % spp
    x, y = pixel % width, pixel // width
    i, j = s % subpixel, s // subpixel
    inv_n = 1.0 / subpixel
    fx = (mi.Float(x) + (mi.Float(i) + 0.5) * inv_n) * (1.0 / width)
    fy = (mi.Float(y) + (mi.Float(j) + 0.5) * inv_n) * (1.0 / height)
    return mi.Point2f(fx, fy)


@dataclass
class GBuffer:
    """The camera's subpixel samples.

    Attributes
    ----------
    points : SurfacePoints
        One lane per sample, ``width * height * spp`` lanes; lane ``pixel * spp + s``.
    wo : mi.Vector3f
        Unit direction from each point towards the camera (``-ray.d``); zero where invalid.
    width, height : int
        Image size in pixels.
    spp : int
        Samples per pixel (``subpixel^2``).
    """
    points: SurfacePoints
    wo: mi.Vector3f
    width: int
    height: int
    spp: int

    @property
    def size(self) -> int:
        return self.width * self.height * self.spp

    def resolve(self, value) -> np.ndarray:
        """Box-filter per-sample values into an image: the mean over each pixel's samples.

        Parameters
        ----------
        value : Dr.Jit array of floats (Float, Color3f, Vector3f, ...)
            One value per sample (invalid samples should hold 0: a pixel half covered by the background
            is then half as bright, as in Mitsuba's film).

        Returns
        -------
        numpy.ndarray
            ``height x width`` (one channel) or ``height x width x C``, float32.
        """
        n, spp = self.size, self.spp
        pixels = self.width * self.height
        if isinstance(value, mi.Bool):
            value = dr.select(value, 1.0, 0.0)
        comps = [value] if dr.depth_v(value) == 1 else [value[i] for i in range(len(value))]
        # Components that are still literals (width 1) must be widened before they are gathered from.
        comps = [mi.Float(c) + dr.zeros(mi.Float, n) for c in comps]
        channels = len(comps)
        if spp > 16:
            # Many samples: a block reduction (one kernel per component), then interleave on the host.
            a = np.stack([np.asarray(dr.block_sum(c, spp) * (1.0 / spp), dtype=np.float32) for c in comps], -1)
        else:
            # One kernel whose lanes are the output values in HxWxC order: each sums its pixel's samples
            # of its channel (contiguous lanes), so no transpose is needed on the host.
            lane = dr.arange(mi.UInt32, pixels * channels)
            pixel, channel = lane // channels, lane % channels
            acc = mi.Float(0.0)
            for k in range(spp):
                index = pixel * spp + k
                for c, comp in enumerate(comps):
                    acc += dr.gather(mi.Float, comp, index, channel == c) if channels > 1 else \
                        dr.gather(mi.Float, comp, index)
            a = np.asarray(acc * (1.0 / spp), dtype=np.float32)
        if channels == 1:
            return a.reshape(self.height, self.width)
        return a.reshape(self.height, self.width, channels)

    def object_id_image(self) -> np.ndarray:
        """Per pixel, the object most of its samples hit (the first such sample's on a tie).

        Returns
        -------
        numpy.ndarray
            HxW uint32 object ids; :data:`~approx.scene_data.INVALID_OBJECT` where most samples hit nothing.
        """
        ids = np.asarray(self.points.object_id, dtype=np.uint32).reshape(self.height, self.width, self.spp)
        # Votes of sample s: how many samples of its pixel hit the same object (spp is small: O(spp^2)).
        votes = (ids[..., :, None] == ids[..., None, :]).sum(axis=-1)
        best = np.argmax(votes, axis=-1)
        return np.take_along_axis(ids, best[..., None], axis=-1)[..., 0]

    def images(self, scene_data) -> dict[str, np.ndarray]:
        """The G-buffer as box-filtered images, comparable with Mitsuba's ``aov`` integrator.

        Returns
        -------
        dict of str to numpy.ndarray
            ``position``, ``normal`` (shading), ``kd``, ``ks`` (HxWx3), ``alpha``, ``coverage`` (fraction of
            samples that hit a surface) and ``shape_index`` (HxW; the mean of the hits' Dr.Jit registry ids,
            Mitsuba's ``shape_index`` AOV, 0 for misses). Means over the pixel's samples, misses counting 0,
            as Mitsuba's box-filtered film does with AOVs. The BRDF parameters are those shading uses, material
            edits included (:meth:`approx.materials.MaterialTable.resolve`). And ``object_id`` (HxW uint32),
            the majority object of the pixel (:meth:`object_id_image`).
        """
        pts = self.points
        kd, ks, alpha = scene_data.materials.resolve(pts)
        registry = mi.UInt32(scene_data.registry_ids)
        shape_index = dr.select(pts.valid, mi.Float(dr.gather(mi.UInt32, registry, pts.object_id, pts.valid)), 0.0)
        return {
            "position": self.resolve(mi.Vector3f(pts.p)),
            "normal": self.resolve(pts.n),
            "kd": self.resolve(kd),
            "ks": self.resolve(ks),
            "alpha": self.resolve(dr.select(pts.valid, alpha, 0.0)),
            "coverage": self.resolve(pts.valid),
            "shape_index": self.resolve(shape_index),
            "object_id": self.object_id_image(),
        }


def render_gbuffer(scene_data, settings: GBufferSettings | None = None) -> GBuffer:
    """Trace the camera's subpixel samples and record their surface points.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    settings : GBufferSettings, optional

    Returns
    -------
    GBuffer
        Evaluated (its arrays are computed when this returns).
    """
    settings = (settings or GBufferSettings()).validate()
    sensor = scene_data.sensor
    pos = film_positions(scene_data.width, scene_data.height, settings.subpixel)
    n = dr.width(pos)
    # A pinhole camera uses neither the wavelength nor the aperture sample.
    ray, _ = sensor.sample_ray(time=sensor.shutter_open(), sample1=0.5, sample2=pos, sample3=dr.zeros(mi.Point2f, n))
    si = scene_data.scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True)
    points = SurfacePoints.from_interaction(si, scene_data)
    wo = dr.select(points.valid, -ray.d, mi.Vector3f(0.0))
    gbuffer = GBuffer(points=points, wo=wo, width=scene_data.width, height=scene_data.height,
                      spp=settings.samples_per_pixel)
    dr.eval(gbuffer.points, gbuffer.wo)
    return gbuffer
