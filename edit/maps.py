"""The BRDF maps of the edited objects: where their values live on the surface, and in the renderer.

An edit changes an object's ``kd`` and ``ks`` over its surface (Nguyen et al. 2013 edit spatially varying
reflectance): the change is a map, stored as Mitsuba stores textures, so that the written scene
(:mod:`edit.scene_writer`) renders as the editor previewed it:

- ``bitmap`` over the shape's UVs for shapes with unique UVs (:data:`BITMAP_SHAPES`), ``map_size``
  texels per side, texel ``(i, j)`` at ``uv = ((i + 1/2) / S, (j + 1/2) / S)``;
- ``vertex``: one value per mesh vertex (``mesh_attribute``) for every other shape.

:class:`SurfaceMaps` holds the maps, the *map points* of each object (:class:`Surface`: texel centres or
vertices, where the propagation of :mod:`edit.propagate` evaluates the change) and writes a map's values
into the renderer's point sets -- the G-buffer samples and the lumitexels' hit records
(:mod:`edit.records`) -- evaluated as Mitsuba evaluates them: bitmaps with Mitsuba's own ``bitmap``
plugin (bilinear, clamped) at each point's UV, recovered from position and normal where a point set keeps
none (:meth:`SurfaceMaps.uv_from_geometry`); per-vertex maps barycentrically over the point's triangle, as
``mesh_attribute`` does (:meth:`SurfaceMaps.vertex_weights`). A write touches only the edited object's
lanes of each point set (an in-place scatter) and only the parameters that changed.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from matedit.core.errors import UserError

from .propagate import EditSamples, Similarity, interpolate
from .results import ObjectMap

__all__ = ["BITMAP_SHAPES", "Surface", "SurfaceMaps", "as_rows"]

#: Shape types whose maps are bitmaps over their (unique) UVs; all others get per-vertex maps.
BITMAP_SHAPES = ("rectangle", "sphere", "disk")


def as_rows(v) -> np.ndarray:
    """A Dr.Jit 3-vector (or colour) as NumPy rows, (N, 3) float64."""
    return np.asarray(v, dtype=np.float64).reshape(3, -1).T


@dataclass
class Surface:
    """The map points of one object (NumPy, one row per texel or vertex).

    Attributes
    ----------
    kind : str
        ``bitmap`` or ``vertex`` (:class:`edit.results.ObjectMap`).
    position, normal : numpy.ndarray (N, 3)
        World-space position and unit shading normal.
    kd, ks : numpy.ndarray (N, 3)
        The scene's own BRDF there.
    valid : numpy.ndarray of bool (N,)
        Texels the shape's parameterisation covers (all vertices are valid).
    extent : float
        Bounding-box diagonal of the valid points (the object's size).
    """
    kind: str
    position: np.ndarray
    normal: np.ndarray
    kd: np.ndarray
    ks: np.ndarray
    valid: np.ndarray
    extent: float


@dataclass
class _PointSet:
    """A point set of the renderer that maps are written into, and its unedited BRDF."""
    points: object          # approx.surface.SurfacePoints, written in place
    kd0: object             # own handles on the unedited values: writes scatter into ``points`` in place
    ks0: object             # (Dr.Jit copies an array shared with another handle before its first write)


class SurfaceMaps:
    """The edited objects' maps and their values in the renderer's point sets (module docstring).

    Parameters
    ----------
    scene : mi.Scene
    scene_data : approx.scene_data.SceneData
    shape_types : dict of str to str
        XML shape type per shape id (which objects get bitmaps).
    renderer : approx.pipeline.ApproxRenderer or approx.prc.PRCRenderer
        Told which object's material changed, so that the next render re-shades it.
    gbuffer_points : approx.surface.SurfacePoints
    records : edit.records.HitRecordView or None
        The lumitexels' hit records (None without PRC).
    map_size : int
    """

    def __init__(self, scene, scene_data, shape_types: dict, renderer, gbuffer_points, records, map_size: int):
        self.scene = scene                      # rays that find the triangle of a point (vertex maps)
        self.scene_data = scene_data            # shapes, names and the material table
        self.shape_types = shape_types          # XML type per shape id: bitmap or vertex maps
        self.renderer = renderer                # re-shades an object whose material changed
        self.records = records                  # lumitexel hit records, or None without PRC
        self.map_size = int(map_size)           # texels per side of bitmap maps
        self.maps: dict[int, ObjectMap] = {}    # the edited objects' maps, by object id
        sets = [gbuffer_points] + (records.point_sets() if records is not None else [])
        self._sets = [_PointSet(ps, type(ps.kd)(ps.kd), type(ps.ks)(ps.ks)) for ps in sets]   # written into
        self._surfaces: dict[int, Surface] = {}  # map points per object
        self._lanes: dict = {}                  # (object, set) -> the object's valid lanes (NumPy, UInt32)
        self._uv: dict = {}                     # (object, set) -> UVs of those lanes (bitmap maps)
        self._vertex: dict = {}                 # (object, set) -> triangle vertices and weights (vertex maps)

    @property
    def names(self) -> list[str]:
        return list(self.scene_data.names)

    # -- the map points of an object -----------------------------------------------------------------

    def map_kind(self, obj: int) -> str:
        """``bitmap`` or ``vertex``: how object ``obj``'s map is stored (module docstring)."""
        kind = self.shape_types.get(self.names[obj], "")
        return "bitmap" if kind in BITMAP_SHAPES else "vertex"

    def surface(self, obj: int) -> Surface:
        """The map points of object ``obj`` (cached)."""
        if obj in self._surfaces:
            return self._surfaces[obj]
        shape = self.scene_data.shapes[obj]
        bsdf = shape.bsdf()
        kind = self.map_kind(obj)
        if kind == "bitmap":
            s = self.map_size
            j, i = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
            uv = np.stack([((i + 0.5) / s).ravel(), ((j + 0.5) / s).ravel()]).astype(np.float32)
            si = shape.eval_parameterization(mi.Point2f(uv))
            p, n = as_rows(si.p), as_rows(si.sh_frame.n)
            valid = np.broadcast_to(np.asarray(si.is_valid(), dtype=bool), (p.shape[0],)).copy()
        else:
            if not shape.is_mesh():
                raise UserError(self.names[obj], "this shape has neither unique UVs nor vertices to store a map on",
                                "edit a rectangle, sphere, disk or mesh")
            p = mi.TensorXf(shape.vertex_positions_buffer()).numpy().reshape(-1, 3).astype(np.float64)
            faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3)
            if shape.has_vertex_normals():
                n = mi.TensorXf(shape.vertex_normals_buffer()).numpy().reshape(-1, 3).astype(np.float64)
            else:
                fn = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
                n = np.zeros_like(p)
                for c in range(3):
                    np.add.at(n, faces[:, c], fn)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            valid = np.ones(p.shape[0], dtype=bool)
            si = dr.zeros(mi.SurfaceInteraction3f, p.shape[0])
            si.p = mi.Point3f(p.T.astype(np.float32))
        kd = np.broadcast_to(as_rows(bsdf.kd.eval(si)), p.shape).copy()
        ks = np.broadcast_to(as_rows(bsdf.ks.eval(si)), p.shape).copy()
        extent = float(np.linalg.norm(p[valid].max(0) - p[valid].min(0))) if valid.any() else 1.0
        out = Surface(kind=kind, position=p, normal=n, kd=kd, ks=ks, valid=valid, extent=extent)
        self._surfaces[obj] = out
        return out

    def alpha_of(self, obj: int) -> float:
        """Object ``obj``'s Phong exponent now (its map's, else the scene's)."""
        if obj in self.maps:
            return float(self.maps[obj].alpha)
        return float(np.asarray(self.scene_data.materials.alpha)[obj])

    def current_map(self, obj: int) -> ObjectMap:
        """The object's map now (a copy); before any edit, its scene BRDF sampled on the map points."""
        if obj in self.maps:
            return self.maps[obj].copy()
        s = self.surface(obj)
        shape = (self.map_size, self.map_size, 3) if s.kind == "bitmap" else s.kd.shape
        return ObjectMap(s.kind, s.kd.reshape(shape).copy(), s.ks.reshape(shape).copy(), self.alpha_of(obj))

    def propagate(self, obj: int, samples: EditSamples, base: ObjectMap, option: str, alpha: float,
                  similarity: Similarity, cache: dict | None = None) -> tuple[ObjectMap, dict]:
        """``base`` plus the similarity interpolation of the samples' changes (:func:`edit.propagate.interpolate`),
        made admissible (``kd, ks`` in ``[0, 1]``, ``kd + ks <= 1``: the solved parameter of ``option``
        gives way -- ``kd`` for ``diffuse``, ``ks`` for ``specular``; for ``joint``, where both were solved,
        both give way equally, the closest admissible pair (the Euclidean projection onto the edge
        ``kd + ks = 1``, clipped to its ends)); also the interpolation's info. ``cache``: the neighbour
        search kept over the rounds of one edit."""
        s = self.surface(obj)
        brdf = np.concatenate([base.kd.reshape(-1, 3), base.ks.reshape(-1, 3)], axis=1)
        dkd, dks, info = interpolate(samples, s.position, s.normal, brdf, similarity, extent=s.extent,
                                     cache=cache)
        valid = s.valid[:, None]
        kd = base.kd.reshape(-1, 3) + np.where(valid, dkd, 0.0)
        ks = base.ks.reshape(-1, 3) + np.where(valid, dks, 0.0)
        kd, ks = np.clip(kd, 0.0, 1.0), np.clip(ks, 0.0, 1.0)
        if option == "joint":
            excess = np.maximum(kd + ks - 1.0, 0.0)
            kd, ks = np.clip(kd - excess / 2, 0.0, 1.0), np.clip(ks - excess / 2, 0.0, 1.0)
            kd = np.minimum(kd, 1.0 - ks)
        elif option == "specular":
            ks = np.minimum(ks, 1.0 - kd)
        else:
            kd = np.minimum(kd, 1.0 - ks)
        # float32 sums must stay <= 1 as the validator adds them
        over = (kd.astype(np.float32) + ks.astype(np.float32)) > 1.0
        kd = np.where(over, np.nextafter(kd.astype(np.float32), 0.0), kd)
        shape = base.kd.shape
        return ObjectMap(base.kind, kd.reshape(shape), ks.reshape(shape), float(alpha)), info

    # -- where the renderer keeps an object's points --------------------------------------------------

    def _set_index(self, points) -> int | None:
        return next((k for k, ps in enumerate(self._sets) if ps.points is points), None)

    def lanes(self, obj: int, k: int) -> tuple[np.ndarray, "mi.UInt32"]:
        """Valid lanes of point set ``k`` (0: the G-buffer) on object ``obj``, cached: ``(lanes (L,) NumPy,
        the same as UInt32)``."""
        key = (obj, k)
        if key not in self._lanes:
            points = self._sets[k].points
            ids = np.asarray(points.object_id, dtype=np.int64)
            valid = np.broadcast_to(np.asarray(points.valid, dtype=bool), ids.shape)
            lanes = np.flatnonzero((ids == obj) & valid)
            self._lanes[key] = (lanes, mi.UInt32(lanes.astype(np.uint32)))
        return self._lanes[key]

    def original_brdf(self, points, index) -> tuple[np.ndarray, np.ndarray]:
        """The unedited ``kd``, ``ks`` of some lanes (UInt32 ``index``) of one of the point sets maps are
        written into, (L, 3) each."""
        ps = self._sets[self._set_index(points)]
        return (np.asarray(dr.gather(mi.Color3f, ps.kd0, index), dtype=np.float64).T,
                np.asarray(dr.gather(mi.Color3f, ps.ks0, index), dtype=np.float64).T)

    def uv_from_geometry(self, obj: int, p, n):
        """UVs of points ``p`` (normals ``n``) on object ``obj``: a ray from just off each point back along its
        normal (from the other side where that misses), intersected with the object's shape alone
        (``Shape.ray_intersect``): exact for rectangles, spheres and disks."""
        shape = self.scene_data.shapes[obj]
        eps = 1e-3 * max(self.surface(obj).extent, 1e-6)
        ray = mi.Ray3f(p + n * eps, -n)
        ray.maxt = 4.0 * eps
        si = shape.ray_intersect(ray)
        miss = ~si.is_valid()
        back = mi.Ray3f(p - n * eps, n)
        back.maxt = 4.0 * eps
        uv = dr.select(miss, shape.ray_intersect(back, active=miss).uv, si.uv)
        dr.eval(uv)
        return uv

    def vertex_weights(self, obj: int, p, n) -> tuple[np.ndarray, np.ndarray]:
        """Per point: the 3 vertices of the mesh triangle it lies on and its barycentric weights, as
        Mitsuba's ``mesh_attribute`` interpolates per-vertex values (``(L, 3)`` indices and weights).

        The triangle is found as :meth:`uv_from_geometry` finds UVs (a short ray along the normal, both sides;
        the scene's ``ray_intersect_preliminary``, hits on this object only); points no ray finds (none
        expected) take their nearest vertex.
        """
        shape = self.scene_data.shapes[obj]
        mine = mi.ShapePtr(shape)
        eps = 1e-3 * max(self.surface(obj).extent, 1e-6)
        ray = mi.Ray3f(p + n * eps, -n)
        ray.maxt = 4.0 * eps
        pi = self.scene.ray_intersect_preliminary(ray)
        ok1 = pi.is_valid() & (pi.shape == mine)
        back = mi.Ray3f(p - n * eps, n)
        back.maxt = 4.0 * eps
        pi2 = self.scene.ray_intersect_preliminary(back, active=~ok1)
        ok2 = ~ok1 & pi2.is_valid() & (pi2.shape == mine)
        prim = dr.select(ok1, pi.prim_index, pi2.prim_index)
        b = dr.select(ok1, pi.prim_uv, pi2.prim_uv)
        hit = ok1 | ok2
        dr.eval(prim, b, hit)
        faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3).astype(np.int64)
        prim, hit = np.asarray(prim, dtype=np.int64), np.asarray(hit, dtype=bool)
        b = np.asarray(b, dtype=np.float64).reshape(2, -1).T
        idx = faces[np.where(hit, prim, 0)]
        w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)
        if not hit.all():
            pos = as_rows(p)[~hit]
            _, near = cKDTree(self.surface(obj).position).query(pos, k=1)
            idx[~hit] = np.asarray(near)[:, None]
            w[~hit] = [1.0, 0.0, 0.0]
        return idx, np.clip(w, 0.0, 1.0)

    def _lane_uv(self, obj: int, k: int):
        """UVs of the object's lanes of point set ``k`` (compact, cached); found again from position and
        normal where the set keeps none (the fine lumitexel hit records drop them once set up)."""
        key = (obj, k)
        if key not in self._uv:
            points = self._sets[k].points
            idx = self.lanes(obj, k)[1]
            if dr.width(points.uv) == dr.width(points.p):
                uv = dr.gather(mi.Point2f, points.uv, idx)
                dr.eval(uv)
            else:
                uv = self.uv_from_geometry(obj, dr.gather(mi.Point3f, points.p, idx),
                                           dr.gather(mi.Vector3f, points.n, idx))
            self._uv[key] = uv
        return self._uv[key]

    def _values_at(self, obj: int, m: ObjectMap, k: int, names=("kd", "ks")) -> list:
        """The parameters ``names`` of map ``m`` at the object's lanes of point set ``k`` (compact, one value
        per lane of :meth:`lanes`)."""
        if m.kind == "bitmap":
            uv = self._lane_uv(obj, k)
            out = []
            for data in (getattr(m, n) for n in names):
                # Mitsuba's own bitmap plugin (bilinear, clamped): the after-render and the written scene agree.
                tex = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(data, np.float32)),
                                    "raw": True, "wrap_mode": "clamp"})
                si = dr.zeros(mi.SurfaceInteraction3f, dr.width(uv))
                si.uv = uv
                out.append(tex.eval(si))
            return out
        key = (obj, k)
        if key not in self._vertex:
            points = self._sets[k].points
            lane_idx = self.lanes(obj, k)[1]
            self._vertex[key] = self.vertex_weights(obj, dr.gather(mi.Point3f, points.p, lane_idx),
                                                    dr.gather(mi.Vector3f, points.n, lane_idx))
        idx, w = self._vertex[key]
        out = []
        for data in (getattr(m, n) for n in names):
            compact = np.einsum("lk,lkc->lc", w, data[idx]) if idx.size else np.zeros((0, 3))
            out.append(mi.Color3f(np.ascontiguousarray(compact.T, np.float32)))
        return out

    # -- writing and undoing maps --------------------------------------------------------------------

    def write(self, obj: int, m: ObjectMap) -> None:
        """Give object ``obj`` the map ``m``: its points' kd/ks take the map's values; the next render re-shades.

        Raises ``ValueError`` for an inadmissible map (a bug of the caller: solves clamp).
        """
        sum_max = float((m.kd.astype(np.float32) + m.ks.astype(np.float32)).max())
        if not (np.all(np.isfinite(m.kd)) and np.all(np.isfinite(m.ks)) and m.kd.min() >= 0 and m.ks.min() >= 0
                and sum_max <= 1.0 + 1e-6):
            raise ValueError(f"set_map: inadmissible map for object {obj} (kd + ks up to {sum_max})")
        # Only what changed since the last write is written (a diffuse edit leaves ks as it was); before the
        # first edit the points hold the scene's own values, which the unedited map samples.
        last = self.maps.get(obj) or self.current_map(obj)
        names = tuple(n for n in ("kd", "ks") if not np.array_equal(getattr(last, n), getattr(m, n)))
        for k, ps in enumerate(self._sets if names else ()):
            points = ps.points
            lanes, idx = self.lanes(obj, k)
            if lanes.size == 0:
                continue
            values = self._values_at(obj, m, k, names)
            width = dr.width(points.p)
            for name, value in zip(names, values):
                arr = getattr(points, name)
                if dr.width(arr) != width:                  # a constant (width 1): widen before writing lanes
                    arr = arr + dr.zeros(mi.Color3f, width)
                # Only the object's lanes are written (in place; the first write after a reset copies).
                dr.scatter(arr, value, idx)
                setattr(points, name, arr)
            dr.eval(points.kd, points.ks)
        if names:
            self._refresh_records(obj)
        self.maps[obj] = m.copy()
        self.renderer.reset_material(obj)                 # invalidates shading (and clears table overrides)
        table_alpha = float(np.asarray(self.scene_data.materials.alpha)[obj])
        if abs(m.alpha - table_alpha) > 1e-6 * max(1.0, table_alpha):
            self.renderer.set_material(obj, alpha=m.alpha)

    def _refresh_records(self, obj: int | None = None) -> None:
        """After a write of object ``obj``'s points (or of all): the bounce iteration's copy of the records'
        BRDF follows (:meth:`edit.records.HitRecordView.refresh_bounce`)."""
        if self.records is None:
            return
        k = None if obj is None else self._set_index(self.records.bounce_points)
        if k is None:
            self.records.refresh_bounce()
            return
        self.records.refresh_bounce(self.lanes(obj, k)[0])

    def reset(self) -> None:
        """Undo every map: the point sets take their unedited values again."""
        for ps in self._sets:
            ps.points.kd, ps.points.ks = type(ps.kd0)(ps.kd0), type(ps.ks0)(ps.ks0)   # new handles: kd0 stays
        self._refresh_records()
        self.maps.clear()
        self.renderer.reset_material()

    def restore(self, obj: int) -> None:
        """Undo object ``obj``'s map alone (the stroke log's undo, :mod:`edit.editor`): its lanes of every
        point set take their unedited values again (the other objects' maps stay), the records' bounce copy
        follows, and the renderer drops the object's material override. Nothing to do for an unedited
        object."""
        if obj not in self.maps:
            return
        for k, ps in enumerate(self._sets):
            lanes, idx = self.lanes(obj, k)
            if lanes.size == 0:
                continue
            points = ps.points
            width = dr.width(points.p)
            for name, original in (("kd", ps.kd0), ("ks", ps.ks0)):
                arr = getattr(points, name)
                if dr.width(arr) != width:                  # a constant (width 1): widen before writing lanes
                    arr = arr + dr.zeros(mi.Color3f, width)
                value = original if dr.width(original) == 1 else dr.gather(mi.Color3f, original, idx)
                dr.scatter(arr, value, idx)
                setattr(points, name, arr)
            dr.eval(points.kd, points.ks)
        self._refresh_records(obj)
        del self.maps[obj]
        self.renderer.reset_material(obj)
