"""Exact visibility of delta lights: the ground truth of the shadow-map stage (DESIGN.md section 4).

:func:`exact_visibility` traces the shadow ray Mitsuba's integrators trace for next-event estimation to a
point or spot light -- ``Interaction3f.spawn_ray_to`` from the surface point (offset along the geometric
normal, towards the light) and ``Scene.ray_test`` up to just before the light -- so it agrees with the
``direct`` reference (:mod:`reference.integrators`) ray for ray.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

__all__ = ["exact_visibility"]


def exact_visibility(scene, light, p, ng, active=True):
    """Whether each point sees a delta light: 1 (unoccluded) or 0.

    Parameters
    ----------
    scene : mitsuba.Scene
    light : reference.lights.PointLight or SpotLight
        The light (only its position matters: both are points).
    p : mitsuba.Point3f
        Points on surfaces.
    ng : mitsuba.Vector3f
        Their geometric normals (either orientation): the shadow ray starts a little off the surface, on
        the side of the light, as Mitsuba's ``spawn_ray_to`` does.
    active : mitsuba.Bool, optional
        Lanes to trace; the others get 0.

    Returns
    -------
    mitsuba.Float
        1 where nothing lies between the point and the light, else 0. Whether light arrives at all (a
        spot's cone, the cosine) is not part of visibility.
    """
    it = dr.zeros(mi.Interaction3f, dr.width(p))
    it.p = mi.Point3f(p)
    it.n = mi.Normal3f(ng)
    ray = it.spawn_ray_to(mi.Point3f(*[float(v) for v in light.position]))
    active = mi.Bool(active)
    occluded = scene.ray_test(ray, active)
    return dr.select(active & ~occluded, 1.0, 0.0)
