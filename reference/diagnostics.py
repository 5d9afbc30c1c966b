"""Diagnostics of scenes that are legal but whose result would surprise: warnings, not errors.

:func:`lights_reaching_nothing` finds the point and spot lights whose light reaches no surface at all: a
spot light pointing away from everything, a point light outside a scene that is open towards it. Such a
light adds nothing to any render (the image is what it would be without it), which is most likely a typo in
a ``lookat`` or a position. :func:`warn_unlit` turns them into one warning each;
:func:`reference.scene.load_scene` calls it next to its "no light" warning.

The test: each light casts ``rays`` seeded rays (:func:`light_directions`: uniform over the sphere for a
point light, uniform in solid angle inside the cone ``cutoff_angle`` for a spot light, the only directions
it emits into) through the scene with ``scene.ray_intersect``, all lights in one wavefront. A light reaches
a surface when some ray hits one that is not edge-on to it (``|n . d| > 1e-6``; the Phong BRDF is two-sided,
so either face counts, and a translucent object's boundary counts: its medium is lit). None of its rays
does: the light reaches nothing. With 4096 rays, a surface that a light sees under a solid angle of
``4 pi x 0.002`` sr (a spot: of its cone) or more is missed with probability below ``e^-8``.

:func:`unlit_translucent_objects` finds the translucent objects (a shape with an interior medium) that no
light reaches directly: rays from each light *to* :data:`OBJECT_POINTS` seeded points on the object's surface
(``Shape.sample_position``), inside a spot light's cone only, whose first hit is an opaque object for every
point and light (a translucent object met first passes light on through its medium, so it does not count as
hiding). Such an object shows only the light other surfaces bounce into it (often black in the
fast path's translucent stage), legal but rarely meant. Aiming at the object's own points makes the test
independent of how small it looks from the light.
"""
from __future__ import annotations

import math
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from .lights import PointLight, scene_lights
from .media import translucent_shapes

__all__ = ["LIGHT_RAYS", "OBJECT_POINTS", "light_directions", "lights_reaching_nothing",
           "unlit_translucent_objects", "warn_unlit"]

#: Points sampled on each translucent object to test whether a light reaches it.
OBJECT_POINTS = 1024

#: Rays cast from each light.
LIGHT_RAYS = 4096


def light_directions(light, rays: int = LIGHT_RAYS, seed: int = 0) -> np.ndarray:
    """``rays`` unit directions (rays x 3, float64) a light emits into, uniform in solid angle, seeded."""
    rng = np.random.default_rng(seed)
    u, v = rng.random(rays), rng.random(rays)
    if isinstance(light, PointLight):
        cos_min = -1.0
    else:
        cos_min = math.cos(math.radians(light.cutoff_angle_deg))
    cos_t = 1.0 - u * (1.0 - cos_min)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    phi = 2.0 * math.pi * v
    local = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)
    if isinstance(light, PointLight):
        return local
    world = local @ np.asarray(light.to_world, dtype=np.float64)[:3, :3].T   # the spot's local +z is its axis
    return world / np.linalg.norm(world, axis=1, keepdims=True)


def lights_reaching_nothing(scene, *, rays: int = LIGHT_RAYS, seed: int = 0) -> list[tuple[str, str, int]]:
    """The lights of ``scene`` none of whose ``rays`` rays reaches a surface (module docstring).

    Returns
    -------
    list of (name, kind, index)
        The light's id (or ``unnamed <kind> light #i``), ``"point"`` or ``"spot"``, and its place in
        ``scene.emitters()``, in that order.
    """
    lights = scene_lights(scene)
    if not lights or not scene.shapes():
        return [(light.id or f"unnamed {_kind(light)} light #{i + 1}", _kind(light), i)
                for i, light in enumerate(lights)]
    dirs = np.concatenate([light_directions(light, rays, seed + i) for i, light in enumerate(lights)])
    origin = np.repeat(np.array([light.position for light in lights], dtype=np.float64), rays, axis=0)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(origin[:, k]) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(dirs[:, k]) for k in range(3)]))
    si = scene.ray_intersect(ray)
    lit = si.is_valid() & (dr.abs(dr.dot(si.n, ray.d)) > 1e-6)
    reached = np.asarray(lit.numpy(), dtype=bool).reshape(len(lights), rays).any(axis=1)
    return [(light.id or f"unnamed {_kind(light)} light #{i + 1}", _kind(light), i)
            for i, light in enumerate(lights) if not reached[i]]


def unlit_translucent_objects(scene, *, points: int = OBJECT_POINTS, seed: int = 0) -> list[str]:
    """Names (ids) of the translucent objects no light reaches directly (module docstring); every one of
    them when the scene has no light."""
    shapes = list(scene.shapes())
    objects = translucent_shapes(shapes)
    lights = scene_lights(scene)
    if not objects or not lights:
        return [shapes[i].id() or f"unnamed {shapes[i].class_name()}" for i in objects]
    rng = np.random.default_rng(seed)
    # A translucent boundary met first lets the light on (through its medium): it does not hide the object.
    media = np.array([int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes[i]))[0]) for i in objects])
    out = []
    for i in objects:
        shape = shapes[i]
        u = rng.random((points, 2))
        ps = shape.sample_position(0.0, mi.Point2f(mi.Float(u[:, 0]), mi.Float(u[:, 1])))
        target = np.stack([np.asarray(ps.p[k].numpy(), dtype=np.float64) for k in range(3)], axis=1)
        reached = False
        for light in lights:
            d = target - light.position[None, :]
            dist = np.linalg.norm(d, axis=1)
            d = d / np.maximum(dist, 1e-12)[:, None]
            inside = np.ones(points, dtype=bool) if isinstance(light, PointLight) else (
                d @ light.axis > math.cos(math.radians(light.cutoff_angle_deg)))
            if not inside.any():
                continue
            o = np.broadcast_to(light.position, d.shape)
            ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, k]) for k in range(3)]),
                           mi.Vector3f(*[mi.Float(d[:, k]) for k in range(3)]))
            ray.maxt = mi.Float(dist * (1 + 1e-3))
            si = scene.ray_intersect(ray)
            hit = dr.reinterpret_array(mi.UInt32, si.shape).numpy()
            if np.any(inside & np.asarray(si.is_valid().numpy(), dtype=bool) & np.isin(hit, media)):
                reached = True
                break
        if not reached:
            out.append(shape.id() or f"unnamed {shape.class_name()}")
    return out


def _kind(light) -> str:
    return "point" if isinstance(light, PointLight) else "spot"


def warn_unlit(scene, where, lines_by_id: dict | None = None) -> list[str]:
    """One ``UserWarning`` per light that reaches no surface (``where``: the scene file, for the message;
    ``lines_by_id``: element id -> line, to point at the light). Returns the messages."""
    messages = []
    for name, kind, _ in lights_reaching_nothing(scene):
        line = (lines_by_id or {}).get(name)
        loc = f"{where}:{line}" if line else str(where)
        aim = ("its lookat target and cutoff_angle" if kind == "spot" else
               "its position")
        messages.append(f"{loc}: {kind} light '{name}' reaches no surface (none of {LIGHT_RAYS} rays from it "
                        f"{'inside its cone ' if kind == 'spot' else ''}hits one), so it adds nothing to any render "
                        f"(check {aim})")
        warnings.warn(messages[-1], UserWarning, stacklevel=3)
    if not scene.emitters():
        return messages                      # the scene's "no light" warning says it all
    for name in unlit_translucent_objects(scene):
        line = (lines_by_id or {}).get(name)
        loc = f"{where}:{line}" if line else str(where)
        messages.append(f"{loc}: no light reaches the translucent object '{name}' directly (every ray from a light "
                        f"to {OBJECT_POINTS} points on it meets another object first, or leaves the spot cones), so "
                        "it shows only light bounced off other surfaces (move a light so it sees the object)")
        warnings.warn(messages[-1], UserWarning, stacklevel=3)
    return messages
