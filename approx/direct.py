"""Stage ``direct``: Phong reflection of every point and spot light, shadowed by the shadow maps.

Outgoing radiance towards ``wo`` from delta lights is a sum over the lights ``l`` (no integral)::

    L(x, wo) = sum_l  f(x, wi_l, wo) |n . wi_l| E_l(x) V_l(x),     E_l = I_l(-wi_l) / d_l^2,

with ``f`` the modified Phong BRDF of DESIGN.md section 3 (Lafortune & Willems 1994) -- evaluated by
:func:`reference.phong.phong_brdf`, the code of the Mitsuba plugin itself -- ``E_l`` what Mitsuba's
``sample_direction`` returns (:func:`reference.lights.incident_light`) and ``V_l`` the shadow-map
visibility (:meth:`approx.shadowmap.ShadowMap.visibility`; Williams 1978, Reeves et al. 1987). Cosines are taken with the shading normal, and the BRDF
is two-sided: zero unless light and viewer are on the same side (``phong_brdf``'s test), exactly as the
plugin evaluates it in its local frame.

Objects without a ``phong`` BSDF (the ``null`` boundary of a translucent object) reflect nothing here and
block light like opaque surfaces; the ``translucent`` stage (:mod:`approx.translucent`, dipole splatting
of the light that enters them) gives them their radiance, and ``full`` adds it.

The computation is split where the editor needs it: :func:`light_samples` does everything that does not
depend on the BRDF (directions, irradiance, visibility) and is cached; :func:`shade_direct` is BRDF
evaluation alone, so that a material edit re-shades by one kernel that reads the cached
:class:`LightSamples` and the material table.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from reference.lights import incident_light
from reference.phong import phong_brdf, reflect

__all__ = ["LightSamples", "light_samples", "shade_direct", "weighted_visibility"]


@dataclass
class LightSamples:
    """What every light delivers to every point, BRDF aside.

    Attributes
    ----------
    wi : list of mi.Vector3f
        Per light: unit direction from the point to the light.
    irradiance : list of mi.Color3f
        Per light: unshadowed irradiance ``E |n . wi|`` (W/m^2), zero where the light cannot reach the
        viewer's side of the surface (light and ``wo`` on opposite sides, outside a spot's cone, invalid
        points, non-finite values near a light).
    visibility : list of mi.Float
        Per light: fraction of the light that reaches the point, in [0, 1].
    """

    wi: list
    irradiance: list
    visibility: list


def light_samples(points, wo, lights, visibility) -> LightSamples:
    """Directions, irradiance and visibility of every light at ``points`` (not evaluated).

    Parameters
    ----------
    points : approx.surface.SurfacePoints
    wo : mi.Vector3f
        Unit directions towards the viewer (decides which side of a surface is lit).
    lights : list of reference.lights.PointLight or SpotLight
    visibility : callable
        ``visibility(light_index, p, ng, active) -> mi.Float``, e.g. ``ShadowAtlas.visibility`` or, for the
        ground truth, a closure over :func:`reference.visibility.exact_visibility`.

    Returns
    -------
    LightSamples
        Lazy Dr.Jit arrays: the caller evaluates them (together with whatever else it needs).
    """
    n, valid = points.n, points.valid
    cos_o = dr.dot(n, wo)
    wis, irradiances, visibilities = [], [], []
    for index, light in enumerate(lights):
        wi, dist, e_perp = incident_light(light, points.p)
        cos_i = dr.dot(n, wi)
        # Same side as the viewer (two-sided BRDF, no transmission); a light exactly at the point has no
        # direction and no finite irradiance.
        reaches = valid & (cos_i * cos_o > 0.0) & (dist > 0.0)
        e = e_perp * dr.abs(cos_i)
        reaches &= dr.isfinite(e.x) & dr.isfinite(e.y) & dr.isfinite(e.z) & (dr.max(e) > 0.0)
        v = visibility(index, points.p, points.ng, reaches)
        wis.append(dr.select(reaches, wi, mi.Vector3f(0.0, 0.0, 1.0)))
        irradiances.append(dr.select(reaches, e, mi.Color3f(0.0)))
        visibilities.append(dr.select(reaches, v, 0.0))
    return LightSamples(wi=wis, irradiance=irradiances, visibility=visibilities)


def shade_direct(points, wo, samples: LightSamples, materials):
    """Direct radiance towards ``wo``: ``sum_l f(wi_l, wo) irradiance_l visibility_l`` (not evaluated).

    Parameters
    ----------
    points : approx.surface.SurfacePoints
    wo : mi.Vector3f
    samples : LightSamples
    materials : approx.materials.MaterialTable
        Supplies the BRDF parameters (:meth:`~approx.materials.MaterialTable.resolve`).

    Returns
    -------
    mi.Color3f
        Radiance per point; 0 at invalid points.
    """
    kd, ks, alpha = materials.resolve(points)
    n = points.n
    cos_o = dr.dot(n, wo)
    radiance = mi.Color3f(0.0)
    for wi, e, v in zip(samples.wi, samples.irradiance, samples.visibility):
        cos_r = dr.dot(wo, reflect(wi, n))
        f = phong_brdf(kd, ks, alpha, dr.dot(n, wi), cos_o, cos_r)
        radiance += f * (e * v)
    return dr.select(points.valid, radiance, mi.Color3f(0.0))


def weighted_visibility(samples: LightSamples):
    """Light-weighted visibility: the fraction of the unshadowed irradiance that reaches each point.

    ``sum_l Y(irradiance_l) V_l / sum_l Y(irradiance_l)`` with ``Y`` the Rec.709 luminance; 0 where no light
    reaches the point's lit side at all. With one light it is that light's visibility. This is the image of
    the ``shadow`` stage.

    Parameters
    ----------
    samples : LightSamples

    Returns
    -------
    mi.Float
    """
    num = mi.Float(0.0)
    den = mi.Float(0.0)
    for e, v in zip(samples.irradiance, samples.visibility):
        y = 0.2126 * e.x + 0.7152 * e.y + 0.0722 * e.z
        num += y * v
        den += y
    return dr.select(den > 0.0, num / dr.maximum(den, 1e-30), 0.0)
