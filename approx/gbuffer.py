"""Stage ``gbuffer``: the primary hits of the scene's own camera, a few per pixel.

Every pixel is sampled at the centres of an ``N x N`` grid of strata (:class:`~approx.settings.GBufferSettings`),
through ``sensor.sample_ray`` with film coordinates in ``[0, 1]^2`` -- the rays Mitsuba's own integrators
trace for those film positions. The samples of one pixel are contiguous (lane ``pixel * spp + s``, pixels
in Mitsuba's order: top row first, left to right), so a pixel value is a block mean
(:meth:`GBuffer.resolve`): the ``box`` reconstruction filter of a matedit film, whose samples each fall into
exactly the pixel they were drawn in. Later stages shade every sample and resolve the radiance, so edges
are antialiased as in the box-filtered reference (DESIGN.md section 4, row ``gbuffer``).

Ground truth: Mitsuba's ``aov`` integrator on the same sensor (``position``, ``sh_normal``, ``albedo``,
``shape_index``), see :func:`matedit.compare.compare_stage`.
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
                    "shape_index": 1}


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
        n = self.size
        if isinstance(value, mi.Bool):
            value = dr.select(value, 1.0, 0.0)
        # Components that are still literals (width 1) must be widened: block_sum would return them as is.
        value = value + dr.zeros(type(value), n)
        summed = dr.block_sum(value, self.spp) * (1.0 / self.spp)
        a = np.asarray(summed, dtype=np.float32)
        if a.ndim == 1:
            return a.reshape(self.height, self.width)
        return np.ascontiguousarray(a.T).reshape(self.height, self.width, a.shape[0])

    def images(self, scene_data) -> dict[str, np.ndarray]:
        """The G-buffer as box-filtered images, comparable with Mitsuba's ``aov`` integrator.

        Returns
        -------
        dict of str to numpy.ndarray
            ``position``, ``normal`` (shading), ``kd``, ``ks`` (HxWx3), ``alpha``, ``coverage`` (fraction of
            samples that hit a surface) and ``shape_index`` (HxW; the mean of the hits' Dr.Jit registry ids,
            Mitsuba's ``shape_index`` AOV, 0 for misses). Means over the pixel's samples, misses counting 0,
            as Mitsuba's box-filtered film does with AOVs.
        """
        pts = self.points
        registry = mi.UInt32(scene_data.registry_ids)
        shape_index = dr.select(pts.valid, mi.Float(dr.gather(mi.UInt32, registry, pts.object_id, pts.valid)), 0.0)
        return {
            "position": self.resolve(mi.Vector3f(pts.p)),
            "normal": self.resolve(pts.n),
            "kd": self.resolve(pts.kd),
            "ks": self.resolve(pts.ks),
            "alpha": self.resolve(dr.select(pts.valid, pts.alpha, 0.0)),
            "coverage": self.resolve(pts.valid),
            "shape_index": self.resolve(shape_index),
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
