"""Surface points: the hit record every stage of the fast path shades.

:class:`SurfacePoints` is a dataclass of Dr.Jit arrays -- one lane per point -- built from a
``mi.SurfaceInteraction3f`` by :meth:`SurfacePoints.from_interaction`. The G-buffer holds one per subpixel
sample of the camera; the radiance caches' hit records (:class:`approx.lumitexel.HitRecords`) hold one per
lumitexel texel. Both are then lit by the same code (:mod:`approx.direct`).

The record is sanitised once, here, so that no stage downstream meets NaN: a lane whose hit is missing or
non-finite (e.g. a degenerate triangle) is invalid (``valid = False``, every field zero, object id
:data:`~approx.scene_data.INVALID_OBJECT`); a non-finite shading normal falls back to the geometric one.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .scene_data import INVALID_OBJECT

__all__ = ["SurfacePoints"]


def _finite3(v):
    return dr.isfinite(v.x) & dr.isfinite(v.y) & dr.isfinite(v.z)


@dataclass
class SurfacePoints:
    """Points on surfaces, with what shading needs there.

    Attributes
    ----------
    p : mi.Point3f
        Position (world space).
    n : mi.Vector3f
        Unit shading normal (the shape's, as Mitsuba's ``si.sh_frame.n``; not flipped towards a viewer:
        the BRDF is two-sided).
    ng : mi.Vector3f
        Unit geometric normal (``si.n``): what shadow rays offset along and shadow-map biases tilt by.
    uv : mi.Point2f
        Surface UV coordinates.
    object_id : mi.UInt32
        Index of the shape in ``scene.shapes()``; ``INVALID_OBJECT`` where ``valid`` is False.
    valid : mi.Bool
        Whether the lane holds a surface point.
    kd, ks : mi.Color3f
        The scene's diffuse and specular albedo at the point (textures evaluated); see
        :meth:`approx.materials.MaterialTable.resolve` for the values shading uses after an edit.
    alpha : mi.Float
        The scene's Phong exponent at the point (1 where invalid, so powers stay finite).
    """

    p: mi.Point3f
    n: mi.Vector3f
    ng: mi.Vector3f
    uv: mi.Point2f
    object_id: mi.UInt32
    valid: mi.Bool
    kd: mi.Color3f
    ks: mi.Color3f
    alpha: mi.Float

    @property
    def width(self) -> int:
        return dr.width(self.valid)

    @classmethod
    def from_interaction(cls, si, scene_data, active=True) -> "SurfacePoints":
        """Surface points of the hits in ``si``, with their BRDF parameters.

        Parameters
        ----------
        si : mi.SurfaceInteraction3f
            Hits from ``scene.ray_intersect`` (full interaction: shading frame, UVs, shape).
        scene_data : approx.scene_data.SceneData
            For the object ids and the material table.
        active : mi.Bool, optional
            Lanes to keep; the others are invalid.

        Returns
        -------
        SurfacePoints

        Notes
        -----
        Constant parameters are gathered from the material table by object id (data, not literals, so a
        kernel serves every scene with the same textures); textured ones are evaluated with the object's own
        texture, in a Python loop over the *objects* that have textures (never over points).
        """
        valid = mi.Bool(active) & si.is_valid() & _finite3(si.p) & _finite3(si.n) & (dr.squared_norm(si.n) > 0.5)
        n_sh = si.sh_frame.n
        n = dr.select(_finite3(n_sh) & (dr.squared_norm(n_sh) > 0.5), n_sh, si.n)
        object_id = scene_data.object_ids(si.shape, valid)
        valid &= object_id != INVALID_OBJECT

        table = scene_data.materials
        kd = dr.gather(mi.Color3f, table.base_kd, object_id, valid)
        ks = dr.gather(mi.Color3f, table.base_ks, object_id, valid)
        alpha = dr.gather(mi.Float, table.base_alpha, object_id, valid)
        for i, shape in enumerate(scene_data.shapes):
            if not table.textured[i].any():
                continue
            bsdf = shape.bsdf()
            mine = valid & (object_id == i)
            if table.textured[i, 0]:
                kd = dr.select(mine, bsdf.kd.eval(si, mine), kd)
            if table.textured[i, 1]:
                ks = dr.select(mine, bsdf.ks.eval(si, mine), ks)
            if table.textured[i, 2]:
                alpha = dr.select(mine, bsdf.alpha.eval_1(si, mine), alpha)

        zero3 = mi.Vector3f(0.0)
        return cls(p=dr.select(valid, si.p, mi.Point3f(0.0)),
                   n=dr.select(valid, n, zero3),
                   ng=dr.select(valid, si.n, zero3),
                   uv=dr.select(valid, si.uv, mi.Point2f(0.0)),
                   object_id=dr.select(valid, object_id, INVALID_OBJECT),
                   valid=valid,
                   kd=dr.select(valid, kd, mi.Color3f(0.0)),
                   ks=dr.select(valid, ks, mi.Color3f(0.0)),
                   alpha=dr.select(valid, alpha, 1.0))
