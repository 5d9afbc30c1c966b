"""What the fast path needs from a loaded ``mi.Scene``, gathered once.

:class:`SceneData` holds the sensor and film size, the shapes and their *object ids*, the delta lights
(:func:`reference.lights.scene_lights`) and the per-object :class:`~approx.materials.MaterialTable`.

Object ids
----------
Object id ``i`` is the index of the shape in ``scene.shapes()`` (one shape per object: scenes are loaded
with ``optimize=False``, DESIGN.md section 2). A hit record carries its shape as a ``ShapePtr``, whose
value, read as an integer (``dr.reinterpret_array(mi.UInt32, ptr)``), is the shape's id in Dr.Jit's
instance registry -- what Mitsuba's ``aov`` integrator writes as ``shape_index``. :meth:`SceneData.object_ids`
maps it to the object id through a small lookup table (a gather), so no kernel depends on the number of
objects or on where their registry ids lie.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from reference.lights import scene_lights

from .materials import MaterialTable

__all__ = ["INVALID_OBJECT", "SceneData"]

#: Object id of a sample that hit nothing.
INVALID_OBJECT = 0xFFFFFFFF


def _registry_id(shape) -> int:
    return int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))[0])


@dataclass
class SceneData:
    """The scene as the fast path sees it; build with :meth:`from_scene`.

    Attributes
    ----------
    scene : mi.Scene
    sensor : mi.Sensor
        The scene's first sensor (a matedit scene has one ``perspective`` camera).
    width, height : int
        Film (crop) size in pixels.
    shapes : list of mi.Shape
        ``scene.shapes()``; object id ``i`` is ``shapes[i]``.
    names : list of str
        The shapes' ids.
    lights : list of reference.lights.PointLight or SpotLight
        In ``scene.emitters()`` order; light index ``j`` is ``lights[j]``.
    materials : MaterialTable
    registry_ids : numpy.ndarray of uint32
        Dr.Jit registry id of each shape (Mitsuba's ``shape_index`` AOV value).
    """

    scene: object
    sensor: object
    width: int
    height: int
    shapes: list
    names: list
    lights: list
    materials: MaterialTable
    registry_ids: np.ndarray
    _lookup: object = field(repr=False, default=None)

    @classmethod
    def from_scene(cls, scene) -> "SceneData":
        """Gather what the fast path needs from a loaded scene (``reference.load_scene``)."""
        sensor = scene.sensors()[0]
        width, height = (int(v) for v in sensor.film().crop_size())
        shapes = list(scene.shapes())
        registry = np.array([_registry_id(s) for s in shapes], dtype=np.uint32)
        lookup = np.full(int(registry.max(initial=0)) + 1, INVALID_OBJECT, dtype=np.uint32)
        lookup[registry] = np.arange(len(shapes), dtype=np.uint32)
        table = mi.UInt32(lookup)
        dr.make_opaque(table)
        materials = MaterialTable(shapes)
        return cls(scene=scene, sensor=sensor, width=width, height=height, shapes=shapes,
                   names=list(materials.names), lights=scene_lights(scene), materials=materials,
                   registry_ids=registry, _lookup=table)

    @property
    def object_count(self) -> int:
        return len(self.shapes)

    def object_ids(self, shape_ptr, valid) -> "mi.UInt32":
        """Object ids of hits: ``shape_ptr`` (``si.shape``) mapped to its index; INVALID_OBJECT for misses."""
        key = dr.reinterpret_array(mi.UInt32, shape_ptr)
        ok = mi.Bool(valid) & (key < dr.width(self._lookup))
        ids = dr.gather(mi.UInt32, self._lookup, key, ok)
        return dr.select(ok, ids, INVALID_OBJECT)

    def object_index(self, key) -> int:
        """Object id of an id or name (see :meth:`MaterialTable.index`)."""
        return self.materials.index(key)

    def camera_position(self) -> np.ndarray:
        """World position of the (pinhole) camera."""
        m = np.array(self.sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
        return m[:3, 3].copy()
