"""Translucent objects in a loaded scene: the one place that says which shapes bound a medium.

DESIGN.md section 3: a translucent object is a closed shape with a ``null`` BSDF and a homogeneous
interior medium. Everything that asks "does this scene (or shape) hold a medium?" -- the reference's
choice of ``volpath``, the fast path's translucent objects, the report's stage list, the benchmarks --
asks here (for a scene file that is not loaded yet: :attr:`reference.scene.SceneDescription.has_media`).
"""
from __future__ import annotations

import mitsuba as mi

__all__ = ["has_media", "translucent_shapes"]


def has_media(scene: "mi.Scene") -> bool:
    """True if any shape bounds a medium, has a null BSDF, or the sensor sits in a medium."""
    for shape in scene.shapes():
        if shape.interior_medium() is not None or shape.exterior_medium() is not None:
            return True
        bsdf = shape.bsdf()
        if bsdf is not None and mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null):
            return True
    return any(sensor.get_medium() is not None for sensor in scene.sensors())


def translucent_shapes(shapes) -> list[int]:
    """Indices into ``shapes`` of those with an interior medium (the translucent objects)."""
    return [i for i, s in enumerate(shapes) if s.interior_medium() is not None]
