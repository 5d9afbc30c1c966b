"""The scene's pinhole camera: one projection for everything the fast path projects onto the screen.

Mitsuba's ``perspective`` sensor maps a world point to film sample space ``[0, 1]^2`` (x right, y down) by
``camera_to_sample @ world_to_camera`` followed by the homogeneous divide, ``camera_to_sample`` being
``mi.perspective_projection`` of the film and the field of view (``fov_axis`` x). :class:`Camera` holds
those two matrices, taken from the loaded sensor, and is the one home of that projection: the screen boxes
of the radiance caches' splats (:mod:`approx.splat`) and the footprints of the translucent splats
(:mod:`approx.translucent_screen`) both use it.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = ["Camera"]


@dataclass(frozen=True)
class Camera:
    """The scene sensor's projection onto film pixels.

    Attributes
    ----------
    world_to_camera : numpy.ndarray (4, 4)
        Inverse of the sensor's ``to_world`` (float64).
    camera_to_sample : numpy.ndarray (4, 4)
        ``mi.perspective_projection`` of the sensor (camera space to film sample space, before the divide).
    near : float
        Near clip distance.
    width, height : int
        Film size in pixels.
    """
    world_to_camera: np.ndarray
    camera_to_sample: np.ndarray
    near: float
    width: int
    height: int

    @classmethod
    def of(cls, scene_data) -> "Camera":
        """The camera of a :class:`approx.scene_data.SceneData`'s perspective sensor."""
        sensor = scene_data.sensor
        params = mi.traverse(sensor)
        film = sensor.film()
        scalar = lambda key: float(np.asarray(params[key]).reshape(-1)[0])  # noqa: E731
        near = scalar("near_clip")
        proj = mi.perspective_projection(film.size(), film.crop_size(), film.crop_offset(), scalar("x_fov"), near,
                                         scalar("far_clip"))
        to_world = np.asarray(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
        return cls(np.linalg.inv(to_world), np.asarray(proj.matrix, dtype=np.float64).reshape(4, 4), near,
                   scene_data.width, scene_data.height)

    @property
    def focal_px(self) -> float:
        """Pixels per unit of ``x / z`` in camera space (film width times the sample-space scale)."""
        return abs(self.camera_to_sample[0, 0]) * self.width

    def depth_np(self, p: np.ndarray) -> np.ndarray:
        """Camera-space depth of points ``p`` (NumPy, (N, 3))."""
        m = self.world_to_camera
        return p @ m[2, :3] + m[2, 3]

    def project(self, p):
        """Film pixel coordinates ``(u, v)`` (continuous; pixel ``x`` spans ``[x, x + 1)``) and camera depth
        ``z`` of Dr.Jit points ``p``; ``u, v`` are meaningful where ``z > 0``."""
        to_sample = self.camera_to_sample @ self.world_to_camera

        def row(m, k):
            return float(m[k, 0]) * p.x + float(m[k, 1]) * p.y + float(m[k, 2]) * p.z + float(m[k, 3])
        inv_w = 1.0 / dr.maximum(row(to_sample, 3), 1e-6)
        return (row(to_sample, 0) * inv_w * self.width, row(to_sample, 1) * inv_w * self.height,
                row(self.world_to_camera, 2))
