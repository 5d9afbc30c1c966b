"""The BRDF maps of the edited objects: where their values live on the surface, and in the renderer.

An edit changes an object's ``kd``, ``ks`` and Phong exponent ``alpha`` over its surface (Nguyen et al. 2013
edit spatially varying reflectance): each is a map, stored as Mitsuba stores textures, so that the written
scene (:mod:`edit.scene_writer`) renders as the editor previewed it:

- ``bitmap`` over the shape's UVs for shapes with unique UVs (:data:`BITMAP_SHAPES`), ``map_size``
  texels per side, texel ``(i, j)`` at ``uv = ((i + 1/2) / S, (j + 1/2) / S)``;
- ``vertex``: one value per vertex (``mesh_attribute``) for every other shape -- the mesh's own vertices,
  or those of its regular subdivision where the mesh is coarser than the map resolution (below).

**Resolution of per-vertex maps: regular subdivision.** A per-vertex map holds detail no finer than the
mesh's edges: on the 12-triangle box of ``scenes/cornell.xml`` a brush dot would spread over a whole face. A
mesh whose longest edge is longer than ``h = extent / map_size`` (``extent`` its bounding-box diagonal: the
texel size a bitmap of ``map_size`` texels gives an object of that size) has its map on a *regular
subdivision* (:class:`Subdivision`): every triangle split into ``n^2`` sub-triangles on the barycentric grid
``(i/n, j/n)``, ``n = ceil(longest edge / h)``, grid nodes shared along shared edges, at most
:data:`SUBDIVISION_BUDGET` ``x map_size^2`` vertices (a dense mesh -- the bunny -- is left as it is: its
edges are already finer than ``h``, and its triangle count alone exceeds the budget at ``n = 2``). The
written scene is the subdivided mesh as PLY with per-vertex ``kd``, ``ks``, ``alpha``, which Mitsuba's
``mesh_attribute`` interpolates linearly over each sub-triangle; the editor evaluates the map at a point of
the *original* triangle in closed form from its barycentrics ``(b1, b2)`` (:meth:`Subdivision.lookup`:
``x = n b1, y = n b2``, the cell ``(floor x, floor y)``, its lower or upper sub-triangle by
``frac x + frac y <= 1``, the sub-barycentrics the fractional parts), exact and vectorised. Why not:

- a per-triangle texture atlas: the shape would need new UVs (a packed chart per triangle), bilinear
  bitmap filtering bleeds across charts unless every chart has a gutter, and the lookup would go through the
  atlas packing; subdivision keeps Mitsuba's own linear interpolation, no seams where triangles share an
  edge, and needs no UVs;
- adaptive subdivision (``n`` per triangle): neighbours of different ``n`` meet in T-junctions, where the
  map is discontinuous along the edge and ray tracing can leak through the cracks; one ``n`` per mesh keeps
  the subdivided mesh watertight where the original is;
- Mitsuba's bitmap over the mesh's own UVs: coarse meshes (the cube) have UVs that repeat per face.

Bitmaps: ``map_size`` texels per side (default 128 of :class:`edit.settings.EditSettings`): a 2 x 2 wall of
the Cornell box gets texels of 1/64 of its side, about the footprint of a pixel of a 256 x 256 render at
the back wall and a fraction of one on the floor (seen at a grazing angle), so a brush dot a few pixels
across covers several texels each way (``tests/test_maps.py`` checks a dot stays where it was painted).
Renders finer than that want ``--map-size`` raised with them.

**The exponent map.** ``alpha`` is a map of the same kind as ``kd`` and ``ks``. A specular or joint solve
picks one new exponent per edit region (per stroke on an object, from the candidates of :mod:`edit.solve`),
and a map point takes it as far as the stroke reaches, blended in ``log alpha``:
    alpha(p) = exp((1 - w(p)) log alpha_old(p) + w(p) log alpha_new)
with ``w(p)`` in ``[0, 1]`` the propagation's weight of the point (``info["weight"]`` of
:func:`edit.propagate.interpolate`; where that gives none, 1 where the point's change is non-zero). The
blend is geometric because the lobe's angular width goes as ``1/sqrt(alpha)``: halfway in ``log alpha`` is
halfway in the logarithm of the lobe width, the perceptual middle between a broad and a sharp highlight
(a linear blend of 10 and 320 would be 165, nearly the sharp one). A diffuse solve keeps the exponent map.

:class:`SurfaceMaps` holds the maps, the *map points* of each object (:class:`Surface`: texel centres or
vertices, where the propagation of :mod:`edit.propagate` evaluates the change) and writes a map's values
into the renderer's point sets -- the G-buffer samples and the lumitexels' hit records
(:mod:`edit.records`), ``kd``, ``ks`` and ``alpha`` per point, which every shading stage reads through
:meth:`approx.materials.MaterialTable.resolve` (direct light, the PRC splat and its pre-convolution level per
lane, the lumitexels' bounce records) -- evaluated as Mitsuba evaluates them: bitmaps with Mitsuba's own
``bitmap`` plugin (bilinear, clamped) at each point's UV, recovered from position and normal where a point
set keeps none (:meth:`SurfaceMaps.uv_from_geometry`); per-vertex maps barycentrically over the point's
(sub-)triangle, as ``mesh_attribute`` does (:meth:`SurfaceMaps.vertex_weights`). A write touches only the
edited object's lanes of each point set (an in-place scatter) and only the parameters that changed.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

from matedit.core.errors import UserError

from .propagate import EditSamples, Similarity, interpolate
from .results import ObjectMap, VertexMesh

__all__ = ["BITMAP_SHAPES", "SUBDIVISION_BUDGET", "Surface", "Subdivision", "SurfaceMaps", "as_rows",
           "subdivision_level"]

#: Shape types whose maps are bitmaps over their (unique) UVs; all others get per-vertex maps.
BITMAP_SHAPES = ("rectangle", "sphere", "disk")
#: A subdivided mesh has at most this many times ``map_size^2`` vertices (module docstring).
SUBDIVISION_BUDGET = 4
#: The parameters a map holds, and their channels.
PARAMETERS = (("kd", 3), ("ks", 3), ("alpha", 1))


def as_rows(v) -> np.ndarray:
    """A Dr.Jit 3-vector (or colour) as NumPy rows, (N, 3) float64."""
    return np.asarray(v, dtype=np.float64).reshape(3, -1).T


def subdivision_level(positions: np.ndarray, faces: np.ndarray, map_size: int) -> int:
    """``n`` of the regular subdivision of a mesh (module docstring): ``ceil(longest edge / h)``,
    ``h = extent / map_size``, at most what :data:`SUBDIVISION_BUDGET` allows; 1 = the mesh as it is."""
    if faces.shape[0] == 0:
        return 1
    corners = positions[faces]                                         # (T, 3, 3)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
    extent = float(np.linalg.norm(positions.max(0) - positions.min(0)))
    if extent <= 0.0:
        return 1
    n = int(np.ceil(edges.max() / (extent / map_size)))
    budget = SUBDIVISION_BUDGET * map_size * map_size
    # (n + 1)(n + 2)/2 grid nodes per triangle (shared ones counted per triangle: an upper bound)
    n_budget = int((np.sqrt(1.0 + 8.0 * budget / faces.shape[0]) - 3.0) / 2.0)
    return max(1, min(n, n_budget))


def _grid_nodes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The barycentric grid of one triangle: ``(i, j)`` per node, ``i + j <= n``, node
    ``j (n + 1) - j (j - 1) / 2 + i`` (rows of constant ``j``)."""
    jj, ii = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = ii + jj <= n
    return ii[keep], jj[keep]


def _node(i, j, n: int):
    return j * (n + 1) - j * (j - 1) // 2 + i


@dataclass(frozen=True)
class Subdivision:
    """The regular subdivision of a triangle mesh into ``n^2`` sub-triangles per triangle (module docstring).

    Attributes
    ----------
    n : int
    grid : numpy.ndarray of int64 (T, (n + 1)(n + 2)/2)
        Sub-vertex of every grid node of every original triangle (nodes on a shared edge or corner are one
        vertex).
    mesh : edit.results.VertexMesh
        The subdivided mesh (world space).
    source_face : numpy.ndarray of int64 (V,)
        An original triangle each sub-vertex lies on.
    """
    n: int
    grid: np.ndarray
    mesh: VertexMesh
    source_face: np.ndarray

    @classmethod
    def build(cls, positions: np.ndarray, faces: np.ndarray, n: int, normals: np.ndarray | None = None,
              texcoords: np.ndarray | None = None) -> "Subdivision":
        """Subdivide the mesh ``positions`` (V, 3), ``faces`` (T, 3) (normals and texcoords per vertex
        interpolated linearly, normals renormalised)."""
        faces = np.asarray(faces, dtype=np.int64)
        T, nv = faces.shape[0], positions.shape[0]
        i, j = _grid_nodes(n)
        G = i.size
        counts = np.stack([n - i - j, i, j], axis=1)                   # (G, 3): n times the barycentrics
        # A node is identified by its corners with non-zero counts: (vertex, count) pairs sorted by vertex.
        v = np.broadcast_to(faces[:, None, :], (T, G, 3))
        c = np.broadcast_to(counts[None], (T, G, 3))
        v = np.where(c > 0, v, nv)
        order = np.argsort(v, axis=2, kind="stable")
        key = np.concatenate([np.take_along_axis(v, order, 2), np.take_along_axis(c, order, 2)], axis=2)
        _, first, inverse = np.unique(key.reshape(T * G, 6), axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        grid = inverse.reshape(T, G)
        face_of_node = np.repeat(np.arange(T), G)[first]
        bary = (counts / n)[first % G]                                   # (V', 3) in its source face

        def interp(attr):
            return np.einsum("vk,vkc->vc", bary, attr[faces[face_of_node]])

        pos = interp(positions)
        nrm = None
        if normals is not None:
            nrm = interp(normals)
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        uv = interp(texcoords) if texcoords is not None else None
        # Sub-triangles, same orientation as their triangle: lower (i,j),(i+1,j),(i,j+1) for i + j <= n - 1;
        # upper (i+1,j),(i+1,j+1),(i,j+1) for i + j <= n - 2.
        lo = i + j <= n - 1
        up = i + j <= n - 2
        il, jl, iu, ju = i[lo], j[lo], i[up], j[up]
        local = np.concatenate([np.stack([_node(il, jl, n), _node(il + 1, jl, n), _node(il, jl + 1, n)], axis=1),
                                np.stack([_node(iu + 1, ju, n), _node(iu + 1, ju + 1, n), _node(iu, ju + 1, n)],
                                         axis=1)])
        sub_faces = grid[:, local].reshape(-1, 3).astype(np.uint32)
        mesh = VertexMesh(positions=pos, normals=nrm, texcoords=uv, faces=sub_faces)
        return cls(n=int(n), grid=grid, mesh=mesh, source_face=face_of_node)

    def lookup(self, prim: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sub-triangle's 3 vertices and barycentric weights, (L, 3) each, of points on original
        triangles ``prim`` (L,) at barycentrics ``b`` (L, 2) = ``(b1, b2)`` (module docstring)."""
        n = self.n
        x = np.clip(n * b[:, 0], 0.0, n)
        y = np.clip(n * b[:, 1], 0.0, n)
        i = np.clip(np.floor(x), 0, n - 1).astype(np.int64)
        j = np.clip(np.floor(y), 0, n - 1 - i).astype(np.int64)
        fx, fy = x - i, y - j
        upper = (fx + fy > 1.0) & (i + j <= n - 2)
        nodes = np.where(upper[:, None],
                         np.stack([_node(i + 1, j, n), _node(i + 1, j + 1, n), _node(i, j + 1, n)], axis=1),
                         np.stack([_node(i, j, n), _node(i + 1, j, n), _node(i, j + 1, n)], axis=1))
        w = np.where(upper[:, None], np.stack([1.0 - fy, fx + fy - 1.0, 1.0 - fx], axis=1),
                     np.stack([1.0 - fx - fy, fx, fy], axis=1))
        w = np.clip(w, 0.0, 1.0)
        w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
        return self.grid[prim[:, None], nodes], w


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
    alpha : numpy.ndarray (N, 1)
        The scene's own exponent there.
    valid : numpy.ndarray of bool (N,)
        Texels the shape's parameterisation covers (all vertices are valid).
    extent : float
        Bounding-box diagonal of the valid points (the object's size).
    mesh : edit.results.VertexMesh or None
        The subdivided mesh the vertices are of (None: the shape's own vertices, or a bitmap).
    """
    kind: str
    position: np.ndarray
    normal: np.ndarray
    kd: np.ndarray
    ks: np.ndarray
    alpha: np.ndarray
    valid: np.ndarray
    extent: float
    mesh: VertexMesh | None = None


@dataclass
class _PointSet:
    """A point set of the renderer that maps are written into, and its unedited BRDF."""
    points: object          # approx.surface.SurfacePoints, written in place
    kd0: object             # own handles on the unedited values: writes scatter into ``points`` in place
    ks0: object             # (Dr.Jit copies an array shared with another handle before its first write)
    alpha0: object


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
        self.map_size = int(map_size)           # texels per side of bitmap maps; sets the subdivision of meshes
        self.maps: dict[int, ObjectMap] = {}    # the edited objects' maps, by object id
        sets = [gbuffer_points] + (records.point_sets() if records is not None else [])
        self._sets = [_PointSet(ps, type(ps.kd)(ps.kd), type(ps.ks)(ps.ks), type(ps.alpha)(ps.alpha))
                      for ps in sets]             # written into
        self._surfaces: dict[int, Surface] = {}  # map points per object
        self._subdivisions: dict = {}            # object -> Subdivision, or None (the mesh as it is)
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

    def _mesh_buffers(self, obj: int):
        """The shape's own vertices, faces, vertex normals and texcoords (NumPy; None where absent)."""
        shape = self.scene_data.shapes[obj]
        p = mi.TensorXf(shape.vertex_positions_buffer()).numpy().reshape(-1, 3).astype(np.float64)
        faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3).astype(np.int64)
        n = (mi.TensorXf(shape.vertex_normals_buffer()).numpy().reshape(-1, 3).astype(np.float64)
             if shape.has_vertex_normals() else None)
        uv = (mi.TensorXf(shape.vertex_texcoords_buffer()).numpy().reshape(-1, 2).astype(np.float64)
              if shape.has_vertex_texcoords() else None)
        return p, faces, n, uv

    def subdivision(self, obj: int) -> Subdivision | None:
        """The regular subdivision object ``obj``'s per-vertex map lives on, or None where the mesh is fine
        enough as it is (module docstring; cached)."""
        if obj not in self._subdivisions:
            p, faces, n, uv = self._mesh_buffers(obj)
            level = subdivision_level(p, faces, self.map_size)
            self._subdivisions[obj] = Subdivision.build(p, faces, level, n, uv) if level > 1 else None
        return self._subdivisions[obj]

    def surface(self, obj: int) -> Surface:
        """The map points of object ``obj`` (cached)."""
        if obj in self._surfaces:
            return self._surfaces[obj]
        shape = self.scene_data.shapes[obj]
        bsdf = shape.bsdf()
        kind = self.map_kind(obj)
        mesh = None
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
            p, faces, n, uv = self._mesh_buffers(obj)
            sub = self.subdivision(obj)
            if sub is not None:
                mesh = sub.mesh
                p, faces, n, uv, face_of = mesh.positions, mesh.faces.astype(np.int64), mesh.normals, mesh.texcoords, \
                    sub.source_face
            else:
                face_of = np.zeros(p.shape[0], dtype=np.int64)
                face_of[faces.reshape(-1)] = np.repeat(np.arange(faces.shape[0]), 3)
            if n is None:
                fn = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
                n = np.zeros_like(p)
                for c in range(3):
                    np.add.at(n, faces[:, c], fn)
            n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            valid = np.ones(p.shape[0], dtype=bool)
            # Where the scene's own BRDF is a texture: mesh_attribute reads the (original) triangle and the
            # position, bitmaps the UV.
            si = dr.zeros(mi.SurfaceInteraction3f, p.shape[0])
            si.p = mi.Point3f(p.T.astype(np.float32))
            si.prim_index = mi.UInt32(face_of.astype(np.uint32))
            si.shape = mi.ShapePtr(shape)
            if uv is not None:
                si.uv = mi.Point2f(uv.T.astype(np.float32))
        kd = np.broadcast_to(as_rows(bsdf.kd.eval(si)), p.shape).copy()
        ks = np.broadcast_to(as_rows(bsdf.ks.eval(si)), p.shape).copy()
        alpha = np.broadcast_to(np.asarray(bsdf.alpha.eval_1(si), dtype=np.float64).reshape(-1, 1),
                                (p.shape[0], 1)).copy()
        extent = float(np.linalg.norm(p[valid].max(0) - p[valid].min(0))) if valid.any() else 1.0
        out = Surface(kind=kind, position=p, normal=n, kd=kd, ks=ks, alpha=alpha, valid=valid, extent=extent,
                      mesh=mesh)
        self._surfaces[obj] = out
        return out

    def alpha_of(self, obj: int) -> float:
        """Object ``obj``'s Phong exponent now as one number: its exponent map's representative value
        (:attr:`edit.results.ObjectMap.alpha`, the median), else the scene's (the median over the map points
        where the scene's exponent is a texture). The per-point exponent is the map's (:meth:`current_map`)
        and, in the renderer, each point's ``alpha``."""
        if obj in self.maps:
            return float(self.maps[obj].alpha)
        if self.scene_data.materials.textured[obj, 2]:
            return float(np.median(self.surface(obj).alpha))
        return float(np.asarray(self.scene_data.materials.alpha)[obj])

    def current_map(self, obj: int) -> ObjectMap:
        """The object's map now (a copy); before any edit, its scene BRDF sampled on the map points."""
        if obj in self.maps:
            return self.maps[obj].copy()
        s = self.surface(obj)
        shape = (self.map_size, self.map_size) if s.kind == "bitmap" else s.kd.shape[:1]
        return ObjectMap(s.kind, s.kd.reshape(shape + (3,)).copy(), s.ks.reshape(shape + (3,)).copy(),
                         s.alpha.reshape(shape + (1,)).copy(), s.mesh)

    def propagate(self, obj: int, samples: EditSamples, base: ObjectMap, option: str, alpha: float,
                  similarity: Similarity, cache: dict | None = None) -> tuple[ObjectMap, dict]:
        """``base`` plus the similarity interpolation of the samples' changes (:func:`edit.propagate.interpolate`),
        made admissible (``kd, ks`` in ``[0, 1]``, ``kd + ks <= 1``: the solved parameter of ``option``
        gives way -- ``kd`` for ``diffuse``, ``ks`` for ``specular``; for ``joint``, where both were solved,
        both give way equally, the closest admissible pair (the Euclidean projection onto the edge
        ``kd + ks = 1``, clipped to its ends)); also the interpolation's info. ``cache``: the neighbour
        search kept over the rounds of one edit.

        ``alpha`` is the exponent the solve chose for this edit region: a ``specular`` or ``joint`` edit blends
        the exponent map towards it in ``log alpha`` by the propagation's weight (module docstring); a
        ``diffuse`` edit keeps the exponent map."""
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
        a = base.alpha_map.reshape(-1, 1)
        if option != "diffuse":
            w = info.get("weight")
            if w is None:                      # no weight from the propagation: the points the change reaches
                w = (np.abs(dkd).max(axis=1) + np.abs(dks).max(axis=1)) > 0.0
            w = np.where(s.valid, np.clip(np.asarray(w, dtype=np.float64).reshape(-1), 0.0, 1.0), 0.0)[:, None]
            blend = np.exp((1.0 - w) * np.log(a) + w * np.log(float(alpha)))
            # exactly the old value where untouched and the new one where fully reached (no exp/log rounding)
            a = np.where(w <= 0.0, a, np.where(w >= 1.0, float(alpha), blend))
        shape = base.kd.shape
        return ObjectMap(base.kind, kd.reshape(shape), ks.reshape(shape), a.reshape(shape[:-1] + (1,)),
                         base.mesh), info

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
        Mitsuba's ``mesh_attribute`` interpolates per-vertex values (``(L, 3)`` indices and weights); on a
        subdivided mesh, of the sub-triangle (:meth:`Subdivision.lookup` of the original triangle's
        barycentrics).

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
        sub = self.subdivision(obj)
        if sub is not None:
            idx, w = sub.lookup(np.where(hit, prim, 0), b)
        else:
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

    def _values_at(self, obj: int, m: ObjectMap, k: int, names=("kd", "ks", "alpha")) -> list:
        """The parameters ``names`` of map ``m`` at the object's lanes of point set ``k`` (compact, one value
        per lane of :meth:`lanes`: ``mi.Color3f`` for ``kd``, ``ks``, ``mi.Float`` for ``alpha``)."""
        arrays = {"kd": m.kd, "ks": m.ks, "alpha": m.alpha_map}
        if m.kind == "bitmap":
            uv = self._lane_uv(obj, k)
            out = []
            for name in names:
                # Mitsuba's own bitmap plugin (bilinear, clamped): the after-render and the written scene agree.
                tex = mi.load_dict({"type": "bitmap", "raw": True, "wrap_mode": "clamp",
                                    "data": mi.TensorXf(np.ascontiguousarray(arrays[name], np.float32))})
                si = dr.zeros(mi.SurfaceInteraction3f, dr.width(uv))
                si.uv = uv
                out.append(tex.eval_1(si) if name == "alpha" else tex.eval(si))
            return out
        key = (obj, k)
        if key not in self._vertex:
            points = self._sets[k].points
            lane_idx = self.lanes(obj, k)[1]
            self._vertex[key] = self.vertex_weights(obj, dr.gather(mi.Point3f, points.p, lane_idx),
                                                    dr.gather(mi.Vector3f, points.n, lane_idx))
        idx, w = self._vertex[key]
        # Every parameter in one weighted gather of the three vertices, in float32 (the renderer's values are
        # float32): a mesh of many vertices is re-weighted on every write, so its bytes are the cost.
        stacked = np.concatenate([np.asarray(arrays[name], np.float32).reshape(len(arrays[name]), -1)
                                  for name in names], axis=1)
        if idx.size:
            w32 = w.astype(np.float32)
            values = sum(stacked[idx[:, j]] * w32[:, j:j + 1] for j in range(idx.shape[1]))
        else:
            values = np.zeros((0, stacked.shape[1]), np.float32)
        out, start = [], 0
        for name in names:
            width = 1 if name == "alpha" else 3
            compact = np.ascontiguousarray(values[:, start:start + width].T)
            start += width
            out.append(mi.Float(compact[0]) if name == "alpha" else mi.Color3f(compact))
        return out

    # -- writing and undoing maps --------------------------------------------------------------------

    def write(self, obj: int, m: ObjectMap) -> None:
        """Give object ``obj`` the map ``m``: its points' kd, ks and alpha take the map's values; the next
        render re-shades.

        Raises ``ValueError`` for an inadmissible map (a bug of the caller: solves clamp).
        """
        sum_max = float((m.kd.astype(np.float32) + m.ks.astype(np.float32)).max())
        if not (np.all(np.isfinite(m.kd)) and np.all(np.isfinite(m.ks)) and m.kd.min() >= 0 and m.ks.min() >= 0
                and sum_max <= 1.0 + 1e-6 and np.all(np.isfinite(m.alpha_map)) and m.alpha_map.min() > 0):
            raise ValueError(f"set_map: inadmissible map for object {obj} (kd + ks up to {sum_max}, alpha from "
                             f"{m.alpha_map.min()})")
        # Only what changed since the last write is written (a diffuse edit leaves ks and alpha as they were);
        # before the first edit the points hold the scene's own values, which the unedited map samples.
        last = self.maps.get(obj) or self.current_map(obj)
        names = tuple(n for n, a, b in (("kd", last.kd, m.kd), ("ks", last.ks, m.ks),
                                        ("alpha", last.alpha_map, m.alpha_map)) if not np.array_equal(a, b))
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
                    arr = arr + dr.zeros(type(arr), width)
                # Only the object's lanes are written (in place; the first write after a reset copies).
                dr.scatter(arr, value, idx)
                setattr(points, name, arr)
            dr.eval(points.kd, points.ks, points.alpha)
        if names:
            self._refresh_records(obj)
        self.maps[obj] = m.copy()
        # Invalidates the shading; the points carry every parameter, the material table overrides none.
        self.renderer.reset_material(obj)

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
        for ps in self._sets:                                            # new handles: kd0, ... stay
            ps.points.kd, ps.points.ks = type(ps.kd0)(ps.kd0), type(ps.ks0)(ps.ks0)
            ps.points.alpha = type(ps.alpha0)(ps.alpha0)
        self._refresh_records()
        self.maps.clear()
        self.renderer.reset_material()

    def restore(self, obj: int) -> None:
        """Undo object ``obj``'s map alone (the stroke log's undo, :mod:`edit.editor`): its lanes of every
        point set take their unedited ``kd``, ``ks`` and ``alpha`` again (the other objects' maps stay), the records' bounce copy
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
            for name, original in (("kd", ps.kd0), ("ks", ps.ks0), ("alpha", ps.alpha0)):
                arr, kind = getattr(points, name), type(original)
                if dr.width(arr) != width:                  # a constant (width 1): widen before writing lanes
                    arr = arr + dr.zeros(kind, width)
                value = original if dr.width(original) == 1 else dr.gather(kind, original, idx)
                dr.scatter(arr, value, idx)
                setattr(points, name, arr)
            dr.eval(points.kd, points.ks, points.alpha)
        self._refresh_records(obj)
        del self.maps[obj]
        self.renderer.reset_material(obj)
